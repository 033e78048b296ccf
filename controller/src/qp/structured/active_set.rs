//! The active-set start of warm solves (and the polish of stalled ones): the
//! last solution's active set held as equalities, solved by a multiplier
//! iteration on the interior-point method's own KKT matrix, corrected from the
//! signs, and accepted only by the interior-point convergence test.

use std::time::Instant;

use super::StructuredQp;
use super::residuals::Residuals;

/// Barrier weight of a row guessed active: an equality, enforced with the multiplier iteration.
pub(super) const AS_W: f64 = 1e8;
/// Barrier weight of a row guessed inactive: keeps pivots positive; the iteration removes its bias.
pub(super) const AS_W_OFF: f64 = 1e-10;
/// Factorisations (changes of guess + 1) before the interior-point method takes over.
const AS_FACT_MAX: u32 = 8;
/// Multiplier iterations per factorisation before a guess counts as inconsistent.
const AS_SOLVES: usize = 4;
/// Rows a change of guess after the first may drop at least (limited leaves).
pub(super) const AS_LEAVE_MIN: usize = 4;
/// Relative dual residual (× tol) at which the multiplier iteration counts as settled.
const AS_SETTLE_DRES: f64 = 1e-3;
/// Early flips: signs are read once the relative residuals are within this multiple of tol.
const EARLY_FLIP_TOL: f64 = 10.0;
/// Least contraction per solve above 10·tol: a slower multiplier iteration meets inconsistent rows.
const AS_STALL: f64 = 0.1;

/// The active-set start's state, kept across solves.
#[derive(Debug, Clone)]
pub(super) struct ActiveSet {
    /// The guess: inequality rows held as equalities.
    pub(super) act: Vec<bool>,
    /// Whether the factorisation in storage is that of the active-set start's
    /// matrix for the guess `fact_act`, on the current data up to the rows
    /// outside that guess (whose weight there is [`AS_W_OFF`]).
    pub(super) fact_valid: bool,
    /// The guess of the factorisation in storage (meaningful while `fact_valid`).
    pub(super) fact_act: Vec<bool>,
    /// The multipliers of the rows that may leave a guess, for the selection of
    /// `flip_signs` (capacity `mi`, allocated once).
    pub(super) leave_buf: Vec<f64>,
    /// Whether the last solve ended on a guess of the active-set start (or of
    /// the polish) that passed the convergence test: `fact_act` then holds it,
    /// and the next active-set start begins from it whole (weakly active rows).
    pub(super) guess_certified: bool,
    /// While `fact_valid`: `Some(k)` when rows inside the guess `fact_act`
    /// moved in place since that factorisation, all of them entering the first k
    /// stage blocks only (their `row_redo`), so the Riccati factorisation of
    /// blocks k.. still holds and the next one may start there (partial
    /// refactorisation); `None` when nothing inside the guess moved.
    pub(super) fact_stale: Option<u32>,
    /// The residuals of the last active-set solution, valid while `res_carry`:
    /// no residual evaluation and no rescaling since (see
    /// [`StructuredQp::residuals_carried`]).
    pub(super) res_last: Residuals,
    pub(super) res_carry: bool,
    /// `az` holds A z of the last point, as `last_point_bounds_value` left it for
    /// the active-set start (which then skips that product).
    pub(super) az_of_last_point: bool,
}

impl ActiveSet {
    /// No guess, no factorisation, for `mi` inequality rows.
    pub(super) fn new(mi: usize) -> ActiveSet {
        ActiveSet {
            act: vec![false; mi],
            fact_valid: false,
            fact_act: vec![false; mi],
            leave_buf: Vec::with_capacity(mi),
            guess_certified: false,
            fact_stale: None,
            res_last: Residuals::default(),
            res_carry: false,
            az_of_last_point: false,
        }
    }
}

/// The state of one run of the guess-and-correct loop.
struct Run {
    /// Factorisations spent.
    facts: u32,
    /// The next guess starts at the point of the last residual evaluation,
    /// whose products P z and Aᵀ(y, λ) `flip_signs` kept current.
    same_point: bool,
    /// The last residual evaluation formed (or kept) those products.
    products_ok: bool,
    /// The rows the last change of guess dropped or joined, whichever were
    /// more (none before the first change).
    prev_moved: Option<usize>,
}

/// How the multiplier iteration on one guess ended.
enum GuessEnd {
    /// The guess cannot be solved (non-finite, stalled or not settled).
    Failed,
    /// The signs changed the guess before the point settled.
    Changed,
    /// The point settled, with these residuals.
    Settled(Residuals),
}

impl StructuredQp {
    /// The active-set start: solves the QP with the rows of the last solution's
    /// active set as equalities and the others dropped, updates the guess from
    /// the signs of the result, and returns whether the iterate passed the
    /// interior-point method's own convergence test, with the factorisations
    /// spent. On `false` the iterate is meaningless (the caller re-runs the warm
    /// start).
    pub(super) fn active_set_solve(&mut self, deadline: Option<Instant>) -> (bool, u32) {
        self.guess_from_last_point();
        self.active_set_run(deadline)
    }

    /// Loads the last solve's end point and guesses its active set,
    /// 𝒜 = {λ_i > s̃_i}, with λ = 0 off it; after a certified active-set
    /// solve, 𝒜 also keeps that solve's guess whole (weakly active rows).
    pub(super) fn guess_from_last_point(&mut self) {
        let me = self.me;
        self.load_last_point();
        let kept = self.aset.guess_certified;
        for i in 0..self.mi {
            // s̃ = E s of the last point (`warm.s` holds s̃ / E); a certified
            // guess's rows stay, weakly active ones (λ = s = 0) included
            let act = (kept && self.aset.fact_act[i])
                || self.it.lam[i] > self.warm.s[i] * self.scale.esc[me + i];
            self.aset.act[i] = act;
            if !act {
                self.it.lam[i] = 0.0;
            }
        }
    }

    /// A z of the current z into `az`, which the residuals then use as it is.
    pub(super) fn fresh_az(&mut self) {
        self.data.a_mul(&self.it.z, &mut self.res.az);
        self.res.az_ok = true;
    }

    /// The polish of a stalled solve: from the interior-point iterate in
    /// (z, y, λ, s), the active set it points to ({λ_i > s_i}) goes through the
    /// active-set start's loop. Returns the same as
    /// [`StructuredQp::active_set_solve`]; on `false` the iterate is meaningless
    /// (the caller returns the best interior-point iterate, which `best` still
    /// holds).
    pub(super) fn active_set_polish(&mut self, deadline: Option<Instant>) -> (bool, u32) {
        for i in 0..self.mi {
            let act = self.it.lam[i] > self.it.s[i];
            self.aset.act[i] = act;
            if !act {
                self.it.lam[i] = 0.0;
            }
        }
        self.active_set_run(deadline)
    }

    /// The guess-and-correct loop of the active-set start and the polish, from
    /// the guess in `act` (with λ = 0 off it) at the point (z, y, λ).
    fn active_set_run(&mut self, deadline: Option<Instant>) -> (bool, u32) {
        if std::mem::take(&mut self.aset.az_of_last_point) {
            // the value-bound test's A z, at the same z (see `last_point_bounds_value`)
            self.res.az_ok = true;
        } else {
            self.fresh_az();
        }
        self.work.rc.fill(0.0);
        self.work.sinv.fill(0.0);
        let mut run = Run {
            facts: 0,
            same_point: false,
            products_ok: false,
            prev_moved: None,
        };
        self.as_pace.restart();
        while run.facts < AS_FACT_MAX {
            if !self.as_pace.next_fits(Instant::now(), deadline) {
                return (false, run.facts);
            }
            let carry = self.factorise_guess(&mut run);
            match self.settle_guess(&mut run, carry) {
                GuessEnd::Failed => return (false, run.facts),
                GuessEnd::Changed => continue,
                GuessEnd::Settled(last) => {
                    if self.flip_signs(last.dscale, &mut run.prev_moved) {
                        run.same_point = run.products_ok;
                        continue;
                    }
                    let ok = self.certify_guess(last, run.products_ok);
                    return (ok, run.facts);
                }
            }
        }
        (false, run.facts)
    }

    /// The guess's weights, and its factorisation: reused from the last solve
    /// when that ended on the same guess and the data moved only outside it
    /// (returns whether the last residuals carry over then), else factorised,
    /// in part after a change of guess on the Riccati path.
    fn factorise_guess(&mut self, run: &mut Run) -> bool {
        for (w, &a) in self.work.w.iter_mut().zip(&self.aset.act) {
            *w = if a { AS_W } else { AS_W_OFF };
        }
        let mut carry = false;
        if run.facts == 0
            && self.opt.formulation.reuse_factorisation
            && self.aset.fact_valid
            && self.aset.fact_stale.is_none()
            && self.aset.act == self.aset.fact_act
        {
            // the last solve ended on this guess's factorisation and the data
            // moved only outside the guess: the multiplier iteration corrects
            // for that (its residuals use the new data)
            self.stats.as_reused += 1;
            carry = self.aset.res_carry;
        } else {
            run.facts += 1;
            // After a change of guess on the Riccati factorisation of the last
            // guess, only the blocks up to the last one a changed row touches
            // are factorised anew.
            let redo = if self.aset.fact_valid && self.partial_possible() {
                let mut redo = self.aset.fact_stale.unwrap_or(0);
                for ((&a, &f), &rr) in self
                    .aset
                    .act
                    .iter()
                    .zip(&self.aset.fact_act)
                    .zip(&self.asm.row_redo)
                {
                    if a != f {
                        redo = redo.max(rr);
                    }
                }
                redo as usize
            } else {
                usize::MAX
            };
            self.assemble_factor_from(redo);
            self.aset.fact_act.copy_from_slice(&self.aset.act);
            self.aset.fact_valid = true;
        }
        carry
    }

    /// The multiplier iteration on the equality-constrained QP of the guess:
    /// each step is the Newton step of the interior-point method with r_c = 0,
    /// s = 0 on the active rows and λ = 0 on the others, so its fixed point is
    /// the exact solution; with the weights above it contracts by ~1e-8 per step.
    fn settle_guess(&mut self, run: &mut Run, mut carry: bool) -> GuessEnd {
        let tol = self.opt.tol;
        let mut last_pres = f64::INFINITY;
        for solves in 0..AS_SOLVES {
            self.pin_active_set();
            // the carried residuals leave P z and Aᵀ(y, λ) unevaluated
            run.products_ok = !carry;
            let r = if std::mem::take(&mut carry) {
                self.residuals_carried()
            } else if std::mem::take(&mut run.same_point) {
                self.residuals_from_products()
            } else {
                self.residuals()
            };
            if !(r.pres.is_finite() && r.dres.is_finite()) {
                return GuessEnd::Failed;
            }
            if r.pres <= 0.1 * tol && r.dres <= AS_SETTLE_DRES * tol * r.dscale {
                return GuessEnd::Settled(r);
            }
            if r.pres > AS_STALL * last_pres && r.pres > EARLY_FLIP_TOL * tol {
                // stalled: the guess is inconsistent (see AS_STALL)
                return GuessEnd::Failed;
            }
            last_pres = r.pres;
            if self.opt.formulation.early_flips
                && solves > 0
                && r.pres <= EARLY_FLIP_TOL * tol
                && r.dres <= EARLY_FLIP_TOL * tol * r.dscale
                && self.flip_signs(r.dscale, &mut run.prev_moved)
            {
                // A point within 10× the IPM's own tolerance already shows rows
                // whose sign is wrong: the guess changes, so the step that would
                // settle a point about to be left is skipped.
                run.same_point = run.products_ok;
                return GuessEnd::Changed;
            }
            self.multiplier_step();
        }
        // the guess is inconsistent (more active rows than the QP can meet at
        // once, or a degenerate set): the interior-point method takes over
        GuessEnd::Failed
    }

    /// One step of the multiplier iteration: r_c = 0 (and 1 ⊘ s unused),
    /// rhs_z = −r_d − A_Iᵀ W r_i; λ_𝒜 += W (A_𝒜 dz + r_𝒜), z += dz, y += dy,
    /// A z carried on.
    fn multiplier_step(&mut self) {
        let (me, mi) = (self.me, self.mi);
        self.build_rhs_active_set();
        self.kkt_solve(false);
        let tm = &mut self.work.tm;
        self.data.rows_mul(0, &self.dir.dz, tm);
        for i in 0..mi {
            if self.aset.act[i] {
                self.it.lam[i] += self.work.w[i] * (tm[me + i] + self.res.rp[me + i]);
            }
        }
        for (z, d) in self.it.z.iter_mut().zip(&self.dir.dz) {
            *z += d;
        }
        for (y, d) in self.it.y.iter_mut().zip(&self.dir.dy) {
            *y += d;
        }
        for (a, t) in self.res.az.iter_mut().zip(tm.iter()) {
            *a += t;
        }
    }

    /// The settled point of a guess that no longer changes, made a point of the
    /// interior-point method (s ≥ 0, λ ≥ 0) and certified by its own convergence
    /// test, from the multiplier iteration's last residuals `last` unless the
    /// clamping moved it. A clamped λ_i leaves Aᵀ(y, λ) as in `flip_signs` (z
    /// and P z do not move, nor A z), so the products of the last evaluation
    /// stay current unless that evaluation carried them over unevaluated
    /// (`products_ok` false).
    fn certify_guess(&mut self, last: Residuals, products_ok: bool) -> bool {
        let (me, mi, tol) = (self.me, self.mi, self.opt.tol);
        let mut clamped = false;
        for i in 0..mi {
            if self.aset.act[i] {
                let l = self.it.lam[i];
                if l < 0.0 {
                    self.it.lam[i] = 0.0;
                    clamped = true;
                    if products_ok {
                        self.data.add_row(me + i, -l, &mut self.res.aty);
                    }
                }
            } else if self.it.s[i] < 0.0 {
                self.it.s[i] = 0.0;
                clamped = true;
            }
        }
        let r = match (clamped, products_ok) {
            (false, _) => last,
            (true, true) => self.residuals_from_products(),
            (true, false) => self.residuals(),
        };
        let (gap, gap_rel) = self.gaps(&r);
        let ok = r.pres <= tol && r.dres <= tol * r.dscale && (gap <= tol || gap_rel <= tol);
        if ok {
            // r_d and its norms of this end point, for the next reused start
            self.aset.res_last = r;
            self.aset.res_carry = true;
        }
        ok
    }

    /// The active-set start's sign update: an active row with λ < −tol·`dscale`
    /// leaves (λ = 0), an inactive row that A z violates by more than the tolerance
    /// (row-relative) joins. Returns whether the guess changed. A leaving row's
    /// multiplier is taken out of Aᵀ(y, λ) in `aty`, so that the products of the
    /// last residual evaluation stay those of the point (the joining rows have
    /// λ = 0 already) and the next guess's first evaluation needs neither P z nor
    /// Aᵀ(y, λ) anew.
    ///
    /// `prev_moved` holds the number of rows the run's last change dropped or
    /// joined, whichever were more (`None` before its first change), and is set
    /// to this change's. After the first change, with a leave cap `Some(c)`
    /// (`Formulation::leave_cap`), at most max(c, that number) rows leave: those
    /// with the most negative multipliers (ties at the cut leave together). A
    /// change that joined many rows (a newly sensed obstacle's) may be followed
    /// by as many leaving: each of them is a row the QP may not need.
    pub(super) fn flip_signs(&mut self, dscale: f64, prev_moved: &mut Option<usize>) -> bool {
        let (me, tol) = (self.me, self.opt.tol);
        let lam_thr = tol * dscale;
        // the multiplier at or below which a row may leave
        let mut cut = -lam_thr;
        if let (Some(c), Some(p)) = (self.opt.formulation.leave_cap, *prev_moved) {
            let cap = c.max(p).max(1);
            let buf = &mut self.aset.leave_buf;
            buf.clear();
            buf.extend(
                self.aset
                    .act
                    .iter()
                    .zip(&self.it.lam)
                    .filter(|&(&a, &l)| a && l < -lam_thr)
                    .map(|(_, &l)| l),
            );
            if buf.len() > cap {
                let (_, &mut kth, _) = buf.select_nth_unstable_by(cap - 1, f64::total_cmp);
                cut = kth;
            }
        }
        let mut changed = false;
        let (mut left, mut joined) = (0usize, 0usize);
        for i in 0..self.mi {
            let r = me + i;
            if self.aset.act[i] {
                let l = self.it.lam[i];
                if l < -lam_thr && l <= cut {
                    self.aset.act[i] = false;
                    self.it.lam[i] = 0.0;
                    changed = true;
                    left += 1;
                    self.data.add_row(r, -l, &mut self.res.aty);
                }
            } else if self.res.az[r] - self.data.b[r] > tol * (1.0 + self.data.b[r].abs()) {
                self.aset.act[i] = true;
                changed = true;
                joined += 1;
            }
        }
        *prev_moved = Some(left.max(joined));
        changed
    }

    /// s = 0 on the rows guessed active, s = b − A z and λ = 0 on the others (so
    /// that the residual of an inactive row is zero and that of an active one is
    /// A z − b).
    pub(super) fn pin_active_set(&mut self) {
        let me = self.me;
        for i in 0..self.mi {
            if self.aset.act[i] {
                self.it.s[i] = 0.0;
            } else {
                self.it.s[i] = self.data.b[me + i] - self.res.az[me + i];
                self.it.lam[i] = 0.0;
            }
        }
    }

    /// The Newton right-hand side of the active-set start (r_c = 0): W r_i is
    /// formed over the rows of the guess only, A_Iᵀ(W r_i) as a scatter over their
    /// entries. An inactive row's r_i is s + A z − b with s = b − A z, zero up to
    /// one rounding, and its weight is [`AS_W_OFF`]: its term is ~1e-26 of an
    /// active row's, so leaving it out changes nothing but rounding, and the
    /// product costs the guess's entries instead of all of A_I's.
    fn build_rhs_active_set(&mut self) {
        let me = self.me;
        let tz = &mut self.work.tz;
        tz[..self.n].fill(0.0);
        for (i, (&a, (&w, &rp))) in self
            .aset
            .act
            .iter()
            .zip(self.work.w.iter().zip(&self.res.rp[me..]))
            .enumerate()
        {
            if a {
                self.data.add_row(me + i, w * rp, tz);
            }
        }
        self.rhs_from();
    }
}
