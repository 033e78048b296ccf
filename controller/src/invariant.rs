//! The terminal invariant set for tracking Ω_tᵃ (Assumption 5c), computed
//! offline by Gilbert–Tan constraint iteration with LP redundancy removal,
//! and cached on disk.
//!
//! ## The set
//! With w = (x, θ) ∈ ℝ^{nx+nθ} (deviation coordinates, (x_a, u_a) = M_θ θ) and
//! the terminal law u = K(x − x_a) + u_a = Kx + Lθ, L = M_u − K M_x, the
//! augmented closed loop is autonomous:
//!
//! ```text
//! w⁺ = A_w w,   A_w = [[A + BK, B L], [0, I]]      (θ⁺ = θ)
//! ```
//!
//! The admissible set O_0 = {w : H w ≤ h} collects
//! * the state bounds on x and the input bounds on Kx + Lθ,
//! * the general rows H_z [x; Kx + Lθ] ≤ h_z,
//! * the tightened steady-state set M_θ θ ∈ λZ (bounds and rows scaled by λ).
//!
//! Ω_tᵃ is the maximal admissible invariant set O_∞ = {w : H A_w^i w ≤ h ∀ i ≥ 0}.
//! A_w has nθ eigenvalues at 1, so O_∞ is finitely determined only because
//! of the λ-tightening (Gilbert & Tan 1991): for λ < 1 the x-part converges to
//! x_a and the constraints on (x, u) at the steady state hold with margin
//! (1 − λ), hence only finitely many i matter.
//!
//! ## Algorithm (Gilbert–Tan, with a shrinking frontier)
//! Keep a pruned row list R (the current O_k) and a frontier F of rows
//! H_j A_w^k still alive. Step k → k+1: every frontier row f ← f A_w is tested
//! with one LP, max f·w over the current R; if the maximum is ≤ h_j + tol the
//! row is redundant and leaves the frontier **for good** (if H_j A_w^k w ≤ h_j on
//! O_{k−1}, then for w ∈ O_{k+1}: A_w w ∈ O_k ⊆ O_{k−1} gives H_j A_w^{k+1} w ≤ h_j),
//! otherwise it joins R. The iteration stops when the frontier is empty
//! (O_{k+1} = O_k); a final pass drops every row that the others imply (one LP
//! per row). Rows are normalised to unit Euclidean norm and parallel duplicates
//! merged before any LP. LPs are solved by Clarabel (P = 0); an unbounded LP
//! (Clarabel: dual infeasible) means "not redundant".
//!
//! Limits (`max_iterations`, `max_rows`) turn a slowly converging iteration
//! (a closed loop whose slowest mode is close to 1, e.g. at a short Ts) into an error
//! that suggests the terminal equality or a coarser model; it never hangs.
//!
//! ## Cache
//! The set is stored as JSON under the key sha256(version, A, B, Q, R, K, M_θ,
//! constraint rows, λ, tolerances); see [`load_or_compute`].

use std::path::{Path, PathBuf};
use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::design::{Design, TerminalKind};

/// Why the invariant set could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum InvariantSetError {
    /// The iteration did not terminate within the configured limits.
    #[error(
        "the invariant set for tracking did not converge: {reason} after {iterations} iterations \
         with {rows} rows (frontier still {frontier} rows, slowest closed-loop mode {rho:.4} per step); \
         use controller.terminal = \"equality\", a coarser model (larger Ts) or a more \
         contractive gain, or raise controller.invariant_set.max_iterations / max_rows"
    )]
    NotConverged {
        /// Which limit was hit.
        reason: String,
        /// Iterations done.
        iterations: usize,
        /// Rows of the current set.
        rows: usize,
        /// Rows not yet found redundant.
        frontier: usize,
        /// Slowest mode of A_w apart from the eigenvalues at 1 (ρ(A + BK)).
        rho: f64,
    },
    /// The admissible set is empty or the data are unusable.
    #[error("invariant set: {0}")]
    Invalid(String),
    /// An LP failed numerically.
    #[error("invariant set: LP solver failure ({0})")]
    Lp(String),
}

/// Limits and tolerances of the computation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InvariantSetOptions {
    /// Maximum Gilbert–Tan iterations (powers of A_w).
    pub max_iterations: usize,
    /// Maximum rows of the set during the iteration.
    pub max_rows: usize,
    /// A row is redundant when its LP maximum is ≤ rhs + `tol` (rows have unit norm).
    pub tol: f64,
}

impl Default for InvariantSetOptions {
    fn default() -> Self {
        InvariantSetOptions {
            max_iterations: 200,
            max_rows: 3000,
            tol: 1e-7,
        }
    }
}

/// A polyhedron {w : H w ≤ g}.
#[derive(Debug, Clone, PartialEq)]
pub struct Polytope {
    /// Rows (m × n).
    pub h: DMatrix<f64>,
    /// Right-hand side (m).
    pub g: DVector<f64>,
}

impl Polytope {
    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.h.nrows()
    }
    /// Dimension of the space.
    pub fn dim(&self) -> usize {
        self.h.ncols()
    }
    /// Largest violation max_i (H_i w − g_i) (≤ 0 inside).
    pub fn violation(&self, w: &[f64]) -> f64 {
        let mut worst = f64::NEG_INFINITY;
        for i in 0..self.h.nrows() {
            let mut s = -self.g[i];
            for (j, wj) in w.iter().enumerate() {
                s += self.h[(i, j)] * wj;
            }
            worst = worst.max(s);
        }
        worst
    }
    /// Whether w satisfies every row within `tol`.
    pub fn contains(&self, w: &[f64], tol: f64) -> bool {
        self.violation(w) <= tol
    }
}

/// Statistics of a computation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InvariantSetStats {
    /// Gilbert–Tan iterations until the frontier was empty (k*).
    pub iterations: usize,
    /// LPs solved (iteration + final pruning).
    pub lps: usize,
    /// Rows (facets) of the pruned set.
    pub facets: usize,
    /// Wall-clock seconds of the computation.
    pub seconds: f64,
}

/// Result of one LP max cᵀw s.t. H w ≤ g.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LpMax {
    /// Finite maximum.
    Bounded(f64),
    /// The objective is unbounded above.
    Unbounded,
    /// The polyhedron is empty.
    Infeasible,
}

/// Half-width of the bounding box added to every LP (see [`lp_max`]).
pub const LP_BOX: f64 = 1e4;

fn lp_settings() -> DefaultSettings<f64> {
    DefaultSettings {
        verbose: false,
        max_iter: 200,
        tol_gap_abs: 1e-10,
        tol_gap_rel: 1e-10,
        tol_feas: 1e-10,
        max_threads: 1,
        ..DefaultSettings::default()
    }
}

/// Solves max cᵀw s.t. H w ≤ g with Clarabel (P = 0), using the rows `active`
/// of (H, g) (all rows if `None`).
pub fn lp_max(
    h: &DMatrix<f64>,
    g: &DVector<f64>,
    c: &[f64],
    active: Option<&[bool]>,
) -> Result<LpMax, InvariantSetError> {
    let n = h.ncols();
    let rows: Vec<usize> = (0..h.nrows())
        .filter(|&i| active.is_none_or(|a| a[i]))
        .collect();
    let m = rows.len();
    // Dense CSC of the selected rows, plus the box |w_j| ≤ LP_BOX (2n rows)
    // that keeps every LP bounded (interior-point detection of unboundedness
    // is unreliable). A maximiser touching the box (|w_j| ≥ LP_BOX/2) means
    // "unbounded over the rows"; one strictly inside is the maximum over the
    // rows alone (an LP's local maximum is global).
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::with_capacity(m * n + 2 * n);
    let mut nzval = Vec::with_capacity(m * n + 2 * n);
    colptr.push(0);
    for j in 0..n {
        for (r, &i) in rows.iter().enumerate() {
            let v = h[(i, j)];
            if v != 0.0 {
                rowval.push(r);
                nzval.push(v);
            }
        }
        rowval.push(m + 2 * j);
        nzval.push(1.0);
        rowval.push(m + 2 * j + 1);
        nzval.push(-1.0);
        colptr.push(rowval.len());
    }
    let a = CscMatrix::new(m + 2 * n, n, colptr, rowval, nzval);
    let p = CscMatrix::zeros((n, n));
    let q: Vec<f64> = c.iter().map(|v| -v).collect();
    let mut b: Vec<f64> = rows.iter().map(|&i| g[i]).collect();
    b.extend(std::iter::repeat_n(LP_BOX, 2 * n));
    let cones: Vec<SupportedConeT<f64>> = vec![NonnegativeConeT(m + 2 * n)];
    let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, lp_settings())
        .map_err(|e| InvariantSetError::Lp(e.to_string()))?;
    solver.solve();
    let sol = &solver.solution;
    let on_box = sol.x.iter().any(|v| v.abs() >= 0.5 * LP_BOX);
    match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved if on_box => Ok(LpMax::Unbounded),
        SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(LpMax::Bounded(-sol.obj_val)),
        SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => Ok(LpMax::Unbounded),
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            Ok(LpMax::Infeasible)
        }
        s => {
            // Accept a nearly converged iterate when it is primal feasible: the
            // objective is then a valid lower bound of the maximum, and the
            // caller only needs "≤ rhs + tol" decisions away from the boundary.
            let x = &sol.x;
            let feas = x.iter().all(|v| v.is_finite())
                && rows.iter().all(|&i| {
                    let s: f64 = (0..n).map(|j| h[(i, j)] * x[j]).sum();
                    s <= g[i] + 1e-7
                });
            if feas
                && !on_box
                && matches!(
                    s,
                    SolverStatus::MaxIterations | SolverStatus::InsufficientProgress
                )
            {
                Ok(LpMax::Bounded(
                    c.iter().zip(x.iter()).map(|(a, b)| a * b).sum(),
                ))
            } else {
                Err(InvariantSetError::Lp(format!("{s:?}")))
            }
        }
    }
}

/// (A_w, H, h): the augmented closed loop and its admissible set {w : H w ≤ h}.
pub type AugmentedSystem = (DMatrix<f64>, DMatrix<f64>, DVector<f64>);

/// The augmented closed loop A_w and the admissible set O_0 of a design (see
/// the module docs). Rows are normalised; rows that do not depend on w are
/// checked (0 ≤ h) and dropped.
pub fn tracking_system(d: &Design) -> Result<AugmentedSystem, InvariantSetError> {
    let (nx, nu, nth) = (d.nx, d.nu, d.ntheta);
    let nw = nx + nth;
    let l = &d.m_u - &d.k * &d.m_x;
    let mut aw = DMatrix::zeros(nw, nw);
    aw.view_mut((0, 0), (nx, nx))
        .copy_from(&(&d.a + &d.b * &d.k));
    aw.view_mut((0, nx), (nx, nth)).copy_from(&(&d.b * &l));
    aw.view_mut((nx, nx), (nth, nth))
        .copy_from(&DMatrix::identity(nth, nth));
    // Linear maps from w to x, u (terminal law), x_a, u_a.
    let mut map_x = DMatrix::zeros(nx, nw);
    map_x
        .view_mut((0, 0), (nx, nx))
        .copy_from(&DMatrix::identity(nx, nx));
    let mut map_u = DMatrix::zeros(nu, nw);
    map_u.view_mut((0, 0), (nu, nx)).copy_from(&d.k);
    map_u.view_mut((0, nx), (nu, nth)).copy_from(&l);
    let mut map_xa = DMatrix::zeros(nx, nw);
    map_xa.view_mut((0, nx), (nx, nth)).copy_from(&d.m_x);
    let mut map_ua = DMatrix::zeros(nu, nw);
    map_ua.view_mut((0, nx), (nu, nth)).copy_from(&d.m_u);
    let mut rows: Vec<(Vec<f64>, f64)> = Vec::new();
    let lam = d.lambda;
    let mut bound_rows = |map: &DMatrix<f64>, lo: &[f64], hi: &[f64], s: f64| {
        for i in 0..map.nrows() {
            let r: Vec<f64> = map.row(i).iter().copied().collect();
            if hi[i].is_finite() {
                rows.push((r.clone(), s * hi[i]));
            }
            if lo[i].is_finite() {
                rows.push((r.iter().map(|v| -v).collect(), -s * lo[i]));
            }
        }
    };
    bound_rows(&map_x, &d.x_lo, &d.x_hi, 1.0);
    bound_rows(&map_u, &d.u_lo, &d.u_hi, 1.0);
    bound_rows(&map_xa, &d.x_lo, &d.x_hi, lam);
    bound_rows(&map_ua, &d.u_lo, &d.u_hi, lam);
    if d.rows_h.nrows() > 0 {
        let mut zmap = DMatrix::zeros(nx + nu, nw);
        zmap.view_mut((0, 0), (nx, nw)).copy_from(&map_x);
        zmap.view_mut((nx, 0), (nu, nw)).copy_from(&map_u);
        let mut zsmap = DMatrix::zeros(nx + nu, nw);
        zsmap.view_mut((0, 0), (nx, nw)).copy_from(&map_xa);
        zsmap.view_mut((nx, 0), (nu, nw)).copy_from(&map_ua);
        let hz = &d.rows_h * zmap;
        let hs = &d.rows_h * zsmap;
        for j in 0..d.rows_h.nrows() {
            rows.push((hz.row(j).iter().copied().collect(), d.rows_rhs[j]));
            rows.push((hs.row(j).iter().copied().collect(), lam * d.rows_rhs[j]));
        }
    }
    let mut h = Vec::new();
    let mut g = Vec::new();
    for (r, rhs) in rows {
        if let Some((rn, gn)) = normalise(&r, rhs)? {
            h.push(rn);
            g.push(gn);
        }
    }
    if h.is_empty() {
        return Err(InvariantSetError::Invalid(
            "no finite constraints: the admissible set is unbounded".into(),
        ));
    }
    let m = h.len();
    let hm = DMatrix::from_fn(m, nw, |i, j| h[i][j]);
    Ok((aw, hm, DVector::from_vec(g)))
}

/// Normalises a row to unit norm; `None` for a zero row that holds (0 ≤ rhs).
fn normalise(r: &[f64], rhs: f64) -> Result<Option<(Vec<f64>, f64)>, InvariantSetError> {
    if !(rhs.is_finite() && r.iter().all(|v| v.is_finite())) {
        return Err(InvariantSetError::Invalid(
            "non-finite constraint row".into(),
        ));
    }
    let nrm = r.iter().map(|v| v * v).sum::<f64>().sqrt();
    let scale = r.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1.0);
    if nrm <= 1e-12 * scale {
        if rhs < -1e-12 {
            return Err(InvariantSetError::Invalid(
                "a constraint 0 ≤ rhs < 0 makes the admissible set empty".into(),
            ));
        }
        return Ok(None);
    }
    Ok(Some((r.iter().map(|v| v / nrm).collect(), rhs / nrm)))
}

/// Merges parallel duplicates (keeps the tightest rhs); returns keep flags.
fn dedup(h: &[Vec<f64>], g: &mut [f64], keep: &mut [bool], start: usize) {
    for i in start..h.len() {
        if !keep[i] {
            continue;
        }
        for j in 0..i {
            if !keep[j] {
                continue;
            }
            let dist: f64 = h[i]
                .iter()
                .zip(&h[j])
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            if dist <= 1e-10 {
                if g[i] < g[j] {
                    g[j] = g[i];
                }
                keep[i] = false;
                break;
            }
        }
    }
}

fn to_polytope(h: &[Vec<f64>], g: &[f64], keep: &[bool], n: usize) -> Polytope {
    let idx: Vec<usize> = (0..h.len()).filter(|&i| keep[i]).collect();
    Polytope {
        h: DMatrix::from_fn(idx.len(), n, |r, j| h[idx[r]][j]),
        g: DVector::from_iterator(idx.len(), idx.iter().map(|&i| g[i])),
    }
}

/// Removes every row implied by the others (one LP per row, sequentially:
/// row i is dropped when max H_i w over the remaining rows without i is ≤ g_i + tol).
pub fn prune(p: &Polytope, tol: f64) -> Result<(Polytope, usize), InvariantSetError> {
    let m = p.rows();
    let n = p.dim();
    let mut keep = vec![true; m];
    let mut lps = 0;
    for i in 0..m {
        keep[i] = false;
        let c: Vec<f64> = p.h.row(i).iter().copied().collect();
        lps += 1;
        match lp_max(&p.h, &p.g, &c, Some(&keep))? {
            LpMax::Bounded(v) if v <= p.g[i] + tol => {}
            LpMax::Infeasible => {
                return Err(InvariantSetError::Invalid(
                    "the invariant set is empty".into(),
                ));
            }
            _ => keep[i] = true,
        }
    }
    let h: Vec<Vec<f64>> = (0..m)
        .map(|i| p.h.row(i).iter().copied().collect())
        .collect();
    let g: Vec<f64> = p.g.iter().copied().collect();
    Ok((to_polytope(&h, &g, &keep, n), lps))
}

/// The maximal admissible invariant set of w⁺ = A_w w inside {H w ≤ g}, by
/// Gilbert–Tan constraint iteration (see the module docs), pruned.
pub fn maximal_admissible_set(
    aw: &DMatrix<f64>,
    h0: &DMatrix<f64>,
    g0: &DVector<f64>,
    opt: &InvariantSetOptions,
) -> Result<(Polytope, InvariantSetStats), InvariantSetError> {
    let t0 = Instant::now();
    let n = aw.nrows();
    if aw.ncols() != n || h0.ncols() != n || h0.nrows() != g0.len() {
        return Err(InvariantSetError::Invalid("dimension mismatch".into()));
    }
    // Slowest mode apart from the constant θ (eigenvalues at 1): ρ(A + BK) for Ω_tᵃ.
    let rho = aw
        .complex_eigenvalues()
        .iter()
        .filter(|c| (c.re - 1.0).abs() + c.im.abs() > 1e-9)
        .map(|c| c.norm())
        .fold(0.0, f64::max);
    // Row store (normalised) with keep flags.
    let mut h: Vec<Vec<f64>> = Vec::new();
    let mut g: Vec<f64> = Vec::new();
    for i in 0..h0.nrows() {
        let r: Vec<f64> = h0.row(i).iter().copied().collect();
        if let Some((rn, gn)) = normalise(&r, g0[i])? {
            h.push(rn);
            g.push(gn);
        }
    }
    let mut keep = vec![true; h.len()];
    dedup(&h, &mut g, &mut keep, 0);
    let mut lps = 0usize;
    // Prune O_0 first (it is small).
    {
        let p0 = to_polytope(&h, &g, &keep, n);
        let (p, l) = prune(&p0, opt.tol)?;
        lps += l;
        h = (0..p.rows())
            .map(|i| p.h.row(i).iter().copied().collect())
            .collect();
        g = p.g.iter().copied().collect();
        keep = vec![true; h.len()];
    }
    // Frontier: (row of H A_w^k (unnormalised), rhs).
    let mut frontier: Vec<(DVector<f64>, f64)> = (0..h0.nrows())
        .filter_map(|i| {
            let r = h0.row(i).transpose();
            let nr = r.norm();
            (nr > 0.0).then(|| (r / nr, g0[i] / nr))
        })
        .collect();
    let awt = aw.transpose();
    let mut k = 0usize;
    let mut last_log = Instant::now();
    while !frontier.is_empty() {
        if k >= opt.max_iterations {
            return Err(InvariantSetError::NotConverged {
                reason: format!("iteration limit {}", opt.max_iterations),
                iterations: k,
                rows: keep.iter().filter(|&&b| b).count(),
                frontier: frontier.len(),
                rho,
            });
        }
        k += 1;
        let mut next = Vec::with_capacity(frontier.len());
        for (r, rhs) in frontier.into_iter() {
            let r = &awt * r;
            let rv: Vec<f64> = r.iter().copied().collect();
            let Some((rn, gn)) = normalise(&rv, rhs)? else {
                continue;
            };
            lps += 1;
            let redundant = match lp_max_rows(&h, &g, &keep, &rn)? {
                LpMax::Bounded(v) => v <= gn + opt.tol,
                LpMax::Unbounded => false,
                LpMax::Infeasible => {
                    return Err(InvariantSetError::Invalid(
                        "the admissible set is empty".into(),
                    ));
                }
            };
            if !redundant {
                h.push(rn);
                g.push(gn);
                keep.push(true);
                let last = h.len() - 1;
                dedup(&h, &mut g, &mut keep, last);
                next.push((r, rhs));
            }
        }
        frontier = next;
        let nrows = keep.iter().filter(|&&b| b).count();
        if last_log.elapsed().as_secs_f64() > 1.0 || frontier.is_empty() || k.is_multiple_of(10) {
            tracing::info!(
                iteration = k,
                rows = nrows,
                frontier = frontier.len(),
                lps,
                elapsed_s = t0.elapsed().as_secs_f64(),
                "invariant set: Gilbert–Tan iteration"
            );
            last_log = Instant::now();
        }
        if nrows > opt.max_rows {
            return Err(InvariantSetError::NotConverged {
                reason: format!("row limit {}", opt.max_rows),
                iterations: k,
                rows: nrows,
                frontier: frontier.len(),
                rho,
            });
        }
    }
    let p = to_polytope(&h, &g, &keep, n);
    tracing::info!(
        rows = p.rows(),
        "invariant set: converged, final redundancy removal"
    );
    let (p, l) = prune(&p, opt.tol)?;
    lps += l;
    let stats = InvariantSetStats {
        iterations: k,
        lps,
        facets: p.rows(),
        seconds: t0.elapsed().as_secs_f64(),
    };
    tracing::info!(
        iterations = stats.iterations,
        facets = stats.facets,
        lps = stats.lps,
        seconds = stats.seconds,
        "invariant set: done"
    );
    Ok((p, stats))
}

fn lp_max_rows(
    h: &[Vec<f64>],
    g: &[f64],
    keep: &[bool],
    c: &[f64],
) -> Result<LpMax, InvariantSetError> {
    let n = c.len();
    let p = to_polytope(h, g, keep, n);
    lp_max(&p.h, &p.g, c, None)
}

/// Computes Ω_tᵃ for a design (uncached).
pub fn tracking_set(
    d: &Design,
    opt: &InvariantSetOptions,
) -> Result<(Polytope, InvariantSetStats), InvariantSetError> {
    let (aw, h0, g0) = tracking_system(d)?;
    maximal_admissible_set(&aw, &h0, &g0, opt)
}

const CACHE_VERSION: &str = "omega-t-a/v1";

/// The cache key: sha256 over the model (A, B), the weights (Q, R) and the
/// resulting K, M_θ, the admissible set (A_w, H, h, hence bounds, rows and λ)
/// and the tolerance. Hex string.
pub fn cache_key(d: &Design, opt: &InvariantSetOptions) -> Result<String, InvariantSetError> {
    let (aw, h0, g0) = tracking_system(d)?;
    let mut hs = Sha256::new();
    hs.update(CACHE_VERSION.as_bytes());
    let mut put = |name: &str, m: &DMatrix<f64>| {
        hs.update(name.as_bytes());
        hs.update((m.nrows() as u64).to_le_bytes());
        hs.update((m.ncols() as u64).to_le_bytes());
        for v in m.iter() {
            hs.update(v.to_bits().to_le_bytes());
        }
    };
    put("A", &d.a);
    put("B", &d.b);
    put("Q", &d.q);
    put("R", &d.r);
    put("K", &d.k);
    put("Mx", &d.m_x);
    put("Mu", &d.m_u);
    put("Aw", &aw);
    put("H", &h0);
    put("h", &DMatrix::from_column_slice(g0.len(), 1, g0.as_slice()));
    put("opt", &DMatrix::from_row_slice(1, 2, &[d.lambda, opt.tol]));
    let out = hs.finalize();
    Ok(out.iter().map(|b| format!("{b:02x}")).collect())
}

/// The on-disk form of a cached set.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CachedSet {
    /// Format version.
    pub version: String,
    /// The cache key ([`cache_key`]).
    pub key: String,
    /// nx.
    pub nx: usize,
    /// nθ.
    pub ntheta: usize,
    /// Rows of H (each nx + nθ).
    pub h: Vec<Vec<f64>>,
    /// Right-hand side.
    pub g: Vec<f64>,
    /// Statistics of the computation that produced it.
    pub stats: InvariantSetStats,
}

impl CachedSet {
    fn polytope(&self, nx: usize, nth: usize) -> Option<Polytope> {
        let n = nx + nth;
        if self.version != CACHE_VERSION
            || self.nx != nx
            || self.ntheta != nth
            || self.h.len() != self.g.len()
            || self.h.is_empty()
            || self.h.iter().any(|r| r.len() != n)
            || !self
                .h
                .iter()
                .flatten()
                .chain(self.g.iter())
                .all(|v| v.is_finite())
        {
            return None;
        }
        Some(Polytope {
            h: DMatrix::from_fn(self.h.len(), n, |i, j| self.h[i][j]),
            g: DVector::from_vec(self.g.clone()),
        })
    }
}

/// Where the set came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// Read from the cache file.
    Cache,
    /// Computed now (and written to the cache when possible).
    Computed,
}

/// Loads Ω_tᵃ from `<cache_dir>/terminal_set_<key16>.json` if the file's key
/// matches, else computes it and writes the file (a write failure is logged,
/// not fatal). Returns the set, its statistics, where it came from and the path.
pub fn load_or_compute(
    d: &Design,
    cache_dir: Option<&Path>,
    opt: &InvariantSetOptions,
) -> Result<(Polytope, InvariantSetStats, Origin, Option<PathBuf>), InvariantSetError> {
    let key = cache_key(d, opt)?;
    let path = cache_dir.map(|dir| dir.join(format!("terminal_set_{}.json", &key[..16])));
    if let Some(p) = &path
        && let Ok(text) = std::fs::read_to_string(p)
    {
        match serde_json::from_str::<CachedSet>(&text) {
            Ok(c) if c.key == key => {
                if let Some(poly) = c.polytope(d.nx, d.ntheta) {
                    tracing::info!(path = %p.display(), facets = poly.rows(), "invariant set: loaded from cache");
                    return Ok((poly, c.stats, Origin::Cache, path));
                }
                tracing::warn!(path = %p.display(), "invariant set: cache file malformed, recomputing");
            }
            Ok(_) => {
                tracing::warn!(path = %p.display(), "invariant set: cache key mismatch, recomputing")
            }
            Err(e) => {
                tracing::warn!(path = %p.display(), error = %e, "invariant set: unreadable cache, recomputing")
            }
        }
    }
    tracing::info!(
        nx = d.nx,
        ntheta = d.ntheta,
        "invariant set: computing Ω_tᵃ offline (Gilbert–Tan)"
    );
    let (poly, stats) = tracking_set(d, opt)?;
    if let Some(p) = &path {
        let c = CachedSet {
            version: CACHE_VERSION.into(),
            key: key.clone(),
            nx: d.nx,
            ntheta: d.ntheta,
            h: (0..poly.rows())
                .map(|i| poly.h.row(i).iter().copied().collect())
                .collect(),
            g: poly.g.iter().copied().collect(),
            stats,
        };
        let res = p
            .parent()
            .map_or(Ok(()), std::fs::create_dir_all)
            .and_then(|_| {
                let tmp = p.with_extension("json.tmp");
                let text = serde_json::to_string(&c).map_err(std::io::Error::other)?;
                std::fs::write(&tmp, text)?;
                std::fs::rename(&tmp, p)
            });
        match res {
            Ok(()) => tracing::info!(path = %p.display(), "invariant set: cached"),
            Err(e) => {
                tracing::warn!(path = %p.display(), error = %e, "invariant set: cache not written")
            }
        }
    }
    Ok((poly, stats, Origin::Computed, path))
}

/// Hard feasibility of P_N at the deviation state `dx0`, as the smallest
/// uniform relaxation t ≥ 0 of the constraints the production QP softens:
///
/// ```text
/// min t  s.t.  x(k) = A^k dx0 + Σ_j A^{k−1−j} B u(j),
///              u_lo ≤ u(j) ≤ u_hi,  M_θ θ ∈ λZ            (hard, as online)
///              x_lo − t ≤ x(k) ≤ x_hi + t  (k = 0..N),  H z(k) ≤ h + t  (k < N),
///              terminal: |x(N) − M_x θ| ≤ t  (equality)  or  G_x x(N) + G_θ θ ≤ g + t.
/// ```
///
/// The LP is always feasible (u = 0, θ = 0) and bounded (t ≥ 0); P_N with
/// hard constraints is feasible iff t* = 0 (numerically: t* ≤ 1e-7). Condensed
/// and independent of the production QP. Returns t*.
pub fn hard_infeasibility(d: &Design, dx0: &[f64]) -> Result<f64, InvariantSetError> {
    let (nx, nu, nth, n) = (d.nx, d.nu, d.ntheta, d.horizon);
    let nv = n * nu + nth + 1;
    let it = nv - 1;
    let th = n * nu;
    // Prediction: x(k) = F_k dx0 + G_k v (v = [u; θ; t]).
    let mut fk = DVector::from_column_slice(dx0);
    let mut gk = DMatrix::<f64>::zeros(nx, nv);
    let mut rows: Vec<(Vec<f64>, f64)> = Vec::new();
    let mut push = |coef: Vec<f64>, rhs: f64| rows.push((coef, rhs));
    let xrows = |fk: &DVector<f64>, gk: &DMatrix<f64>, push: &mut dyn FnMut(Vec<f64>, f64)| {
        for i in 0..nx {
            if d.x_hi[i].is_finite() {
                let mut c: Vec<f64> = gk.row(i).iter().copied().collect();
                c[it] = -1.0;
                push(c, d.x_hi[i] - fk[i]);
            }
            if d.x_lo[i].is_finite() {
                let mut c: Vec<f64> = gk.row(i).iter().map(|v| -v).collect();
                c[it] = -1.0;
                push(c, fk[i] - d.x_lo[i]);
            }
        }
    };
    for k in 0..n {
        xrows(&fk, &gk, &mut push);
        for i in 0..nu {
            let mut c = vec![0.0; nv];
            c[k * nu + i] = 1.0;
            push(c.clone(), d.u_hi[i]);
            c[k * nu + i] = -1.0;
            push(c, -d.u_lo[i]);
        }
        for j in 0..d.rows_h.nrows() {
            let mut c = vec![0.0; nv];
            let mut rhs = d.rows_rhs[j];
            for i in 0..nx {
                let hv = d.rows_h[(j, i)];
                rhs -= hv * fk[i];
                for (cv, gv) in c.iter_mut().zip(gk.row(i).iter()) {
                    *cv += hv * gv;
                }
            }
            for i in 0..nu {
                c[k * nu + i] += d.rows_h[(j, nx + i)];
            }
            c[it] = -1.0;
            push(c, rhs);
        }
        // step
        fk = &d.a * fk;
        let mut gn = &d.a * &gk;
        for i in 0..nx {
            for j in 0..nu {
                gn[(i, k * nu + j)] += d.b[(i, j)];
            }
        }
        gk = gn;
    }
    xrows(&fk, &gk, &mut push);
    // λZ_s on θ
    for i in 0..nx + nu {
        let (mrow, lo, hi): (Vec<f64>, f64, f64) = if i < nx {
            (d.m_x.row(i).iter().copied().collect(), d.x_lo[i], d.x_hi[i])
        } else {
            (
                d.m_u.row(i - nx).iter().copied().collect(),
                d.u_lo[i - nx],
                d.u_hi[i - nx],
            )
        };
        if mrow.iter().all(|v| v.abs() < 1e-14) {
            continue;
        }
        let mut c = vec![0.0; nv];
        c[th..th + nth].copy_from_slice(&mrow);
        if hi.is_finite() {
            push(c.clone(), d.lambda * hi);
        }
        if lo.is_finite() {
            let cn: Vec<f64> = c.iter().map(|v| -v).collect();
            push(cn, -d.lambda * lo);
        }
    }
    if d.rows_h.nrows() > 0 {
        let mut mz = DMatrix::zeros(nx + nu, nth);
        mz.view_mut((0, 0), (nx, nth)).copy_from(&d.m_x);
        mz.view_mut((nx, 0), (nu, nth)).copy_from(&d.m_u);
        let hm = &d.rows_h * mz;
        for j in 0..hm.nrows() {
            let mut c = vec![0.0; nv];
            c[th..th + nth].copy_from_slice(hm.row(j).transpose().as_slice());
            push(c, d.lambda * d.rows_rhs[j]);
        }
    }
    // terminal
    let ts = &d.terminal;
    for i in 0..ts.g_x.nrows() {
        let mut c = vec![0.0; nv];
        let mut rhs = ts.rhs[i];
        for j in 0..nx {
            let gv = ts.g_x[(i, j)];
            rhs -= gv * fk[j];
            for (cv, gg) in c.iter_mut().zip(gk.row(j).iter()) {
                *cv += gv * gg;
            }
        }
        for j in 0..nth {
            c[th + j] += ts.g_theta[(i, j)];
        }
        let mut cp = c.clone();
        cp[it] = -1.0;
        push(cp, rhs);
        if ts.kind == TerminalKind::Equality {
            let mut cn: Vec<f64> = c.iter().map(|v| -v).collect();
            cn[it] = -1.0;
            push(cn, -rhs);
        }
    }
    // t ≥ 0
    let mut c = vec![0.0; nv];
    c[it] = -1.0;
    push(c, 0.0);
    let m = rows.len();
    let hm = DMatrix::from_fn(m, nv, |i, j| rows[i].0[j]);
    let gm = DVector::from_iterator(m, rows.iter().map(|r| r.1));
    let mut obj = vec![0.0; nv];
    obj[it] = -1.0;
    match lp_max(&hm, &gm, &obj, None)? {
        LpMax::Bounded(v) => Ok((-v).max(0.0)),
        other => Err(InvariantSetError::Lp(format!(
            "feasibility LP returned {other:?}"
        ))),
    }
}
