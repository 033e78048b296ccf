//! The controller service core: everything the controller process does per
//! message, without any IPC ([`crate::node`] only moves bytes).
//!
//! * **State** `k` → admitted ([`Runtime::admit_state`]: the run token, dimension,
//!   finiteness, `t_sim_ns = k·Ts`, the send stamp, and a sequence the plant's clock
//!   allows, see [`checks`]), accepted ([`Runtime::accept_state`]), then answered by one
//!   MPC [`Controller::step`] → an [`Input`] answering `k` plus [`Telemetry`]. A
//!   duplicate `k` (the lockstep plant re-publishes while it waits) gets the same
//!   answer again. A plant restart (seq 0 at t = 0) resets every per-run expectation.
//! * **Obstacle set** → admitted only with the run token, valid primitive by
//!   primitive, and for a state that was accepted; the first set for a state is the
//!   one used. In realtime its age `k − set.seq` is counted; past
//!   `controller.obstacle_staleness_limit` the step is a `safe_stop`: the terminal
//!   law u = u_a + K(x − x_a) about the last good artificial steady state.
//! * **Set-point** → validated against ny, projected onto the output box (see
//!   [`checks::OutputBox`]); replaces the target. The scenario's schedule applies by
//!   simulation time.
//!
//! Rejected data are counted by kind ([`Counters`]) and logged once per kind per
//! second (throttled).

pub mod checks;
mod counters;
#[cfg(test)]
mod tests;

use std::time::Duration;

use common::msg::{
    Input, InputStatus, MAX_OBSTACLES, MAX_OUTPUT, Obstacle, ObstacleSet, SetPoint, State,
    Telemetry,
};
use common::scenario::{RunMode, Scenario, SetpointChange};
use common::token::RunToken;

use crate::control::{Controller, Status};
use crate::design::DesignError;
use crate::escape::Escape;

pub use checks::{Admission, OutputBox, SETPOINT_LIMIT};

/// Time the realtime warm-up solve may take (before the loop starts).
const WARM_UP_BUDGET: Duration = Duration::from_secs(2);
pub use counters::{Counters, RejectKind, Rejection};
use counters::{LOG_OBSTACLES, LOG_SETPOINT, LOG_STATE, Throttle};

/// The answer to a state. Both variants live on the stack and are moved once
/// per step, so the size difference does not matter.
#[derive(Debug, Clone, Copy)]
#[allow(clippy::large_enum_variant)]
pub enum Answer {
    /// A new step was solved.
    Fresh(Input, Telemetry),
    /// The state was a duplicate of the last one answered: send this input again.
    Duplicate(Input),
}

/// The controller service core (IPC-free).
pub struct Runtime {
    ctrl: Controller,
    nx: usize,
    ny: usize,
    mode: RunMode,
    has_sensor: bool,
    budget: Duration,
    staleness_limit: u64,
    target: Vec<f64>,
    schedule: Vec<SetpointChange>,
    next_change: usize,
    obstacles: Vec<Obstacle>,
    obstacles_seq: Option<u64>,
    /// A set one sample ahead of the newest accepted state, held until that state is
    /// accepted (the sensor may answer a state before this loop took it).
    early_set: Option<ObstacleSet>,
    /// The input answering the last state answered.
    last: Option<(u64, Input)>,
    /// Sequence number and receive time (ns) of the last accepted state.
    accepted: Option<(u64, u64)>,
    /// A consecutive run of states rejected for their sequence alone: (last seq, length).
    chain: Option<(u64, u32)>,
    token: RunToken,
    /// Ts in ns.
    ts_ns: f64,
    /// The shortest time in which the plant advances one sample without an answer
    /// (Ts in realtime, the lockstep timeout in lockstep), ns, and the tolerance on it.
    advance_ns: f64,
    advance_tol_ns: f64,
    out_box: OutputBox,
    safe_u: Vec<f64>,
    /// `plant.safe_input`: the safe input before the first good step of a run.
    plant_safe_u: Vec<f64>,
    /// The artificial steady state x_a of the last good step (absolute), if any.
    safe_x: Vec<f64>,
    safe_x_valid: bool,
    /// Scratch of the safe stop: δx, δx_a (nx) and δu_a (nu).
    safe_dx: Vec<f64>,
    safe_dxa: Vec<f64>,
    safe_dua: Vec<f64>,
    /// Safe-stop input buffer.
    safe_cmd: Vec<f64>,
    /// Consecutive steps so far without a converged plan (see
    /// [`Counters::cut_streak_max`]).
    cut_streak: u64,
    counters: Counters,
    throttle: Throttle,
    flags: u32,
    last_stale: u64,
    /// Stall detection and detours: chooses the set-point the MPC is given.
    escape: Escape,
}

impl Runtime {
    /// Builds the controller for a validated scenario.
    pub fn new(s: &Scenario) -> Result<Runtime, DesignError> {
        let mut ctrl = Controller::from_scenario(s)?;
        if s.run.mode == RunMode::Realtime {
            // the take-off QP, solved before the first state (its cold solve would
            // not fit a realtime step); lockstep runs stay as they are
            ctrl.warm_up(&s.plant.x0, &s.controller.target, WARM_UP_BUDGET);
        }
        let escape = Escape::new(s, ctrl.design())?;
        let (nx, nu, ny) = s.plant.dims();
        // Realtime: the plant's timer advances it every Ts; a tick may be late by its
        // jitter, so one extra sample plus 2 ms is tolerated. Lockstep: the plant
        // advances without an answer only after its timeout (monotonic, same host).
        let (advance_ns, advance_tol_ns) = match s.run.mode {
            RunMode::Realtime => (s.controller.ts * 1e9, s.controller.ts * 1e9 + 2e6),
            RunMode::Lockstep => (s.run.lockstep_timeout_ms * 1e6, 2e6),
        };
        Ok(Runtime {
            nx,
            ny,
            mode: s.run.mode,
            has_sensor: s.sensor.is_some(),
            budget: Duration::from_secs_f64(s.controller.budget_s()),
            staleness_limit: s.controller.obstacle_staleness_limit,
            target: s.controller.target.clone(),
            schedule: s.controller.schedule.clone(),
            next_change: 0,
            obstacles: Vec::with_capacity(MAX_OBSTACLES),
            obstacles_seq: None,
            early_set: None,
            last: None,
            accepted: None,
            chain: None,
            token: RunToken::NONE,
            ts_ns: s.controller.ts * 1e9,
            advance_ns,
            advance_tol_ns,
            out_box: OutputBox::from_design(ctrl.design()),
            safe_u: s.plant.safe_input(),
            plant_safe_u: s.plant.safe_input(),
            safe_x: vec![0.0; nx],
            safe_x_valid: false,
            safe_dx: vec![0.0; nx],
            safe_dxa: vec![0.0; nx],
            safe_dua: vec![0.0; nu],
            safe_cmd: vec![0.0; nu],
            cut_streak: 0,
            counters: Counters::default(),
            throttle: Throttle::default(),
            flags: 0,
            last_stale: 0,
            escape,
            ctrl,
        })
    }

    /// The safe-stop input into `safe_cmd`: the terminal law of the paper about the
    /// last good artificial steady state, u = u_a + K(x − x_a), clamped to the input
    /// bounds; it holds the plant at x_a (the linear model's closed loop A + BK is
    /// stable) instead of leaving it open loop. Without a valid x_a or a finite state
    /// it is the steady input u_a (or `plant.safe_input` before the first step).
    fn safe_input(&mut self, x: &[f64]) {
        self.safe_cmd.copy_from_slice(&self.safe_u);
        if !self.safe_x_valid || x.len() != self.nx || !x.iter().all(|v| v.is_finite()) {
            return;
        }
        // The law works in deviations from (x_eq, u_eq): shift in, apply, shift out.
        let d = self.ctrl.design();
        for i in 0..self.nx {
            self.safe_dx[i] = x[i] - d.x_eq[i];
            self.safe_dxa[i] = self.safe_x[i] - d.x_eq[i];
        }
        for i in 0..self.safe_u.len() {
            self.safe_dua[i] = self.safe_u[i] - d.u_eq[i];
        }
        d.terminal_law(
            &self.safe_dx,
            &self.safe_dxa,
            &self.safe_dua,
            &mut self.safe_cmd,
        );
        for (u, ue) in self.safe_cmd.iter_mut().zip(d.u_eq.iter()) {
            *u += ue;
        }
    }

    /// The per-step solve budget.
    pub fn budget(&self) -> Duration {
        self.budget
    }

    /// Overrides the per-step solve budget.
    pub fn set_budget(&mut self, b: Duration) {
        self.budget = b;
    }

    /// The counters so far.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The target in force.
    pub fn target(&self) -> &[f64] {
        &self.target
    }

    /// Sequence number of the newest valid obstacle set, if any.
    pub fn obstacles_seq(&self) -> Option<u64> {
        self.obstacles_seq
    }

    /// Whether the scenario has a sensor (so obstacle sets are expected).
    pub fn has_sensor(&self) -> bool {
        self.has_sensor
    }

    /// The escape layer (stall detection, memory, detours).
    pub fn escape(&self) -> &Escape {
        &self.escape
    }

    /// The underlying controller.
    pub fn controller(&self) -> &Controller {
        &self.ctrl
    }

    /// Age (in samples) of the obstacle set used at the last step.
    pub fn last_staleness(&self) -> u64 {
        self.last_stale
    }

    /// Sets the run token: states and obstacle sets must carry it (see [`RunToken`]).
    pub fn set_token(&mut self, t: RunToken) {
        self.token = t;
    }

    /// The output box set-points are projected onto.
    pub fn output_box(&self) -> &OutputBox {
        &self.out_box
    }

    /// Takes a new set-point (projected onto the output box). Returns `false` (and
    /// counts) if it is rejected; the target stays.
    pub fn on_setpoint(&mut self, sp: &SetPoint, now_ns: u64) -> bool {
        match self.screen_setpoint(sp) {
            Ok(projected) => {
                if projected {
                    self.counters.setpoints_projected += 1;
                }
                self.throttle
                    .setpoint_taken(now_ns, &self.target, projected);
                true
            }
            Err(e) => {
                self.counters.reject_setpoint();
                self.flags |= Telemetry::FLAG_REJECTED_DATA;
                self.throttle.warn(LOG_SETPOINT, now_ns, &e);
                false
            }
        }
    }

    /// Takes a new obstacle set. Returns `false` if it is not used: rejected (counted:
    /// foreign, malformed, ahead of every accepted state, a second different set for
    /// a state) or older than the set in use; the last good set stays in use.
    pub fn on_obstacles(&mut self, set: &ObstacleSet, now_ns: u64) -> bool {
        match self.screen_obstacles(set) {
            Ok(taken) => taken,
            Err(e) => {
                self.counters.reject_obstacles(e.kind());
                self.flags |= Telemetry::FLAG_REJECTED_DATA;
                self.throttle.warn(LOG_OBSTACLES, now_ns, &e);
                false
            }
        }
    }

    /// Screens a state against the rules of [`checks`] without taking it; a rejection
    /// is counted by kind and logged (throttled). `now_ns` is the receiver's
    /// `CLOCK_MONOTONIC` (a mock clock in tests).
    pub fn admit_state(&mut self, st: &State, now_ns: u64) -> Result<Admission, Rejection> {
        let r = self.screen_state(st, now_ns);
        if let Err(e) = &r {
            self.counters.reject_state(e.kind());
            self.flags |= Telemetry::FLAG_REJECTED_DATA;
            self.throttle.warn(LOG_STATE, now_ns, e);
        }
        r
    }

    /// Takes an admitted state as the newest of the run: a restart (or a re-anchored
    /// sequence) resets every per-run expectation first; a gap is counted as missed
    /// states; a set held for this state is used.
    pub fn accept_state(&mut self, st: &State, adm: Admission, now_ns: u64) {
        match adm {
            Admission::Next { missed } => self.counters.missed_states += missed,
            Admission::Duplicate => {}
            Admission::Restart | Admission::Resync => {
                if adm == Admission::Restart {
                    tracing::info!(
                        last = ?self.accepted.map(|a| a.0),
                        "plant restarted (seq 0): resetting the run's expectations"
                    );
                    self.counters.plant_restarts += 1;
                } else {
                    tracing::warn!(seq = st.seq, "state sequence re-anchored");
                    self.counters.sequence_resyncs += 1;
                }
                self.reset_run();
            }
        }
        self.accepted = Some((st.seq, now_ns));
        self.chain = None;
        if let Some(set) = self.early_set
            && set.seq <= st.seq
        {
            self.early_set = None;
            self.store_set(&set);
        }
    }

    /// Forgets everything that belongs to the plant's previous run: the answered
    /// sequence, the obstacle set and its sequence, the warm start, the disturbance
    /// estimate, the staleness and the safe-stop steady state.
    fn reset_run(&mut self) {
        self.last = None;
        self.accepted = None;
        self.ctrl.reset();
        self.ctrl.reset_estimate();
        self.obstacles.clear();
        self.obstacles_seq = None;
        if self.early_set.take().is_some() {
            self.counters.reject_obstacles(RejectKind::Future);
        }
        self.last_stale = 0;
        self.safe_x_valid = false;
        self.safe_u.copy_from_slice(&self.plant_safe_u);
        self.escape.reset();
    }

    /// Answers a state: screens ([`Runtime::admit_state`]), takes
    /// ([`Runtime::accept_state`]) and answers it ([`Runtime::answer`]). Returns
    /// `None` if the state is rejected (the loop then keeps waiting; nothing stale is
    /// published).
    pub fn on_state(&mut self, st: &State, now_ns: u64) -> Option<Answer> {
        let adm = self.admit_state(st, now_ns).ok()?;
        self.accept_state(st, adm, now_ns);
        Some(self.answer(st, adm))
    }

    /// Answers an accepted state: the input of the last answer again for a duplicate,
    /// otherwise one MPC step with the obstacle set in use.
    pub fn answer(&mut self, st: &State, adm: Admission) -> Answer {
        if let Some((last, input)) = self.last
            && st.seq == last
            && adm == Admission::Duplicate
        {
            self.counters.duplicates += 1;
            return Answer::Duplicate(input);
        }
        // Set-point schedule by simulation time.
        let t = st.t_sim_ns as f64 * 1e-9;
        while self.next_change < self.schedule.len()
            && self.schedule[self.next_change].t_s <= t + 1e-12
        {
            self.target
                .copy_from_slice(&self.schedule[self.next_change].target);
            tracing::info!(t, target = ?self.target, "scheduled set-point");
            self.next_change += 1;
        }
        let mut flags = std::mem::take(&mut self.flags);
        let mut safe_stop = false;
        if self.has_sensor {
            match self.obstacles_seq {
                Some(s) => {
                    self.last_stale = st.seq.saturating_sub(s);
                    let lag = if self.mode == RunMode::Realtime { 1 } else { 0 };
                    if self.last_stale > lag {
                        self.counters.stale_steps += 1;
                        flags |= Telemetry::FLAG_STALE_OBSTACLES;
                        if self.mode == RunMode::Lockstep {
                            self.counters.missing_obstacles += 1;
                        }
                    }
                    if self.last_stale > self.staleness_limit {
                        safe_stop = true;
                    }
                }
                None => {
                    // Nothing sensed yet: the first steps of a run may not have a set.
                    self.last_stale = st.seq + 1;
                    flags |= Telemetry::FLAG_STALE_OBSTACLES;
                    self.counters.stale_steps += 1;
                    if st.seq + 1 > self.staleness_limit {
                        safe_stop = true;
                    }
                }
            }
        }
        let mut tel = Telemetry {
            seq: st.seq,
            ny: self.ny.min(MAX_OUTPUT) as u32,
            ..Default::default()
        };
        tel.target[..self.ny].copy_from_slice(&self.target);
        let input = if safe_stop {
            self.counters.safe_stops += 1;
            tel.status = InputStatus::SafeStop as u32;
            tel.flags = flags;
            self.safe_input(st.values());
            self.ctrl.clearance_unchecked();
            self.ctrl.note_input(&self.safe_cmd);
            Input::new(st.seq, &self.safe_cmd, InputStatus::SafeStop)
        } else {
            // The escape layer may put a waypoint in the target's place; its planner's
            // time comes out of the step's budget.
            let (set_point, planner) =
                self.escape
                    .set_point(t, st.values(), &self.obstacles, &self.target);
            let budget = self.budget.saturating_sub(planner);
            let out = self
                .ctrl
                .step(st.values(), &self.obstacles, set_point, budget);
            flags |= self
                .escape
                .observe(t, st.values(), out, &self.obstacles, &self.target);
            let status: InputStatus = out.status.into();
            let c = &mut self.counters;
            match out.status {
                Status::Optimal => {
                    c.optimal += 1;
                    self.cut_streak = 0;
                }
                Status::IterationLimit => c.iteration_limits += 1,
                Status::DeadlineFallback => c.fallbacks += 1,
                Status::SafeStop => c.safe_stops += 1,
            }
            if matches!(
                out.status,
                Status::IterationLimit | Status::DeadlineFallback
            ) {
                self.cut_streak += 1;
                c.cut_streak_max = c.cut_streak_max.max(self.cut_streak);
            }
            if out.refused_trials > 0 {
                self.counters.clearance_refusals += 1;
            }
            if out.slack_active {
                self.counters.slack_steps += 1;
                flags |= Telemetry::FLAG_SLACK;
            }
            if out.u_a.iter().all(|v| v.is_finite()) && out.status != Status::SafeStop {
                self.safe_u.copy_from_slice(&out.u_a);
                if out.x_a.len() == self.nx && out.x_a.iter().all(|v| v.is_finite()) {
                    self.safe_x.copy_from_slice(&out.x_a);
                    self.safe_x_valid = true;
                }
            }
            tel.status = status as u32;
            tel.solve_ns = out.solve_time.as_nanos() as u64;
            tel.sqp_iters = out.sqp_iters;
            tel.qp_iters = out.qp_iters;
            tel.n_obstacles = out.n_regions;
            tel.flags = flags;
            tel.cost = out.cost;
            tel.cost_stage = out.cost_stage;
            tel.cost_offset = out.cost_offset;
            tel.cost_avoid = out.cost_avoid;
            let n = out.y_a.len().min(MAX_OUTPUT);
            tel.y_a[..n].copy_from_slice(&out.y_a[..n]);
            let mut m = Input::new(st.seq, &out.u, status);
            m.solve_ns = tel.solve_ns;
            m
        };
        let mut input = input;
        input.state_stamp_ns = st.stamp_ns;
        input.token = self.token.value();
        self.counters.steps += 1;
        self.last = Some((st.seq, input));
        Answer::Fresh(input, tel)
    }
}
