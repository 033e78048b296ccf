//! When the Riccati elimination applies: the pairs (x_{k+1}, λ_k) found in the
//! assembled pattern, the roles of each block's columns, and the plan's
//! gathers and storage.

use super::{Blk, Plan, Sl, StableSlack};
use crate::qp::structured::block_ldl::BlockLdl;

/// Running offsets of the plan's storage while the blocks are detected.
#[derive(Default)]
struct Offsets {
    toff: usize,
    pfoff: usize,
    eioff: usize,
    fdoff: usize,
    sgoff: usize,
    nsl: usize,
}

/// Column role: an input or slack, factorised densely (U_k).
const ROLE_U: u8 = 0;
/// Column role: a state of the pairs of the block before (X_k).
const ROLE_X: u8 = 1;
/// Column role: a multiplier of the block's pairs (λ_k).
const ROLE_LAMBDA: u8 = 2;
/// Column role: a slack eliminated in closed form.
const ROLE_SLACK: u8 = 3;

impl Plan {
    /// The plan, if the assembled pattern `pat` (over the KKT storage of `ldl`)
    /// has the pair structure; `None` keeps the generic factorisation.
    pub(in crate::qp::structured) fn detect(
        ldl: &BlockLdl,
        pat: &[bool],
        slacks: &[StableSlack],
    ) -> Option<Plan> {
        let nb = ldl.nb;
        if nb < 2 {
            return None;
        }
        let na = ldl.gact.len();
        let lamcol = pair_columns(ldl, pat)?;
        let mut blocks = Vec::with_capacity(nb);
        let mut off = Offsets::default();
        let max_rows = slacks.iter().map(|s| s.rows.len()).max().unwrap_or(0);
        let (mut nx_max, mut nr_max, mut nt_max) = (0usize, 0usize, 0usize);
        for k in 0..nb {
            let b = detect_block(ldl, pat, slacks, &lamcol[k], k, &mut off)?;
            nx_max = nx_max.max(lamcol[k].len()).max(b.nr - b.nu);
            nr_max = nr_max.max(b.nr);
            nt_max = nt_max.max(b.nt);
            blocks.push(b);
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
            t: vec![0.0; off.toff],
            fd: vec![0.0; off.fdoff],
            fdt: vec![0.0; off.fdoff],
            pf: vec![0.0; off.pfoff],
            ei: vec![0.0; off.eioff],
            e0inv: vec![0.0; n0],
            q: vec![0.0; nx_max * nt_max],
            wa: vec![0.0; nx_max + na],
            wb: vec![0.0; nx_max + na],
            fl: vec![0.0; nt_max],
            dx: vec![0.0; nr_max],
            du: vec![0.0; nr_max],
            wsc: vec![0.0; nt_max * nr_max],
            sinv: vec![0.0; off.nsl],
            dx2: vec![0.0; max_rows + 1],
            sgrp: vec![(0, 0.0); max_rows],
            sg: vec![0.0; off.sgoff],
        })
    }
}

/// Location of the entry (a, c) of diagonal block k in the storage.
fn loc(ldl: &BlockLdl, k: usize, a: usize, c: usize) -> usize {
    let n = ldl.bsize(k);
    ldl.doff[k] + a.min(c) * n + a.max(c)
}

/// The pairs of each block k < nb − 1: for row ii of E_k, the one multiplier
/// column it holds. Each must be a distinct multiplier that no global and no
/// other multiplier of the pair set touches.
fn pair_columns(ldl: &BlockLdl, pat: &[bool]) -> Option<Vec<Vec<usize>>> {
    let nb = ldl.nb;
    let na = ldl.gact.len();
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
                if pat[loc(ldl, k, c, c2)] {
                    return None;
                }
            }
        }
    }
    Some(lamcol)
}

/// Block k of the plan: its columns' roles (U, X, the pairs' λ, closed-form
/// slacks), the order of T_k, its gathers, the F entries and its slacks.
fn detect_block(
    ldl: &BlockLdl,
    pat: &[bool],
    slacks: &[StableSlack],
    lamcol: &[usize],
    k: usize,
    off: &mut Offsets,
) -> Option<Blk> {
    let na = ldl.gact.len();
    let g0 = ldl.boff[ldl.nb];
    let n = ldl.bsize(k);
    let b0 = ldl.boff[k];
    let xs: &[usize] = if k > 0 {
        &ldl.erow[ldl.erp[k - 1]..ldl.erp[k]]
    } else {
        &[]
    };
    let (role, my_slacks) = block_roles(ldl, pat, slacks, lamcol, xs, k)?;
    let mut rpos: Vec<usize> = (0..n).filter(|&p| role[p] == ROLE_U).collect();
    // Block 0: the multipliers ν_i of the initial-state rows x(0) = x̂ couple
    // to one state each (and to nothing else): those pairs take their
    // explicit inverse, after the other columns
    let (n0, e0loc) = if k == 0 {
        initial_state_pairs(ldl, pat, &role, &mut rpos)
    } else {
        (0, Vec::new())
    };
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
    let gath = gathers(ldl, pat, k, &rpos, nt);
    let mut fent = Vec::new();
    let mut eloc = Vec::new();
    for (i, &c) in lamcol.iter().enumerate() {
        eloc.push(ldl.eoff[k] + i * n + c);
        for (j, &p) in rpos.iter().enumerate() {
            let l = loc(ldl, k, c, p);
            if pat[l] {
                fent.push((i as u32, j as u32, l as u32));
            }
        }
    }
    let sl = block_slacks(ldl, &my_slacks, xs, k, nu, off)?;
    let nxp = lamcol.len();
    let b = Blk {
        nu,
        nr,
        nt,
        toff: off.toff,
        kidx,
        lam: lamcol.iter().map(|&c| b0 + c).collect(),
        eloc,
        fent,
        eioff: off.eioff,
        fdoff: off.fdoff,
        sl,
        pfoff: off.pfoff,
        gath,
        n0,
        e0loc,
    };
    off.toff += nt * nt;
    off.pfoff += nxp * (nxp + na);
    off.eioff += nxp;
    off.fdoff += nxp * nr;
    Some(b)
}

/// The role of each column of block k (U, X = the states of the pairs of block
/// k − 1, Λ = the pairs' multipliers, closed-form slack) and the block's
/// closed-form slacks; `None` when a column has two roles or a slack touches
/// anything but its states.
fn block_roles<'a>(
    ldl: &BlockLdl,
    pat: &[bool],
    slacks: &'a [StableSlack],
    lamcol: &[usize],
    xs: &[usize],
    k: usize,
) -> Option<(Vec<u8>, Vec<&'a StableSlack>)> {
    let na = ldl.gact.len();
    let n = ldl.bsize(k);
    let mut role = vec![ROLE_U; n];
    for &p in xs {
        role[p] = ROLE_X;
    }
    for &c in lamcol {
        if role[c] != ROLE_U {
            return None;
        }
        role[c] = ROLE_LAMBDA;
    }
    let my_slacks: Vec<&StableSlack> = slacks.iter().filter(|s| s.block == k).collect();
    for sl in &my_slacks {
        if role[sl.pos] != ROLE_U {
            return None;
        }
        role[sl.pos] = ROLE_SLACK;
    }
    // a closed-form slack touches nothing but its states (and itself)
    for sl in &my_slacks {
        for q in 0..n {
            if q != sl.pos && pat[loc(ldl, k, sl.pos, q)] && role[q] != ROLE_X {
                return None;
            }
        }
        if (0..na).any(|a| pat[ldl.goff[k] + a * n + sl.pos]) {
            return None;
        }
    }
    Some((role, my_slacks))
}

/// Block 0's initial-state pairs (x_i, ν_i), if every multiplier among the U
/// columns `rpos` couples to exactly one state of its own and to nothing else:
/// `rpos` becomes the other U columns, then the pairs' states, then their
/// multipliers. Returns their number and each pair's entry location.
fn initial_state_pairs(
    ldl: &BlockLdl,
    pat: &[bool],
    role: &[u8],
    rpos: &mut Vec<usize>,
) -> (usize, Vec<usize>) {
    let na = ldl.gact.len();
    let n = ldl.bsize(0);
    let b0 = ldl.boff[0];
    let mults: Vec<usize> = rpos
        .iter()
        .copied()
        .filter(|&p| ldl.signs[b0 + p] < 0)
        .collect();
    let mut taken = vec![false; n];
    let mut partner = Vec::with_capacity(mults.len());
    let paired = !mults.is_empty()
        && mults.iter().all(|&c| {
            let nbrs: Vec<usize> = (0..n)
                .filter(|&q| q != c && pat[loc(ldl, 0, c, q)])
                .collect();
            let fits = nbrs.len() == 1
                && role[nbrs[0]] == ROLE_U
                && ldl.signs[b0 + nbrs[0]] > 0
                && !taken[nbrs[0]]
                && !(0..na).any(|a| pat[ldl.goff[0] + a * n + c]);
            if fits {
                taken[nbrs[0]] = true;
                partner.push(nbrs[0]);
            }
            fits
        });
    if !paired {
        return (0, Vec::new());
    }
    let e0loc = mults
        .iter()
        .zip(&partner)
        .map(|(&c, &q)| loc(ldl, 0, c, q))
        .collect();
    rpos.retain(|&p| ldl.signs[b0 + p] > 0 && !taken[p]);
    rpos.extend_from_slice(&partner);
    rpos.extend_from_slice(&mults);
    (mults.len(), e0loc)
}

/// The gather of T_k from the KKT storage, (T index, location): the lower
/// triangle of the block's rows `rpos` and their rows of G_k.
fn gathers(ldl: &BlockLdl, pat: &[bool], k: usize, rpos: &[usize], nt: usize) -> Vec<(u32, u32)> {
    let na = ldl.gact.len();
    let n = ldl.bsize(k);
    let nr = rpos.len();
    let mut gath = Vec::new();
    for t2 in 0..nr {
        for t1 in t2..nr {
            let l = loc(ldl, k, rpos[t1], rpos[t2]);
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
    gath
}

/// The block's closed-form slacks with their rows sorted by state (each
/// state's T index; `None` when a row's state is not one of the block's X).
fn block_slacks(
    ldl: &BlockLdl,
    my_slacks: &[&StableSlack],
    xs: &[usize],
    k: usize,
    nu: usize,
    off: &mut Offsets,
) -> Option<Vec<Sl>> {
    let b0 = ldl.boff[k];
    let mut sl = Vec::new();
    for st in my_slacks {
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
            vloc: loc(ldl, k, st.pos, st.pos),
            goff: off.sgoff,
            sidx: off.nsl,
            rows,
        });
        off.sgoff += st.rows.len();
        off.nsl += 1;
    }
    Some(sl)
}
