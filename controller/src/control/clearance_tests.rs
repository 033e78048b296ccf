//! The hard clearance in closed form: a QP whose clearance no plan can reach
//! stays solvable and reports its slack (in both backends, which agree), and
//! the publish check refuses a plan that crosses a newly sensed obstacle when a
//! braking plan keeps it.

use std::time::Duration;

use common::msg::Obstacle;

use super::{ClearAction, Controller, Status};
use crate::clearance::CLEAR_TOL;
use crate::qp::{ClarabelOptions, ClarabelQp, QpSolver, StructuredOptions, StructuredQp};

/// The UAV scenario with horizon `n` and a hard clearance of 1 m.
fn uav(n: usize) -> common::scenario::Scenario {
    let text = std::fs::read_to_string(crate::testing::scenario_path("uav_cluttered.toml"))
        .expect("scenario");
    let text = text
        .replace("horizon = 50", &format!("horizon = {n}"))
        .replace("max_sensed = 8", "max_sensed = 8\nmin_clearance = 1.0");
    crate::testing::parse(&text)
}

/// Position of state x (absolute) of the UAV.
fn position(x: &[f64]) -> [f64; 3] {
    [x[0], x[1], x[2]]
}

#[test]
fn unreachable_clearance_stays_solvable_and_reports_its_slack() {
    let s = uav(20);
    let mut c = Controller::from_scenario(&s).expect("design");
    let x0 = s.plant.x0.clone();
    let p = position(&x0);
    // a point 0.2 m ahead: 1 m about it cannot be left within 0.2 s from rest
    let ob = Obstacle::sphere([p[0] + 0.2, p[1], p[2] + 0.1], 2.0);
    let out = c.step(&x0, &[ob], &s.controller.target, Duration::from_secs(5));
    assert_ne!(out.status, Status::SafeStop);
    assert!(
        out.last_qp.is_some_and(|q| q.converged()),
        "{:?}",
        out.last_qp
    );
    assert!(out.cost.is_finite());
    let cs = c.clearance_step().expect("clearance on");
    assert!(cs.slack_active && cs.deficit > 0.5, "{cs:?}");
    assert_eq!(cs.action, ClearAction::NoSafePlan);
    let cc = c.clearance_counters().expect("clearance on");
    assert_eq!((cc.slack_steps, cc.published_crossing), (1, 1));
    // the last QP in both backends: solved, the same objective, the slack carries the deficit
    let qp = c.problem().qp.clone();
    let mut cl = ClarabelQp::new(
        &qp,
        ClarabelOptions {
            tol: 1e-9,
            max_iter: 200,
        },
    )
    .expect("clarabel");
    let mut st = StructuredQp::new(&qp, StructuredOptions::default()).expect("structured");
    st.update(&qp).expect("update");
    let (rc, rs) = (cl.solve(None), st.solve(None));
    assert!(
        rc.status.converged() && rs.status.converged(),
        "{rc:?} {rs:?}"
    );
    let (oc, os) = (qp.objective(cl.solution()), qp.objective(st.solution()));
    assert!((oc - os).abs() <= 1e-6 * oc.abs().max(1.0), "{oc} vs {os}");
    assert!(qp.violation(st.solution()) <= 1e-6);
    let slack = qp.layout.av(5) + qp.layout.n_av - 1;
    for z in [cl.solution(), st.solution()] {
        assert!(z[slack] > 0.5, "slack of y(5): {}", z[slack]);
    }
}

#[test]
fn fallback_refuses_a_plan_crossing_a_newly_sensed_obstacle() {
    let s = uav(150);
    let mut c = Controller::from_scenario(&s).expect("design");
    let x0 = s.plant.x0.clone();
    let yt = s.controller.target.clone();
    c.step(&x0, &[], &yt, Duration::from_secs(5));
    // the plan's end, well away from the vehicle: a point sensed there now
    let pb = c.problem();
    let mut y = [0.0; 3];
    pb.point_output(c.plan(), pb.design.horizon, &mut y);
    let p = position(&x0);
    let dist = (0..3).map(|i| (y[i] - p[i]).powi(2)).sum::<f64>().sqrt();
    assert!(dist > 2.5, "the plan ends {dist} m from the vehicle");
    let ob = Obstacle::sphere(y, 2.0);
    // no time for a QP: the shifted plan, which crosses the new point's clearance
    let out = c.step(&x0, &[ob], &yt, Duration::ZERO);
    assert_eq!(out.status, Status::DeadlineFallback);
    assert!(c.problem().clearance_deficit(c.candidate()) > 0.5);
    let cs = c.clearance_step().expect("clearance on");
    assert!(
        matches!(cs.action, ClearAction::Braking | ClearAction::Stop),
        "{cs:?}"
    );
    assert!(cs.slack_active && cs.deficit <= CLEAR_TOL, "{cs:?}");
    assert!(c.problem().clearance_deficit(c.plan()) <= CLEAR_TOL);
    let cc = c.clearance_counters().expect("clearance on");
    assert_eq!(cc.replaced_by_braking + cc.replaced_by_stop, 1, "{cc:?}");
    assert_eq!(cc.published_crossing, 0);
}

/// Off by default: no clearance rows, slack or report.
#[test]
fn clearance_is_off_by_default() {
    let s = crate::testing::load("uav_cluttered.toml");
    let c = Controller::from_scenario(&s).expect("design");
    assert!(c.clearance_step().is_none() && c.clearance_counters().is_none());
    let on = Controller::from_scenario(&uav(50)).expect("design");
    let (a, b) = (c.problem().qp.layout.n_av, on.problem().qp.layout.n_av);
    assert_eq!(b, a + 1);
}

/// The window-wall scenario loads with its map and its clearance.
#[test]
fn window_wall_scenario_is_valid() {
    let s = crate::testing::load("uav_window.toml");
    assert_eq!(s.controller.avoidance.min_clearance, 1.0);
    assert!(s.map_path().is_some_and(|p| p.is_file()));
    let map = common::map::Map::load(&s.map_path().unwrap()).expect("map");
    assert_eq!(map.obstacles.len(), 4);
}
