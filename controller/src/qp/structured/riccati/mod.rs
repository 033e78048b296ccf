//! Riccati elimination of the stage blocks (the default factorisation when the
//! structure allows it).
//!
//! # What it exploits
//! The generic block LDLᵀ of the parent module factorises each stage block
//! `[x_k, u_k, σ_k, λ_k]` (29 wide for the UAV) densely, multipliers included.
//! But the dynamics multipliers λ_k enter the KKT matrix in a fixed pattern:
//! λ_k couples to x_{k+1} through a diagonal E (the identity, scaled) and to
//! (x_k, u_k) through a sparse F (−[A B], scaled). Eliminating the *pair*
//! (x_{k+1}, λ_k) at once, backward in time, with the explicit inverse
//!
//! ```text
//! [ P  E ]⁻¹   [ 0    E⁻¹        ]
//! [ E  0 ]   = [ E⁻¹  −E⁻¹ P E⁻¹ ]      (P: the Schur complement on x_{k+1})
//! ```
//!
//! leaves on (x_k, u_k) the update F'ᵀ P F' with F' = E⁻¹ F — the Riccati
//! term [A B]ᵀ P [A B] — computed from the nonzeros of F only, and no
//! factorisation of P at all. The rest of block k, R_k = (U_k, X_k) with U_k
//! the inputs and slacks and X_k = x_k, is then reduced by a dense LDLᵀ of its
//! U_k columns only, whose Schur complement on X_k is the next P. The globals
//! (θ and the rest of the arrow) ride along as extra trailing rows of every
//! block, and their accumulated Schur complement is factorised last, as in the
//! generic path.
//!
//! # Closed-form slacks
//! The L1-priced state-bound slack σ_k (rows x_j − σ ≤ x̄_j, x_j + σ ≥ x̲_j,
//! σ ≥ 0) would sit in U_k and be eliminated before the states it bounds. Near
//! the end of a solve, with a bound active and σ = 0, its Schur update on x_j is
//! W_i α² − (W_i α β)² / S, a difference of two numbers of the size of the
//! largest barrier weight (1e16 after scaling) that leaves nothing of the
//! states' own curvature; the recursion then carries that error backward
//! through every P. So such slacks ([`StableSlack`]: every row holds the slack
//! and at most one state of its stage) leave U_k, their rows are not assembled
//! for this path, and their elimination is added to the states in the form
//!
//! ```text
//! (j, j):  [ (S − Σ_{i∈j} w'_i) Σ_{i∈j} w'_i v_i² + Σ_{i<l∈j} w'_i w'_l (v_i − v_l)² ] / S,
//! (j, j'): −g_j g_j' / S,    w'_i = W_i β_i², v_i = α_i / β_i, g_j = Σ_{i∈j} W_i α_i β_i,
//! ```
//!
//! (S the slack's pivot), a sum of non-negative terms on the diagonal, where
//! S − Σ_{i∈j} w'_i is summed from the other rows, never subtracted.
//!
//! # Block 0
//! Block 0 also holds the multipliers ν of the initial-state rows x(0) = x̂,
//! each coupled to one state x_i by an entry e_i and to nothing else. Taken
//! densely with the block's other columns, x_0 and ν fill in: eliminating x_0
//! turns ν's diagonal into −E P̃⁻¹ E, an nx × nx dense negative block, and the
//! block's dense LDLᵀ ran over 21 columns for the ball-on-plate (29 for the
//! UAV) instead of 5. Each pair (x_i, ν_i) has the explicit inverse
//!
//! ```text
//! [ P̃  E ]⁻¹   [ 0    E⁻¹         ]
//! [ E  0 ]   = [ E⁻¹  −E⁻¹ P̃ E⁻¹ ]      (P̃: T_0[x, x] after the other columns)
//! ```
//!
//! whose zero (x, x) part means that the pairs add nothing to the globals'
//! Schur complement: block 0 factorises only its other columns (u_0 and its
//! slacks), with x_0 and ν as trailing rows, and the solve takes x = E⁻¹ f_ν
//! (eliminating it from the globals' right-hand side with T_0[G, x]), then,
//! once the globals are known, ν = E⁻¹ (f_x − T_0[G, x]ᵀ g − P̃ x). A block 0
//! whose multipliers do not all fit that pattern keeps the dense order. Counts
//! unchanged on the replays (N = 150: 7.66 → 7.65 factorisations per step over
//! the first 1500 steps); ball-on-plate t1 74.41 → 70.85 M instructions
//! (−4.8 %), its median step 456 k → 430 k, UAV obstacle window 799.7 → 794.1 M.
//!
//! # Safeguards
//! A P_k whose diagonal is not positive and finite, or that lost more than
//! [`RIC_CANCEL`] of its size to the inputs' Schur update, and a non-finite
//! pivot make [`Plan::factor`] return `false`; the caller then assembles the
//! deferred rows and takes the generic factorisation, for that iteration and
//! the rest of its QP (the weights only grow from there). A solve whose result
//! is not finite does the same. A non-finite entry off the diagonals is not
//! searched for in every block (that scan cost 1.2 % of the UAV iteration): it
//! reaches a later pivot, a later P_k's diagonal, the global block (checked after
//! the recursion) or the solution (checked after every solve). The one exception
//! is an entry that only ever multiplies an exact zero, and that changes nothing.
//!
//! # Dense products
//! The kernels on these blocks are short (4 to 20 entries), so their cost is
//! loads, stores and loop control more than multiply–adds. The factorisation
//! therefore forms its three block products densely with faer's small-matrix
//! kernels (SIMD chosen at run time, no workspace: [`small_matmul`]):
//!
//! ```text
//! Z = [F'ᵀ P; −C]             (nt × nx)
//! T_k[:, R] = Z F' + H_k       (the pair's update, on R and the globals' rows)
//! T_k[X, X] −= W Lᵀ            (the inputs' Schur update, W = L D)
//! ```
//!
//! F' = E⁻¹[A B] is about 30 % dense for the UAV, so the dense products do 3×
//! the multiply–adds of the sparse ones they replaced, in a quarter of the
//! instructions: the obstacle window of the replayed UAV flight went from
//! 1362 to 1205 M instructions (−11.5 %) and its p99 step from 1.61–1.63 to
//! 1.47 ms. The solve's products are vectors, for which faer's kernels cost
//! more than they save (whole-flight p99 1.47 → 1.69 ms): there [`sub_matvec`]
//! runs over the columns of the same dense F', F'ᵀ and [P | Cᵀ], four per pass
//! (1205 → 1194 M, p99 1.47–1.51 → 1.44–1.45 ms). Their lengths are a stage's
//! states or its inputs and states (8 / 12 for the ball-on-plate, 12 / 16 for
//! the UAV), so a length up to 16 takes a kernel of that fixed length, whose sum
//! stays in registers and whose loops unroll ([`sub_matvec_n`]): callgrind
//! without deadlines, ball-on-plate t1 83.4 → 78.6 M instructions (−5.8 %),
//! obstacle window of the UAV flight 960.6 → 915.6 M (−4.7 %), first 120 steps
//! of an N = 150 flight 15.62 → 14.72 G (−5.8 %); the iteration counts are
//! unchanged.
//!
//! # When it applies
//! [`Plan::detect`] checks the pattern: every row of every E_k has exactly one
//! structural nonzero, in distinct multiplier columns that no global and no
//! other multiplier of the block touches, and no block after the first holds
//! a multiplier besides its λ_k (block 0's other multipliers pair with its
//! states if they can, "Block 0"). Anything else (say, a rate constraint coupling
//! u_k and u_{k+1}, or an equality row inside a stage) keeps the generic
//! factorisation. The
//! multipliers' static regularisation −δ is left out of the pair (the pair's
//! inverse is exact); the iterative refinement of the parent works against
//! the unregularised matrix in both paths.

use super::block_ldl::BlockLdl;
use super::dense::{DYN_DELTA, DYN_EPS, bwd, comb_terms, dot2, fwd};
use faer::linalg::matmul::matmul;
use faer::reborrow::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};

/// Largest ratio of a state's diagonal before and after the Schur update of its
/// block's inputs and slacks that the Riccati factorisation accepts (ten digits
/// lost); beyond it the iteration takes the generic factorisation, whose order
/// (states before their slacks) has no such cancellation. Measured on the
/// double-integrator test QP: the last iteration's ratio is about 1e16 and,
/// without the test, the recursion overflows.
const RIC_CANCEL: f64 = 1e10;

/// Width of a stage block from which its work matrix is cleared column by
/// column (lower triangle only) instead of whole.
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
    /// eliminated with their explicit inverse (module docs, "Block 0"). Their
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
    /// The plan, if the assembled pattern `pat` (over the KKT storage of `ldl`)
    /// has the pair structure; `None` keeps the generic factorisation.
    pub(super) fn detect(ldl: &BlockLdl, pat: &[bool], slacks: &[StableSlack]) -> Option<Plan> {
        let nb = ldl.nb;
        if nb < 2 {
            return None;
        }
        let na = ldl.gact.len();
        let g0 = ldl.boff[nb];
        let loc = |k: usize, a: usize, c: usize| -> usize {
            let n = ldl.bsize(k);
            ldl.doff[k] + a.min(c) * n + a.max(c)
        };
        // pairs of block k: (row ii of E_k ↔ multiplier column)
        let mut lamcol: Vec<Vec<usize>> = vec![Vec::new(); nb];
        for (k, lc) in lamcol.iter_mut().enumerate().take(nb - 1) {
            let n = ldl.bsize(k);
            let rows = ldl.erp[k + 1] - ldl.erp[k];
            let mut used = vec![false; n];
            for ii in 0..rows {
                let base = ldl.eoff[k] + ii * n;
                let cols: Vec<usize> = (0..n).filter(|&c| pat[base + c]).collect();
                if cols.len() != 1 {
                    return None;
                }
                let c = cols[0];
                if used[c] || ldl.signs[ldl.boff[k] + c] >= 0 {
                    return None;
                }
                used[c] = true;
                // no global and no other multiplier of the pair set touches λ
                if (0..na).any(|a| pat[ldl.goff[k] + a * n + c]) {
                    return None;
                }
                lc.push(c);
            }
            for (i, &c) in lc.iter().enumerate() {
                for &c2 in &lc[..i] {
                    if pat[loc(k, c, c2)] {
                        return None;
                    }
                }
            }
        }
        let mut blocks = Vec::with_capacity(nb);
        let (mut toff, mut pfoff) = (0usize, 0usize);
        let mut eioff = 0usize;
        let mut fdoff = 0usize;
        let (mut sgoff, mut nsl) = (0usize, 0usize);
        let max_rows = slacks.iter().map(|s| s.rows.len()).max().unwrap_or(0);
        let (mut nx_max, mut nr_max, mut nt_max) = (0usize, 0usize, 0usize);
        for k in 0..nb {
            let n = ldl.bsize(k);
            let b0 = ldl.boff[k];
            let xs: &[usize] = if k > 0 {
                &ldl.erow[ldl.erp[k - 1]..ldl.erp[k]]
            } else {
                &[]
            };
            let mut role = vec![0u8; n]; // 0 U, 1 X, 2 Λ, 3 closed-form slack
            for &p in xs {
                role[p] = 1;
            }
            for &c in &lamcol[k] {
                if role[c] != 0 {
                    return None;
                }
                role[c] = 2;
            }
            let my_slacks: Vec<&StableSlack> = slacks.iter().filter(|s| s.block == k).collect();
            for sl in &my_slacks {
                if role[sl.pos] != 0 {
                    return None;
                }
                role[sl.pos] = 3;
            }
            // a closed-form slack touches nothing but its states (and itself)
            for sl in &my_slacks {
                for q in 0..n {
                    if q != sl.pos && pat[loc(k, sl.pos, q)] && role[q] != 1 {
                        return None;
                    }
                }
                if (0..na).any(|a| pat[ldl.goff[k] + a * n + sl.pos]) {
                    return None;
                }
            }
            let mut rpos: Vec<usize> = (0..n).filter(|&p| role[p] == 0).collect();
            // Block 0: the multipliers ν_i of the initial-state rows x(0) = x̂ couple
            // to one state each (and to nothing else): those pairs take their
            // explicit inverse (module docs, "Block 0"), after the other columns
            let (mut n0, mut e0loc) = (0usize, Vec::new());
            if k == 0 {
                let mults: Vec<usize> = rpos
                    .iter()
                    .copied()
                    .filter(|&p| ldl.signs[b0 + p] < 0)
                    .collect();
                let mut taken = vec![false; n];
                let mut partner = Vec::with_capacity(mults.len());
                let paired = !mults.is_empty()
                    && mults.iter().all(|&c| {
                        let nbrs: Vec<usize> =
                            (0..n).filter(|&q| q != c && pat[loc(0, c, q)]).collect();
                        let fits = nbrs.len() == 1
                            && role[nbrs[0]] == 0
                            && ldl.signs[b0 + nbrs[0]] > 0
                            && !taken[nbrs[0]]
                            && !(0..na).any(|a| pat[ldl.goff[0] + a * n + c]);
                        if fits {
                            taken[nbrs[0]] = true;
                            partner.push(nbrs[0]);
                        }
                        fits
                    });
                if paired {
                    n0 = mults.len();
                    e0loc = mults
                        .iter()
                        .zip(&partner)
                        .map(|(&c, &q)| loc(0, c, q))
                        .collect();
                    rpos.retain(|&p| ldl.signs[b0 + p] > 0 && !taken[p]);
                    rpos.extend_from_slice(&partner);
                    rpos.extend_from_slice(&mults);
                }
            }
            let nu = rpos.len() - 2 * n0;
            // A multiplier eliminated before the states it constrains (the terminal
            // equality x(N) = x_a: its pivot is −δ alone) would amplify by 1/δ; such
            // blocks keep the generic order, which takes the states first.
            if k > 0 && rpos.iter().any(|&p| ldl.signs[b0 + p] < 0) {
                return None;
            }
            rpos.extend_from_slice(xs);
            let nr = rpos.len();
            let nt = nr + na;
            let mut kidx: Vec<usize> = rpos.iter().map(|&p| b0 + p).collect();
            kidx.extend(ldl.gact.iter().map(|&g| g0 + g));
            let mut gath = Vec::new();
            for t2 in 0..nr {
                for t1 in t2..nr {
                    let l = loc(k, rpos[t1], rpos[t2]);
                    if pat[l] {
                        gath.push(((t2 * nt + t1) as u32, l as u32));
                    }
                }
                for a in 0..na {
                    let l = ldl.goff[k] + a * n + rpos[t2];
                    if pat[l] {
                        gath.push(((t2 * nt + nr + a) as u32, l as u32));
                    }
                }
            }
            let mut fent = Vec::new();
            let mut eloc = Vec::new();
            for (i, &c) in lamcol[k].iter().enumerate() {
                eloc.push(ldl.eoff[k] + i * n + c);
                for (j, &p) in rpos.iter().enumerate() {
                    let l = loc(k, c, p);
                    if pat[l] {
                        fent.push((i as u32, j as u32, l as u32));
                    }
                }
            }
            let mut sl = Vec::new();
            for st in &my_slacks {
                let mut rows: Vec<(u32, u32, u32, u32)> = Vec::new();
                for r in &st.rows {
                    let xt = if r.alpha == u32::MAX {
                        u32::MAX
                    } else {
                        match xs.iter().position(|&p| p == r.xpos as usize) {
                            Some(i) => (nu + i) as u32,
                            None => return None,
                        }
                    };
                    rows.push((r.row, r.beta, r.alpha, xt));
                }
                rows.sort_by_key(|r| r.3);
                sl.push(Sl {
                    kp: b0 + st.pos,
                    vloc: loc(k, st.pos, st.pos),
                    goff: sgoff,
                    sidx: nsl,
                    rows,
                });
                sgoff += st.rows.len();
                nsl += 1;
            }
            let nxp = lamcol[k].len();
            nx_max = nx_max.max(lamcol[k].len()).max(nr - nu);
            nr_max = nr_max.max(nr);
            nt_max = nt_max.max(nt);
            blocks.push(Blk {
                nu,
                nr,
                nt,
                toff,
                kidx,
                lam: lamcol[k].iter().map(|&c| b0 + c).collect(),
                eloc,
                fent,
                eioff,
                fdoff,
                sl,
                pfoff,
                gath,
                n0,
                e0loc,
            });
            toff += nt * nt;
            pfoff += nxp * (nxp + na);
            eioff += nxp;
            fdoff += nxp * nr;
        }
        // pair sizes must match the next block's X
        for k in 0..nb - 1 {
            if blocks[k].lam.len() != blocks[k + 1].nr - blocks[k + 1].nu {
                return None;
            }
        }
        let n0 = blocks[0].n0;
        Some(Plan {
            bdyn: vec![0; blocks.len()],
            blocks,
            t: vec![0.0; toff],
            fd: vec![0.0; fdoff],
            fdt: vec![0.0; fdoff],
            pf: vec![0.0; pfoff],
            ei: vec![0.0; eioff],
            e0inv: vec![0.0; n0],
            q: vec![0.0; nx_max * nt_max],
            wa: vec![0.0; nx_max + na],
            wb: vec![0.0; nx_max + na],
            fl: vec![0.0; nt_max],
            dx: vec![0.0; nr_max],
            du: vec![0.0; nr_max],
            wsc: vec![0.0; nt_max * nr_max],
            sinv: vec![0.0; nsl],
            dx2: vec![0.0; max_rows + 1],
            sgrp: vec![(0, 0.0); max_rows],
            sg: vec![0.0; sgoff],
        })
    }

    /// Every location of the KKT storage that [`Plan::factor`] reads (the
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

    /// The locations of the KKT storage that [`Plan::factor`] reads for stage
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

    /// Factorises the core of `ldl` (leaves already eliminated into `ldl.m`);
    /// adds the globals' Schur complement to the global block (not factorised
    /// here). Returns `false` when a P_k fails the tests of the module docs: the
    /// caller then re-assembles the full matrix for the generic factorisation.
    ///
    /// Only blocks `..redo` are factorised anew (`redo` = the number of blocks,
    /// all of them, in general). Blocks `redo..` keep the previous factorisation
    /// of this plan, which the caller vouches for: their entries, and those of
    /// every later block, are the same as then (the recursion runs backward, so
    /// block k depends on blocks k.. only). Their globals' parts join the global
    /// block in the order of a full factorisation, so the result is the same to
    /// the bit.
    pub(super) fn factor(&mut self, ldl: &mut BlockLdl, w: &[f64], a: &[f64], redo: usize) -> bool {
        let nb = ldl.nb;
        let na = ldl.gact.len();
        let redo = redo.min(nb);
        for k in (redo..nb).rev() {
            let b = &self.blocks[k];
            add_globals(ldl, b, &self.t[b.toff..b.toff + b.nt * b.nt]);
            ldl.n_dyn += self.bdyn[k] as usize;
        }
        for k in (0..redo).rev() {
            let (head, tail) = self.blocks.split_at(k + 1);
            let b = &head[k];
            let nt = b.nt;
            let nr = b.nr;
            let (tk, tnext) = self.t.split_at_mut(b.toff + nt * nt);
            let tk = &mut tk[b.toff..];
            if let Some(b1) = tail.first() {
                // the pair (x_{k+1}, λ_k): T_k = F'ᵀ P F' on R, −C F' on the globals,
                // as the dense product Z F' with Z = [F'ᵀ P; −C] (nt × nx), then the
                // block's own entries added
                let nx = b.lam.len();
                let t1 = &tnext[b1.toff - b.toff - nt * nt..][..b1.nt * b1.nt];
                let (nu1, nt1, nr1) = (b1.nu, b1.nt, b1.nr);
                let (ps, cs) = self.pf[b.pfoff..b.pfoff + nx * (nx + na)].split_at_mut(nx * nx);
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
                let q = &mut self.q[..nx * nt];
                for i in 0..nx {
                    let col = &t1[(nu1 + i) * nt1 + nr1..(nu1 + i) * nt1 + nr1 + na];
                    for (a, &c) in col.iter().enumerate() {
                        cs[a * nx + i] = c;
                        q[i * nt + nr + a] = -c;
                    }
                }
                let fd =
                    MatRef::from_column_major_slice(&self.fd[b.fdoff..b.fdoff + nx * nr], nx, nr);
                let fdt =
                    MatRef::from_column_major_slice(&self.fdt[b.fdoff..b.fdoff + nx * nr], nr, nx);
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
                    tk[ti as usize] += ldl.m[l as usize];
                }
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
            // closed-form slacks: with w'_i = W_i β_i², v_i = α_i / β_i and the pivot
            // S = P_vv + δ + Σ_i w'_i, eliminating v adds to the states
            //   (j, j):  [(S − Σ_{i∈j} w'_i) Σ_{i∈j} w'_i v_i² + Σ_{i<l∈j} w'_i w'_l (v_i − v_l)²] / S
            //   (j, j'): −g_j g_j' / S,  g_j = Σ_{i∈j} w'_i v_i = Σ_{i∈j} W_i α_i β_i,
            // every term non-negative on the diagonal: the difference
            // Σ W_i α_i² − g_j² / S of two numbers of the size of the largest
            // weight (a cancellation of all digits near the end of a solve) never forms.
            for sl in &b.sl {
                let base = ldl.m[sl.vloc];
                let mut stot = base;
                for &(i, bt, _, _) in &sl.rows {
                    let be = a[bt as usize];
                    stot += w[i as usize] * be * be;
                }
                if !(stot > 0.0 && stot.is_finite()) {
                    return false;
                }
                let sinv = 1.0 / stot;
                self.sinv[sl.sidx] = sinv;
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
                let suf = &mut self.dx2[..ng_rows + 1];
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
                        self.sg[sl.goff + t] = gi;
                    }
                    let rest = base + sign_w + prefix + suf[r1];
                    let xt = xt as usize;
                    tk[xt * nt + xt] += (rest * svv + intra) * sinv;
                    // off-diagonals against the earlier groups
                    self.sgrp[gs] = (xt, g);
                    for &(xt2, g2) in &self.sgrp[..gs] {
                        let (lo, hi) = (xt.min(xt2), xt.max(xt2));
                        tk[lo * nt + hi] -= g * g2 * sinv;
                    }
                    gs += 1;
                    prefix += sw;
                    r0 = r1;
                }
                for t in ng_rows..rows.len() {
                    self.sg[sl.goff + t] = 0.0;
                }
            }
            // the states' diagonal before their Schur update, for the cancellation test
            let dx = &mut self.dx[..nr - b.nu];
            for (t, d) in dx.iter_mut().enumerate() {
                let j = b.nu + t;
                *d = tk[j * nt + j];
            }
            // dense LDLᵀ of the U columns: right-looking among themselves, then their
            // rank-nu update of the trailing part (X_k, globals), which becomes the
            // Schur complement, four U columns per pass: T[r, c] −= Σ_j W[r, j] W[c, j] / d_j
            // with W the unscaled columns (scaled to L last).
            let nu = b.nu;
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
                    return false;
                }
                colj[j] = p;
                ldl.d[kp] = p;
                let inv = 1.0 / p;
                ldl.dinv[kp] = inv;
                self.du[j] = inv;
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
            self.bdyn[k] = ndyn;
            ldl.n_dyn += ndyn as usize;
            // the trailing part (X_k, globals) −= W D⁻¹ Wᵀ = W Lᵀ, one dense product
            // on the whole square (the upper triangle is never read)
            let ntr = nt - nu;
            let wsc = &mut self.wsc[..ntr * nu];
            for j in 0..nu {
                wsc[j * ntr..(j + 1) * ntr].copy_from_slice(&tk[j * nt + nu..(j + 1) * nt]);
                let inv = self.du[j];
                for v in &mut tk[j * nt + j + 1..(j + 1) * nt] {
                    *v *= inv;
                }
            }
            if nu > 0 && ntr > 0 {
                let (left, right) = tk.split_at_mut(nu * nt);
                let lm = MatRef::from_column_major_slice_with_stride(&left[nu..], ntr, nu, nt);
                let wm = MatRef::from_column_major_slice(&*wsc, ntr, nu);
                let dst =
                    MatMut::from_column_major_slice_with_stride_mut(&mut right[nu..], ntr, ntr, nt);
                small_matmul(dst, Accum::Add, wm, lm.transpose(), -1.0);
            }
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
        }
        true
    }

    /// Solves the core part of r in place (leaves handled by the caller); the
    /// global block must already be factorised in `ldl`.
    pub(super) fn solve(&mut self, ldl: &BlockLdl, r: &mut [f64]) {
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
        // globals
        let ng = ldl.bsize(nb);
        let g0 = ldl.boff[nb];
        let gd = ldl.doff[nb];
        fwd(&ldl.m[gd..gd + ng * ng], ng, &mut r[g0..g0 + ng]);
        for (v, d) in r[g0..g0 + ng].iter_mut().zip(&ldl.dinv[g0..g0 + ng]) {
            *v *= d;
        }
        bwd(&ldl.m[gd..gd + ng * ng], ng, &mut r[g0..g0 + ng]);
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

/// Largest product m·n·k that faer multiplies with its small-matrix kernels
/// (runtime-dispatched SIMD, no workspace); larger ones go to a blocked path
/// that allocates.
const MM_SMALL: usize = 16 * 16 * 16;

/// dst ← accum(dst) + α · lhs · rhs by faer, split in halves along its largest
/// dimension until every product is at most [`MM_SMALL`], so that each takes
/// faer's small-matrix kernels and nothing is allocated whatever the block sizes
/// (the UAV's stage products, up to 20 × 16 × 12, take one call).
fn small_matmul(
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
fn sub_matvec(out: &mut [f64], a: &[f64], w: &[f64]) {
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

#[cfg(test)]
mod tests {
    use super::*;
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
}
