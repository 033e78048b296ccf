//! The block-tridiagonal-arrow LDLᵀ of the reduced KKT matrix: the leaves'
//! scalar pivots, the generic block factorisation and its solve, and the entry
//! to the Riccati path.

use super::dense::{DYN_DELTA, DYN_EPS, all_finite, bwd, dot3, factor_dense, fwd, fwd_from};
use super::riccati;

/// Block-tridiagonal-arrow LDLᵀ with dense stage blocks.
#[derive(Debug, Clone)]
pub(super) struct BlockLdl {
    /// Number of stage blocks.
    pub(super) nb: usize,
    /// Offsets of each block in the KKT vector (nb + 2 entries: stage blocks, global, end).
    pub(super) boff: Vec<usize>,
    /// Offset of each diagonal block (nb + 1, global last) in `m`.
    pub(super) doff: Vec<usize>,
    /// Offsets of E_k (k < nb − 1) in `m`.
    pub(super) eoff: Vec<usize>,
    /// Active rows (positions in block k+1) of E_k, flattened with `erp`.
    pub(super) erow: Vec<usize>,
    pub(super) erp: Vec<usize>,
    /// Active global positions (rows of every G_k).
    pub(super) gact: Vec<usize>,
    /// Offsets of G_k in `m`.
    pub(super) goff: Vec<usize>,
    /// Expected pivot sign of each KKT position (+1 primal, −1 multiplier).
    pub(super) signs: Vec<i8>,
    /// All dense storage (column-major diagonal blocks, row-major E and G rows).
    pub(super) m: Vec<f64>,
    /// Pivots.
    pub(super) d: Vec<f64>,
    /// Reciprocal pivots.
    pub(super) dinv: Vec<f64>,
    /// Scratch for the global updates.
    pub(super) tmp: Vec<f64>,
    /// First nonzero column of each E row (same indexing as `erow`).
    pub(super) est: Vec<usize>,
    /// First nonzero column of each G row (k · |gact| + a).
    pub(super) gst: Vec<usize>,
    /// Number of dynamic regularisations in the last factorisation.
    pub(super) n_dyn: usize,
    /// Core (block) positions come first; leaves are positions ncore.. of the KKT vector.
    pub(super) ncore: usize,
    /// Offset of the leaf pivots and of the leaf–core entries in `m`.
    pub(super) ld_off: usize,
    pub(super) lo_off: usize,
    /// Neighbours (core positions) of each leaf, CSR.
    pub(super) lptr: Vec<usize>,
    pub(super) lnbr: Vec<usize>,
    /// Schur updates (core destination, slot a, slot b) of each leaf, CSR.
    pub(super) lsp: Vec<usize>,
    pub(super) lsch: Vec<(u32, u32, u32)>,
    /// Leaves are ordered by stage block: those of blocks ..k are ..`lend[k]`
    /// (nb + 1 entries).
    pub(super) lend: Vec<usize>,
    /// The leaves without neighbours (a pivot only, owned by no stage block:
    /// eliminated in every factorisation, partial or not), ascending.
    pub(super) lfree: Vec<usize>,
    /// Owner of each leaf: its stage block, or nb for a free one.
    pub(super) lown: Vec<u32>,
    /// Whether each leaf's L entries were all zero at its last elimination.
    pub(super) lzero: Vec<bool>,
    /// Dynamically regularised leaf pivots of each owner at its last
    /// elimination (nb + 1 entries).
    pub(super) ldyn: Vec<u32>,
    /// The Riccati elimination of the stage blocks, when it applies.
    pub(super) ric: Option<riccati::Plan>,
    /// Whether the last factorisation is the Riccati one.
    pub(super) ric_active: bool,
}

impl BlockLdl {
    pub(super) fn bsize(&self, k: usize) -> usize {
        self.boff[k + 1] - self.boff[k]
    }

    /// The owner of storage location `l`, for the partial assembly: stage block
    /// k owns its diagonal block, G_k, E_{k−1} (the rows of block k) and its
    /// leaves' entries; the global block, the free leaves (and anything beyond
    /// the storage) belong to nb, which every assembly includes. The entries of
    /// an inequality row all lie in blocks up to the last one it touches.
    pub(super) fn owner(&self, l: usize) -> usize {
        let nb = self.nb;
        let ng = self.bsize(nb);
        let e_start = self.doff[nb] + ng * ng;
        let g_start = self.goff.first().copied().unwrap_or(self.ld_off);
        if l < e_start {
            self.doff.partition_point(|&o| o <= l) - 1
        } else if l < g_start {
            self.eoff.partition_point(|&o| o <= l)
        } else if l < self.ld_off {
            self.goff.partition_point(|&o| o <= l) - 1
        } else if l < self.lo_off {
            self.lown[l - self.ld_off] as usize
        } else if l < self.m.len() {
            self.lown[self.lptr.partition_point(|&t| t <= l - self.lo_off) - 1] as usize
        } else {
            nb
        }
    }

    /// Scalar pivots of the leaves, and their Schur complements on the blocks
    /// (the first step of both factorisations; resets the regularisation count).
    pub(super) fn eliminate_leaves(&mut self) {
        self.eliminate_leaves_from(self.nb);
    }

    /// [`BlockLdl::eliminate_leaves`] of the leaves of stage blocks `..redo` and
    /// of the free ones only; the others keep their last elimination (pivots, L
    /// entries and Schur updates in `m`, regularisation counts in `ldyn`), which
    /// the caller vouches for, as for [`riccati::Plan::factor`]. The leaves are
    /// eliminated in the order of a full elimination, so the entries they share
    /// come out the same to the bit.
    pub(super) fn eliminate_leaves_from(&mut self, redo: usize) {
        let nb = self.nb;
        let redo = redo.min(nb);
        let end = self.lend[redo];
        self.ldyn[..redo].fill(0);
        self.ldyn[nb] = 0;
        for l in 0..end {
            self.eliminate_leaf(l);
        }
        let free = std::mem::take(&mut self.lfree);
        for &l in &free[free.partition_point(|&l| l < end)..] {
            self.eliminate_leaf(l);
        }
        self.lfree = free;
        self.n_dyn = self.ldyn.iter().map(|&c| c as usize).sum();
    }

    /// One leaf's pivot (regularised dynamically, counted in `ldyn` of its
    /// owner), its L entries and its Schur updates on the core.
    #[inline(always)]
    pub(super) fn eliminate_leaf(&mut self, l: usize) {
        let mut p = self.m[self.ld_off + l];
        if p <= DYN_EPS {
            p = DYN_DELTA;
            self.ldyn[self.lown[l] as usize] += 1;
        }
        let pos = self.ncore + l;
        self.d[pos] = p;
        self.dinv[pos] = 1.0 / p;
        let inv = 1.0 / p;
        let (lo, hi) = (self.lo_off + self.lptr[l], self.lo_off + self.lptr[l + 1]);
        let mut coupled = false;
        for v in &mut self.m[lo..hi] {
            *v *= inv;
            coupled |= *v != 0.0;
        }
        // a leaf whose L entries are all zero (a vacant avoidance slot: its rows'
        // other coefficients are 0) changes nothing on the core: its Schur
        // updates, and its terms in the solve, are all p·0·0 or 0·r
        self.lzero[l] = !coupled;
        if !coupled {
            return;
        }
        for &(dst, ta, tb) in &self.lsch[self.lsp[l]..self.lsp[l + 1]] {
            let la = self.m[self.lo_off + ta as usize];
            let lb = self.m[self.lo_off + tb as usize];
            self.m[dst as usize] -= p * la * lb;
        }
    }

    /// The Riccati factorisation of the storage as assembled for it (only the
    /// entries it reads, without the closed-form slacks' rows); `w`, `a`: the
    /// barrier weights and the scaled A. Returns `false` (and leaves the storage
    /// unusable) when the recursion fails its tests: the caller re-assembles and
    /// takes [`BlockLdl::factor_generic`].
    ///
    /// `redo`: the number of leading stage blocks to factorise anew (see
    /// [`riccati::Plan::factor`]); the others keep the last factorisation, which
    /// must have been this path's. `asm` (≥ `redo`): the stage blocks assembled
    /// anew, whose leaves are eliminated anew ([`BlockLdl::eliminate_leaves_from`]).
    pub(super) fn factor_riccati(&mut self, w: &[f64], a: &[f64], redo: usize, asm: usize) -> bool {
        self.ric_active = false;
        let Some(mut plan) = self.ric.take() else {
            return false;
        };
        self.eliminate_leaves_from(asm);
        let ok = plan.factor(self, w, a, redo);
        self.ric = Some(plan);
        if !ok {
            return false;
        }
        self.factor_global();
        let (g0, gd, ng) = (self.boff[self.nb], self.doff[self.nb], self.bsize(self.nb));
        self.ric_active =
            all_finite(&self.dinv[g0..g0 + ng]) && all_finite(&self.m[gd..gd + ng * ng]);
        self.ric_active
    }

    /// The generic factorisation of the fully assembled matrix in `m` (overwritten).
    pub(super) fn factor_generic(&mut self) {
        self.ric_active = false;
        self.eliminate_leaves();
        self.factor_blocks();
        self.factor_global();
    }

    /// LDLᵀ of the global block (its Schur complement accumulated).
    pub(super) fn factor_global(&mut self) {
        let nb = self.nb;
        let ng = self.bsize(nb);
        let gd = self.doff[nb];
        let g0 = self.boff[nb];
        factor_dense(
            &mut self.m[gd..gd + ng * ng],
            ng,
            &mut self.d[g0..g0 + ng],
            &self.signs[g0..g0 + ng],
            &mut self.n_dyn,
        );
        for j in g0..g0 + ng {
            self.dinv[j] = 1.0 / self.d[j];
        }
    }

    /// The generic block LDLᵀ of the stage blocks (the global block's Schur
    /// complement accumulated, not factorised).
    pub(super) fn factor_blocks(&mut self) {
        let nb = self.nb;
        let ng = self.bsize(nb);
        let na = self.gact.len();
        let gd = self.doff[nb];
        for k in 0..nb {
            let n = self.bsize(k);
            let b0 = self.boff[k];
            if k > 0 {
                // Schur update from block k−1 into M_k and G_k.
                let np = self.bsize(k - 1);
                let pb = self.boff[k - 1];
                let (e0, e1) = (self.erp[k - 1], self.erp[k]);
                let eo = self.eoff[k - 1];
                let dk = self.doff[k];
                let go = self.goff[k];
                let gp = self.goff[k - 1];
                for (ii, &pi) in self.erow[e0..e1].iter().enumerate() {
                    let ri = eo + ii * np;
                    let si = self.est[e0 + ii];
                    for (ll, &pl) in self.erow[e0..e1].iter().enumerate() {
                        if pl > pi {
                            continue;
                        }
                        let rl = eo + ll * np;
                        let j0 = si.max(self.est[e0 + ll]);
                        let s: f64 = dot3(
                            &self.m[ri + j0..ri + np],
                            &self.m[rl + j0..rl + np],
                            &self.dinv[pb + j0..pb + np],
                        );
                        self.m[dk + pl * n + pi] -= s;
                    }
                    for a in 0..na {
                        let rg = gp + a * np;
                        let j0 = si.max(self.gst[(k - 1) * na + a]);
                        let s: f64 = dot3(
                            &self.m[ri + j0..ri + np],
                            &self.m[rg + j0..rg + np],
                            &self.dinv[pb + j0..pb + np],
                        );
                        self.m[go + a * n + pi] -= s;
                    }
                }
            }
            let dk = self.doff[k];
            factor_dense(
                &mut self.m[dk..dk + n * n],
                n,
                &mut self.d[b0..b0 + n],
                &self.signs[b0..b0 + n],
                &mut self.n_dyn,
            );
            for j in b0..b0 + n {
                self.dinv[j] = 1.0 / self.d[j];
            }
            // Ê_k = E_k L_k⁻ᵀ (rows solved in place).
            if k + 1 < nb {
                let eo = self.eoff[k];
                let e0 = self.erp[k];
                for ii in 0..self.erp[k + 1] - e0 {
                    let (lo, hi) = self.m.split_at_mut(eo);
                    let row = &mut hi[ii * n..(ii + 1) * n];
                    let st = row.iter().position(|v| *v != 0.0).unwrap_or(n);
                    self.est[e0 + ii] = st;
                    fwd_from(&lo[dk..dk + n * n], n, row, st);
                }
            }
            // Ĝ_k = G_k L_k⁻ᵀ and M_G −= Ĝ_k D_k⁻¹ Ĝ_kᵀ.
            let go = self.goff[k];
            for a in 0..na {
                let (lo, hi) = self.m.split_at_mut(go);
                let row = &mut hi[a * n..(a + 1) * n];
                let st = row.iter().position(|v| *v != 0.0).unwrap_or(n);
                self.gst[k * na + a] = st;
                fwd_from(&lo[dk..dk + n * n], n, row, st);
            }
            for a in 0..na {
                let pa = self.gact[a];
                for c in 0..=a {
                    let pc = self.gact[c];
                    let j0 = self.gst[k * na + a].max(self.gst[k * na + c]);
                    let s: f64 = dot3(
                        &self.m[go + a * n + j0..go + (a + 1) * n],
                        &self.m[go + c * n + j0..go + (c + 1) * n],
                        &self.dinv[b0 + j0..b0 + n],
                    );
                    let (r, cc) = if pa >= pc { (pa, pc) } else { (pc, pa) };
                    self.m[gd + cc * ng + r] -= s;
                }
            }
        }
    }

    /// Solves in place (r in KKT order).
    pub(super) fn solve(&mut self, r: &mut [f64]) {
        let ncore = self.ncore;
        for l in 0..self.lptr.len() - 1 {
            let rl = r[ncore + l];
            if rl == 0.0 || self.lzero[l] {
                continue;
            }
            for t in self.lptr[l]..self.lptr[l + 1] {
                r[self.lnbr[t]] -= self.m[self.lo_off + t] * rl;
            }
        }
        match self.ric.take() {
            Some(mut plan) if self.ric_active => {
                plan.solve(self, r);
                self.ric = Some(plan);
            }
            other => {
                self.ric = other;
                self.solve_core(r);
            }
        }
        for l in 0..self.lptr.len() - 1 {
            let pos = ncore + l;
            let mut v = r[pos] * self.dinv[pos];
            if !self.lzero[l] {
                for t in self.lptr[l]..self.lptr[l + 1] {
                    v -= self.m[self.lo_off + t] * r[self.lnbr[t]];
                }
            }
            r[pos] = v;
        }
    }

    /// Solves the block part in place (positions ..ncore of r).
    pub(super) fn solve_core(&mut self, r: &mut [f64]) {
        let nb = self.nb;
        let ng = self.bsize(nb);
        let na = self.gact.len();
        let g0 = self.boff[nb];
        // forward
        for k in 0..nb {
            let n = self.bsize(k);
            let b0 = self.boff[k];
            if k > 0 {
                let np = self.bsize(k - 1);
                let pb = self.boff[k - 1];
                let eo = self.eoff[k - 1];
                let e0 = self.erp[k - 1];
                for (ii, &pi) in self.erow[e0..self.erp[k]].iter().enumerate() {
                    let j0 = self.est[e0 + ii];
                    let s: f64 = dot3(
                        &self.m[eo + ii * np + j0..eo + (ii + 1) * np],
                        &r[pb + j0..pb + np],
                        &self.dinv[pb + j0..pb + np],
                    );
                    r[b0 + pi] -= s;
                }
            }
            let dk = self.doff[k];
            fwd(&self.m[dk..dk + n * n], n, &mut r[b0..b0 + n]);
            let go = self.goff[k];
            for a in 0..na {
                let j0 = self.gst[k * na + a];
                let s: f64 = dot3(
                    &self.m[go + a * n + j0..go + (a + 1) * n],
                    &r[b0 + j0..b0 + n],
                    &self.dinv[b0 + j0..b0 + n],
                );
                r[g0 + self.gact[a]] -= s;
            }
        }
        let gd = self.doff[nb];
        fwd(&self.m[gd..gd + ng * ng], ng, &mut r[g0..g0 + ng]);
        for (v, d) in r[..self.ncore].iter_mut().zip(&self.dinv) {
            *v *= d;
        }
        bwd(&self.m[gd..gd + ng * ng], ng, &mut r[g0..g0 + ng]);
        for a in 0..na {
            self.tmp[a] = r[g0 + self.gact[a]];
        }
        for k in (0..nb).rev() {
            let n = self.bsize(k);
            let b0 = self.boff[k];
            let go = self.goff[k];
            for a in 0..na {
                let xa = self.tmp[a];
                if xa == 0.0 {
                    continue;
                }
                let j0 = self.gst[k * na + a];
                let row = &self.m[go + a * n + j0..go + (a + 1) * n];
                for ((x, g), di) in r[b0 + j0..b0 + n]
                    .iter_mut()
                    .zip(row)
                    .zip(&self.dinv[b0 + j0..b0 + n])
                {
                    *x -= g * di * xa;
                }
            }
            if k + 1 < nb {
                let nn = self.boff[k + 1];
                let eo = self.eoff[k];
                let e0 = self.erp[k];
                for (ii, &pi) in self.erow[e0..self.erp[k + 1]].iter().enumerate() {
                    let xa = r[nn + pi];
                    if xa == 0.0 {
                        continue;
                    }
                    let j0 = self.est[e0 + ii];
                    let row = &self.m[eo + ii * n + j0..eo + (ii + 1) * n];
                    for ((x, g), di) in r[b0 + j0..b0 + n]
                        .iter_mut()
                        .zip(row)
                        .zip(&self.dinv[b0 + j0..b0 + n])
                    {
                        *x -= g * di * xa;
                    }
                }
            }
            let dk = self.doff[k];
            bwd(&self.m[dk..dk + n * n], n, &mut r[b0..b0 + n]);
        }
    }
}
