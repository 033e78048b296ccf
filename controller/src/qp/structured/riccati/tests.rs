//! Unit tests of the Riccati path's kernels.

use super::kernels::{small_matmul, sub_matvec};
use faer::{Accum, MatMut, MatRef};
use rand::{Rng, SeedableRng};

/// `sub_matvec` against the plain double loop, for every fixed width (1..=16)
/// and the generic path beyond it, with zero terms, no terms and a matrix
/// stored in a longer buffer (as the solve passes it).
#[test]
fn sub_matvec_matches_the_loop() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for n in 1..=24usize {
        for m in [0usize, 1, 3, 4, 7, 12, 20] {
            let a: Vec<f64> = (0..n * m + 5).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let w: Vec<f64> = (0..m)
                .map(|_| {
                    if rng.gen_bool(0.3) {
                        0.0
                    } else {
                        rng.gen_range(-2.0..2.0)
                    }
                })
                .collect();
            let out0: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mut want = out0.clone();
            for (c, &wc) in w.iter().enumerate() {
                for (i, o) in want.iter_mut().enumerate() {
                    *o -= a[c * n + i] * wc;
                }
            }
            let mut got = out0.clone();
            sub_matvec(&mut got, &a, &w);
            for (g, x) in got.iter().zip(&want) {
                assert!((g - x).abs() <= 1e-13, "n {n} m {m}: {g} vs {x}");
            }
        }
    }
}

/// `small_matmul` against the triple loop, for shapes on both sides of the
/// split (m·n·k up to 40³, strided destinations, transposed factors), both
/// accumulation modes and k = 0.
#[test]
fn small_matmul_matches_the_triple_loop() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    for case in 0..300 {
        let (m, n, k) = (
            rng.gen_range(1..=40usize),
            rng.gen_range(1..=40usize),
            if case % 25 == 0 {
                0
            } else {
                rng.gen_range(1..=40usize)
            },
        );
        let ld = m + rng.gen_range(0..3usize);
        let add = rng.gen_bool(0.5);
        let alpha: f64 = rng.gen_range(-2.0..2.0);
        // lhs stored as its transpose (k × m, column-major) half of the time
        let lhs_t = rng.gen_bool(0.5);
        let lv: Vec<f64> = (0..m * k).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let rv: Vec<f64> = (0..k * n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let d0: Vec<f64> = (0..ld * n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let lhs_at = |i: usize, p: usize| if lhs_t { lv[i * k + p] } else { lv[p * m + i] };
        let mut want = d0.clone();
        for j in 0..n {
            for i in 0..m {
                let s: f64 = (0..k).map(|p| lhs_at(i, p) * rv[j * k + p]).sum();
                let w = &mut want[j * ld + i];
                *w = if add { *w } else { 0.0 } + alpha * s;
            }
        }
        let mut got = d0.clone();
        let lm = if lhs_t {
            MatRef::from_column_major_slice(&lv, k, m).transpose()
        } else {
            MatRef::from_column_major_slice(&lv, m, k)
        };
        let rm = MatRef::from_column_major_slice(&rv, k, n);
        let dm = MatMut::from_column_major_slice_with_stride_mut(&mut got, m, n, ld);
        let acc = if add { Accum::Add } else { Accum::Replace };
        small_matmul(dm, acc, lm, rm, alpha);
        for j in 0..n {
            for i in 0..ld {
                let (g, w) = (got[j * ld + i], want[j * ld + i]);
                if i >= m {
                    assert_eq!(g, d0[j * ld + i], "case {case}: padding row {i} written");
                } else {
                    assert!(
                        (g - w).abs() <= 1e-12 * (1.0 + k as f64),
                        "case {case} ({m}×{n}×{k}): [{i}, {j}] {g} vs {w}"
                    );
                }
            }
        }
    }
}
