//! The solver in trouble: every failing QP status is a status of the
//! step, never an error. A scripted backend returns each status in turn; the
//! controller must fall back to the Lemma-3 shifted candidate (or the best
//! iterate) with an input inside the bounds, and never use a non-finite iterate.

use std::time::{Duration, Instant};

use common::scenario::Scenario;
use controller::design::Design;
use controller::problem::Problem;
use controller::qp::{QpData, QpError, QpOutcome, QpSolver, QpStatus};
use controller::{Controller, Status};

/// A backend that reports `status` and leaves `fill` in its solution.
struct Scripted {
    status: QpStatus,
    fill: f64,
    z: Vec<f64>,
    fail_update: bool,
}

impl QpSolver for Scripted {
    fn name(&self) -> &'static str {
        "scripted"
    }
    fn update(&mut self, data: &QpData) -> Result<(), QpError> {
        if self.fail_update {
            return Err(QpError("forced update failure".into()));
        }
        self.z.resize(data.q.len(), 0.0);
        Ok(())
    }
    fn solve(&mut self, _deadline: Option<Instant>) -> QpOutcome {
        self.z.fill(self.fill);
        QpOutcome {
            status: self.status,
            iterations: 7,
        }
    }
    fn solution(&self) -> &[f64] {
        &self.z
    }
}

fn scenario() -> Scenario {
    controller::testing::load("ball_plate_t1.toml")
}

fn controller_with(s: &Scenario, status: QpStatus, fill: f64, fail_update: bool) -> Controller {
    let d = Design::from_scenario(s).expect("design");
    let pb = Problem::new(d, s);
    let solver = Scripted {
        status,
        fill,
        z: Vec::new(),
        fail_update,
    };
    Controller::with_solver(pb, Box::new(solver), 3, 1e-4)
}

#[test]
fn every_failing_status_falls_back_inside_the_bounds() {
    let s = scenario();
    let (lo, hi) = s.input_bounds();
    // A reference controller gives the warm start both runs share.
    let mut reference = Controller::from_scenario(&s).unwrap();
    let x0 = s.plant.x0.clone();
    let target = s.controller.target.clone();
    reference.step(&x0, &[], &target, Duration::from_secs(5));
    let cases = [
        ("infeasible", QpStatus::Infeasible, 0.0, false),
        ("numerical failure", QpStatus::Failed, 0.0, false),
        (
            "deadline with a NaN iterate",
            QpStatus::Deadline,
            f64::NAN,
            false,
        ),
        (
            "max iterations with an inf iterate",
            QpStatus::MaxIterations,
            f64::INFINITY,
            false,
        ),
        ("data update refused", QpStatus::Solved, 0.0, true),
    ];
    for (name, status, fill, fail_update) in cases {
        let mut c = controller_with(&s, status, fill, fail_update);
        // Two steps: the first has no previous plan (cold), the second a shifted one.
        for k in 0..2 {
            let out = c.step(&x0, &[], &target, Duration::from_millis(200));
            assert!(
                matches!(out.status, Status::DeadlineFallback | Status::SafeStop),
                "{name}, step {k}: status {:?}",
                out.status
            );
            assert!(
                out.u.iter().all(|v| v.is_finite()),
                "{name}: non-finite input {:?}",
                out.u
            );
            for i in 0..out.u.len() {
                assert!(
                    out.u[i] >= lo[i] - 1e-9 && out.u[i] <= hi[i] + 1e-9,
                    "{name}: u out of bounds {:?}",
                    out.u
                );
            }
            assert!(
                out.cost.is_finite() || out.status == Status::SafeStop,
                "{name}: cost {}",
                out.cost
            );
        }
    }
}

#[test]
fn a_tiny_time_budget_is_a_status_not_an_error() {
    let s = scenario();
    let mut c = Controller::from_scenario(&s).unwrap();
    let x0 = s.plant.x0.clone();
    let target = s.controller.target.clone();
    for _ in 0..3 {
        let out = c.step(&x0, &[], &target, Duration::from_micros(1));
        assert_eq!(out.status, Status::DeadlineFallback);
        assert!(out.u.iter().all(|v| v.is_finite()));
    }
}
