//! The true cost V_N of a plan ([`Problem::cost`]), its predicted outputs and
//! the simulation of the prediction model.

use super::{CostParts, Plan, Problem, Slot, StaticRegion};
use crate::design::TerminalKind;
use crate::penalty::{KeepOut, pow_eps};

/// vᵀ M v for a square M of v's size (column-major; the sum runs column by
/// column, over slices). NaN for a size mismatch.
pub(super) fn quad(m: &nalgebra::DMatrix<f64>, v: &[f64]) -> f64 {
    let n = v.len();
    if m.nrows() != n || m.ncols() != n {
        return f64::NAN;
    }
    m.as_slice()
        .chunks_exact(n.max(1))
        .zip(v)
        .map(|(col, &vj)| vj * col.iter().zip(v).map(|(a, b)| a * b).sum::<f64>())
        .sum()
}

/// out = a − b, entry by entry.
fn deviation(a: &[f64], b: &[f64], out: &mut [f64]) {
    for ((o, x), y) in out.iter_mut().zip(a).zip(b) {
        *o = x - y;
    }
}

/// The diagonal of a square matrix whose off-diagonal entries are all exactly zero.
pub(super) fn diagonal_of(m: &nalgebra::DMatrix<f64>) -> Option<Vec<f64>> {
    let n = m.nrows();
    if m.ncols() != n {
        return None;
    }
    let off_zero = (0..n).all(|j| (0..n).all(|i| i == j || m[(i, j)] == 0.0));
    off_zero.then(|| (0..n).map(|i| m[(i, i)]).collect())
}

/// vᵀ M v as [`quad`], from M's diagonal `diag` when M is diagonal: the same sum,
/// term for term (v_j (m_jj v_j) in column order), without the zero products.
pub(super) fn quad_w(m: &nalgebra::DMatrix<f64>, diag: Option<&[f64]>, v: &[f64]) -> f64 {
    match diag {
        Some(dg) if dg.len() == v.len() => dg.iter().zip(v).map(|(&a, &x)| x * (a * x)).sum(),
        _ => quad(m, v),
    }
}

impl Problem {
    /// Simulates the prediction model from x(0) = `plan.x[..nx]` with `plan.u`.
    pub fn simulate(&self, plan: &mut Plan) {
        let d = &self.design;
        let (nx, nu) = (d.nx, d.nu);
        // column by column (A and B are column-major): each x_{k+1,i} is summed
        // in the order j = 0.. of A, then of B, as a row-wise dot product would
        let (ca, cb) = (d.a.as_slice(), d.b.as_slice());
        for k in 0..d.horizon {
            let (cur, next) = plan.x.split_at_mut((k + 1) * nx);
            let xk = &cur[k * nx..(k + 1) * nx];
            let uk = &plan.u[k * nu..(k + 1) * nu];
            let next = &mut next[..nx];
            next.fill(0.0);
            for (col, &v) in ca.chunks_exact(nx.max(1)).zip(xk) {
                for (o, c) in next.iter_mut().zip(col) {
                    *o += c * v;
                }
            }
            for (col, &v) in cb.chunks_exact(nx.max(1)).zip(uk) {
                for (o, c) in next.iter_mut().zip(col) {
                    *o += c * v;
                }
            }
        }
    }

    /// Absolute avoidance outputs at point p (0..=N stage outputs, N+1 = y_a):
    /// y_o = y_eq,o + C\[o, :\] x_p + D\[o, :\] u_p (u_N = M_u θ), or
    /// y_eq,o + M_y\[o, :\] θ at y_a, over the nonzero entries only (in the order
    /// of a full row, so the sums are those of the dense rows).
    pub fn point_output(&self, plan: &Plan, p: usize, y: &mut [f64; 3]) {
        let d = &self.design;
        let (nx, nu, n) = (d.nx, d.nu, d.horizon);
        *y = [0.0; 3];
        for ((yo, ot), &o) in y.iter_mut().zip(&self.out_terms).zip(&self.outputs) {
            let mut s = d.y_eq[o];
            if p <= n {
                let xp = &plan.x[p * nx..(p + 1) * nx];
                for &(j, c) in &ot.c {
                    s += c * xp[j];
                }
                for &(j, dv) in &ot.d {
                    let uj = if p < n {
                        plan.u[p * nu + j]
                    } else {
                        (0..d.ntheta).map(|t| d.m_u[(j, t)] * plan.theta[t]).sum()
                    };
                    s += dv * uj;
                }
            } else {
                for &(t, m) in &ot.my {
                    s += m * plan.theta[t];
                }
            }
            *yo = s;
        }
    }

    /// Absolute full output y at point p (ny values).
    pub fn full_output(&self, plan: &Plan, p: usize, y: &mut [f64]) {
        let d = &self.design;
        let (nx, nu, n) = (d.nx, d.nu, d.horizon);
        for o in 0..d.ny {
            let mut s = d.y_eq[o];
            if p <= n {
                for j in 0..nx {
                    s += d.c[(o, j)] * plan.x[p * nx + j];
                }
                if p < n {
                    for j in 0..nu {
                        s += d.d[(o, j)] * plan.u[p * nu + j];
                    }
                }
            } else {
                for t in 0..d.ntheta {
                    s += d.m_y[(o, t)] * plan.theta[t];
                }
            }
            y[o] = s;
        }
    }

    /// μF(y) summed over all slots at one point.
    fn avoid_at(&self, y: &[f64; 3], sensed: &[Option<KeepOut>]) -> f64 {
        let d = self.d();
        let mut g = [0.0; 3];
        let mut total = 0.0;
        for s in &self.slots {
            match s {
                Slot::Static(i) => match &self.statics[*i] {
                    StaticRegion::Out(ko, mu) => {
                        total += mu * pow_eps(ko.eval(y, d, &mut g), self.eps2);
                    }
                    StaticRegion::In(ki, mu) => {
                        total += mu * pow_eps(ki.residual(y, d), self.eps2);
                    }
                },
                Slot::Sensed(j) => {
                    if let Some(Some(ko)) = sensed.get(*j) {
                        total += self.sensed_mu * pow_eps(ko.eval(y, d, &mut g), self.eps2);
                    }
                }
            }
        }
        total
    }

    /// The true cost V_N of a plan (states must be simulated). Infeasible hard
    /// constraints (input bounds, λZ_s) give +inf.
    ///
    /// The exact-penalty part ρ·Σ v_i prices each violation v_i of an L1 row (state
    /// bound, general row, terminal constraint) beyond a dead zone: v_i = max(0,
    /// r_i − τ(1 + m_i)), with r_i the row's residual, m_i the sum of the magnitudes
    /// of its terms (|x_j| for a state bound) and τ = [`Problem::soft_tol`]
    /// (`qp_tol`, about the tolerance within which the QP itself counts a row as
    /// met). Without it, V_N near a set point is rounding noise that ρ magnifies
    /// (the plan is re-simulated from the QP's inputs, so its rows miss by the QP's
    /// residuals), and the SQP loop would chase that noise.
    pub fn cost(&self, plan: &Plan, sensed: &[Option<KeepOut>]) -> CostParts {
        let d = &self.design;
        let (nx, nu, n) = (d.nx, d.nu, d.horizon);
        let infeasible = CostParts {
            stage: f64::INFINITY,
            ..CostParts::default()
        };
        // nx, nu ≤ 64: the steady state and the deviations live on the stack
        if !plan.is_finite() || nx > 64 || nu > 64 {
            return infeasible;
        }
        let mut xa = [0.0; 64];
        let mut ua = [0.0; 64];
        let (xa, ua) = (&mut xa[..nx], &mut ua[..nu]);
        self.artificial_steady_state(plan, xa, ua);
        if !self.in_steady_state_set(xa, ua) {
            return infeasible;
        }
        let mut out = CostParts::default();
        let mut soft = 0.0;
        if !self.add_stage_terms(plan, xa, ua, &mut out.stage, &mut soft) {
            return infeasible;
        }
        self.add_terminal_violations(plan, &mut soft);
        out.slack_active = soft > 1e-7;
        out.soft = self.soft_weight * soft;
        out.offset = self.offset_cost(plan);
        let mut y = [0.0; 3];
        for p in 0..n + 2 {
            self.point_output(plan, p, &mut y);
            out.avoid += self.avoid_at(&y, sensed);
        }
        if self.clear.on() {
            (out.clear, out.clear_deficit) = self.clearance_cost(plan);
        }
        out
    }

    /// (x_a, u_a) = (M_x θ, M_u θ) of a plan.
    fn artificial_steady_state(&self, plan: &Plan, xa: &mut [f64], ua: &mut [f64]) {
        let d = &self.design;
        let nth = d.ntheta;
        for i in 0..d.nx {
            xa[i] = (0..nth).map(|t| d.m_x[(i, t)] * plan.theta[t]).sum();
        }
        for i in 0..d.nu {
            ua[i] = (0..nth).map(|t| d.m_u[(i, t)] * plan.theta[t]).sum();
        }
    }

    /// Whether (x_a, u_a) lies in λZ_s (to within [`hard_tol`]).
    fn in_steady_state_set(&self, xa: &[f64], ua: &[f64]) -> bool {
        let d = &self.design;
        let lam = d.lambda;
        for i in 0..d.nx {
            if xa[i] > lam * d.x_hi[i] + hard_tol(d.x_hi[i])
                || xa[i] < lam * d.x_lo[i] - hard_tol(d.x_lo[i])
            {
                return false;
            }
        }
        for i in 0..d.nu {
            if ua[i] > lam * d.u_hi[i] + hard_tol(d.u_hi[i])
                || ua[i] < lam * d.u_lo[i] - hard_tol(d.u_lo[i])
            {
                return false;
            }
        }
        true
    }

    /// Adds, stage by stage (k = 0..=N), the stage costs ‖x−x_a‖²_Q + ‖u−u_a‖²_R
    /// (‖x(N)−x_a‖²_P at N) to `stage` and the largest violations of the general
    /// rows and the state bounds to `soft`. False if an input leaves its bounds.
    fn add_stage_terms(
        &self,
        plan: &Plan,
        xa: &[f64],
        ua: &[f64],
        stage: &mut f64,
        soft: &mut f64,
    ) -> bool {
        let d = &self.design;
        let (nx, nu, n) = (d.nx, d.nu, d.horizon);
        let mut dx = [0.0; 64];
        let mut du = [0.0; 64];
        for k in 0..=n {
            let xk = &plan.x[k * nx..(k + 1) * nx];
            if k < n {
                let uk = &plan.u[k * nu..(k + 1) * nu];
                for i in 0..nu {
                    if uk[i] > d.u_hi[i] + hard_tol(d.u_hi[i])
                        || uk[i] < d.u_lo[i] - hard_tol(d.u_lo[i])
                    {
                        return false;
                    }
                }
                deviation(xk, xa, &mut dx[..nx]);
                deviation(uk, ua, &mut du[..nu]);
                *stage += quad_w(&d.q, self.q_diag.as_deref(), &dx[..nx])
                    + quad_w(&d.r, self.r_diag.as_deref(), &du[..nu]);
                if d.rows_h.nrows() > 0 {
                    *soft += self.general_rows_violation(xk, uk);
                }
            } else {
                deviation(xk, xa, &mut dx[..nx]);
                *stage += quad(&d.p_term, &dx[..nx]);
            }
            let mut mv: f64 = 0.0;
            for i in 0..nx {
                let t = self.soft_tol * (1.0 + xk[i].abs());
                mv = mv.max(xk[i] - d.x_hi[i] - t).max(d.x_lo[i] - xk[i] - t);
            }
            *soft += mv;
        }
        true
    }

    /// The largest violation (beyond the dead zone, ≥ 0) of the general rows at
    /// one stage.
    fn general_rows_violation(&self, xk: &[f64], uk: &[f64]) -> f64 {
        let d = &self.design;
        let (nx, nu) = (d.nx, d.nu);
        let mut mv: f64 = 0.0;
        for j in 0..d.rows_h.nrows() {
            let (mut s, mut mag) = (0.0, d.rows_rhs[j].abs());
            for i in 0..nx {
                s += d.rows_h[(j, i)] * xk[i];
                mag += (d.rows_h[(j, i)] * xk[i]).abs();
            }
            for i in 0..nu {
                s += d.rows_h[(j, nx + i)] * uk[i];
                mag += (d.rows_h[(j, nx + i)] * uk[i]).abs();
            }
            mv = mv.max(s - d.rows_rhs[j] - self.soft_tol * (1.0 + mag));
        }
        mv
    }

    /// Adds each terminal row's violation (beyond the dead zone) to `soft`.
    fn add_terminal_violations(&self, plan: &Plan, soft: &mut f64) {
        let d = &self.design;
        let (nx, nth, n) = (d.nx, d.ntheta, d.horizon);
        let xn = &plan.x[n * nx..(n + 1) * nx];
        let ts = &d.terminal;
        for i in 0..ts.g_x.nrows() {
            let (mut s, mut mag) = (-ts.rhs[i], ts.rhs[i].abs());
            for j in 0..nx {
                s += ts.g_x[(i, j)] * xn[j];
                mag += (ts.g_x[(i, j)] * xn[j]).abs();
            }
            for j in 0..nth {
                s += ts.g_theta[(i, j)] * plan.theta[j];
                mag += (ts.g_theta[(i, j)] * plan.theta[j]).abs();
            }
            let t = self.soft_tol * (1.0 + mag);
            *soft += match ts.kind {
                TerminalKind::Equality => (s.abs() - t).max(0.0),
                TerminalKind::Polyhedron => (s - t).max(0.0),
            };
        }
    }

    /// The offset cost ‖y_a − y_t‖²_κ.
    fn offset_cost(&self, plan: &Plan) -> f64 {
        let d = &self.design;
        let nth = d.ntheta;
        let mut ya = [0.0; 16];
        let ny = d.ny.min(16);
        for o in 0..ny {
            ya[o] = d.y_eq[o] + (0..nth).map(|t| d.m_y[(o, t)] * plan.theta[t]).sum::<f64>()
                - self.target[o];
        }
        quad(&d.kappa, &ya[..ny])
    }
}

/// The tolerance of the hard bounds in [`Problem::cost`]: 1e-6 relative to the
/// bound (interior-point solutions meet them only to within their tolerance).
fn hard_tol(b: f64) -> f64 {
    1e-6 * (1.0 + b.abs())
}
