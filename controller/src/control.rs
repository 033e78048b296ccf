//! The MPC step: warm start, sequential convex programming with a line search
//! on V_N, deadline handling and fallbacks.

use std::time::{Duration, Instant};

use common::msg::{Obstacle, ObstacleKind};
use common::scenario::{QpBackend, Scenario};

use crate::design::{Design, DesignError};
use crate::penalty::KeepOut;
use crate::problem::{CostParts, Plan, Problem};
use crate::qp::{ClarabelOptions, ClarabelQp, QpSolver, QpStatus};
use crate::qp::{StructuredOptions, StructuredQp};

/// Margin by which every linearised avoidance row must be inactive at a QP
/// solution for the one-QP optimality certificate of [`Controller::step`].
///
/// The certificate: let z* solve the QP built at the current plan (to its
/// tolerance: status [`QpStatus::Solved`]), with every
/// avoidance row strictly inactive at z* ([`Problem::penalty_inactive`]), the
/// true penalty of eq. (15) zero at z* and no soft constraint violated. The
/// QP's convexified penalty h̃ ≥ 0 is then identically zero near z*, so z*
/// locally — hence, the QP being convex, globally — minimises the convex part
/// V_c of V_N (stage, terminal, offset and exact-penalty terms, exact in the
/// QP) over the convex feasible set. With the true penalty h ≥ 0 and h(z*) = 0,
/// V_N(z) = V_c(z) + h(z) ≥ V_c(z*) = V_N(z*) for every feasible z: z* is a
/// global minimiser (to the QP tolerance) and a confirming QP would return it.
const CERT_MARGIN: f64 = 1e-6;

/// Share of the SQP tolerance by which a QP must be able to lower V_N to be
/// solved to the end ([`QpSolver::stop_at_value_bound`]): the bound is first
/// order, and was measured to predict the decrease within 20 % (module docs of
/// [`crate::qp::structured`]), so half the tolerance keeps the SQP's decision.
const NO_DESCENT_SHARE: f64 = 0.5;

/// Status of one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// The SQP loop converged (relative V_N decrease below `sqp_tol`, a full step
    /// to a plan certified globally optimal with no active penalty, or no descent left).
    Optimal,
    /// The SQP loop stopped at its iteration limit or at the deadline after at
    /// least one QP; the best iterate is used.
    IterationLimit,
    /// No QP finished inside the budget (or every QP failed): the warm-start
    /// candidate (the shifted plan of Lemma 3) is used.
    DeadlineFallback,
    /// No valid plan exists (non-finite state or target, non-finite candidate):
    /// the steady input u_a of the current artificial point is applied.
    SafeStop,
}

impl From<Status> for common::msg::InputStatus {
    fn from(s: Status) -> Self {
        match s {
            Status::Optimal => common::msg::InputStatus::Optimal,
            Status::IterationLimit => common::msg::InputStatus::IterationLimit,
            Status::DeadlineFallback => common::msg::InputStatus::DeadlineFallback,
            Status::SafeStop => common::msg::InputStatus::SafeStop,
        }
    }
}

/// What one step produced.
#[derive(Debug, Clone)]
pub struct StepOutcome {
    /// The input to apply (absolute, within the input bounds).
    pub u: Vec<f64>,
    /// How it was obtained.
    pub status: Status,
    /// QPs started in this step.
    pub sqp_iters: u32,
    /// Interior-point iterations summed over the QPs.
    pub qp_iters: u32,
    /// Wall-clock time of the step.
    pub solve_time: Duration,
    /// V_N of the returned plan.
    pub cost: f64,
    /// Stage + terminal cost.
    pub cost_stage: f64,
    /// Offset cost ‖y_a − y_t‖²_κ.
    pub cost_offset: f64,
    /// Avoidance cost.
    pub cost_avoid: f64,
    /// Exact-penalty cost of the soft constraints.
    pub cost_soft: f64,
    /// V_N of the warm-start candidate.
    pub cost_candidate: f64,
    /// Avoidance cost of the warm-start candidate (the part of `cost_candidate`
    /// that `cost_avoid` is to be compared with).
    pub cost_candidate_avoid: f64,
    /// Line-search trials of unconverged QPs (deadline, iteration cap) that
    /// lowered V_N but raised the avoidance cost, and were not taken.
    pub refused_trials: u32,
    /// Artificial steady output y_a (absolute, ny).
    pub y_a: Vec<f64>,
    /// Artificial steady state x_a (absolute, nx).
    pub x_a: Vec<f64>,
    /// Artificial steady input u_a (absolute, nu).
    pub u_a: Vec<f64>,
    /// Regions in the problem (static + sensed used).
    pub n_regions: u32,
    /// Whether a soft constraint (terminal, state bound, general row) is violated.
    pub slack_active: bool,
    /// Predicted outputs y(0..=N), absolute, (N+1)·ny row-major.
    pub y_pred: Vec<f64>,
    /// Status of the last QP (None when no QP ran).
    pub last_qp: Option<QpStatus>,
    /// Wall-clock time spent inside the QP backend's `solve` (rest: linearisation,
    /// data update, line search, bookkeeping).
    pub qp_time: Duration,
}

/// Sizes and checks of a design, for `controller --check`.
#[derive(Debug, Clone)]
pub struct DesignReport {
    /// nx, nu, ny.
    pub dims: (usize, usize, usize),
    /// Horizon N.
    pub horizon: usize,
    /// dim θ.
    pub ntheta: usize,
    /// rank [A−I B; C D].
    pub rank6: usize,
    /// Relative DARE residual.
    pub dare_residual: f64,
    /// Spectral radius of A + BK.
    pub rho_closed_loop: f64,
    /// LQR gain K, row-major nu×nx.
    pub k: Vec<f64>,
    /// QP variables.
    pub n_var: usize,
    /// Equality rows.
    pub n_eq: usize,
    /// Inequality rows.
    pub n_ineq: usize,
    /// nnz of P (upper).
    pub nnz_p: usize,
    /// nnz of A.
    pub nnz_a: usize,
    /// Avoidance slack variables per output point.
    pub n_av: usize,
}

impl std::fmt::Display for DesignReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (nx, nu, ny) = self.dims;
        writeln!(
            f,
            "model: nx={nx} nu={nu} ny={ny}, N={}, dim θ={}",
            self.horizon, self.ntheta
        )?;
        writeln!(
            f,
            "rank condition (6): rank [A−I B; C D] = {} = nx+ny  ok",
            self.rank6
        )?;
        writeln!(f, "controllability: ok")?;
        writeln!(
            f,
            "LQR: DARE relative residual {:.2e}, spectral radius of A+BK {:.6}",
            self.dare_residual, self.rho_closed_loop
        )?;
        write!(
            f,
            "QP: {} variables, {} equality + {} inequality rows, nnz(P)={}, nnz(A)={}, {} avoidance slacks per point",
            self.n_var, self.n_eq, self.n_ineq, self.nnz_p, self.nnz_a, self.n_av
        )
    }
}

/// Builds the design and the QP, and reports sizes and checks.
pub fn check_scenario(s: &Scenario) -> Result<DesignReport, DesignError> {
    let c = Controller::from_scenario(s)?;
    Ok(c.report())
}

/// The tracking MPC controller. Owns the design and the solver workspace,
/// allocated once.
pub struct Controller {
    pb: Problem,
    solver: Box<dyn QpSolver>,
    max_sqp: u32,
    sqp_tol: f64,
    mx_pinv: nalgebra::DMatrix<f64>,
    /// Scratch: δx_a = M_x θ and δu_a = M_u θ of the candidate.
    dxa: Vec<f64>,
    dua: Vec<f64>,
    prev: Plan,
    has_prev: bool,
    cand: Plan,
    cur: Plan,
    qpp: Plan,
    trial: Plan,
    sensed: Vec<Option<KeepOut>>,
    order: Vec<(f64, usize)>,
    dx0: Vec<f64>,
    inject: Option<Plan>,
    qp_est: Duration,
    out: StepOutcome,
}

impl Controller {
    /// Designs the controller for a validated scenario and sets up the QP backend.
    pub fn from_scenario(s: &Scenario) -> Result<Controller, DesignError> {
        let design = Design::from_scenario(s)?;
        let pb = Problem::new(design, s);
        let sc = &s.controller.solver;
        let solver: Box<dyn QpSolver> = match sc.qp_backend {
            QpBackend::Clarabel => Box::new(
                ClarabelQp::new(
                    &pb.qp,
                    ClarabelOptions {
                        tol: sc.qp_tol,
                        max_iter: sc.qp_max_iter_for(QpBackend::Clarabel),
                    },
                )
                .map_err(|e| DesignError::Qp(e.to_string()))?,
            ),
            // The same tolerance as Clarabel (`qp_tol`); the structured backend's
            // tests check that both agree to 1e-6 relative in objective.
            QpBackend::Structured => Box::new(
                StructuredQp::new(&pb.qp, StructuredOptions::from_config(sc))
                    .map_err(|e| DesignError::Qp(e.to_string()))?,
            ),
        };
        Ok(Self::with_solver(pb, solver, sc.max_sqp_iters, sc.sqp_tol))
    }

    /// Builds a controller around an existing formulation and QP backend.
    pub fn with_solver(
        pb: Problem,
        solver: Box<dyn QpSolver>,
        max_sqp: u32,
        sqp_tol: f64,
    ) -> Controller {
        let d = &pb.design;
        let mx_pinv = d
            .m_x
            .clone()
            .pseudo_inverse(1e-12)
            .unwrap_or_else(|_| nalgebra::DMatrix::zeros(d.ntheta, d.nx));
        let z = Plan::zeros(d);
        let out = StepOutcome {
            u: vec![0.0; d.nu],
            status: Status::SafeStop,
            sqp_iters: 0,
            qp_iters: 0,
            solve_time: Duration::ZERO,
            cost: f64::INFINITY,
            cost_stage: 0.0,
            cost_offset: 0.0,
            cost_avoid: 0.0,
            cost_soft: 0.0,
            cost_candidate: f64::INFINITY,
            cost_candidate_avoid: f64::INFINITY,
            refused_trials: 0,
            y_a: vec![0.0; d.ny],
            x_a: vec![0.0; d.nx],
            u_a: vec![0.0; d.nu],
            n_regions: 0,
            slack_active: false,
            y_pred: vec![0.0; (d.horizon + 1) * d.ny],
            last_qp: None,
            qp_time: Duration::ZERO,
        };
        let cap = pb.max_sensed;
        Controller {
            dx0: vec![0.0; d.nx],
            inject: None,
            mx_pinv,
            dxa: vec![0.0; d.nx],
            dua: vec![0.0; d.nu],
            prev: z.clone(),
            has_prev: false,
            cand: z.clone(),
            cur: z.clone(),
            qpp: z.clone(),
            trial: z,
            sensed: vec![None; cap],
            order: Vec::with_capacity(common::msg::MAX_OBSTACLES.max(64)),
            qp_est: Duration::ZERO,
            out,
            pb,
            solver,
            max_sqp: max_sqp.max(1),
            sqp_tol,
        }
    }

    /// State dimension.
    pub fn nx(&self) -> usize {
        self.pb.design.nx
    }
    /// Input dimension.
    pub fn nu(&self) -> usize {
        self.pb.design.nu
    }
    /// Output dimension.
    pub fn ny(&self) -> usize {
        self.pb.design.ny
    }
    /// The offline design.
    pub fn design(&self) -> &Design {
        &self.pb.design
    }
    /// The formulation (QP data as last linearised).
    pub fn problem(&self) -> &Problem {
        &self.pb
    }
    /// The QP backend's last solution.
    pub fn last_qp_solution(&self) -> &[f64] {
        self.solver.solution()
    }
    /// The QP backend's counters since construction (diagnostics).
    pub fn solver_counters(&self) -> crate::qp::SolverCounters {
        self.solver.counters()
    }
    /// The plan returned by the last step (deviation coordinates).
    pub fn plan(&self) -> &Plan {
        &self.prev
    }
    /// The warm-start candidate of the last step (deviation coordinates).
    pub fn candidate(&self) -> &Plan {
        &self.cand
    }
    /// Sizes and checks.
    pub fn report(&self) -> DesignReport {
        let d = &self.pb.design;
        let qp = &self.pb.qp;
        DesignReport {
            dims: (d.nx, d.nu, d.ny),
            horizon: d.horizon,
            ntheta: d.ntheta,
            rank6: d.rank6,
            dare_residual: d.dare_residual,
            rho_closed_loop: d.rho_closed_loop,
            k: d.k.transpose().as_slice().to_vec(),
            n_var: qp.layout.nvar,
            n_eq: qp.n_eq,
            n_ineq: qp.n_ineq(),
            nnz_p: qp.p.nzval.len(),
            nnz_a: qp.a.nzval.len(),
            n_av: qp.layout.n_av,
        }
    }

    /// Forgets the warm start (the next step starts cold).
    pub fn reset(&mut self) {
        self.has_prev = false;
    }

    /// V_N of a plan (deviation coordinates, states simulated) under the
    /// current target and obstacles.
    pub fn cost_of(&self, plan: &Plan) -> CostParts {
        self.pb.cost(plan, &self.sensed)
    }

    fn load_sensed(&mut self, sensed: &[Obstacle], x: &[f64]) {
        for s in self.sensed.iter_mut() {
            *s = None;
        }
        let cap = self.sensed.len();
        if cap == 0 {
            return;
        }
        let d = self.pb.d();
        let margin = self.pb.margin;
        // current avoidance output (y at x, u_eq)
        let mut y = [0.0; 3];
        let dsg = &self.pb.design;
        for (oi, &o) in self.pb.outputs.iter().enumerate() {
            let mut s = dsg.y_eq[o];
            for j in 0..dsg.nx {
                s += dsg.c[(o, j)] * (x[j] - dsg.x_eq[j]);
            }
            y[oi] = s;
        }
        self.order.clear();
        for (i, ob) in sensed.iter().enumerate() {
            let Some(ko) = convert_obstacle(ob, margin) else {
                continue;
            };
            let dist = ko.distance(&y, d);
            if self.order.len() < self.order.capacity() {
                self.order.push((
                    if dist.is_finite() {
                        dist
                    } else {
                        f64::INFINITY
                    },
                    i,
                ));
            }
        }
        if self.order.len() > cap {
            self.order.sort_unstable_by(|a, b| {
                a.0.partial_cmp(&b.0).unwrap_or(std::cmp::Ordering::Equal)
            });
        }
        for (slot, &(_, i)) in self.order.iter().take(cap).enumerate() {
            self.sensed[slot] = convert_obstacle(&sensed[i], margin);
        }
    }

    /// Warm-start candidate: the previous plan shifted by one step with the
    /// terminal law u = K(x − x_a) + u_a appended (Lemma 3), re-simulated
    /// from the measured state; or, cold, the terminal law rolled out towards
    /// the steady state closest to x.
    fn build_candidate(&mut self) {
        let d = &self.pb.design;
        let (nx, nu, nth, n) = (d.nx, d.nu, d.ntheta, d.horizon);
        let cand = &mut self.cand;
        if let Some(p) = self.inject.take() {
            cand.clone_from(&p);
            cand.x[..nx].copy_from_slice(&self.dx0);
            self.pb.simulate(cand);
            return;
        }
        cand.x[..nx].copy_from_slice(&self.dx0);
        if self.has_prev {
            cand.theta.copy_from_slice(&self.prev.theta);
            cand.u[..(n - 1) * nu].copy_from_slice(&self.prev.u[nu..]);
            // u(N−1) = K(x(N) − x_a) + u_a with the previous x(N)
            d.steady_state(&cand.theta, &mut self.dxa, &mut self.dua);
            d.terminal_law(
                &self.prev.x[n * nx..(n + 1) * nx],
                &self.dxa,
                &self.dua,
                &mut cand.u[(n - 1) * nu..n * nu],
            );
            self.pb.simulate(cand);
        } else {
            // θ = M_x⁺ δx, scaled into λZ_s
            for t in 0..nth {
                cand.theta[t] = (0..nx).map(|j| self.mx_pinv[(t, j)] * self.dx0[j]).sum();
            }
            let lam = d.lambda;
            let mut alpha: f64 = 1.0;
            let mut fit = |v: f64, lo: f64, hi: f64| {
                if v > lam * hi && v > 0.0 {
                    alpha = alpha.min(lam * hi / v);
                }
                if v < lam * lo && v < 0.0 {
                    alpha = alpha.min(lam * lo / v);
                }
            };
            for i in 0..nx {
                let v: f64 = (0..nth).map(|t| d.m_x[(i, t)] * cand.theta[t]).sum();
                fit(v, d.x_lo[i], d.x_hi[i]);
            }
            for i in 0..nu {
                let v: f64 = (0..nth).map(|t| d.m_u[(i, t)] * cand.theta[t]).sum();
                fit(v, d.u_lo[i], d.u_hi[i]);
            }
            let alpha = alpha.clamp(0.0, 1.0) * (1.0 - 1e-9);
            for t in 0..nth {
                cand.theta[t] *= alpha;
            }
            d.steady_state(&cand.theta, &mut self.dxa, &mut self.dua);
            for k in 0..n {
                d.terminal_law(
                    &cand.x[k * nx..(k + 1) * nx],
                    &self.dxa,
                    &self.dua,
                    &mut cand.u[k * nu..(k + 1) * nu],
                );
                // simulate one step
                for i in 0..nx {
                    let mut s = 0.0;
                    for j in 0..nx {
                        s += d.a[(i, j)] * cand.x[k * nx + j];
                    }
                    for j in 0..nu {
                        s += d.b[(i, j)] * cand.u[k * nu + j];
                    }
                    cand.x[(k + 1) * nx + i] = s;
                }
            }
        }
    }

    fn safe_stop(&mut self, t0: Instant) -> &StepOutcome {
        let d = &self.pb.design;
        let theta = if self.has_prev && self.prev.theta.iter().all(|v| v.is_finite()) {
            self.prev.theta.clone()
        } else {
            vec![0.0; d.ntheta]
        };
        for i in 0..d.nu {
            let ua: f64 = (0..d.ntheta).map(|t| d.m_u[(i, t)] * theta[t]).sum();
            let v = ua.clamp(d.u_lo[i], d.u_hi[i]);
            self.out.u[i] = d.u_eq[i] + if v.is_finite() { v } else { 0.0 };
            self.out.u_a[i] = self.out.u[i];
        }
        self.out.status = Status::SafeStop;
        self.out.sqp_iters = 0;
        self.out.qp_iters = 0;
        self.out.cost = f64::INFINITY;
        self.out.last_qp = None;
        self.out.solve_time = t0.elapsed();
        self.has_prev = false;
        &self.out
    }

    /// One MPC step: returns within `budget` (wall clock), never errors.
    ///
    /// `x` is the measured state (absolute), `sensed` the obstacles seen now
    /// (at most `max_sensed`, the nearest, are used), `target` the output
    /// set point y_t.
    pub fn step(
        &mut self,
        x: &[f64],
        sensed: &[Obstacle],
        target: &[f64],
        budget: Duration,
    ) -> &StepOutcome {
        let t0 = Instant::now();
        let deadline = t0 + budget;
        let reserve = (budget / 10).min(Duration::from_micros(300));
        let qp_deadline = deadline.checked_sub(reserve).unwrap_or(deadline);
        let (nx, ny) = (self.nx(), self.ny());
        if x.len() != nx || target.len() != ny || !x.iter().chain(target).all(|v| v.is_finite()) {
            return self.safe_stop(t0);
        }
        for i in 0..nx {
            self.dx0[i] = x[i] - self.pb.design.x_eq[i];
        }
        if self.pb.target.as_slice() != target {
            self.pb.set_target(target);
        }
        self.load_sensed(sensed, x);
        self.build_candidate();
        let mut v_cand = self.pb.cost(&self.cand, &self.sensed);
        if !v_cand.total().is_finite() && self.has_prev {
            self.has_prev = false;
            self.build_candidate();
            v_cand = self.pb.cost(&self.cand, &self.sensed);
        }
        if !v_cand.total().is_finite() {
            return self.safe_stop(t0);
        }
        self.cur.clone_from(&self.cand);
        let mut v_cur = v_cand;
        let mut sqp_iters = 0u32;
        let mut qp_iters = 0u32;
        let mut qp_converged = 0u32;
        let mut refused = 0u32;
        let mut improved = false;
        let mut converged = false;
        let mut last_qp = None;
        let mut qp_time = Duration::ZERO;
        // the last QP's solution became the current plan (a full step)
        let mut full_step = false;
        self.pb.set_x0(&self.dx0);
        while sqp_iters < self.max_sqp {
            let now = Instant::now();
            if now >= qp_deadline || (sqp_iters > 0 && now + self.qp_est.mul_f64(1.1) > qp_deadline)
            {
                break;
            }
            self.pb.linearize(&self.cur, &self.sensed);
            if self.solver.update(&self.pb.qp).is_err() {
                break;
            }
            // The last QP (previous SQP iteration, or the previous step: at these sample
            // times the unshifted point is close) is a good interior-point start.
            self.solver.warm_start_next(sqp_iters > 0 || self.has_prev);
            // A QP that cannot lower V_N by half the tolerance need not be solved:
            // the current plan is then converged (the usual end of a confirming QP).
            let v = v_cur.total();
            self.solver.stop_at_value_bound(
                v - NO_DESCENT_SHARE * self.decrease_tol(v),
                sqp_iters > 0 && full_step,
            );
            let tq = Instant::now();
            let res = self.solver.solve(Some(qp_deadline));
            let dt = tq.elapsed();
            qp_time += dt;
            sqp_iters += 1;
            qp_iters += res.iterations;
            last_qp = Some(res.status);
            if res.status == QpStatus::NoDescent {
                qp_converged += 1;
                converged = true;
                break;
            }
            if res.status.converged() {
                qp_converged += 1;
                self.qp_est = if self.qp_est.is_zero() {
                    dt
                } else {
                    self.qp_est.mul_f64(0.7) + dt.mul_f64(0.3)
                };
            }
            if !res.status.has_iterate() {
                break;
            }
            let z = self.solver.solution();
            if !z.iter().all(|v| v.is_finite()) {
                break;
            }
            self.pb.read_solution(z, &mut self.qpp);
            self.qpp.x[..nx].copy_from_slice(&self.dx0);
            clip_u(&self.pb.design, &mut self.qpp);
            self.pb.simulate(&mut self.qpp);
            // line search on V_N along cur → qp plan
            let mut alpha = 1.0;
            let mut accepted = None;
            for _ in 0..8 {
                blend(&self.cur, &self.qpp, alpha, &mut self.trial);
                let v = self.pb.cost(&self.trial, &self.sensed);
                // A QP cut short (deadline, iteration cap) hands on an unconverged
                // iterate, whose plan may buy tracking with clearance: it is taken
                // only if it does not raise the avoidance cost as well, so a step
                // that ends at its budget never moves the plan deeper into the
                // sensed regions (crate docs, "Unconverged QPs").
                if v.total() < v_cur.total() {
                    if res.status.converged() || v.avoid <= v_cur.avoid {
                        accepted = Some(v);
                        break;
                    }
                    refused += 1;
                }
                alpha *= 0.5;
            }
            match accepted {
                Some(v) => {
                    full_step = alpha == 1.0;
                    let dec = v_cur.total() - v.total();
                    std::mem::swap(&mut self.cur, &mut self.trial);
                    let small = dec <= self.decrease_tol(v_cur.total());
                    v_cur = v;
                    improved = true;
                    // The certificate needs the QP solved to its tolerance: an
                    // `AlmostSolved` QP (stalled above it, at a merit up to 1e-5 of a
                    // cost whose constant dwarfs V_N near a set point) was measured to
                    // certify plans 3e-4 above the optimum.
                    if alpha == 1.0
                        && res.status.converged()
                        && (small
                            || (res.status == QpStatus::Solved
                                && v.avoid == 0.0
                                && !v.slack_active
                                && self
                                    .pb
                                    .penalty_inactive(self.solver.solution(), CERT_MARGIN)))
                    {
                        converged = true;
                        break;
                    }
                }
                None => {
                    if res.status.converged() {
                        converged = true;
                    }
                    break;
                }
            }
            if res.status == QpStatus::Deadline {
                break;
            }
        }
        let status = if qp_converged == 0 && !improved {
            Status::DeadlineFallback
        } else if converged {
            Status::Optimal
        } else {
            Status::IterationLimit
        };
        // outcome
        std::mem::swap(&mut self.prev, &mut self.cur);
        self.has_prev = true;
        let d = &self.pb.design;
        let (nu, nth) = (d.nu, d.ntheta);
        for i in 0..nu {
            self.out.u[i] = d.u_eq[i] + self.prev.u[i].clamp(d.u_lo[i], d.u_hi[i]);
            self.out.u_a[i] = d.u_eq[i]
                + (0..nth)
                    .map(|t| d.m_u[(i, t)] * self.prev.theta[t])
                    .sum::<f64>();
        }
        for i in 0..nx {
            self.out.x_a[i] = d.x_eq[i]
                + (0..nth)
                    .map(|t| d.m_x[(i, t)] * self.prev.theta[t])
                    .sum::<f64>();
        }
        let n = d.horizon;
        self.pb.full_output(&self.prev, n + 1, &mut self.out.y_a);
        for k in 0..=n {
            let (a, b) = (k * ny, (k + 1) * ny);
            let mut tmp = [0.0; 16];
            self.pb.full_output(&self.prev, k, &mut tmp[..ny.min(16)]);
            self.out.y_pred[a..b].copy_from_slice(&tmp[..ny.min(16)]);
        }
        self.out.status = status;
        self.out.sqp_iters = sqp_iters;
        self.out.qp_iters = qp_iters;
        self.out.cost = v_cur.total();
        self.out.cost_stage = v_cur.stage;
        self.out.cost_offset = v_cur.offset;
        self.out.cost_avoid = v_cur.avoid;
        self.out.cost_soft = v_cur.soft;
        self.out.cost_candidate = v_cand.total();
        self.out.cost_candidate_avoid = v_cand.avoid;
        self.out.refused_trials = refused;
        self.out.slack_active = v_cur.slack_active;
        self.out.n_regions = self.pb.n_regions(&self.sensed);
        self.out.last_qp = last_qp;
        self.out.qp_time = qp_time;
        self.out.solve_time = t0.elapsed();
        &self.out
    }

    /// The V_N decrease below which the SQP loop counts as converged at cost `v`.
    fn decrease_tol(&self, v: f64) -> f64 {
        self.sqp_tol * v.abs().max(1e-12)
    }

    /// Like [`Controller::step`], but starts the SQP loop from `start` (deviation
    /// coordinates; its states are re-simulated from `x`) instead of the shifted
    /// plan. Used for multi-start reference solves.
    pub fn step_from(
        &mut self,
        start: &Plan,
        x: &[f64],
        sensed: &[Obstacle],
        target: &[f64],
        budget: Duration,
    ) -> &StepOutcome {
        self.inject = Some(start.clone());
        self.step(x, sensed, target, budget)
    }

    /// Sets the SQP iteration limit and tolerance (e.g. for long reference solves).
    pub fn set_sqp_limits(&mut self, max_iters: u32, tol: f64) {
        self.max_sqp = max_iters.max(1);
        self.sqp_tol = tol;
    }

    /// Test hook: one QP about the warm-start candidate at state `x`, target
    /// `target`, no sensed obstacles; returns the QP's plan (u, θ; states
    /// simulated) without line search. Does not change the warm start.
    pub fn solve_single_qp(&mut self, x: &[f64], target: &[f64]) -> Option<Plan> {
        for i in 0..self.nx() {
            self.dx0[i] = x[i] - self.pb.design.x_eq[i];
        }
        self.pb.set_target(target);
        for s in self.sensed.iter_mut() {
            *s = None;
        }
        self.build_candidate();
        self.pb.set_x0(&self.dx0);
        self.pb.linearize(&self.cand, &self.sensed);
        self.solver.update(&self.pb.qp).ok()?;
        let r = self.solver.solve(None);
        if !r.status.converged() {
            return None;
        }
        let mut p = Plan::zeros(&self.pb.design);
        self.pb.read_solution(self.solver.solution(), &mut p);
        p.x[..self.dx0.len()].copy_from_slice(&self.dx0);
        self.pb.simulate(&mut p);
        Some(p)
    }
}

fn clip_u(d: &Design, plan: &mut Plan) {
    for k in 0..d.horizon {
        for i in 0..d.nu {
            let v = &mut plan.u[k * d.nu + i];
            *v = v.clamp(d.u_lo[i], d.u_hi[i]);
        }
    }
}

fn blend(a: &Plan, b: &Plan, alpha: f64, out: &mut Plan) {
    let f = |x: &[f64], y: &[f64], o: &mut [f64]| {
        for i in 0..o.len() {
            o[i] = x[i] + alpha * (y[i] - x[i]);
        }
    };
    f(&a.x, &b.x, &mut out.x);
    f(&a.u, &b.u, &mut out.u);
    f(&a.theta, &b.theta, &mut out.theta);
}

/// Converts a sensed obstacle (validated) to a keep-out region with the margin.
pub fn convert_obstacle(ob: &Obstacle, margin: f64) -> Option<KeepOut> {
    let kind = ob.check().ok()?;
    let m = &ob.matrix;
    Some(match kind {
        ObstacleKind::Sphere => KeepOut::Sphere {
            c: ob.center,
            r: ob.radius + margin,
        },
        ObstacleKind::Box => KeepOut::Box {
            c: ob.center,
            h: ob.half_extents,
            rot: [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]],
            margin,
        },
        ObstacleKind::Ellipsoid => {
            let e = nalgebra::Matrix3::from_row_slice(m);
            let e = if margin > 0.0 {
                let eig = nalgebra::SymmetricEigen::new(e);
                let mut out = nalgebra::Matrix3::zeros();
                for k in 0..3 {
                    let a = 1.0 / eig.eigenvalues[k].max(1e-300).sqrt() + margin;
                    let v = eig.eigenvectors.column(k);
                    out += v * v.transpose() / (a * a);
                }
                out
            } else {
                e
            };
            let mut ee = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    ee[i][j] = e[(i, j)];
                }
            }
            KeepOut::Ellipsoid {
                c: ob.center,
                e: ee,
            }
        }
    })
}
