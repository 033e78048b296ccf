//! Structure detection: the stage blocks, the leaves, and the KKT order and
//! storage of the block-tridiagonal-arrow factorisation, from the layout and
//! the patterns of P and A.

use crate::qp::{Layout, QpData, QpError};

/// The stage of variable `v`, or `None` for a global.
fn stage_of(l: &Layout, v: usize) -> Option<usize> {
    if v >= l.theta_off {
        return None;
    }
    // stage_off is increasing, N + 1 entries
    let k = l.stage_off.partition_point(|&o| o <= v);
    Some(k - 1)
}

/// The block of each variable and each equality row (`nb` = N + 1 for the
/// globals and rows on globals only); a row that couples two stages that are
/// not neighbours is rejected.
pub(super) fn stage_blocks(data: &QpData) -> Result<Vec<usize>, QpError> {
    let lay = &data.layout;
    let n = lay.nvar;
    let m = data.b.len();
    let me = data.n_eq;
    let gblk = lay.horizon + 1;
    // block of each variable and each equality row
    let mut blk_of = vec![gblk; n + me];
    for v in 0..n {
        if let Some(k) = stage_of(lay, v) {
            blk_of[v] = k;
        }
    }
    // row stage ranges
    let mut rmin = vec![usize::MAX; m];
    let mut rmax = vec![0usize; m];
    for j in 0..n {
        if let Some(k) = stage_of(lay, j) {
            for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                let r = data.a.rowval[t];
                rmin[r] = rmin[r].min(k);
                rmax[r] = rmax[r].max(k);
            }
        }
    }
    for r in 0..m {
        if rmin[r] != usize::MAX && rmax[r] > rmin[r] + 1 {
            return Err(QpError(format!(
                "structured: row {r} couples stages {} and {}",
                rmin[r], rmax[r]
            )));
        }
    }
    for r in 0..me {
        if rmin[r] != usize::MAX {
            blk_of[n + r] = rmin[r];
        }
    }
    Ok(blk_of)
}

/// The members of each block in KKT order: the primal variables by ascending
/// degree, then the equality rows' multipliers.
pub(super) fn block_members(data: &QpData, blk_of: &[usize], nb: usize) -> Vec<Vec<usize>> {
    let n = data.layout.nvar;
    let m = data.b.len();
    let me = data.n_eq;
    // degree of each variable (for the order inside a block)
    let mut deg = vec![0usize; n];
    for j in 0..n {
        for t in data.p.colptr[j]..data.p.colptr[j + 1] {
            let i = data.p.rowval[t];
            deg[i] += 1;
            if i != j {
                deg[j] += 1;
            }
        }
    }
    let mut row_cnt = vec![0usize; m];
    for j in 0..n {
        for t in data.a.colptr[j]..data.a.colptr[j + 1] {
            row_cnt[data.a.rowval[t]] += 1;
        }
    }
    for j in 0..n {
        for t in data.a.colptr[j]..data.a.colptr[j + 1] {
            deg[j] += row_cnt[data.a.rowval[t]];
        }
    }
    // KKT order: per block, primal by ascending degree, then equality rows.
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); nb + 1];
    for v in 0..n {
        members[blk_of[v]].push(v);
    }
    for mb in members.iter_mut() {
        mb.sort_by_key(|&v| (deg[v], v));
    }
    for r in 0..me {
        members[blk_of[n + r]].push(n + r);
    }
    members
}

/// The KKT entries of P, A_E and the inequality pairs in variable space (j < n:
/// primal variable j; n + r: multiplier of equality row r), and the inequality
/// rows by rows.
pub(super) struct Entries {
    pub(super) vents: Vec<(usize, usize)>,
    /// CSR of the inequality rows: (col, nz).
    pub(super) rptr: Vec<usize>,
    pub(super) rent: Vec<(usize, usize)>,
    /// (inequality row, nonzero, nonzero) of each pair, in the order of `vents`'s tail.
    pub(super) pair_src: Vec<(usize, usize, usize)>,
}

/// The KKT entries of the data (see [`Entries`]).
pub(super) fn kkt_entries(data: &QpData) -> Entries {
    let n = data.layout.nvar;
    let me = data.n_eq;
    let mi = data.b.len() - me;
    let mut vents: Vec<(usize, usize)> = Vec::new();
    for j in 0..n {
        for t in data.p.colptr[j]..data.p.colptr[j + 1] {
            vents.push((data.p.rowval[t], j));
        }
    }
    for j in 0..n {
        for t in data.a.colptr[j]..data.a.colptr[j + 1] {
            let r = data.a.rowval[t];
            if r < me {
                vents.push((n + r, j));
            }
        }
    }
    // CSR of the inequality rows: (col, nz)
    let mut rptr = vec![0usize; mi + 1];
    for j in 0..n {
        for t in data.a.colptr[j]..data.a.colptr[j + 1] {
            let r = data.a.rowval[t];
            if r >= me {
                rptr[r - me + 1] += 1;
            }
        }
    }
    for i in 0..mi {
        rptr[i + 1] += rptr[i];
    }
    let mut fill = rptr.clone();
    let mut rent = vec![(0usize, 0usize); rptr[mi]];
    for j in 0..n {
        for t in data.a.colptr[j]..data.a.colptr[j + 1] {
            let r = data.a.rowval[t];
            if r >= me {
                rent[fill[r - me]] = (j, t);
                fill[r - me] += 1;
            }
        }
    }
    let mut pair_src: Vec<(usize, usize, usize)> = Vec::new();
    for i in 0..mi {
        let es = &rent[rptr[i]..rptr[i + 1]];
        for a in 0..es.len() {
            for c in 0..=a {
                vents.push((es[a].0, es[c].0));
                pair_src.push((i, es[a].1, es[c].1));
            }
        }
    }
    Entries {
        vents,
        rptr,
        rent,
        pair_src,
    }
}

/// The leaves: primal stage variables (the slacks) whose every KKT neighbour is
/// a non-leaf of the same block. They are eliminated by scalar pivots before
/// the dense blocks (which then hold only states, inputs and multipliers) and
/// sit after the core positions in the KKT vector.
pub(super) struct Leaves {
    /// KKT neighbours of each variable and multiplier (sorted).
    pub(super) adj: Vec<Vec<usize>>,
    pub(super) is_leaf: Vec<bool>,
    /// The leaves in order; those of blocks ..k are ..`lend[k]` (nb + 1 entries).
    pub(super) leaves: Vec<usize>,
    pub(super) lend: Vec<usize>,
}

/// The leaves of the blocks (see [`Leaves`]).
pub(super) fn find_leaves(
    data: &QpData,
    members: &[Vec<usize>],
    blk_of: &[usize],
    vents: &[(usize, usize)],
    nb: usize,
) -> Leaves {
    let n = data.layout.nvar;
    let me = data.n_eq;
    let mut adj: Vec<Vec<usize>> = vec![Vec::new(); n + me];
    for &(a, c) in vents {
        if a != c {
            adj[a].push(c);
            adj[c].push(a);
        }
    }
    for l in adj.iter_mut() {
        l.sort_unstable();
        l.dedup();
    }
    // Only slack-like variables qualify: a positive quadratic cost (the pivot is
    // bounded away from zero; the L1-priced bound slacks stay in the blocks) and
    // no equality row (states and inputs, coupled through the dynamics
    // multipliers, keep the blocks' ordering, which is what keeps the late,
    // badly scaled iterations accurate).
    let mut p_diag = vec![0.0f64; n];
    for j in 0..n {
        for t in data.p.colptr[j]..data.p.colptr[j + 1] {
            if data.p.rowval[t] == j {
                p_diag[j] += data.p.nzval[t];
            }
        }
    }
    let mut is_leaf = vec![false; n + me];
    let mut leaves = Vec::new();
    // leaves of blocks ..k: ..lend[k]
    let mut lend = vec![0usize; nb + 1];
    for (k, mb) in members.iter().enumerate().take(nb) {
        lend[k] = leaves.len();
        for &v in mb {
            if v < n
                && p_diag[v] > 0.0
                && adj[v]
                    .iter()
                    .all(|&u| u < n && blk_of[u] == k && !is_leaf[u])
            {
                is_leaf[v] = true;
                leaves.push(v);
            }
        }
    }
    lend[nb] = leaves.len();
    Leaves {
        adj,
        is_leaf,
        leaves,
        lend,
    }
}

/// Elastic slacks: for each inequality row, a leaf (a slack with a positive
/// quadratic cost, the avoidance slacks) entering it with a negative
/// coefficient, as its nonzero index into A (`u32::MAX`: none).
pub(super) fn elastic_slacks(data: &QpData, is_leaf: &[bool]) -> Vec<u32> {
    let n = data.layout.nvar;
    let me = data.n_eq;
    let mut elastic = vec![u32::MAX; data.b.len() - me];
    for j in 0..n {
        if !is_leaf[j] {
            continue;
        }
        for t in data.a.colptr[j]..data.a.colptr[j + 1] {
            let r = data.a.rowval[t];
            if r >= me && data.a.nzval[t] < 0.0 && elastic[r - me] == u32::MAX {
                elastic[r - me] = t as u32;
            }
        }
    }
    elastic
}

/// The column of each nonzero of A.
pub(super) fn nonzero_columns(data: &QpData) -> Vec<u32> {
    let mut a_col = vec![0u32; data.a.rowval.len()];
    for j in 0..data.layout.nvar {
        for t in data.a.colptr[j]..data.a.colptr[j + 1] {
            a_col[t] = j as u32;
        }
    }
    a_col
}

/// The KKT order and the dense storage of the block factorisation: positions,
/// blocks, the leaves' neighbours, the couplings between blocks, and the
/// offsets of every block in the storage.
pub(super) struct Geometry {
    /// Number of stage blocks (the global block is block `nb`).
    pub(super) nb: usize,
    /// KKT position of each variable and multiplier; the core positions come
    /// first, the leaves are `ncore..`.
    pub(super) kpos: Vec<usize>,
    pub(super) ncore: usize,
    /// Offsets of each block in the KKT vector (nb + 2 entries).
    pub(super) boff: Vec<usize>,
    /// Whether each KKT position is primal (else a multiplier).
    pub(super) primal: Vec<bool>,
    /// Neighbours (core positions, sorted) of each leaf, CSR.
    pub(super) lptr: Vec<usize>,
    pub(super) lnbr: Vec<usize>,
    /// Active global positions (rows of every G_k) and their index by position.
    pub(super) gact: Vec<usize>,
    pub(super) ginv: Vec<usize>,
    /// Active rows of E_k (positions in block k+1), flattened with `erp`, and
    /// their index by position.
    pub(super) erow: Vec<usize>,
    pub(super) erp: Vec<usize>,
    pub(super) einv: Vec<Vec<usize>>,
    /// Offsets of the diagonal blocks, of E_k and of G_k in the storage.
    pub(super) doff: Vec<usize>,
    pub(super) eoff: Vec<usize>,
    pub(super) goff: Vec<usize>,
    /// Offsets of the leaf pivots and of the leaf–core entries, and the size.
    pub(super) ld_off: usize,
    pub(super) lo_off: usize,
    pub(super) total: usize,
}

impl Geometry {
    /// The KKT positions and the leaves' neighbours, then the couplings between
    /// blocks (from the entries `vents`) and the storage offsets.
    pub(super) fn new(
        members: &[Vec<usize>],
        lv: &Leaves,
        vents: &[(usize, usize)],
        n: usize,
        me: usize,
        nb: usize,
    ) -> Result<(Geometry, Vec<(usize, usize)>), QpError> {
        let mut g = Geometry::positions(members, lv, n, me, nb);
        let ents: Vec<(usize, usize)> =
            vents.iter().map(|&(a, c)| (g.kpos[a], g.kpos[c])).collect();
        g.couplings(&ents)?;
        g.offsets()?;
        Ok((g, ents))
    }

    /// KKT positions: per block its non-leaves, then all leaves; the leaves'
    /// neighbour lists (core KKT positions, sorted).
    fn positions(members: &[Vec<usize>], lv: &Leaves, n: usize, me: usize, nb: usize) -> Geometry {
        let is_leaf = &lv.is_leaf;
        let mut kpos = vec![0usize; n + me];
        let mut boff = vec![0usize; nb + 2];
        let mut primal = vec![true; n + me];
        let mut off = 0;
        for (k, mb) in members.iter().enumerate() {
            boff[k] = off;
            for &v in mb.iter().filter(|&&v| !is_leaf[v]) {
                kpos[v] = off;
                primal[off] = v < n;
                off += 1;
            }
        }
        boff[nb + 1] = off;
        let ncore = off;
        for (l, &v) in lv.leaves.iter().enumerate() {
            kpos[v] = ncore + l;
        }
        // leaf neighbour lists (core KKT positions, sorted)
        let mut lptr = vec![0usize];
        let mut lnbr = Vec::new();
        for &v in &lv.leaves {
            let mut nb_pos: Vec<usize> = lv.adj[v].iter().map(|&u| kpos[u]).collect();
            nb_pos.sort_unstable();
            lnbr.extend_from_slice(&nb_pos);
            lptr.push(lnbr.len());
        }
        Geometry {
            nb,
            kpos,
            ncore,
            boff,
            primal,
            lptr,
            lnbr,
            gact: Vec::new(),
            ginv: Vec::new(),
            erow: Vec::new(),
            erp: Vec::new(),
            einv: Vec::new(),
            doff: Vec::new(),
            eoff: Vec::new(),
            goff: Vec::new(),
            ld_off: 0,
            lo_off: 0,
            total: 0,
        }
    }

    /// The block of KKT position `kp` (nb for the global block) and its
    /// position in it.
    pub(super) fn blk(&self, kp: usize) -> (usize, usize) {
        let nb = self.nb;
        let k = self.boff.partition_point(|&o| o <= kp) - 1;
        (k.min(nb), kp - self.boff[k.min(nb)])
    }

    /// Size of block k.
    fn bs(&self, k: usize) -> usize {
        self.boff[k + 1] - self.boff[k]
    }

    /// The active sets of the couplings: the rows of each E_k and the global
    /// positions that any stage block touches; an entry between blocks that are
    /// neither neighbours nor the global block is rejected.
    fn couplings(&mut self, ents: &[(usize, usize)]) -> Result<(), QpError> {
        let (nb, ncore) = (self.nb, self.ncore);
        let gblk = nb;
        let boff = &self.boff;
        // active sets
        let mut eact: Vec<Vec<bool>> = (0..nb.saturating_sub(1))
            .map(|k| vec![false; boff[k + 2] - boff[k + 1]])
            .collect();
        let ng = boff[nb + 1] - boff[nb];
        let mut gmask = vec![false; ng];
        for &(a, c) in ents {
            if a >= ncore || c >= ncore {
                continue; // a leaf: same block by construction
            }
            let (ba, pa) = self.blk(a);
            let (bc, pc) = self.blk(c);
            if ba == bc {
                continue;
            }
            if ba == gblk {
                gmask[pa] = true;
            } else if bc == gblk {
                gmask[pc] = true;
            } else if ba == bc + 1 {
                eact[bc][pa] = true;
            } else if bc == ba + 1 {
                eact[ba][pc] = true;
            } else {
                return Err(QpError(format!(
                    "structured: entry couples blocks {ba} and {bc}"
                )));
            }
        }
        let gact: Vec<usize> = (0..ng).filter(|&i| gmask[i]).collect();
        let mut ginv = vec![usize::MAX; ng];
        for (a, &p) in gact.iter().enumerate() {
            ginv[p] = a;
        }
        let mut erow = Vec::new();
        let mut erp = vec![0usize];
        let mut einv: Vec<Vec<usize>> = Vec::new();
        for ea in &eact {
            let mut inv = vec![usize::MAX; ea.len()];
            for (p, &on) in ea.iter().enumerate() {
                if on {
                    inv[p] = erow.len() - erp[erp.len() - 1];
                    erow.push(p);
                }
            }
            erp.push(erow.len());
            einv.push(inv);
        }
        (self.gact, self.ginv) = (gact, ginv);
        (self.erow, self.erp, self.einv) = (erow, erp, einv);
        Ok(())
    }

    /// The storage offsets: the diagonal blocks, E_k, G_k, then the leaf pivots
    /// and the leaf–core entries.
    fn offsets(&mut self) -> Result<(), QpError> {
        let nb = self.nb;
        let (boff, erp) = (&self.boff, &self.erp);
        let mut doff = Vec::with_capacity(nb + 1);
        let mut o = 0;
        for k in 0..=nb {
            doff.push(o);
            let s = boff[k + 1] - boff[k];
            o += s * s;
        }
        let mut eoff = Vec::with_capacity(nb);
        for k in 0..nb.saturating_sub(1) {
            eoff.push(o);
            o += (erp[k + 1] - erp[k]) * (boff[k + 1] - boff[k]);
        }
        let mut goff = Vec::with_capacity(nb);
        for k in 0..nb {
            goff.push(o);
            o += self.gact.len() * (boff[k + 1] - boff[k]);
        }
        // leaf storage after the blocks: pivots, then the leaf–core entries
        let ld_off = o;
        let lo_off = ld_off + (self.lptr.len() - 1);
        let total = lo_off + self.lnbr.len();
        if total >= u32::MAX as usize {
            return Err(QpError("structured: problem too large".into()));
        }
        (self.doff, self.eoff, self.goff) = (doff, eoff, goff);
        (self.ld_off, self.lo_off, self.total) = (ld_off, lo_off, total);
        Ok(())
    }

    /// The storage location of the KKT entry (a, c) (KKT positions), or
    /// `usize::MAX` when the structure has none (two distinct leaves, or a leaf
    /// and a non-neighbour).
    pub(super) fn dest(&self, a: usize, c: usize) -> usize {
        let (ncore, ld_off, lo_off) = (self.ncore, self.ld_off, self.lo_off);
        let (lptr, lnbr) = (&self.lptr, &self.lnbr);
        let (doff, goff, eoff) = (&self.doff, &self.goff, &self.eoff);
        let gblk = self.nb;
        if a >= ncore || c >= ncore {
            let (l, o) = if a >= ncore {
                (a - ncore, c)
            } else {
                (c - ncore, a)
            };
            if o >= ncore {
                // a leaf's own pivot (two distinct leaves are never coupled)
                return if o - ncore == l {
                    ld_off + l
                } else {
                    usize::MAX
                };
            }
            return match lnbr[lptr[l]..lptr[l + 1]].binary_search(&o) {
                Ok(i) => lo_off + lptr[l] + i,
                Err(_) => usize::MAX,
            };
        }
        let (ba, pa) = self.blk(a);
        let (bc, pc) = self.blk(c);
        let bs = |k: usize| self.bs(k);
        if ba == bc {
            let (r, cc) = if pa >= pc { (pa, pc) } else { (pc, pa) };
            doff[ba] + cc * bs(ba) + r
        } else if ba == gblk {
            goff[bc] + self.ginv[pa] * bs(bc) + pc
        } else if bc == gblk {
            goff[ba] + self.ginv[pc] * bs(ba) + pa
        } else if ba == bc + 1 {
            eoff[bc] + self.einv[bc][pa] * bs(bc) + pc
        } else {
            eoff[ba] + self.einv[ba][pc] * bs(ba) + pa
        }
    }
}
