//! The residuals of an iterate, the duality gap and the dual objective.

use super::StructuredQp;
use super::dense::inf_norm;

/// The residuals and objectives of an iterate, with the norms the tests use.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Residuals {
    /// Largest row-wise relative primal residual.
    pub(super) pres: f64,
    /// ‖r_d‖∞, and the scale the dual test measures it against.
    pub(super) dres: f64,
    pub(super) dscale: f64,
    pub(super) pobj: f64,
    /// The corrected dual objective d̃ = −½zᵀPz − bᵀ(y, λ) + r_dᵀz
    /// (`docs/structured-qp.md`: the gap test's and the value bound's).
    pub(super) dobj: f64,
    /// bᵀ(y, λ) and ‖Aᵀ(y, λ)‖∞.
    pub(super) by: f64,
    pub(super) aty_norm: f64,
}

/// The residual vectors at the current point and the products they are formed
/// from.
#[derive(Debug, Clone)]
pub(super) struct Products {
    /// r_d = P z + q + Aᵀ(y, λ) and r_p = A z (+ s) − b.
    pub(super) rd: Vec<f64>,
    pub(super) rp: Vec<f64>,
    /// A z (all rows).
    pub(super) az: Vec<f64>,
    /// Whether `az` holds A z for the current z (set by the starting points and
    /// kept by each step, az += α A dz, so that the residuals need no product).
    pub(super) az_ok: bool,
    /// P z and Aᵀ(y, λ).
    pub(super) pz: Vec<f64>,
    pub(super) aty: Vec<f64>,
}

impl Products {
    /// Zeroed vectors for n variables and m rows.
    pub(super) fn new(n: usize, m: usize) -> Products {
        Products {
            rd: vec![0.0; n],
            rp: vec![0.0; m],
            az: vec![0.0; m],
            az_ok: false,
            pz: vec![0.0; n],
            aty: vec![0.0; n],
        }
    }
}

/// 1 + max(‖q‖∞, ‖P z‖∞, ‖Aᵀ(y, λ)‖∞): what the dual residual is measured against
/// (from ‖q‖∞ and ‖Aᵀ(y, λ)‖∞, which the caller has at hand).
pub(super) fn dual_scale(q_inf: f64, pz: &[f64], aty_inf: f64) -> f64 {
    1.0 + q_inf.max(inf_norm(pz)).max(aty_inf)
}

impl StructuredQp {
    /// Residuals at the current iterate (forming A z if `az` does not hold it,
    /// P z and Aᵀ(y, λ)).
    pub(super) fn residuals(&mut self) -> Residuals {
        let me = self.me;
        if !self.res.az_ok {
            self.data.a_mul(&self.it.z, &mut self.res.az);
            self.res.az_ok = true;
        }
        self.data.p_mul(&self.it.z, &mut self.res.pz);
        let tm = &mut self.work.tm;
        tm[..me].copy_from_slice(&self.it.y);
        tm[me..].copy_from_slice(&self.it.lam);
        self.data.at_mul(&self.work.tm, &mut self.res.aty);
        self.residuals_from_products()
    }

    /// The residuals from the products P z in `pz`, Aᵀ(y, λ) in `aty` and A z in
    /// `az`, which must be those of the current point: [`StructuredQp::residuals`]
    /// forms them first; the active-set start reuses them after a change of guess
    /// at the same point (see [`StructuredQp::flip_signs`]).
    pub(super) fn residuals_from_products(&mut self) -> Residuals {
        self.aset.res_carry = false;
        let mut zpz = 0.0;
        let mut qz = 0.0;
        let mut rdz = 0.0;
        for (((rd, p), (q, a)), z) in self
            .res
            .rd
            .iter_mut()
            .zip(&self.res.pz)
            .zip(self.data.q.iter().zip(&self.res.aty))
            .zip(&self.it.z)
        {
            *rd = p + q + a;
            zpz += z * p;
            qz += q * z;
            rdz += *rd * z;
        }
        let (by, prel) = self.primal_residuals();
        let aty_norm = inf_norm(&self.res.aty);
        Residuals {
            pres: prel,
            dres: inf_norm(&self.res.rd),
            dscale: dual_scale(self.data.q_inf, &self.res.pz, aty_norm),
            pobj: 0.5 * zpz + qz,
            dobj: -0.5 * zpz - by + rdz,
            by,
            aty_norm,
        }
    }

    /// r_p = A z (+ s) − b into `rp` from the A z in `az`; returns bᵀ(y, λ) and the
    /// largest row-wise relative primal residual.
    pub(super) fn primal_residuals(&mut self) -> (f64, f64) {
        let me = self.me;
        let az = &self.res.az;
        let mut by = 0.0;
        // Row-wise relative primal residual: a row with a large right-hand side (a
        // far bound, ~1e4 after scaling) must not loosen the test of the dynamics
        // rows, whose residual the controller's re-simulated plan accumulates.
        // |v| / den > prel ⇔ |v| > prel·den: divide only on a new maximum; and as
        // den ≥ 1, a row with |v| ≤ prel (most rows: an inactive one's is 0 in the
        // active-set start) needs no den at all.
        let mut prel = 0.0f64;
        let mut row = |v: f64, a: f64, b: f64| {
            let va = v.abs();
            if va > prel {
                let den = 1.0 + b.abs().max(a.abs());
                if va > prel * den {
                    prel = prel.max(va / den);
                }
            }
        };
        for ((rp, (&a, &b)), y) in self.res.rp[..me]
            .iter_mut()
            .zip(az[..me].iter().zip(&self.data.b[..me]))
            .zip(&self.it.y)
        {
            *rp = a - b;
            by += b * y;
            row(*rp, a, b);
        }
        for ((rp, (&a, &b)), (s, l)) in self.res.rp[me..]
            .iter_mut()
            .zip(az[me..].iter().zip(&self.data.b[me..]))
            .zip(self.it.s.iter().zip(&self.it.lam))
        {
            *rp = a + s - b;
            by += b * l;
            row(*rp, a, b);
        }
        (by, prel)
    }

    /// The residuals at the start of an active-set start that reuses the last
    /// factorisation (`docs/structured-qp.md`, "Reusing the last factorisation"), from those of the
    /// last solve's end point: only rows outside the guess moved, where λ = 0, and
    /// q, P are unchanged, so r_d = P z + q + Aᵀ(y, λ) and its norms are those of
    /// the last evaluation (z differs by the rounding of its unscaling); r_p and
    /// bᵀ(y, λ) are recomputed from the new A z and b.
    pub(super) fn residuals_carried(&mut self) -> Residuals {
        let last = self.aset.res_last;
        let (by, prel) = self.primal_residuals();
        Residuals {
            pres: prel,
            dobj: last.dobj + last.by - by,
            by,
            ..last
        }
    }

    /// ‖P z + q + Aᵀ(y, λ)‖∞ relative to 1 + the largest of ‖q‖∞, ‖P z‖∞, ‖Aᵀ(y, λ)‖∞
    /// (the dual test's measure) at the current point.
    pub(super) fn dual_residual_rel(&mut self) -> f64 {
        let me = self.me;
        let tm = &mut self.work.tm;
        tm[..me].copy_from_slice(&self.it.y);
        tm[me..].copy_from_slice(&self.it.lam);
        self.data.at_mul(&self.work.tm, &mut self.res.aty);
        self.data.p_mul(&self.it.z, &mut self.res.pz);
        let (pz, aty) = (&self.res.pz, &self.res.aty);
        let mut rd: f64 = 0.0;
        for ((p, q), a) in pz.iter().zip(&self.data.q).zip(aty) {
            rd = rd.max((p + q + a).abs());
        }
        let sc = dual_scale(self.data.q_inf, pz, inf_norm(aty));
        rd / sc
    }

    /// The duality gap at residuals `r`, absolute and relative to the whole cost,
    /// constant included (scaled like the objective).
    pub(super) fn gaps(&self, r: &Residuals) -> (f64, f64) {
        let gap = (r.pobj - r.dobj).abs();
        let c = self.scale.csc * self.given.c;
        (
            gap,
            gap / 1f64.max((r.pobj + c).abs().min((r.dobj + c).abs())),
        )
    }
}
