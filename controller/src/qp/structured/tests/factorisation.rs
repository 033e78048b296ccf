//! The factorisation and its kernels: partial refactorisation, the Riccati
//! path against the generic one, the dense kernels, and P z.

use super::super::active_set::{AS_W, AS_W_OFF};
use super::super::dense::{bwd, factor_dense, fwd, fwd_from, inf_norm};
use super::super::kkt::kkt_mul;
use super::super::kkt_map::diag_last;
use super::super::{Formulation, StructuredOptions, StructuredQp};
use super::{record_qps, scenario, seeded_qp};
use crate::Controller;
use crate::qp::QpSolver;

/// The partial refactorisation after a change of guess is the full one, to
/// the bit: on recorded UAV QPs with 8 obstacles and on seeded random
/// multistage QPs, a random guess is factorised, rows whose weight enters
/// only the first blocks change (in half of the trials their entries of A
/// also move in place, as an SQP iteration moves the linearised rows), and
/// the factorisation of the new guess from those blocks must give the same
/// pivots, regularisation count and KKT solution as a factorisation of all of
/// them.
#[test]
fn partial_refactorisation_equals_full() {
    use rand::{Rng, SeedableRng};
    let s = scenario("uav_cluttered.toml");
    // 8 obstacles fill every avoidance slot, 2 leave most of them vacant
    let mut qps = record_qps(&s, 24, 8, 4);
    qps.extend(record_qps(&s, 12, 2, 4));
    let n_uav = qps.len();
    for seed in 0..40u64 {
        qps.push(seeded_qp(4000 + seed, seed, 3, 12).1);
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let (mut partial, mut cases, mut moved_cases) = (0usize, 0usize, 0usize);
    let (mut part_asm, mut vacant) = (0usize, 0usize);
    for (q, qp) in qps.iter().enumerate() {
        let Ok(mut st) = StructuredQp::new(qp, StructuredOptions::default()) else {
            continue;
        };
        if st.kkt.ldl.ric.is_none() || st.mi == 0 {
            continue;
        }
        // the recorded UAV QPs assemble in part too (block k's recursion reads
        // only what block k owns)
        assert!(st.asm.part_asm || q >= n_uav, "QP {q}: full assembly only");
        let nb = st.kkt.ldl.nb;
        let mut cur = qp.clone();
        for trial in 0..4 {
            for i in 0..st.mi {
                st.aset.act[i] = rng.gen_bool(0.3);
            }
            let weights = |st: &mut StructuredQp| {
                for (w, &a) in st.work.w.iter_mut().zip(&st.aset.act) {
                    *w = if a { AS_W } else { AS_W_OFF };
                }
            };
            weights(&mut st);
            st.kkt.ric_off = false;
            st.assemble_factor();
            if !st.kkt.ldl.ric_active {
                continue;
            }
            // as the active-set start records its factorisation
            st.aset.fact_act.copy_from_slice(&st.aset.act);
            st.aset.fact_valid = true;
            // change rows that enter blocks ..limit only: half of the trials also
            // move their entries of A in place first (inside and outside the guess)
            let limit = rng.gen_range(0..=nb) as u32;
            let mut redo = 0u32;
            if trial % 2 == 1 {
                let mut moved = cur.clone();
                for t in 0..moved.a.nzval.len() {
                    let r = moved.a.rowval[t];
                    if r >= moved.n_eq
                        && st.asm.row_redo[r - moved.n_eq] <= limit
                        && rng.gen_bool(0.3)
                    {
                        moved.a.nzval[t] *= 1.0 + rng.gen_range(-1e-3..1e-3);
                        redo = redo.max(st.asm.row_redo[r - moved.n_eq]);
                    }
                }
                let before = st.stats.in_place_updates;
                st.update(&moved).unwrap();
                if st.stats.in_place_updates == before {
                    continue;
                }
                assert!(
                    st.aset.fact_valid,
                    "QP {q} trial {trial}: kept after the move"
                );
                assert!(
                    st.aset.fact_stale.unwrap_or(0) <= redo,
                    "QP {q} trial {trial}"
                );
                cur = moved;
                moved_cases += 1;
            }
            for i in 0..st.mi {
                if st.asm.row_redo[i] <= limit && rng.gen_bool(0.2) {
                    st.aset.act[i] = !st.aset.act[i];
                    redo = redo.max(st.asm.row_redo[i]);
                }
            }
            weights(&mut st);
            let rhs: Vec<f64> = (0..st.kkt.kv.len())
                .map(|_| rng.gen_range(-1.0..1.0))
                .collect();
            st.assemble_factor_from(redo as usize);
            let ok_part = st.kkt.ldl.ric_active;
            let (d1, n1) = (st.kkt.ldl.d.clone(), st.kkt.ldl.n_dyn);
            let mut x1 = rhs.clone();
            st.kkt.ldl.solve(&mut x1);
            st.assemble_factor();
            assert_eq!(ok_part, st.kkt.ldl.ric_active, "QP {q} trial {trial}");
            if !ok_part {
                continue;
            }
            let mut x2 = rhs.clone();
            st.kkt.ldl.solve(&mut x2);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                n1, st.kkt.ldl.n_dyn,
                "QP {q} trial {trial}: regularisations"
            );
            assert_eq!(
                bits(&d1),
                bits(&st.kkt.ldl.d),
                "QP {q} trial {trial}: pivots"
            );
            assert_eq!(bits(&x1), bits(&x2), "QP {q} trial {trial}: solution");
            cases += 1;
            partial += usize::from((redo as usize) < nb);
            part_asm += usize::from((redo as usize) < nb && st.asm.part_asm);
            vacant += st.kkt.ldl.lzero.iter().filter(|&&z| z).count();
        }
    }
    eprintln!(
        "partial refactorisation: {partial} of {cases} cases skipped blocks ({part_asm} assembled in part), {moved_cases} after moving A in place; {vacant} uncoupled leaves"
    );
    assert!(
        cases >= 40 && partial * 2 >= cases && moved_cases >= 20,
        "{partial} of {cases}, {moved_cases}"
    );
    assert!(
        part_asm * 4 >= partial && vacant > 0,
        "{part_asm}, {vacant}"
    );
}

/// The Riccati factorisation against the second formulation, the generic block
/// LDLᵀ: on the same KKT systems (recorded closed-loop QPs, random barrier
/// weights over 12 and 20 decades, random right-hand sides) the Riccati
/// direction must satisfy the unregularised system as well as the generic one.
#[test]
fn riccati_kkt_solve_equals_generic() {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut checked = 0;
    for (name, n_obs) in [
        ("uav_cluttered.toml", 8usize),
        ("ball_plate_t1.toml", 0),
        ("ball_plate_t2.toml", 0),
    ] {
        let s = scenario(name);
        for qp in record_qps(&s, 6, n_obs, 3) {
            let mut ric = StructuredQp::new(&qp, StructuredOptions::default()).unwrap();
            let generic = StructuredOptions {
                formulation: Formulation {
                    riccati: false,
                    ..Formulation::default()
                },
                ..StructuredOptions::default()
            };
            let mut gen_qp = StructuredQp::new(&qp, generic).unwrap();
            assert!(
                ric.kkt.ldl.ric.is_some(),
                "{name}: the Riccati path must apply"
            );
            // block 0's initial-state rows pair with their states
            let nx = Controller::from_scenario(&s).unwrap().design().nx;
            assert_eq!(
                ric.kkt.ldl.ric.as_ref().map(|p| p.initial_pairs()),
                Some(nx),
                "{name}: initial-state pairs"
            );
            assert!(gen_qp.kkt.ldl.ric.is_none());
            for trial in 0..4 {
                let span = if trial < 3 { 12.0 } else { 20.0 };
                let w: Vec<f64> = (0..ric.mi)
                    .map(|_| 10f64.powf(span * next() - span / 2.0))
                    .collect();
                let rz: Vec<f64> = (0..ric.n).map(|_| next() - 0.5).collect();
                let ry: Vec<f64> = (0..ric.me).map(|_| next() - 0.5).collect();
                for q in [&mut ric, &mut gen_qp] {
                    q.work.w.copy_from_slice(&w);
                    q.assemble_factor();
                    q.work.rhs_z.copy_from_slice(&rz);
                    q.work.rhs_y.copy_from_slice(&ry);
                    q.kkt_solve(false);
                }
                if trial < 3 {
                    assert!(ric.kkt.ldl.ric_active, "{name} trial {trial}: fell back");
                }
                // Random weights make ill-conditioned systems (the directions of the
                // two factorisations differ along near-null directions), so the
                // measure is the residual against the unregularised matrix: the
                // Riccati one within 10× the generic one, and tiny relative to
                // the solution.
                let mut res = [0.0f64; 2];
                for (k, q) in [&mut ric, &mut gen_qp].into_iter().enumerate() {
                    let (dz, dy) = (q.dir.dz.clone(), q.dir.dy.clone());
                    let (mut tz, mut ty) = (vec![0.0; q.n], vec![0.0; q.me]);
                    kkt_mul(
                        &q.data,
                        &q.work.w,
                        &mut q.work.tm,
                        &mut q.res.pz,
                        &dz,
                        &dy,
                        &mut tz,
                        &mut ty,
                    );
                    for (t, r) in tz.iter().zip(&rz).chain(ty.iter().zip(&ry)) {
                        res[k] = res[k].max((t - r).abs());
                    }
                }
                let scale = 1.0 + inf_norm(&ric.dir.dz).max(inf_norm(&ric.dir.dy));
                assert!(
                    res[0] <= 10.0 * res[1] + 1e-12 && res[0] <= 1e-9 * scale,
                    "{name} trial {trial}: residual {:e} (generic {:e}, solution {scale:e})",
                    res[0],
                    res[1]
                );
                checked += 1;
            }
        }
    }
    assert!(checked >= 12);
}

/// The dense kernels (four-column passes, remainders, zero-skipping) against
/// nalgebra: for quasi-definite blocks of every size 1..=40 (a positive part,
/// then a negative one, some leading columns sparse, as the stage blocks are),
/// L D Lᵀ reproduces the matrix, L⁻¹ then D⁻¹ then L⁻ᵀ solves it, and
/// `fwd_from` with a zero head equals `fwd` (up to rounding).
#[test]
fn dense_kernels_match_nalgebra() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for n in 1..=40usize {
        let np = n.div_ceil(2) + n % 3;
        let np = np.min(n);
        // M = [H  Cᵀ; C  −(δ + C H⁻¹ Cᵀ)-ish] built as [H Cᵀ; C −G] with H, G SPD
        let mut h = nalgebra::DMatrix::<f64>::zeros(n, n);
        let b = nalgebra::DMatrix::<f64>::from_fn(n, n, |_, _| rng.gen_range(-1.0..1.0));
        let spd = &b * b.transpose() + nalgebra::DMatrix::identity(n, n) * 0.5;
        for i in 0..n {
            for j in 0..n {
                let (pi, pj) = (i < np, j < np);
                h[(i, j)] = match (pi, pj) {
                    (true, true) => spd[(i, j)],
                    (false, false) => -spd[(i, j)],
                    _ => rng.gen_range(-1.0..1.0),
                };
            }
        }
        for i in 0..n {
            for j in 0..i {
                h[(j, i)] = h[(i, j)];
            }
        }
        // the first two primal columns sparse (slack-like): diagonal plus one entry
        for c in 0..np.min(2) {
            for r in c + 1..n {
                if r != n - 1 {
                    h[(r, c)] = 0.0;
                    h[(c, r)] = 0.0;
                }
            }
        }
        let mut m = vec![0.0; n * n];
        for j in 0..n {
            for i in 0..n {
                m[j * n + i] = h[(i, j)];
            }
        }
        let signs: Vec<i8> = (0..n).map(|i| if i < np { 1 } else { -1 }).collect();
        let (mut d, mut n_dyn) = (vec![0.0; n], 0usize);
        factor_dense(&mut m, n, &mut d, &signs, &mut n_dyn);
        assert_eq!(n_dyn, 0, "n = {n}: a regularised pivot");
        let mut l = nalgebra::DMatrix::<f64>::identity(n, n);
        for j in 0..n {
            for i in j + 1..n {
                l[(i, j)] = m[j * n + i];
            }
        }
        let rec = &l
            * nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&d))
            * l.transpose();
        let err = (&rec - &h).abs().max();
        assert!(
            err <= 1e-9 * (1.0 + h.abs().max()),
            "n = {n}: ‖LDLᵀ − M‖ = {err}"
        );
        let rhs: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut x = rhs.clone();
        fwd(&m, n, &mut x);
        for (v, di) in x.iter_mut().zip(&d) {
            *v /= di;
        }
        bwd(&m, n, &mut x);
        let want = h
            .clone()
            .lu()
            .solve(&nalgebra::DVector::from_column_slice(&rhs))
            .unwrap();
        let e = x
            .iter()
            .zip(want.iter())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            e <= 1e-8 * (1.0 + want.abs().max()),
            "n = {n}: solve error {e}"
        );
        for st in 0..n {
            let mut r1: Vec<f64> = (0..n).map(|i| if i < st { 0.0 } else { rhs[i] }).collect();
            let mut r2 = r1.clone();
            fwd(&m, n, &mut r1);
            fwd_from(&m, n, &mut r2, st);
            // the passes group other columns: equal up to rounding
            for (a, b) in r1.iter().zip(&r2) {
                assert!(
                    (a - b).abs() <= 1e-12 * (1.0 + a.abs()),
                    "n = {n}, st = {st}"
                );
            }
        }
    }
}

/// The branch-free P z (off-diagonals, then the diagonal) is the general
/// loop's sum in the same order, bit for bit, on the controller's QPs; and
/// `diag_last` declines a pattern whose diagonal is not last.
#[test]
fn p_mul_split_equals_general_loop() {
    assert_eq!(diag_last(&[0, 1, 3], &[0, 0, 1]), Some(vec![0, 2]));
    assert_eq!(diag_last(&[0, 0, 1], &[0]), Some(vec![0, 1]));
    assert_eq!(diag_last(&[0, 2], &[0, 0]), None);
    let mut checked = 0;
    for (name, n_obs) in [("uav_cluttered.toml", 8usize), ("ball_plate_t1.toml", 0)] {
        for qp in record_qps(&scenario(name), 3, n_obs, 2) {
            let st = StructuredQp::new(&qp, StructuredOptions::default()).unwrap();
            assert!(
                st.data.p_offend.is_some(),
                "{name}: P is a sorted upper triangle"
            );
            let mut general = st.clone();
            general.data.p_offend = None;
            let z: Vec<f64> = (0..st.n)
                .map(|j| ((j * 7919) % 101) as f64 / 50.0 - 1.0)
                .collect();
            let (mut a, mut b) = (vec![0.0; st.n], vec![0.0; st.n]);
            st.data.p_mul(&z, &mut a);
            general.data.p_mul(&z, &mut b);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b), "{name}");
            assert!(a.iter().any(|v| *v != 0.0));
            checked += 1;
        }
    }
    assert!(checked >= 4);
}
