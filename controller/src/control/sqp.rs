//! The SQP loop of one step: QPs about the current plan, a line search on V_N
//! after each, and the convergence decision (crate docs, "The solver").

use std::ops::ControlFlow;
use std::time::{Duration, Instant};

use super::{Controller, Status};
use crate::design::Design;
use crate::problem::{CostParts, Plan};
use crate::qp::QpStatus;

/// Margin by which every linearised avoidance row must be inactive at a QP
/// solution for the one-QP optimality certificate of [`Controller::step`].
///
/// The certificate: let z* solve the QP built at the current plan (to its
/// tolerance: status [`QpStatus::Solved`]), with every avoidance row strictly
/// inactive at z* ([`Problem::penalty_inactive`]), the true penalty of
/// eq. (15) zero at z* and no soft constraint violated. The
/// QP's convexified penalty h̃ ≥ 0 is then identically zero near z*, so z*
/// locally — hence, the QP being convex, globally — minimises the convex part
/// V_c of V_N (stage, terminal, offset and exact-penalty terms, exact in the
/// QP) over the convex feasible set. With the true penalty h ≥ 0 and h(z*) = 0,
/// V_N(z) = V_c(z) + h(z) ≥ V_c(z*) = V_N(z*) for every feasible z: z* is a
/// global minimiser (to the QP tolerance) and a confirming QP would return it.
///
/// [`Problem::penalty_inactive`]: crate::problem::Problem::penalty_inactive
const CERT_MARGIN: f64 = 1e-6;

/// Share of the SQP tolerance by which a QP must be able to lower V_N to be
/// solved to the end ([`QpSolver::stop_at_value_bound`]): the bound is only
/// first order in the decrease, so half the tolerance keeps the SQP's decision.
///
/// [`QpSolver::stop_at_value_bound`]: crate::qp::QpSolver::stop_at_value_bound
const NO_DESCENT_SHARE: f64 = 0.5;

/// Running state and totals of one step's SQP loop.
pub(super) struct SqpRun {
    /// V_N of the current plan.
    pub(super) v_cur: CostParts,
    /// QPs started.
    pub(super) sqp_iters: u32,
    /// Interior-point iterations summed over the QPs.
    pub(super) qp_iters: u32,
    /// QPs that converged (including those stopped with no descent left).
    pub(super) qp_converged: u32,
    /// Line-search trials refused for raising the avoidance cost.
    pub(super) refused: u32,
    /// A line search lowered V_N.
    pub(super) improved: bool,
    /// The loop ended converged.
    pub(super) converged: bool,
    /// Status of the last QP.
    pub(super) last_qp: Option<QpStatus>,
    /// Wall-clock time inside the backend's `solve`.
    pub(super) qp_time: Duration,
    /// The last QP's solution became the current plan (a full step).
    pub(super) full_step: bool,
    /// `qpp` holds a QP plan of this step.
    pub(super) qp_plan: bool,
    /// When the last QP returned.
    pub(super) last_qp_end: Option<Instant>,
}

impl SqpRun {
    /// How the step ends: no QP converged and none improved the candidate → the
    /// candidate (deadline fallback); converged → optimal; else the iteration limit.
    pub(super) fn status(&self) -> Status {
        if self.qp_converged == 0 && !self.improved {
            Status::DeadlineFallback
        } else if self.converged {
            Status::Optimal
        } else {
            Status::IterationLimit
        }
    }

    fn new(v_cand: CostParts) -> Self {
        SqpRun {
            v_cur: v_cand,
            sqp_iters: 0,
            qp_iters: 0,
            qp_converged: 0,
            refused: 0,
            improved: false,
            converged: false,
            last_qp: None,
            qp_time: Duration::ZERO,
            full_step: false,
            qp_plan: false,
            last_qp_end: None,
        }
    }
}

impl Controller {
    /// The SQP loop from the candidate (cost `v_cand`): QPs about the current plan,
    /// each followed by a line search on V_N, until converged, out of iterations
    /// or out of time. Leaves the best plan in `self.cur`.
    pub(super) fn sqp(&mut self, v_cand: CostParts, qp_deadline: Instant) -> SqpRun {
        self.cur.clone_from(&self.cand);
        let mut run = SqpRun::new(v_cand);
        self.pb.set_x0(&self.dx0);
        while run.sqp_iters < self.max_sqp {
            let now = Instant::now();
            if now >= qp_deadline
                || (run.sqp_iters > 0 && now + self.qp_est.mul_f64(1.1) > qp_deadline)
            {
                break;
            }
            if self.sqp_iteration(&mut run, qp_deadline).is_break() {
                break;
            }
        }
        run
    }

    /// One SQP iteration: a QP, its plan, the line search and the convergence
    /// decision. `Break` ends the loop.
    fn sqp_iteration(&mut self, run: &mut SqpRun, qp_deadline: Instant) -> ControlFlow<()> {
        let Some((status, dt)) = self.solve_qp(run, qp_deadline) else {
            return ControlFlow::Break(());
        };
        if status == QpStatus::NoDescent {
            run.qp_converged += 1;
            run.converged = true;
            return ControlFlow::Break(());
        }
        if status.converged() {
            run.qp_converged += 1;
            self.qp_est = if self.qp_est.is_zero() {
                dt
            } else {
                self.qp_est.mul_f64(0.7) + dt.mul_f64(0.3)
            };
        }
        if !status.has_iterate() || !self.read_qp_plan() {
            return ControlFlow::Break(());
        }
        run.qp_plan = true;
        match self.line_search(run, status.converged()) {
            Some((alpha, v)) => {
                if self.accept(run, alpha, v, status) {
                    return ControlFlow::Break(());
                }
            }
            None => {
                if status.converged() {
                    run.converged = true;
                }
                return ControlFlow::Break(());
            }
        }
        if status == QpStatus::Deadline {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }

    /// Linearises about the current plan and solves the QP; returns its status
    /// and wall-clock time, or `None` when the backend refused the new data.
    fn solve_qp(&mut self, run: &mut SqpRun, qp_deadline: Instant) -> Option<(QpStatus, Duration)> {
        self.pb.linearize(&self.cur, &self.sensed);
        if self.solver.update(&self.pb.qp).is_err() {
            return None;
        }
        // The last QP (previous SQP iteration, or the previous step: at these sample
        // times the unshifted point is close) is a good interior-point start.
        self.solver
            .warm_start_next(run.sqp_iters > 0 || self.has_prev);
        // A QP that cannot lower V_N by half the tolerance need not be solved:
        // the current plan is then converged (the usual end of a confirming QP).
        let v = run.v_cur.total();
        self.solver.stop_at_value_bound(
            v - NO_DESCENT_SHARE * self.decrease_tol(v),
            run.sqp_iters > 0 && run.full_step,
        );
        let tq = Instant::now();
        let res = self.solver.solve(Some(qp_deadline));
        let end = Instant::now();
        let dt = end.saturating_duration_since(tq);
        run.last_qp_end = Some(end);
        run.qp_time += dt;
        run.sqp_iters += 1;
        run.qp_iters += res.iterations;
        run.last_qp = Some(res.status);
        Some((res.status, dt))
    }

    /// Reads the QP's solution into `self.qpp`: inputs clipped to their bounds,
    /// states re-simulated from x̂. False when the solution is not finite.
    fn read_qp_plan(&mut self) -> bool {
        let z = self.solver.solution();
        if !z.iter().all(|v| v.is_finite()) {
            return false;
        }
        self.pb.read_solution(z, &mut self.qpp);
        let nx = self.pb.design.nx;
        self.qpp.x[..nx].copy_from_slice(&self.dx0);
        clip_u(&self.pb.design, &mut self.qpp);
        self.pb.simulate(&mut self.qpp);
        true
    }

    /// Backtracking line search on V_N along cur → QP plan (up to 8 halvings);
    /// the accepted trial is left in `self.trial`. Returns its step length and cost.
    fn line_search(&mut self, run: &mut SqpRun, qp_converged: bool) -> Option<(f64, CostParts)> {
        let mut alpha = 1.0;
        for _ in 0..8 {
            blend(&self.cur, &self.qpp, alpha, &mut self.trial);
            let v = self.pb.cost(&self.trial, &self.sensed);
            // A QP cut short (deadline, iteration cap) hands on an unconverged
            // iterate, whose plan may buy tracking with clearance: it is taken
            // only if it does not raise the avoidance cost as well, so a step
            // that ends at its budget never moves the plan deeper into the
            // sensed regions (crate docs, "Unconverged QPs").
            if v.total() < run.v_cur.total() {
                if qp_converged || v.avoid <= run.v_cur.avoid {
                    return Some((alpha, v));
                }
                run.refused += 1;
            }
            alpha *= 0.5;
        }
        None
    }

    /// Makes the accepted trial (step `alpha`, cost `v`) the current plan; true
    /// when the loop has converged: a full step of a converged QP that lowered
    /// V_N by less than the tolerance, or whose plan the one-QP certificate
    /// ([`CERT_MARGIN`]) proves optimal.
    fn accept(&mut self, run: &mut SqpRun, alpha: f64, v: CostParts, status: QpStatus) -> bool {
        run.full_step = alpha == 1.0;
        let dec = run.v_cur.total() - v.total();
        std::mem::swap(&mut self.cur, &mut self.trial);
        let small = dec <= self.decrease_tol(run.v_cur.total());
        run.v_cur = v;
        run.improved = true;
        // The certificate needs the QP solved to its tolerance: an `AlmostSolved`
        // QP stalled above it, at a merit that near a set point is small against the
        // cost's constant, and may certify a plan above the optimum.
        if alpha == 1.0
            && status.converged()
            && (small
                || (status == QpStatus::Solved
                    && v.avoid == 0.0
                    && v.clear == 0.0
                    && !v.slack_active
                    && self
                        .pb
                        .penalty_inactive(self.solver.solution(), CERT_MARGIN)))
        {
            run.converged = true;
            return true;
        }
        false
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
