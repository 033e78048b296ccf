//! The active-set start: closed loops, factorisation reuse, the polish,
//! perturbed QPs, weakly active rows, sign flips and limited leaves.

use super::super::{Formulation, StructuredOptions, StructuredQp};
use super::{
    chain_against_clarabel, clarabel_optimum, default_and, record_qps, reference_pair, scenario,
    solved_random_qp,
};
use crate::qp::{QpSolver, QpStatus};

/// The active-set start on the consecutive QPs of a closed loop (every SQP
/// iteration, warm-started as the controller does): every solve matches
/// Clarabel, and the active-set start finishes at least a quarter of them
/// on its own.
#[test]
fn active_set_start_matches_clarabel_on_closed_loops() {
    for (name, steps, n_obs) in [
        ("uav_cluttered.toml", 30, 8),
        ("uav_cluttered.toml", 30, 0),
        ("ball_plate_t1.toml", 40, 0),
        ("ball_plate_t2.toml", 40, 0),
    ] {
        let s = scenario(name);
        let qps = record_qps(&s, steps, n_obs, 1);
        let (mut cl, mut st) = reference_pair(&qps[0]);
        // the same chain, refactorising at every active-set start and settling
        // every guess before its signs are looked at
        let mut fresh = StructuredQp::new(
            &qps[0],
            StructuredOptions {
                formulation: Formulation {
                    reuse_factorisation: false,
                    early_flips: false,
                    ..Formulation::default()
                },
                ..StructuredOptions::default()
            },
        )
        .unwrap();
        let mut almost = 0;
        for (i, qp) in qps.iter().enumerate() {
            cl.update(qp).unwrap();
            assert!(cl.solve(None).status.converged());
            st.update(qp).unwrap();
            st.warm_start_next(i > 0);
            fresh.update(qp).unwrap();
            fresh.warm_start_next(i > 0);
            let before = st.stats.as_solved + st.stats.polish_solved;
            let reused = st.stats.as_reused;
            let fresh_before = fresh.stats.as_solved;
            let rs = st.solve(None);
            assert!(fresh.solve(None).status.converged());
            if st.stats.as_reused > reused
                && st.stats.as_solved > before
                && fresh.stats.as_solved > fresh_before
            {
                // reuse and early flips equal refactorisation and settling: both
                // are the exact solution
                let of = qp.objective(fresh.solution());
                let os = qp.objective(st.solution());
                assert!(
                    (of - os).abs() <= 1e-9 * of.abs().max(1.0),
                    "{name} {i}: reused {os} vs refactorised {of}"
                );
            }
            assert!(rs.status.converged(), "{name} {i}: {:?}", rs.status);
            let (oc, os) = (qp.objective(cl.solution()), qp.objective(st.solution()));
            let rel = (oc - os).abs() / oc.abs().max(1.0);
            let viol = qp.violation(st.solution());
            // every QP to 1e-6, the interior-point stalls too (the polish
            // finishes them exactly)
            almost += u32::from(rs.status == QpStatus::AlmostSolved);
            assert!(rel <= 1e-6, "{name} {i}: objective {os} vs {oc} ({rel:e})");
            assert!(viol <= 1e-6, "{name} {i}: violation {viol:e}");
            if st.stats.as_solved + st.stats.polish_solved > before {
                // an exact active-set solution: its multiplier iteration settles
                // at a row-relative primal residual of 0.1·qp_tol (1e-9 ·
                // (1 + |b| + |A z|) in the scaled rows), so in the QP's own units
                // its violation is within qp_tol = 1e-8, a hundredth of the
                // acceptance bound
                assert!(viol <= 1e-8, "{name} {i}: active-set violation {viol:e}");
            }
        }
        eprintln!(
            "{name} ({n_obs} obstacles): {} of {} QPs by the active-set start ({} from the last factorisation), {} factorisations handed on, {} stalls polished, {almost} AlmostSolved",
            st.stats.as_solved,
            qps.len(),
            st.stats.as_reused,
            st.stats.as_wasted,
            st.stats.polish_solved
        );
        assert_eq!(almost, 0, "{name}: {almost} QPs AlmostSolved");
        assert_eq!(fresh.stats.as_reused, 0);
        // without a deadline every failed start spends a factorisation, and its clock runs
        assert_eq!(
            st.stats.as_wasted > 0,
            st.stats.as_wasted_ns > 0,
            "{name}: failed starts' factorisations and time"
        );
        let c = st.counters();
        assert_eq!(c.active_set_wasted_ns, st.stats.as_wasted_ns);
        assert_eq!(
            (
                c.active_set_solved,
                c.factorisations_reused,
                c.stalls_polished
            ),
            (
                st.stats.as_solved,
                st.stats.as_reused,
                st.stats.polish_solved
            )
        );
        if name.starts_with("uav") {
            // the UAV's active rows do not move between these QPs
            assert!(
                st.stats.as_reused * 2 >= qps.len() as u64,
                "{name}: only {} of {} QPs from the last factorisation",
                st.stats.as_reused,
                qps.len()
            );
        }
        // (the unreachable target of t2 keeps more of its QPs in the IPM)
        assert!(
            st.stats.as_solved * 4 >= qps.len() as u64,
            "{name}: only {} of {} QPs by the active-set start",
            st.stats.as_solved,
            qps.len()
        );
    }
}

/// Reuse of the active-set start's factorisation (`docs/structured-qp.md`) on seeded
/// random multistage QPs: after a warm solve, one inequality entry of A moves
/// by 0.1 % (the in-place update). Moved inside the factorised guess, the
/// factorisation must be dropped; moved outside it, kept. Either way the next
/// warm solve must match Clarabel on the new QP, and some of them must have
/// been finished from the reused factorisation.
#[test]
fn factorisation_reuse_follows_the_moved_rows() {
    use rand::Rng;
    let (mut reused_ok, mut dropped, mut carried) = (0u32, 0u32, 0u32);
    let mut stale_kept = 0u32;
    for seed in 0..60u64 {
        let (mut rng, mut qp, mut st) = solved_random_qp(5000, seed);
        st.warm_start_next(true);
        assert!(st.solve(None).status.converged());
        let ineq: Vec<usize> = (0..qp.a.nzval.len())
            .filter(|&t| qp.a.rowval[t] >= qp.n_eq)
            .collect();
        for _ in 0..6 {
            let t = ineq[rng.gen_range(0..ineq.len())];
            let row = qp.a.rowval[t] - qp.n_eq;
            qp.a.nzval[t] *= 1.001;
            let (valid, inside) = (st.aset.fact_valid, st.aset.fact_act[row]);
            let partial = st.kkt.ldl.ric_active && !st.kkt.ric_off;
            let in_place = st.stats.in_place_updates;
            st.update(&qp).unwrap();
            if st.stats.in_place_updates > in_place {
                // inside the guess, the Riccati factorisation is kept for a
                // partial refactorisation from the row's blocks on
                assert_eq!(
                    st.aset.fact_valid,
                    valid && (!inside || partial),
                    "seed {seed}"
                );
                let stale = valid && inside && partial;
                assert_eq!(st.aset.fact_stale.is_some(), stale, "seed {seed}");
                stale_kept += u32::from(stale);
            } else {
                assert!(!st.aset.fact_valid, "seed {seed}: a full update keeps it");
            }
            dropped += u32::from(valid && !st.aset.fact_valid);
            if st.aset.fact_valid && st.aset.res_carry {
                carried += 1;
                // the carried residuals of a reused start equal the evaluated ones
                let mut c = st.clone();
                c.guess_from_last_point();
                c.fresh_az();
                c.pin_active_set();
                let (a, b) = (c.residuals_carried(), c.residuals());
                let close = |x: f64, y: f64| (x - y).abs() <= 1e-12 * (1.0 + x.abs().max(y.abs()));
                assert!(
                    close(a.pres, b.pres) && close(a.dobj, b.dobj) && close(a.pobj, b.pobj),
                    "seed {seed}: carried {a:?} vs {b:?}"
                );
                assert!(
                    (a.dres - b.dres).abs() <= 1e-12 * (1.0 + b.dscale),
                    "seed {seed}: {a:?} vs {b:?}"
                );
            }
            let (reused, solved) = (st.stats.as_reused, st.stats.as_solved);
            st.warm_start_next(true);
            let r = st.solve(None);
            assert!(r.status.converged(), "seed {seed}: {:?}", r.status);
            let cl = clarabel_optimum(&qp);
            let (oc, os) = (qp.objective(cl.solution()), qp.objective(st.solution()));
            assert!(
                (oc - os).abs() <= 1e-6 * oc.abs().max(1.0),
                "seed {seed}: {os} vs clarabel {oc}"
            );
            assert!(qp.violation(st.solution()) <= 1e-6, "seed {seed}");
            reused_ok += u32::from(st.stats.as_reused > reused && st.stats.as_solved > solved);
        }
    }
    eprintln!(
        "factorisation reuse: {reused_ok} solves finished from it, {dropped} dropped, {stale_kept} kept for a partial refactorisation, {carried} carried residuals checked"
    );
    assert!(carried >= 60, "{carried}");
    let c = QpSolver::counters(&solved_random_qp(5000, 0).2);
    assert_eq!((c.active_set_solved, c.factorisations_reused), (0, 0));
    assert!(
        reused_ok >= 60 && dropped + stale_kept >= 10 && stale_kept > 0,
        "{reused_ok} / {dropped} / {stale_kept}"
    );
}

/// The polish (`docs/structured-qp.md`, "Termination") on its own. The
/// closed-loop chains rarely stall, so it is driven directly: interior-point
/// iterates of
/// recorded ball-on-plate t2 and UAV QPs, cold and stopped one to four
/// iterations before convergence, go through `active_set_polish`. Every one it
/// finishes must match Clarabel to 1e-6 and be feasible to qp_tol,
/// and the polish must finish most of them.
#[test]
fn polish_finishes_late_interior_point_iterates() {
    let (mut tried, mut finished) = (0u32, 0u32);
    for (name, steps, n_obs, every) in [
        ("ball_plate_t2.toml", 40, 0, 4),
        ("uav_cluttered.toml", 12, 8, 4),
    ] {
        for qp in record_qps(&scenario(name), steps, n_obs, every) {
            let oc = qp.objective(clarabel_optimum(&qp).solution());
            let mut full = StructuredQp::new(&qp, StructuredOptions::default()).unwrap();
            let r = full.solve(None);
            assert_eq!(r.status, QpStatus::Solved, "{name}");
            for early in 1..=4u32 {
                let Some(k) = r.iterations.checked_sub(early).filter(|k| *k > 0) else {
                    continue;
                };
                let mut st = StructuredQp::new(
                    &qp,
                    StructuredOptions {
                        max_iter: k,
                        ..StructuredOptions::default()
                    },
                )
                .unwrap();
                if st.solve(None).status != QpStatus::MaxIterations {
                    continue;
                }
                tried += 1;
                let (ok, _) = st.active_set_polish(None);
                if !ok {
                    continue;
                }
                finished += 1;
                let z: Vec<f64> = st
                    .it
                    .z
                    .iter()
                    .zip(&st.scale.dsc)
                    .map(|(z, d)| z * d)
                    .collect();
                let os = qp.objective(&z);
                let rel = (os - oc).abs() / oc.abs().max(1.0);
                assert!(rel <= 1e-6, "{name}, {early} early: {os} vs {oc} ({rel:e})");
                let viol = qp.violation(&z);
                assert!(viol <= 1e-8, "{name}, {early} early: violation {viol:e}");
            }
        }
    }
    eprintln!("polish: {finished} of {tried} stopped iterates finished");
    assert!(
        tried >= 20 && 2 * finished >= tried,
        "{finished} of {tried}"
    );
}

/// The active-set start on seeded random multistage QPs whose linear cost is
/// perturbed after a first solve (by 1e-6 … 1 of its size: the active set
/// changes with the larger ones): the warm solve must match Clarabel on the new
/// QP, and some of the QPs it finishes must have needed a corrected guess (more
/// than one factorisation), which exercises the sign update.
#[test]
fn active_set_start_on_perturbed_random_qps() {
    use rand::Rng;
    let (mut solved, mut corrected, mut total) = (0u64, 0u64, 0u64);
    for seed in 0..150u64 {
        let (mut rng, mut qp, mut st) = solved_random_qp(1000, seed);
        for size in [1e-6, 1e-3, 0.1, 1.0] {
            for q in qp.q.iter_mut() {
                *q += size * (1.0 + q.abs()) * rng.gen_range(-1.0..1.0);
            }
            let cl = clarabel_optimum(&qp);
            st.update(&qp).unwrap();
            st.warm_start_next(true);
            let before = st.stats.as_solved;
            let r = st.solve(None);
            total += 1;
            assert_eq!(r.status, QpStatus::Solved, "seed {seed} size {size}");
            if st.stats.as_solved > before {
                solved += 1;
                if r.iterations > 1 {
                    corrected += 1;
                }
            }
            let (oc, os) = (qp.objective(cl.solution()), qp.objective(st.solution()));
            assert!(
                (oc - os).abs() <= 1e-6 * oc.abs().max(1.0),
                "seed {seed} size {size}: objective {os} vs {oc}"
            );
            assert!(
                qp.violation(st.solution()) <= 1e-6,
                "seed {seed} size {size}"
            );
        }
    }
    eprintln!(
        "perturbed random QPs: {solved} of {total} by the active-set start, {corrected} after a corrected guess"
    );
    assert!(solved * 2 >= total, "{solved} of {total}");
    assert!(corrected > 0);
}

/// A certified guess is kept whole by the next active-set start, weakly
/// active rows included (`docs/structured-qp.md`, "Active-set start"). On seeded random
/// multistage QPs, an active row i of the optimum is made weakly active by
/// q' = q + (1 + 1e-10) λ_i a_i (the optimum stays, with λ_i ≈ 0 and the row still
/// tight); the warm solve of that QP is certified on the same guess. Solved
/// warm again with the row strictly active (q), the QP takes one
/// factorisation: the guess {λ > s} of the weakly active point would have
/// dropped the row and needed more whenever λ_i came out 0. Every solve
/// matches Clarabel.
#[test]
fn certified_guess_keeps_weakly_active_rows() {
    let (mut rounds, mut one_fact) = (0u32, 0u32);
    for seed in 0..60u64 {
        let (_, qp, mut st) = solved_random_qp(7000, seed);
        st.warm_start_next(true);
        if st.solve(None).status != QpStatus::Solved || !st.aset.guess_certified {
            continue;
        }
        // the active row with the largest multiplier
        let me = qp.n_eq;
        let Some((i, li)) = (0..st.mi)
            .filter(|&i| st.aset.fact_act[i])
            .map(|i| (i, st.warm.lam[i]))
            .max_by(|a, b| a.1.total_cmp(&b.1))
        else {
            continue;
        };
        if li < 1e-3 {
            continue;
        }
        let mut weak = qp.clone();
        for j in 0..qp.a.n {
            for t in qp.a.colptr[j]..qp.a.colptr[j + 1] {
                if qp.a.rowval[t] == me + i {
                    // a hair more than λ_i: the multiplier comes out −1e-10 λ_i,
                    // inside the flip threshold, and is clamped to 0
                    weak.q[j] += (1.0 + 1e-10) * li * qp.a.nzval[t];
                }
            }
        }
        for (label, data) in [("weak", &weak), ("strict", &qp)] {
            let cl = clarabel_optimum(data);
            st.update(data).unwrap();
            st.warm_start_next(true);
            let r = st.solve(None);
            assert_eq!(r.status, QpStatus::Solved, "seed {seed} {label}");
            let (oc, os) = (data.objective(cl.solution()), data.objective(st.solution()));
            assert!(
                (oc - os).abs() <= 1e-6 * oc.abs().max(1.0),
                "seed {seed} {label}: objective {os} vs {oc}"
            );
            assert!(data.violation(st.solution()) <= 1e-6, "seed {seed} {label}");
            if label == "weak" {
                assert!(
                    st.aset.guess_certified && st.aset.fact_act[i],
                    "seed {seed}"
                );
            } else {
                rounds += 1;
                if r.iterations == 1 {
                    one_fact += 1;
                }
            }
        }
    }
    eprintln!("weakly active rows: {one_fact} of {rounds} strict re-solves in one factorisation");
    assert!(rounds >= 20, "{rounds} rounds");
    assert_eq!(one_fact, rounds);
}

/// A change of guess at the same point keeps the residual products current:
/// after `flip_signs` drops rows with negative multipliers, the residuals from
/// the kept P z and the updated Aᵀ(y, λ) must equal a fresh evaluation (to
/// rounding), on seeded random multistage QPs.
#[test]
fn flip_keeps_the_residual_products_current() {
    use rand::Rng;
    let mut dropped = 0usize;
    for seed in 0..60u64 {
        let (mut rng, mut qp, mut st) = solved_random_qp(3000, seed);
        for q in qp.q.iter_mut() {
            *q += 0.1 * (1.0 + q.abs()) * rng.gen_range(-1.0..1.0);
        }
        st.update(&qp).unwrap();
        st.guess_from_last_point();
        st.fresh_az();
        // give some guessed-active rows a negative multiplier, so that they leave
        for i in 0..st.mi {
            if st.aset.act[i] && rng.gen_bool(0.5) {
                st.it.lam[i] = -rng.gen_range(0.1..10.0);
            }
        }
        st.pin_active_set();
        let r0 = st.residuals();
        let before = st.aset.act.iter().filter(|a| **a).count();
        st.flip_signs(r0.dscale, &mut None);
        dropped += before.saturating_sub(st.aset.act.iter().filter(|a| **a).count());
        st.pin_active_set();
        let kept = st.residuals_from_products();
        let rd_kept = st.res.rd.clone();
        let fresh = st.residuals();
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()));
        for (what, a, b) in [
            ("pres", kept.pres, fresh.pres),
            ("dres", kept.dres, fresh.dres),
            ("dscale", kept.dscale, fresh.dscale),
            ("pobj", kept.pobj, fresh.pobj),
            ("dobj", kept.dobj, fresh.dobj),
            ("by", kept.by, fresh.by),
            ("aty_norm", kept.aty_norm, fresh.aty_norm),
        ] {
            assert!(close(a, b), "seed {seed}: {what} {a} vs {b}");
        }
        for (j, (a, b)) in rd_kept.iter().zip(&st.res.rd).enumerate() {
            assert!(close(*a, *b), "seed {seed}: r_d[{j}] {a} vs {b}");
        }
    }
    assert!(dropped > 0, "no row left its guess");
}

/// Limited leaves against dropping every wrong-signed row at once (the
/// second formulation), on the warm-started QPs of the UAV's take-off (one
/// per step, as recorded) without obstacles and with 8 spheres ahead: every
/// solve matches Clarabel to 1e-6 with either setting, and the cap does not
/// cost factorisations in all.
#[test]
fn limited_leaves_match_clarabel() {
    let s = scenario("uav_cluttered.toml");
    for n_obs in [0, 8] {
        let qps = record_qps(&s, 24, n_obs, 1);
        let mut facts = [0u32; 2];
        let mut as_solved = [0u64; 2];
        for (k, opt) in default_and(|o| o.formulation.leave_cap = None)
            .into_iter()
            .enumerate()
        {
            let label = format!("{n_obs} spheres, cap {:?}", opt.formulation.leave_cap);
            let (f, st) = chain_against_clarabel(&qps, opt, true, &label);
            facts[k] = f;
            as_solved[k] = st.stats.as_solved;
        }
        eprintln!(
            "take-off, {n_obs} spheres: {} warm QPs, {} factorisations ({} by the active-set start) with limited leaves, {} ({}) without",
            qps.len(),
            facts[0],
            as_solved[0],
            facts[1],
            as_solved[1]
        );
        assert!(facts[0] <= facts[1], "{n_obs} spheres: {facts:?}");
    }
}

/// The leave cap follows the last change of guess, its joins included: after
/// a change that joined J violated rows (and dropped the 4 of a first capped
/// change), the next change may drop max(4, J) rows, those with the most
/// negative multipliers, on seeded random multistage QPs.
#[test]
fn leave_cap_follows_the_last_change() {
    use super::super::active_set::AS_LEAVE_MIN;
    let mut tested = 0usize;
    for seed in 0..80u64 {
        let (_, qp, mut st) = solved_random_qp(3100, seed);
        st.update(&qp).unwrap();
        st.guess_from_last_point();
        st.fresh_az();
        let me = st.me;
        let act: Vec<usize> = (0..st.mi).filter(|&i| st.aset.act[i]).collect();
        let off: Vec<usize> = (0..st.mi).filter(|&i| !st.aset.act[i]).collect();
        let joins = AS_LEAVE_MIN + 3;
        if act.len() < AS_LEAVE_MIN + joins + 1 || off.len() < joins {
            continue;
        }
        // distinct negative multipliers on every guessed-active row (the most
        // negative first), and `joins` inactive rows violated
        for (k, &i) in act.iter().enumerate() {
            st.it.lam[i] = -1.0 - (act.len() - k) as f64;
        }
        for &i in &off[..joins] {
            st.data.b[me + i] = st.res.az[me + i] - 1.0;
        }
        st.pin_active_set();
        let r = st.residuals();
        // a capped change after one that moved no row: 4 rows leave, `joins` join
        let mut prev = Some(0);
        assert!(st.flip_signs(r.dscale, &mut prev));
        let still = |st: &StructuredQp| act.iter().filter(|&&i| st.aset.act[i]).count();
        assert_eq!(act.len() - still(&st), AS_LEAVE_MIN, "seed {seed}");
        assert!(off[..joins].iter().all(|&i| st.aset.act[i]), "seed {seed}");
        assert_eq!(prev, Some(joins), "seed {seed}");
        // the next change may drop as many rows as the last one joined: the
        // most negative of the remaining ones
        st.pin_active_set();
        let r = st.residuals();
        assert!(st.flip_signs(r.dscale, &mut prev));
        assert_eq!(act.len() - still(&st), AS_LEAVE_MIN + joins, "seed {seed}");
        assert!(
            act[..AS_LEAVE_MIN + joins].iter().all(|&i| !st.aset.act[i]),
            "seed {seed}: not the most negative rows left"
        );
        assert_eq!(prev, Some(joins), "seed {seed}");
        tested += 1;
    }
    assert!(tested >= 10, "{tested} QPs with enough rows");
}

/// After a failed active-set start the warm point spans the new data's
/// primal residual: every pair has s_i λ_i ≥ 0.5 × the largest row-relative
/// residual at the old point (inequalities counted when violated), on seeded
/// random multistage QPs whose bounds moved.
#[test]
fn warm_point_after_a_failed_start_spans_the_residual() {
    use super::super::start::WARM_MU_RESIDUAL_AS;
    use rand::Rng;
    let mut tested = 0usize;
    for seed in 0..40u64 {
        let (mut rng, mut qp, mut st) = solved_random_qp(3200, seed);
        for b in qp.b.iter_mut().skip(qp.n_eq) {
            *b += 0.2 * (1.0 + b.abs()) * rng.gen_range(-1.0..1.0);
        }
        st.update(&qp).unwrap();
        st.warm_point(true);
        let me = st.me;
        let (az, b) = (&st.res.az, &st.data.b);
        let mut pw = 0.0f64;
        for r in 0..me {
            pw = pw.max((az[r] - b[r]).abs() / (1.0 + b[r].abs()));
        }
        for r in me..me + st.mi {
            pw = pw.max((az[r] - b[r]).max(0.0) / (1.0 + b[r].abs()));
        }
        if pw < 1e-3 {
            continue;
        }
        for i in 0..st.mi {
            let c = st.it.s[i] * st.it.lam[i];
            let floor = WARM_MU_RESIDUAL_AS * pw;
            assert!(
                c >= floor * (1.0 - 1e-12),
                "seed {seed}: row {i}: s λ = {c} < {floor}"
            );
        }
        tested += 1;
    }
    assert!(tested >= 10, "{tested} QPs moved");
}
