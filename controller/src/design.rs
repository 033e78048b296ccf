//! Offline design: prediction model, discretisation, checks, LQR/DARE and the
//! steady-state parametrisation.
//!
//! Everything here works in **deviation coordinates** about the linearisation
//! point (x_eq, u_eq): δx = x − x_eq, δu = u − u_eq, δy = y − y_eq with
//! y_eq = h(x_eq, u_eq). The prediction model is
//! δx⁺ = A δx + B δu, δy = C δx + D δu.
//!
//! * **Discretisation.** Continuous models are linearised with the model's
//!   analytic Jacobians and discretised either exactly (zero-order hold:
//!   exp([[A_c, B_c], [0, 0]]·Ts) = [[A, B], [0, I]]) or by forward Euler
//!   (A = I + Ts A_c, B = Ts B_c, the paper's choice).
//! * **Checks.** The paper's rank condition (6), rank [A−I B; C D] = nx + ny,
//!   controllability of (A, B), and for the terminal equality (Remark 1) full
//!   rank of the N-step controllability matrix [A^{N−1}B … AB B]. Ranks of the
//!   Krylov matrices are computed by orthogonal (block Arnoldi) iteration, which
//!   is robust when A ≈ I (small Ts).
//! * **LQR.** P solves the DARE P = Q + A'PA − A'PB(R + B'PB)⁻¹B'PA (structure-
//!   preserving doubling, then checked: relative residual < 1e-9), and
//!   K = −(R + B'PB)⁻¹B'PA so that A + BK is Schur (Assumption 5a).
//! * **Steady states.** Z_s = {(x_s, u_s): (A−I)x_s + B u_s = 0} is parametrised
//!   as (x_a, u_a) = M_θ θ with M_θ an orthonormal basis of ker [A−I B]
//!   (Limon et al. 2008); y_a = y_eq + (C M_x + D M_u) θ. The constraint
//!   (x_a, u_a) ∈ λZ is the λ-scaled constraint set about the linearisation
//!   point (which must lie in the interior of Z).

use common::scenario::{ControllerConfig, Discretization, Scenario, Terminal, TimeDomain};
use models::Model;
use nalgebra::{DMatrix, DVector};

/// Why a controller could not be designed.
#[derive(Debug, thiserror::Error)]
pub enum DesignError {
    /// The prediction model could not be built.
    #[error("prediction model: {0}")]
    Model(String),
    /// The scenario's numbers are unusable for the controller.
    #[error("controller design: {0}")]
    Invalid(String),
    /// The linearisation point is not an equilibrium of the model.
    #[error("linearisation point is not an equilibrium: ‖f(x_eq, u_eq)‖ = {0:.3e}")]
    NotEquilibrium(f64),
    /// The linearisation point is not in the interior of Z (needed for λZ_s).
    #[error("linearisation point lies outside the interior of the constraint set Z: {0}")]
    PointOutsideZ(String),
    /// The paper's rank condition (6) fails.
    #[error("rank condition (6) fails: rank [A−I B; C D] = {rank}, needs nx + ny = {needed}")]
    RankCondition {
        /// Rank found.
        rank: usize,
        /// nx + ny.
        needed: usize,
    },
    /// (A, B) is not controllable.
    #[error("(A, B) is not controllable: controllable subspace has dimension {rank} < nx = {nx}")]
    Uncontrollable {
        /// Dimension of the controllable subspace.
        rank: usize,
        /// State dimension.
        nx: usize,
    },
    /// Remark 1: the N-step controllability matrix is rank deficient.
    #[error(
        "terminal equality needs a full-rank N-step controllability matrix (Remark 1): rank {rank} < nx = {nx} at N = {horizon}; increase N"
    )]
    NotNStepControllable {
        /// Rank found.
        rank: usize,
        /// State dimension.
        nx: usize,
        /// Horizon.
        horizon: usize,
    },
    /// The discrete algebraic Riccati equation could not be solved.
    #[error("DARE failure: {0}")]
    Dare(String),
    /// A requested feature that this build does not provide.
    #[error("not yet implemented: {0}")]
    NotImplemented(String),
    /// The QP could not be set up.
    #[error("QP setup: {0}")]
    Qp(String),
    /// The terminal invariant set for tracking could not be computed.
    #[error(transparent)]
    TerminalSet(#[from] crate::invariant::InvariantSetError),
}

/// Kind of the terminal constraint rows on (x(N), θ).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TerminalKind {
    /// G_x x(N) + G_θ θ = g (soft, L1 exact penalty).
    Equality,
    /// G_x x(N) + G_θ θ ≤ g (soft, L1 exact penalty) — e.g. the invariant set Ω_tᵃ.
    Polyhedron,
}

/// Terminal constraint rows, pluggable: the terminal equality x(N) = x_a of
/// Remark 1 is G_x = I, G_θ = −M_x, g = 0; the invariant set for tracking
/// ([`crate::invariant`]) supplies its H-representation in (x, θ).
#[derive(Debug, Clone)]
pub struct TerminalSet {
    /// Equality or inequality rows.
    pub kind: TerminalKind,
    /// Coefficients on x(N) (rows × nx).
    pub g_x: DMatrix<f64>,
    /// Coefficients on θ (rows × nθ).
    pub g_theta: DMatrix<f64>,
    /// Right-hand side (rows).
    pub rhs: DVector<f64>,
}

/// The offline design (deviation coordinates, see the module docs).
#[derive(Debug, Clone)]
pub struct Design {
    /// State dimension.
    pub nx: usize,
    /// Input dimension.
    pub nu: usize,
    /// Output dimension.
    pub ny: usize,
    /// Dimension of θ.
    pub ntheta: usize,
    /// Horizon N.
    pub horizon: usize,
    /// Sample time, s.
    pub ts: f64,
    /// Discretisation used.
    pub discretization: Discretization,
    /// Discrete A (nx × nx).
    pub a: DMatrix<f64>,
    /// Discrete B (nx × nu).
    pub b: DMatrix<f64>,
    /// C (ny × nx).
    pub c: DMatrix<f64>,
    /// D (ny × nu).
    pub d: DMatrix<f64>,
    /// Linearisation state.
    pub x_eq: DVector<f64>,
    /// Linearisation input.
    pub u_eq: DVector<f64>,
    /// Output at the linearisation point.
    pub y_eq: DVector<f64>,
    /// Stage weight Q.
    pub q: DMatrix<f64>,
    /// Input weight R.
    pub r: DMatrix<f64>,
    /// Offset weight κ.
    pub kappa: DMatrix<f64>,
    /// Terminal cost weight used in V_N (0 for the terminal equality, Remark 1).
    pub p_term: DMatrix<f64>,
    /// DARE solution P.
    pub p_lqr: DMatrix<f64>,
    /// LQR gain K (u = K(x − x_a) + u_a).
    pub k: DMatrix<f64>,
    /// Relative DARE residual ‖Q + A'PA − A'PB(R+B'PB)⁻¹B'PA − P‖_F / max(1, ‖P‖_F).
    pub dare_residual: f64,
    /// Spectral radius of A + BK.
    pub rho_closed_loop: f64,
    /// M_x (nx × nθ).
    pub m_x: DMatrix<f64>,
    /// M_u (nu × nθ).
    pub m_u: DMatrix<f64>,
    /// M_y = C M_x + D M_u (ny × nθ).
    pub m_y: DMatrix<f64>,
    /// Input bounds (deviation), ±inf = none.
    pub u_lo: Vec<f64>,
    /// Input bounds (deviation).
    pub u_hi: Vec<f64>,
    /// State bounds (deviation), ±inf = none.
    pub x_lo: Vec<f64>,
    /// State bounds (deviation).
    pub x_hi: Vec<f64>,
    /// General rows H [δx; δu] ≤ h (deviation right-hand side).
    pub rows_h: DMatrix<f64>,
    /// Right-hand side of the general rows.
    pub rows_rhs: Vec<f64>,
    /// λ of λZ_s.
    pub lambda: f64,
    /// Terminal constraint rows.
    pub terminal: TerminalSet,
    /// Rank of [A−I B; C D].
    pub rank6: usize,
}

fn dm(rows: usize, cols: usize, v: &[f64]) -> DMatrix<f64> {
    DMatrix::from_row_slice(rows, cols, v)
}

fn weight(w: &common::scenario::Weight) -> DMatrix<f64> {
    let m = w.dense();
    let n = m.len();
    DMatrix::from_fn(n, n, |i, j| m[i][j])
}

/// Dimension of the span of [B, AB, …, A^{steps−1}B], by block Arnoldi with
/// re-orthogonalisation (robust for A ≈ I).
pub fn krylov_rank(a: &DMatrix<f64>, b: &DMatrix<f64>, steps: usize) -> usize {
    let n = a.nrows();
    let mut basis: Vec<DVector<f64>> = Vec::new();
    let mut block: Vec<DVector<f64>> = (0..b.ncols()).map(|j| b.column(j).into_owned()).collect();
    let scale = b.norm().max(1e-300);
    let mut tol = 1e-10 * scale;
    for _ in 0..steps.max(1) {
        let mut newb = Vec::new();
        for v in block.iter() {
            let mut w = v.clone();
            for _ in 0..2 {
                for q in basis.iter() {
                    let c = q.dot(&w);
                    w -= q * c;
                }
            }
            let nw = w.norm();
            if nw > tol && basis.len() < n {
                let q = w / nw;
                basis.push(q.clone());
                newb.push(q);
            }
        }
        if newb.is_empty() || basis.len() >= n {
            break;
        }
        block = newb.iter().map(|q| a * q).collect();
        tol = 1e-10 * a.norm().max(1e-300);
    }
    basis.len()
}

/// Solves the DARE P = Q + A'PA − A'PB(R + B'PB)⁻¹B'PA by the structure-preserving
/// doubling algorithm (Chu et al.). Returns (P, K, relative residual).
pub fn solve_dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>, f64), DesignError> {
    let n = a.nrows();
    let rinv = r
        .clone()
        .try_inverse()
        .ok_or_else(|| DesignError::Dare("R is singular".into()))?;
    let mut ak = a.clone();
    let mut gk = b * &rinv * b.transpose();
    let mut hk = q.clone();
    let eye = DMatrix::<f64>::identity(n, n);
    let mut converged = false;
    for _ in 0..200 {
        let w = &eye + &gk * &hk;
        let lu = w.lu();
        let wa = lu
            .solve(&ak)
            .ok_or_else(|| DesignError::Dare("singular doubling step".into()))?;
        let wg = lu
            .solve(&gk)
            .ok_or_else(|| DesignError::Dare("singular doubling step".into()))?;
        let h_new = &hk + ak.transpose() * &hk * &wa;
        let g_new = &gk + &ak * wg * ak.transpose();
        let a_new = &ak * &wa;
        let diff = (&h_new - &hk).norm();
        hk = (&h_new + h_new.transpose()) * 0.5;
        gk = (&g_new + g_new.transpose()) * 0.5;
        ak = a_new;
        if !hk.iter().all(|v| v.is_finite()) {
            return Err(DesignError::Dare(
                "doubling iteration diverged ((A, B) not stabilisable or (Q, A) not detectable?)"
                    .into(),
            ));
        }
        if diff <= 1e-15 * hk.norm().max(1.0) {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(DesignError::Dare(
            "doubling iteration did not converge in 200 steps".into(),
        ));
    }
    let mut p = hk;
    // Two Riccati fixed-point polish steps (contracting near the solution).
    for _ in 0..2 {
        p = riccati_map(a, b, q, r, &p)?;
    }
    let k = lqr_gain(a, b, r, &p)?;
    let res = (riccati_map(a, b, q, r, &p)? - &p).norm() / p.norm().max(1.0);
    if res.is_nan() || res >= 1e-9 {
        return Err(DesignError::Dare(format!(
            "residual {res:.3e} ≥ 1e-9 after doubling"
        )));
    }
    Ok((p, k, res))
}

fn lqr_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<DMatrix<f64>, DesignError> {
    let s = r + b.transpose() * p * b;
    let rhs = b.transpose() * p * a;
    let k = s
        .cholesky()
        .ok_or_else(|| DesignError::Dare("R + B'PB is not positive definite".into()))?
        .solve(&rhs);
    Ok(-k)
}

fn riccati_map(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<DMatrix<f64>, DesignError> {
    let k = lqr_gain(a, b, r, p)?;
    // Q + A'PA + A'PB K  (K = −(R+B'PB)⁻¹B'PA)
    let m = q + a.transpose() * p * a + a.transpose() * p * b * k;
    Ok((&m + m.transpose()) * 0.5)
}

/// Spectral radius of a square matrix.
pub fn spectral_radius(m: &DMatrix<f64>) -> f64 {
    m.complex_eigenvalues()
        .iter()
        .map(|c| c.norm())
        .fold(0.0, f64::max)
}

/// Orthonormal basis of the null space of `m` (columns).
pub fn null_space(m: &DMatrix<f64>) -> DMatrix<f64> {
    let n = m.ncols();
    let g = m.transpose() * m;
    let eig = nalgebra::SymmetricEigen::new(g);
    let maxe = eig
        .eigenvalues
        .iter()
        .cloned()
        .fold(0.0, f64::max)
        .max(1e-300);
    let tol = maxe * 1e-10 * n as f64;
    let idx: Vec<usize> = (0..n).filter(|&i| eig.eigenvalues[i] <= tol).collect();
    let mut out = DMatrix::zeros(n, idx.len());
    for (j, &i) in idx.iter().enumerate() {
        let mut v = eig.eigenvectors.column(i).into_owned();
        // Deterministic sign: largest-magnitude entry positive.
        let (imax, _) =
            v.iter().enumerate().fold(
                (0, 0.0),
                |acc, (k, x)| if x.abs() > acc.1 { (k, x.abs()) } else { acc },
            );
        if v[imax] < 0.0 {
            v = -v;
        }
        out.set_column(j, &v);
    }
    // Clean tiny entries so structural zeros of M_θ stay zeros.
    out.apply(|x| {
        if x.abs() < 1e-13 {
            *x = 0.0
        }
    });
    out
}

impl Design {
    /// One step of the prediction model in absolute coordinates:
    /// x⁺ = x_eq + A(x − x_eq) + B(u − u_eq).
    pub fn predict(&self, x: &[f64], u: &[f64]) -> Vec<f64> {
        (0..self.nx)
            .map(|i| {
                let mut v = self.x_eq[i];
                for j in 0..self.nx {
                    v += self.a[(i, j)] * (x[j] - self.x_eq[j]);
                }
                for j in 0..self.nu {
                    v += self.b[(i, j)] * (u[j] - self.u_eq[j]);
                }
                v
            })
            .collect()
    }

    /// The terminal control law of the paper (Lemma 3) in deviation coordinates:
    /// δu = δu_a + K(δx − δx_a), clamped to the input bounds \[u_lo, u_hi\].
    /// `dx`, `dxa` are nx long, `dua` and `du` nu long (deviations from the
    /// linearisation point x_eq, u_eq). The one implementation behind the
    /// candidate's appended input, the cold-start roll-out and the safe stop.
    pub fn terminal_law(&self, dx: &[f64], dxa: &[f64], dua: &[f64], du: &mut [f64]) {
        for (i, u) in du.iter_mut().enumerate().take(self.nu) {
            let mut s = dua[i];
            for j in 0..self.nx {
                s += self.k[(i, j)] * (dx[j] - dxa[j]);
            }
            *u = s.clamp(self.u_lo[i], self.u_hi[i]);
        }
    }

    /// The artificial steady state of θ in deviation coordinates:
    /// δx_a = M_x θ into `dxa` (nx), δu_a = M_u θ into `dua` (nu).
    pub fn steady_state(&self, theta: &[f64], dxa: &mut [f64], dua: &mut [f64]) {
        for (i, v) in dxa.iter_mut().enumerate().take(self.nx) {
            *v = (0..self.ntheta).map(|t| self.m_x[(i, t)] * theta[t]).sum();
        }
        for (i, v) in dua.iter_mut().enumerate().take(self.nu) {
            *v = (0..self.ntheta).map(|t| self.m_u[(i, t)] * theta[t]).sum();
        }
    }

    /// The interval hull [lo, hi] of output `i` (absolute) over the state and input
    /// bounds: y_i = y_eq,i + Σ_j c_ij x_j + Σ_j d_ij u_j, each term at its extreme.
    pub fn output_interval(&self, i: usize) -> (f64, f64) {
        let (mut l, mut h) = (self.y_eq[i], self.y_eq[i]);
        let terms = (0..self.nx)
            .map(|j| (self.c[(i, j)], self.x_lo[j], self.x_hi[j]))
            .chain((0..self.nu).map(|j| (self.d[(i, j)], self.u_lo[j], self.u_hi[j])));
        for (g, a, b) in terms {
            if g != 0.0 {
                let (p, q) = (g * a, g * b);
                l += p.min(q);
                h += p.max(q);
            }
        }
        (l, h)
    }

    /// Builds the design from a validated scenario.
    ///
    /// The steps run in a fixed order, and the first that fails names the reason:
    /// horizon and sample time, linearisation point, prediction matrices, the
    /// rank and controllability checks, LQR, steady-state basis, constraints in
    /// deviation coordinates, terminal rows and the avoidance outputs.
    pub fn from_scenario(s: &Scenario) -> Result<Design, DesignError> {
        let model =
            models::build_model(&s.plant, true).map_err(|e| DesignError::Model(e.to_string()))?;
        let (nx, ny) = (model.nx(), model.ny());
        let c = &s.controller;
        check_horizon_and_ts(c)?;
        let (x_eq, u_eq) = linearization_point(model.as_ref(), c)?;
        let pm = prediction_matrices(model.as_ref(), &x_eq, &u_eq, c)?;
        let rank6 = check_structure(&pm, c)?;
        let q = weight(&c.q);
        let r = weight(&c.r);
        let kappa = weight(&c.kappa);
        let (p_lqr, k, dare_residual) = solve_dare(&pm.a, &pm.b, &q, &r)?;
        let rho = spectral_radius(&(&pm.a + &pm.b * &k));
        if rho.is_nan() || rho >= 1.0 {
            return Err(DesignError::Dare(format!(
                "A + BK is not Schur (spectral radius {rho:.6})"
            )));
        }
        let SteadyStateBasis { m_x, m_u, m_y } = steady_state_basis(&pm)?;
        let ntheta = m_x.ncols();
        let bounds = DeviationBounds::new(s, &x_eq, &u_eq)?;
        let (rows_h, rows_rhs) = deviation_rows(c, &x_eq, &u_eq)?;
        let (terminal, p_term) = terminal_rows(c.terminal, &m_x, &p_lqr);
        check_avoidance_outputs(c, ny)?;
        let Prediction {
            a,
            b,
            c: cm,
            d: dmat,
            y_eq,
        } = pm;
        let mut design = Design {
            nx,
            nu: model.nu(),
            ny,
            ntheta,
            horizon: c.horizon,
            ts: c.ts,
            discretization: c.discretization,
            a,
            b,
            c: cm,
            d: dmat,
            x_eq: DVector::from_vec(x_eq),
            u_eq: DVector::from_vec(u_eq),
            y_eq: DVector::from_vec(y_eq),
            q,
            r,
            kappa,
            p_term,
            p_lqr,
            k,
            dare_residual,
            rho_closed_loop: rho,
            m_x,
            m_u,
            m_y,
            u_lo: bounds.u_lo,
            u_hi: bounds.u_hi,
            x_lo: bounds.x_lo,
            x_hi: bounds.x_hi,
            rows_h,
            rows_rhs,
            lambda: c.lambda,
            terminal,
            rank6,
        };
        if c.terminal == Terminal::InvariantSet {
            design.terminal = invariant_terminal(&design, s)?;
        }
        Ok(design)
    }
}

/// The discrete prediction model at the linearisation point (see the module docs).
struct Prediction {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DMatrix<f64>,
    d: DMatrix<f64>,
    /// y_eq = h(x_eq, u_eq).
    y_eq: Vec<f64>,
}

fn check_horizon_and_ts(c: &ControllerConfig) -> Result<(), DesignError> {
    if c.horizon == 0 {
        return Err(DesignError::Invalid("horizon N must be ≥ 1".into()));
    }
    if !(c.ts.is_finite() && c.ts > 0.0) {
        return Err(DesignError::Invalid(format!("Ts = {} must be > 0", c.ts)));
    }
    Ok(())
}

/// (x_eq, u_eq): the scenario's point or the model's equilibrium, checked to be an
/// equilibrium (‖f(x_eq, u_eq)‖ ≤ 1e-8 relative; for a discrete model f − x).
fn linearization_point(
    model: &dyn Model,
    c: &ControllerConfig,
) -> Result<(Vec<f64>, Vec<f64>), DesignError> {
    let (nx, nu) = (model.nx(), model.nu());
    let (x_eq, u_eq) = match &c.linearization {
        Some(lp) => (lp.x.clone(), lp.u.clone()),
        None => model.equilibrium(),
    };
    if x_eq.len() != nx || u_eq.len() != nu {
        return Err(DesignError::Invalid(
            "linearisation point has wrong dimensions".into(),
        ));
    }
    let mut f0 = vec![0.0; nx];
    model.f(&x_eq, &u_eq, &mut f0);
    if model.time_domain() == TimeDomain::Discrete {
        for i in 0..nx {
            f0[i] -= x_eq[i];
        }
    }
    let fnorm = f0.iter().map(|v| v * v).sum::<f64>().sqrt();
    let xs = x_eq
        .iter()
        .chain(u_eq.iter())
        .fold(1.0f64, |m, v| m.max(v.abs()));
    if fnorm.is_nan() || fnorm > 1e-8 * xs {
        return Err(DesignError::NotEquilibrium(fnorm));
    }
    Ok((x_eq, u_eq))
}

/// A, B (discretised unless the model is discrete), C, D and y_eq at (x_eq, u_eq);
/// every entry must be finite.
fn prediction_matrices(
    model: &dyn Model,
    x_eq: &[f64],
    u_eq: &[f64],
    c: &ControllerConfig,
) -> Result<Prediction, DesignError> {
    let (nx, nu, ny) = (model.nx(), model.nu(), model.ny());
    let mut av = vec![0.0; nx * nx];
    let mut bv = vec![0.0; nx * nu];
    model.jacobians(x_eq, u_eq, &mut av, &mut bv);
    let mut cv = vec![0.0; ny * nx];
    let mut dv = vec![0.0; ny * nu];
    model.output_jacobians(x_eq, u_eq, &mut cv, &mut dv);
    let mut y_eq = vec![0.0; ny];
    model.output(x_eq, u_eq, &mut y_eq);
    let ac = dm(nx, nx, &av);
    let bc = dm(nx, nu, &bv);
    let (a, b) = if model.time_domain() == TimeDomain::Discrete {
        (ac, bc)
    } else {
        discretize(&ac, &bc, c.ts, c.discretization)
    };
    let cm = dm(ny, nx, &cv);
    let dmat = dm(ny, nu, &dv);
    for (name, m) in [("A", &a), ("B", &b), ("C", &cm), ("D", &dmat)] {
        if !m.iter().all(|v| v.is_finite()) {
            return Err(DesignError::Invalid(format!(
                "prediction matrix {name} is not finite"
            )));
        }
    }
    Ok(Prediction {
        a,
        b,
        c: cm,
        d: dmat,
        y_eq,
    })
}

/// The rank condition (6), controllability of (A, B) and, for the terminal
/// equality, N-step controllability (Remark 1). Returns rank [A−I B; C D].
fn check_structure(pm: &Prediction, c: &ControllerConfig) -> Result<usize, DesignError> {
    let (nx, ny) = (pm.a.nrows(), pm.c.nrows());
    let eye = DMatrix::<f64>::identity(nx, nx);
    let rank6 = match common::scenario::rank_condition(&(&pm.a - &eye), &pm.b, &pm.c, &pm.d) {
        Ok(()) => nx + ny,
        Err(r) => {
            return Err(DesignError::RankCondition {
                rank: r,
                needed: nx + ny,
            });
        }
    };
    let rc = krylov_rank(&pm.a, &pm.b, nx);
    if rc < nx {
        return Err(DesignError::Uncontrollable { rank: rc, nx });
    }
    if c.terminal == Terminal::Equality {
        let rn = krylov_rank(&pm.a, &pm.b, c.horizon);
        if rn < nx {
            return Err(DesignError::NotNStepControllable {
                rank: rn,
                nx,
                horizon: c.horizon,
            });
        }
    }
    Ok(rank6)
}

/// The steady-state parametrisation (x_a, u_a) = M_θ θ, y_a − y_eq = M_y θ.
struct SteadyStateBasis {
    m_x: DMatrix<f64>,
    m_u: DMatrix<f64>,
    m_y: DMatrix<f64>,
}

/// The orthonormal basis M_θ of ker [A−I B] split into its state and input rows
/// M_x, M_u, and M_y = C M_x + D M_u. The steady-state set must not be {0}.
fn steady_state_basis(pm: &Prediction) -> Result<SteadyStateBasis, DesignError> {
    let (nx, nu) = (pm.b.nrows(), pm.b.ncols());
    let eye = DMatrix::<f64>::identity(nx, nx);
    let mut abm = DMatrix::zeros(nx, nx + nu);
    abm.view_mut((0, 0), (nx, nx)).copy_from(&(&pm.a - &eye));
    abm.view_mut((0, nx), (nx, nu)).copy_from(&pm.b);
    let mth = null_space(&abm);
    if mth.ncols() == 0 {
        return Err(DesignError::Invalid(
            "the steady-state set is {0}: ker [A−I B] is trivial".into(),
        ));
    }
    let m_x = mth.rows(0, nx).into_owned();
    let m_u = mth.rows(nx, nu).into_owned();
    let m_y = &pm.c * &m_x + &pm.d * &m_u;
    Ok(SteadyStateBasis { m_x, m_u, m_y })
}

/// Input and state bounds in deviation coordinates; the linearisation point must
/// lie strictly inside them.
struct DeviationBounds {
    u_lo: Vec<f64>,
    u_hi: Vec<f64>,
    x_lo: Vec<f64>,
    x_hi: Vec<f64>,
}

impl DeviationBounds {
    fn new(s: &Scenario, x_eq: &[f64], u_eq: &[f64]) -> Result<Self, DesignError> {
        let (nx, nu) = (x_eq.len(), u_eq.len());
        let (ulo, uhi) = s.input_bounds();
        let (xlo, xhi) = s.state_bounds();
        let u_lo: Vec<f64> = (0..nu).map(|i| ulo[i] - u_eq[i]).collect();
        let u_hi: Vec<f64> = (0..nu).map(|i| uhi[i] - u_eq[i]).collect();
        let x_lo: Vec<f64> = (0..nx).map(|i| xlo[i] - x_eq[i]).collect();
        let x_hi: Vec<f64> = (0..nx).map(|i| xhi[i] - x_eq[i]).collect();
        for i in 0..nu {
            if !(u_lo[i] < 0.0 && u_hi[i] > 0.0) {
                return Err(DesignError::PointOutsideZ(format!(
                    "u_eq[{i}] = {} not strictly inside [{}, {}]",
                    u_eq[i], ulo[i], uhi[i]
                )));
            }
        }
        for i in 0..nx {
            if !(x_lo[i] < 0.0 && x_hi[i] > 0.0) {
                return Err(DesignError::PointOutsideZ(format!(
                    "x_eq[{i}] = {} not strictly inside [{}, {}]",
                    x_eq[i], xlo[i], xhi[i]
                )));
            }
        }
        Ok(DeviationBounds {
            u_lo,
            u_hi,
            x_lo,
            x_hi,
        })
    }
}

/// The general rows H [x; u] ≤ h as H [δx; δu] ≤ h − H [x_eq; u_eq]; every row must
/// hold strictly at the linearisation point.
fn deviation_rows(
    c: &ControllerConfig,
    x_eq: &[f64],
    u_eq: &[f64],
) -> Result<(DMatrix<f64>, Vec<f64>), DesignError> {
    let nz = x_eq.len() + u_eq.len();
    let Some(g) = &c.rows else {
        return Ok((DMatrix::zeros(0, nz), Vec::new()));
    };
    let m = g.h.len();
    let h = DMatrix::from_fn(m, nz, |i, j| g.h[i][j]);
    let zeq: Vec<f64> = x_eq.iter().chain(u_eq.iter()).copied().collect();
    let mut rhs = Vec::with_capacity(m);
    for i in 0..m {
        let hz: f64 = (0..nz).map(|j| h[(i, j)] * zeq[j]).sum();
        let v = g.rhs[i] - hz;
        if v.is_nan() || v <= 0.0 {
            return Err(DesignError::PointOutsideZ(format!(
                "general row {i} is not strictly satisfied at the linearisation point"
            )));
        }
        rhs.push(v);
    }
    Ok((h, rhs))
}

/// The terminal rows and the terminal cost weight: x(N) = x_a with weight 0
/// (Remark 1), or for the invariant set empty placeholder rows (replaced by Ω_tᵃ
/// once the design is complete) with weight P.
fn terminal_rows(
    kind: Terminal,
    m_x: &DMatrix<f64>,
    p_lqr: &DMatrix<f64>,
) -> (TerminalSet, DMatrix<f64>) {
    let (nx, ntheta) = (m_x.nrows(), m_x.ncols());
    match kind {
        Terminal::Equality => (
            TerminalSet {
                kind: TerminalKind::Equality,
                g_x: DMatrix::identity(nx, nx),
                g_theta: -m_x.clone(),
                rhs: DVector::zeros(nx),
            },
            DMatrix::zeros(nx, nx),
        ),
        Terminal::InvariantSet => (
            TerminalSet {
                kind: TerminalKind::Polyhedron,
                g_x: DMatrix::zeros(0, nx),
                g_theta: DMatrix::zeros(0, ntheta),
                rhs: DVector::zeros(0),
            },
            p_lqr.clone(),
        ),
    }
}

/// Avoidance regions act on at most 3 output components, each an index < ny.
fn check_avoidance_outputs(c: &ControllerConfig, ny: usize) -> Result<(), DesignError> {
    let outs = c.avoidance_outputs(ny);
    if outs.len() > 3 && (!c.avoidance.regions.is_empty() || c.avoidance.max_sensed > 0) {
        return Err(DesignError::Invalid(
            "avoidance regions act on at most 3 output components".into(),
        ));
    }
    if outs.iter().any(|&o| o >= ny) {
        return Err(DesignError::Invalid("avoidance.outputs index ≥ ny".into()));
    }
    Ok(())
}

/// Ω_tᵃ (Assumption 5c) as terminal rows G_x x(N) + G_θ θ ≤ g, from the cache
/// or computed offline (see [`crate::invariant`]). The terminal cost is P.
fn invariant_terminal(d: &Design, s: &Scenario) -> Result<TerminalSet, DesignError> {
    let cfg = &s.controller.invariant_set;
    let opt = crate::invariant::InvariantSetOptions {
        max_iterations: cfg.max_iterations as usize,
        max_rows: cfg.max_rows as usize,
        ..Default::default()
    };
    let dir = s.resolve(&cfg.cache_dir);
    let (poly, stats, origin, path) = crate::invariant::load_or_compute(d, Some(&dir), &opt)?;
    tracing::info!(
        facets = poly.rows(),
        iterations = stats.iterations,
        seconds = stats.seconds,
        origin = ?origin,
        path = ?path,
        "terminal invariant set for tracking"
    );
    Ok(TerminalSet {
        kind: TerminalKind::Polyhedron,
        g_x: poly.h.columns(0, d.nx).into_owned(),
        g_theta: poly.h.columns(d.nx, d.ntheta).into_owned(),
        rhs: poly.g,
    })
}

/// Discretises (A_c, B_c) with sample time `ts`.
pub fn discretize(
    ac: &DMatrix<f64>,
    bc: &DMatrix<f64>,
    ts: f64,
    how: Discretization,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let nx = ac.nrows();
    let nu = bc.ncols();
    match how {
        Discretization::Euler => (DMatrix::identity(nx, nx) + ac * ts, bc * ts),
        Discretization::Zoh => {
            let mut m = DMatrix::zeros(nx + nu, nx + nu);
            m.view_mut((0, 0), (nx, nx)).copy_from(&(ac * ts));
            m.view_mut((0, nx), (nx, nu)).copy_from(&(bc * ts));
            let e = m.exp();
            (
                e.view((0, 0), (nx, nx)).into_owned(),
                e.view((0, nx), (nx, nu)).into_owned(),
            )
        }
    }
}
