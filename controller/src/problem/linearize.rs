//! Convexification about a plan: every avoidance penalty's rows of A and b
//! rewritten from the linearisation at the plan's outputs
//! ([`Problem::linearize`]), and the test whether all of them are strictly
//! inactive at a QP point ([`Problem::penalty_inactive`]).

use super::{Plan, PointRows, Problem, RowH, Slot, SlotRows, StaticRegion, has_sign_row};
use crate::penalty::KeepOut;

impl Problem {
    /// Linearises every avoidance penalty about `plan` and writes the rows of A and b.
    pub fn linearize(&mut self, plan: &Plan, sensed: &[Option<KeepOut>]) {
        let d = self.d();
        let n = self.design.horizon;
        let mut yeq = [0.0; 3];
        for (oi, &o) in self.outputs.iter().enumerate() {
            yeq[oi] = self.design.y_eq[o];
        }
        let mut g = std::mem::take(&mut self.scratch_g);
        let mut gr = std::mem::take(&mut self.scratch_gr);
        for p in 0..n + 2 {
            let mut y = [0.0; 3];
            self.point_output(plan, p, &mut y);
            for si in 0..self.slots.len() {
                let mut grad = [0.0; 3];
                match self.slots[si] {
                    Slot::Static(i) => match &self.statics[i] {
                        StaticRegion::Out(ko, _) => {
                            let gv = ko.eval(&y, d, &mut grad);
                            self.write_out(p, si, None, gv, &grad, &y, &yeq);
                        }
                        StaticRegion::In(ki, _) => {
                            let ne = ki.es.len();
                            if g.len() < ne {
                                g.resize(ne, 0.0);
                                gr.resize(ne, [0.0; 3]);
                            }
                            ki.eval(&y, d, &mut g[..ne], &mut gr[..ne]);
                            self.write_keep_in(p, si, &g[..ne], &gr[..ne], &y, &yeq);
                        }
                    },
                    Slot::Sensed(j) => match sensed.get(j).copied().flatten() {
                        Some(ko) => {
                            let gv = ko.eval(&y, d, &mut grad);
                            self.write_out(p, si, None, gv, &grad, &y, &yeq);
                        }
                        None => self.write_vacant(p, si),
                    },
                }
            }
            self.write_clearance(p, &y, &yeq);
        }
        self.scratch_g = g;
        self.scratch_gr = gr;
    }

    /// Writes the rows of a keep-in union at point p from the values `g` and
    /// gradients `gr` of its ne = `g.len()` ellipsoid functions at ȳ: the rows
    /// w_e ≥ ĝ_e, and σ ≥ Σ c_e w_e − (ne−1)Π ā (the product rule about
    /// ā_e = max(0, g_e)), normalised by the largest c_e (at least 1).
    fn write_keep_in(
        &mut self,
        p: usize,
        si: usize,
        g: &[f64],
        gr: &[[f64; 3]],
        y: &[f64; 3],
        yeq: &[f64; 3],
    ) {
        let ne = g.len();
        for e in 0..ne {
            self.write_out(p, si, Some(e), g[e], &gr[e], y, yeq);
        }
        // σ ≥ Σ c_i w_i − (n−1)Π ā
        let prod: f64 = g[..ne].iter().map(|v| v.max(0.0)).product();
        let SlotRows::In {
            sig_row,
            h_w,
            h_sig,
            ..
        } = &self.points[p].slots[si]
        else {
            return;
        };
        let mut cmax: f64 = 1.0;
        let mut cs = [0.0; 4];
        for e in 0..ne.min(4) {
            let mut c = 1.0;
            for f in 0..ne {
                if f != e {
                    c *= g[f].max(0.0);
                }
            }
            cs[e] = c;
            cmax = cmax.max(c);
        }
        for e in 0..ne.min(4) {
            self.qp.a.nzval[self.a_pos[h_w[e]]] = cs[e] / cmax;
        }
        self.qp.a.nzval[self.a_pos[*h_sig]] = -1.0 / cmax;
        self.qp.b[*sig_row] = (ne as f64 - 1.0) * prod / cmax;
    }

    /// A vacant sensed slot at point p: 0·y − σ ≤ β. With the sign row σ ≥ 0
    /// (ε = 1) β = 0. Without it (ε = 2, σ priced μσ²) β = 1: σ = 0 still, but the
    /// row is slack at the optimum instead of active with a zero multiplier, a
    /// degenerate pair that slows the interior point's last iterations.
    fn write_vacant(&mut self, p: usize, si: usize) {
        let SlotRows::Out(rh) = &self.points[p].slots[si] else {
            return;
        };
        for &h in &rh.h_y {
            self.qp.a.nzval[self.a_pos[h]] = 0.0;
        }
        self.qp.a.nzval[self.a_pos[rh.h_s]] = -1.0;
        self.qp.b[rh.row] = if has_sign_row(self.eps2, self.sensed_mu) {
            0.0
        } else {
            1.0
        };
    }

    /// Writes the row ∇gᵀy(z) − s ≤ ∇gᵀȳ − g(ȳ) (normalised).
    fn write_out(
        &mut self,
        p: usize,
        si: usize,
        sub: Option<usize>,
        gv: f64,
        grad: &[f64; 3],
        ybar: &[f64; 3],
        yeq: &[f64; 3],
    ) {
        let d = self.d();
        let pr = &self.points[p];
        let rh = match (&pr.slots[si], sub) {
            (SlotRows::Out(rh), None) => rh,
            (SlotRows::In { w, .. }, Some(e)) => &w[e],
            _ => return,
        };
        let mut f: f64 = 1.0;
        for l in &pr.lmap {
            let c: f64 = (0..d).map(|o| grad[o] * l[o]).sum();
            f = f.max(c.abs());
        }
        let mut rhs = -gv;
        for o in 0..d {
            rhs += grad[o] * (ybar[o] - yeq[o]);
        }
        for (h, l) in rh.h_y.iter().zip(&pr.lmap) {
            let c: f64 = (0..d).map(|o| grad[o] * l[o]).sum();
            self.qp.a.nzval[self.a_pos[*h]] = c / f;
        }
        self.qp.a.nzval[self.a_pos[rh.h_s]] = -1.0 / f;
        self.qp.b[rh.row] = rhs / f;
    }

    /// Whether every linearised avoidance row is *strictly* inactive at the QP
    /// point `z`: its value (without the slack) is below −`delta` (rows are
    /// normalised, |∂/∂y| ≤ 1). For a keep-in slot the σ row is evaluated at the
    /// smallest feasible w_i = max(0, ĝ_i), or holds when every ĝ_i with a
    /// nonzero weight is below −`delta` and b ≥ 0. Vacant sensed slots (0·y − σ ≤ 0)
    /// carry no penalty and are skipped. Every hard-clearance row must be
    /// strictly inactive too (its vacant rows are). When this holds, the convexified
    /// penalty of the QP is identically zero in a neighbourhood of `z`.
    pub fn penalty_inactive(&self, z: &[f64], delta: f64) -> bool {
        let a = &self.qp.a.nzval;
        let b = &self.qp.b;
        let val = |pr: &PointRows, rh: &RowH| -> (f64, bool) {
            let mut v = -b[rh.row];
            let mut any = b[rh.row] != 0.0;
            for (h, &col) in rh.h_y.iter().zip(&pr.cols) {
                let c = a[self.a_pos[*h]];
                any |= c != 0.0;
                v += c * z.get(col).copied().unwrap_or(f64::NAN);
            }
            (v, any)
        };
        for pr in &self.points {
            for slot in &pr.slots {
                let v = match slot {
                    SlotRows::Out(rh) => match val(pr, rh) {
                        (_, false) => continue,
                        (v, true) => v,
                    },
                    SlotRows::In {
                        w, sig_row, h_w, ..
                    } => {
                        // φ(z) = Σ c_i max(0, ĝ_i(z)) − b with c_i ≥ 0: zero near z
                        // also when every weighted ĝ_i is strictly negative and b ≥ 0.
                        let mut v = -b[*sig_row];
                        let mut all_neg = true;
                        for (rh, h) in w.iter().zip(h_w) {
                            let c = a[self.a_pos[*h]];
                            let g = val(pr, rh).0;
                            if c != 0.0 {
                                all_neg &= g < -delta;
                            }
                            v += c * g.max(0.0);
                        }
                        if all_neg && b[*sig_row] >= 0.0 {
                            continue;
                        }
                        v
                    }
                };
                if v.is_nan() || v >= -delta {
                    return false;
                }
            }
            // a clearance row active at z: the QP's minimum may be held by it
            for rh in &pr.clear {
                let v = val(pr, rh).0;
                if v.is_nan() || v >= -delta {
                    return false;
                }
            }
        }
        true
    }
}
