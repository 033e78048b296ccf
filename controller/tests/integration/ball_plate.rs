//! Ball-on-plate closed loop against the nonlinear RK4 plant, and the
//! monotonicity of V_N along it.

use std::time::Duration;

use common::scenario::{Discretization, Scenario};
use controller::testing::{self, ClosedLoop};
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
    run_with(name, disc, seconds, |_| {})
}

/// The plate Y1 ∪ Y2 of the paper's ball-on-plate (no margin): the two
/// quadratic forms yᵀE₁y and yᵀE₂y; the ball is on the plate when either is ≤ 1.
fn plate_level(y: &[f64]) -> (f64, f64) {
    let q1 = 16.0 * y[0] * y[0] + 0.5 * y[1] * y[1];
    let q2 = 5.8551 * y[0] * y[0] + 2.0 * 7.3707 * y[0] * y[1] + 10.6449 * y[1] * y[1];
    (q1, q2)
}

/// [`run`] on the scenario as `tweak` leaves it.
fn run_with(
    name: &str,
    disc: Discretization,
    seconds: f64,
    tweak: impl FnOnce(&mut Scenario),
) -> Run {
    let mut s = testing::load(name);
    s.controller.discretization = disc;
    tweak(&mut s);
    let mut cl = ClosedLoop::on_plant(&s).expect("closed loop");
    let ts = s.controller.ts;
    let target = cl.target.clone();
    let steps = (seconds / ts).round() as usize;
    let mut min_margin = f64::INFINITY;
    let mut statuses = Vec::new();
    let mut monotone_ok = true;
    let mut max_sqp = 0;
    let mut ys = Vec::new();
    let mut slack_steps = 0;
    let mut y_a = vec![];
    let check = |x: &[f64], mm: &mut f64| {
        let (q1, q2) = plate_level(&x[..2]);
        // inside Y1 ∪ Y2 ⇔ min(q1, q2) ≤ 1; margin = 1 − min
        *mm = mm.min(1.0 - q1.min(q2));
    };
    for _ in 0..steps {
        check(&cl.x, &mut min_margin);
        ys.push([cl.x[0], cl.x[1]]);
        let out = cl.control(&[]).clone();
        statuses.push(out.status);
        max_sqp = max_sqp.max(out.sqp_iters);
        if out.cost > out.cost_candidate * (1.0 + 1e-12) + 1e-12 {
            monotone_ok = false;
        }
        if out.slack_active {
            slack_steps += 1;
        }
        y_a = out.y_a.clone();
        cl.advance_observed(&out.u, |x| check(x, &mut min_margin));
    }
    let x = &cl.x;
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
    assert_reaches_on_plate(&r, 2e-3);
}

/// The run ends within `tol` of the target in each output, the ball never left
/// Y1 ∪ Y2 (samples and substeps), V_N never rose above the candidate's, and no
/// step was a safe stop.
fn assert_reaches_on_plate(r: &Run, tol: f64) {
    assert!(
        r.final_err[0].abs() <= tol && r.final_err[1].abs() <= tol,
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

/// The terminal invariant set's scenario stays on the plate between the samples
/// too (the margin is checked at every RK4 substep). With t1's avoidance margin of
/// 0.15 the freer plan keeps that margin at the samples but cuts the plate's
/// corner between two of them, which is why the scenario ships with 0.2; this
/// test checks both.
#[test]
fn t1_invariant_set_stays_on_plate_between_samples() {
    let dir = std::env::temp_dir().join(format!("inv-bp-{}", std::process::id()));
    let cache = |s: &mut Scenario| {
        s.controller.invariant_set.cache_dir = dir.clone();
    };
    let r = run_with(
        "ball_plate_t1_invariant.toml",
        Discretization::Zoh,
        15.0,
        cache,
    );
    eprintln!(
        "t1 invariant set: final error {:?}, min plate margin {:.4}, max sqp {}",
        r.final_err, r.min_margin, r.max_sqp
    );
    assert_reaches_on_plate(&r, 1e-2);
    let tight = run_with(
        "ball_plate_t1_invariant.toml",
        Discretization::Zoh,
        15.0,
        |s| {
            cache(s);
            s.controller.avoidance.margin = 0.15;
        },
    );
    eprintln!("with margin 0.15: min plate margin {:.4}", tight.min_margin);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(tight.min_margin < 0.0, "margin {}", tight.min_margin);
}

/// g2 of the paper with the safety level γ = 0.15: y'E2y − 1 + 0.15.
fn g2(y: &[f64]) -> f64 {
    plate_level(y).1 - 1.0 + 0.15
}

#[test]
fn t2_unreachable_settles_on_safety_boundary_of_y2() {
    let r = run("ball_plate_t2.toml", Discretization::Zoh, 15.0);
    let err = (r.final_err[0].powi(2) + r.final_err[1].powi(2)).sqrt();
    eprintln!(
        "t2 zoh: final error {:?} (|e| = {err:.4}), y_a {:?}, g2(y_a) = {:.2e}, min plate margin {:.4}, slack steps {}",
        r.final_err,
        r.y_a,
        g2(&r.y_a),
        r.min_margin,
        r.slack_steps
    );
    assert!(err > 0.05, "error must settle at a positive value");
    // y_a sits on the safety boundary {g2 = 0} of Y2 (the penalty lets it in by O(κ/μ)).
    assert!(g2(&r.y_a).abs() < 5e-3, "g2(y_a) = {}", g2(&r.y_a));
    // settled: the last 2 s of outputs move by less than 1e-3
    let tail = &r.ys[r.ys.len() - 8..];
    let spread = tail.iter().fold(0.0f64, |m, y| {
        m.max((y[0] - tail[0][0]).abs())
            .max((y[1] - tail[0][1]).abs())
    });
    assert!(spread < 1e-3, "not settled: {spread}");
    assert!(
        r.min_margin > 0.0,
        "ball left Y1 ∪ Y2: margin {}",
        r.min_margin
    );
    assert!(r.monotone_ok);
}

#[test]
fn euler_report() {
    // The paper's Euler model against the RK4 plant: reported, not asserted beyond sanity.
    for name in ["ball_plate_t1.toml", "ball_plate_t2.toml"] {
        let z = run(name, Discretization::Zoh, 15.0);
        let e = run(name, Discretization::Euler, 15.0);
        let sat = |r: &Run| r.statuses.len();
        eprintln!(
            "{name}: zoh final error {:?}, min plate margin {:.4} | euler final error {:?}, min plate margin {:.4}, slack steps zoh {} / euler {} (of {})",
            z.final_err,
            z.min_margin,
            e.final_err,
            e.min_margin,
            z.slack_steps,
            e.slack_steps,
            sat(&e)
        );
        assert!(e.monotone_ok && z.monotone_ok);
    }
}

/// The least V_N that `refc` (long solves) reaches at `x` from the controller's
/// plan, its candidate and 12 random starts (θ from a random steady position on
/// the plate, random inputs).
fn best_multistart(
    ctl: &Controller,
    refc: &mut Controller,
    rng: &mut rand_chacha::ChaCha8Rng,
    x: &[f64],
    target: &[f64],
) -> f64 {
    use rand::Rng;
    let d = ctl.design();
    let mut best = f64::INFINITY;
    let mut starts = vec![ctl.plan().clone(), ctl.candidate().clone()];
    for _ in 0..12 {
        let mut p = ctl.plan().clone();
        let py: f64 = rng.gen_range(-1.0..1.0);
        let px: f64 = rng.gen_range(-0.4..0.4);
        for t in 0..d.ntheta {
            p.theta[t] = 0.0;
        }
        // θ from a random steady position on the plate
        let want = nalgebra::DVector::from_vec(vec![px, py]);
        let th = d.m_y.clone().pseudo_inverse(1e-12).unwrap() * want;
        p.theta.copy_from_slice(th.as_slice());
        for v in p.u.iter_mut() {
            *v = rng.gen_range(-0.2..0.2);
        }
        starts.push(p);
    }
    for st in &starts {
        refc.reset();
        let r = refc.step_from(st, x, &[], target, Duration::from_secs(10));
        best = best.min(r.cost);
    }
    best
}

#[test]
fn near_optimal_against_multistart_long_solves() {
    use rand::SeedableRng;
    let s = testing::load("ball_plate_t1.toml");
    let mut cl = ClosedLoop::on_plant(&s).expect("closed loop");
    let mut refc = Controller::from_scenario(&s).unwrap();
    refc.set_sqp_limits(100, 1e-12);
    let target = cl.target.clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut worst: f64 = 0.0;
    let mut checked = 0;
    // 20 states of the transient (0–10 s); after that V_N < 1e-2 and the QP tolerance
    // (1e-8) dominates any relative comparison. The QP tolerance bounds the gap: the
    // exact L1 penalties (ρ = 1e6) turn a primal residual r into up to ρ·r of V_N.
    for k in 0..40 {
        let out = cl.control(&[]).clone();
        if k % 2 == 0 && checked < 20 {
            checked += 1;
            let best = best_multistart(&cl.ctl, &mut refc, &mut rng, &cl.x, &target);
            let gap = (out.cost - best) / best.abs().max(1e-9);
            worst = worst.max(gap);
            eprintln!(
                "step {k}: controller V_N {:.6e}, best multi-start {:.6e}, gap {:.3e} ({:?}, {} QPs, {} IPM iterations, soft part {:.2e})",
                out.cost, best, gap, out.status, out.sqp_iters, out.qp_iters, out.cost_soft
            );
        }
        cl.advance(&out.u);
    }
    eprintln!("worst relative gap over {checked} states: {worst:.3e}");
    assert_eq!(checked, 20);
    assert!(
        worst <= 1e-4,
        "controller cost {worst} above the best multi-start solve"
    );
}
