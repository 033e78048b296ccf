//! The monitor's aggregate of the telemetry it received: pure, no IPC, no terminal.
//!
//! Everything the dashboard shows is computed here from [`Telemetry`] messages (and,
//! when the scenario is known, the plant's published output), so the rendering and
//! its tests need no running system. Buffers are allocated once, at construction.

use std::collections::VecDeque;

use common::msg::{InputStatus, MAX_OUTPUT, Telemetry};

/// Why a telemetry message was not taken into the aggregate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// `ny` exceeds the message capacity.
    Dimension,
    /// `status` is not a known [`InputStatus`].
    Status,
    /// A number (solve time aside) is NaN or infinite.
    NonFinite,
}

/// Counts of rejected telemetry messages, by kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rejected {
    /// `ny` over capacity.
    pub dimension: u64,
    /// Unknown status code.
    pub status: u64,
    /// Non-finite cost, y_a or target.
    pub non_finite: u64,
    /// Plant states that failed [`common::msg::State::check`] (output error feed).
    pub states: u64,
    /// Inputs that failed [`common::msg::Input::check`] (output error feed).
    pub inputs: u64,
}

impl Rejected {
    /// Rejected telemetry messages.
    pub fn telemetry(&self) -> u64 {
        self.dimension + self.status + self.non_finite
    }
}

pub use common::stats::Percentiles;

/// The monitor's view of a run, updated message by message.
#[derive(Debug, Clone)]
pub struct MonitorState {
    /// Steps received, by [`InputStatus`] (index = raw status).
    pub status_counts: [u64; 4],
    /// Steps the controller answered while the monitor missed their telemetry
    /// (sequence gaps: the subscriber's buffer overflowed between two polls).
    pub missed: u64,
    /// Rejected messages, by kind.
    pub rejected: Rejected,
    /// Steps whose obstacle set was stale (flag 2).
    pub stale_steps: u64,
    /// Steps with an active soft-constraint slack (flag 1).
    pub slack_steps: u64,
    /// The newest accepted message.
    pub last: Option<Telemetry>,
    /// Most obstacles in view in one step so far.
    pub max_obstacles: u32,
    /// ‖y − y_t‖ of the plant's newest published state, when the output map is known.
    pub output_error: Option<f64>,
    /// Times a new run was detected (the sequence restarted).
    pub restarts: u64,
    window: VecDeque<f64>,
    capacity: usize,
    scratch: Vec<f64>,
    next_seq: Option<u64>,
}

impl MonitorState {
    /// An empty aggregate whose solve-time window holds the last `window` steps (≥ 1).
    pub fn new(window: usize) -> Self {
        let capacity = window.max(1);
        MonitorState {
            status_counts: [0; 4],
            missed: 0,
            rejected: Rejected::default(),
            stale_steps: 0,
            slack_steps: 0,
            last: None,
            max_obstacles: 0,
            output_error: None,
            restarts: 0,
            window: VecDeque::with_capacity(capacity),
            capacity,
            scratch: Vec::with_capacity(capacity),
            next_seq: None,
        }
    }

    /// Checks a message before it is counted.
    pub fn check(t: &Telemetry) -> Result<(), Rejection> {
        if t.ny as usize > MAX_OUTPUT {
            return Err(Rejection::Dimension);
        }
        if InputStatus::from_u32(t.status).is_none() {
            return Err(Rejection::Status);
        }
        let ny = t.ny as usize;
        let finite = [t.cost, t.cost_stage, t.cost_offset, t.cost_avoid]
            .iter()
            .chain(&t.y_a[..ny])
            .chain(&t.target[..ny])
            .all(|v| v.is_finite());
        if !finite {
            return Err(Rejection::NonFinite);
        }
        Ok(())
    }

    /// Takes one telemetry message: counted by status, or counted as rejected.
    pub fn push(&mut self, t: &Telemetry) {
        if let Err(r) = Self::check(t) {
            match r {
                Rejection::Dimension => self.rejected.dimension += 1,
                Rejection::Status => self.rejected.status += 1,
                Rejection::NonFinite => self.rejected.non_finite += 1,
            }
            return;
        }
        match self.next_seq {
            Some(next) if t.seq > next => self.missed += t.seq - next,
            Some(next) if t.seq + 1 < next => self.restarts += 1,
            _ => {}
        }
        self.next_seq = Some(t.seq + 1);
        self.status_counts[t.status as usize] += 1;
        if t.flags & Telemetry::FLAG_STALE_OBSTACLES != 0 {
            self.stale_steps += 1;
        }
        if t.flags & Telemetry::FLAG_SLACK != 0 {
            self.slack_steps += 1;
        }
        self.max_obstacles = self.max_obstacles.max(t.n_obstacles);
        if self.window.len() == self.capacity {
            self.window.pop_front();
        }
        self.window.push_back(t.solve_ns as f64 * 1e-3);
        self.last = Some(*t);
    }

    /// Records ‖y − y_t‖ of the newest plant output against the newest target
    /// (ignored while no telemetry gave a target, or when a value is not finite).
    pub fn push_output(&mut self, y: &[f64]) {
        let Some(t) = &self.last else { return };
        let n = (t.ny as usize).min(y.len());
        let e2: f64 = (0..n).map(|i| (y[i] - t.target[i]).powi(2)).sum();
        if e2.is_finite() {
            self.output_error = Some(e2.sqrt());
        }
    }

    /// Steps received (accepted messages).
    pub fn received(&self) -> u64 {
        self.status_counts.iter().sum()
    }

    /// Steps that did not use a solved plan: `deadline_fallback` plus `safe_stop`.
    pub fn fallbacks(&self) -> u64 {
        self.status_counts[InputStatus::DeadlineFallback as usize]
            + self.status_counts[InputStatus::SafeStop as usize]
    }

    /// ‖y_a − y_t‖ of the newest message: how far the artificial steady state sits from the target.
    pub fn offset_error(&self) -> Option<f64> {
        let t = self.last.as_ref()?;
        let n = t.ny as usize;
        let e2: f64 = (0..n).map(|i| (t.y_a[i] - t.target[i]).powi(2)).sum();
        Some(e2.sqrt())
    }

    /// Solve-time percentiles over the window (nearest rank), µs; all zero when empty.
    pub fn percentiles(&mut self) -> Percentiles {
        self.scratch.clear();
        self.scratch
            .extend(self.window.iter().copied().filter(|v| !v.is_nan()));
        self.scratch.sort_unstable_by(f64::total_cmp);
        Percentiles::of_sorted(&self.scratch).unwrap_or(Percentiles {
            n: 0,
            p50: 0.0,
            p90: 0.0,
            p99: 0.0,
            max: 0.0,
        })
    }

    /// Capacity of the solve-time window, steps.
    pub fn window_capacity(&self) -> usize {
        self.capacity
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tel(seq: u64, status: InputStatus, solve_us: u64) -> Telemetry {
        let mut t = Telemetry {
            seq,
            solve_ns: solve_us * 1000,
            status: status as u32,
            ny: 2,
            ..Telemetry::default()
        };
        t.y_a[0] = 3.0;
        t.target[0] = 3.0;
        t.target[1] = 4.0;
        t
    }

    #[test]
    fn counts_statuses_gaps_and_rejections() {
        let mut s = MonitorState::new(10);
        s.push(&tel(0, InputStatus::Optimal, 100));
        s.push(&tel(1, InputStatus::IterationLimit, 200));
        s.push(&tel(5, InputStatus::SafeStop, 300));
        let mut bad = tel(6, InputStatus::Optimal, 1);
        bad.cost = f64::NAN;
        s.push(&bad);
        bad.cost = 0.0;
        bad.status = 9;
        s.push(&bad);
        bad.status = 0;
        bad.ny = 99;
        s.push(&bad);
        assert_eq!(s.status_counts, [1, 1, 0, 1]);
        assert_eq!(s.missed, 3);
        assert_eq!(s.fallbacks(), 1);
        assert_eq!(
            s.rejected,
            Rejected {
                dimension: 1,
                status: 1,
                non_finite: 1,
                ..Rejected::default()
            }
        );
        assert_eq!(s.offset_error(), Some(4.0));
        s.push(&tel(0, InputStatus::Optimal, 100));
        assert_eq!(s.restarts, 1);
    }

    #[test]
    fn window_percentiles_keep_the_newest_steps() {
        let mut s = MonitorState::new(100);
        for k in 0..300 {
            s.push(&tel(k, InputStatus::Optimal, k + 1));
        }
        let p = s.percentiles();
        assert_eq!(p.n, 100);
        assert_eq!(p.p50, 250.0);
        assert_eq!(p.p99, 299.0);
        assert_eq!(p.max, 300.0);
        s.push_output(&[3.0, 0.0]);
        assert_eq!(s.output_error, Some(4.0));
    }
}
