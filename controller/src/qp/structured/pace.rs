//! The iteration clock: whether one more iteration still ends before the
//! deadline.
//!
//! A loop that only asks "is the deadline past?" before an iteration ends up to
//! one iteration after it, and at long horizons one iteration is a large share
//! of the budget. Each loop instead keeps a decaying maximum of its own iteration's
//! wall time and starts an iteration only if that much time is left: a slow
//! iteration (preemption, cold caches) is remembered for a few iterations.
//! Each new run of the loop (the next solve) halves the estimate first: a run
//! that cannot start measures nothing, and without the halving one slow
//! iteration (a page fault, a preemption) could keep every later solve from
//! starting.

use std::time::{Duration, Instant};

/// Per iteration, the share of the estimate kept when the iteration was faster.
const DECAY: f64 = 0.9;
/// The share of the estimate kept from one run of the loop to the next.
const RUN_DECAY: f64 = 0.5;

/// The decaying-maximum estimate of one iteration of a loop, and the start of
/// the iteration in progress.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Pace {
    est: Duration,
    started: Option<Instant>,
}

impl Pace {
    /// A loop (re)starts: the gap since the last run is not timed, and the
    /// last run's estimate counts half (its problem may have been harder).
    pub(super) fn restart(&mut self) {
        self.started = None;
        self.est = self.est.mul_f64(RUN_DECAY);
    }

    /// At the top of an iteration at `now`: folds in the time since the last
    /// call (one iteration) and answers whether another iteration ends by
    /// `deadline` (always, without one).
    pub(super) fn next_fits(&mut self, now: Instant, deadline: Option<Instant>) -> bool {
        if let Some(t) = self.started.replace(now) {
            let dt = now.saturating_duration_since(t);
            self.est = dt.max(self.est.mul_f64(DECAY));
        }
        deadline.is_none_or(|dl| now + self.est < dl)
    }

    /// The current estimate of one iteration.
    #[cfg(test)]
    pub(super) fn estimate(&self) -> Duration {
        self.est
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_iteration_starts_only_if_its_estimate_fits() {
        let t0 = Instant::now();
        let mut p = Pace::default();
        // no estimate yet: only a past deadline stops the loop
        assert!(!p.next_fits(t0, Some(t0)));
        p.restart();
        assert!(p.next_fits(t0, Some(t0 + Duration::from_nanos(1))));
        assert!(p.next_fits(t0 + Duration::from_millis(2), None));
        assert_eq!(p.estimate(), Duration::from_millis(2));
        let now = t0 + Duration::from_millis(3);
        // 1 ms elapsed: the estimate keeps 0.9 · 2 ms
        assert!(!p.next_fits(now, Some(now + Duration::from_millis(1))));
        assert_eq!(p.estimate(), Duration::from_micros(1800));
        assert!(p.next_fits(now, Some(now + Duration::from_millis(2))));
    }

    #[test]
    fn a_slow_iteration_keeps_later_runs_from_starting_only_a_few_times() {
        let t0 = Instant::now();
        let mut p = Pace::default();
        p.next_fits(t0, None);
        p.next_fits(t0 + Duration::from_millis(20), None);
        // halved at each run, 20 → 10 → 5 → 2.5 ms: only the first run of a
        // 6 ms budget is refused
        let mut started = Vec::new();
        for run in 1..=3u64 {
            p.restart();
            let now = t0 + Duration::from_secs(run);
            started.push(p.next_fits(now, Some(now + Duration::from_millis(6))));
        }
        assert_eq!(started, [false, true, true]);
        assert_eq!(p.estimate(), Duration::from_micros(2500));
    }

    #[test]
    fn a_restart_does_not_time_the_gap_between_loops() {
        let t0 = Instant::now();
        let mut p = Pace::default();
        p.next_fits(t0, None);
        p.next_fits(t0 + Duration::from_millis(1), None);
        p.restart();
        // ten seconds between two solves are not an iteration
        p.next_fits(t0 + Duration::from_secs(10), None);
        assert_eq!(p.estimate(), Duration::from_micros(500));
    }
}
