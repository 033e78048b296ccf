//! The IPC-free half of the lidar process: [`Responder`] turns states into obstacle
//! sets, records `obstacles.csv` (one row per distinct state answered:
//! `seq,count,overflow,` then `cx,cy,cz,r` per reported sphere — variable-length rows)
//! and writes `lidar_summary.json` ([`RunSummary`]).
//!
//! Each row is committed to the file as it is answered ([`RowFile`]): a `kill -9` leaves
//! complete rows only, and a write error (full disk, read-only file system) ends the
//! answer with an error naming `obstacles.csv`.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use common::Map;
use common::msg::{ObstacleSet, State, monotonic_ns};
use common::record::{RowFile, write_atomic};
use common::scenario::{Scenario, SensorConfig};
use common::stats::Percentiles;
use common::token::RunToken;
use serde::Serialize;

use crate::sensor::{Sensor, position_from_state};

/// Percentiles of the scan time, µs (nearest rank, [`common::stats`]).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct ScanTimes {
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Maximum.
    pub max_us: f64,
}

/// Contents of `lidar_summary.json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RunSummary {
    /// Scenario name.
    pub scenario: String,
    /// `lockstep` or `realtime`.
    pub run_mode: String,
    /// `raycast` or `exact`.
    pub sensor_mode: String,
    /// Rays in the beam pattern.
    pub rays_per_scan: usize,
    /// Guaranteed angular resolution of the pattern, deg (see `beams`).
    pub max_gap_deg: f64,
    /// Scans computed (one per distinct state answered).
    pub scans: u64,
    /// Obstacle sets published (scans plus re-sent duplicates).
    pub published: u64,
    /// Duplicate states (or realtime ticks without a new state) answered from the cache.
    pub duplicates: u64,
    /// States whose position was missing or non-finite (not answered).
    pub rejected_states: u64,
    /// States stamped with another run's token (not answered).
    pub foreign_states: u64,
    /// Times the plant restarted (seq 0 at t = 0 after a later state): the cache of
    /// the previous run was dropped.
    pub plant_restarts: u64,
    /// Scan wall-clock times (`null` when nothing was scanned).
    pub scan_time: Option<ScanTimes>,
    /// Scans in which more obstacles were in view than fit.
    pub overflow_scans: u64,
    /// Sum of `overflow` over all scans.
    pub overflow_total: u64,
    /// Largest number in view in one scan.
    pub max_in_view: u32,
    /// Spurious returns reported in total.
    pub false_returns: u64,
    /// Sequence number of the last state answered, if any.
    pub last_seq: Option<u64>,
    /// True if the run ended on a FINAL state (false: signal).
    pub final_seen: bool,
}

impl ScanTimes {
    /// The percentiles of the scan times `us`; `None` if there are none.
    pub fn of(us: &[f64]) -> Option<ScanTimes> {
        Percentiles::of(us).map(|p| ScanTimes {
            p50_us: p.p50,
            p99_us: p.p99,
            max_us: p.max,
        })
    }
}

/// Turns states into obstacle sets and records them; independent of IPC (tested directly).
pub struct Responder {
    sensor: Sensor,
    position_indices: [usize; 3],
    csv: RowFile,
    /// The last set sent and the position it was scanned at: a state with the same
    /// seq and position is a duplicate (answered from this cache).
    last: Option<(ObstacleSet, [f64; 3])>,
    token: RunToken,
    scan_us: Vec<f64>,
    summary: RunSummary,
}

impl Responder {
    /// Builds the sensor from the scenario's `[sensor]` and creates `obstacles.csv` in `out_dir`.
    pub fn new(scenario: &Scenario, out_dir: &Path) -> Result<Responder> {
        let cfg: &SensorConfig = scenario
            .sensor
            .as_ref()
            .ok_or_else(|| anyhow!("scenario `{}` has no [sensor] section", scenario.name()))?;
        let map_path = scenario.resolve(&cfg.map);
        let map = Map::load(&map_path)?;
        let sensor = Sensor::from_config(&map, cfg, scenario.run.seed)?;
        std::fs::create_dir_all(out_dir)
            .with_context(|| format!("create output dir {}", out_dir.display()))?;
        let csv_path = out_dir.join("obstacles.csv");
        let mut csv = RowFile::create(&csv_path)?;
        writeln!(csv, "seq,count,overflow,cx,cy,cz,r")?;
        csv.flush()?;
        let expected = (scenario.run.duration_s / scenario.controller.ts).ceil();
        let cap = if expected.is_finite() && expected > 0.0 {
            (expected as usize).min(10_000_000) + 16
        } else {
            1024
        };
        let summary = RunSummary {
            scenario: scenario.name(),
            run_mode: format!("{:?}", scenario.run.mode).to_lowercase(),
            sensor_mode: format!("{:?}", cfg.mode).to_lowercase(),
            rays_per_scan: sensor.beams().len(),
            max_gap_deg: sensor.beams().max_gap_rad().to_degrees(),
            scans: 0,
            published: 0,
            duplicates: 0,
            rejected_states: 0,
            foreign_states: 0,
            plant_restarts: 0,
            scan_time: None,
            overflow_scans: 0,
            overflow_total: 0,
            max_in_view: 0,
            false_returns: 0,
            last_seq: None,
            final_seen: false,
        };
        tracing::info!(
            map = %map_path.display(),
            obstacles = sensor.world().len(),
            rays = sensor.beams().len(),
            resolution_deg = summary.max_gap_deg,
            mode = %summary.sensor_mode,
            "lidar ready"
        );
        Ok(Responder {
            sensor,
            position_indices: cfg.position_indices,
            csv,
            last: None,
            token: RunToken::NONE,
            scan_us: Vec::with_capacity(cap),
            summary,
        })
    }

    /// The sensor.
    pub fn sensor(&self) -> &Sensor {
        &self.sensor
    }

    /// Sets the run token: only states carrying it are answered, and every set is
    /// stamped with it.
    pub fn set_token(&mut self, token: RunToken) {
        self.token = token;
    }

    /// Whether `state` belongs to this run (its token is admitted); counts it otherwise.
    pub fn admit(&mut self, state: &State) -> bool {
        if self.token.admits(state.token) {
            return true;
        }
        self.summary.foreign_states += 1;
        if self.summary.foreign_states <= 10 {
            tracing::warn!(
                seq = state.seq,
                token = state.token,
                "state of another run ignored"
            );
        }
        false
    }

    /// The obstacle set answering `state` (scanned, or the cached one for a repeated
    /// `seq` at the same position); `None` if the state is foreign or carries no valid
    /// position. `stamp_ns` is set to now, `token` to the run token. A plant restart
    /// (seq 0 at t = 0 after a later state) drops the previous run's cache.
    ///
    /// # Errors
    /// The scan's row could not be written to `obstacles.csv` (the message names the file).
    pub fn answer(&mut self, state: &State) -> std::io::Result<Option<ObstacleSet>> {
        if !self.admit(state) {
            return Ok(None);
        }
        let p = match position_from_state(state, self.position_indices) {
            Ok(p) => p,
            Err(e) => {
                self.summary.rejected_states += 1;
                if self.summary.rejected_states <= 10 {
                    tracing::warn!(seq = state.seq, "state rejected: {e}");
                }
                return Ok(None);
            }
        };
        if state.seq == 0 && state.t_sim_ns == 0 && self.summary.last_seq.is_some_and(|l| l > 0) {
            tracing::info!(last = ?self.summary.last_seq, "plant restarted (seq 0): cache dropped");
            self.summary.plant_restarts += 1;
            self.last = None;
        }
        if let Some((mut last, at)) = self.last
            && last.seq == state.seq
            && at == p
        {
            self.summary.duplicates += 1;
            self.summary.published += 1;
            last.stamp_ns = monotonic_ns();
            return Ok(Some(last));
        }
        let mut set = ObstacleSet::default();
        let t0 = Instant::now();
        let st = self.sensor.scan(p, state.seq, &mut set);
        self.scan_us.push(t0.elapsed().as_secs_f64() * 1e6);
        set.stamp_ns = monotonic_ns();
        set.token = self.token.value();
        let s = &mut self.summary;
        s.scans += 1;
        s.published += 1;
        s.last_seq = Some(state.seq);
        s.max_in_view = s.max_in_view.max(st.in_view);
        s.false_returns += st.false_returns as u64;
        if st.overflow > 0 {
            s.overflow_scans += 1;
            s.overflow_total += st.overflow as u64;
        }
        self.record(&set)?;
        self.last = Some((set, p));
        Ok(Some(set))
    }

    fn record(&mut self, set: &ObstacleSet) -> std::io::Result<()> {
        write!(self.csv, "{},{},{}", set.seq, set.count, set.overflow)?;
        for o in set.valid() {
            write!(
                self.csv,
                ",{},{},{},{}",
                o.center[0], o.center[1], o.center[2], o.radius
            )?;
        }
        writeln!(self.csv)?;
        // One write per row: complete rows only, whatever ends the process.
        self.csv.flush()
    }

    /// Marks that the run ended on a FINAL state.
    pub fn set_final(&mut self) {
        self.summary.final_seen = true;
    }

    /// Writes `lidar_summary.json` into `out_dir` (atomically), returns the summary.
    /// `obstacles.csv` needs no flush: every row was committed as it was answered.
    pub fn finish(mut self, out_dir: &Path) -> Result<RunSummary> {
        self.summary.scan_time = ScanTimes::of(&self.scan_us);
        let path = out_dir.join("lidar_summary.json");
        write_atomic(
            &path,
            serde_json::to_string_pretty(&self.summary)?.as_bytes(),
        )?;
        Ok(self.summary)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn responder_rejects_bad_states_and_caches_duplicates() {
        let sc = Scenario::load(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/uav_cluttered.toml"),
        )
        .expect("scenario");
        let out = std::env::temp_dir().join(format!("lidar-responder-{}", std::process::id()));
        let mut r = Responder::new(&sc, &out).expect("responder");
        let mut x = sc.plant.x0.clone();
        x[0] = -8.06;
        x[1] = -7.0;
        x[2] = 3.75; // 1.06 m from towerA
        let a = r
            .answer(&State::new(4, 0, &x))
            .expect("recorded")
            .expect("answered");
        assert_eq!((a.seq, a.count), (4, 1));
        let b = r
            .answer(&State::new(4, 0, &x))
            .expect("recorded")
            .expect("duplicate answered");
        assert_eq!(a.valid(), b.valid());
        x[1] = f64::NAN;
        assert!(r.answer(&State::new(5, 0, &x)).expect("no row").is_none());
        assert!(
            r.answer(&State::new(6, 0, &x[..2]))
                .expect("no row")
                .is_none()
        );
        let s = r.finish(&out).expect("summary");
        assert_eq!(
            (s.scans, s.duplicates, s.rejected_states, s.published),
            (1, 1, 2, 2)
        );
        let csv = std::fs::read_to_string(out.join("obstacles.csv")).expect("csv");
        assert_eq!(csv.lines().count(), 2);
    }

    /// `obstacles.csv` on a full disk (a symlink to /dev/full): the answer fails with
    /// the file named, and no set is published for the unrecorded scan.
    #[cfg(target_os = "linux")]
    #[test]
    fn a_full_disk_ends_the_answer_naming_obstacles_csv() {
        let sc = Scenario::load(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/uav_cluttered.toml"),
        )
        .expect("scenario");
        let out = std::env::temp_dir().join(format!("lidar-full-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).expect("out dir");
        std::os::unix::fs::symlink("/dev/full", out.join("obstacles.csv")).expect("symlink");
        let e = match Responder::new(&sc, &out) {
            Err(e) => e.to_string(),
            Ok(mut r) => r
                .answer(&State::new(0, 0, &sc.plant.x0))
                .expect_err("a full disk must fail")
                .to_string(),
        };
        assert!(e.contains("obstacles.csv") && e.contains("space"), "{e}");
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn scan_times_are_nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let p = ScanTimes::of(&v).expect("samples");
        assert_eq!((p.p50_us, p.p99_us, p.max_us), (50.0, 99.0, 100.0));
        assert_eq!(ScanTimes::of(&[]), None);
    }

    /// Only states of the run's token are answered, every set carries the token, and a
    /// plant restart (seq 0 at t = 0) drops the previous run's cache.
    #[test]
    fn responder_admits_its_token_and_forgets_a_restarted_run() {
        let sc = Scenario::load(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/uav_cluttered.toml"),
        )
        .expect("scenario");
        let out = std::env::temp_dir().join(format!("lidar-token-{}", std::process::id()));
        let mut r = Responder::new(&sc, &out).expect("responder");
        r.set_token(RunToken::new(9));
        let mut x = sc.plant.x0.clone();
        x[0] = -8.06;
        x[1] = -7.0;
        x[2] = 3.75; // 1.06 m from towerA
        let own = |seq: u64, t: u64, x: &[f64]| {
            let mut s = State::new(seq, t, x);
            s.token = 9;
            s
        };
        assert!(
            r.answer(&State::new(0, 0, &x)).expect("io").is_none(),
            "token 0 is foreign"
        );
        let a = r.answer(&own(0, 0, &x)).expect("io").expect("answered");
        assert_eq!((a.seq, a.count, a.token), (0, 1, 9));
        let far = sc.plant.x0.clone();
        assert!(r.answer(&own(1, 10_000_000, &far)).expect("io").is_some());
        // The plant restarts at seq 0 from another position: scanned, not the old cache.
        let b = r.answer(&own(0, 0, &far)).expect("io").expect("answered");
        assert_eq!((b.seq, b.count), (0, 0));
        let s = r.finish(&out).expect("summary");
        assert_eq!((s.foreign_states, s.plant_restarts, s.scans), (1, 1, 3));
    }
}
