//! The one-QP optimality certificate of the SQP loop (issue 11).
//!
//! A step may end after a single QP when no avoidance penalty is active at the
//! QP's plan (true penalty zero, QP slack terms zero): the plan is then a global
//! minimiser of eq. (15) and a confirming QP would return it again. These tests
//! check that claim independently: a second controller is started *from* each
//! certified plan (`step_from`) and must not find a plan with a noticeably
//! lower V_N, and the Clarabel backend (run with its own full SQP loop) must
//! reach the same V_N.

use std::time::Duration;

use common::scenario::{QpBackend, Scenario};
use controller::{Controller, Status};

fn scenario(name: &str) -> Scenario {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios")
        .join(name);
    Scenario::load(p).expect("scenario")
}

/// Closed loop on the prediction model; for every certified (one-QP, optimal)
/// step, re-solves from the certified plan and with Clarabel.
/// `rel_tol` bounds how much a further QP may lower V_N (relative): the
/// certificate is exact, so only the QP's own accuracy (`qp_tol`) shows.
fn check(name: &str, steps: usize, n_spheres: usize, qp_tol: f64, rel_tol: f64) {
    let mut s = scenario(name);
    s.controller.solver.qp_tol = qp_tol;
    let mut ctl = Controller::from_scenario(&s).expect("controller");
    let mut again = Controller::from_scenario(&s).expect("controller");
    let mut sc = s.clone();
    sc.controller.solver.qp_backend = QpBackend::Clarabel;
    sc.controller.solver.qp_tol = 1e-9;
    let mut reference = Controller::from_scenario(&sc).expect("controller");
    let d = ctl.design().clone();
    let target = s.controller.target.clone();
    let budget = Duration::from_secs(5);
    let mut x = s.plant.x0.clone();
    let mut certified = 0;
    for k in 0..steps {
        let obs = if n_spheres > 0 {
            controller::penalty::spheres_ahead(n_spheres, &x, &target)
        } else {
            Vec::new()
        };
        let out = ctl.step(&x, &obs, &target, budget).clone();
        let r = reference.step(&x, &obs, &target, budget).clone();
        if out.sqp_iters == 1 && out.status == Status::Optimal {
            certified += 1;
            assert!(
                out.cost_avoid == 0.0,
                "{name} step {k}: certified with a penalty"
            );
            let plan = ctl.plan().clone();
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
        x = d.predict(&x, &out.u);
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
