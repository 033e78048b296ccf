//! The Riccati solve: elimination backward over the stage blocks, the global
//! block, and back-substitution forward.

use super::kernels::sub_matvec;
use super::{PairView, Plan};
use crate::qp::structured::block_ldl::BlockLdl;
use crate::qp::structured::dense::{bwd, dot2, fwd};

impl Plan {
    /// Solves the core part of r in place (leaves handled by the caller); the
    /// global block must already be factorised in `ldl`.
    pub(in crate::qp::structured) fn solve(&mut self, ldl: &BlockLdl, r: &mut [f64]) {
        self.eliminate(ldl, r);
        solve_globals(ldl, r);
        self.substitute(ldl, r);
    }

    /// Elimination, stages N … 0: each block's right-hand side after the
    /// pair's and the inputs' elimination, the globals' part accumulated.
    fn eliminate(&mut self, ldl: &BlockLdl, r: &mut [f64]) {
        let nb = ldl.nb;
        // elimination: stages N … 0, on the block's entries gathered into `fl` (T
        // order: U, X, globals; the globals are the same rows in every block)
        for k in (0..nb).rev() {
            let b = &self.blocks[k];
            let (nt, nu, nr) = (b.nt, b.nu, b.nr);
            let fl = &mut self.fl[..nt];
            for (f, &ki) in fl.iter_mut().zip(&b.kidx) {
                *f = r[ki];
            }
            if k + 1 < nb {
                let b1 = &self.blocks[k + 1];
                let pv = PairView::new(&self.blocks, k, &self.ei);
                let (nx, nu1, ei) = (pv.nx, pv.nu1, pv.ei);
                let na = nt - nr;
                // w_a = E⁻¹ f_λ; [w_b; w_g] = [f_x; 0] − [P; C] w_a; f_R −= F'ᵀ w_b, f_G += w_g
                for i in 0..nx {
                    self.wa[i] = r[b.lam[i]] * ei[i];
                }
                let wa = &self.wa[..nx];
                let u = &mut self.wb[..nx + na];
                for (w, &ki) in u.iter_mut().zip(&b1.kidx[nu1..nu1 + nx]) {
                    *w = r[ki];
                }
                let (ub, ug) = u.split_at_mut(nx);
                sub_matvec(ub, &self.pf[pv.pcoff..], wa);
                for (a, g) in ug.iter_mut().enumerate() {
                    *g = -dot2(&self.pf[pv.pcoff + (nx + a) * nx..][..nx], wa);
                }
                let (fr, fg) = fl.split_at_mut(nr);
                sub_matvec(fr, &self.fdt[pv.fdoff..], &u[..nx]);
                for (g, &w) in fg.iter_mut().zip(&u[nx..]) {
                    *g += w;
                }
            }
            for sl in &b.sl {
                let fv_s = r[sl.kp] * self.sinv[sl.sidx];
                if fv_s != 0.0 {
                    for (t, &(_, _, _, xt)) in sl.rows.iter().enumerate() {
                        if xt != u32::MAX {
                            fl[xt as usize] -= self.sg[sl.goff + t] * fv_s;
                        }
                    }
                }
            }
            let tk = &self.t[b.toff..b.toff + nt * nt];
            for j in 0..nu {
                let v = fl[j];
                if v != 0.0 {
                    for (x, &l) in fl[j + 1..]
                        .iter_mut()
                        .zip(&tk[j * nt + j + 1..(j + 1) * nt])
                    {
                        *x -= l * v;
                    }
                }
            }
            // block 0's pairs (x_i, ν_i): f_G −= C E⁻¹ f_ν (C = T[G, x]); their
            // inverse has no (x, x) part, so nothing else changes
            let n0 = b.n0;
            for i in 0..n0 {
                let xi = fl[nu + n0 + i] * self.e0inv[i];
                if xi != 0.0 {
                    let col = &tk[(nu + i) * nt + nr..(nu + i + 1) * nt];
                    for (g, &c) in fl[nr..].iter_mut().zip(col) {
                        *g -= c * xi;
                    }
                }
            }
            for (f, &ki) in fl.iter().zip(&b.kidx) {
                r[ki] = *f;
            }
        }
    }

    /// Back-substitution, stages 0 … N (X_k and the globals are solved when
    /// block k is reached).
    fn substitute(&mut self, ldl: &BlockLdl, r: &mut [f64]) {
        let nb = ldl.nb;
        // back-substitution: stages 0 … N (X_k and the globals are solved when block k
        // is reached, so `fl` holds every value the block reads)
        for k in 0..nb {
            let b = &self.blocks[k];
            let (nt, nu, nr) = (b.nt, b.nu, b.nr);
            let tk = &self.t[b.toff..b.toff + nt * nt];
            let fl = &mut self.fl[..nt];
            for (f, &ki) in fl.iter_mut().zip(&b.kidx) {
                *f = r[ki];
            }
            // block 0's pairs: x = E⁻¹ f_ν, then ν = E⁻¹ (f_x − Cᵀ g − P̃ x), with P̃
            // = T[x, x] after the other columns' Schur update
            let n0 = b.n0;
            if n0 > 0 {
                let x = &mut self.wa[..n0];
                for (i, xi) in x.iter_mut().enumerate() {
                    *xi = fl[nu + n0 + i] * self.e0inv[i];
                }
                for i in 0..n0 {
                    let c = nu + i;
                    let mut v = fl[c] - dot2(&tk[c * nt + nr..(c + 1) * nt], &fl[nr..]);
                    for (j, &xj) in x.iter().enumerate() {
                        let cj = nu + j;
                        v -= xj
                            * if cj >= c {
                                tk[c * nt + cj]
                            } else {
                                tk[cj * nt + c]
                            };
                    }
                    fl[nu + n0 + i] = v * self.e0inv[i];
                }
                fl[nu..nu + n0].copy_from_slice(x);
            }
            for j in (0..nu).rev() {
                let mut v = fl[j] * ldl.dinv[b.kidx[j]];
                for (x, &l) in fl[j + 1..].iter().zip(&tk[j * nt + j + 1..(j + 1) * nt]) {
                    v -= l * x;
                }
                fl[j] = v;
            }
            for (f, &ki) in fl[..nu + 2 * n0].iter().zip(&b.kidx) {
                r[ki] = *f;
            }
            for sl in &b.sl {
                let mut v = r[sl.kp];
                for (t, &(_, _, _, xt)) in sl.rows.iter().enumerate() {
                    if xt != u32::MAX {
                        v -= self.sg[sl.goff + t] * fl[xt as usize];
                    }
                }
                r[sl.kp] = v * self.sinv[sl.sidx];
            }
            if k + 1 < nb {
                let b1 = &self.blocks[k + 1];
                let pv = PairView::new(&self.blocks, k, &self.ei);
                let (nx, nu1, ei) = (pv.nx, pv.nu1, pv.ei);
                let na = nt - nr;
                // v_x = E⁻¹ (f_λ − F v_R) = f_λ / e − F' v_R, then t = [v_x; v_G]
                let t = &mut self.wa[..nx + na];
                for i in 0..nx {
                    t[i] = r[b.lam[i]] * ei[i];
                }
                t[nx..].copy_from_slice(&fl[nr..]);
                sub_matvec(&mut t[..nx], &self.fd[pv.fdoff..], &fl[..nr]);
                // v_λ = E⁻¹ (f_x − [P | Cᵀ] t)
                let wbv = &mut self.wb[..nx];
                for (w, &ki) in wbv.iter_mut().zip(&b1.kidx[nu1..nu1 + nx]) {
                    *w = r[ki];
                }
                sub_matvec(wbv, &self.pf[pv.pcoff..], t);
                for (x, &e) in wbv.iter_mut().zip(ei) {
                    *x *= e;
                }
                for i in 0..nx {
                    r[b1.kidx[nu1 + i]] = self.wa[i];
                    r[b.lam[i]] = self.wb[i];
                }
            }
        }
    }
}

/// The global block's solve (its factorisation in `ldl`).
fn solve_globals(ldl: &BlockLdl, r: &mut [f64]) {
    let nb = ldl.nb;
    // globals
    let ng = ldl.bsize(nb);
    let g0 = ldl.boff[nb];
    let gd = ldl.doff[nb];
    fwd(&ldl.m[gd..gd + ng * ng], ng, &mut r[g0..g0 + ng]);
    for (v, d) in r[g0..g0 + ng].iter_mut().zip(&ldl.dinv[g0..g0 + ng]) {
        *v *= d;
    }
    bwd(&ldl.m[gd..gd + ng * ng], ng, &mut r[g0..g0 + ng]);
}
