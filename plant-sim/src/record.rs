//! Records: `trajectory.csv` rows and the `plant_summary.json` document.
//!
//! `trajectory.csv` has the header `t,kind,seq,x0..x{nx-1},u0..u{nu-1},input_seq,flags,latency_us`.
//! `kind = sample` rows are the published states (true state, before measurement
//! noise) with the input applied from that sample on; `kind = sub` rows are the
//! interior RK4 substep points of the interval that follows, with the same input.
//! The final sample has empty input columns. Numbers use Rust's shortest
//! round-trip formatting, so the file is bit-exact.
//!
//! The process writes through a [`common::record::RowFile`] and flushes once per
//! sample (its row and its substep rows): a crash leaves complete rows only, and a
//! write error returns with the file named, which ends the plant with a non-zero exit.

use std::fmt::Write as _;
use std::io::{self, Write};

use common::stats::Percentiles;
use serde::Serialize;

use crate::gate::Discarded;
use crate::sim::Counters;

/// Writes `trajectory.csv` rows into any writer (buffered by the caller or not).
pub struct TrajectoryWriter<W: Write> {
    out: W,
    nx: usize,
    nu: usize,
    line: String,
}

impl<W: Write> TrajectoryWriter<W> {
    /// Wraps `out`, writes the header and flushes it (an unwritable file fails here).
    pub fn new(mut out: W, nx: usize, nu: usize) -> io::Result<Self> {
        let mut h = String::from("t,kind,seq");
        for i in 0..nx {
            let _ = write!(h, ",x{i}");
        }
        for i in 0..nu {
            let _ = write!(h, ",u{i}");
        }
        h.push_str(",input_seq,flags,latency_us\n");
        out.write_all(h.as_bytes())?;
        out.flush()?;
        Ok(TrajectoryWriter {
            out,
            nx,
            nu,
            line: String::with_capacity(64 + 24 * (nx + nu)),
        })
    }

    /// Writes one row. `u = None` leaves the input columns empty.
    pub fn row(
        &mut self,
        t: f64,
        kind: &str,
        seq: u64,
        x: &[f64],
        u: Option<&[f64]>,
        input_seq: Option<u64>,
        flags: u32,
        latency_us: Option<f64>,
    ) -> io::Result<()> {
        let l = &mut self.line;
        l.clear();
        let _ = write!(l, "{t},{kind},{seq}");
        for i in 0..self.nx {
            let _ = write!(l, ",{}", x.get(i).copied().unwrap_or(f64::NAN));
        }
        for i in 0..self.nu {
            match u {
                Some(u) => {
                    let _ = write!(l, ",{}", u.get(i).copied().unwrap_or(f64::NAN));
                }
                None => l.push(','),
            }
        }
        match input_seq {
            Some(s) => {
                let _ = write!(l, ",{s}");
            }
            None => l.push(','),
        }
        let _ = write!(l, ",{flags},");
        if let Some(us) = latency_us {
            let _ = write!(l, "{us:.1}");
        }
        l.push('\n');
        self.out.write_all(l.as_bytes())
    }

    /// Flushes the underlying writer.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Returns the underlying writer.
    pub fn into_inner(self) -> W {
        self.out
    }
}

/// Why the run ended.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum EndReason {
    /// k·Ts reached `run.duration_s`.
    Duration,
    /// SIGINT or SIGTERM.
    Signal,
    /// The state became non-finite.
    Diverged,
}

/// Contents of `plant_summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct PlantSummary {
    /// Scenario name.
    pub scenario: String,
    /// `lockstep` or `realtime`.
    pub mode: String,
    /// Model name.
    pub model: String,
    /// Sample time, s.
    pub ts: f64,
    /// RK4 substeps per sample.
    pub substeps: u32,
    /// Simulated time reached, s.
    pub t_end: f64,
    /// Why the run ended.
    pub end: EndReason,
    /// Event counters (steps, misses, saturations, rejections, …).
    #[serde(flatten)]
    pub counters: Counters,
    /// Inputs received from the controller (including duplicates and stale ones).
    pub inputs_received: u64,
    /// Lockstep: inputs ignored because their seq was older than the awaited k.
    pub stale_inputs: u64,
    /// Lockstep: state re-publications while waiting.
    pub republished: u64,
    /// Realtime: timer expirations that were late by more than one period (catch-up steps).
    pub overruns: u64,
    /// Realtime: tick lateness against the absolute grid, µs.
    pub jitter_us: Option<Percentiles>,
    /// Loop latency (plant receive time − Input.state_stamp_ns) of every input received, µs.
    pub latency_us: Option<Percentiles>,
    /// Last hop of the loop (plant receive − `Input.stamp_ns`, the controller's send time) of
    /// every input received, µs: the loop latency minus this is the state hop plus the
    /// controller's residence time.
    pub input_hop_us: Option<Percentiles>,
    /// The controller process was detected dead (iceoryx2 dead-node detection) during the run.
    pub controller_lost: bool,
    /// Inputs discarded without being applied, by kind: another run's token, malformed
    /// (each one; `rejections` counts the samples that held the last good input instead),
    /// a seq not awaited.
    pub discarded_inputs: Discarded,
    /// How often the applied inputs' publisher changed (a restarted controller, a second sender).
    pub publisher_changes: u64,
    /// Final true state.
    pub final_state: Vec<f64>,
}

impl PlantSummary {
    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::record::RowFile;

    /// A full disk (`trajectory.csv` a symlink to /dev/full): the error names the file.
    #[cfg(target_os = "linux")]
    #[test]
    fn write_error_names_the_file() {
        let dir = std::env::temp_dir().join(format!("plant-record-full-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("trajectory.csv");
        std::os::unix::fs::symlink("/dev/full", &path).expect("symlink");
        let file = RowFile::create(&path).expect("open");
        let e = TrajectoryWriter::new(file, 2, 1)
            .err()
            .expect("the header cannot be written");
        assert_eq!(e.kind(), io::ErrorKind::StorageFull);
        assert!(e.to_string().contains("trajectory.csv"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Rows reach the file once per flush, whole.
    #[test]
    fn rows_are_committed_at_flush() {
        let dir = std::env::temp_dir().join(format!("plant-record-rows-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("trajectory.csv");
        let mut w =
            TrajectoryWriter::new(RowFile::create(&path).expect("create"), 1, 1).expect("header");
        w.row(
            0.0,
            "sample",
            0,
            &[1.0],
            Some(&[0.5]),
            Some(0),
            0,
            Some(1.0),
        )
        .expect("row");
        assert_eq!(
            std::fs::read_to_string(&path)
                .expect("read")
                .lines()
                .count(),
            1
        );
        w.flush().expect("flush");
        let text = std::fs::read_to_string(&path).expect("read");
        assert_eq!(
            text,
            "t,kind,seq,x0,u0,input_seq,flags,latency_us\n0,sample,0,1,0.5,0,0,1.0\n"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
