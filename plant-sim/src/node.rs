//! The iceoryx2 wiring: the [`Link`] over `common::topics`, the realtime loop on
//! a timerfd, and [`run`], the whole process minus argument parsing.
//!
//! # Realtime mode
//! A `CLOCK_MONOTONIC` timerfd on an absolute grid t₀ + j·Ts is attached to a
//! WaitSet next to the input listener (iceoryx2's own `attach_interval` has only
//! 1 ms resolution). State 0 is published at t₀. On tick j the plant applies the
//! newest admitted input that has arrived ([`crate::gate`]: this run's token, a seq
//! newer than the last applied one and not newer than the published state, well-formed;
//! none → a miss, the previous one held, the failsafe after 3 misses), integrates
//! x(j−1) → x(j) and publishes state j. After 3 misses in a row the controller's node is
//! checked (at most every 100 ms): a dead controller is logged once and recorded
//! (`controller_lost`), as in lockstep. So an input that answers state j−1 within Ts acts on the interval
//! [j−1, j) exactly as in lockstep; one that comes later acts one interval late.
//! Latency *within* a sample is not modelled as dead time. If the plant wakes more
//! than one period late, it catches up (one step per expiration, publishing only
//! the last state) and counts the extra expirations as overruns. Tick lateness
//! against the grid is recorded as jitter.

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use common::Scenario;
use common::msg::{Input, State, monotonic_ns};
use common::record::{RowFile, write_atomic};
use common::rt::TimerFd;
use common::scenario::{ModelKind, RunMode};
use common::stats::Percentiles;
use common::token::RunToken;
use common::topics::{
    InputTopic, Receiver, Sender, StateTopic, create_node, node_alive, node_name,
};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;

use crate::gate::{Awaited, InputGate, Keep, Pending, PublisherId};
use crate::record::{EndReason, PlantSummary, TrajectoryWriter};
use crate::run::{
    Link, LockstepConfig, LoopStats, RunError, Wake, finish, receive, record_and_advance,
    run_lockstep, state_msg, total_steps,
};
use crate::sim::{MISSES_BEFORE_SAFE, Simulator};

/// The plant's ports: node, state sender, input receiver.
pub struct Ports {
    node: Node<ipc::Service>,
    state: Sender<StateTopic>,
    input: Receiver<InputTopic>,
    controller_node: String,
}

impl Ports {
    /// Opens the plant's services under `prefix`. Refuses ([`RunError::PrefixInUse`])
    /// if another plant node of this prefix is alive: one run per prefix, since two
    /// plants would answer each other's controllers and end each other's runs.
    pub fn open(prefix: &str) -> Result<Self, RunError> {
        let name = node_name("plant", prefix);
        let node = create_node(&name)?;
        if let Some(pid) = other_alive_node(&node, &name) {
            return Err(RunError::PrefixInUse {
                prefix: prefix.to_string(),
                node: name,
                pid,
            });
        }
        // iceoryx2 installs its SIGINT/SIGTERM handlers lazily, on the first
        // termination check: do it now, before anything is published, so an early
        // signal is caught instead of killing the process with unflushed records.
        if node.wait(Duration::ZERO).is_err() {
            return Err(RunError::Other("terminated during start-up".into()));
        }
        let state = Sender::<StateTopic>::open(&node, prefix)?;
        let input = Receiver::<InputTopic>::open(&node, prefix)?;
        Ok(Ports {
            node,
            state,
            input,
            controller_node: node_name("controller", prefix),
        })
    }

    fn terminated(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }
}

/// The pid of an alive node named `name` other than `own`, if any. Checked after
/// creating `own`, so of two plants started at once at least one sees the other.
fn other_alive_node(own: &Node<ipc::Service>, name: &str) -> Option<i32> {
    let mut found = None;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Alive(view) = &state
            && view.id() != own.id()
            && let Some(d) = view.details()
            && d.name().as_str() == name
        {
            found = Some(d.process_id().value());
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    found
}

struct IpcLink<'a, 'w, 'g> {
    ports: &'a Ports,
    ws: &'w WaitSet<ipc::Service>,
    guard: &'a WaitSetGuard<'w, 'g, ipc::Service>,
}

impl Link for IpcLink<'_, '_, '_> {
    fn publish(&mut self, s: &mut State) -> Result<(), RunError> {
        s.stamp_ns = monotonic_ns();
        Ok(self.ports.state.send(s)?)
    }

    fn wait(&mut self, timeout: Duration) -> Result<Wake, RunError> {
        let input = &self.ports.input;
        let guard = self.guard;
        let r = self
            .ws
            .wait_and_process_once_with_timeout(
                |id| {
                    if id.has_event_from(guard) {
                        input.drain_events();
                    }
                    CallbackProgression::Continue
                },
                timeout,
            )
            .map_err(|e| RunError::Other(format!("waitset: {e:?}")))?;
        Ok(match r {
            WaitSetRunResult::TerminationRequest => Wake::Terminate,
            WaitSetRunResult::Interrupt if self.ports.terminated() => Wake::Terminate,
            _ => Wake::Ready,
        })
    }

    fn drain(&mut self, f: &mut dyn FnMut(&Input)) -> Result<(), RunError> {
        self.ports.input.for_each(|i| f(i))?;
        Ok(())
    }

    fn drain_from(&mut self, f: &mut dyn FnMut(&Input, PublisherId)) -> Result<(), RunError> {
        self.ports.input.for_each_from(|i, from| f(i, from))?;
        Ok(())
    }

    fn terminate_requested(&mut self) -> bool {
        self.ports.terminated()
    }

    fn peer_alive(&mut self) -> bool {
        node_alive(&self.ports.controller_node)
    }
}

fn new_waitset() -> Result<WaitSet<ipc::Service>, RunError> {
    WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| RunError::Other(format!("create waitset: {e:?}")))
}

/// Attaches the input listener of `ports` to `ws`.
fn attach_input<'w, 'p>(
    ws: &'w WaitSet<ipc::Service>,
    ports: &'p Ports,
) -> Result<WaitSetGuard<'w, 'p, ipc::Service>, RunError> {
    ws.attach_notification(ports.input.listener())
        .map_err(|e| RunError::Other(format!("attach input listener: {e:?}")))
}

/// Lockstep over iceoryx2.
pub fn lockstep_ipc<W: Write>(
    sim: &mut Simulator,
    ports: &Ports,
    rec: &mut TrajectoryWriter<W>,
    cfg: &LockstepConfig,
) -> Result<LoopStats, RunError> {
    let ws = new_waitset()?;
    let guard = attach_input(&ws, ports)?;
    let mut link = IpcLink {
        ports,
        ws: &ws,
        guard: &guard,
    };
    run_lockstep(sim, &mut link, rec, cfg)
}

/// Realtime: tells a dead controller from a slow one after [`MISSES_BEFORE_SAFE`]
/// misses in a row, checking its node at most every [`LostWatch::PERIOD`].
#[derive(Debug, Default)]
struct LostWatch {
    misses_in_row: u32,
    next_check: Option<Instant>,
    dead: bool,
}

impl LostWatch {
    const PERIOD: Duration = Duration::from_millis(100);

    fn answered(&mut self, k: u64) {
        self.misses_in_row = 0;
        if self.dead {
            tracing::info!(k, "controller is back");
            self.dead = false;
        }
    }

    fn missed(&mut self, k: u64, link: &mut impl Link, stats: &mut LoopStats) {
        self.misses_in_row = self.misses_in_row.saturating_add(1);
        let now = Instant::now();
        if self.dead
            || self.misses_in_row < MISSES_BEFORE_SAFE
            || stats.inputs_received == 0
            || self.next_check.is_some_and(|t| now < t)
        {
            return;
        }
        self.next_check = Some(now + Self::PERIOD);
        if !link.peer_alive() {
            self.dead = true;
            if !stats.controller_dead_reported {
                tracing::warn!(k, "controller process is dead; applying the failsafe");
                stats.controller_dead_reported = true;
            }
        }
    }
}

/// Realtime over iceoryx2 (see the module docs).
pub fn realtime_ipc<W: Write>(
    sim: &mut Simulator,
    ports: &Ports,
    rec: &mut TrajectoryWriter<W>,
    duration_s: f64,
    token: RunToken,
) -> Result<LoopStats, RunError> {
    let n_steps = total_steps(duration_s, sim.ts());
    let period_ns = ((sim.ts() * 1e9).round() as u64).max(1);
    let mut stats = LoopStats::default();
    let mut buf = vec![0.0; sim.nx()];
    let mut gate = InputGate::new(token, sim.nu());
    let mut pending = Pending::default();
    let mut last_applied: Option<u64> = None;
    let mut watch = LostWatch::default();
    let ws = new_waitset()?;
    let in_guard = attach_input(&ws, ports)?;
    let mut link = IpcLink {
        ports,
        ws: &ws,
        guard: &in_guard,
    };
    let mut msg = state_msg(sim, &mut buf, token);
    link.publish(&mut msg)?;
    let t0 = msg.stamp_ns;
    let timer = TimerFd::absolute(t0 + period_ns, period_ns)?;
    let tick_guard = ws
        .attach_notification(&timer)
        .map_err(|e| RunError::Other(format!("attach timerfd: {e:?}")))?;
    let mut expirations: u64 = 0;
    'outer: while sim.k() < n_steps {
        let mut ticks = 0u64;
        let mut inputs = false;
        let r = ws
            .wait_and_process_once(|id| {
                if id.has_event_from(&in_guard) {
                    ports.input.drain_events();
                    inputs = true;
                }
                if id.has_event_from(&tick_guard) {
                    ticks += timer.read();
                }
                CallbackProgression::Continue
            })
            .map_err(|e| RunError::Other(format!("waitset: {e:?}")))?;
        match r {
            WaitSetRunResult::TerminationRequest => {
                stats.end = Some(EndReason::Signal);
                break;
            }
            WaitSetRunResult::Interrupt if ports.terminated() => {
                stats.end = Some(EndReason::Signal);
                break;
            }
            _ => {}
        }
        if inputs {
            let awaited = Awaited::Range {
                after: last_applied,
                upto: sim.k(),
            };
            ports.input.for_each_from(|inp, from| {
                receive(
                    &mut gate,
                    &mut pending,
                    &mut stats,
                    inp,
                    from,
                    awaited,
                    Keep::Newest,
                );
            })?;
        }
        if ticks == 0 {
            continue;
        }
        expirations += ticks;
        let now = monotonic_ns();
        let grid = t0 + expirations * period_ns;
        stats.jitter_us.push(now.saturating_sub(grid) as f64 * 1e-3);
        stats.overruns += ticks - 1;
        for _ in 0..ticks {
            let k = sim.k();
            let (flags, input_seq, lat) = match pending.decide(sim, &mut gate) {
                Some((fl, seq, lat)) => {
                    last_applied = Some(seq);
                    watch.answered(k);
                    (fl, Some(seq), lat)
                }
                None => {
                    watch.missed(k, &mut link, &mut stats);
                    (sim.miss() | pending.miss_flags(), None, None)
                }
            };
            if !record_and_advance(sim, rec, input_seq, flags, lat, &mut stats)? {
                stats.end = Some(EndReason::Diverged);
                break 'outer;
            }
            if sim.k() >= n_steps {
                break 'outer;
            }
        }
        let mut msg = state_msg(sim, &mut buf, token);
        link.publish(&mut msg)?;
    }
    if stats.end.is_none() {
        stats.end = Some(EndReason::Duration);
    }
    stats.discarded = gate.discarded();
    stats.publisher_changes = gate.publisher_changes();
    drop(tick_guard);
    finish(sim, &mut link, rec, &mut buf, token)?;
    Ok(stats)
}

/// Where and under which prefix the process runs.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Service prefix.
    pub prefix: String,
    /// Output folder for `trajectory.csv` and `plant_summary.json`.
    pub out_dir: PathBuf,
    /// The run token (from `TMPC_RUN_TOKEN`; [`RunToken::NONE`] when unsupervised).
    pub token: RunToken,
}

impl RunOptions {
    /// Protocol defaults: prefix `tmpc/<scenario name>`, output `Scenario::output_dir()`.
    pub fn defaults(sc: &Scenario) -> Self {
        RunOptions {
            prefix: format!("tmpc/{}", sc.name()),
            out_dir: sc.output_dir(),
            token: RunToken::NONE,
        }
    }
}

fn model_name(k: ModelKind) -> &'static str {
    match k {
        ModelKind::BallPlate => "ball_plate",
        ModelKind::Quadrotor => "quadrotor",
        ModelKind::Linear => "linear",
    }
}

/// Builds the summary from the simulator and the loop statistics.
pub fn summarize(sc: &Scenario, sim: &Simulator, stats: &LoopStats) -> PlantSummary {
    PlantSummary {
        scenario: sc.name(),
        mode: match sc.run.mode {
            RunMode::Lockstep => "lockstep".into(),
            RunMode::Realtime => "realtime".into(),
        },
        model: model_name(sc.plant.model).into(),
        ts: sim.ts(),
        substeps: sim.substeps(),
        t_end: sim.t(),
        end: stats.end.unwrap_or(EndReason::Signal),
        counters: sim.counters(),
        inputs_received: stats.inputs_received,
        stale_inputs: stats.stale_inputs,
        republished: stats.republished,
        overruns: stats.overruns,
        jitter_us: Percentiles::of(&stats.jitter_us),
        latency_us: Percentiles::of(&stats.latency_us),
        input_hop_us: Percentiles::of(&stats.input_hop_us),
        controller_lost: stats.controller_dead_reported,
        discarded_inputs: stats.discarded,
        publisher_changes: stats.publisher_changes,
        final_state: sim.state().to_vec(),
    }
}

/// The plant process: opens the channels, runs the configured mode to the end and
/// writes `trajectory.csv` and `plant_summary.json` into `opts.out_dir`.
/// A diverged state ends the run early and is returned as an error after the records are written.
pub fn run(sc: &Scenario, opts: &RunOptions) -> Result<PlantSummary, RunError> {
    std::fs::create_dir_all(&opts.out_dir)
        .map_err(|e| RunError::Other(format!("cannot create {}: {e}", opts.out_dir.display())))?;
    let mut sim = Simulator::from_scenario(sc)?;
    // The prefix check comes first: a refused plant leaves the records alone.
    let ports = Ports::open(&opts.prefix)?;
    let file = RowFile::create(opts.out_dir.join("trajectory.csv"))?;
    let mut rec = TrajectoryWriter::new(file, sim.nx(), sim.nu())?;
    tracing::info!(
        prefix = %opts.prefix,
        out = %opts.out_dir.display(),
        mode = ?sc.run.mode,
        "plant-sim running {} ({} steps of {} s)",
        sc.name(),
        total_steps(sc.run.duration_s, sim.ts()),
        sim.ts()
    );
    let res = match sc.run.mode {
        RunMode::Lockstep => {
            let mut cfg = LockstepConfig::new(sc.run.duration_s, sc.run.lockstep_timeout_ms);
            cfg.token = opts.token;
            lockstep_ipc(&mut sim, &ports, &mut rec, &cfg)
        }
        RunMode::Realtime => {
            realtime_ipc(&mut sim, &ports, &mut rec, sc.run.duration_s, opts.token)
        }
    };
    let flushed = rec.flush();
    let stats = match res {
        Ok(s) => s,
        Err(e) => {
            // Still leave a summary of what happened before the failure.
            let st = LoopStats {
                end: Some(EndReason::Signal),
                ..Default::default()
            };
            let s = summarize(sc, &sim, &st);
            let _ = write_atomic(
                &opts.out_dir.join("plant_summary.json"),
                s.to_json().as_bytes(),
            );
            return Err(e);
        }
    };
    flushed?;
    let summary = summarize(sc, &sim, &stats);
    write_atomic(
        &opts.out_dir.join("plant_summary.json"),
        summary.to_json().as_bytes(),
    )?;
    tracing::info!(
        steps = summary.counters.steps,
        misses = summary.counters.misses,
        saturations = summary.counters.saturations,
        rejections = summary.counters.rejections,
        end = ?summary.end,
        "plant-sim finished"
    );
    if let Some(d) = &stats.diverged {
        return Err(RunError::Other(format!("simulation diverged: {d}")));
    }
    Ok(summary)
}
