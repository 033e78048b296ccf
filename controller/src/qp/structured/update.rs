//! The in-place update: when only a few inequality entries of A moved, only
//! they (and rows whose norm drifted) are rescaled.

use super::StructuredQp;
use super::data::finite_or_zero;
use super::equilibration::{SCALE_MAX, SCALE_MIN, norm_holds};
use crate::qp::{QpData, QpError};

/// The in-place update's map and scratch: the changed nonzeros of A, the
/// columns and rows they touch (and marks for them), and the positions of each
/// nonzero of A in the row-wise copies (`u32::MAX`: none).
#[derive(Debug, Clone)]
pub(super) struct UpdateMap {
    pub(super) chg: Vec<u32>,
    pub(super) chg_cols: Vec<u32>,
    pub(super) chg_rows: Vec<u32>,
    /// Rows that the last in-place update re-equilibrated, with their old E_r.
    pub(super) resc_rows: Vec<(u32, f64)>,
    pub(super) mark_col: Vec<bool>,
    pub(super) mark_row: Vec<bool>,
    pub(super) ai_pos: Vec<u32>,
    pub(super) ar_pos: Vec<u32>,
    /// Largest |ΔA_ij λ_i| over the entries that the last in-place update moved,
    /// at the last point, in the scaling but for the cost scale c (0 after a
    /// full update): a lower estimate of how far that update moved the last
    /// point's dual residual.
    pub(super) moved_dual: f64,
}

impl StructuredQp {
    /// [`QpSolver::update`](crate::qp::QpSolver::update): in place when
    /// [`StructuredQp::update_in_place`] allows it, else a full rescaling.
    pub(super) fn update_data(&mut self, data: &QpData) -> Result<(), QpError> {
        if data.q.len() != self.data.q.len()
            || data.b.len() != self.data.b.len()
            || data.a.nzval.len() != self.data.a_nzval.len()
        {
            return Err(QpError("structured: data size changed".into()));
        }
        self.given.c = finite_or_zero(data.obj_offset);
        self.given.b.copy_from_slice(&data.b);
        self.upd.moved_dual = 0.0;
        if self.update_in_place(data) {
            self.stats.in_place_updates += 1;
        } else {
            self.given.q.copy_from_slice(&data.q);
            self.given.a.copy_from_slice(&data.a.nzval);
            self.rescale();
        }
        Ok(())
    }

    /// The update when only a few inequality entries of A moved (an SQP
    /// iteration re-linearises the avoidance rows; q and the dynamics stay): if
    /// q is unchanged, at most a quarter of A's nonzeros changed, none in an
    /// equality row, and the column norms of the columns and rows they touch
    /// still pass the test of [`StructuredQp::scaling_holds`], only those
    /// entries are rescaled, with their row-wise copies and barrier pairs; `b`
    /// is rescaled whole. Everything else (D, E, c, P, the base matrix) is then
    /// what [`StructuredQp::rescale`] would compute, bit for bit.
    ///
    /// A moved row whose norm fails the test is re-equilibrated alone: its E_r
    /// is set so that the row's norm is again the one of the last full
    /// equilibration (within the factors' bounds), all its entries are
    /// rescaled, and the columns it enters must then pass the test. D, c, P and
    /// the base matrix stay, so only the scaling of those rows differs from what
    /// a full update would compute: rows whose norms swing by large factors
    /// (products of keep-in rows along a region's edge) keep the cheap path.
    ///
    /// Returns `false`, having changed nothing but the marks' scratch, when the
    /// full update must run.
    fn update_in_place(&mut self, data: &QpData) -> bool {
        if !self.find_changes(data) || !self.changes_keep_scaling(&data.a.nzval) {
            return false;
        }
        self.apply_changes(&data.a.nzval);
        true
    }

    /// The changed nonzeros of A and the columns and rows they touch (marked);
    /// `false` (marks cleared) when q moved, too many entries moved or one
    /// moved in an equality row.
    fn find_changes(&mut self, data: &QpData) -> bool {
        if !self.scale.scaled
            || self
                .given
                .q
                .iter()
                .zip(&data.q)
                .any(|(a, b)| a.to_bits() != b.to_bits())
        {
            return false;
        }
        self.upd.chg.clear();
        for (t, (a, b)) in self.given.a.iter().zip(&data.a.nzval).enumerate() {
            if a.to_bits() != b.to_bits() {
                self.upd.chg.push(t as u32);
            }
        }
        if self.upd.chg.len() > self.given.a.len() / 4 {
            return false;
        }
        self.upd.chg_cols.clear();
        self.upd.chg_rows.clear();
        for &t in &self.upd.chg {
            let (j, r) = (
                self.data.a_col[t as usize] as usize,
                self.data.a_rowval[t as usize] as usize,
            );
            if r < self.me {
                // the equalities live in the base matrix and the Riccati plan
                self.clear_marks();
                return false;
            }
            if !self.upd.mark_col[j] {
                self.upd.mark_col[j] = true;
                self.upd.chg_cols.push(j as u32);
            }
            if !self.upd.mark_row[r] {
                self.upd.mark_row[r] = true;
                self.upd.chg_rows.push(r as u32);
            }
        }
        true
    }

    /// The scaling test of [`StructuredQp::scaling_holds`] on the touched rows and
    /// columns, with the rows whose norm drifted re-equilibrated alone; `false`
    /// (those rows' E_r restored) when the full update must run. Clears the marks.
    fn changes_keep_scaling(&mut self, a_new: &[f64]) -> bool {
        // The test of `scaling_holds`, on the new norms of the touched rows and
        // columns. A moved row whose norm drifted is first re-equilibrated alone
        // (its E_r brought back to the norm of the last full equilibration); the
        // columns it enters are then tested with the new E_r.
        self.upd.resc_rows.clear();
        let mut holds = true;
        for &r in &self.upd.chg_rows {
            let r = r as usize;
            let mut v = 0.0f64;
            for e in self.data.ar_ptr[r]..self.data.ar_ptr[r + 1] {
                let (t, j) = (self.data.ar_nz[e] as usize, self.data.ar_col[e] as usize);
                v = v.max((a_new[t] * self.scale.esc[r] * self.scale.dsc[j]).abs());
            }
            if norm_holds(v, self.scale.ref_e[r]) {
                continue;
            }
            let e_new = self.scale.esc[r] * self.scale.ref_e[r] / v;
            if !(v > 0.0 && e_new.is_finite() && (SCALE_MIN..=SCALE_MAX).contains(&e_new)) {
                holds = false;
                break;
            }
            self.upd.resc_rows.push((r as u32, self.scale.esc[r]));
            self.scale.esc[r] = e_new;
            for e in self.data.ar_ptr[r]..self.data.ar_ptr[r + 1] {
                let j = self.data.ar_col[e] as usize;
                if !self.upd.mark_col[j] {
                    self.upd.mark_col[j] = true;
                    self.upd.chg_cols.push(j as u32);
                }
            }
        }
        holds = holds
            && self.upd.chg_cols.iter().all(|&j| {
                let j = j as usize;
                let mut v = self.scale.pnorm_d[j];
                for t in self.data.a_colptr[j]..self.data.a_colptr[j + 1] {
                    v = v.max(
                        (a_new[t]
                            * self.scale.esc[self.data.a_rowval[t] as usize]
                            * self.scale.dsc[j])
                            .abs(),
                    );
                }
                norm_holds(v, self.scale.ref_d[j])
            });
        self.clear_marks();
        if !holds {
            for &(r, e) in &self.upd.resc_rows {
                self.scale.esc[r as usize] = e;
            }
            return false;
        }
        true
    }

    /// Rescales the changed entries (and the other entries of the re-equilibrated
    /// rows), their row-wise copies and barrier pairs, and b; records what the
    /// move does to the factorisation of the last guess.
    fn apply_changes(&mut self, a_new: &[f64]) {
        // the other entries of the re-equilibrated rows are rescaled below too
        for &(r, _) in &self.upd.resc_rows {
            let r = r as usize;
            for e in self.data.ar_ptr[r]..self.data.ar_ptr[r + 1] {
                let t = self.data.ar_nz[e];
                if a_new[t as usize].to_bits() == self.given.a[t as usize].to_bits() {
                    self.upd.chg.push(t);
                }
            }
        }
        self.stats.rows_rescaled += self.upd.resc_rows.len() as u64;
        for &t in &self.upd.chg {
            let t = t as usize;
            let (j, r) = (self.data.a_col[t] as usize, self.data.a_rowval[t] as usize);
            // a moved row inside the factorised guess changes its matrix (only in
            // the blocks it enters, for the partial refactorisation); one outside it
            // changes the matrix by its weight AS_W_OFF only
            if self.aset.fact_act[r - self.me] {
                if self.partial_possible() {
                    let k = self.asm.row_redo[r - self.me];
                    self.aset.fact_stale = Some(self.aset.fact_stale.map_or(k, |s| s.max(k)));
                    // the last residuals no longer hold at the guess's rows
                    self.aset.res_carry = false;
                } else {
                    self.aset.fact_valid = false;
                }
            }
            // the last point's dual residual moves by (ΔA)ᵀλ (scaled, but for c)
            let dl =
                ((a_new[t] - self.given.a[t]) * self.scale.dsc[j] * self.warm.lam[r - self.me])
                    .abs();
            self.upd.moved_dual = self.upd.moved_dual.max(dl);
            self.given.a[t] = a_new[t];
            let v = self.given.a[t] * self.scale.esc[r] * self.scale.dsc[j];
            self.data.a_nzval[t] = v;
            if let Some(p) = self.data.ai_val.get_mut(self.upd.ai_pos[t] as usize) {
                *p = v;
            }
            if let Some(p) = self.data.ar_val.get_mut(self.upd.ar_pos[t] as usize) {
                *p = v;
            }
        }
        self.asm
            .pairs
            .refresh_some(&self.data.a_nzval, &self.upd.chg);
        self.asm
            .pairs_def
            .refresh_some(&self.data.a_nzval, &self.upd.chg);
        for (bi, (&b0, &e)) in self
            .data
            .b
            .iter_mut()
            .zip(self.given.b.iter().zip(&self.scale.esc))
        {
            *bi = b0 * e;
        }
    }

    /// Clears the marks of [`StructuredQp::update_in_place`].
    fn clear_marks(&mut self) {
        for &j in &self.upd.chg_cols {
            self.upd.mark_col[j as usize] = false;
        }
        for &r in &self.upd.chg_rows {
            self.upd.mark_row[r as usize] = false;
        }
    }
}
