#![allow(dead_code)] // each fault test uses the ports it forges on
//! The injector: a stray publisher on a run's prefix, as an outside tool (or an
//! attacker of the same user) would be. It forges states, inputs, obstacle sets and
//! set-points, and follows the run's real states to aim at the current step.

use std::time::{Duration, Instant};

use common::msg::{Input, InputStatus, ObstacleSet, SetPoint, State, monotonic_ns};
use common::topics::{
    InputTopic, ObstacleTopic, Receiver, Sender, SetPointTopic, StateTopic, create_node,
};
use iceoryx2::prelude::*;

/// Publishers of every topic a run reads, plus a subscriber to its states.
pub struct Injector {
    _node: Node<ipc::Service>,
    pub states: Receiver<StateTopic>,
    pub obstacles: Receiver<ObstacleTopic>,
    pub state_tx: Sender<StateTopic>,
    pub input_tx: Sender<InputTopic>,
    pub obstacle_tx: Sender<ObstacleTopic>,
    pub setpoint_tx: Sender<SetPointTopic>,
}

impl Injector {
    /// Opens the ports under `prefix` (the run's own services, created if missing).
    pub fn open(prefix: &str) -> Injector {
        let node = create_node("injector").expect("injector node");
        Injector {
            states: Receiver::open(&node, prefix).expect("injector state subscriber"),
            obstacles: Receiver::open(&node, prefix).expect("injector obstacle subscriber"),
            state_tx: Sender::open(&node, prefix).expect("injector state publisher"),
            input_tx: Sender::open(&node, prefix).expect("injector input publisher"),
            obstacle_tx: Sender::open(&node, prefix).expect("injector obstacle publisher"),
            setpoint_tx: Sender::open(&node, prefix).expect("injector set-point publisher"),
            _node: node,
        }
    }

    /// Waits (at most `limit`) for the next real state published on the prefix.
    pub fn next_state(&self, limit: Duration) -> Option<State> {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            let _ = self
                .states
                .listener()
                .timed_wait(|_| {}, Duration::from_millis(20));
            if let Some(s) = self.states.latest().expect("receive state") {
                return Some(s);
            }
        }
        None
    }

    /// Waits until the run has published a state with `seq >= k`.
    pub fn wait_seq(&self, k: u64, limit: Duration) -> Option<State> {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            if let Some(s) = self.next_state(limit.saturating_sub(t0.elapsed()))
                && s.seq >= k
            {
                return Some(s);
            }
        }
        None
    }

    /// Waits (at most `limit`) for the next obstacle set published on the prefix.
    pub fn next_obstacles(&self, limit: Duration) -> Option<ObstacleSet> {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            let _ = self
                .obstacles
                .listener()
                .timed_wait(|_| {}, Duration::from_millis(20));
            if let Some(s) = self.obstacles.latest().expect("receive obstacle set") {
                return Some(s);
            }
        }
        None
    }

    /// A forged obstacle set as given (its token as set by the caller).
    pub fn obstacles(&self, set: &ObstacleSet) {
        self.obstacle_tx.send(set).expect("inject obstacle set");
    }

    /// A forged state (token 0) with the given sequence number and values.
    pub fn state(&self, seq: u64, t_sim_ns: u64, x: &[f64]) {
        self.state_with_token(seq, t_sim_ns, x, 0);
    }

    /// A forged state stamped with `token` (a tool that knows the run's token).
    pub fn state_with_token(&self, seq: u64, t_sim_ns: u64, x: &[f64], token: u64) {
        let mut s = State::new(seq, t_sim_ns, x);
        s.stamp_ns = monotonic_ns();
        s.token = token;
        self.state_tx.send(&s).expect("inject state");
    }

    /// A forged input answering `seq` (token 0), with a raw status code.
    pub fn input(&self, seq: u64, u: &[f64], status: u32) {
        let mut i = Input::new(seq, u, InputStatus::Optimal);
        i.status = status;
        i.stamp_ns = monotonic_ns();
        self.input_tx.send(&i).expect("inject input");
    }

    /// A forged input answering `seq` with a raw status code, stamped with `token`.
    pub fn input_with_token(&self, seq: u64, u: &[f64], status: u32, token: u64) {
        let mut i = Input::new(seq, u, InputStatus::Optimal);
        i.status = status;
        i.token = token;
        i.stamp_ns = monotonic_ns();
        self.input_tx.send(&i).expect("inject input");
    }

    /// Answers every new real state first with `forge(state)` (a list of inputs with
    /// their tokens) until the run's FINAL state or `limit`; returns the states answered.
    pub fn answer_first(
        &self,
        limit: Duration,
        mut forge: impl FnMut(&State) -> Vec<(Input, u64)>,
    ) -> u64 {
        let t0 = Instant::now();
        let mut last = None;
        let mut n = 0;
        while t0.elapsed() < limit {
            let _ = self
                .states
                .listener()
                .timed_wait(|_| {}, Duration::from_millis(20));
            let Some(s) = self.states.latest().expect("receive state") else {
                continue;
            };
            if s.flags & State::FLAG_FINAL != 0 {
                break;
            }
            if last == Some(s.seq) {
                continue;
            }
            last = Some(s.seq);
            n += 1;
            for (mut i, token) in forge(&s) {
                i.token = token;
                i.state_stamp_ns = s.stamp_ns;
                i.stamp_ns = monotonic_ns();
                self.input_tx.send(&i).expect("inject input");
            }
        }
        n
    }

    /// A forged, empty (obstacle-free) but valid obstacle set for `seq` (token 0).
    pub fn empty_obstacles(&self, seq: u64) {
        self.empty_obstacles_with_token(seq, 0);
    }

    /// A forged, empty but valid obstacle set for `seq`, stamped with `token`.
    pub fn empty_obstacles_with_token(&self, seq: u64, token: u64) {
        let set = ObstacleSet {
            seq,
            stamp_ns: monotonic_ns(),
            token,
            ..ObstacleSet::default()
        };
        self.obstacle_tx.send(&set).expect("inject obstacle set");
    }

    /// A set-point (set-points come from any tool by design).
    pub fn setpoint(&self, y: &[f64]) {
        let mut sp = SetPoint::new(y);
        sp.stamp_ns = monotonic_ns();
        self.setpoint_tx.send(&sp).expect("inject set-point");
    }
}
