//! Riccati elimination of the stage blocks (the default factorisation when the
//! structure allows it).
//!
//! The dynamics multipliers λ_k couple to x_{k+1} through a diagonal E and to
//! (x_k, u_k) through a sparse F, so the pair (x_{k+1}, λ_k) is eliminated at
//! once, backward in time, with its explicit inverse: that adds the Riccati
//! term [A B]ᵀ P [A B] to stage k from the nonzeros of F only, and only the
//! inputs are then factorised densely; their Schur complement on x_k is the
//! next P. The L1-priced state-bound slacks are eliminated in closed form, in
//! a form without cancellation, and block 0's initial-state pairs take their
//! explicit inverse too. A P_k that fails the cancellation test, a non-finite
//! pivot or a non-finite solve hands the iteration (and the rest of its QP) to
//! the generic block LDLᵀ. `docs/structured-qp.md` ("Riccati elimination")
//! gives the algebra and the safeguards.
//!
//! `detect` finds the pattern, `factor` and `solve` run the recursion,
//! `kernels` holds its short dense products.

use super::block_ldl::BlockLdl;

mod detect;
mod factor;
mod kernels;
mod solve;

#[cfg(test)]
mod tests;

/// Largest diagonal loss (ten digits) the Riccati path accepts; beyond it, the generic order.
const RIC_CANCEL: f64 = 1e10;

/// Width from which a stage's work matrix is cleared on its lower triangle only.
const TRI_FILL_MIN: usize = 16;

/// An inequality row of a closed-form slack v: β v (+ α x_j) ≤ b.
#[derive(Debug, Clone, Copy)]
pub(super) struct SlackRow {
    /// Inequality row (index into the barrier weights).
    pub row: u32,
    /// Nonzero of A holding β.
    pub beta: u32,
    /// Nonzero of A holding α (`u32::MAX`: the row holds v alone).
    pub alpha: u32,
    /// Position of the state x_j in the block.
    pub xpos: u32,
}

/// A slack eliminated in closed form: its rows touch only itself and one state
/// of its own stage each (the L1-priced state-bound slack σ_k).
#[derive(Debug, Clone)]
pub(super) struct StableSlack {
    /// Stage block and position in it.
    pub block: usize,
    pub pos: usize,
    /// Its inequality rows.
    pub rows: Vec<SlackRow>,
}

/// A closed-form slack inside a [`Blk`]: rows sorted by state, with the state's
/// index in T_k.
#[derive(Debug, Clone)]
struct Sl {
    /// KKT index of v and the location of its diagonal (P_vv + δ) in the storage.
    kp: usize,
    vloc: usize,
    /// (row, β nonzero, α nonzero or `u32::MAX`, T index of the state or `u32::MAX`).
    rows: Vec<(u32, u32, u32, u32)>,
    /// Offset of its per-row g_i = W_i α_i β_i in [`Plan::sg`], and its index in [`Plan::sinv`].
    goff: usize,
    sidx: usize,
}

/// One stage block of the elimination.
#[derive(Debug, Clone)]
struct Blk {
    /// Columns eliminated densely (U_k), then X_k, then the active globals.
    nu: usize,
    nr: usize,
    nt: usize,
    /// Offset of the nt × nt column-major work matrix T_k in [`Plan::t`].
    toff: usize,
    /// KKT index of each T_k row: U_k and X_k positions, then the active globals.
    kidx: Vec<usize>,
    /// KKT index of the multiplier λ_i paired with x_{k+1,i} (row i of E_k).
    lam: Vec<usize>,
    /// Location in the KKT storage of each pair's E entry.
    eloc: Vec<usize>,
    /// Nonzeros of F = KKT\[λ_i, R_j\]: (i, j, location).
    fent: Vec<(u32, u32, u32)>,
    /// Offset of this block's dense F' (column-major nx × nr) in [`Plan::fd`].
    fdoff: usize,
    /// Offset of the pairs' 1 / e in [`Plan::ei`].
    eioff: usize,
    /// Offset of the pair's [P | Cᵀ] (column-major nx × (nx + na): P full, then
    /// the rows of C) in [`Plan::pf`].
    pfoff: usize,
    /// Gather of T_k from the KKT storage: (T index, location).
    gath: Vec<(u32, u32)>,
    /// The block's closed-form slacks.
    sl: Vec<Sl>,
    /// Block 0 only: the pairs (x_i, ν_i) of the initial-state rows x(0) = x̂,
    /// eliminated with their explicit inverse (`docs/structured-qp.md`, "Block 0"). Their
    /// states are T rows nu..nu + n0, their multipliers nu + n0..nu + 2·n0
    /// (nr = nu + 2·n0); `e0loc` holds each pair's entry e_i = KKT\[ν_i, x_i\].
    n0: usize,
    e0loc: Vec<usize>,
}

/// The Riccati factorisation plan and its numeric storage.
#[derive(Debug, Clone)]
pub(super) struct Plan {
    blocks: Vec<Blk>,
    /// Dynamic regularisations of each block's pivots in its last factorisation.
    bdyn: Vec<u32>,
    t: Vec<f64>,
    /// F' of every block as a dense column-major nx × nr matrix (zeros off its
    /// pattern), for the dense products of the pair elimination.
    fd: Vec<f64>,
    /// F'ᵀ of every block, dense column-major nr × nx (same offsets as `fd`):
    /// faer's small kernels read their left factor column-major without a copy.
    fdt: Vec<f64>,
    /// Each pair's [P | Cᵀ]: P the Schur complement on x_{k+1} (full), C its
    /// coupling to the globals, copied out of T_{k+1} for contiguous access.
    pf: Vec<f64>,
    /// 1 / e of every pair (offset `pfoff`-like: `eoff` of the block).
    ei: Vec<f64>,
    /// 1 / e_i of block 0's initial-state pairs.
    e0inv: Vec<f64>,
    /// Scratch: Z = [F'ᵀ P; −C] (column-major nt × nx), two vectors of nx + na
    /// (a pair's states, then the globals), one nt vector.
    q: Vec<f64>,
    wa: Vec<f64>,
    wb: Vec<f64>,
    fl: Vec<f64>,
    dx: Vec<f64>,
    /// 1 / d of the block's U pivots (contiguous, for the trailing update).
    du: Vec<f64>,
    /// The block's unscaled U columns on the trailing rows (column-major).
    wsc: Vec<f64>,
    /// Per closed-form slack: 1 / S (its pivot); per slack row: g_i = W_i α_i β_i.
    sinv: Vec<f64>,
    sg: Vec<f64>,
    /// Scratch of the closed-form slacks: suffix sums, (T index, g_j) per group.
    dx2: Vec<f64>,
    sgrp: Vec<(usize, f64)>,
}

/// The stored pair (x_{k+1}, λ_k) of block k, as the solve reads it.
struct PairView<'a> {
    /// Number of pairs, inputs of block k+1.
    nx: usize,
    nu1: usize,
    /// 1 / e of the pairs.
    ei: &'a [f64],
    /// Offsets of [P | Cᵀ] in [`Plan::pf`] and of F', F'ᵀ in [`Plan::fd`], [`Plan::fdt`].
    pcoff: usize,
    fdoff: usize,
}

impl<'a> PairView<'a> {
    #[inline]
    fn new(blocks: &[Blk], k: usize, ei: &'a [f64]) -> PairView<'a> {
        let (b, b1) = (&blocks[k], &blocks[k + 1]);
        let nx = b.lam.len();
        PairView {
            nx,
            nu1: b1.nu,
            ei: &ei[b.eioff..b.eioff + nx],
            pcoff: b.pfoff,
            fdoff: b.fdoff,
        }
    }
}

impl Plan {
    /// Every location of the KKT storage that `Plan::factor` reads (the
    /// assembly for this path copies only these, the global block and the
    /// leaves' entries; E and F come from [`Plan::refresh_dynamics`]).
    pub(super) fn locations(&self) -> Vec<usize> {
        let mut v = Vec::new();
        for b in &self.blocks {
            v.extend(b.gath.iter().map(|&(_, l)| l as usize));
            v.extend(b.sl.iter().map(|s| s.vloc));
        }
        v
    }

    /// The number of block 0's initial-state pairs (x_i, ν_i) taken with their
    /// explicit inverse (0: block 0 is factorised densely, multipliers included).
    #[cfg(test)]
    pub(super) fn initial_pairs(&self) -> usize {
        self.blocks[0].n0
    }

    /// The locations of the KKT storage that `Plan::factor` reads for stage
    /// block k.
    pub(super) fn block_locations(&self, k: usize) -> impl Iterator<Item = usize> + '_ {
        let b = &self.blocks[k];
        b.gath
            .iter()
            .map(|&(_, l)| l as usize)
            .chain(b.sl.iter().map(|s| s.vloc))
    }

    /// 1 / e and F' = E⁻¹F of every pair from the constant KKT matrix `base`:
    /// they are scaled A_E entries, which change only with the equilibration, so
    /// they are computed when it changes, not in every factorisation.
    pub(super) fn refresh_dynamics(&mut self, base: &[f64]) {
        for (e, &l) in self.e0inv.iter_mut().zip(&self.blocks[0].e0loc) {
            *e = 1.0 / base[l];
        }
        for b in &self.blocks {
            let ei = &mut self.ei[b.eioff..b.eioff + b.lam.len()];
            for (e, &l) in ei.iter_mut().zip(&b.eloc) {
                *e = 1.0 / base[l];
            }
            let nx = b.lam.len();
            let fd = &mut self.fd[b.fdoff..b.fdoff + nx * b.nr];
            let fdt = &mut self.fdt[b.fdoff..b.fdoff + nx * b.nr];
            for &(i, j, l) in &b.fent {
                let f = base[l as usize] * ei[i as usize];
                fd[j as usize * nx + i as usize] = f;
                fdt[i as usize * b.nr + j as usize] = f;
            }
        }
    }
}

/// Adds block b's globals' part (the trailing na × na of its finished work
/// matrix `tk`) to the global block of `ldl`.
fn add_globals(ldl: &mut BlockLdl, b: &Blk, tk: &[f64]) {
    let nb = ldl.nb;
    let (ng, gd, na) = (ldl.bsize(nb), ldl.doff[nb], ldl.gact.len());
    let (nt, nr) = (b.nt, b.nr);
    for c in 0..na {
        let pc = ldl.gact[c];
        for a in c..na {
            let pa = ldl.gact[a];
            ldl.m[gd + pc * ng + pa] += tk[(nr + c) * nt + nr + a];
        }
    }
}
