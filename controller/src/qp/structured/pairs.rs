//! The inequality rows' contributions A_Iᵀ W A_I to the KKT matrix, grouped by
//! destination.

/// One contribution w_r · a\[nz1\] · a\[nz2\] of an inequality row to the KKT matrix.
#[derive(Debug, Clone, Copy)]
pub(super) struct Pair {
    pub(super) dest: u32,
    pub(super) row: u32,
    pub(super) nz1: u32,
    pub(super) nz2: u32,
}

/// The inequality contributions A_Iᵀ W A_I grouped by KKT destination: entry g
/// receives Σ_t w\[row_t\]·coef_t over t in ptr\[g\]..ptr\[g+1\], where
/// coef_t = a\[nz1_t\]·a\[nz2_t\] is refreshed whenever A changes (so one
/// assembly reads one weight and one coefficient per pair and writes each
/// destination once).
#[derive(Debug, Clone, Default)]
pub(super) struct PairGroups {
    /// The pairs of each nonzero of A (CSR over the nonzeros: indices into `nz`
    /// and `coef`), for [`PairGroups::refresh_some`].
    pub(super) by_nz_ptr: Vec<u32>,
    pub(super) by_nz: Vec<u32>,
    pub(super) dest: Vec<u32>,
    pub(super) ptr: Vec<u32>,
    pub(super) row: Vec<u32>,
    pub(super) nz: Vec<(u32, u32)>,
    pub(super) coef: Vec<f64>,
    /// The groups of each owner of their destination ([`BlockLdl::owner`](super::block_ldl::BlockLdl::owner)),
    /// `optr[o]..optr[o + 1]` (nb + 2 entries; empty when not set).
    pub(super) optr: Vec<u32>,
}

impl PairGroups {
    /// Groups pairs sorted by destination (`nnz`: the number of nonzeros of A).
    pub(super) fn new(pairs: &[Pair], nnz: usize) -> PairGroups {
        let mut g = PairGroups::default();
        g.ptr.push(0);
        for (t, p) in pairs.iter().enumerate() {
            if g.dest.last() != Some(&p.dest) {
                if t > 0 {
                    g.ptr.push(t as u32);
                }
                g.dest.push(p.dest);
            }
            g.row.push(p.row);
            g.nz.push((p.nz1, p.nz2));
        }
        if !pairs.is_empty() {
            g.ptr.push(pairs.len() as u32);
        }
        g.coef = vec![0.0; pairs.len()];
        let mut cnt = vec![0u32; nnz + 1];
        for &(i, j) in &g.nz {
            cnt[i as usize + 1] += 1;
            if j != i {
                cnt[j as usize + 1] += 1;
            }
        }
        for t in 0..nnz {
            cnt[t + 1] += cnt[t];
        }
        let mut next = cnt.clone();
        g.by_nz = vec![0; cnt[nnz] as usize];
        for (c, &(i, j)) in g.nz.iter().enumerate() {
            let both = [i, j];
            for &t in if j != i { &both[..] } else { &both[..1] } {
                let at = &mut next[t as usize];
                g.by_nz[*at as usize] = c as u32;
                *at += 1;
            }
        }
        g.by_nz_ptr = cnt;
        g
    }

    /// [`PairGroups::refresh`] of the pairs that hold one of the nonzeros `changed`.
    pub(super) fn refresh_some(&mut self, a: &[f64], changed: &[u32]) {
        for &t in changed {
            let (lo, hi) = (self.by_nz_ptr[t as usize], self.by_nz_ptr[t as usize + 1]);
            for &c in &self.by_nz[lo as usize..hi as usize] {
                let (i, j) = self.nz[c as usize];
                self.coef[c as usize] = a[i as usize] * a[j as usize];
            }
        }
    }

    /// coef_t ← a\[nz1_t\]·a\[nz2_t\].
    pub(super) fn refresh(&mut self, a: &[f64]) {
        for (c, &(i, j)) in self.coef.iter_mut().zip(&self.nz) {
            *c = a[i as usize] * a[j as usize];
        }
    }

    /// m\[dest_g\] += Σ_t w\[row_t\]·coef_t.
    pub(super) fn add_to(&self, m: &mut [f64], w: &[f64]) {
        self.add_groups(m, w, 0..self.dest.len());
    }

    /// [`PairGroups::add_to`] of the groups `gs` only.
    pub(super) fn add_groups(&self, m: &mut [f64], w: &[f64], gs: std::ops::Range<usize>) {
        for (g, &d) in self.dest[gs.clone()].iter().enumerate() {
            let g = gs.start + g;
            let (lo, hi) = (self.ptr[g] as usize, self.ptr[g + 1] as usize);
            let mut acc = 0.0;
            for (&r, &c) in self.row[lo..hi].iter().zip(&self.coef[lo..hi]) {
                acc += w[r as usize] * c;
            }
            m[d as usize] += acc;
        }
    }
}
