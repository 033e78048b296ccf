//! The KKT map: where every entry of the data lands in the storage of the
//! detected structure, the leaves' Schur lists, the closed-form slacks and the
//! lists of the Riccati path's partial assembly.

use super::block_ldl::BlockLdl;
use super::pairs::{Pair, PairGroups};
use super::riccati;
use super::structure::{Entries, Geometry};
use crate::qp::{QpData, QpError};

/// Static regularisation ±δ of the equilibrated KKT matrix (keeps it quasi-definite).
const STATIC_REG: f64 = 1e-11;
/// Shortest run of the Riccati assembly's copy list that is copied as a slice.
const RUN_MIN: usize = 16;

/// Where the data's entries land in the KKT storage, and the leaves' lists.
pub(super) struct KktMap {
    /// Destination of each nonzero of P, and whether no two share one.
    pub(super) p_dest: Vec<u32>,
    pub(super) p_dest_unique: bool,
    /// Destination and value of the static regularisation.
    pub(super) reg_dest: Vec<(u32, f64)>,
    /// (dest, nz) of the equality entries of A.
    pub(super) eq_dest: Vec<(u32, u32)>,
    /// The inequality pairs with their destinations (unsorted).
    pub(super) pairs: Vec<Pair>,
    /// The owner of each leaf (its stage block, nb for a free one) and the
    /// free leaves.
    pub(super) lown: Vec<u32>,
    pub(super) lfree: Vec<usize>,
    /// Schur updates (core destination, slot a, slot b) of each leaf, CSR.
    pub(super) lsp: Vec<usize>,
    pub(super) lsch: Vec<(u32, u32, u32)>,
}

/// The KKT map of the data on the geometry `g` (`lend`: the leaves of each
/// block); an entry outside the detected structure is rejected.
pub(super) fn kkt_map(
    data: &QpData,
    g: &Geometry,
    pair_src: &[(usize, usize, usize)],
    a_col: &[u32],
    lend: &[usize],
) -> Result<KktMap, QpError> {
    let n = data.layout.nvar;
    let me = data.n_eq;
    let (nb, kpos, primal) = (g.nb, &g.kpos, &g.primal);
    let (lptr, lnbr) = (&g.lptr, &g.lnbr);
    let dest = |a: usize, c: usize| g.dest(a, c);
    let nleaf = lptr.len() - 1;
    // constant part: P and regularisation
    let mut p_dest = vec![0u32; data.p.nzval.len()];
    for j in 0..n {
        for t in data.p.colptr[j]..data.p.colptr[j + 1] {
            p_dest[t] = dest(kpos[data.p.rowval[t]], kpos[j]) as u32;
        }
    }
    let p_dest_unique = {
        let mut d = p_dest.clone();
        d.sort_unstable();
        d.windows(2).all(|w| w[0] != w[1])
    };
    let reg_dest: Vec<(u32, f64)> = (0..n + me)
        .map(|kp| {
            let r = if primal[kp] { STATIC_REG } else { -STATIC_REG };
            (dest(kp, kp) as u32, r)
        })
        .collect();
    let mut eq_dest = Vec::new();
    for j in 0..n {
        for t in data.a.colptr[j]..data.a.colptr[j + 1] {
            let r = data.a.rowval[t];
            if r < me {
                eq_dest.push((dest(kpos[n + r], kpos[j]) as u32, t as u32));
            }
        }
    }
    let mut pairs: Vec<Pair> = pair_src
        .iter()
        .map(|&(i, t1, t2)| Pair {
            dest: 0,
            row: i as u32,
            nz1: t1 as u32,
            nz2: t2 as u32,
        })
        .collect();
    // destinations of the pairs, from the columns of their nonzeros
    for p in pairs.iter_mut() {
        let c1 = a_col[p.nz1 as usize] as usize;
        let c2 = a_col[p.nz2 as usize] as usize;
        p.dest = dest(kpos[c1], kpos[c2]) as u32;
    }
    // the owner of each leaf (its stage block, nb for a free one)
    let lown: Vec<u32> = (0..nleaf)
        .map(|l| {
            if lptr[l] == lptr[l + 1] {
                nb as u32
            } else {
                (lend.partition_point(|&e| e <= l) - 1) as u32
            }
        })
        .collect();
    let lfree: Vec<usize> = (0..nleaf).filter(|&l| lown[l] == nb as u32).collect();
    // Schur updates of each leaf onto its neighbours (core × core, same block)
    let mut lsp = vec![0usize];
    let mut lsch: Vec<(u32, u32, u32)> = Vec::new();
    for l in 0..nleaf {
        for ia in lptr[l]..lptr[l + 1] {
            for ib in lptr[l]..=ia {
                lsch.push((dest(lnbr[ia], lnbr[ib]) as u32, ia as u32, ib as u32));
            }
        }
        lsp.push(lsch.len());
    }
    let map = KktMap {
        p_dest,
        p_dest_unique,
        reg_dest,
        eq_dest,
        pairs,
        lown,
        lfree,
        lsp,
        lsch,
    };
    let (total, ld_off) = (g.total, g.ld_off);
    let bad = |d: usize| d >= total;
    if map.p_dest.iter().any(|&d| bad(d as usize))
        || map.reg_dest.iter().any(|&(d, _)| bad(d as usize))
        || map.eq_dest.iter().any(|&(d, _)| bad(d as usize))
        || map.pairs.iter().any(|p| bad(p.dest as usize))
        || map
            .lsch
            .iter()
            .any(|&(d, _, _)| bad(d as usize) || d as usize >= ld_off)
    {
        return Err(QpError(
            "structured: KKT entry outside the detected block structure".into(),
        ));
    }
    Ok(map)
}

/// Slacks the Riccati path eliminates in closed form (see `riccati`): primal
/// stage variables of a block with states, no equality row, no coupling in P
/// but their own diagonal, every inequality row holding only the slack and at
/// most one state of the same stage (the L1-priced state-bound slack).
pub(super) fn stable_slacks(
    data: &QpData,
    g: &Geometry,
    is_leaf: &[bool],
    e: &Entries,
) -> Vec<riccati::StableSlack> {
    let n = data.layout.nvar;
    let me = data.n_eq;
    let (nb, ncore, kpos, boff) = (g.nb, g.ncore, &g.kpos, &g.boff);
    let (erow, erp) = (&g.erow, &g.erp);
    let (rptr, rent) = (&e.rptr, &e.rent);
    let blk = |kp: usize| g.blk(kp);
    let mut slacks: Vec<riccati::StableSlack> = Vec::new();
    let mut xset = vec![false; ncore];
    for k in 1..nb {
        for &p in &erow[erp[k - 1]..erp[k]] {
            xset[boff[k] + p] = true;
        }
    }
    let mut p_offdiag = vec![false; n];
    for j in 0..n {
        for t in data.p.colptr[j]..data.p.colptr[j + 1] {
            let i = data.p.rowval[t];
            if i != j {
                p_offdiag[i] = true;
                p_offdiag[j] = true;
            }
        }
    }
    for v in 0..n {
        let kp = kpos[v];
        if is_leaf[v] || kp >= ncore || p_offdiag[v] {
            continue;
        }
        let (k, pos) = blk(kp);
        if k == 0 || k >= nb {
            continue;
        }
        let mut rows = Vec::new();
        let mut ok = true;
        for t in data.a.colptr[v]..data.a.colptr[v + 1] {
            let r = data.a.rowval[t];
            if r < me {
                ok = false;
                break;
            }
            let i = r - me;
            let es = &rent[rptr[i]..rptr[i + 1]];
            let mut alpha = (u32::MAX, u32::MAX);
            for &(c, tc) in es {
                if c == v {
                    continue;
                }
                if alpha.0 != u32::MAX || !xset[kpos[c]] || blk(kpos[c]).0 != k {
                    ok = false;
                }
                alpha = (tc as u32, (kpos[c] - boff[k]) as u32);
            }
            if !ok {
                break;
            }
            rows.push(riccati::SlackRow {
                row: i as u32,
                beta: t as u32,
                alpha: alpha.0,
                xpos: alpha.1,
            });
        }
        if ok && !rows.is_empty() {
            slacks.push(riccati::StableSlack {
                block: k,
                pos,
                rows,
            });
        }
    }
    slacks
}

/// Per inequality row: the number of leading stage blocks its weight enters
/// (its last stage block plus one, through a leaf's neighbours for a leaf; 0
/// for a row on the globals only), for the partial refactorisation.
pub(super) fn row_redo(data: &QpData, g: &Geometry) -> Vec<u32> {
    let n = data.layout.nvar;
    let me = data.n_eq;
    let (nb, ncore, kpos) = (g.nb, g.ncore, &g.kpos);
    let (lptr, lnbr) = (&g.lptr, &g.lnbr);
    let stage = |kp: usize| -> u32 {
        let k = g.blk(kp).0;
        if k < nb { k as u32 + 1 } else { 0 }
    };
    let mut row_redo = vec![0u32; data.b.len() - me];
    for j in 0..n {
        let kp = kpos[j];
        let need = if kp < ncore {
            stage(kp)
        } else {
            let l = kp - ncore;
            lnbr[lptr[l]..lptr[l + 1]]
                .iter()
                .map(|&q| stage(q))
                .max()
                .unwrap_or(0)
        };
        for t in data.a.colptr[j]..data.a.colptr[j + 1] {
            let r = data.a.rowval[t];
            if r >= me {
                row_redo[r - me] = row_redo[r - me].max(need);
            }
        }
    }
    row_redo
}

/// The structural pattern of the assembled matrix (after the leaves).
pub(super) fn assembled_pattern(g: &Geometry, ents: &[(usize, usize)], map: &KktMap) -> Vec<bool> {
    let ncore = g.ncore;
    let mut pat = vec![false; g.total];
    for &(a, c) in ents {
        if a < ncore && c < ncore {
            pat[g.dest(a, c)] = true;
        }
    }
    for &(d, _, _) in &map.lsch {
        pat[d as usize] = true;
    }
    for &(d, _) in &map.reg_dest {
        pat[d as usize] = true;
    }
    pat
}

/// The Riccati assembly's copies from the constant matrix: what the plan reads,
/// the global block and the leaves' entries, as contiguous runs of one owner
/// each, ordered by owner; runs of at least [`RUN_MIN`] entries are copied as
/// slices, the others entry by entry.
pub(super) struct RiccatiCopies {
    pub(super) copy: Vec<(usize, usize)>,
    pub(super) single: Vec<u32>,
    /// The ranges of owners 0..=nb in `copy` and `single` (nb + 2 entries).
    pub(super) copy_ptr: Vec<u32>,
    pub(super) single_ptr: Vec<u32>,
}

/// The copy lists of the Riccati assembly (empty without a Riccati plan).
pub(super) fn riccati_copies(ldl: &BlockLdl) -> RiccatiCopies {
    let nb = ldl.nb;
    let ng = ldl.bsize(nb);
    let (ld_off, total) = (ldl.ld_off, ldl.m.len());
    let mut runs: Vec<(usize, usize, usize)> = Vec::new(); // (owner, start, length)
    if let Some(plan) = &ldl.ric {
        let mut locs = plan.locations();
        let gd = ldl.doff[nb];
        locs.extend(gd..gd + ng * ng);
        locs.extend(ld_off..total);
        locs.extend(ldl.lsch.iter().map(|&(d, _, _)| d as usize));
        let mut locs: Vec<(usize, usize)> = locs.into_iter().map(|l| (ldl.owner(l), l)).collect();
        locs.sort_unstable();
        locs.dedup();
        for (o, l) in locs {
            match runs.last_mut() {
                Some((ro, a, len)) if *ro == o && *a + *len == l => *len += 1,
                _ => runs.push((o, l, 1)),
            }
        }
    }
    let (mut ric_copy, mut ric_single) = (Vec::new(), Vec::new());
    let (mut ric_copy_ptr, mut ric_single_ptr) = (vec![0u32; nb + 2], vec![0u32; nb + 2]);
    for &(o, a, len) in &runs {
        if len < RUN_MIN {
            ric_single.extend((a..a + len).map(|l| l as u32));
            ric_single_ptr[o + 1] += len as u32;
        } else {
            ric_copy.push((a, len));
            ric_copy_ptr[o + 1] += 1;
        }
    }
    for o in 0..=nb {
        ric_copy_ptr[o + 1] += ric_copy_ptr[o];
        ric_single_ptr[o + 1] += ric_single_ptr[o];
    }
    RiccatiCopies {
        copy: ric_copy,
        single: ric_single,
        copy_ptr: ric_copy_ptr,
        single_ptr: ric_single_ptr,
    }
}

/// The inequality pairs grouped by destination, the groups ordered by owner
/// (a stable sort: a destination's pairs keep their order), split into the
/// main groups and the deferred ones: the rows of the closed-form slacks
/// (when the Riccati plan applies), assembled only for the generic path.
pub(super) fn pair_groups(
    ldl: &BlockLdl,
    mut pairs: Vec<Pair>,
    slacks: &[riccati::StableSlack],
    nnz: usize,
    mi: usize,
) -> (PairGroups, PairGroups) {
    let nb = ldl.nb;
    let mut row_def = vec![false; mi];
    if ldl.ric.is_some() {
        for sl in slacks {
            for r in &sl.rows {
                row_def[r.row as usize] = true;
            }
        }
    }
    // grouped by destination, the groups ordered by owner (a stable sort: a
    // destination's pairs keep their order)
    pairs.sort_by_key(|p| (ldl.owner(p.dest as usize), p.dest));
    // the deferred pairs: the rows of the closed-form slacks, assembled only
    // for the generic path
    let (pairs_def, pairs_main): (Vec<Pair>, Vec<Pair>) =
        pairs.iter().partition(|p| row_def[p.row as usize]);
    let mut main = PairGroups::new(&pairs_main, nnz);
    main.optr = vec![0; nb + 2];
    for &d in &main.dest {
        main.optr[ldl.owner(d as usize) + 1] += 1;
    }
    for o in 0..=nb {
        main.optr[o + 1] += main.optr[o];
    }
    (main, PairGroups::new(&pairs_def, nnz))
}

/// Whether the partial assembly applies: every location that block k's
/// recursion reads (and its leaves' Schur updates write) is owned by k.
pub(super) fn partial_assembly_holds(ldl: &BlockLdl) -> bool {
    let (nb, nleaf) = (ldl.nb, ldl.lown.len());
    ldl.ric.as_ref().is_some_and(|plan| {
        (0..nb).all(|k| plan.block_locations(k).all(|l| ldl.owner(l) == k))
            && (0..nleaf).all(|l| {
                ldl.lsch[ldl.lsp[l]..ldl.lsp[l + 1]]
                    .iter()
                    .all(|&(d, _, _)| ldl.owner(d as usize) == ldl.lown[l] as usize)
            })
    })
}

/// For each of `len` indices, its position in `map` (`u32::MAX`: absent).
pub(super) fn positions(map: &[u32], len: usize) -> Vec<u32> {
    let mut v = vec![u32::MAX; len];
    for (i, &t) in map.iter().enumerate() {
        v[t as usize] = i as u32;
    }
    v
}

/// For an upper-triangular CSC pattern: the end of each column's off-diagonal
/// entries, when every column holds its diagonal (if at all) as its last entry
/// and nowhere else; `None` otherwise.
pub(super) fn diag_last(colptr: &[usize], rowval: &[usize]) -> Option<Vec<usize>> {
    let mut ends = Vec::with_capacity(colptr.len().saturating_sub(1));
    for (j, w) in colptr.windows(2).enumerate() {
        let rows = rowval.get(w[0]..w[1])?;
        let end = match rows.last() {
            Some(&r) if r == j => w[1] - 1,
            _ => w[1],
        };
        if rows[..end - w[0]].contains(&j) {
            return None;
        }
        ends.push(end);
    }
    Some(ends)
}
