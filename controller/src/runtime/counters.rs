//! What the service core counts and why it rejects: [`Counters`] (serialised into
//! `controller_summary.json`), [`Rejection`] and the log throttle.

use common::msg::MessageError;

/// Counters of the service, reported in telemetry and at exit. Every rejected
/// message is counted once, by kind; the three `rejected_*` totals are the sums
/// of their kinds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counters {
    /// Steps solved (fresh states answered).
    pub steps: u64,
    /// Duplicate states answered again.
    pub duplicates: u64,
    /// States rejected, all kinds (the sum of the four `rejected_states_*`).
    pub rejected_states: u64,
    /// States stamped with another run's token.
    pub rejected_states_foreign: u64,
    /// States with the wrong dimension or a NaN/±inf value.
    pub rejected_states_malformed: u64,
    /// States whose sequence number went backwards or jumped further ahead than
    /// the plant's clock allows.
    pub rejected_states_sequence: u64,
    /// States whose `t_sim_ns` does not match `seq·Ts`, or whose send stamp is in
    /// the future.
    pub rejected_states_clock: u64,
    /// States the plant published that this controller never saw (sequence gaps
    /// of accepted states, e.g. after the process was paused).
    pub missed_states: u64,
    /// Times the controller re-anchored its sequence on a consistent run of
    /// states after rejecting them (a sequence that was adopted wrongly is left).
    pub sequence_resyncs: u64,
    /// Obstacle sets rejected, all kinds (the sum of the four `rejected_obstacles_*`).
    pub rejected_obstacles: u64,
    /// Obstacle sets stamped with another run's token.
    pub rejected_obstacles_foreign: u64,
    /// Obstacle sets with a bad count or primitive (NaN, radius ≤ 0, …).
    pub rejected_obstacles_malformed: u64,
    /// Obstacle sets for a state that was never accepted: a sequence number ahead
    /// of the newest accepted state (a future set or one of another run).
    pub rejected_obstacles_future: u64,
    /// A second, different set for a state that already has one.
    pub rejected_obstacles_conflicting: u64,
    /// Set-points rejected, all kinds (here: `rejected_setpoints_malformed`).
    pub rejected_setpoints: u64,
    /// Set-points with the wrong dimension, a NaN/±inf or an absurd value.
    pub rejected_setpoints_malformed: u64,
    /// Set-points taken after projection onto the output box (not a rejection).
    pub setpoints_projected: u64,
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
    /// The longest run of consecutive steps that ended without a converged plan
    /// (`iteration_limit` or `deadline_fallback`; `safe_stop` neither ends nor
    /// extends it): a long one means the horizon does not fit the budget, and
    /// each plan of the run only improves on the shifted one.
    pub cut_streak_max: u64,
    /// Steps where a soft-constraint slack was active.
    pub slack_steps: u64,
    /// Steps in which a plan of an unconverged QP was refused because it lowered
    /// V_N only by raising the avoidance cost ([`crate::StepOutcome::refused_trials`]).
    pub clearance_refusals: u64,
    /// Times a plant (re)started its sequence at 0 while the controller ran.
    pub plant_restarts: u64,
}

/// The counter a rejection goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RejectKind {
    /// Another run's token.
    Foreign,
    /// Bad dimension, count, primitive or a non-finite or absurd number.
    Malformed,
    /// A state sequence number that is not plausible.
    Sequence,
    /// A state clock (`t_sim_ns`, send stamp) that is not plausible.
    Clock,
    /// An obstacle set ahead of every accepted state.
    Future,
    /// A second, different obstacle set for the same state.
    Conflicting,
}

/// Why an incoming message was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    /// The message itself is malformed.
    #[error(transparent)]
    Message(#[from] MessageError),
    /// The message carries another run's token.
    #[error("{message}.token = {got} is not this run's token")]
    Foreign {
        /// Message type name.
        message: &'static str,
        /// Received token.
        got: u64,
    },
    /// The state sequence went backwards (and is not a restart at seq 0, t = 0).
    #[error("State.seq = {got} went backwards (last accepted {last})")]
    SeqBackwards {
        /// Received.
        got: u64,
        /// Last accepted.
        last: u64,
    },
    /// The state sequence jumped further ahead than the plant's clock allows.
    #[error(
        "State.seq = {got} jumps {} ahead of the last accepted {last}, but only {allowed} can have elapsed",
        got - last
    )]
    SeqJump {
        /// Received.
        got: u64,
        /// Last accepted.
        last: u64,
        /// The largest jump the elapsed time allows.
        allowed: u64,
    },
    /// The state's simulation time does not match its sequence number.
    #[error("State.t_sim_ns = {got} does not match seq·Ts = {expected} ns (seq {seq})")]
    ClockMismatch {
        /// The state's sequence number.
        seq: u64,
        /// Received `t_sim_ns`.
        got: u64,
        /// `round(seq·Ts)` in ns.
        expected: f64,
    },
    /// The state's send stamp is later than the receiver's clock.
    #[error("State.stamp_ns = {stamp} is {ahead_ns} ns in the future")]
    FutureStamp {
        /// Received stamp.
        stamp: u64,
        /// How far ahead of now.
        ahead_ns: u64,
    },
    /// An obstacle set for a state that was not accepted (yet).
    #[error("ObstacleSet.seq = {seq} is ahead of the newest accepted state {newest:?}")]
    FutureSet {
        /// Received.
        seq: u64,
        /// Newest accepted state, if any.
        newest: Option<u64>,
    },
    /// A different obstacle set for a state that already has one.
    #[error("ObstacleSet.seq = {seq}: a different set for this state was already taken")]
    ConflictingSet {
        /// The state's sequence number.
        seq: u64,
    },
    /// A set-point value beyond any physical meaning.
    #[error("SetPoint.y[{index}] = {value:e} exceeds the sanity limit ±{limit:e}")]
    AbsurdSetpoint {
        /// Index within `y`.
        index: usize,
        /// Value received.
        value: f64,
        /// The limit.
        limit: f64,
    },
}

impl Rejection {
    /// The counter this rejection goes to.
    pub fn kind(&self) -> RejectKind {
        match self {
            Rejection::Message(_) | Rejection::AbsurdSetpoint { .. } => RejectKind::Malformed,
            Rejection::Foreign { .. } => RejectKind::Foreign,
            Rejection::SeqBackwards { .. } | Rejection::SeqJump { .. } => RejectKind::Sequence,
            Rejection::ClockMismatch { .. } | Rejection::FutureStamp { .. } => RejectKind::Clock,
            Rejection::FutureSet { .. } => RejectKind::Future,
            Rejection::ConflictingSet { .. } => RejectKind::Conflicting,
        }
    }
}

impl Counters {
    /// Counts a rejected state by kind (and in the total).
    pub(crate) fn reject_state(&mut self, kind: RejectKind) {
        self.rejected_states += 1;
        match kind {
            RejectKind::Foreign => self.rejected_states_foreign += 1,
            RejectKind::Sequence => self.rejected_states_sequence += 1,
            RejectKind::Clock => self.rejected_states_clock += 1,
            _ => self.rejected_states_malformed += 1,
        }
    }

    /// Counts a rejected obstacle set by kind (and in the total).
    pub(crate) fn reject_obstacles(&mut self, kind: RejectKind) {
        self.rejected_obstacles += 1;
        match kind {
            RejectKind::Foreign => self.rejected_obstacles_foreign += 1,
            RejectKind::Future => self.rejected_obstacles_future += 1,
            RejectKind::Conflicting => self.rejected_obstacles_conflicting += 1,
            _ => self.rejected_obstacles_malformed += 1,
        }
    }

    /// Counts a rejected set-point (and in the total).
    pub(crate) fn reject_setpoint(&mut self) {
        self.rejected_setpoints += 1;
        self.rejected_setpoints_malformed += 1;
    }
}

/// Log channels of the throttle.
pub(crate) const LOG_STATE: usize = 0;
pub(crate) const LOG_OBSTACLES: usize = 1;
pub(crate) const LOG_SETPOINT: usize = 2;
pub(crate) const LOG_SETPOINT_TAKEN: usize = 3;

/// Logs at most once per second per channel, with the number suppressed since.
#[derive(Debug, Default)]
pub(crate) struct Throttle {
    last_ns: [u64; 4],
    suppressed: [u64; 4],
}

impl Throttle {
    const PERIOD_NS: u64 = 1_000_000_000;

    /// Whether channel `kind` may log now; otherwise counts one suppressed line.
    /// Returns the number suppressed since the last line.
    fn admit(&mut self, kind: usize, now_ns: u64) -> Option<u64> {
        if self.last_ns[kind] == 0 || now_ns.saturating_sub(self.last_ns[kind]) >= Self::PERIOD_NS {
            self.last_ns[kind] = now_ns.max(1);
            Some(std::mem::take(&mut self.suppressed[kind]))
        } else {
            self.suppressed[kind] += 1;
            None
        }
    }

    /// A rejection, as a warning.
    pub(crate) fn warn(&mut self, kind: usize, now_ns: u64, msg: &dyn std::fmt::Display) {
        if let Some(suppressed) = self.admit(kind, now_ns) {
            tracing::warn!(suppressed, "rejected: {msg}");
        }
    }

    /// A set-point taken, as an info line.
    pub(crate) fn setpoint_taken(&mut self, now_ns: u64, target: &[f64], projected: bool) {
        if let Some(suppressed) = self.admit(LOG_SETPOINT_TAKEN, now_ns) {
            tracing::info!(?target, projected, suppressed, "new set-point");
        }
    }
}
