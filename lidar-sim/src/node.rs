//! The lidar-sim process loop (protocol: `docs/plant-contract.md`).
//!
//! * Subscribes to `<prefix>/state`, publishes `<prefix>/obstacles` tagged with the sequence
//!   number of the state it was sensed at.
//! * **Lockstep:** every state received is answered at once (woken by the state event). A
//!   re-published duplicate of the last state gets the same set again (cached, fresh stamp).
//! * **Realtime:** a `CLOCK_MONOTONIC` timerfd at `sensor.rate_hz` in the same WaitSet; each
//!   tick scans from the newest state received (a tick with no new state re-sends the cached
//!   set of that state).
//! * Answers only states carrying the run token (`RunOptions::token`) and stamps it
//!   into every set.
//! * Ends on a state with [`State::FLAG_FINAL`] (after answering it) or on SIGINT/SIGTERM;
//!   any other interruption of the wait (a pause with SIGSTOP/SIGCONT) continues.
//! * Refuses to start while a live sensor node of the same prefix exists.
//! * Records `obstacles.csv` and `lidar_summary.json` through [`Responder`].

use std::path::PathBuf;

use anyhow::{Result, anyhow, bail};
use common::msg::State;
use common::rt::TimerFd;
use common::scenario::{RunMode, Scenario};
use common::token::RunToken;
use common::topics::{ObstacleTopic, Receiver, Sender, StateTopic, create_node, node_alive};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;

use crate::responder::{Responder, RunSummary};

/// Where and how to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Service prefix (`tmpc/<scenario name>` by default in the binary).
    pub prefix: String,
    /// Output directory for `obstacles.csv` and `lidar_summary.json`.
    pub out_dir: PathBuf,
    /// iceoryx2 node name.
    pub node_name: String,
    /// The run token (from `TMPC_RUN_TOKEN`; [`RunToken::NONE`] admits every state).
    pub token: RunToken,
}

/// Runs the lidar process until a FINAL state or SIGINT/SIGTERM; writes the records.
pub fn run(scenario: &Scenario, opts: &RunOptions) -> Result<RunSummary> {
    // The node first: it installs the SIGINT/SIGTERM handlers, so once `obstacles.csv`
    // exists a termination request is always handled cleanly.
    // One sensor per prefix: a second one would answer the same states.
    if node_alive(&opts.node_name) {
        bail!(
            "another lidar-sim is running on prefix `{}` (live iceoryx2 node `{}`); refusing to start",
            opts.prefix,
            opts.node_name
        );
    }
    let node = create_node(&opts.node_name)?;
    // The first termination check installs iceoryx2's SIGINT/SIGTERM handlers.
    if node.wait(std::time::Duration::ZERO).is_err() {
        bail!("terminated during start-up");
    }
    let mut responder = Responder::new(scenario, &opts.out_dir)?;
    responder.set_token(opts.token);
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
            Ok(WaitSetRunResult::TerminationRequest) => {
                tracing::info!("signal received, stopping");
                break;
            }
            Ok(WaitSetRunResult::Interrupt) if node.wait(std::time::Duration::ZERO).is_err() => {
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
        p50_us = summary.scan_time.map(|t| t.p50_us),
        p99_us = summary.scan_time.map(|t| t.p99_us),
        "lidar finished"
    );
    match failure {
        Some(e) => Err(e),
        None => Ok(summary),
    }
}

/// Answers `s` (if it has a valid position) and publishes the set.
fn publish(obstacles: &Sender<ObstacleTopic>, responder: &mut Responder, s: &State) -> Result<()> {
    if let Some(set) = responder.answer(s)? {
        obstacles.send(&set)?;
    }
    Ok(())
}

/// Takes every pending state: lockstep answers each one, realtime keeps the newest of this
/// run for the next tick. Returns true if a FINAL state was among them.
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
        if !responder.admit(s) {
            return;
        }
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
