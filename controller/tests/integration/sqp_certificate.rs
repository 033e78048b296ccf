//! The one-QP optimality certificate of the SQP loop.
//!
//! A step may end after a single QP when no avoidance penalty is active at the
//! QP's plan (true penalty zero, QP slack terms zero): the plan is then a global
//! minimiser of eq. (15) and a confirming QP would return it again. These tests
//! check that claim independently: a second controller is started *from* each
//! certified plan (`step_from`) and must not find a plan with a noticeably
//! lower V_N, and the Clarabel backend (run with its own full SQP loop) must
//! reach the same V_N.

use std::time::Duration;

use common::scenario::QpBackend;
use controller::testing::{ClosedLoop, load as scenario, spheres_ahead};
use controller::{Controller, Status};

/// Closed loop on the prediction model; for every certified (one-QP, optimal)
/// step, re-solves from the certified plan and with Clarabel.
/// `rel_tol` bounds how much a further QP may lower V_N (relative): the
/// certificate is exact, so only the QP's own accuracy (`qp_tol`) shows.
fn check(name: &str, steps: usize, n_spheres: usize, qp_tol: f64, rel_tol: f64) {
    let mut s = scenario(name);
    s.controller.solver.qp_tol = qp_tol;
    let budget = Duration::from_secs(5);
    let mut cl = ClosedLoop::on_prediction(&s)
        .expect("controller")
        .with_budget(budget);
    let mut again = Controller::from_scenario(&s).expect("controller");
    let mut sc = s.clone();
    sc.controller.solver.qp_backend = QpBackend::Clarabel;
    sc.controller.solver.qp_tol = 1e-9;
    let mut reference = Controller::from_scenario(&sc).expect("controller");
    let target = s.controller.target.clone();
    let mut certified = 0;
    for k in 0..steps {
        let x = cl.x.clone();
        let obs = if n_spheres > 0 {
            spheres_ahead(n_spheres, &x, &target)
        } else {
            Vec::new()
        };
        let out = cl.control(&obs).clone();
        let r = reference.step(&x, &obs, &target, budget).clone();
        if out.sqp_iters == 1 && out.status == Status::Optimal {
            certified += 1;
            assert!(
                out.cost_avoid == 0.0,
                "{name} step {k}: certified with a penalty"
            );
            let plan = cl.ctl.plan().clone();
            let o2 = again.step_from(&plan, &x, &obs, &target, budget).clone();
            let tol = rel_tol * out.cost.abs().max(1.0);
            assert!(
                o2.cost >= out.cost - tol,
                "{name} step {k}: a QP from the certified plan improved V_N {} → {}",
                out.cost,
                o2.cost
            );
            // Clarabel (full SQP, no certificate needed) reaches the same V_N.
            let rel = (r.cost - out.cost).abs() / out.cost.abs().max(1.0);
            assert!(
                rel <= 1e-4,
                "{name} step {k}: certified V_N {} vs Clarabel {} (rel {rel:e})",
                out.cost,
                r.cost
            );
        }
        cl.advance(&out.u);
    }
    assert!(
        certified * 4 >= steps,
        "{name}: only {certified} of {steps} steps certified"
    );
}

// With the shipped QP tolerance (`qp_tol`, 1e-8) a further QP gains at most the
// SQP's own tolerance (sqp_tol = 1e-4 relative, the decrease below which the loop
// stops anyway); solved to 1e-10 it gains nothing beyond 1e-7.

/// The shipped QP tolerance.
fn shipped_qp_tol() -> f64 {
    scenario("uav_cluttered.toml").controller.solver.qp_tol
}

#[test]
fn certified_uav_steps_are_optimal() {
    check("uav_cluttered.toml", 40, 2, shipped_qp_tol(), 1e-4);
    check("uav_cluttered.toml", 25, 2, 1e-10, 1e-7);
}

#[test]
fn certified_ball_plate_steps_are_optimal() {
    check("ball_plate_t1.toml", 40, 0, shipped_qp_tol(), 1e-4);
    check("ball_plate_t1.toml", 40, 0, 1e-10, 1e-7);
}

/// A backend that reports every solved QP as only `AlmostSolved` (stalled above
/// its tolerance), with the same solution.
struct AlmostOnly(Box<dyn controller::qp::QpSolver>);

impl controller::qp::QpSolver for AlmostOnly {
    fn name(&self) -> &'static str {
        "almost-only"
    }
    fn update(&mut self, data: &controller::qp::QpData) -> Result<(), controller::qp::QpError> {
        self.0.update(data)
    }
    fn solve(&mut self, deadline: Option<std::time::Instant>) -> controller::qp::QpOutcome {
        let mut r = self.0.solve(deadline);
        if r.status == controller::qp::QpStatus::Solved {
            r.status = controller::qp::QpStatus::AlmostSolved;
        }
        r
    }
    fn solution(&self) -> &[f64] {
        self.0.solution()
    }
    fn warm_start_next(&mut self, enable: bool) {
        self.0.warm_start_next(enable);
    }
}

/// The certificate rests on a QP solved to its tolerance: with every QP only
/// `AlmostSolved`, a step ends after one QP only through the SQP's own decrease
/// test, never through the certificate, so (on the ball-on-plate, where most
/// steps are certified) far fewer steps take one QP, and the plans stay those of
/// the real backend.
#[test]
fn almost_solved_qps_do_not_certify() {
    use controller::problem::Problem;
    use controller::qp::{StructuredOptions, StructuredQp};
    let s = scenario("ball_plate_t1.toml");
    let sc = &s.controller.solver;
    let mut real = ClosedLoop::on_prediction(&s)
        .expect("controller")
        .with_budget(Duration::from_secs(5));
    let pb = Problem::new(controller::design::Design::from_scenario(&s).unwrap(), &s);
    let inner = StructuredQp::new(&pb.qp, StructuredOptions::from_config(sc)).unwrap();
    let mut almost = Controller::with_solver(
        pb,
        Box::new(AlmostOnly(Box::new(inner))),
        sc.max_sqp_iters,
        sc.sqp_tol,
    );
    let (budget, target) = (real.budget, real.target.clone());
    let (mut one_real, mut one_almost) = (0, 0);
    for k in 0..30 {
        let x = real.x.clone();
        let a = real.control(&[]).clone();
        let b = almost.step(&x, &[], &target, budget).clone();
        one_real += usize::from(a.sqp_iters == 1);
        one_almost += usize::from(b.sqp_iters == 1);
        let rel = (a.cost - b.cost).abs() / a.cost.abs().max(1.0);
        assert!(rel <= 1e-4, "step {k}: V_N {} vs {}", a.cost, b.cost);
        real.advance(&a.u);
    }
    assert!(
        one_almost * 2 <= one_real,
        "one-QP steps: {one_almost} with AlmostSolved QPs vs {one_real}"
    );
}
