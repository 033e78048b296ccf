//! The stall detector: the vehicle sits in a local minimum of V_N, not at its target.
//!
//! A step is stalled when, over the whole window (`stall_window_s`),
//! * no sample of y and none of y_a lies further than `stall_motion_m` from the
//!   newest one (both stopped moving),
//! * ‖y_a − y_t‖ ≥ `stall_offset_m` on the avoidance outputs (the offset cost is well
//!   above zero: this is not convergence), and
//! * a sensed obstacle is in contact with the plan now ([`in_contact`]).
//!
//! A stall begins at the first sample of the window that detected it, and ends at
//! the first step that fails one of the conditions. The window is a ring buffer
//! allocated once.

use common::msg::{Obstacle, ObstacleKind};
use common::scenario::EscapeConfig;

/// Thresholds of the detector (from `[controller.escape]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StallThresholds {
    /// Window length, samples (≥ 2).
    pub window: usize,
    /// Sample time, s.
    pub ts: f64,
    /// Largest motion over the window that counts as stopped, m.
    pub motion: f64,
    /// Smallest ‖y_a − y_t‖ that counts as a positive offset, m.
    pub offset: f64,
}

impl StallThresholds {
    /// The thresholds of a validated `[controller.escape]` at sample time `ts`.
    pub fn from_config(c: &EscapeConfig, ts: f64) -> StallThresholds {
        StallThresholds {
            window: ((c.stall_window_s / ts).round() as usize).max(2),
            ts,
            motion: c.stall_motion_m,
            offset: c.stall_offset_m,
        }
    }
}

/// What the detector has seen over the run (`controller_summary.json`, key `stall`).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StallReport {
    /// Stalls detected (episodes).
    pub episodes: u64,
    /// Steps spent stalled.
    pub stalled_steps: u64,
    /// Simulation time at which the first stall began, s.
    pub first_began_s: Option<f64>,
    /// Simulation time at which the latest stall began, s.
    pub last_began_s: Option<f64>,
    /// Whether the run ended stalled.
    pub stalled_at_end: bool,
}

/// Ring-buffer stall detector over d avoidance outputs.
#[derive(Debug, Clone)]
pub struct StallDetector {
    th: StallThresholds,
    d: usize,
    /// y and y_a of the window, `window · d` each, ring ordered by `head`.
    y: Vec<f64>,
    ya: Vec<f64>,
    len: usize,
    head: usize,
    stalled: bool,
    report: StallReport,
}

impl StallDetector {
    /// A detector over `d` outputs.
    pub fn new(th: StallThresholds, d: usize) -> StallDetector {
        StallDetector {
            th,
            d,
            y: vec![0.0; th.window * d],
            ya: vec![0.0; th.window * d],
            len: 0,
            head: 0,
            stalled: false,
            report: StallReport::default(),
        }
    }

    /// Forgets the window (a new run, or a new set-point): detection restarts.
    pub fn clear(&mut self) {
        self.len = 0;
        self.head = 0;
        self.stalled = false;
    }

    /// Forgets the window and the report (a new run).
    pub fn reset(&mut self) {
        self.clear();
        self.report = StallReport::default();
    }

    /// Whether the newest step was stalled.
    pub fn stalled(&self) -> bool {
        self.stalled
    }

    /// The run's report.
    pub fn report(&self) -> StallReport {
        StallReport {
            stalled_at_end: self.stalled,
            ..self.report
        }
    }

    /// Takes one step at simulation time `t`: y, y_a and the set-point in force
    /// (d values each, the avoidance outputs) and whether a sensed obstacle is in
    /// contact with the plan. Returns whether the step is stalled. A non-finite
    /// sample clears the window.
    pub fn update(&mut self, t: f64, y: &[f64], ya: &[f64], target: &[f64], contact: bool) -> bool {
        let d = self.d;
        if y.len() < d || ya.len() < d || target.len() < d {
            self.clear();
            return false;
        }
        if !y[..d].iter().chain(&ya[..d]).all(|v| v.is_finite()) {
            self.clear();
            return false;
        }
        let w = self.th.window;
        let slot = self.head * d;
        self.y[slot..slot + d].copy_from_slice(&y[..d]);
        self.ya[slot..slot + d].copy_from_slice(&ya[..d]);
        self.head = (self.head + 1) % w;
        self.len = (self.len + 1).min(w);
        let was = self.stalled;
        self.stalled = self.len == w
            && contact
            && dist(&ya[..d], &target[..d]) >= self.th.offset
            && spread(&self.y, &y[..d]) <= self.th.motion
            && spread(&self.ya, &ya[..d]) <= self.th.motion;
        if self.stalled {
            self.report.stalled_steps += 1;
            if !was {
                let began = (t - (w - 1) as f64 * self.th.ts).max(0.0);
                self.report.episodes += 1;
                self.report.first_began_s.get_or_insert(began);
                self.report.last_began_s = Some(began);
            }
        }
        self.stalled
    }
}

/// The largest distance of a sample in `ring` (rows of `newest.len()`) from `newest`.
fn spread(ring: &[f64], newest: &[f64]) -> f64 {
    ring.chunks_exact(newest.len())
        .map(|p| dist(p, newest))
        .fold(0.0, f64::max)
}

/// Euclidean distance of two points of equal dimension.
pub(crate) fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (p - q) * (p - q))
        .sum::<f64>()
        .sqrt()
}

/// A radius that contains the obstacle: the sphere's radius, the box's half
/// diagonal, the ellipsoid's longest semi-axis (1/√λ_min of its shape matrix).
/// `None` for an invalid primitive.
pub fn bounding_radius(ob: &Obstacle) -> Option<f64> {
    let r = match ob.check().ok()? {
        ObstacleKind::Sphere => ob.radius,
        ObstacleKind::Box => ob.half_extents.iter().map(|h| h * h).sum::<f64>().sqrt(),
        ObstacleKind::Ellipsoid => {
            let e = nalgebra::Matrix3::from_row_slice(&ob.matrix);
            let lmin = nalgebra::SymmetricEigen::new(e).eigenvalues.min();
            1.0 / lmin.max(1e-300).sqrt()
        }
    };
    r.is_finite().then_some(r)
}

/// Whether a sensed obstacle is in contact with the plan: the avoidance cost is
/// positive (a predicted output or y_a is inside a penalty region), or an obstacle's
/// surface (its bounding sphere) lies within `contact_m` of y or y_a (first d
/// components; obstacles are in the avoidance outputs' coordinates).
pub fn in_contact(
    obstacles: &[Obstacle],
    y: &[f64],
    ya: &[f64],
    cost_avoid: f64,
    contact_m: f64,
) -> bool {
    if obstacles.is_empty() {
        return false;
    }
    if cost_avoid > 0.0 {
        return true;
    }
    let d = y.len().min(ya.len()).min(3);
    obstacles.iter().any(|ob| {
        bounding_radius(ob).is_some_and(|r| {
            let c = &ob.center[..d];
            dist(&y[..d], c) - r <= contact_m || dist(&ya[..d], c) - r <= contact_m
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn detector() -> StallDetector {
        // 2 s at Ts = 10 ms, 5 cm of motion, 1 m of offset.
        let th = StallThresholds {
            window: 200,
            ts: 0.01,
            motion: 0.05,
            offset: 1.0,
        };
        StallDetector::new(th, 3)
    }

    /// Held in front of an obstacle, 12 m short of the target: stalled once the
    /// window is full, with the time the window began, and reported as a stall.
    #[test]
    fn stuck_window_is_detected_with_its_start_time() {
        let mut s = detector();
        let target = [14.0, 0.0, 10.0];
        let mut first = None;
        for k in 0..400 {
            let t = k as f64 * 0.01;
            // Tiny jitter, well under the motion threshold.
            let e = 1e-3 * (k as f64).sin();
            let y = [-2.0 + e, e, 10.0];
            let ya = [-1.9, 0.0, 10.0 + e];
            if s.update(t, &y, &ya, &target, true) && first.is_none() {
                first = Some(k);
            }
        }
        assert_eq!(first, Some(199), "stalled exactly when the window fills");
        let r = s.report();
        assert_eq!(r.episodes, 1);
        assert_eq!(r.stalled_steps, 201);
        assert!(r.stalled_at_end);
        assert!((r.first_began_s.unwrap() - 0.0).abs() < 1e-9, "{r:?}");
    }

    /// Slow but moving (5 cm/s, 10 cm over the window): never stalled; neither is a
    /// still vehicle at its target, nor one out of contact.
    #[test]
    fn slow_motion_convergence_and_no_contact_are_no_stall() {
        let target = [14.0, 0.0, 10.0];
        let mut slow = detector();
        let mut at_target = detector();
        let mut free = detector();
        for k in 0..2000 {
            let t = k as f64 * 0.01;
            let p = [-2.0 + 0.05 * t, 0.0, 10.0];
            assert!(
                !slow.update(t, &p, &p, &target, true),
                "false alarm at t = {t}"
            );
            assert!(!at_target.update(t, &[13.5, 0.0, 10.0], &target, &target, true));
            assert!(!free.update(t, &[-2.0, 0.0, 10.0], &[-1.9, 0.0, 10.0], &target, false));
        }
        for s in [slow, at_target, free] {
            assert_eq!(s.report(), StallReport::default());
        }
    }

    /// A stall ends when the vehicle moves again, and a second one is a new episode.
    #[test]
    fn stall_ends_on_motion_and_counts_episodes() {
        let mut s = detector();
        let target = [14.0, 0.0, 10.0];
        let mut t = 0.0;
        let mut run = |s: &mut StallDetector, x: &dyn Fn(f64) -> f64, n: usize| {
            let mut last = false;
            for _ in 0..n {
                let p = [x(t), 0.0, 10.0];
                last = s.update(t, &p, &p, &target, true);
                t += 0.01;
            }
            last
        };
        assert!(run(&mut s, &|_| 0.0, 300));
        assert!(!run(&mut s, &|t| t, 50));
        assert!(run(&mut s, &|_| 5.0, 300));
        let r = s.report();
        assert_eq!(r.episodes, 2);
        assert!(r.last_began_s.unwrap() > r.first_began_s.unwrap());
    }

    #[test]
    fn contact_by_distance_or_avoidance_cost() {
        let obs = [Obstacle::sphere([0.0, 0.0, 10.0], 2.0)];
        let far = [-5.0, 0.0, 10.0];
        let near = [-2.3, 0.0, 10.0];
        assert!(!in_contact(&obs, &far, &far, 0.0, 0.5));
        assert!(in_contact(&obs, &near, &far, 0.0, 0.5));
        assert!(in_contact(&obs, &far, &far, 1e-3, 0.5));
        assert!(!in_contact(&[], &near, &near, 1.0, 0.5));
    }
}
