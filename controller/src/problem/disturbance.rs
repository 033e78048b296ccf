//! The estimated disturbance in the QP, as a shift of coordinates.
//!
//! With x⁺ = A x + B u + B_d d̂ (deviation coordinates), let (x_s, u_s) solve
//! (A − I) x_s + B u_s = −B_d d̂. In the shifted coordinates x̃ = x − x_s, ũ = u − u_s
//! the dynamics are the undisturbed x̃⁺ = A x̃ + B ũ, the steady states of the
//! disturbed model are exactly (x_s, u_s) + M_θ θ and y = y_eq + C x_s + D u_s + C x̃ + D ũ.
//! So the disturbed problem is the undisturbed one about the equilibrium
//! (x_eq + x_s, u_eq + u_s, y_eq + C x_s + D u_s) with every bound moved by the shift:
//! the QP keeps its matrices, d̂ moves only the right-hand sides of the bound rows and
//! of λZ_s (here the λ-scaled constraint set about the disturbed equilibrium), the
//! target term q_θ and the x(0) rows; the dynamics, the terminal equality
//! x(N) = x_a and the terminal law u = K(x − x_a) + u_a are unchanged in x̃.

use super::Problem;

/// What a row of λZ_s bounds (see `constraint_rows::steady_state_set`).
#[derive(Debug, Clone, Copy)]
enum SsBound {
    X(usize),
    U(usize),
    G(usize),
}

/// The undisturbed values of everything the shift moves, and where it writes.
#[derive(Debug, Clone)]
pub struct DisturbanceShift {
    x_eq0: Vec<f64>,
    u_eq0: Vec<f64>,
    y_eq0: Vec<f64>,
    x_lo0: Vec<f64>,
    x_hi0: Vec<f64>,
    u_lo0: Vec<f64>,
    u_hi0: Vec<f64>,
    rhs0: Vec<f64>,
    b0: Vec<f64>,
    /// Rows of the input bounds, state bounds and general rows.
    bound_rows: Vec<usize>,
    /// Their entries on x and u: (row, index in [x; u], coefficient).
    bound_terms: Vec<(usize, usize, f64)>,
    /// λZ_s rows: (row, upper side?, what it bounds).
    ss_rows: Vec<(usize, bool, SsBound)>,
    /// The shift in force, [x_s; u_s].
    zs: Vec<f64>,
}

/// Why the shift could not be set up.
#[derive(Debug, thiserror::Error)]
#[error("disturbance shift: {0}")]
pub struct ShiftError(String);

impl DisturbanceShift {
    /// The shift in force, [x_s; u_s] (deviation from the linearisation point).
    pub fn zs(&self) -> &[f64] {
        &self.zs
    }
}

impl Problem {
    /// Prepares the QP for [`Problem::set_disturbance`]: records the undisturbed
    /// values and classifies the rows by the columns they touch.
    pub fn enable_disturbance(&mut self) -> Result<(), ShiftError> {
        let d = &self.design;
        let lay = &self.qp.layout;
        let (nx, nu, n) = (d.nx, d.nu, d.horizon);
        // column → index in [x; u] (usize::MAX: none); stage slacks; θ
        let mut xu = vec![usize::MAX; lay.nvar];
        let mut stage_slack = vec![false; lay.nvar];
        for k in 0..=n {
            for j in 0..nx {
                xu[lay.x(k) + j] = j;
            }
            if k < n {
                for j in 0..nu {
                    xu[lay.u(k) + j] = nx + j;
                }
            }
            if lay.n_sb == 1 {
                stage_slack[lay.sb(k)] = true;
            }
            if lay.n_g == 1 && k < n {
                stage_slack[lay.g(k)] = true;
            }
        }
        let is_theta = |c: usize| c >= lay.theta_off && c < lay.theta_off + lay.ntheta;
        let rows = self.qp.b.len();
        let (mut has_xu, mut has_theta, mut has_other) =
            (vec![false; rows], vec![false; rows], vec![false; rows]);
        let a = &self.qp.a;
        for col in 0..a.n {
            for p in a.colptr[col]..a.colptr[col + 1] {
                let r = a.rowval[p];
                if xu[col] != usize::MAX {
                    has_xu[r] = true;
                } else if is_theta(col) {
                    has_theta[r] = true;
                } else if !stage_slack[col] {
                    has_other[r] = true;
                }
            }
        }
        let bound = |r: usize| r >= self.qp.n_eq && has_xu[r] && !has_theta[r] && !has_other[r];
        let bound_rows: Vec<usize> = (0..rows).filter(|&r| bound(r)).collect();
        let mut bound_terms = Vec::new();
        for col in 0..a.n {
            for p in a.colptr[col]..a.colptr[col + 1] {
                let r = a.rowval[p];
                if xu[col] != usize::MAX && bound(r) {
                    bound_terms.push((r, xu[col], a.nzval[p]));
                }
            }
        }
        let theta_rows: Vec<usize> = (self.qp.n_eq..rows)
            .filter(|&r| has_theta[r] && !has_xu[r] && !has_other[r])
            .collect();
        let labels = steady_state_labels(d);
        if labels.len() != theta_rows.len() {
            return Err(ShiftError(format!(
                "{} rows on θ alone, {} expected for λZ_s",
                theta_rows.len(),
                labels.len()
            )));
        }
        let ss_rows = theta_rows
            .iter()
            .zip(labels)
            .map(|(&r, (hi, what))| (r, hi, what))
            .collect();
        self.shift = Some(DisturbanceShift {
            x_eq0: d.x_eq.as_slice().to_vec(),
            u_eq0: d.u_eq.as_slice().to_vec(),
            y_eq0: d.y_eq.as_slice().to_vec(),
            x_lo0: d.x_lo.clone(),
            x_hi0: d.x_hi.clone(),
            u_lo0: d.u_lo.clone(),
            u_hi0: d.u_hi.clone(),
            rhs0: d.rows_rhs.clone(),
            b0: self.qp.b.clone(),
            bound_rows,
            bound_terms,
            ss_rows,
            zs: vec![0.0; nx + nu],
        });
        Ok(())
    }

    /// The shift in force, if the disturbance is enabled.
    pub fn disturbance_shift(&self) -> Option<&DisturbanceShift> {
        self.shift.as_ref()
    }

    /// Moves the problem to the disturbed equilibrium: `zs` = [x_s; u_s] (nx + nu,
    /// deviation), `ys` = C x_s + D u_s (ny). The caller sets the target again
    /// afterwards (q_θ depends on y_eq). No-op unless enabled; no allocation.
    pub fn set_disturbance(&mut self, zs: &[f64], ys: &[f64]) {
        let Some(sh) = self.shift.as_mut() else {
            return;
        };
        let d = &mut self.design;
        let (nx, nu) = (d.nx, d.nu);
        if zs.len() != nx + nu || ys.len() != d.ny {
            return;
        }
        sh.zs.copy_from_slice(zs);
        let (xs, us) = zs.split_at(nx);
        for i in 0..nx {
            d.x_eq[i] = sh.x_eq0[i] + xs[i];
            d.x_lo[i] = sh.x_lo0[i] - xs[i];
            d.x_hi[i] = sh.x_hi0[i] - xs[i];
        }
        for i in 0..nu {
            d.u_eq[i] = sh.u_eq0[i] + us[i];
            d.u_lo[i] = sh.u_lo0[i] - us[i];
            d.u_hi[i] = sh.u_hi0[i] - us[i];
        }
        for (o, y) in ys.iter().enumerate() {
            d.y_eq[o] = sh.y_eq0[o] + y;
        }
        for j in 0..d.rows_h.nrows() {
            let mut s = sh.rhs0[j];
            for (i, z) in zs.iter().enumerate() {
                s -= d.rows_h[(j, i)] * z;
            }
            d.rows_rhs[j] = s;
        }
        let b = &mut self.qp.b;
        for &r in &sh.bound_rows {
            b[r] = sh.b0[r];
        }
        for &(r, i, c) in &sh.bound_terms {
            b[r] -= c * zs[i];
        }
        let lam = d.lambda;
        for &(r, hi, what) in &sh.ss_rows {
            b[r] = match (what, hi) {
                (SsBound::X(i), true) => lam * d.x_hi[i],
                (SsBound::X(i), false) => -lam * d.x_lo[i],
                (SsBound::U(i), true) => lam * d.u_hi[i],
                (SsBound::U(i), false) => -lam * d.u_lo[i],
                (SsBound::G(j), _) => lam * d.rows_rhs[j],
            };
        }
    }
}

/// The λZ_s rows in the order `constraint_rows::steady_state_set` writes them:
/// (upper side?, what it bounds) per row.
fn steady_state_labels(d: &crate::design::Design) -> Vec<(bool, SsBound)> {
    let nth = d.ntheta;
    let nonempty = |m: &nalgebra::DMatrix<f64>, i: usize| (0..nth).any(|j| m[(i, j)].abs() > 1e-14);
    let mut out = Vec::new();
    let mut push = |ok: bool, lo: f64, hi: f64, what: SsBound| {
        if ok {
            if hi.is_finite() {
                out.push((true, what));
            }
            if lo.is_finite() {
                out.push((false, what));
            }
        }
    };
    for i in 0..d.nx {
        push(nonempty(&d.m_x, i), d.x_lo[i], d.x_hi[i], SsBound::X(i));
    }
    for i in 0..d.nu {
        push(nonempty(&d.m_u, i), d.u_lo[i], d.u_hi[i], SsBound::U(i));
    }
    if d.rows_h.nrows() > 0 {
        let mut mz = nalgebra::DMatrix::zeros(d.nx + d.nu, nth);
        mz.view_mut((0, 0), (d.nx, nth)).copy_from(&d.m_x);
        mz.view_mut((d.nx, 0), (d.nu, nth)).copy_from(&d.m_u);
        let hm = &d.rows_h * mz;
        for j in 0..hm.nrows() {
            push(
                nonempty(&hm, j),
                f64::NEG_INFINITY,
                d.rows_rhs[j],
                SsBound::G(j),
            );
        }
    }
    out
}
