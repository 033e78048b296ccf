//! The interior-point method: Mehrotra predictor–corrector iterations from a
//! cold or warm start (or the active-set start's solution), their stopping
//! tests, and the polish of a stalled solve.

use std::ops::ControlFlow;
use std::time::Instant;

use super::StructuredQp;
use super::dense::inf_norm;
use super::iterate::{advance, max_step, step_to_boundary};
use super::residuals::Residuals;
use crate::qp::{QpOutcome, QpStatus};

/// Merit above which the primal and dual variables take separate step lengths.
pub(super) const SEPARATE_STEPS_ABOVE: f64 = 1e-4;
/// Merit below which the KKT solves are refined (W then spans many decades).
const REFINE_BELOW: f64 = 1e-4;
/// Merit accepted as [`QpStatus::AlmostSolved`] when the iteration stalls or breaks down.
const REDUCED_TOL: f64 = 1e-5;
/// Best merit (× tol) from which one iteration without improvement ends the solve.
const STALL_NEAR: f64 = 10.0;
/// Step length below which an iteration counts as crawling.
const CRAWL_ALPHA: f64 = 0.05;
/// Crawling iterations in a row that trigger the one re-centring per solve.
const CRAWL_STEPS: u32 = 3;
/// Fraction to the boundary of the step length (cold starts, early iterations).
const TAU: f64 = 0.99;
/// Fraction to the boundary late in a solve and in every iteration of a warm solve.
const TAU_LATE: f64 = 0.9999;
/// Largest relative primal residual at which an iterate may prove a value bound.
pub(super) const BOUND_PRES: f64 = 1e-4;
/// Largest relative dual residual at which an iterate may prove a value bound (first order in it).
pub(super) const BOUND_DRES: f64 = 1e-5;

/// The state of one solve across its interior-point iterations.
struct IpmState {
    /// Factorisations so far (the active-set start's and the polish's included).
    iters: u32,
    /// Best merit so far, and iterations since it.
    best: f64,
    since_best: u32,
    /// Crawling steps in a row, and whether the solve was re-centred.
    short: u32,
    recentred: bool,
    /// Whether the current iterate is the best so far and not yet in `best`.
    cur_best: bool,
    /// Whether the corrector's KKT solves are refined (late iterations, where W
    /// is badly scaled).
    refine: bool,
    /// Whether the polish finished the solve.
    polished: bool,
}

impl StructuredQp {
    /// [`QpSolver::solve`](crate::qp::QpSolver::solve): the value bound at the
    /// last point (if asked), then the active-set start or a starting point, the
    /// interior-point iterations, and the hand-over of the end point.
    pub(super) fn solve_qp(&mut self, deadline: Option<Instant>) -> QpOutcome {
        self.stats.ir_steps = 0;
        self.reset_solve_state();
        let warm = self.opt.warm_start && self.req.warm_next && self.has_point;
        let confirming = std::mem::take(&mut self.req.floor_at_start);
        if warm
            && confirming
            && let Some(f) = self.req.value_floor
            && self.last_point_bounds_value(self.scale.csc * (f - self.given.c))
        {
            self.req.value_floor = None;
            self.req.warm_next = false;
            self.stats.warm_bounds += 1;
            tracing::trace!("structured QP: the last point bounds the value");
            return QpOutcome {
                status: QpStatus::NoDescent,
                iterations: 0,
            };
        }
        let (as_ok, iters) = self.start_point(warm, deadline);
        self.req.warm_next = false;
        // the value floor in the scaled objective (without its constant)
        let floor = self
            .req
            .value_floor
            .take()
            .map(|f| self.scale.csc * (f - self.given.c))
            .filter(|f| f.is_finite());
        let mut st = IpmState {
            iters,
            best: f64::INFINITY,
            since_best: 0,
            short: 0,
            recentred: false,
            cur_best: false,
            refine: true,
            polished: false,
        };
        let status = if as_ok {
            QpStatus::Solved
        } else {
            self.ipm_loop(&mut st, warm, floor, deadline)
        };
        self.finish_solve(status, &st, as_ok)
    }

    /// The per-solve state of the factorisation path, the refinement and A z, as
    /// a solve starts (and as the interior-point method starts after a failed
    /// active-set start).
    fn reset_solve_state(&mut self) {
        self.aset.az_of_last_point = false;
        self.kkt.ric_off = false;
        self.kkt.ir_floor = false;
        self.kkt.ir_stalls = 0;
        self.res.az_ok = false;
    }

    /// The active-set start (warm, when on) or the starting point of the
    /// interior-point method; returns whether the active-set start solved the
    /// QP, with the factorisations it spent.
    fn start_point(&mut self, warm: bool, deadline: Option<Instant>) -> (bool, u32) {
        let mut as_ok = false;
        let mut iters = 0u32;
        if warm && self.opt.formulation.active_set && self.mi > 0 && !self.cut_last {
            let t0 = Instant::now();
            let (ok, facts) = self.active_set_solve(deadline);
            as_ok = ok;
            iters = facts;
            if ok {
                self.stats.as_solved += 1;
            } else {
                self.stats.as_wasted += u64::from(facts);
                self.stats.as_wasted_ns += t0.elapsed().as_nanos() as u64;
                // the interior-point method starts as if the attempt had not run
                self.reset_solve_state();
                self.warm_point(true);
            }
        } else if warm {
            self.aset.az_of_last_point = false;
            self.warm_point(false);
        } else {
            self.initial_point();
        }
        (as_ok, iters)
    }

    /// The interior-point iterations until a stopping test ends the solve.
    fn ipm_loop(
        &mut self,
        st: &mut IpmState,
        warm: bool,
        floor: Option<f64>,
        deadline: Option<Instant>,
    ) -> QpStatus {
        self.ipm_pace.restart();
        loop {
            let r = self.residuals();
            let merit = match self.ipm_stop(&r, st, floor, deadline) {
                ControlFlow::Break(status) => return status,
                ControlFlow::Continue(merit) => merit,
            };
            st.iters += 1;
            if !self.newton_directions(st.refine) {
                return QpStatus::Infeasible;
            }
            self.take_step(st, merit, warm);
        }
    }

    /// The stopping tests at residuals `r` (converged, value bound, infeasible,
    /// stalled with the polish, iteration cap, deadline); `Continue` carries
    /// the iterate's merit. Records a new best merit and whether to refine.
    fn ipm_stop(
        &mut self,
        r: &Residuals,
        st: &mut IpmState,
        floor: Option<f64>,
        deadline: Option<Instant>,
    ) -> ControlFlow<QpStatus, f64> {
        let tol = self.opt.tol;
        if !(r.pres.is_finite() && r.dres.is_finite() && r.pobj.is_finite()) {
            return ControlFlow::Break(if st.best <= REDUCED_TOL {
                QpStatus::AlmostSolved
            } else {
                QpStatus::Failed
            });
        }
        let (gap, gap_rel) = self.gaps(r);

        tracing::trace!(
            iters = st.iters,
            pres = r.pres,
            dres = r.dres / r.dscale,
            gap,
            gap_rel,
            pobj = r.pobj,
            n_dyn = self.kkt.ldl.n_dyn,
            "structured IPM"
        );
        let merit = r.pres.max(r.dres / r.dscale).max(gap_rel.min(gap));
        // A new best is not copied: the step writes the next iterate into the
        // best buffers' storage after swapping them (see `cur_best`).
        st.cur_best = merit < st.best;
        if st.cur_best {
            st.best = merit;
            st.since_best = 0;
        } else {
            st.since_best += 1;
        }
        // Refinement pays only once W = λ⊘s spans many decades.
        st.refine = merit < REFINE_BELOW;
        if r.pres <= tol && r.dres <= tol * r.dscale && (gap <= tol || gap_rel <= tol) {
            return ControlFlow::Break(QpStatus::Solved);
        }
        if let Some(f) = floor
            && r.pres <= BOUND_PRES
            && r.dres <= BOUND_DRES * r.dscale
            && r.dobj >= f
        {
            return ControlFlow::Break(QpStatus::NoDescent);
        }
        // primal infeasibility certificate
        if r.by < 0.0 && r.aty_norm <= 1e-7 * (-r.by) {
            return ControlFlow::Break(QpStatus::Infeasible);
        }
        // Stalled at the accuracy floor: the best iterate is as good as it gets
        // after three iterations without a new best, or after one once the best
        // is within STALL_NEAR of the tolerance.
        let patience = if st.best <= STALL_NEAR * tol { 1 } else { 3 };
        if st.since_best >= patience && st.best <= REDUCED_TOL {
            return ControlFlow::Break(self.polish_best(st, deadline));
        }
        if st.iters >= self.opt.max_iter {
            return ControlFlow::Break(QpStatus::MaxIterations);
        }
        if !self.ipm_pace.next_fits(Instant::now(), deadline) {
            return ControlFlow::Break(QpStatus::Deadline);
        }
        ControlFlow::Continue(merit)
    }

    /// Before settling for the reduced accuracy, polishes the best iterate: the
    /// active set it points to, solved exactly ([`QpStatus::Solved`]); a failed
    /// polish leaves `best` as it is ([`QpStatus::AlmostSolved`]).
    fn polish_best(&mut self, st: &mut IpmState, deadline: Option<Instant>) -> QpStatus {
        if self.opt.formulation.active_set && self.mi > 0 {
            self.it.copy_from(&self.best);
            let (ok, facts) = self.active_set_polish(deadline);
            st.iters += facts;
            self.stats.polish_facts += u64::from(facts);
            if ok {
                self.stats.polish_solved += 1;
                st.polished = true;
                return QpStatus::Solved;
            }
        }
        QpStatus::AlmostSolved
    }

    /// The predictor and the corrector directions of the current iterate, with
    /// one factorisation (the corrector's solves refined if `refine`); `false`
    /// when the predictor certifies dual infeasibility.
    fn newton_directions(&mut self, refine: bool) -> bool {
        let mi = self.mi;
        for ((w, si), (l, s)) in self
            .work
            .w
            .iter_mut()
            .zip(self.work.sinv.iter_mut())
            .zip(self.it.lam.iter().zip(&self.it.s))
        {
            *si = 1.0 / s;
            *w = l * *si;
        }
        self.assemble_factor();
        // predictor
        for ((rc, s), l) in self.work.rc.iter_mut().zip(&self.it.s).zip(&self.it.lam) {
            *rc = s * l;
        }
        self.build_rhs();
        self.kkt_solve(false);
        // dual infeasibility: a recession direction
        if self.check_dual_infeasible() {
            return false;
        }
        self.recover();
        let a_aff = max_step(&self.it.s, &self.dir.ds, &self.it.lam, &self.dir.dl);
        let mu = self.it.mean_complementarity();
        let mut mu_aff = 0.0;
        for (((s, ds), l), dl) in self
            .it
            .s
            .iter()
            .zip(&self.dir.ds)
            .zip(&self.it.lam)
            .zip(&self.dir.dl)
        {
            mu_aff += (s + a_aff * ds) * (l + a_aff * dl);
        }
        if mi > 0 {
            mu_aff /= mi as f64;
        }
        let sigma = if mu > 0.0 {
            (mu_aff / mu).clamp(0.0, 1.0).powi(3)
        } else {
            0.0
        };
        self.dir.dsa.copy_from_slice(&self.dir.ds);
        self.dir.dla.copy_from_slice(&self.dir.dl);
        // corrector
        let smu = sigma * mu;
        for ((rc, (s, l)), (da, la)) in self
            .work
            .rc
            .iter_mut()
            .zip(self.it.s.iter().zip(&self.it.lam))
            .zip(self.dir.dsa.iter().zip(&self.dir.dla))
        {
            *rc = s * l + da * la - smu;
        }
        self.build_rhs();
        self.kkt_solve(refine);
        self.recover();
        true
    }

    /// The step along the corrector's direction: fractions to the boundary
    /// (separate primal and dual lengths above the merit threshold), A z carried
    /// on, and the one re-centring of a crawling solve.
    fn take_step(&mut self, st: &mut IpmState, merit: f64, warm: bool) {
        let mi = self.mi;
        // the primal and the dual fractions to the boundary, each scanned once
        let amax_p = step_to_boundary(&self.it.s, &self.dir.ds);
        let amax_d = step_to_boundary(&self.it.lam, &self.dir.dl);
        let amax = amax_p.min(amax_d);
        // Fraction to the boundary: 0.99, and 0.9999 in the late iterations, so
        // that the last steps remove the primal residual (it shrinks by 1 − α)
        // to far below the tolerance at no extra iteration, and in every
        // iteration of a warm start, whose first steps remove the new data's
        // residual; cold starts keep 0.99, the robust choice far from the
        // solution.
        let tau = if st.refine || warm { TAU_LATE } else { TAU };
        let alpha = (tau * amax).min(1.0);
        // far from the solution, the primal and the dual variables each go
        // as far as their own boundary allows (`docs/structured-qp.md`, "Separate
        // step lengths"); `alpha` (the shorter) still drives the crawl test
        let (alpha_p, alpha_d) = match self.opt.formulation.separate_steps_above {
            Some(t) if merit > t => ((tau * amax_p).min(1.0), (tau * amax_d).min(1.0)),
            _ => (alpha, alpha),
        };
        if st.cur_best {
            // keep the current (best) iterate: it becomes `best`, and the next
            // iterate is written over the old best (the same arithmetic as the
            // in-place step, without copying four vectors per iteration)
            std::mem::swap(&mut self.it, &mut self.best);
            st.cur_best = false;
            let (it, best, dir) = (&mut self.it, &self.best, &self.dir);
            advance(&mut it.z, Some(&best.z), &dir.dz, alpha_p, false);
            advance(&mut it.y, Some(&best.y), &dir.dy, alpha_d, false);
            advance(&mut it.s, Some(&best.s), &dir.ds, alpha_p, true);
            advance(&mut it.lam, Some(&best.lam), &dir.dl, alpha_d, true);
        } else {
            let (it, dir) = (&mut self.it, &self.dir);
            advance(&mut it.z, None, &dir.dz, alpha_p, false);
            advance(&mut it.y, None, &dir.dy, alpha_d, false);
            advance(&mut it.s, None, &dir.ds, alpha_p, true);
            advance(&mut it.lam, None, &dir.dl, alpha_d, true);
        }
        // A z of the new iterate: A_I dz is in `tm` from `recover`; add A_E dz
        // (the next residuals then need no product with A; the drift is a
        // rounding error per step, far below the tolerances)
        self.data
            .rows_mul(0, &self.dir.dz, &mut self.work.tm[..self.me]);
        for (a, t) in self.res.az.iter_mut().zip(&self.work.tm) {
            *a += alpha_p * t;
        }
        // Crawling (CRAWL_STEPS steps in a row shorter than CRAWL_ALPHA, as when
        // an L1 bound row and its slack's sign row are both nearly active):
        // re-centre the iterate once per solve, every s_i, λ_i ≥ √μ.
        if alpha < CRAWL_ALPHA {
            st.short += 1;
        } else {
            st.short = 0;
        }
        if st.short >= CRAWL_STEPS && !st.recentred && mi > 0 {
            let fl = self.it.mean_complementarity().sqrt();
            for i in 0..mi {
                self.it.s[i] = self.it.s[i].max(fl);
                self.it.lam[i] = self.it.lam[i].max(fl);
            }
            st.recentred = true;
            st.short = 0;
        }
    }

    /// The end of a solve: the iterate handed on (the best one if unconverged),
    /// the solution and the warm point unscaled.
    fn finish_solve(&mut self, status: QpStatus, st: &IpmState, as_ok: bool) -> QpOutcome {
        if st.cur_best {
            // stopped at a new best before stepping from it
            self.best.copy_from(&self.it);
        }
        if matches!(status, QpStatus::Solved | QpStatus::NoDescent) {
            self.best.z.copy_from_slice(&self.it.z);
        } else if st.best.is_finite() {
            // Unconverged: the last iterate may be the one a breakdown produced,
            // a poor warm start for the next QP.
            self.it.copy_from(&self.best);
        }
        self.aset.guess_certified = as_ok || st.polished;
        self.cut_last = status == QpStatus::Deadline;
        self.has_point = status.has_iterate() && self.it.z.iter().all(|v| v.is_finite());
        for j in 0..self.n {
            self.sol[j] = self.scale.dsc[j] * self.best.z[j];
            self.warm.z[j] = self.scale.dsc[j] * self.it.z[j];
        }
        let ic = 1.0 / self.scale.csc;
        for r in 0..self.me {
            self.warm.y[r] = self.scale.esc[r] * self.it.y[r] * ic;
        }
        for i in 0..self.mi {
            let e = self.scale.esc[self.me + i];
            self.warm.lam[i] = e * self.it.lam[i] * ic;
            self.warm.s[i] = self.it.s[i] / e;
        }
        tracing::trace!(
            ?status,
            iters = st.iters,
            refinements = self.stats.ir_steps,
            riccati_fallbacks = self.stats.riccati_fallbacks,
            "structured QP"
        );
        QpOutcome {
            status,
            iterations: st.iters,
        }
    }

    /// Whether the predictor direction dz certifies dual infeasibility
    /// (P dz ≈ 0, A_E dz ≈ 0, A_I dz ≤ 0, qᵀdz < 0).
    fn check_dual_infeasible(&mut self) -> bool {
        let qdz: f64 = self
            .data
            .q
            .iter()
            .zip(&self.dir.dz)
            .map(|(a, b)| a * b)
            .sum();
        if qdz >= 0.0 {
            return false;
        }
        let nrm = inf_norm(&self.dir.dz);
        if nrm == 0.0 || -qdz < 1e-6 * nrm * (1.0 + self.data.q_inf) {
            return false;
        }
        let eps = 1e-9 * (-qdz);
        self.data.p_mul(&self.dir.dz, &mut self.res.pz);
        let ok_p = inf_norm(&self.res.pz) <= eps;
        if !ok_p {
            return false;
        }
        self.data.a_mul(&self.dir.dz, &mut self.work.tm);
        let (me, tm) = (self.me, &self.work.tm);
        tm[..me].iter().all(|v| v.abs() <= eps) && tm[me..].iter().all(|v| *v <= eps)
    }
}
