//! Ruiz equilibration of the KKT matrix, kept across updates while it still
//! equilibrates the new data.

use super::StructuredQp;
use super::dense::inf_norm;

/// Ruiz equilibration passes.
const RUIZ_ITERS: usize = 4;
/// Lower bound of the equilibration factors.
pub(super) const SCALE_MIN: f64 = 1e-4;
/// Upper bound of the equilibration factors.
pub(super) const SCALE_MAX: f64 = 1e4;
/// Column-norm drift (factor) up to which an update keeps the last equilibration.
const RESCALE_DRIFT: f64 = 2.0;

/// The Ruiz scaling: z = D z̃, rows scaled by E, cost by c.
#[derive(Debug, Clone)]
pub(super) struct Scaling {
    pub(super) dsc: Vec<f64>,
    pub(super) esc: Vec<f64>,
    pub(super) csc: f64,
    /// Column norms of the scaled KKT matrix (Ruiz work buffers).
    pub(super) nrm_d: Vec<f64>,
    pub(super) nrm_e: Vec<f64>,
    /// Column norms right after the last full equilibration (D, E columns).
    pub(super) ref_d: Vec<f64>,
    pub(super) ref_e: Vec<f64>,
    /// Whether D, E hold a full equilibration (set by the first update).
    pub(super) scaled: bool,
    /// Mean column norm of D P D for the current D (P never changes).
    pub(super) mean_p: f64,
    /// The column norms of D P D alone for the current D (the P part of `nrm_d`).
    pub(super) pnorm_d: Vec<f64>,
}

impl Scaling {
    /// The identity scaling for n variables and m rows (no equilibration yet).
    pub(super) fn new(n: usize, m: usize) -> Scaling {
        Scaling {
            dsc: vec![1.0; n],
            esc: vec![1.0; m],
            csc: 1.0,
            nrm_d: vec![0.0; n],
            nrm_e: vec![0.0; m],
            ref_d: vec![0.0; n],
            ref_e: vec![0.0; m],
            scaled: false,
            mean_p: 0.0,
            pnorm_d: vec![0.0; n],
        }
    }
}

impl StructuredQp {
    /// nrm_d ← max(nrm_d, column ∞-norms of D P D) (P symmetric, upper triangle stored).
    fn p_col_norms(&mut self) {
        for j in 0..self.n {
            for t in self.data.p_colptr[j]..self.data.p_colptr[j + 1] {
                let i = self.data.p_rowval[t] as usize;
                let v = (self.given.p[t] * self.scale.dsc[i] * self.scale.dsc[j]).abs();
                self.scale.nrm_d[j] = self.scale.nrm_d[j].max(v);
                self.scale.nrm_d[i] = self.scale.nrm_d[i].max(v);
            }
        }
    }

    /// nrm_d, nrm_e ← column ∞-norms of the scaled KKT matrix [DPD DAᵀE; EAD 0].
    fn kkt_col_norms(&mut self) {
        self.scale.nrm_d.fill(0.0);
        self.scale.nrm_e.fill(0.0);
        self.p_col_norms();
        for j in 0..self.n {
            for t in self.data.a_colptr[j]..self.data.a_colptr[j + 1] {
                let i = self.data.a_rowval[t] as usize;
                let v = (self.given.a[t] * self.scale.esc[i] * self.scale.dsc[j]).abs();
                self.scale.nrm_d[j] = self.scale.nrm_d[j].max(v);
                self.scale.nrm_e[i] = self.scale.nrm_e[i].max(v);
            }
        }
    }

    /// Whether the current D, E still equilibrate the new data: every column
    /// norm within a factor [`RESCALE_DRIFT`] of its value right after the
    /// last full equilibration (zero stays zero). Between SQP iterations and
    /// steps only the avoidance rows move, so this usually holds and saves the
    /// Ruiz passes; any other change triggers a full equilibration.
    fn scaling_holds(&mut self) -> bool {
        self.kkt_col_norms();
        self.scale
            .nrm_d
            .iter()
            .zip(&self.scale.ref_d)
            .all(|(a, b)| norm_holds(*a, *b))
            && self
                .scale
                .nrm_e
                .iter()
                .zip(&self.scale.ref_e)
                .all(|(a, b)| norm_holds(*a, *b))
    }

    /// Ruiz equilibration of the KKT matrix [P Aᵀ; A 0] (as in Clarabel and OSQP):
    /// D and E are refined [`RUIZ_ITERS`] times by the inverse square roots of the
    /// column norms, clamped to [1e-4, 1e4]; then the cost is scaled by
    /// c = 1 / max(mean column norm of D P D, ‖D q‖∞). The iteration works on
    /// (c D P D, c D q, E A D, E b); the weights here span 0.1 to 1e6, which an
    /// unscaled interior point crawls through. D and E are kept across updates
    /// while [`StructuredQp::scaling_holds`] (c is recomputed on every update);
    /// the warm-start point is kept unscaled.
    pub(super) fn rescale(&mut self) {
        self.aset.fact_valid = false;
        self.aset.res_carry = false;
        let n = self.n;
        let full = !(self.scale.scaled && self.scaling_holds());
        if full {
            self.scale.dsc.fill(1.0);
            self.scale.esc.fill(1.0);
            for _ in 0..RUIZ_ITERS {
                self.kkt_col_norms();
                for (d, &nv) in self.scale.dsc.iter_mut().zip(&self.scale.nrm_d) {
                    if nv > 0.0 && nv.is_finite() {
                        *d = (*d / nv.sqrt()).clamp(SCALE_MIN, SCALE_MAX);
                    }
                }
                for (e, &nv) in self.scale.esc.iter_mut().zip(&self.scale.nrm_e) {
                    if nv > 0.0 && nv.is_finite() {
                        *e = (*e / nv.sqrt()).clamp(SCALE_MIN, SCALE_MAX);
                    }
                }
            }
            self.kkt_col_norms();
            self.scale.ref_d.copy_from_slice(&self.scale.nrm_d);
            self.scale.ref_e.copy_from_slice(&self.scale.nrm_e);
            self.scale.nrm_d.fill(0.0);
            self.p_col_norms();
            self.scale.mean_p = self.scale.nrm_d.iter().sum::<f64>() / n.max(1) as f64;
            self.scale.pnorm_d.copy_from_slice(&self.scale.nrm_d);
            self.scale.scaled = true;
        }
        // cost scaling
        let mean_p = self.scale.mean_p;
        let q_inf = self
            .given
            .q
            .iter()
            .zip(&self.scale.dsc)
            .fold(0.0f64, |a, (q, d)| a.max((q * d).abs()));
        let cn = mean_p.max(q_inf);
        self.scale.csc = if cn > 0.0 && cn.is_finite() {
            (1.0 / cn).clamp(SCALE_MIN, SCALE_MAX)
        } else {
            1.0
        };
        let c = self.scale.csc;
        for j in 0..n {
            for t in self.data.p_colptr[j]..self.data.p_colptr[j + 1] {
                let i = self.data.p_rowval[t] as usize;
                self.data.p_nzval[t] = c * self.given.p[t] * self.scale.dsc[i] * self.scale.dsc[j];
            }
            for t in self.data.a_colptr[j]..self.data.a_colptr[j + 1] {
                let i = self.data.a_rowval[t] as usize;
                self.data.a_nzval[t] = self.given.a[t] * self.scale.esc[i] * self.scale.dsc[j];
            }
            self.data.q[j] = c * self.given.q[j] * self.scale.dsc[j];
        }
        self.data.q_inf = inf_norm(&self.data.q);
        for (bi, (&b0, &e)) in self
            .data
            .b
            .iter_mut()
            .zip(self.given.b.iter().zip(&self.scale.esc))
        {
            *bi = b0 * e;
        }
        if full || !self.asm.p_dest_unique {
            self.asm.base.fill(0.0);
            for &(d, r) in &self.asm.reg_dest {
                self.asm.base[d as usize] += r;
            }
            // A_E is constant within a solve: its entries live in the base matrix.
            for &(d, t) in &self.asm.eq_dest {
                self.asm.base[d as usize] += self.data.a_nzval[t as usize];
            }
            for (f, &d) in self.asm.base_fix.iter_mut().zip(&self.asm.p_dest) {
                *f = self.asm.base[d as usize];
            }
            for (t, &d) in self.asm.p_dest.iter().enumerate() {
                self.asm.base[d as usize] += self.data.p_nzval[t];
            }
            if let Some(plan) = &mut self.kkt.ldl.ric {
                plan.refresh_dynamics(&self.asm.base);
            }
        } else {
            // D and E kept: only the cost scale c moved, which touches P's entries
            // alone (the regularisation and A_E at the same places are kept in
            // `base_fix`), so the constant matrix is not rebuilt.
            for ((&d, &f), &p) in self
                .asm
                .p_dest
                .iter()
                .zip(&self.asm.base_fix)
                .zip(&self.data.p_nzval)
            {
                self.asm.base[d as usize] = f + p;
            }
        }
        self.asm.pairs.refresh(&self.data.a_nzval);
        self.asm.pairs_def.refresh(&self.data.a_nzval);
        for (v, &t) in self.data.ai_val.iter_mut().zip(&self.data.ai_nz) {
            *v = self.data.a_nzval[t as usize];
        }
        for (v, &t) in self.data.ar_val.iter_mut().zip(&self.data.ar_nz) {
            *v = self.data.a_nzval[t as usize];
        }
    }
}

/// Whether a column norm `now` is still equilibrated by the scaling that gave
/// `r` right after the last full equilibration: within a factor
/// [`RESCALE_DRIFT`] of it (zero stays zero).
pub(super) fn norm_holds(now: f64, r: f64) -> bool {
    if r == 0.0 {
        now == 0.0
    } else {
        now.is_finite() && now <= RESCALE_DRIFT * r && now * RESCALE_DRIFT >= r
    }
}
