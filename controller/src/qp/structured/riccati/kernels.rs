//! The short dense kernels of the Riccati path: block products by faer's
//! small-matrix kernels, and matrix–vector updates of a stage's width.

use faer::linalg::matmul::matmul;
use faer::reborrow::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};

use crate::qp::structured::dense::comb_terms;

/// Largest m·n·k that faer multiplies with its allocation-free small-matrix kernels.
const MM_SMALL: usize = 16 * 16 * 16;

/// dst ← accum(dst) + α · lhs · rhs by faer, split in halves along its largest
/// dimension until every product is at most [`MM_SMALL`], so that each takes
/// faer's small-matrix kernels and nothing is allocated whatever the block sizes
/// (the UAV's stage products, up to 20 × 16 × 12, take one call).
pub(super) fn small_matmul(
    mut dst: MatMut<'_, f64>,
    accum: Accum,
    lhs: MatRef<'_, f64>,
    rhs: MatRef<'_, f64>,
    alpha: f64,
) {
    let (m, n, k) = (dst.nrows(), dst.ncols(), lhs.ncols());
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if accum == Accum::Replace {
            dst.fill(0.0);
        }
        return;
    }
    if m * n * k <= MM_SMALL {
        matmul(dst, accum, lhs, rhs, alpha, Par::Seq);
    } else if k >= m && k >= n {
        let h = k / 2;
        small_matmul(
            dst.rb_mut(),
            accum,
            lhs.subcols(0, h),
            rhs.subrows(0, h),
            alpha,
        );
        small_matmul(
            dst,
            Accum::Add,
            lhs.subcols(h, k - h),
            rhs.subrows(h, k - h),
            alpha,
        );
    } else if m >= n {
        let h = m / 2;
        let (top, bot) = dst.split_at_row_mut(h);
        small_matmul(top, accum, lhs.subrows(0, h), rhs, alpha);
        small_matmul(bot, accum, lhs.subrows(h, m - h), rhs, alpha);
    } else {
        let h = n / 2;
        let (left, right) = dst.split_at_col_mut(h);
        small_matmul(left, accum, lhs, rhs.subcols(0, h), alpha);
        small_matmul(right, accum, lhs, rhs.subcols(h, n - h), alpha);
    }
}

/// out −= A w for the column-major out.len() × w.len() matrix A stored from the
/// start of `a`. The common widths (up to 16 rows: a stage's states, or its
/// inputs and states) take [`sub_matvec_n`], whose fixed length keeps the sum in
/// registers; the others run by columns, four per pass over `out` (no
/// horizontal sums).
pub(super) fn sub_matvec(out: &mut [f64], a: &[f64], w: &[f64]) {
    macro_rules! fixed {
        ($($n:literal)*) => {
            match out.len() {
                $($n if a.len() >= $n * w.len() => {
                    if let Ok(o) = <&mut [f64; $n]>::try_from(&mut *out) {
                        return sub_matvec_n::<$n>(o, a, w);
                    }
                })*
                _ => {}
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16);
    let n = out.len();
    let terms = w
        .iter()
        .enumerate()
        .filter(|(_, wc)| **wc != 0.0)
        .map(|(c, &wc)| (-wc, c * n));
    comb_terms::<false>(out, a, terms);
}

/// [`sub_matvec`] for N rows: Σ_c w_c A[:, c] is summed in a local [f64; N]
/// (registers, unrolled, without a branch per column) and subtracted once.
#[inline(always)]
fn sub_matvec_n<const N: usize>(out: &mut [f64; N], a: &[f64], w: &[f64]) {
    let mut acc = [0.0f64; N];
    let (cols, _) = a.as_chunks::<N>();
    for (col, &wc) in cols.iter().zip(w) {
        for i in 0..N {
            acc[i] += col[i] * wc;
        }
    }
    for i in 0..N {
        out[i] -= acc[i];
    }
}
