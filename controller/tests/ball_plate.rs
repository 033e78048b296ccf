//! Ball-on-plate closed loop against the nonlinear RK4 plant (issue 3, test 3) and
//! the monotonicity of V_N along it (test 4).

mod util;

use std::time::Duration;

use common::scenario::Discretization;
use controller::{Controller, Status};

struct Run {
    final_err: [f64; 2],
    min_margin: f64,
    y_a: Vec<f64>,
    statuses: Vec<Status>,
    monotone_ok: bool,
    max_sqp: u32,
    ys: Vec<[f64; 2]>,
    slack_steps: usize,
}

fn run(name: &str, disc: Discretization, seconds: f64) -> Run {
    let mut s = util::load(name);
    s.controller.discretization = disc;
    let plant = plant_sim::model::build_model(&s.plant, false).unwrap();
    let mut ctl = Controller::from_scenario(&s).expect("design");
    let ts = s.controller.ts;
    let sub = s.plant.substeps as usize;
    let mut x = s.plant.x0.clone();
    let target = s.controller.target.clone();
    let steps = (seconds / ts).round() as usize;
    let mut min_margin = f64::INFINITY;
    let mut statuses = Vec::new();
    let mut monotone_ok = true;
    let mut max_sqp = 0;
    let mut ys = Vec::new();
    let mut slack_steps = 0;
    let mut y_a = vec![];
    let check = |x: &[f64], mm: &mut f64| {
        let (q1, q2) = util::plate_level(&x[..2]);
        // inside Y1 ∪ Y2 ⇔ min(q1, q2) ≤ 1; margin = 1 − min
        *mm = mm.min(1.0 - q1.min(q2));
    };
    for _ in 0..steps {
        check(&x, &mut min_margin);
        ys.push([x[0], x[1]]);
        let out = ctl.step(&x, &[], &target, Duration::from_secs(10)).clone();
        statuses.push(out.status);
        max_sqp = max_sqp.max(out.sqp_iters);
        if out.cost > out.cost_candidate * (1.0 + 1e-12) + 1e-12 {
            monotone_ok = false;
        }
        if out.slack_active {
            slack_steps += 1;
        }
        y_a = out.y_a.clone();
        for _ in 0..sub {
            util::rk4(plant.as_ref(), &mut x, &out.u, ts / sub as f64);
            check(&x, &mut min_margin);
        }
    }
    Run {
        final_err: [x[0] - target[0], x[1] - target[1]],
        min_margin,
        y_a,
        statuses,
        monotone_ok,
        max_sqp,
        ys,
        slack_steps,
    }
}

#[test]
fn t1_zoh_converges_and_stays_on_plate() {
    let r = run("ball_plate_t1.toml", Discretization::Zoh, 15.0);
    eprintln!(
        "t1 zoh: final error {:?}, min plate margin {:.4}, y_a {:?}, max sqp {}, slack steps {}",
        r.final_err, r.min_margin, r.y_a, r.max_sqp, r.slack_steps
    );
    assert!(
        r.final_err[0].abs() <= 2e-3 && r.final_err[1].abs() <= 2e-3,
        "{:?}",
        r.final_err
    );
    assert!(
        r.min_margin > 0.0,
        "ball left Y1 ∪ Y2: margin {}",
        r.min_margin
    );
    assert!(r.monotone_ok);
    assert!(r.statuses.iter().all(|s| *s != Status::SafeStop));
}
