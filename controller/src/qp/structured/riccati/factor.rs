//! The Riccati factorisation: backward over the stage blocks, each block's work
//! matrix from the next block's P (the pair elimination) and its own entries,
//! the closed-form slacks, the dense LDLᵀ of the inputs and its Schur
//! complement on the states, which is the next P.

use faer::{Accum, MatMut, MatRef};

use super::kernels::small_matmul;
use super::{Blk, Plan, RIC_CANCEL, TRI_FILL_MIN, add_globals};
use crate::qp::structured::block_ldl::BlockLdl;
use crate::qp::structured::dense::{DYN_DELTA, DYN_EPS};

/// The scratch of the closed-form slacks' elimination.
struct SlackScratch<'a> {
    sinv: &'a mut [f64],
    sg: &'a mut [f64],
    dx2: &'a mut [f64],
    sgrp: &'a mut [(usize, f64)],
}

impl Plan {
    /// Factorises the core of `ldl` (leaves already eliminated into `ldl.m`);
    /// adds the globals' Schur complement to the global block (not factorised
    /// here). Returns `false` when a P_k fails the safeguards (`docs/structured-qp.md`,
    /// "Riccati elimination"): the caller then re-assembles the full matrix for
    /// the generic factorisation.
    ///
    /// Only blocks `..redo` are factorised anew (`redo` = the number of blocks,
    /// all of them, in general). Blocks `redo..` keep the previous factorisation
    /// of this plan, which the caller vouches for: their entries, and those of
    /// every later block, are the same as then (the recursion runs backward, so
    /// block k depends on blocks k.. only). Their globals' parts join the global
    /// block in the order of a full factorisation, so the result is the same to
    /// the bit.
    pub(in crate::qp::structured) fn factor(
        &mut self,
        ldl: &mut BlockLdl,
        w: &[f64],
        a: &[f64],
        redo: usize,
    ) -> bool {
        let nb = ldl.nb;
        let redo = redo.min(nb);
        for k in (redo..nb).rev() {
            let b = &self.blocks[k];
            add_globals(ldl, b, &self.t[b.toff..b.toff + b.nt * b.nt]);
            ldl.n_dyn += self.bdyn[k] as usize;
        }
        for k in (0..redo).rev() {
            if !self.factor_block(ldl, w, a, k) {
                return false;
            }
        }
        true
    }

    /// Block k of the recursion (block k + 1 already factorised): its work
    /// matrix T_k, the closed-form slacks, the inputs' LDLᵀ and its Schur
    /// complement, the cancellation test and the globals' part.
    fn factor_block(&mut self, ldl: &mut BlockLdl, w: &[f64], a: &[f64], k: usize) -> bool {
        let na = ldl.gact.len();
        let (head, tail) = self.blocks.split_at(k + 1);
        let b = &head[k];
        let nt = b.nt;
        let nr = b.nr;
        let (tk, tnext) = self.t.split_at_mut(b.toff + nt * nt);
        let tk = &mut tk[b.toff..];
        if let Some(b1) = tail.first() {
            let t1 = &tnext[b1.toff - b.toff - nt * nt..][..b1.nt * b1.nt];
            let nx = b.lam.len();
            let pf = &mut self.pf[b.pfoff..b.pfoff + nx * (nx + na)];
            let fd = &self.fd[b.fdoff..b.fdoff + nx * nr];
            let fdt = &self.fdt[b.fdoff..b.fdoff + nx * nr];
            pair_update(b, b1, tk, t1, pf, &mut self.q, (fd, fdt), &ldl.m, na);
        } else {
            // Only the lower triangle (column c from row c on) is ever read: a block
            // TRI_FILL_MIN or more wide clears just that, a narrower one in one pass.
            if nt >= TRI_FILL_MIN {
                for c in 0..nt {
                    tk[c * nt + c..(c + 1) * nt].fill(0.0);
                }
            } else {
                tk.fill(0.0);
            }
            for &(ti, l) in &b.gath {
                tk[ti as usize] = ldl.m[l as usize];
            }
        }
        let mut scratch = SlackScratch {
            sinv: &mut self.sinv,
            sg: &mut self.sg,
            dx2: &mut self.dx2,
            sgrp: &mut self.sgrp,
        };
        if !closed_form_slacks(b, tk, w, a, &ldl.m, &mut scratch) {
            return false;
        }
        // the states' diagonal before their Schur update, for the cancellation test
        let dx = &mut self.dx[..nr - b.nu];
        for (t, d) in dx.iter_mut().enumerate() {
            let j = b.nu + t;
            *d = tk[j * nt + j];
        }
        let Some(ndyn) = factor_inputs(b, tk, ldl, &mut self.du) else {
            return false;
        };
        self.bdyn[k] = ndyn;
        ldl.n_dyn += ndyn as usize;
        trailing_update(b, tk, &self.du, &mut self.wsc);
        // P_k must stay positive, and must not come out of a cancellation that
        // lost more than log10(RIC_CANCEL) digits (a slack with a huge barrier
        // weight eliminated before the state it bounds)
        // (block 0's initial-state pairs take no pivot: nothing to test)
        let tested = if b.n0 > 0 { 0 } else { nr - b.nu };
        for (t, &before) in self.dx[..tested].iter().enumerate() {
            let j = b.nu + t;
            let after = tk[j * nt + j];
            if !(after > 0.0 && after.is_finite() && before <= RIC_CANCEL * after) {
                return false;
            }
        }
        add_globals(ldl, b, tk);
        true
    }
}

/// The pair (x_{k+1}, λ_k) into T_k (`tk`), from block k + 1's work matrix
/// `t1`: T_k = F'ᵀ P F' on R, −C F' on the globals, as the dense product Z F'
/// with Z = [F'ᵀ P; −C] (nt × nx, in `q`), then the block's own entries added
/// from the storage `m`. Stores [P | Cᵀ] in `pf` for the solve.
fn pair_update(
    b: &Blk,
    b1: &Blk,
    tk: &mut [f64],
    t1: &[f64],
    pf: &mut [f64],
    q: &mut [f64],
    (fd, fdt): (&[f64], &[f64]),
    m: &[f64],
    na: usize,
) {
    let (nt, nr) = (b.nt, b.nr);
    let nx = b.lam.len();
    let (nu1, nt1, nr1) = (b1.nu, b1.nt, b1.nr);
    let (ps, cs) = pf.split_at_mut(nx * nx);
    // column i2 of the stored lower triangle is row i2 of P from the
    // diagonal on (contiguous), and column i2 of P below it
    for i2 in 0..nx {
        let col = &t1[(nu1 + i2) * nt1 + nu1 + i2..(nu1 + i2) * nt1 + nu1 + nx];
        ps[i2 * nx + i2..(i2 + 1) * nx].copy_from_slice(col);
        for (t, &v) in col.iter().enumerate().skip(1) {
            ps[(i2 + t) * nx + i2] = v;
        }
    }
    // Z column-major nt × nx: its rows nr.. are −C
    let q = &mut q[..nx * nt];
    for i in 0..nx {
        let col = &t1[(nu1 + i) * nt1 + nr1..(nu1 + i) * nt1 + nr1 + na];
        for (a, &c) in col.iter().enumerate() {
            cs[a * nx + i] = c;
            q[i * nt + nr + a] = -c;
        }
    }
    let fd = MatRef::from_column_major_slice(fd, nx, nr);
    let fdt = MatRef::from_column_major_slice(fdt, nr, nx);
    let pm = MatRef::from_column_major_slice(&*ps, nx, nx);
    {
        let zm = MatMut::from_column_major_slice_mut(&mut *q, nt, nx);
        small_matmul(zm.subrows_mut(0, nr), Accum::Replace, fdt, pm, 1.0);
    }
    let zm = MatRef::from_column_major_slice(&*q, nt, nx);
    let tm = MatMut::from_column_major_slice_mut(&mut *tk, nt, nt);
    small_matmul(tm.subcols_mut(0, nr), Accum::Replace, zm, fd, 1.0);
    for c in nr..nt {
        tk[c * nt + c..(c + 1) * nt].fill(0.0);
    }
    for &(ti, l) in &b.gath {
        tk[ti as usize] += m[l as usize];
    }
}

/// The closed-form slacks of block b into T_k: with w'_i = W_i β_i²,
/// v_i = α_i / β_i and the pivot S = P_vv + δ + Σ_i w'_i, eliminating v adds
/// to the states
///   (j, j):  [(S − Σ_{i∈j} w'_i) Σ_{i∈j} w'_i v_i² + Σ_{i<l∈j} w'_i w'_l (v_i − v_l)²] / S
///   (j, j'): −g_j g_j' / S,  g_j = Σ_{i∈j} w'_i v_i = Σ_{i∈j} W_i α_i β_i,
/// every term non-negative on the diagonal: the difference
/// Σ W_i α_i² − g_j² / S of two numbers of the size of the largest
/// weight (a cancellation of all digits near the end of a solve) never forms.
/// Returns `false` when a pivot S is not positive and finite.
fn closed_form_slacks(
    b: &Blk,
    tk: &mut [f64],
    w: &[f64],
    a: &[f64],
    m: &[f64],
    sc: &mut SlackScratch<'_>,
) -> bool {
    let nt = b.nt;
    for sl in &b.sl {
        let base = m[sl.vloc];
        let mut stot = base;
        for &(i, bt, _, _) in &sl.rows {
            let be = a[bt as usize];
            stot += w[i as usize] * be * be;
        }
        if !(stot > 0.0 && stot.is_finite()) {
            return false;
        }
        let sinv = 1.0 / stot;
        sc.sinv[sl.sidx] = sinv;
        // groups of rows on one state (sorted by T index; sign rows last)
        let rows = &sl.rows;
        let mut r0 = 0;
        // weight of every row outside the current group, without subtraction:
        // base + the sign rows + Σ of the other groups, as a prefix and a suffix
        let mut prefix = 0.0;
        let sign_w: f64 = rows
            .iter()
            .filter(|r| r.3 == u32::MAX)
            .map(|&(i, bt, _, _)| w[i as usize] * a[bt as usize] * a[bt as usize])
            .sum();
        // suffix sums of the group weights, computed backwards first
        let ng_rows = rows.iter().filter(|r| r.3 != u32::MAX).count();
        let suf = &mut sc.dx2[..ng_rows + 1];
        suf[ng_rows] = 0.0;
        for t in (0..ng_rows).rev() {
            let (i, bt, _, _) = rows[t];
            suf[t] = suf[t + 1] + w[i as usize] * a[bt as usize] * a[bt as usize];
        }
        let mut gs = 0usize; // groups written so far (for the off-diagonals)
        while r0 < ng_rows {
            let xt = rows[r0].3;
            let mut r1 = r0;
            while r1 < ng_rows && rows[r1].3 == xt {
                r1 += 1;
            }
            let (mut sw, mut svv, mut g, mut intra) = (0.0, 0.0, 0.0, 0.0);
            for t in r0..r1 {
                let (i, bt, al, _) = rows[t];
                let (be, alv) = (a[bt as usize], a[al as usize]);
                let wi = w[i as usize];
                let wp = wi * be * be;
                let vi = alv / be;
                for t2 in r0..t {
                    let (i2, bt2, al2, _) = rows[t2];
                    let be2 = a[bt2 as usize];
                    let wp2 = w[i2 as usize] * be2 * be2;
                    let dv = vi - a[al2 as usize] / be2;
                    intra += wp * wp2 * dv * dv;
                }
                sw += wp;
                svv += wp * vi * vi;
                let gi = wi * alv * be;
                g += gi;
                sc.sg[sl.goff + t] = gi;
            }
            let rest = base + sign_w + prefix + suf[r1];
            let xt = xt as usize;
            tk[xt * nt + xt] += (rest * svv + intra) * sinv;
            // off-diagonals against the earlier groups
            sc.sgrp[gs] = (xt, g);
            for &(xt2, g2) in &sc.sgrp[..gs] {
                let (lo, hi) = (xt.min(xt2), xt.max(xt2));
                tk[lo * nt + hi] -= g * g2 * sinv;
            }
            gs += 1;
            prefix += sw;
            r0 = r1;
        }
        for t in ng_rows..rows.len() {
            sc.sg[sl.goff + t] = 0.0;
        }
    }
    true
}

/// Dense LDLᵀ of the U columns of T_k, right-looking among themselves (their
/// update of the trailing part is [`trailing_update`]), with dynamic
/// regularisation by expected sign; the pivots go to `ldl`, their reciprocals
/// also to `du`. Returns the regularised pivots, or `None` at a non-finite one.
fn factor_inputs(b: &Blk, tk: &mut [f64], ldl: &mut BlockLdl, du: &mut [f64]) -> Option<u32> {
    let (nt, nu) = (b.nt, b.nu);
    let mut ndyn = 0u32;
    for j in 0..nu {
        let (done, rest) = tk.split_at_mut((j + 1) * nt);
        let colj = &mut done[j * nt..];
        let kp = b.kidx[j];
        let mut p = colj[j];
        if ldl.signs[kp] > 0 {
            if p <= DYN_EPS {
                p = DYN_DELTA;
                ndyn += 1;
            }
        } else if p >= -DYN_EPS {
            p = -DYN_DELTA;
            ndyn += 1;
        }
        if !p.is_finite() {
            return None;
        }
        colj[j] = p;
        ldl.d[kp] = p;
        let inv = 1.0 / p;
        ldl.dinv[kp] = inv;
        du[j] = inv;
        for c in j + 1..nu {
            let wc = colj[c];
            if wc == 0.0 {
                continue;
            }
            let f = wc * inv;
            let dst = &mut rest[(c - j - 1) * nt + c..(c - j) * nt];
            for (x, &w) in dst.iter_mut().zip(&colj[c..nt]) {
                *x -= w * f;
            }
        }
    }
    Some(ndyn)
}

/// The rank-nu update of the trailing part (X_k, globals) of T_k by its U
/// columns: T[r, c] −= Σ_j W[r, j] W[c, j] / d_j with W the unscaled columns
/// (copied to `wsc`, then scaled to L in place), as one dense product W Lᵀ on
/// the whole square (the upper triangle is never read).
fn trailing_update(b: &Blk, tk: &mut [f64], du: &[f64], wsc: &mut [f64]) {
    let (nt, nu) = (b.nt, b.nu);
    let ntr = nt - nu;
    let wsc = &mut wsc[..ntr * nu];
    for j in 0..nu {
        wsc[j * ntr..(j + 1) * ntr].copy_from_slice(&tk[j * nt + nu..(j + 1) * nt]);
        let inv = du[j];
        for v in &mut tk[j * nt + j + 1..(j + 1) * nt] {
            *v *= inv;
        }
    }
    if nu > 0 && ntr > 0 {
        let (left, right) = tk.split_at_mut(nu * nt);
        let lm = MatRef::from_column_major_slice_with_stride(&left[nu..], ntr, nu, nt);
        let wm = MatRef::from_column_major_slice(&*wsc, ntr, nu);
        let dst = MatMut::from_column_major_slice_with_stride_mut(&mut right[nu..], ntr, ntr, nt);
        small_matmul(dst, Accum::Add, wm, lm.transpose(), -1.0);
    }
}
