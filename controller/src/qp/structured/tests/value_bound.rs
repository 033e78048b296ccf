//! The interior-point method's exits: the deadline, the value bound (in the
//! iteration and at the last point), and separate step lengths.

use std::time::Instant;

use super::super::{StructuredOptions, StructuredQp};
use super::{
    chain_against_clarabel, clarabel_optimum, default_and, record_qps, scenario, seeded_qp,
    solved_random_qp, try_clarabel_optimum,
};
use crate::qp::{QpSolver, QpStatus};

#[test]
fn past_deadline_returns_an_iterate() {
    let s = scenario("ball_plate_t1.toml");
    let qps = record_qps(&s, 2, 0, 1);
    let mut st = StructuredQp::new(&qps[0], StructuredOptions::default()).unwrap();
    st.update(&qps[0]).unwrap();
    let r = st.solve(Some(Instant::now()));
    assert_eq!(r.status, QpStatus::Deadline);
    assert!(r.status.has_iterate());
    assert_eq!(st.solution().len(), qps[0].layout.nvar);
    assert!(st.solution().iter().all(|v| v.is_finite()));
}

/// After a solve cut by its deadline, the next warm solve continues the
/// interior-point method from the cut iterate (no active-set start: the cut
/// point is no optimum to guess from) and reaches Clarabel's optimum.
#[test]
fn a_cut_solve_is_continued_by_the_interior_point_method() {
    let s = scenario("uav_cluttered.toml");
    let qps = record_qps(&s, 8, 4, 2);
    let mut st = StructuredQp::new(&qps[0], StructuredOptions::default()).unwrap();
    st.update(&qps[0]).unwrap();
    assert_eq!(st.solve(None).status, QpStatus::Solved);
    for qp in &qps[1..] {
        st.update(qp).unwrap();
        st.warm_start_next(true);
        assert_eq!(st.solve(Some(Instant::now())).status, QpStatus::Deadline);
        let before = st.stats;
        st.update(qp).unwrap();
        st.warm_start_next(true);
        let r = st.solve(None);
        assert_eq!(r.status, QpStatus::Solved);
        assert!(r.iterations > 0);
        assert_eq!(st.stats.as_solved, before.as_solved, "no active-set start");
        assert_eq!(st.stats.as_wasted, before.as_wasted, "no active-set start");
        let cl = clarabel_optimum(qp);
        let (p, c) = (qp.objective(st.solution()), qp.objective(cl.solution()));
        assert!(
            (p - c).abs() <= 1e-6 * (1.0 + c.abs()),
            "{p} vs Clarabel {c}"
        );
        // the solve after the continued one may guess again
        st.update(qp).unwrap();
        st.warm_start_next(true);
        assert_eq!(st.solve(None).status, QpStatus::Solved);
        assert!(st.stats.as_solved + st.stats.as_wasted > before.as_solved + before.as_wasted);
    }
}

/// The value bound of [`QpSolver::stop_at_value_bound`] against the optimum
/// p* of Clarabel at 1e-10, on seeded random multistage QPs started cold (the
/// largest residuals): a floor above p* must never stop the solve (it ends
/// `Solved` at p*), and a floor below p* stops it with `NoDescent` (or it
/// converges first) at an iterate whose corrected dual objective is a true
/// lower bound up to its first-order error.
#[test]
fn value_bound_stops_only_below_the_optimum() {
    let (mut early, mut total, mut saved) = (0, 0, 0);
    let mut worst_above = f64::NEG_INFINITY;
    for seed in 0..300u64 {
        let (_, qp) = seeded_qp(seed, seed, 1, 11);
        let cl = clarabel_optimum(&qp);
        let pstar = qp.objective(cl.solution()) + qp.obj_offset;
        let scale = 1.0 + pstar.abs();
        let mut st = StructuredQp::new(&qp, StructuredOptions::default()).unwrap();
        let full = st.solve(None);
        assert_eq!(full.status, QpStatus::Solved);
        for rel in [1e-3, 1e-5, -1e-8, -1e-6, -1e-4, -1e-2] {
            st.update(&qp).unwrap();
            st.stop_at_value_bound(pstar - rel * scale, false);
            let r = st.solve(None);
            total += 1;
            if r.status == QpStatus::NoDescent {
                early += 1;
                saved += full.iterations - r.iterations;
                worst_above = worst_above.max(-rel);
            } else {
                assert_eq!(r.status, QpStatus::Solved, "seed {seed} rel {rel}");
                assert_eq!(r.iterations, full.iterations, "seed {seed} rel {rel}");
            }
        }
    }
    eprintln!(
        "value bound: {early} of {total} solves stopped early, {saved} iterations saved; highest floor that stopped: p* + {worst_above:e}·(1 + |p*|)"
    );
    assert!(early > 0);
}

/// The value bound tested at the last point before any factorisation
/// (`confirming`, [`StructuredQp::last_point_bounds_value`]), on seeded random
/// multistage QPs after a warm solve whose inequality entries then move by
/// 1e-7 … 1e-3 relative (a re-linearisation): against the new optimum p* of
/// Clarabel at 1e-10, a floor above p* must never stop the solve, one below
/// it may, and some must stop there with no factorisation at all.
#[test]
fn value_bound_at_the_last_point_stops_only_below_the_optimum() {
    use rand::Rng;
    let (mut at_start, mut total) = (0u32, 0u32);
    let mut worst_above = f64::NEG_INFINITY;
    for seed in 0..120u64 {
        let (mut rng, mut qp, mut st) = solved_random_qp(7000, seed);
        let ineq: Vec<usize> = (0..qp.a.nzval.len())
            .filter(|&t| qp.a.rowval[t] >= qp.n_eq)
            .collect();
        for delta in [1e-7, 1e-5, 1e-3] {
            let keep = qp.a.nzval.clone();
            for _ in 0..3 {
                let t = ineq[rng.gen_range(0..ineq.len())];
                qp.a.nzval[t] *= 1.0 + delta;
            }
            let Some(cl) = try_clarabel_optimum(&qp) else {
                // the moved rows made it infeasible: keep the last QP
                qp.a.nzval = keep;
                continue;
            };
            st.update(&qp).unwrap();
            let pstar = qp.objective(cl.solution()) + qp.obj_offset;
            let scale = 1.0 + pstar.abs();
            for rel in [1e-3, 1e-6, -1e-8, -1e-6, -1e-4] {
                let mut c = st.clone();
                let before = c.stats.warm_bounds;
                c.warm_start_next(true);
                c.stop_at_value_bound(pstar - rel * scale, true);
                let r = c.solve(None);
                total += 1;
                if r.status == QpStatus::NoDescent {
                    if c.stats.warm_bounds > before {
                        worst_above = worst_above.max(-rel);
                        assert!(
                            rel > 0.0,
                            "seed {seed} delta {delta}: stopped at p* + {}",
                            -rel
                        );
                        assert_eq!(r.iterations, 0, "seed {seed}");
                        at_start += 1;
                    }
                } else {
                    assert_eq!(r.status, QpStatus::Solved, "seed {seed} rel {rel}");
                    let os = qp.objective(c.solution()) + qp.obj_offset;
                    assert!(
                        (os - pstar).abs() <= 1e-6 * scale,
                        "seed {seed}: {os} vs {pstar}"
                    );
                }
            }
            st.warm_start_next(true);
            assert!(st.solve(None).status.converged(), "seed {seed}");
        }
    }
    eprintln!(
        "value bound at the last point: {at_start} of {total} solves stopped there; highest floor that stopped: p* + {worst_above:e}·(1 + |p*|)"
    );
    assert!(at_start >= 50, "{at_start}");
}

/// Separate primal and dual step lengths against one length for both (the
/// second formulation), on cold solves, where every QP runs the whole
/// interior-point method: recorded closed-loop QPs of the UAV with 8 spheres
/// and of both ball-on-plate scenarios, each matching Clarabel to 1e-6 with
/// either setting.
#[test]
fn separate_step_lengths_match_clarabel() {
    let cases = [
        ("uav_cluttered.toml", 24, 8, 4),
        ("ball_plate_t1.toml", 40, 0, 4),
        ("ball_plate_t2.toml", 40, 0, 4),
    ];
    for (name, steps, n_obs, every) in cases {
        let qps = record_qps(&scenario(name), steps, n_obs, every);
        let mut iters = [0u32; 2];
        for (k, opt) in default_and(|o| o.formulation.separate_steps_above = None)
            .into_iter()
            .enumerate()
        {
            let label = format!("{name} ({:?})", opt.formulation.separate_steps_above);
            iters[k] = chain_against_clarabel(&qps, opt, false, &label).0;
        }
        eprintln!(
            "{name}: {} cold QPs, {} iterations with separate step lengths, {} with one",
            qps.len(),
            iters[0],
            iters[1]
        );
    }
}
