//! Updates: the cheap base update, the in-place update and its row
//! re-equilibration against the full update.

use super::super::dense::inf_norm;
use super::super::{StructuredOptions, StructuredQp};
use super::{clarabel_optimum, full_update, record_qps, scenario, solved_random_qp};
use crate::qp::QpSolver;

/// An update that keeps the equilibration rewrites only P's entries of the
/// constant matrix; it must equal the full rebuild with the same D and E.
#[test]
fn cheap_base_update_equals_rebuild() {
    let s = scenario("uav_cluttered.toml");
    let qps = record_qps(&s, 12, 2, 1);
    let mut st = StructuredQp::new(&qps[0], StructuredOptions::default()).unwrap();
    assert!(st.asm.p_dest_unique);
    let mut cheap = 0;
    for qp in &qps[1..] {
        let (d0, e0) = (st.scale.dsc.clone(), st.scale.esc.clone());
        st.update(qp).unwrap();
        if st.scale.dsc != d0 || st.scale.esc != e0 {
            continue; // a full equilibration: nothing cheap to check
        }
        cheap += 1;
        let mut full = st.clone();
        full.asm.p_dest_unique = false;
        full.rescale();
        assert_eq!(full.scale.dsc, st.scale.dsc);
        let scale = inf_norm(&full.asm.base).max(1.0);
        let diff = full
            .asm
            .base
            .iter()
            .zip(&st.asm.base)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(diff <= 1e-14 * scale, "base differs by {diff:e}");
    }
    assert!(cheap >= 5, "only {cheap} updates kept the equilibration");
}

/// The in-place update (a few avoidance entries of A moved) leaves every
/// scaled array exactly as the full update does, and it is the path taken by
/// most updates of a closed loop.
#[test]
fn in_place_update_equals_full_update() {
    let s = scenario("uav_cluttered.toml");
    let qps = record_qps(&s, 12, 2, 1);
    let mut st = StructuredQp::new(&qps[0], StructuredOptions::default()).unwrap();
    let mut checked = 0;
    for qp in &qps[1..] {
        let mut full = st.clone();
        let (before, rows) = (st.stats.in_place_updates, st.stats.rows_rescaled);
        st.update(qp).unwrap();
        if st.stats.in_place_updates == before || st.stats.rows_rescaled > rows {
            // a row re-equilibrated alone: test `in_place_row_equilibration_keeps_the_qp`
            continue;
        }
        checked += 1;
        // the full update on the same state
        full_update(&mut full, qp);
        assert_eq!(full.scale.dsc, st.scale.dsc);
        assert_eq!(full.scale.esc, st.scale.esc);
        assert_eq!(full.scale.csc.to_bits(), st.scale.csc.to_bits());
        assert_eq!(full.given.a, st.given.a);
        assert_eq!(full.data.a_nzval, st.data.a_nzval);
        assert_eq!(full.data.ai_val, st.data.ai_val);
        assert_eq!(full.data.ar_val, st.data.ar_val);
        assert_eq!(full.data.p_nzval, st.data.p_nzval);
        assert_eq!(full.data.q, st.data.q);
        assert_eq!(full.data.b, st.data.b);
        assert_eq!(full.asm.base, st.asm.base);
        assert_eq!(full.asm.pairs.coef, st.asm.pairs.coef);
        assert_eq!(full.asm.pairs_def.coef, st.asm.pairs_def.coef);
        // and the solves agree to the bit
        full.warm_start_next(false);
        st.warm_start_next(false);
        let (a, b) = (full.solve(None), st.solve(None));
        assert_eq!(a.status, b.status);
        assert_eq!(a.iterations, b.iterations);
        assert_eq!(full.solution(), st.solution());
    }
    assert!(
        checked * 2 >= qps.len() - 1,
        "only {checked} of {} updates were in place",
        qps.len() - 1
    );
}

/// The in-place update's re-equilibration of a single row (its norm drifted
/// beyond the test of `scaling_holds`), on seeded random multistage QPs: a
/// whole inequality row, b_r included, is multiplied by k = 10, 0.1 or 1e3,
/// which leaves the QP itself unchanged. The update must stay in place,
/// give that row its old scaled entries back (to rounding), keep D and c,
/// and the warm solve must match Clarabel on the new data, and the full
/// update's solve, to 1e-6.
#[test]
fn in_place_row_equilibration_keeps_the_qp() {
    use rand::Rng;
    let mut rescaled = 0u32;
    for seed in 0..60u64 {
        let (mut rng, mut qp, mut st) = solved_random_qp(9000, seed);
        if qp.n_ineq() == 0 {
            continue;
        }
        for k in [10.0, 0.1, 1e3] {
            let r = qp.n_eq + rng.gen_range(0..qp.n_ineq());
            let ts: Vec<usize> = (0..qp.a.nzval.len())
                .filter(|&t| qp.a.rowval[t] == r)
                .collect();
            if ts.is_empty() {
                continue;
            }
            for &t in &ts {
                qp.a.nzval[t] *= k;
            }
            qp.b[r] *= k;
            let old: Vec<f64> = ts.iter().map(|&t| st.data.a_nzval[t]).collect();
            let (dsc, csc) = (st.scale.dsc.clone(), st.scale.csc);
            let (before, rows) = (st.stats.in_place_updates, st.stats.rows_rescaled);
            let mut full = st.clone();
            st.update(&qp).unwrap();
            assert_eq!(st.stats.in_place_updates, before + 1, "seed {seed} k {k}");
            assert_eq!(st.stats.rows_rescaled, rows + 1, "seed {seed} k {k}");
            rescaled += 1;
            assert_eq!(st.scale.dsc, dsc);
            assert_eq!(st.scale.csc.to_bits(), csc.to_bits());
            for (&t, o) in ts.iter().zip(&old) {
                let v = st.data.a_nzval[t];
                assert!(
                    (v - o).abs() <= 1e-14 * o.abs().max(1e-300),
                    "seed {seed}: {v} vs {o}"
                );
            }
            full_update(&mut full, &qp);
            st.warm_start_next(true);
            full.warm_start_next(true);
            assert!(st.solve(None).status.converged(), "seed {seed} k {k}");
            assert!(full.solve(None).status.converged(), "seed {seed} k {k}");
            let cl = clarabel_optimum(&qp);
            let oc = qp.objective(cl.solution());
            for (name, z) in [("in place", st.solution()), ("full", full.solution())] {
                let os = qp.objective(z);
                assert!(
                    (oc - os).abs() <= 1e-6 * oc.abs().max(1.0),
                    "seed {seed} k {k} {name}: {os} vs clarabel {oc}"
                );
                assert!(qp.violation(z) <= 1e-6, "seed {seed} k {k} {name}");
            }
        }
    }
    assert!(rescaled >= 100, "{rescaled}");
}
