//! The iceoryx2 wiring of the controller process: [`run`] (the service loop around a
//! [`Runtime`]), [`send_setpoint`] and [`cleanup`].
//!
//! The loop sleeps in a WaitSet on the state, obstacle and set-point listeners
//! (no busy polling). Per wake-up: take every pending set-point; screen every
//! pending state and take the newest admitted one (a forged or invalid state never
//! pre-empts a valid one, and is rejected before anything waits on it); then take
//! the obstacle sets (lockstep: wait for the set with the state's sequence number;
//! realtime: use the newest and count its age), solve within the budget, publish
//! the input, then the telemetry. A signal other than SIGINT/SIGTERM (a pause with
//! SIGSTOP/SIGCONT interrupts the wait) does not end the loop.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use common::msg::{SetPoint, State, monotonic_ns};
use common::record::RowFile;
use common::rt;
use common::scenario::{RunMode, Scenario};
use common::stats::{self, Percentiles};
use common::token::RunToken;
use common::topics::{
    InputTopic, ObstacleTopic, Receiver, Sender, SetPointTopic, StateTopic, TelemetryTopic,
    create_node, node_alive, node_name,
};
use iceoryx2::prelude::*;
use iceoryx2::waitset::{WaitSetGuard, WaitSetRunResult};

use crate::record::{ExtraColumns, Recorder};
use crate::runtime::{Admission, Answer, Counters, Runtime};

/// Realtime settings of the process (each refusal is logged and the run continues without it).
#[derive(Debug, Clone, Default)]
pub struct RealtimeOptions {
    /// Pin the process to this CPU.
    pub cpu: Option<usize>,
    /// Run with `SCHED_FIFO` at this priority (1–99).
    pub fifo: Option<i32>,
    /// Lock all memory (`mlockall`).
    pub mlockall: bool,
    /// Hold a PM QoS request (`/dev/cpu_dma_latency` = 0) in realtime mode. It keeps
    /// idle CPUs out of deep idle states, which shortens the wake-up of both loop hops.
    pub pm_qos: bool,
}

/// Where and how the controller runs.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Scenario file.
    pub scenario: PathBuf,
    /// Service prefix (default `tmpc/<scenario name>`).
    pub prefix: Option<String>,
    /// Output dir (default: the scenario's `run.output_dir`).
    pub out: Option<PathBuf>,
    /// Override of the per-step solve budget, ms.
    pub budget_ms: Option<f64>,
    /// Realtime settings.
    pub realtime: RealtimeOptions,
}

fn apply_realtime(o: &RealtimeOptions) {
    if let Some(cpu) = o.cpu {
        match rt::pin_to_cpu(cpu) {
            Ok(()) => tracing::info!(cpu, "pinned to CPU"),
            Err(e) => {
                tracing::warn!(cpu, err = %e, "CPU affinity not permitted; continuing unpinned")
            }
        }
    }
    if let Some(prio) = o.fifo {
        match rt::set_fifo(prio) {
            Ok(()) => tracing::info!(prio, "SCHED_FIFO"),
            Err(e) => {
                tracing::warn!(prio, err = %e, "SCHED_FIFO not permitted; continuing with the default scheduler")
            }
        }
    }
    if o.mlockall {
        match rt::lock_memory() {
            Ok(()) => tracing::info!("memory locked"),
            Err(e) => tracing::warn!(err = %e, "mlockall not permitted; continuing"),
        }
    }
}

/// The PM QoS request of 0 µs, held while the returned guard lives; `None`, with a
/// warning, where it is not permitted.
fn hold_pm_qos() -> Option<rt::PmQosRequest> {
    match rt::request_zero_cpu_latency() {
        Ok(g) => {
            tracing::info!("PM QoS: cpu_dma_latency = 0 µs held");
            Some(g)
        }
        Err(e) => {
            tracing::warn!(err = %e, "PM QoS request (/dev/cpu_dma_latency) not permitted; continuing");
            None
        }
    }
}

/// Publishes a new target output `y` to the controller running under `prefix`.
pub fn send_setpoint(prefix: &str, y: &[f64]) -> Result<()> {
    if let Some(v) = y.iter().find(|v| !v.is_finite()) {
        bail!("--y: {v} is not finite");
    }
    if y.len() > common::msg::MAX_OUTPUT {
        bail!(
            "--y: {} values exceed the capacity {}",
            y.len(),
            common::msg::MAX_OUTPUT
        );
    }
    let node = create_node("controller-setpoint")?;
    let tx = Sender::<SetPointTopic>::open(&node, prefix)?;
    let mut sp = SetPoint::new(y);
    sp.stamp_ns = monotonic_ns();
    tx.send(&sp)?;
    // Keep the port alive briefly so the sample is surely delivered.
    std::thread::sleep(Duration::from_millis(100));
    common::console::println(&format!("sent set-point {y:?} to {}", tx.name()))?;
    Ok(())
}

/// Removes the iceoryx2 resources of dead nodes; prints how many were found and cleaned.
pub fn cleanup() -> Result<()> {
    let mut dead = 0;
    let mut cleaned = 0;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            dead += 1;
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    });
    common::console::println(&format!(
        "iceoryx2 cleanup: {dead} dead nodes, {cleaned} cleaned"
    ))?;
    Ok(())
}

/// The controller's ports under one prefix.
struct Ports {
    /// Owns the ports' resources; kept alive for as long as they are used.
    node: Node<ipc::Service>,
    lidar_node: String,
    state_rx: Receiver<StateTopic>,
    obs_rx: Option<Receiver<ObstacleTopic>>,
    sp_rx: Receiver<SetPointTopic>,
    input_tx: Sender<InputTopic>,
    tel_tx: Sender<TelemetryTopic>,
}

impl Ports {
    fn open(prefix: &str, with_obstacles: bool) -> Result<Ports> {
        let name = node_name("controller", prefix);
        // One controller per prefix: a second one would answer the same states.
        if node_alive(&name) {
            bail!(
                "another controller is running on prefix `{prefix}` (live iceoryx2 node `{name}`); refusing to start"
            );
        }
        let node = create_node(&name)?;
        // iceoryx2 installs its SIGINT/SIGTERM handlers on the first termination
        // check: do it now, so an early signal ends the loop cleanly.
        if node.wait(Duration::ZERO).is_err() {
            bail!("terminated during start-up");
        }
        let lidar_node = node_name("lidar", prefix);
        let state_rx = Receiver::<StateTopic>::open(&node, prefix)?;
        let obs_rx = if with_obstacles {
            Some(Receiver::<ObstacleTopic>::open(&node, prefix)?)
        } else {
            None
        };
        let sp_rx = Receiver::<SetPointTopic>::open(&node, prefix)?;
        let input_tx = Sender::<InputTopic>::open(&node, prefix)?;
        let tel_tx = Sender::<TelemetryTopic>::open(&node, prefix)?;
        Ok(Ports {
            node,
            lidar_node,
            state_rx,
            obs_rx,
            sp_rx,
            input_tx,
            tel_tx,
        })
    }

    /// Whether SIGINT or SIGTERM was received (an interrupted wait alone is not a
    /// termination: SIGSTOP/SIGCONT interrupts it too).
    fn terminated(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }

    /// Attaches the state, set-point and (if any) obstacle listeners to `ws`.
    fn attach<'w, 'a>(
        &'a self,
        ws: &'w WaitSet<ipc::Service>,
    ) -> Result<Vec<WaitSetGuard<'w, 'a, ipc::Service>>> {
        let mut guards = vec![
            ws.attach_notification(self.state_rx.listener())
                .map_err(|e| anyhow::anyhow!("attach state listener: {e:?}"))?,
            ws.attach_notification(self.sp_rx.listener())
                .map_err(|e| anyhow::anyhow!("attach setpoint listener: {e:?}"))?,
        ];
        if let Some(o) = &self.obs_rx {
            guards.push(
                ws.attach_notification(o.listener())
                    .map_err(|e| anyhow::anyhow!("attach obstacle listener: {e:?}"))?,
            );
        }
        Ok(guards)
    }

    /// Lockstep: waits (at most `wait`) until the obstacle set for state `seq` has
    /// arrived. A dead sensor (iceoryx2 dead-node detection) is not waited for: the
    /// last set is used until it is too stale, then the step is a safe stop.
    fn await_obstacles(&self, rt: &mut Runtime, seq: u64, wait: Duration) -> Result<()> {
        let Some(o) = &self.obs_rx else {
            return Ok(());
        };
        if rt.obstacles_seq() == Some(seq)
            || !(rt.obstacles_seq().is_none() || node_alive(&self.lidar_node))
        {
            return Ok(());
        }
        let until = Instant::now() + wait;
        while rt.obstacles_seq().is_none_or(|q| q < seq) {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            let _ = o
                .listener()
                .timed_wait(|_| {}, left.min(Duration::from_millis(50)));
            o.for_each(|set| {
                rt.on_obstacles(set, monotonic_ns());
            })?;
        }
        Ok(())
    }
}

/// Loop timing split, allocated once and recorded while capacity lasts: the state
/// hop (controller wake − `State.stamp_ns`) and the residence outside the solve
/// (input send − wake − solve time).
struct LoopTiming {
    cap: usize,
    state_hop_us: Vec<f64>,
    residence_us: Vec<f64>,
}

impl LoopTiming {
    fn new(cap: usize) -> Self {
        LoopTiming {
            cap,
            state_hop_us: Vec::with_capacity(cap),
            residence_us: Vec::with_capacity(cap),
        }
    }

    fn note(&mut self, state_stamp_ns: u64, t_wake: u64, input_stamp_ns: u64, solve_ns: u64) {
        if self.state_hop_us.len() < self.cap && state_stamp_ns != 0 && state_stamp_ns <= t_wake {
            self.state_hop_us
                .push((t_wake - state_stamp_ns) as f64 * 1e-3);
            let stay = input_stamp_ns.saturating_sub(t_wake);
            self.residence_us
                .push(stay.saturating_sub(solve_ns) as f64 * 1e-3);
        }
    }
}

/// The controller process: designs the controller for the scenario, serves it until the
/// plant's final state was answered or SIGINT/SIGTERM, and writes `controller.csv` and
/// `controller_summary.json` into the output dir.
pub fn run(opts: &RunOptions) -> Result<()> {
    let path = &opts.scenario;
    let s = Scenario::load(path)?;
    let prefix = opts
        .prefix
        .clone()
        .unwrap_or_else(|| format!("tmpc/{}", s.name()));
    let out = opts.out.clone().unwrap_or_else(|| s.output_dir());
    std::fs::create_dir_all(&out).with_context(|| format!("create {}", out.display()))?;
    let (_, nu, ny) = s.plant.dims();
    let token = RunToken::from_env()?;
    let mut rt = Runtime::new(&s)?;
    rt.set_token(token);
    if let Some(b) = opts.budget_ms {
        if !(b.is_finite() && b > 0.0) {
            bail!("--budget-ms: {b} must be > 0");
        }
        rt.set_budget(Duration::from_secs_f64(b * 1e-3));
    }
    tracing::info!(scenario = %path.display(), %prefix, run_token = token.is_set(), budget_ms = rt.budget().as_secs_f64() * 1e3, "controller designed");
    apply_realtime(&opts.realtime);
    let _pm_qos = (s.run.mode == RunMode::Realtime && opts.realtime.pm_qos)
        .then(hold_pm_qos)
        .flatten();

    let ports = Ports::open(&prefix, rt.has_sensor())?;
    let ws = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("create waitset: {e:?}"))?;
    let _guards = ports.attach(&ws)?;

    let csv_path = out.join("controller.csv");
    let clearance = rt.controller().clearance_step().is_some();
    let mut extra = ExtraColumns::new(rt.escape().columns(), rt.controller().estimate_dims());
    let mut rec =
        Recorder::with_columns(RowFile::create(&csv_path)?, ny, nu, clearance, &extra.names)?;
    std::fs::write(out.join(".ready-controller"), b"ready\n").context("write ready file")?;
    tracing::info!("ready");

    let cap = (s.run.duration_s / s.controller.ts) as usize + 16;
    let mut timing = LoopTiming::new(cap);
    let mut progress = Progress::new(out.join("progress.txt"), s.controller.target.len());
    let lockstep = s.run.mode == RunMode::Lockstep;
    serve(
        &mut rt,
        &ports,
        &ws,
        &mut rec,
        &mut extra,
        &mut progress,
        &mut timing,
        lockstep,
    )?;
    rec.flush()?;
    write_summary(&out, &rt, &timing)
}

/// The service loop: returns when the plant's final state was answered or on SIGINT/SIGTERM.
fn serve(
    rt: &mut Runtime,
    ports: &Ports,
    ws: &WaitSet<ipc::Service>,
    rec: &mut Recorder<RowFile>,
    extra: &mut ExtraColumns,
    progress: &mut Progress,
    timing: &mut LoopTiming,
    lockstep: bool,
) -> Result<()> {
    let obstacle_wait = if lockstep {
        Duration::from_secs(2)
    } else {
        Duration::ZERO
    };
    let mut finished = false;
    while !finished {
        let r = ws.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(200),
        );
        match r {
            Ok(WaitSetRunResult::TerminationRequest) => {
                tracing::info!("termination requested");
                break;
            }
            Ok(WaitSetRunResult::Interrupt) if ports.terminated() => {
                tracing::info!("termination requested");
                break;
            }
            Ok(_) => {}
            Err(e) => bail!("waitset: {e:?}"),
        }
        ports.state_rx.drain_events();
        ports.sp_rx.drain_events();
        ports.sp_rx.for_each(|sp| {
            rt.on_setpoint(sp, monotonic_ns());
        })?;
        // Every pending state is screened (rejections counted); the newest admitted is
        // taken. iceoryx2 queues each publisher's samples apart, so a stray publisher
        // cannot push the plant's state out, only add its own to the screening.
        let now = monotonic_ns();
        let mut chosen: Option<(State, Admission)> = None;
        ports.state_rx.for_each(|st| {
            if let Ok(adm) = rt.admit_state(st, now) {
                chosen = Some((*st, adm));
            }
        })?;
        if let Some((st, adm)) = &chosen {
            rt.accept_state(st, *adm, now);
        }
        // Sets after states: a set is taken only for a state that was accepted.
        if let Some(o) = &ports.obs_rx {
            o.drain_events();
            o.for_each(|set| {
                rt.on_obstacles(set, monotonic_ns());
            })?;
        }
        let Some((st, adm)) = chosen else {
            continue;
        };
        let t_wake = now;
        // Lockstep: the obstacle set for this very state must be used.
        if lockstep && adm != Admission::Duplicate {
            ports.await_obstacles(rt, st.seq, obstacle_wait)?;
        }
        finished = st.flags & State::FLAG_FINAL != 0;
        match rt.answer(&st, adm) {
            Answer::Fresh(mut input, mut tel) => {
                input.stamp_ns = monotonic_ns();
                ports.input_tx.send(&input)?;
                timing.note(st.stamp_ns, t_wake, input.stamp_ns, tel.solve_ns);
                tel.stamp_ns = monotonic_ns();
                ports.tel_tx.send(&tel)?;
                let clear = rt.controller().clearance_step();
                let t = st.t_sim_ns as f64 * 1e-9;
                let values = extra.fill(rt.escape().values(), rt.controller().estimate());
                rec.record_with(t, rt.last_staleness(), &input, &tel, clear, values)?;
                progress.update(&st, &tel, rt.counters());
            }
            Answer::Duplicate(mut input) => {
                input.stamp_ns = monotonic_ns();
                ports.input_tx.send(&input)?;
            }
        }
    }
    Ok(())
}

/// Writes `controller_summary.json` atomically, as every summary: the runtime's counters, the loop timing split
/// (the plant's percentile type, so both summaries read alike) and the QP counters.
fn write_summary(out: &Path, rt: &Runtime, timing: &LoopTiming) -> Result<()> {
    let c = *rt.counters();
    let mut summary = serde_json::to_value(c)?;
    if let Some(m) = summary.as_object_mut() {
        let state_hop = Percentiles::of(&timing.state_hop_us);
        let residence = Percentiles::of(&timing.residence_us);
        m.insert("state_hop_us".into(), serde_json::to_value(state_hop)?);
        m.insert("residence_us".into(), serde_json::to_value(residence)?);
        m.insert(
            "qp_counters".into(),
            serde_json::to_value(rt.controller().solver_counters())?,
        );
        if let Some(cc) = rt.controller().clearance_counters() {
            m.insert("clearance".into(), serde_json::to_value(cc)?);
        }
        m.insert(
            "stall".into(),
            serde_json::to_value(rt.escape().stall_report())?,
        );
        if let Some(e) = rt.escape().escape_report() {
            m.insert("escape".into(), serde_json::to_value(e)?);
        }
    }
    // The error names the file.
    let text = serde_json::to_string_pretty(&summary)? + "\n";
    common::record::write_atomic(&out.join("controller_summary.json"), text.as_bytes())?;
    tracing::info!(?c, "controller done");
    Ok(())
}

/// A once-per-second progress line for the supervisor (`progress.txt`).
struct Progress {
    path: PathBuf,
    last: Instant,
    solve_us: Vec<f64>,
    sorted: Vec<f64>,
    ny: usize,
}

impl Progress {
    fn new(path: PathBuf, ny: usize) -> Self {
        Progress {
            path,
            last: Instant::now(),
            solve_us: Vec::with_capacity(1024),
            sorted: Vec::with_capacity(1024),
            ny,
        }
    }

    fn update(&mut self, st: &State, tel: &common::Telemetry, c: &Counters) {
        if self.solve_us.len() == 1024 {
            self.solve_us.remove(0);
        }
        self.solve_us.push(tel.solve_ns as f64 * 1e-3);
        if self.last.elapsed() < Duration::from_secs(1) {
            return;
        }
        self.last = Instant::now();
        self.sorted.clear();
        self.sorted.extend_from_slice(&self.solve_us);
        stats::sort_samples(&mut self.sorted);
        let p99 = stats::percentile(&self.sorted, 99.0).unwrap_or(f64::NAN);
        let ny = self.ny.min(tel.ny as usize);
        let err: f64 = (0..ny)
            .map(|i| (tel.y_a[i] - tel.target[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let line = format!(
            "t={:7.2}s  |y_a-y_t|={:.3}  obstacles={:2}  solve p99={:6.0}us  fallbacks={} safe_stops={} x0=[{:.2},{:.2}]",
            st.t_sim_ns as f64 * 1e-9,
            err,
            tel.n_obstacles,
            p99,
            c.fallbacks,
            c.safe_stops,
            st.x[0],
            st.x[1],
        );
        let _ = std::fs::write(&self.path, line);
    }
}
