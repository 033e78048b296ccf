//! Dense kernels of the stage blocks: the LDLᵀ of a block, its triangular
//! solves, and the short dot products and linear combinations they run on.

/// Pivots within this of zero, or of the wrong sign, are regularised dynamically.
pub(super) const DYN_EPS: f64 = 1e-13;
/// The magnitude a dynamically regularised pivot is given.
pub(super) const DYN_DELTA: f64 = 1e-7;

/// Σ a_i b_i c_i over the common length, in four independent partial sums:
/// a single running sum is bound by the floating-point add latency.
#[inline(always)]
pub(super) fn dot3(a: &[f64], b: &[f64], c: &[f64]) -> f64 {
    let n = a.len().min(b.len()).min(c.len());
    let (a, b, c) = (&a[..n], &b[..n], &c[..n]);
    let mut acc = [0.0f64; 4];
    let (ac, bc, cc) = (a.chunks_exact(4), b.chunks_exact(4), c.chunks_exact(4));
    let (ar, br, cr) = (ac.remainder(), bc.remainder(), cc.remainder());
    for ((x, y), z) in ac.zip(bc).zip(cc) {
        for l in 0..4 {
            acc[l] += x[l] * y[l] * z[l];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for ((x, y), z) in ar.iter().zip(br).zip(cr) {
        s += x * y * z;
    }
    s
}

/// Σ a_i b_i over the common length, in four independent partial sums.
#[inline(always)]
pub(super) fn dot2(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let (ac, bc) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ar, br) = (ac.remainder(), bc.remainder());
    for (x, y) in ac.zip(bc) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ar.iter().zip(br) {
        s += x * y;
    }
    s
}

/// dst ← (`SET`: 0, else dst) + Σ_t c_t · src\[o_t..o_t + dst.len()\] over the
/// terms (c_t, o_t), four per pass over `dst`: the one kernel of the dense
/// updates (the rank updates of the stage blocks, the Riccati products). The
/// vectors here are 4 to 20 entries long, so a pass (loads, stores, loop
/// control) costs more than its multiply–adds.
#[inline(always)]
pub(super) fn comb_terms<const SET: bool>(
    dst: &mut [f64],
    src: &[f64],
    terms: impl IntoIterator<Item = (f64, usize)>,
) {
    let mut pend = [(0.0, 0usize); 4];
    let (mut np, mut first) = (0, SET);
    for t in terms {
        pend[np] = t;
        np += 1;
        if np == 4 {
            if first {
                comb::<true>(dst, src, &pend);
            } else {
                comb::<false>(dst, src, &pend);
            }
            (np, first) = (0, false);
        }
    }
    if first {
        if np == 0 {
            for x in dst.iter_mut() {
                *x = 0.0;
            }
        }
        comb::<true>(dst, src, &pend[..np]);
    } else {
        comb::<false>(dst, src, &pend[..np]);
    }
}

/// dst += Σ_t c_t · src\[o_t..o_t + dst.len()\] (`SET`: dst = Σ …) for up to four
/// terms (c_t, o_t), in one pass over `dst` (no terms: `dst` unchanged).
#[inline(always)]
fn comb<const SET: bool>(dst: &mut [f64], src: &[f64], terms: &[(f64, usize)]) {
    let len = dst.len();
    let sl = |o: usize| &src[o..o + len];
    let put = |x: &mut f64, v: f64| {
        if SET {
            *x = v;
        } else {
            *x += v;
        }
    };
    match *terms {
        [(c0, o0), (c1, o1), (c2, o2), (c3, o3)] => {
            let (a0, a1, a2, a3) = (sl(o0), sl(o1), sl(o2), sl(o3));
            for i in 0..len {
                put(
                    &mut dst[i],
                    c0 * a0[i] + c1 * a1[i] + c2 * a2[i] + c3 * a3[i],
                );
            }
        }
        [(c0, o0), (c1, o1), (c2, o2)] => {
            let (a0, a1, a2) = (sl(o0), sl(o1), sl(o2));
            for i in 0..len {
                put(&mut dst[i], c0 * a0[i] + c1 * a1[i] + c2 * a2[i]);
            }
        }
        [(c0, o0), (c1, o1)] => {
            let (a0, a1) = (sl(o0), sl(o1));
            for i in 0..len {
                put(&mut dst[i], c0 * a0[i] + c1 * a1[i]);
            }
        }
        [(c0, o0)] => {
            for (x, &a) in dst.iter_mut().zip(sl(o0)) {
                put(x, c0 * a);
            }
        }
        _ => {}
    }
}

/// Rows t..n of the four columns j..j+4 of the column-major n×n matrix `l`.
#[inline(always)]
fn below4(l: &[f64], n: usize, j: usize, t: usize) -> [&[f64]; 4] {
    let len = n - t;
    let col = |c: usize| &l[c * n + t..c * n + t + len];
    [col(j), col(j + 1), col(j + 2), col(j + 3)]
}

/// Dense LDLᵀ in place of the column-major n×n block `m` (lower part used),
/// left-looking: column j is updated by the finished columns k < j with
/// L\[j,k\] ≠ 0 (so the sparse slack columns placed first in the block cost
/// almost nothing), four columns per pass over column j, then its pivot is
/// taken with dynamic regularisation by expected sign. On return the strict
/// lower part holds the unit L, `d` the pivots.
pub(super) fn factor_dense(
    m: &mut [f64],
    n: usize,
    d: &mut [f64],
    signs: &[i8],
    n_dyn: &mut usize,
) {
    let m = &mut m[..n * n];
    let d = &mut d[..n];
    for j in 0..n {
        let (done, rest) = m.split_at_mut(j * n);
        let colj = &mut rest[j..n];
        // colj −= Σ_k L[j, k] d_k L[j.., k] over the nonzero L[j, k]
        let terms = (0..j).filter_map(|k| {
            let ljk = done[k * n + j];
            (ljk != 0.0).then(|| (-(ljk * d[k]), k * n + j))
        });
        comb_terms::<false>(colj, done, terms);
        let mut p = colj[0];
        if signs[j] > 0 {
            if p <= DYN_EPS {
                p = DYN_DELTA;
                *n_dyn += 1;
            }
        } else if p >= -DYN_EPS {
            p = -DYN_DELTA;
            *n_dyn += 1;
        }
        d[j] = p;
        colj[0] = p;
        let inv = 1.0 / p;
        for v in &mut colj[1..] {
            *v *= inv;
        }
    }
}

/// In place: r ← L⁻¹ r, L unit lower (column-major n×n).
pub(super) fn fwd(l: &[f64], n: usize, r: &mut [f64]) {
    fwd_from(l, n, r, 0);
}

/// In place: r ← L⁻¹ r where r\[..st\] = 0; four columns per pass.
pub(super) fn fwd_from(l: &[f64], n: usize, r: &mut [f64], st: usize) {
    let l = &l[..n * n];
    let r = &mut r[..n];
    let mut j = st;
    while j + 4 <= n {
        // the 4×4 diagonal triangle
        let c0 = j * n;
        let c1 = c0 + n;
        let c2 = c1 + n;
        let r0 = r[j];
        let r1 = r[j + 1] - l[c0 + j + 1] * r0;
        let r2 = r[j + 2] - l[c0 + j + 2] * r0 - l[c1 + j + 2] * r1;
        let r3 = r[j + 3] - l[c0 + j + 3] * r0 - l[c1 + j + 3] * r1 - l[c2 + j + 3] * r2;
        r[j + 1] = r1;
        r[j + 2] = r2;
        r[j + 3] = r3;
        if r0 != 0.0 || r1 != 0.0 || r2 != 0.0 || r3 != 0.0 {
            let t = j + 4;
            let len = n - t;
            let [a0, a1, a2, a3] = below4(l, n, j, t);
            let rr = &mut r[t..n];
            for i in 0..len {
                rr[i] -= a0[i] * r0 + a1[i] * r1 + a2[i] * r2 + a3[i] * r3;
            }
        }
        j += 4;
    }
    while j < n {
        let v = r[j];
        if v != 0.0 {
            let col = &l[j * n + j + 1..(j + 1) * n];
            for (a, b) in r[j + 1..n].iter_mut().zip(col) {
                *a -= b * v;
            }
        }
        j += 1;
    }
}

/// In place: r ← L⁻ᵀ r; four columns per pass, from the last.
pub(super) fn bwd(l: &[f64], n: usize, r: &mut [f64]) {
    let l = &l[..n * n];
    let r = &mut r[..n];
    // the n mod 4 last columns one by one
    let mut j = n;
    while !j.is_multiple_of(4) {
        j -= 1;
        let col = &l[j * n + j + 1..(j + 1) * n];
        r[j] -= dot2(&r[j + 1..n], col);
    }
    while j >= 4 {
        j -= 4;
        let c0 = j * n;
        let c1 = c0 + n;
        let c2 = c1 + n;
        let t = j + 4;
        let len = n - t;
        let [a0, a1, a2, a3] = below4(l, n, j, t);
        let rr = &r[t..n];
        let rr = &rr[..len];
        let (mut s0, mut s1, mut s2, mut s3) = (0.0, 0.0, 0.0, 0.0);
        for i in 0..len {
            let x = rr[i];
            s0 += a0[i] * x;
            s1 += a1[i] * x;
            s2 += a2[i] * x;
            s3 += a3[i] * x;
        }
        let x3 = r[j + 3] - s3;
        let x2 = r[j + 2] - s2 - l[c2 + j + 3] * x3;
        let x1 = r[j + 1] - s1 - l[c1 + j + 2] * x2 - l[c1 + j + 3] * x3;
        let x0 = r[j] - s0 - l[c0 + j + 1] * x1 - l[c0 + j + 2] * x2 - l[c0 + j + 3] * x3;
        r[j] = x0;
        r[j + 1] = x1;
        r[j + 2] = x2;
        r[j + 3] = x3;
    }
}

/// ‖v‖∞ (NaN entries ignored, as `f64::max` does), in eight independent lanes: the
/// single-accumulator fold is a serial dependency chain the compiler may not reorder.
pub(super) fn inf_norm(v: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let ch = v.chunks_exact(8);
    let rem = ch.remainder();
    for c in ch {
        for l in 0..8 {
            acc[l] = acc[l].max(c[l].abs());
        }
    }
    let m = acc.iter().fold(0.0f64, |a, &x| a.max(x));
    rem.iter().fold(m, |a, x| a.max(x.abs()))
}

/// Whether every entry of `v` is finite, without a branch per entry: x · 0 is ±0
/// for finite x and NaN otherwise, and a NaN survives the sums.
pub(super) fn all_finite(v: &[f64]) -> bool {
    let mut acc = [0.0f64; 4];
    let ch = v.chunks_exact(4);
    let rem = ch.remainder();
    for c in ch {
        for l in 0..4 {
            acc[l] += c[l] * 0.0;
        }
    }
    let r: f64 = rem.iter().map(|x| x * 0.0).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + r == 0.0
}
