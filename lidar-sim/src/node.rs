//! The lidar-sim process loop (see `.notes/protocol.md`).
//!
//! * Subscribes to `<prefix>/state`, publishes `<prefix>/obstacles` tagged with the sequence
//!   number of the state it was sensed at.
//! * **Lockstep:** every state received is answered at once (woken by the state event). A
//!   re-published duplicate of the last state gets the same set again (cached, fresh stamp).
//! * **Realtime:** a `CLOCK_MONOTONIC` timerfd at `sensor.rate_hz` in the same WaitSet; each
//!   tick scans from the newest state received (a tick with no new state re-sends the cached
//!   set of that state).
//! * Ends on a state with [`State::FLAG_FINAL`] (after answering it) or on SIGINT/SIGTERM.
//! * Records `obstacles.csv` (one row per distinct state answered:
//!   `seq,count,overflow,` then `cx,cy,cz,r` per reported sphere — variable-length rows) and
//!   `lidar_summary.json` ([`RunSummary`]).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use common::Map;
use common::msg::{ObstacleSet, State, monotonic_ns};
use common::scenario::{RunMode, Scenario, SensorConfig};
use common::topics::{ObstacleTopic, Receiver, Sender, StateTopic, create_node};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use serde::Serialize;

use crate::sensor::{Sensor, position_from_state};

/// Where and how to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Service prefix (`tmpc/<scenario name>` by default in the binary).
    pub prefix: String,
    /// Output directory for `obstacles.csv` and `lidar_summary.json`.
    pub out_dir: PathBuf,
    /// iceoryx2 node name.
    pub node_name: String,
}

/// Percentiles of the scan time, µs.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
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
    /// Scan wall-clock times.
    pub scan_time: ScanTimes,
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

/// Percentiles by nearest rank on a sorted copy.
fn percentiles(v: &mut [f64]) -> ScanTimes {
    if v.is_empty() {
        return ScanTimes::default();
    }
    v.sort_unstable_by(f64::total_cmp);
    let at = |q: f64| v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
    ScanTimes {
        p50_us: at(0.5),
        p99_us: at(0.99),
        max_us: v[v.len() - 1],
    }
}

/// Turns states into obstacle sets and records them; independent of IPC (tested directly).
pub struct Responder {
    sensor: Sensor,
    position_indices: [usize; 3],
    csv: BufWriter<File>,
    last: Option<ObstacleSet>,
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
        let mut csv = BufWriter::new(
            File::create(&csv_path).with_context(|| format!("create {}", csv_path.display()))?,
        );
        writeln!(csv, "seq,count,overflow,cx,cy,cz,r")?;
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
            scan_time: ScanTimes::default(),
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
            scan_us: Vec::with_capacity(cap),
            summary,
        })
    }

    /// The sensor.
    pub fn sensor(&self) -> &Sensor {
        &self.sensor
    }

    /// The obstacle set answering `state` (scanned, or the cached one for a repeated `seq`);
    /// `None` if the state carries no valid position. `stamp_ns` is set to now.
    pub fn answer(&mut self, state: &State) -> Option<ObstacleSet> {
        if let Some(mut last) = self.last
            && last.seq == state.seq
        {
            self.summary.duplicates += 1;
            self.summary.published += 1;
            last.stamp_ns = monotonic_ns();
            return Some(last);
        }
        let p = match position_from_state(state, self.position_indices) {
            Ok(p) => p,
            Err(e) => {
                self.summary.rejected_states += 1;
                if self.summary.rejected_states <= 10 {
                    tracing::warn!(seq = state.seq, "state rejected: {e}");
                }
                return None;
            }
        };
        let mut set = ObstacleSet::default();
        let t0 = Instant::now();
        let st = self.sensor.scan(p, state.seq, &mut set);
        self.scan_us.push(t0.elapsed().as_secs_f64() * 1e6);
        set.stamp_ns = monotonic_ns();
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
        if let Err(e) = self.record(&set) {
            tracing::warn!("cannot write obstacles.csv: {e}");
        }
        self.last = Some(set);
        Some(set)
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
        writeln!(self.csv)
    }

    /// Marks that the run ended on a FINAL state.
    pub fn set_final(&mut self) {
        self.summary.final_seen = true;
    }

    /// Flushes `obstacles.csv`, writes `lidar_summary.json` into `out_dir`, returns the summary.
    pub fn finish(mut self, out_dir: &Path) -> Result<RunSummary> {
        self.csv.flush()?;
        self.summary.scan_time = percentiles(&mut self.scan_us);
        let path = out_dir.join("lidar_summary.json");
        std::fs::write(&path, serde_json::to_string_pretty(&self.summary)?)
            .with_context(|| format!("write {}", path.display()))?;
        Ok(self.summary)
    }
}

/// A periodic `CLOCK_MONOTONIC` timerfd that can be attached to a WaitSet.
#[derive(Debug)]
struct TimerFd(FileDescriptor);

impl TimerFd {
    fn periodic(period_ns: u64) -> Result<TimerFd> {
        // SAFETY: plain syscall; the returned fd is checked and then owned by `FileDescriptor`.
        let fd = unsafe {
            libc::timerfd_create(
                libc::CLOCK_MONOTONIC,
                libc::TFD_NONBLOCK | libc::TFD_CLOEXEC,
            )
        };
        let owned = FileDescriptor::new(fd).ok_or_else(|| anyhow!("timerfd_create failed"))?;
        let ts = libc::timespec {
            tv_sec: (period_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (period_ns % 1_000_000_000) as libc::c_long,
        };
        let spec = libc::itimerspec {
            it_interval: ts,
            it_value: ts,
        };
        // SAFETY: `fd` is a valid timerfd, `spec` a valid itimerspec; old value not requested.
        let rc = unsafe { libc::timerfd_settime(fd, 0, &spec, std::ptr::null_mut()) };
        if rc != 0 {
            return Err(anyhow!(
                "timerfd_settime failed: {}",
                std::io::Error::last_os_error()
            ));
        }
        Ok(TimerFd(owned))
    }

    /// Consumes the readiness; returns the number of expirations since the last read.
    fn read(&self) -> u64 {
        let mut n = 0u64;
        // SAFETY: reads 8 bytes into a valid u64 from our own non-blocking timerfd.
        unsafe {
            libc::read(
                self.0.native_handle(),
                &mut n as *mut u64 as *mut libc::c_void,
                8,
            )
        };
        n
    }
}

impl FileDescriptorBased for TimerFd {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.0
    }
}

impl SynchronousMultiplexing for TimerFd {}

/// Runs the lidar process until a FINAL state or SIGINT/SIGTERM; writes the records.
pub fn run(scenario: &Scenario, opts: &RunOptions) -> Result<RunSummary> {
    // The node first: it installs the SIGINT/SIGTERM handlers, so once `obstacles.csv`
    // exists a termination request is always handled cleanly.
    let node = create_node(&opts.node_name)?;
    let mut responder = Responder::new(scenario, &opts.out_dir)?;
    let states = Receiver::<StateTopic>::open(&node, &opts.prefix)?;
    let obstacles = Sender::<ObstacleTopic>::open(&node, &opts.prefix)?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("create waitset: {e:?}"))?;
    let state_guard = waitset
        .attach_notification(states.listener())
        .map_err(|e| anyhow!("attach state listener: {e:?}"))?;
    let realtime = scenario.run.mode == RunMode::Realtime;
    let rate = scenario.sensor.as_ref().map_or(100.0, |s| s.rate_hz);
    let timer = if realtime {
        Some(TimerFd::periodic((1e9 / rate).round().max(1.0) as u64)?)
    } else {
        None
    };
    let tick_guard = match &timer {
        Some(t) => Some(
            waitset
                .attach_notification(t)
                .map_err(|e| anyhow!("attach timer: {e:?}"))?,
        ),
        None => None,
    };
    tracing::info!(prefix = %opts.prefix, realtime, rate_hz = rate, "lidar running");
    // Readiness marker for the supervisor: all ports are open.
    std::fs::write(opts.out_dir.join(".ready-lidar-sim"), b"ready\n")
        .map_err(|e| anyhow!("write ready file in {}: {e}", opts.out_dir.display()))?;

    let mut newest: Option<State> = None;
    let mut failure: Option<anyhow::Error> = None;
    // A late joiner gets the newest state from the history without an event: look once.
    let mut done = on_states(&states, &obstacles, &mut responder, &mut newest, realtime)?;
    while !done {
        let res = waitset.wait_and_process_once(|id| {
            let r: Result<bool> = if id.has_event_from(&state_guard) {
                states.drain_events();
                on_states(&states, &obstacles, &mut responder, &mut newest, realtime)
            } else if let (Some(g), Some(t)) = (&tick_guard, &timer)
                && id.has_event_from(g)
            {
                t.read();
                match &newest {
                    Some(s) => publish(&obstacles, &mut responder, s).map(|_| false),
                    None => Ok(false),
                }
            } else {
                Ok(false)
            };
            match r {
                Ok(true) => {
                    done = true;
                    CallbackProgression::Stop
                }
                Ok(false) => CallbackProgression::Continue,
                Err(e) => {
                    failure = Some(e);
                    CallbackProgression::Stop
                }
            }
        });
        match res {
            Ok(WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt) => {
                tracing::info!("signal received, stopping");
                break;
            }
            Ok(_) => {}
            Err(e) => {
                failure = Some(anyhow!("waitset: {e:?}"));
            }
        }
        if failure.is_some() {
            break;
        }
    }
    if done {
        responder.set_final();
    }
    let summary = responder.finish(&opts.out_dir)?;
    tracing::info!(
        scans = summary.scans,
        published = summary.published,
        p50_us = summary.scan_time.p50_us,
        p99_us = summary.scan_time.p99_us,
        "lidar finished"
    );
    match failure {
        Some(e) => Err(e),
        None => Ok(summary),
    }
}

/// Answers `s` (if it has a valid position) and publishes the set.
fn publish(obstacles: &Sender<ObstacleTopic>, responder: &mut Responder, s: &State) -> Result<()> {
    if let Some(set) = responder.answer(s) {
        obstacles.send(&set)?;
    }
    Ok(())
}

/// Takes every pending state: lockstep answers each one, realtime keeps the newest for the
/// next tick. Returns true if a FINAL state was among them.
fn on_states(
    states: &Receiver<StateTopic>,
    obstacles: &Sender<ObstacleTopic>,
    responder: &mut Responder,
    newest: &mut Option<State>,
    realtime: bool,
) -> Result<bool> {
    let mut fin = false;
    let mut err = None;
    states.for_each(|s| {
        if realtime {
            *newest = Some(*s);
        } else if let Err(e) = publish(obstacles, responder, s)
            && err.is_none()
        {
            err = Some(e);
        }
        fin |= s.flags & State::FLAG_FINAL != 0;
    })?;
    match err {
        Some(e) => Err(e),
        None => Ok(fin),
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
        let a = r.answer(&State::new(4, 0, &x)).expect("answered");
        assert_eq!((a.seq, a.count), (4, 1));
        let b = r.answer(&State::new(4, 0, &x)).expect("duplicate answered");
        assert_eq!(a.valid(), b.valid());
        x[1] = f64::NAN;
        assert!(r.answer(&State::new(5, 0, &x)).is_none());
        assert!(r.answer(&State::new(6, 0, &x[..2])).is_none());
        let s = r.finish(&out).expect("summary");
        assert_eq!(
            (s.scans, s.duplicates, s.rejected_states, s.published),
            (1, 1, 2, 2)
        );
        let csv = std::fs::read_to_string(out.join("obstacles.csv")).expect("csv");
        assert_eq!(csv.lines().count(), 2);
    }

    #[test]
    fn percentiles_nearest_rank() {
        let mut v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let p = percentiles(&mut v);
        assert_eq!((p.p50_us, p.p99_us, p.max_us), (51.0, 99.0, 100.0));
        assert_eq!(percentiles(&mut []), ScanTimes::default());
    }
}
