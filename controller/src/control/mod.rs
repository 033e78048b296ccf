//! The MPC step: warm start, sequential convex programming with a line search
//! on V_N (submodule `sqp`), deadline handling and fallbacks; the design report
//! of `controller --check` ([`DesignReport`]).

use std::time::{Duration, Instant};

use common::msg::{Obstacle, ObstacleKind};
use common::scenario::{QpBackend, Scenario};

use crate::design::{Design, DesignError};
use crate::penalty::KeepOut;
use crate::problem::{CostParts, Plan, Problem};
use crate::qp::{ClarabelOptions, ClarabelQp, QpSolver, QpStatus};
use crate::qp::{StructuredOptions, StructuredQp};

#[cfg(test)]
mod blocking_tests;
#[cfg(test)]
mod clearance_tests;
mod fallback;
mod offset;
mod report;
mod sqp;
#[cfg(test)]
mod warm_up_tests;

pub use fallback::{ClearAction, ClearanceCounters, ClearanceStep};
pub use report::{DesignReport, check_scenario};
use sqp::SqpRun;

/// Per step, the share of the post-QP work's estimate kept when the work was shorter.
const TAIL_DECAY: f64 = 0.9;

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
    /// Decaying maximum of the work after the last QP of a step (line search,
    /// publish check, outcome): the QP deadline leaves at least this much.
    tail_est: Duration,
    out: StepOutcome,
    /// Scratch plans of the clearance check.
    alt: Plan,
    alt_best: Plan,
    clear_step: ClearanceStep,
    clear_counters: ClearanceCounters,
    /// The disturbance estimator, when `[controller.estimator]` is on.
    offset: Option<offset::Offset>,
}

impl Controller {
    /// Designs the controller for a validated scenario and sets up the QP backend.
    pub fn from_scenario(s: &Scenario) -> Result<Controller, DesignError> {
        let design = Design::from_scenario(s)?;
        let mut pb = Problem::new(design, s);
        let offset = if s.controller.estimator.is_on() {
            let f = crate::estimator::FilterDesign::new(s, &pb.design)?;
            pb.enable_disturbance()
                .map_err(|e| DesignError::Invalid(e.to_string()))?;
            Some(offset::Offset::new(&f, &pb.design))
        } else {
            None
        };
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
        let mut ctl = Self::with_solver(pb, solver, sc.max_sqp_iters, sc.sqp_tol);
        ctl.offset = offset;
        Ok(ctl)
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
            alt: z.clone(),
            alt_best: z.clone(),
            clear_step: ClearanceStep::default(),
            clear_counters: ClearanceCounters::default(),
            trial: z,
            sensed: vec![None; cap],
            order: Vec::with_capacity(common::msg::MAX_OBSTACLES.max(64)),
            qp_est: Duration::ZERO,
            tail_est: Duration::ZERO,
            out,
            offset: None,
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
    /// Solves the problem once at the state `x` towards `target`, without
    /// obstacles, within `budget`, and keeps its plan only as the next step's
    /// warm start (the clearance counters are left as they were; the backend's
    /// diagnostic counters include it). A realtime loop calls it before its
    /// first state, so that the take-off step starts warm instead of paying a
    /// cold solve inside its deadline.
    pub fn warm_up(&mut self, x: &[f64], target: &[f64], budget: Duration) {
        let counters = self.clear_counters;
        self.step_measured(x, &[], target, budget);
        self.clear_counters = counters;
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
            control_horizon: qp.layout.is_blocked().then_some(qp.layout.free + 1),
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
        let (nx, nu, n) = (d.nx, d.nu, d.horizon);
        let cand = &mut self.cand;
        let lay = &self.pb.qp.layout;
        if let Some(p) = self.inject.take() {
            cand.clone_from(&p);
            cand.x[..nx].copy_from_slice(&self.dx0);
            self.pb.hold_inputs(cand);
            self.pb.simulate(cand);
            return;
        }
        cand.x[..nx].copy_from_slice(&self.dx0);
        if self.has_prev {
            cand.theta.copy_from_slice(&self.prev.theta);
            cand.u[..(n - 1) * nu].copy_from_slice(&self.prev.u[nu..]);
            if lay.is_blocked() {
                // The last stage belongs to the held block, whose other stages
                // carry the previous held input: the shift is exact when u(N−1)
                // keeps holding it (the control horizon's Lemma-3 candidate).
                cand.u.copy_within((n - 2) * nu..(n - 1) * nu, (n - 1) * nu);
            } else {
                // u(N−1) = K(x(N) − x_a) + u_a with the previous x(N)
                d.steady_state(&cand.theta, &mut self.dxa, &mut self.dua);
                d.terminal_law(
                    &self.prev.x[n * nx..(n + 1) * nx],
                    &self.dxa,
                    &self.dua,
                    &mut cand.u[(n - 1) * nu..n * nu],
                );
            }
            self.pb.hold_inputs(cand);
            self.pb.simulate(cand);
        } else {
            nearest_steady_theta(d, &self.mx_pinv, &self.dx0, &mut cand.theta);
            d.steady_state(&cand.theta, &mut self.dxa, &mut self.dua);
            rollout_terminal_law(d, lay.free, &self.dxa, &self.dua, cand);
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
        self.clear_step = ClearanceStep::default();
        &self.out
    }

    /// One MPC step: returns within `budget` (wall clock), never errors.
    ///
    /// `x` is the measured state (absolute), `sensed` the obstacles seen now
    /// (at most `max_sensed`, the nearest, are used), `target` the output
    /// set point y_t. With the estimator on, the step runs on its estimate.
    pub fn step(
        &mut self,
        x: &[f64],
        sensed: &[Obstacle],
        target: &[f64],
        budget: Duration,
    ) -> &StepOutcome {
        if self.offset.is_some() {
            return self.step_estimated(x, sensed, target, budget);
        }
        self.step_measured(x, sensed, target, budget)
    }

    /// The step on `x` as the state.
    fn step_measured(
        &mut self,
        x: &[f64],
        sensed: &[Obstacle],
        target: &[f64],
        budget: Duration,
    ) -> &StepOutcome {
        let t0 = Instant::now();
        let deadline = t0 + budget;
        // The tail's estimate takes at most half the budget, and decays every
        // step, so one slow tail (a preemption) never starves the QPs for long.
        let reserve = (budget / 10)
            .min(Duration::from_micros(300))
            .max(self.tail_est.min(budget / 2));
        self.tail_est = self.tail_est.mul_f64(TAIL_DECAY);
        let qp_deadline = deadline.checked_sub(reserve).unwrap_or(deadline);
        let Some(v_cand) = self.prepare(x, sensed, target) else {
            return self.safe_stop(t0);
        };
        let mut run = self.sqp(v_cand, qp_deadline);
        let qp_plan = run.qp_plan;
        self.guard_clearance(&mut run, qp_plan);
        self.write_outcome(&run, v_cand, t0);
        if let Some(t) = run.last_qp_end {
            self.tail_est = self.tail_est.max(t.elapsed());
        }
        &self.out
    }

    /// Loads the state, target and sensed obstacles and builds the warm-start
    /// candidate; returns its cost, or `None` when no finite plan exists (the
    /// step then stops safely). A non-finite shifted plan is retried cold.
    fn prepare(&mut self, x: &[f64], sensed: &[Obstacle], target: &[f64]) -> Option<CostParts> {
        let (nx, ny) = (self.nx(), self.ny());
        if x.len() != nx || target.len() != ny || !x.iter().chain(target).all(|v| v.is_finite()) {
            return None;
        }
        for i in 0..nx {
            self.dx0[i] = x[i] - self.pb.design.x_eq[i];
        }
        if self.pb.target.as_slice() != target {
            self.pb.set_target(target);
        }
        self.load_sensed(sensed, x);
        if self.pb.clear.on() {
            self.pb.set_sensed_clearance(sensed, &self.dx0);
        }
        self.build_candidate();
        let mut v_cand = self.pb.cost(&self.cand, &self.sensed);
        if !v_cand.total().is_finite() && self.has_prev {
            self.has_prev = false;
            self.build_candidate();
            v_cand = self.pb.cost(&self.cand, &self.sensed);
        }
        v_cand.total().is_finite().then_some(v_cand)
    }

    /// Makes the SQP loop's plan the warm start of the next step and fills the
    /// outcome from it.
    fn write_outcome(&mut self, run: &SqpRun, v_cand: CostParts, t0: Instant) -> &StepOutcome {
        let status = run.status();
        std::mem::swap(&mut self.prev, &mut self.cur);
        self.has_prev = true;
        let d = &self.pb.design;
        let (nx, nu, ny, nth) = (d.nx, d.nu, d.ny, d.ntheta);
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
        let v_cur = run.v_cur;
        self.out.status = status;
        self.out.sqp_iters = run.sqp_iters;
        self.out.qp_iters = run.qp_iters;
        self.out.cost = v_cur.total();
        self.out.cost_stage = v_cur.stage;
        self.out.cost_offset = v_cur.offset;
        self.out.cost_avoid = v_cur.avoid;
        self.out.cost_soft = v_cur.soft;
        self.out.cost_candidate = v_cand.total();
        self.out.cost_candidate_avoid = v_cand.avoid;
        self.out.refused_trials = run.refused;
        self.out.slack_active = v_cur.slack_active;
        self.out.n_regions = self.pb.n_regions(&self.sensed);
        self.out.last_qp = run.last_qp;
        self.out.qp_time = run.qp_time;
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
        self.pb.set_sensed_clearance(&[], &self.dx0);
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

/// The terminal law u = K(x − x_a) + u_a (clipped to the input bounds) rolled
/// out over the horizon from `plan.x(0)` towards (δx_a, δu_a) = (`dxa`, `dua`);
/// from stage `free` (the first stage of the held input; N without move
/// blocking) on, the input of stage `free` is held.
fn rollout_terminal_law(d: &Design, free: usize, dxa: &[f64], dua: &[f64], plan: &mut Plan) {
    let (nx, nu, n) = (d.nx, d.nu, d.horizon);
    for k in 0..n {
        if k <= free {
            d.terminal_law(
                &plan.x[k * nx..(k + 1) * nx],
                dxa,
                dua,
                &mut plan.u[k * nu..(k + 1) * nu],
            );
        } else {
            plan.u.copy_within(free * nu..(free + 1) * nu, k * nu);
        }
        // simulate one step
        for i in 0..nx {
            let mut s = 0.0;
            for j in 0..nx {
                s += d.a[(i, j)] * plan.x[k * nx + j];
            }
            for j in 0..nu {
                s += d.b[(i, j)] * plan.u[k * nu + j];
            }
            plan.x[(k + 1) * nx + i] = s;
        }
    }
}

/// θ of the steady state nearest the state `dx0` (deviation): θ = M_x⁺ δx, scaled
/// into λZ_s (the cold start's artificial steady state).
fn nearest_steady_theta(
    d: &Design,
    mx_pinv: &nalgebra::DMatrix<f64>,
    dx0: &[f64],
    theta: &mut [f64],
) {
    let (nx, nu, nth) = (d.nx, d.nu, d.ntheta);
    // θ = M_x⁺ δx, scaled into λZ_s
    for t in 0..nth {
        theta[t] = (0..nx).map(|j| mx_pinv[(t, j)] * dx0[j]).sum();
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
        let v: f64 = (0..nth).map(|t| d.m_x[(i, t)] * theta[t]).sum();
        fit(v, d.x_lo[i], d.x_hi[i]);
    }
    for i in 0..nu {
        let v: f64 = (0..nth).map(|t| d.m_u[(i, t)] * theta[t]).sum();
        fit(v, d.u_lo[i], d.u_hi[i]);
    }
    let alpha = alpha.clamp(0.0, 1.0) * (1.0 - 1e-9);
    for t in 0..nth {
        theta[t] *= alpha;
    }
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
