//! The controller service core: everything the controller process does per
//! message, without any IPC ([`crate::node`] only moves bytes).
//!
//! * **State** `k` → validated (dimension, finiteness, sequence not going
//!   backwards, send stamp not in the future), then one MPC [`Controller::step`]
//!   → an [`Input`] answering `k` plus [`Telemetry`]. A duplicate `k` (the
//!   lockstep plant re-publishes while it waits) gets the same answer again.
//! * **Obstacle set** → validated primitive by primitive; the newest valid set is
//!   used. In realtime its age `k − set.seq` is counted; past
//!   `controller.obstacle_staleness_limit` the step is a `safe_stop`: the terminal
//!   law u = u_a + K(x − x_a) about the last good artificial steady state.
//! * **Set-point** → validated against ny; replaces the target. The scenario's
//!   schedule applies by simulation time.
//!
//! Rejected data are counted and logged once per kind per second (throttled).

use std::time::Duration;

use common::msg::{
    Input, InputStatus, MAX_OBSTACLES, MAX_OUTPUT, MessageError, Obstacle, ObstacleSet, SetPoint,
    State, Telemetry,
};
use common::scenario::{RunMode, Scenario, SetpointChange};

use crate::control::{Controller, Status};
use crate::design::DesignError;

/// Counters of the service, reported in telemetry and at exit.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counters {
    /// Steps solved (fresh states answered).
    pub steps: u64,
    /// Duplicate states answered again.
    pub duplicates: u64,
    /// States rejected (NaN/inf, wrong dimension, sequence backwards, stamp in the future).
    pub rejected_states: u64,
    /// Obstacle sets rejected.
    pub rejected_obstacles: u64,
    /// Set-points rejected.
    pub rejected_setpoints: u64,
    /// Steps that used an obstacle set older than the pipeline's own lag: in
    /// lockstep any set older than the state; in realtime a set older than the
    /// previous sample (the lidar scans state k while the controller answers it,
    /// so the scan of k − 1 is the freshest a realtime step can have).
    pub stale_steps: u64,
    /// Steps whose obstacle set did not arrive in time (lockstep).
    pub missing_obstacles: u64,
    /// Steps with status `optimal`.
    pub optimal: u64,
    /// Steps with status `iteration_limit`.
    pub iteration_limits: u64,
    /// Steps with status `deadline_fallback`.
    pub fallbacks: u64,
    /// Steps with status `safe_stop`.
    pub safe_stops: u64,
    /// Steps where a soft-constraint slack was active.
    pub slack_steps: u64,
    /// Steps in which a plan of an unconverged QP was refused because it lowered
    /// V_N only by raising the avoidance cost ([`crate::StepOutcome::refused_trials`]).
    pub clearance_refusals: u64,
    /// Times a plant (re)started its sequence at 0 while the controller ran.
    pub plant_restarts: u64,
}

/// Why an incoming message was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    /// The message itself is malformed.
    #[error(transparent)]
    Message(#[from] MessageError),
    /// The state sequence went backwards.
    #[error("State.seq = {got} went backwards (last answered {last})")]
    SeqBackwards {
        /// Received.
        got: u64,
        /// Last answered.
        last: u64,
    },
    /// The state's send stamp is later than the receiver's clock.
    #[error("State.stamp_ns = {stamp} is {ahead_ns} ns in the future")]
    FutureStamp {
        /// Received stamp.
        stamp: u64,
        /// How far ahead of now.
        ahead_ns: u64,
    },
}

/// Logs a message at most once per `period_ns` per kind.
#[derive(Debug, Default)]
struct Throttle {
    last_ns: [u64; 4],
    suppressed: [u64; 4],
}

impl Throttle {
    const PERIOD_NS: u64 = 1_000_000_000;
    fn warn(&mut self, kind: usize, now_ns: u64, msg: &dyn std::fmt::Display) {
        if self.last_ns[kind] == 0 || now_ns.saturating_sub(self.last_ns[kind]) >= Self::PERIOD_NS {
            tracing::warn!(suppressed = self.suppressed[kind], "rejected: {msg}");
            self.last_ns[kind] = now_ns.max(1);
            self.suppressed[kind] = 0;
        } else {
            self.suppressed[kind] += 1;
        }
    }
}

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
    ts: f64,
    budget: Duration,
    staleness_limit: u64,
    target: Vec<f64>,
    schedule: Vec<SetpointChange>,
    next_change: usize,
    obstacles: Vec<Obstacle>,
    obstacles_seq: Option<u64>,
    last: Option<(u64, Input)>,
    safe_u: Vec<f64>,
    /// The artificial steady state x_a of the last good step (absolute), if any.
    safe_x: Vec<f64>,
    safe_x_valid: bool,
    /// Scratch of the safe stop: δx, δx_a (nx) and δu_a (nu).
    safe_dx: Vec<f64>,
    safe_dxa: Vec<f64>,
    safe_dua: Vec<f64>,
    /// Safe-stop input buffer.
    safe_cmd: Vec<f64>,
    counters: Counters,
    throttle: Throttle,
    flags: u32,
    last_stale: u64,
}

impl Runtime {
    /// Builds the controller for a validated scenario.
    pub fn new(s: &Scenario) -> Result<Runtime, DesignError> {
        let ctrl = Controller::from_scenario(s)?;
        let (nx, nu, ny) = s.plant.dims();
        Ok(Runtime {
            nx,
            ny,
            mode: s.run.mode,
            has_sensor: s.sensor.is_some(),
            ts: s.controller.ts,
            budget: Duration::from_secs_f64(s.controller.budget_s()),
            staleness_limit: s.controller.obstacle_staleness_limit,
            target: s.controller.target.clone(),
            schedule: s.controller.schedule.clone(),
            next_change: 0,
            obstacles: Vec::with_capacity(MAX_OBSTACLES),
            obstacles_seq: None,
            last: None,
            safe_u: s.plant.safe_input(),
            safe_x: vec![0.0; nx],
            safe_x_valid: false,
            safe_dx: vec![0.0; nx],
            safe_dxa: vec![0.0; nx],
            safe_dua: vec![0.0; nu],
            safe_cmd: vec![0.0; nu],
            counters: Counters::default(),
            throttle: Throttle::default(),
            flags: 0,
            last_stale: 0,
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

    /// The underlying controller.
    pub fn controller(&self) -> &Controller {
        &self.ctrl
    }

    /// Age (in samples) of the obstacle set used at the last step.
    pub fn last_staleness(&self) -> u64 {
        self.last_stale
    }

    /// Takes a new set-point. Returns `false` (and counts) if it is rejected.
    pub fn on_setpoint(&mut self, sp: &SetPoint, now_ns: u64) -> bool {
        match sp.check(self.ny) {
            Ok(()) => {
                self.target.copy_from_slice(sp.values());
                tracing::info!(target = ?self.target, "new set-point");
                true
            }
            Err(e) => {
                self.counters.rejected_setpoints += 1;
                self.flags |= Telemetry::FLAG_REJECTED_DATA;
                self.throttle.warn(2, now_ns, &e);
                false
            }
        }
    }

    /// Takes a new obstacle set. Returns `false` (and counts) if it is rejected;
    /// the last good set stays in use.
    pub fn on_obstacles(&mut self, set: &ObstacleSet, now_ns: u64) -> bool {
        if let Err(e) = set.check() {
            self.counters.rejected_obstacles += 1;
            self.flags |= Telemetry::FLAG_REJECTED_DATA;
            self.throttle.warn(1, now_ns, &e);
            return false;
        }
        if self.obstacles_seq.is_some_and(|s| set.seq < s) {
            return false; // an older set arriving late: keep the newer one
        }
        self.obstacles.clear();
        self.obstacles.extend_from_slice(set.valid());
        self.obstacles_seq = Some(set.seq);
        true
    }

    fn check_state(&self, st: &State, now_ns: u64) -> Result<(), Rejection> {
        st.check(self.nx)?;
        if let Some((last, _)) = self.last
            && st.seq < last
        {
            return Err(Rejection::SeqBackwards { got: st.seq, last });
        }
        // A clock skew of more than one period between processes on one host is a fault.
        let slack = (self.ts * 1e9) as u64 + 1_000_000;
        if st.stamp_ns > now_ns.saturating_add(slack) {
            return Err(Rejection::FutureStamp {
                stamp: st.stamp_ns,
                ahead_ns: st.stamp_ns - now_ns,
            });
        }
        Ok(())
    }

    /// Answers a state. `now_ns` is the receiver's `CLOCK_MONOTONIC` (a mock
    /// clock in tests). Returns `None` if the state is rejected (the loop then
    /// keeps waiting; nothing stale is published).
    pub fn on_state(&mut self, st: &State, now_ns: u64) -> Option<Answer> {
        if let Some((last, input)) = self.last
            && st.seq == last
        {
            self.counters.duplicates += 1;
            return Some(Answer::Duplicate(input));
        }
        // A plant that (re)starts publishes seq 0 again: a new run on the same prefix
        // (a restarted or swapped plant). Forget the old sequence and warm start.
        if st.seq == 0
            && let Some((last, _)) = self.last
            && last > 0
        {
            tracing::info!(last, "plant restarted (seq 0): resetting the warm start");
            self.last = None;
            self.ctrl.reset();
            self.counters.plant_restarts += 1;
        }
        if let Err(e) = self.check_state(st, now_ns) {
            self.counters.rejected_states += 1;
            self.flags |= Telemetry::FLAG_REJECTED_DATA;
            self.throttle.warn(0, now_ns, &e);
            return None;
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
            Input::new(st.seq, &self.safe_cmd, InputStatus::SafeStop)
        } else {
            let out = self
                .ctrl
                .step(st.values(), &self.obstacles, &self.target, self.budget);
            let status: InputStatus = out.status.into();
            match out.status {
                Status::Optimal => self.counters.optimal += 1,
                Status::IterationLimit => self.counters.iteration_limits += 1,
                Status::DeadlineFallback => self.counters.fallbacks += 1,
                Status::SafeStop => self.counters.safe_stops += 1,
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
        self.counters.steps += 1;
        self.last = Some((st.seq, input));
        Some(Answer::Fresh(input, tel))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(name: &str, edit: impl Fn(String) -> String) -> Scenario {
        let path = crate::testing::scenario_path(name);
        let text = edit(std::fs::read_to_string(&path).unwrap());
        let mut s = Scenario::parse(&text, &path).unwrap();
        s.validate().unwrap();
        s
    }

    fn state(seq: u64, x: &[f64], ts: f64, now: u64) -> State {
        let mut st = State::new(seq, (seq as f64 * ts * 1e9) as u64, x);
        st.stamp_ns = now;
        st
    }

    const NOW: u64 = 1_000_000_000_000;

    #[test]
    fn bad_states_are_rejected_and_counted() {
        let s = scenario("ball_plate_t1.toml", |t| t);
        let mut rt = Runtime::new(&s).unwrap();
        rt.set_budget(Duration::from_secs(5));
        let x0 = s.plant.x0.clone();
        let Some(Answer::Fresh(first, _)) = rt.on_state(&state(0, &x0, 0.25, NOW), NOW) else {
            panic!("first state must be answered")
        };
        assert_eq!(first.seq, 0);
        // NaN, ±inf, wrong dimension, backwards, future stamp.
        let mut bad = x0.clone();
        bad[3] = f64::NAN;
        assert!(rt.on_state(&state(1, &bad, 0.25, NOW), NOW).is_none());
        bad[3] = f64::INFINITY;
        assert!(rt.on_state(&state(1, &bad, 0.25, NOW), NOW).is_none());
        assert!(rt.on_state(&state(1, &x0[..6], 0.25, NOW), NOW).is_none());
        let future = NOW + 10_000_000_000;
        assert!(rt.on_state(&state(1, &x0, 0.25, future), NOW).is_none());
        assert_eq!(rt.counters().rejected_states, 4);
        // A duplicate of the answered state gets the same answer.
        match rt.on_state(&state(0, &x0, 0.25, NOW), NOW) {
            Some(Answer::Duplicate(i)) => assert_eq!(i.u, first.u),
            other => panic!("expected duplicate, got {other:?}"),
        }
        // The loop continues with good data; then a sequence going backwards is rejected.
        assert!(matches!(
            rt.on_state(&state(2, &x0, 0.25, NOW), NOW),
            Some(Answer::Fresh(..))
        ));
        assert!(rt.on_state(&state(1, &x0, 0.25, NOW), NOW).is_none());
        assert_eq!(rt.counters().rejected_states, 5);
        assert_eq!(rt.counters().steps, 2);
        // A restarted plant starts again at seq 0: accepted as a new run.
        assert!(matches!(
            rt.on_state(&state(0, &x0, 0.25, NOW), NOW),
            Some(Answer::Fresh(..))
        ));
        assert_eq!(rt.counters().plant_restarts, 1);
        assert!(matches!(
            rt.on_state(&state(1, &x0, 0.25, NOW), NOW),
            Some(Answer::Fresh(..))
        ));
    }

    #[test]
    fn setpoints_validated_and_schedule_applied() {
        let s = scenario("ball_plate_t1.toml", |t| {
            t.replace(
                "target = [-0.85, 0.60]",
                "target = [-0.85, 0.60]\nschedule = [{ t_s = 0.5, target = [0.1, 0.2] }]",
            )
        });
        let mut rt = Runtime::new(&s).unwrap();
        assert!(!rt.on_setpoint(&SetPoint::new(&[1.0]), NOW));
        assert!(!rt.on_setpoint(&SetPoint::new(&[f64::NAN, 0.0]), NOW));
        assert_eq!(rt.counters().rejected_setpoints, 2);
        assert_eq!(rt.target(), &[-0.85, 0.60]);
        assert!(rt.on_setpoint(&SetPoint::new(&[0.3, -0.1]), NOW));
        assert_eq!(rt.target(), &[0.3, -0.1]);
        let x0 = s.plant.x0.clone();
        rt.on_state(&state(1, &x0, 0.25, NOW), NOW);
        assert_eq!(rt.target(), &[0.3, -0.1]);
        let Some(Answer::Fresh(_, tel)) = rt.on_state(&state(2, &x0, 0.25, NOW), NOW) else {
            panic!()
        };
        assert_eq!(
            rt.target(),
            &[0.1, 0.2],
            "schedule entry at 0.5 s applies at k=2"
        );
        assert_eq!(&tel.target[..2], &[0.1, 0.2]);
    }

    /// A runtime (5 s budget) that has received one valid set, seq 0: one sphere.
    fn runtime_with_one_sphere(s: &Scenario) -> (Runtime, ObstacleSet) {
        let mut rt = Runtime::new(s).unwrap();
        rt.set_budget(Duration::from_secs(5));
        let mut set = ObstacleSet {
            seq: 0,
            count: 1,
            ..Default::default()
        };
        set.items[0] = Obstacle::sphere([-15.0, -12.0, 1.0], 2.0);
        assert!(rt.on_obstacles(&set, NOW));
        (rt, set)
    }

    /// In realtime the scan of the previous sample is the freshest a step can have:
    /// it is not counted (nor flagged) as stale; older sets are. In lockstep any
    /// set older than the state is.
    #[test]
    fn staleness_counts_beyond_the_pipeline_lag() {
        for (mode, expect) in [
            ("realtime", [false, false, true, true]),
            ("lockstep", [false, true, true, true]),
        ] {
            let s = scenario("uav_cluttered.toml", |t| {
                t.replace("horizon = 50", "horizon = 10")
                    .replace("budget_ms = 40.0", "budget_ms = 6.0")
                    .replace("mode = \"lockstep\"", &format!("mode = \"{mode}\""))
            });
            let (mut rt, _) = runtime_with_one_sphere(&s);
            let x0 = s.plant.x0.clone();
            for (k, &stale) in expect.iter().enumerate() {
                match rt.on_state(&state(k as u64, &x0, 0.01, NOW), NOW) {
                    Some(Answer::Fresh(_, tel)) => assert_eq!(
                        tel.flags & Telemetry::FLAG_STALE_OBSTACLES != 0,
                        stale,
                        "{mode}, set 0 at state {k}"
                    ),
                    other => panic!("{other:?}"),
                }
            }
            let n = expect.iter().filter(|s| **s).count() as u64;
            assert_eq!(rt.counters().stale_steps, n, "{mode}");
        }
    }

    #[test]
    fn bad_obstacles_rejected_and_staleness_leads_to_safe_stop() {
        let s = scenario("uav_cluttered.toml", |t| {
            t.replace("horizon = 50", "horizon = 10").replace(
                "[controller.avoidance]",
                "obstacle_staleness_limit = 3\n\n[controller.avoidance]",
            )
        });
        let (mut rt, set) = runtime_with_one_sphere(&s);
        let mut bad = set;
        bad.seq = 1;
        bad.items[0].radius = -1.0;
        assert!(!rt.on_obstacles(&bad, NOW));
        bad.items[0] = Obstacle::sphere([f64::NAN, 0.0, 0.0], 1.0);
        assert!(!rt.on_obstacles(&bad, NOW));
        bad.count = 99;
        assert!(!rt.on_obstacles(&bad, NOW));
        assert_eq!(rt.counters().rejected_obstacles, 3);
        assert_eq!(
            rt.obstacles_seq(),
            Some(0),
            "the last good set stays in use"
        );
        let x0 = s.plant.x0.clone();
        let mut statuses = Vec::new();
        for k in 0..6 {
            match rt.on_state(&state(k, &x0, 0.01, NOW), NOW) {
                Some(Answer::Fresh(i, tel)) => {
                    let st = InputStatus::from_u32(i.status).unwrap();
                    if st != InputStatus::SafeStop {
                        assert_eq!(tel.n_obstacles, 1, "the sensed sphere is used (k={k})");
                    }
                    statuses.push(st);
                }
                other => panic!("{other:?}"),
            }
        }
        // Stale by 0..=3 → still controlling; by 4, 5 → safe_stop (limit 3).
        assert!(
            statuses[..4].iter().all(|s| *s != InputStatus::SafeStop),
            "{statuses:?}"
        );
        assert!(
            statuses[4..].iter().all(|s| *s == InputStatus::SafeStop),
            "{statuses:?}"
        );
        assert_eq!(rt.counters().safe_stops, 2);

        // The safe stop is the terminal law about the last artificial steady state:
        // started moving at 1 m/s, the (linear-model) quadrotor is brought to rest
        // near x_a instead of drifting under the open-loop hover input.
        let d = rt.ctrl.design().clone();
        let nu = d.nu;
        let mut x = x0.clone();
        x[6] += 1.0;
        x[7] += 0.5;
        let speed = |x: &[f64]| (x[6] * x[6] + x[7] * x[7] + x[8] * x[8]).sqrt();
        let v0 = speed(&x);
        for k in 6..1006u64 {
            let u = match rt.on_state(&state(k, &x, 0.01, NOW), NOW) {
                Some(Answer::Fresh(i, _)) => {
                    assert_eq!(InputStatus::from_u32(i.status), Some(InputStatus::SafeStop));
                    i.u[..nu].to_vec()
                }
                other => panic!("{other:?}"),
            };
            x = d.predict(&x, &u);
        }
        let err: f64 = x
            .iter()
            .zip(&rt.safe_x)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        eprintln!(
            "safe stop: speed {v0:.3} -> {:.4} m/s, |x - x_a| = {err:.3}",
            speed(&x)
        );
        assert!(speed(&x) < 0.05 * v0, "speed {} after 10 s", speed(&x));
        assert!(err < 0.5, "|x - x_a| = {err}");
    }

    /// Same inputs and the same (mock) clock give bit-identical answers.
    #[test]
    fn deterministic_under_mock_clock() {
        let s = scenario("ball_plate_t1.toml", |t| t);
        let run = || {
            let mut rt = Runtime::new(&s).unwrap();
            rt.set_budget(Duration::from_secs(10));
            let mut x = s.plant.x0.clone();
            let mut us = Vec::new();
            for k in 0..12u64 {
                let now = NOW + k * 250_000_000;
                let Some(Answer::Fresh(i, _)) = rt.on_state(&state(k, &x, 0.25, now), now) else {
                    panic!()
                };
                us.push(i.u);
                // A crude deterministic plant: integrate the input into the plate rates.
                x[6] += 0.25 * i.u[0];
                x[7] += 0.25 * i.u[1];
                x[2] += 0.25 * x[6];
                x[3] += 0.25 * x[7];
            }
            us
        };
        assert_eq!(run(), run());
    }
}
