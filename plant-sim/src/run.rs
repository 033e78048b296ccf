//! The lockstep process loop, written against a [`Link`] so that it runs both
//! over iceoryx2 ([`crate::node`]) and in-process (tests, benches).
//!
//! The protocol (`docs/plant-contract.md`, §4), for k = 0, 1, …:
//! 1. publish state k (measured), `t_sim_ns = k·Ts`;
//! 2. wait for an admitted Input with `seq == k` ([`crate::gate`]: this run's token, the
//!    awaited seq, well-formed; older seqs are ignored and counted as stale, foreign and
//!    malformed ones are discarded and counted without ending the wait),
//!    re-publishing state k every [`LockstepConfig::republish`] while waiting; the wait is
//!    bounded by [`LockstepConfig::timeout`] (k = 0: [`LockstepConfig::first_timeout`]);
//!    on timeout count a miss and hold the last input (the failsafe after 3 misses);
//! 3. apply the input (ZOH), record sample k and the substeps, integrate to k+1.
//!
//! When k·Ts ≥ duration (or on SIGINT/SIGTERM) the final state is published with
//! [`State::FLAG_FINAL`] and recorded without an input.

use std::io::Write;
use std::time::{Duration, Instant};

use common::msg::{Input, State, monotonic_ns};
use common::token::RunToken;
use common::topics::ChannelError;

use crate::gate::{Awaited, Candidate, Discarded, InputGate, Keep, Pending, PublisherId};
use crate::record::{EndReason, TrajectoryWriter};
use crate::sim::{SimError, Simulator};

/// Why the process loop failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// iceoryx2 setup or transfer failed.
    #[error(transparent)]
    Channel(#[from] ChannelError),
    /// Writing the records failed.
    #[error("writing records: {0}")]
    Io(#[from] std::io::Error),
    /// The simulator could not be built.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The realtime timer could not be set up.
    #[error("timer: {0}")]
    Timer(#[from] common::rt::RtError),
    /// Another plant is already running under the same prefix.
    #[error(
        "another plant is already running on prefix `{prefix}` (live node `{node}`, pid {pid}); \
         one run per prefix: choose another --prefix or stop that run"
    )]
    PrefixInUse {
        /// The prefix.
        prefix: String,
        /// The live node's name.
        node: String,
        /// Its process id.
        pid: i32,
    },
    /// Anything else (waitset), with context.
    #[error("{0}")]
    Other(String),
}

/// What a [`Link::wait`] woke up for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Something may have arrived (or the timeout passed): drain and check.
    Ready,
    /// SIGINT / SIGTERM.
    Terminate,
}

/// The plant's side of the channels.
pub trait Link {
    /// Stamps (`stamp_ns`) and publishes a state, waking its listeners.
    fn publish(&mut self, s: &mut State) -> Result<(), RunError>;
    /// Blocks at most `timeout` for inputs.
    fn wait(&mut self, timeout: Duration) -> Result<Wake, RunError>;
    /// Calls `f` on every pending input, oldest first.
    fn drain(&mut self, f: &mut dyn FnMut(&Input)) -> Result<(), RunError>;
    /// [`Link::drain`] with each input's publisher; links that cannot tell report 0.
    fn drain_from(&mut self, f: &mut dyn FnMut(&Input, PublisherId)) -> Result<(), RunError> {
        self.drain(&mut |i| f(i, 0))
    }
    /// Whether SIGINT/SIGTERM arrived (checked once per step, since a fast
    /// controller may answer before the loop ever blocks in [`Link::wait`]).
    fn terminate_requested(&mut self) -> bool {
        false
    }
    /// Whether the controller process is alive (iceoryx2 dead-node detection).
    /// A dead controller is not waited for: the step is a miss at once, so the
    /// plant holds its safe input and keeps simulating at full speed.
    fn peer_alive(&mut self) -> bool {
        true
    }
}

/// Lockstep timing.
#[derive(Debug, Clone, Copy)]
pub struct LockstepConfig {
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Wait limit per step.
    pub timeout: Duration,
    /// Wait limit for k = 0 (start-up).
    pub first_timeout: Duration,
    /// Re-publication period of the awaited state.
    pub republish: Duration,
    /// The run token: stamped into every state; only inputs it admits are applied.
    pub token: RunToken,
}

impl LockstepConfig {
    /// Protocol defaults: the scenario's timeout, ≥ 10 s for k = 0, re-publish every 100 ms.
    pub fn new(duration_s: f64, timeout_ms: f64) -> Self {
        let timeout = Duration::from_secs_f64((timeout_ms.max(0.0)) * 1e-3);
        LockstepConfig {
            duration_s,
            timeout,
            first_timeout: timeout.max(Duration::from_secs(10)),
            republish: Duration::from_millis(100),
            token: RunToken::NONE,
        }
    }
}

/// What a loop observed, besides the simulator's counters.
#[derive(Debug, Clone, Default)]
pub struct LoopStats {
    /// Why the run ended (`None` while running).
    pub end: Option<EndReason>,
    /// Inputs received (all seqs).
    pub inputs_received: u64,
    /// Inputs older than the awaited seq (lockstep).
    pub stale_inputs: u64,
    /// State re-publications (lockstep).
    pub republished: u64,
    /// Late timer expirations (realtime).
    pub overruns: u64,
    /// Loop latency of every received input, µs.
    pub latency_us: Vec<f64>,
    /// Last hop of every received input (plant receive − `Input.stamp_ns`), µs.
    pub input_hop_us: Vec<f64>,
    /// Tick lateness against the grid, µs (realtime).
    pub jitter_us: Vec<f64>,
    /// The divergence, if the state blew up.
    pub diverged: Option<String>,
    /// Whether the controller was detected dead (dead-node detection) at some point.
    pub controller_dead_reported: bool,
    /// Inputs discarded by the gate, by kind.
    pub discarded: Discarded,
    /// Changes of the publisher whose inputs were applied.
    pub publisher_changes: u64,
}

/// Number of samples of a run: the first k with k·Ts ≥ duration.
pub fn total_steps(duration_s: f64, ts: f64) -> u64 {
    let n = duration_s / ts;
    // Tolerate rounding: 15.0 / 0.25 must be exactly 60 steps.
    let r = n.round();
    if (n - r).abs() < 1e-9 * n.max(1.0) {
        r as u64
    } else {
        n.ceil() as u64
    }
}

/// The state message for the simulator's current sample (measured state), stamped with the run token.
pub(crate) fn state_msg(sim: &mut Simulator, buf: &mut [f64], token: RunToken) -> State {
    sim.measure(buf);
    let t_ns = (sim.k() as f64 * sim.ts() * 1e9).round() as u64;
    let mut s = State::new(sim.k(), t_ns, buf);
    s.token = token.value();
    s
}

/// Latency (µs) of an input received now, if its echo stamp is usable.
pub(crate) fn latency_now_us(inp: &Input) -> Option<f64> {
    let now = monotonic_ns();
    (inp.state_stamp_ns != 0 && inp.state_stamp_ns <= now)
        .then(|| (now - inp.state_stamp_ns) as f64 * 1e-3)
}

/// Records the loop latency and the input hop of a received input; returns the latency.
pub(crate) fn note_input(stats: &mut LoopStats, inp: &Input) -> Option<f64> {
    let now = monotonic_ns();
    if inp.stamp_ns != 0 && inp.stamp_ns <= now {
        stats.input_hop_us.push((now - inp.stamp_ns) as f64 * 1e-3);
    }
    let lat = latency_now_us(inp);
    if let Some(l) = lat {
        stats.latency_us.push(l);
    }
    lat
}

/// Classifies a received input, records the timing of admitted ones and offers it to `pending`.
pub(crate) fn receive(
    gate: &mut InputGate,
    pending: &mut Pending,
    stats: &mut LoopStats,
    inp: &Input,
    from: PublisherId,
    awaited: Awaited,
    keep: Keep,
) {
    stats.inputs_received += 1;
    let v = gate.classify(inp, from, awaited);
    let latency_us = if v == crate::gate::Verdict::Foreign {
        None
    } else {
        note_input(stats, inp)
    };
    if v == crate::gate::Verdict::Stale {
        stats.stale_inputs += 1;
    }
    let c = Candidate {
        input: *inp,
        latency_us,
        from,
    };
    pending.offer(gate, v, c, keep);
}

/// Records sample k with its input, integrates to k+1 recording the substeps.
/// Returns `false` (and sets `stats.diverged`) if the state blew up.
pub(crate) fn record_and_advance<W: Write>(
    sim: &mut Simulator,
    rec: &mut TrajectoryWriter<W>,
    input_seq: Option<u64>,
    flags: u32,
    latency_us: Option<f64>,
    stats: &mut LoopStats,
) -> Result<bool, RunError> {
    let k = sim.k();
    let u = sim.input().to_vec();
    rec.row(
        sim.t(),
        "sample",
        k,
        sim.state(),
        Some(&u),
        input_seq,
        flags,
        latency_us,
    )?;
    let mut io_err = None;
    let res = sim.advance(|_, t, x| {
        if io_err.is_none()
            && let Err(e) = rec.row(t, "sub", k, x, Some(&u), input_seq, flags, None)
        {
            io_err = Some(e);
        }
    });
    if let Some(e) = io_err {
        return Err(e.into());
    }
    // One write per sample: after a crash the records up to the fault are complete.
    rec.flush()?;
    match res {
        Ok(()) => Ok(true),
        Err(e) => {
            tracing::error!("{e}");
            stats.diverged = Some(e.to_string());
            Ok(false)
        }
    }
}

/// Publishes and records the final state.
pub(crate) fn finish<L: Link, W: Write>(
    sim: &mut Simulator,
    link: &mut L,
    rec: &mut TrajectoryWriter<W>,
    buf: &mut [f64],
    token: RunToken,
) -> Result<(), RunError> {
    let mut s = state_msg(sim, buf, token);
    s.flags |= State::FLAG_FINAL;
    rec.row(sim.t(), "sample", sim.k(), sim.state(), None, None, 0, None)?;
    rec.flush()?;
    link.publish(&mut s)
}

/// Runs the lockstep loop to the end (duration, signal or divergence).
pub fn run_lockstep<L: Link, W: Write>(
    sim: &mut Simulator,
    link: &mut L,
    rec: &mut TrajectoryWriter<W>,
    cfg: &LockstepConfig,
) -> Result<LoopStats, RunError> {
    let n_steps = total_steps(cfg.duration_s, sim.ts());
    let mut stats = LoopStats::default();
    let mut buf = vec![0.0; sim.nx()];
    let mut gate = InputGate::new(cfg.token, sim.nu());
    let mut pending = Pending::default();
    let mut controller_dead = false;
    loop {
        let k = sim.k();
        if k >= n_steps {
            stats.end = Some(EndReason::Duration);
            break;
        }
        let mut msg = state_msg(sim, &mut buf, cfg.token);
        link.publish(&mut msg)?;
        let start = Instant::now();
        let limit = if k == 0 {
            cfg.first_timeout
        } else {
            cfg.timeout
        };
        let deadline = start + limit;
        // A controller known dead is checked at once instead of after the first re-publication.
        let mut next_rep = if controller_dead {
            start
        } else {
            start + cfg.republish
        };
        let mut terminate = false;
        loop {
            link.drain_from(&mut |inp: &Input, from| {
                let awaited = Awaited::Exactly(k);
                receive(
                    &mut gate,
                    &mut pending,
                    &mut stats,
                    inp,
                    from,
                    awaited,
                    Keep::First,
                );
            })?;
            if pending.settled() {
                if controller_dead {
                    tracing::info!(k, "controller is back");
                    controller_dead = false;
                }
                break;
            }
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            if now >= next_rep {
                if stats.inputs_received > 0 && !link.peer_alive() {
                    controller_dead = true;
                    break;
                }
                msg.flags = 0;
                link.publish(&mut msg)?;
                stats.republished += 1;
                next_rep += cfg.republish;
            }
            let wake_at = deadline.min(next_rep);
            if link.wait(wake_at.saturating_duration_since(Instant::now()))? == Wake::Terminate {
                terminate = true;
                break;
            }
        }
        if terminate || link.terminate_requested() {
            stats.end = Some(EndReason::Signal);
            break;
        }
        let (flags, input_seq, lat) = match pending.decide(sim, &mut gate) {
            Some((fl, seq, lat)) => (fl, Some(seq), lat),
            None => {
                if controller_dead {
                    if !stats.controller_dead_reported {
                        tracing::warn!(k, "controller process is dead; applying the failsafe");
                        stats.controller_dead_reported = true;
                    }
                } else {
                    tracing::warn!(k, "no input for state {k} within {limit:?}; holding");
                }
                (sim.miss() | pending.miss_flags(), None, None)
            }
        };
        if !record_and_advance(sim, rec, input_seq, flags, lat, &mut stats)? {
            stats.end = Some(EndReason::Diverged);
            break;
        }
    }
    stats.discarded = gate.discarded();
    stats.publisher_changes = gate.publisher_changes();
    finish(sim, link, rec, &mut buf, cfg.token)?;
    Ok(stats)
}
