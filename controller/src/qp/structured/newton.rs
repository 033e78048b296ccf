//! The Newton step of the interior-point method: the right-hand side of the
//! reduced KKT system and the recovery of (ds, dλ) from its solution.

use super::StructuredQp;

/// A Newton direction, and the predictor's (ds, dλ) kept for the corrector.
#[derive(Debug, Clone)]
pub(super) struct Direction {
    pub(super) dz: Vec<f64>,
    pub(super) dy: Vec<f64>,
    pub(super) dl: Vec<f64>,
    pub(super) ds: Vec<f64>,
    pub(super) dsa: Vec<f64>,
    pub(super) dla: Vec<f64>,
}

impl Direction {
    /// Zeroed vectors for n variables, `me` equality and `mi` inequality rows.
    pub(super) fn zeros(n: usize, me: usize, mi: usize) -> Direction {
        Direction {
            dz: vec![0.0; n],
            dy: vec![0.0; me],
            dl: vec![0.0; mi],
            ds: vec![0.0; mi],
            dsa: vec![0.0; mi],
            dla: vec![0.0; mi],
        }
    }
}

/// The barrier weights, the complementarity residual, the right-hand sides
/// and scratch of the Newton step.
#[derive(Debug, Clone)]
pub(super) struct Work {
    /// Barrier weights W = λ ⊘ s (per inequality row).
    pub(super) w: Vec<f64>,
    /// 1 / s of the current iterate (one division per row and iteration; the
    /// right-hand sides and the recovery multiply by it).
    pub(super) sinv: Vec<f64>,
    /// The complementarity residual r_c.
    pub(super) rc: Vec<f64>,
    pub(super) rhs_z: Vec<f64>,
    pub(super) rhs_y: Vec<f64>,
    /// Scratch over the variables (two) and over all rows.
    pub(super) tz: Vec<f64>,
    pub(super) ty: Vec<f64>,
    pub(super) tm: Vec<f64>,
}

impl Work {
    /// Zeroed vectors for n variables, `me` equality and `mi` inequality rows.
    pub(super) fn zeros(n: usize, me: usize, mi: usize) -> Work {
        Work {
            w: vec![0.0; mi],
            sinv: vec![0.0; mi],
            rc: vec![0.0; mi],
            rhs_z: vec![0.0; n],
            rhs_y: vec![0.0; me],
            tz: vec![0.0; n],
            ty: vec![0.0; me],
            tm: vec![0.0; me + mi],
        }
    }
}

impl StructuredQp {
    /// dλ and ds from dz for a given r_c (stored in `rc`; r_c ⊘ s as r_c ∘ `sinv`);
    /// leaves A_I dz in `tm[me..]`.
    pub(super) fn recover(&mut self) {
        let me = self.me;
        self.data.ai_mul(&self.dir.dz, &mut self.work.tm[me..]);
        for ((((ds, dl), (adz, ri)), w), (rc, si)) in self
            .dir
            .ds
            .iter_mut()
            .zip(self.dir.dl.iter_mut())
            .zip(self.work.tm[me..].iter().zip(&self.res.rp[me..]))
            .zip(&self.work.w)
            .zip(self.work.rc.iter().zip(&self.work.sinv))
        {
            *ds = -ri - adz;
            *dl = w * (adz + ri) - rc * si;
        }
    }

    /// rhs_z = −r_d − A_Iᵀ(W r_i − r_c ⊘ s), rhs_y = −r_e.
    pub(super) fn build_rhs(&mut self) {
        let me = self.me;
        for ((t, (w, rp)), (rc, si)) in self.work.tm[me..]
            .iter_mut()
            .zip(self.work.w.iter().zip(&self.res.rp[me..]))
            .zip(self.work.rc.iter().zip(&self.work.sinv))
        {
            *t = w * rp - rc * si;
        }
        self.data.ait_mul(&self.work.tm[me..], &mut self.work.tz);
        self.rhs_from();
    }

    /// rhs_z = −r_d − t, rhs_y = −r_e, for t = A_Iᵀ(W r_i − r_c ⊘ s) in `tz`.
    pub(super) fn rhs_from(&mut self) {
        for ((h, rd), t) in self
            .work
            .rhs_z
            .iter_mut()
            .zip(&self.res.rd)
            .zip(&self.work.tz)
        {
            *h = -rd - t;
        }
        for (h, rp) in self.work.rhs_y.iter_mut().zip(&self.res.rp[..self.me]) {
            *h = -rp;
        }
    }
}
