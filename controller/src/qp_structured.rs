//! A structure-exploiting interior-point QP backend for the multistage MPC QP.
//!
//! # Problem
//! The same QP as [`crate::qp`]: min ½zᵀPz + qᵀz s.t. A_E z = b_E (the first
//! `n_eq` rows of A) and A_I z + s = b_I, s ≥ 0 (the remaining rows).
//!
//! # Method: Mehrotra predictor–corrector primal–dual IPM
//! With multipliers y (equalities) and λ ≥ 0 (inequalities) the residuals are
//!
//! ```text
//! r_d = P z + q + A_Eᵀ y + A_Iᵀ λ,   r_e = A_E z − b_E,   r_i = A_I z + s − b_I,
//! ```
//!
//! and one Newton step, after eliminating ds = −r_i − A_I dz and
//! dλ = W (A_I dz + r_i) − r_c ⊘ s with W = diag(λ ⊘ s), solves the reduced,
//! quasi-definite KKT system
//!
//! ```text
//! [ P + A_Iᵀ W A_I + δ I    A_Eᵀ ] [dz]   [ −r_d − A_Iᵀ (W r_i − r_c ⊘ s) ]
//! [ A_E                   −δ I  ] [dy] = [ −r_e                          ]
//! ```
//!
//! twice per iteration (affine predictor with r_c = s∘λ; corrector with
//! r_c = s∘λ + ds_a∘dλ_a − σμ, σ = (μ_aff/μ)³), with one factorisation. A solve
//! whose steps stay shorter than 0.05 for three iterations is re-centred once
//! (every s_i, λ_i ≥ √μ). The
//! static regularisation δ (1e-11, on the equilibrated matrix) and a dynamic
//! one on tiny pivots keep the LDLᵀ without pivoting stable (a quasi-definite matrix is strongly
//! factorisable, Vanderbei 1995); late in a solve (merit below 1e-4), up to three
//! steps of iterative refinement against the unregularised matrix remove the bias
//! of δ from the corrector's direction (the predictor's direction only sets σ, and
//! is refined only after a dynamic regularisation), stopping early once a
//! step no longer halves the residual (late in a solve it sits at its rounding
//! floor) and undoing a step that grew it; after two directions of a QP whose
//! first step stalled, the QP's remaining directions are not refined unless a
//! pivot was regularised.
//!
//! Per iteration the products with the data are: A_Iᵀ in each right-hand side,
//! A_I in each recovery of (ds, dλ), and Aᵀ(y, λ) and P z for the residuals.
//! A z is not recomputed: the starting point computes it, and each step carries
//! it on as A z + α A dz, from the A_I dz of the corrector's recovery and an
//! A_E dz (about 40 % of the nonzeros). The drift is one rounding error per step,
//! far below the tolerances. Compared with recomputing A z in every residual,
//! this saves 1.6 % of the instructions of the first 100 replayed UAV steps. W = λ ⊘ s and 1 ⊘ s
//! take one division per row and iteration.
//!
//! **Separate step lengths.** While the merit (the largest of the relative
//! residuals and the gap) is above 1e-4 (`StructuredOptions::separate_steps_above`),
//! the primal variables (z, s) and the dual ones (y, λ) each take their own
//! fraction-to-the-boundary length α_p and α_d; below it, the shorter one for both.
//! The primal residual still shrinks by exactly 1 − α_p (A_I dz + ds = −r_i); the
//! dual one becomes (1 − α_d) r_d + (α_p − α_d) P dz, which the next iteration's
//! residuals, computed afresh, account for. Found by printing the blocking
//! component of each ratio test in a crawling N = 150 take-off QP: one pair at a
//! time (an L1 state-bound row and its slack's sign row, stage after stage) held
//! both step lengths at 1e-3. Measured (replays without deadlines, factorisations
//! per step): N = 150 take-off (first 300 steps) 13.65 → 12.49, first 2000 steps
//! of the N = 150 flight 5.78 → 5.32, of an N = 100 realtime run 1.46 → 1.40;
//! the N = 50 flight 0.79 either way, ball-on-plate t1 4.08 → 4.10; cold solves
//! of recorded QPs (test `separate_step_lengths_match_clarabel`) UAV 138 → 128
//! iterations, ball-on-plate t1 / t2 204 → 192 / 191. Without the merit
//! threshold, a warm ball-on-plate t2 QP ended 1.3e-6 above Clarabel's objective
//! (the dual test is relative to the largest data norm); with it at 1e-3, the
//! polish finished fewer truncated iterates (test
//! `polish_finishes_late_interior_point_iterates`). The crawl re-centring
//! (above) still tests the shorter length.
//!
//! # Active-set start (warm solves)
//! Between the QPs of one closed loop the optimal active set rarely changes, and
//! an interior-point method cannot exploit that: even from the last solution it
//! needs two or more iterations to bring s∘λ back to zero. So a warm-started
//! solve first guesses that the last solution's active set 𝒜 = {i : λ_i > s_i}
//! still holds, in the manner of a primal–dual active-set method (Hintermüller,
//! Ito & Kunisch 2002; Bergounioux, Ito & Kunisch 1999):
//!
//! 1. Hold the rows of 𝒜 as equalities and drop the others (λ_i = 0). This is
//!    the Newton step above with r_c = 0, s = 0 on 𝒜, λ = 0 off 𝒜 and the
//!    weights W_i = 1e8 on 𝒜 and 1e-10 off it. The same assembly and
//!    factorisation are used, so the Riccati path applies. Repeating the step
//!    with the same factorisation (λ_𝒜 += W (A_𝒜 dz + r_𝒜)) is a multiplier
//!    iteration. Its fixed point is the exact KKT point of the equality-constrained
//!    QP: the step's dual residual is −A_offᵀ W_off A_off dz, and each step
//!    contracts the primal residual by ≈ h / (h + W) for a curvature h. It counts
//!    as settled at a relative primal residual ≤ 0.1·tol and a dual one
//!    ≤ 1e-3·tol. A guess that does not settle within four solves is inconsistent
//!    (more active rows than the QP can meet at once) or degenerate (a direction
//!    held only by W_off).
//! 2. Update the guess from the signs: an active row with λ_i < −tol leaves, an
//!    inactive row violated by more than tol (row-relative) joins. Then
//!    refactorise, at most 8 factorisations in all.
//!
//!    **Limited leaves.** After the first change of guess of a run, a change
//!    drops at most max(4, the rows the previous change dropped) rows: those
//!    with the most negative multipliers (`StructuredOptions::leave_cap`,
//!    `AS_LEAVE_MIN`); joins are not limited. Found in the UAV take-off, whose
//!    plans saturate the thrust at the start of the horizon and its lower bound
//!    at the end, with θ coupling the two ends: a change that dropped the 3
//!    rows at the first switching point made the 11 lower-bound rows of stages
//!    39–49 come out negative; dropping them all made the 22 upper-bound rows of
//!    stages 0–10 negative, and so on (12, 22, 42 rows), until the multiplier
//!    iteration stalled at the 5th factorisation or cycled through 4 guesses up
//!    to the 8th; the interior-point method then needed 7–8 iterations more.
//!    A growth of the dropped set beyond 4 rows is what the cap refuses: a run
//!    that drops many rows at its first change (an obstacle passed) may go on
//!    dropping as many. Measured (test `limited_leaves_match_clarabel`, the
//!    warm take-off QPs: 99 → 70 factorisations without obstacles, 101 → 78
//!    with 8 spheres; bench window with 8 spheres fixed 2 m ahead, 600 steps:
//!    take-off steps 15–19 15/2/12/3/12 → 4/6/5/2/5 factorisations, 0.86 →
//!    0.82 per step; replays without deadlines, first 2000 steps: N = 50 flight
//!    1.98 → 1.97, N = 150 flight 5.32 → 5.33, ball-on-plate t1 4.10 either way;
//!    whole flights 0.79 and 0.82 either way). Tried instead: a fixed cap from
//!    the second change on of 1, 2, 3, 4, 6, 8 or 12 rows (N = 50 flight 2.18,
//!    2.03, 2.00, 1.99, 1.99, 1.99, 1.98; N = 150 5.52 … 5.34), a cap of 1 from
//!    the first change (2.67 and 6.61), and a cap on leaves only at a feasible
//!    point (2.09 / 2.01 for 1 / 2 rows).
//!
//!    **Weakly active rows.** A row of a certified guess whose multiplier came
//!    out within the threshold below zero ends with λ_i = s_i = 0, so the next
//!    start's {λ_i > s_i} would drop it, and the next QP, moved a little, then
//!    violates it and takes it back at the cost of a factorisation. So after a
//!    certified active-set solve (or polish) the next guess keeps that guess's
//!    rows whole (test `certified_guess_keeps_weakly_active_rows`). The
//!    ball-on-plate at rest did this at every step: its keep-in rows lay on the
//!    plate's edge with λ ≈ 0. Replays without deadlines, `c717297` → this:
//!    ball-on-plate t1 5.66 → 4.74 factorisations per step (2 → 1 at rest),
//!    111.7 → 102.2 M instructions; UAV obstacle window 992.1 → 994.3 M;
//!    N = 150 take-off (1500 steps) 7.75 → 7.74 factorisations per step.
//!
//!    **Early flips.** The signs are read as soon as the point comes within ten
//!    times the interior-point method's own tolerance (relative residuals
//!    ≤ 10·tol), usually after the first step, not only once it has settled: a
//!    guess that is about to change needs no second step. A point short of that
//!    settles first, because a step that contracts poorly (the ball-on-plate's,
//!    at times) gives signs that send the guess astray: reading them after every
//!    step cost the ball-on-plate 14 % more factorisations. The final guess is
//!    still settled and certified as in 3. `StructuredOptions::early_flips`
//!    (default `true`) turns it off. Measured with callgrind (replay, no
//!    deadline), against settling every guess: obstacle-crossing window of the
//!    UAV flight (steps 755–814) 1626 → 1526 M instructions (−6.2 %) at a
//!    threshold of tol, 1480 → 1397 M (−5.6 %) more from tol to 10·tol (the
//!    first step often ends at 1–5·tol; 100·tol to 1e5·tol gain nothing more);
//!    300-step take-off 4.00 → 3.87 G, then 3.77 → 3.73 G; ball-on-plate t1
//!    159.4 → 152.3 M, then unchanged (151.0 M); hover window unchanged (809 →
//!    805 M).
//!
//!    A change of guess leaves the point where it is, so the new guess's first
//!    residual evaluation reuses the last one's products P z and Aᵀ(y, λ); only
//!    the leaving rows' multipliers (set to 0) are taken out of Aᵀ(y, λ)
//!    (`flip_signs`). Obstacle window 1397 → 1369 M (−2.0 %), ball-on-plate t1
//!    151.0 → 149.9 M.
//!
//!    **Partial refactorisation.** The new guess changes the weights of its
//!    changed rows only, and the Riccati recursion runs backward in time: blocks
//!    after the last stage a changed row touches (through a leaf's neighbours
//!    for an obstacle slack) have the same entries as in the last factorisation,
//!    so only blocks 0..=k are factorised anew; the later ones keep theirs, and
//!    their globals' parts join the global block in the order of a full
//!    factorisation, so the result is the same to the bit (test
//!    `partial_refactorisation_equals_full`). On the replayed UAV flight a change
//!    of guess refactorises 64 % of the blocks on average; obstacle window 1194 →
//!    1133 M instructions (−5.1 %), whole-flight p99 1.44 → 1.35–1.37 ms.
//!    The assembly and the leaves' elimination are partial too: every storage
//!    location has an owner (`BlockLdl::owner`: block k owns its diagonal
//!    block, G_k, E_{k−1} and its leaves' entries; the global block and the
//!    leaves without neighbours belong to all), a row's entries lie in blocks
//!    up to the last one it touches, and only the owners 0..=k and the global
//!    one are copied, summed and eliminated, in the order of a full assembly;
//!    the storage of the later blocks still holds their last assembly with its
//!    leaves eliminated. Counts unchanged; obstacle window 845.5 → 821.8 M
//!    instructions (−2.8 %), the bench's N = 150 take-off window 1871 → 1804 M
//!    (−3.6 %), ball-on-plate t1 74.34 → 74.47 M (+0.2 %: its partial
//!    refactorisations are few, and most of them redo block 0 only). The
//!    same holds at a new QP's first factorisation when rows inside the last
//!    guess moved in place (an SQP iteration re-linearises the avoidance rows):
//!    the blocks those rows enter are refactorised with the rest of the change.
//!    `StructuredOptions::partial_refactor` (default `true`) turns both off.
//! 3. A guess that no longer changes gives s = max(b − Az, 0) off 𝒜 and
//!    λ = max(λ, 0) on 𝒜. This point is returned as [`QpStatus::Solved`] only if it
//!    passes the interior-point method's own convergence test below. It is then
//!    exact up to rounding: s∘λ = 0, and its violation is at the rounding level.
//!    A clamped λ_i is taken out of Aᵀ(y, λ) as in a change of guess, so the
//!    test's residuals need no new products P z, Aᵀ(y, λ) (ball-on-plate t1
//!    78.6 → 77.8 M instructions, obstacle window 915.6 → 909.6 M).
//!
//! The multiplier iteration's right-hand side needs A_Iᵀ W r_i over the rows of
//! the guess only: an inactive row's r_i is zero up to one rounding and its
//! weight 1e-10, so the product is a scatter over the guess's entries
//! (`build_rhs_active_set`; obstacle window 863.7 → 846.7 M, ball-on-plate
//! 74.8 → 74.4 M, iteration counts unchanged).
//!
//! Anything else hands the QP to the interior-point method, from its usual warm
//! start. The outcome's `iterations` counts the factorisations of both. A
//! multiplier iteration that stalls (the primal residual shrinks by less than
//! 10× in a solve while still above 10·`tol`: rows that cannot all hold at
//! once) hands over at once (`AS_STALL`).
//!
//! **After a failed start** the QP has moved too far for the last active set,
//! and the interior-point method's warm start is widened: its complementarity
//! floor μ_w grows with the new primal residual by 0.1 instead of 2e-4
//! (`WARM_MU_RESIDUAL_AS`). With 2e-4 a UAV QP whose new primal residual was
//! ~0.05 started at μ_w ~1e-5, and its steps jammed at lengths 1e-8…1e-5 on
//! the input bounds until the crawl re-centring, 26 iterations in all (an
//! obstacle window step of the replayed flight). Measured together with the
//! stall exit (replays without deadlines; code `b6c51ae` → this): the UAV
//! flight's 14 failed starts and its cold first step 185 → 139 interior-point
//! iterations, obstacle window 1096.4 → 992.0 M instructions (−9.5 %);
//! ball-on-plate t1 6.46 → 5.66 factorisations per step, 127.5 → 111.7 M
//! instructions (−12.4 %); first 1500 steps of an N = 150 flight 8.67 → 7.75
//! factorisations per step (−11 %).
//!
//! **Reusing the last factorisation.** The start's matrix depends only on the
//! data and the guess: the weights are the constants 1e8 and 1e-8, not the
//! iterate's λ ⊘ s. So when the previous solve ended on the start's own
//! factorisation, and the new guess is the same, the first factorisation is
//! skipped if the data changed only where it does not matter:
//! * q, P, the equality rows and the scaling are unchanged (the in-place update
//!   of "Updates" below; any other update drops the factorisation), and
//! * every entry of A that moved lies in a row outside the guess. Such a row
//!   enters the matrix with the weight 1e-8 only, so the factorised matrix
//!   differs from the new one by 1e-8·Δ(aaᵀ). The multiplier iteration computes
//!   its residuals from the new data, so its fixed point is still the exact
//!   solution, and it contracts as before.
//!
//! Its first residual evaluation is carried over as well: r_d = P z + q +
//! Aᵀ(y, λ) does not change when only rows with λ = 0 moved, so only r_p and
//! bᵀ(y, λ) are recomputed (`residuals_carried`; hover window of the replayed
//! flight 893 → 817 M instructions, −8.6 %).
//!
//! A moved entry inside the guess (an active avoidance row, re-linearised)
//! changes the matrix by 1e8·Δ(aaᵀ): the start then factorises, but with the
//! partial refactorisation (below) only from the last stage block such a row
//! enters (`fact_stale`; obstacle window 1133 → 1095 M instructions, −3.4 %).
//! Without it, the factorisation is dropped. The reused
//! start costs no factorisation, and `iterations` counts none for it. Measured
//! (replay, no deadline): the whole UAV flight needs 1.00 factorisations per
//! step instead of 1.64, and the median step takes 1.34 instead of 2.01 ms. The
//! ball-on-plate t1 recording (15 s, mostly its transient) never reuses, because
//! its active avoidance rows move at every QP there. At its set point it does:
//! over a 75 s run, 233 of 330 QPs started from the last factorisation.
//!
//! Measured by replaying recorded runs (`replay`, no deadline):
//! * UAV, whole flight: the active-set start finishes 17 675 of 17 691 QPs. The
//!   step needs 1.64 factorisations instead of 2.41 IPM iterations, with a p99 of
//!   5 instead of 8.
//! * Ball-on-plate t1: it finishes 83 of 100 QPs. The median step needs 2
//!   factorisations instead of 5.
//! * N = 150 take-off: it finishes 491 of 908. The rest pay up to 8
//!   factorisations before the interior-point method: 16.6 against 16.4 per step.
//!
//! # Factorisation: the block structure
//! The KKT unknowns are ordered block by block: block k holds the primal
//! variables of stage k (x_k, u_k and its slacks, from [`crate::qp::Layout`])
//! followed by the multipliers of the equality rows whose first stage is k
//! (x(0) = x̂ and x_{k+1} = A x_k + B u_k for k = 0). The globals (θ, the
//! y_a slacks, and any equality row that touches only globals) form a last
//! block. Every row and every entry of P that touches stages k and k+1 only
//! then lands in the diagonal block k, in the off-diagonal block E_k (rows of
//! block k+1 × block k) or in the arrow G_k (globals × block k): the KKT
//! matrix is **block-tridiagonal with an arrow**, and it is factorised by a
//! block LDLᵀ over dense stage blocks:
//!
//! ```text
//! M_k ← M_k − Ê_{k−1} D_{k−1}⁻¹ Ê_{k−1}ᵀ,  G_k ← G_k − Ĝ_{k−1} D_{k−1}⁻¹ Ê_{k−1}ᵀ,
//! M_k = L_k D_k L_kᵀ,  Ê_k = E_k L_k⁻ᵀ,  Ĝ_k = G_k L_k⁻ᵀ,
//! M_G ← M_G − Σ_k Ĝ_k D_k⁻¹ Ĝ_kᵀ,  M_G = L_G D_G L_Gᵀ.
//! ```
//!
//! The structure is *detected* from the layout and the CSC patterns: any row
//! on (x_N, θ) — the terminal equality, the invariant terminal set of issue 10,
//! λZ_s rows, general rows on (x_k, u_k) — fits without special code, which a
//! hand-written Riccati recursion with θ as augmented state would need for each
//! new kind of row. The per-stage work is that of a Riccati recursion:
//! the *leaves* — primal stage variables with a positive quadratic cost whose
//! every KKT neighbour is a non-leaf of the same block (the avoidance slacks)
//! — are eliminated first by scalar pivots, each a small rank-one update of
//! the states of its rows, so the dense blocks hold only states, inputs, the
//! bound slack and the dynamics multipliers (29 wide for the UAV instead of
//! 37); the dense kernels skip structural zeros (Ê_k is nonzero only in the multiplier columns, because
//! E_k couples the dynamics multipliers to x_{k+1} only). The cost per
//! iteration is linear in N. A leaf whose L entries come out all zero (the
//! slack of a vacant avoidance slot, whose row is 0·y − σ ≤ β) skips its Schur
//! updates and its terms in the solve, which are all p·0·0 or 0·r (the UAV
//! has 8 slots per output point and senses 0–3 obstacles at a time): obstacle
//! window 821.8 → 801.1 M instructions (−2.5 %), N = 150 take-off window 1804
//! → 1763 M, ball-on-plate t1 74.47 → 74.56 M; counts unchanged.
//!
//! # Default: the Riccati elimination of the same blocks
//! When the detected pattern has the dynamics form (every row of E_k a single
//! entry pairing x_{k+1} with a multiplier), the factorisation runs the blocks
//! backward instead, as a Riccati recursion (module `riccati`): the pair
//! (x_{k+1}, λ_k) is eliminated with its explicit inverse, which adds
//! [A B]ᵀ P_{k+1} [A B] (from the nonzeros of A and B only) to stage k, and
//! only the inputs are then factorised densely; the L1-priced state-bound
//! slack is eliminated in closed form, in a form without cancellation. The
//! generic block LDLᵀ above stays as the fallback of any iteration whose
//! recursion fails its cancellation test or overflows (and of the rest of that
//! QP's iterations), as the path for any
//! structure the recursion does not cover (an equality row other than the
//! dynamics inside a stage, whose multiplier it would eliminate before the
//! states), and as the second formulation of the
//! tests (`riccati_kkt_solve_equals_generic`). Measured (callgrind, the UAV
//! take-off window of a recorded flight): 7.7 → 6.5 M instructions per
//! interior-point iteration, whole step included; ball-on-plate −7 % per step.
//!
//! # Termination, deadline, infeasibility
//! * Converged when the primal residual of every row is below `tol` relative to
//!   that row (1 + max(|b_r|, |(Az)_r|): a far bound must not loosen the test of
//!   the dynamics rows), the dual residual is below `tol` relative to the data
//!   norms, and the duality gap is below `tol` absolute or relative to the whole
//!   cost including its constant ([`QpData::obj_offset`]). The gap is taken
//!   against the corrected dual objective d̃ of the value bound below, so it is
//!   sᵀλ − r_pᵀ(y, λ): the plain dual objective adds r_dᵀz, a dual residual at
//!   its rounding floor (2e-10 relative) times a z measured from the origin
//!   of the deviation variables, which held hover QPs of the replayed UAV
//!   flight one iteration short of the test until they stalled as
//!   `AlmostSolved` (whole flight 2.61 → 2.56 IPM iterations per step).
//! * The deadline is checked before each iteration; the best iterate so far
//!   (smallest max of relative residuals and gap) is returned with
//!   [`QpStatus::Deadline`] (or [`QpStatus::MaxIterations`]).
//! * Stall: once the best merit is ≤ 1e-5, the solve stops after three
//!   iterations without a new best, or after one once it is within 10·`tol`
//!   (the KKT solves are then at their rounding floor, and a worse merit is a
//!   breakdown). The best iterate is then **polished**: the active set it points
//!   to, {i : λ_i > s_i}, goes through the loop of the active-set start (guess,
//!   multiplier iteration, sign update, at most 8 factorisations). If that
//!   passes the convergence test, the QP is [`QpStatus::Solved`] exactly;
//!   otherwise the best iterate is returned as [`QpStatus::AlmostSolved`]. Found
//!   by the warm-started closed-loop test (test `polish_finishes_late_interior_point_iterates`
//!   now drives it directly): a ball-on-plate t2 QP whose IPM, at
//!   α_aff = 0.037 and σ = 0.88, let the corrector raise μ from 5.2e-8 to
//!   1.4e-5, and stopped 1.6e-5 above Clarabel's objective. Polished, it matches
//!   Clarabel. Tried as an early exit for every solve (polish once the merit is
//!   below 1e-2 … 1e-6): ball-on-plate t1 6.82 → 6.46–6.85 factorisations per
//!   step, UAV unchanged, N = 150 15.19 → 15.47–15.60; not kept.
//! * Value bound ([`QpSolver::stop_at_value_bound`], for the SQP's confirming
//!   QP): for any λ ≥ 0 and any feasible x, ½xᵀPx + qᵀx ≥ −½zᵀPz − bᵀ(y, λ) +
//!   r_dᵀx (expand P(x−z) ⪰ 0 and the rows' signs), so at an iterate with a
//!   small dual residual the optimal value is at least the corrected dual
//!   objective d̃ = −½zᵀPz − bᵀ(y, λ) + r_dᵀz, to first order in r_d(x* − z). The
//!   solve stops with [`QpStatus::NoDescent`] once d̃ + `obj_offset` ≥ the
//!   floor, with the primal residual ≤ `BOUND_PRES` (1e-4) and the dual residual ≤
//!   `BOUND_DRES` (1e-5) (both relative, as in the convergence test). On the
//!   replayed UAV flight d̃ predicted the confirming QPs' V_N decrease to
//!   within 20 % of it or 1e-5·V_N, from the warm start itself in two thirds
//!   of them; no QP that stopped at a floor 0.5·`sqp_tol`·V_N below V_N would
//!   have decreased V_N by more than `sqp_tol`·V_N, for `sqp_tol` from 1e-4
//!   down to 1e-7 (4737 confirming QPs; ball-on-plate and N = 150 likewise).
//!
//!   When the caller marks the QP as confirming (the SQP's iteration after a
//!   full step, re-linearised at the last QP's own solution), the same test runs
//!   first at the last solve's end point, before any factorisation
//!   (`StructuredQp::last_point_bounds_value`), with s = max(b_I − A_I z, 0).
//!   Its costs are ordered so that a failing test costs little: an estimate of
//!   the new dual residual from the entries the in-place update moved,
//!   max |ΔA_ij λ_i| (`moved_dual`; exact to the printed digits on the
//!   replays), then A z and the primal residual (that A z is handed on to the
//!   active-set start), then the products P z and Aᵀ(y, λ). This removed the
//!   confirming QP's factorisation wherever the re-linearisation moved no row
//!   with a multiplier: 2726 of the replayed UAV flight's QPs (13 037 → 10 244
//!   factorisations), the ball-on-plate's third SQP iterations along the plate's
//!   edge (16 QPs, 4.44 → 4.10 factorisations per step), 346 of the N = 150
//!   run's. Each of those 3065 QPs, solved on to the end instead, had its
//!   optimum within 4.2e-7·V_N of V_N (the floor allows 0.5·`sqp_tol` = 5e-5).
//!   The UAV take-off's confirming QPs fail the estimate (2e-4 against 1e-5:
//!   the re-linearised rows carry multipliers) at no cost. Test
//!   `value_bound_at_the_last_point_stops_only_below_the_optimum`.
//! * Primal infeasibility: a Farkas certificate (y, λ ≥ 0) with bᵀ(y, λ) < 0
//!   and ‖Aᵀ(y, λ)‖∞ ≤ 1e-7·|bᵀ(y, λ)|; dual infeasibility: a direction with
//!   P dz, A_E dz ≈ 0, A_I dz ≤ 0 and qᵀdz < 0. Both are reported as
//!   [`QpStatus::Infeasible`].
//!
//! # Updates
//! `update` keeps the Ruiz scaling (D, E, c) while the new data's column norms
//! stay within a factor 2 of those of the last full equilibration. Between SQP
//! iterations and steps only a few avoidance entries of A move (a median of 154
//! of 8159 on the UAV flight) and q stays; then only those entries, their
//! row-wise copies and their barrier pairs are rescaled, bit-identical to the
//! full update (`StructuredQp::update_in_place`, tested against it).
//!
//! A moved row whose own norm left that factor is re-equilibrated alone: its
//! E_r gives it back the norm of the last full equilibration, all its entries
//! are rescaled, and the update stays in place if the columns it enters still
//! pass (test `in_place_row_equilibration_keeps_the_qp`). The ball-on-plate's
//! product rows change their norms by factors 0.04 to 4 along the plate's edge;
//! the full Ruiz pass they triggered in 14 of 99 updates cost ~335 k
//! instructions each, as much as a whole step at rest. Replays without
//! deadlines: ball-on-plate t1 88.4 → 83.4 M instructions (all 99 updates in
//! place), UAV take-off 2846.1 → 2800.5 M, hover 773.8 → 760.9 M, obstacle
//! window 946.2 → 960.6 M (one more update in place there moves the
//! trajectory: 5.20 → 5.33 factorisations per step).
//!
//! # Allocation
//! Every buffer is allocated in [`StructuredQp::new`]; `update` and `solve`
//! do not allocate (tested with a counting global allocator, through the full
//! update, the in-place update and its row re-equilibration).

use std::time::Instant;

use crate::qp::{QpData, QpError, QpOutcome, QpSolver, QpStatus};

mod riccati;

/// Settings of the structured backend.
#[derive(Debug, Clone, Copy)]
pub struct StructuredOptions {
    /// Relative feasibility and gap tolerance.
    pub tol: f64,
    /// Maximum interior-point iterations.
    pub max_iter: u32,
    /// Honour [`QpSolver::warm_start_next`]: start from the last primal–dual point
    /// with re-centred slacks and multipliers instead of the cold initial point.
    pub warm_start: bool,
    /// Factorise by the Riccati elimination of the stage blocks when the
    /// structure allows it (see `riccati`); `false` keeps the generic dense
    /// block LDLᵀ (the second formulation the tests compare against).
    pub riccati: bool,
    /// Before a warm-started interior-point solve, try the last solution's active
    /// set (see "Active-set start" in the module docs): a QP whose optimal active
    /// set did not change is then solved exactly by one factorisation.
    pub active_set: bool,
    /// Let the active-set start begin from the previous solve's factorisation
    /// when it holds the same guess and the data moved only outside it (see
    /// "Active-set start"); `false` refactorises every time (the second
    /// formulation the tests compare against).
    pub reuse_factorisation: bool,
    /// Let the active-set start change its guess as soon as its multiplier
    /// iteration's point comes within 10× the interior-point tolerance and shows a wrong
    /// sign, instead of settling the point first (see "Active-set start", early
    /// flips); `false` settles every guess (the second formulation the tests
    /// compare against).
    pub early_flips: bool,
    /// After a change of guess in the active-set start, let the Riccati
    /// recursion refactorise only the stage blocks up to the last one the
    /// changed rows touch, keeping the factorisation of the later ones (see
    /// "Active-set start", partial refactorisation); `false` refactorises all
    /// of them (the second formulation the tests compare against).
    pub partial_refactor: bool,
    /// Step the primal (z, s) and the dual (y, λ) variables by their own
    /// fraction-to-the-boundary lengths while the iterate's merit is above this
    /// (see "Separate step lengths" in the module docs); `None` takes one length
    /// for both in every iteration (the second formulation the tests compare
    /// against).
    pub separate_steps_above: Option<f64>,
    /// In the active-set start, let a change of guess after the first one drop at
    /// most max(this, the rows the previous change dropped) rows, those with
    /// the most negative multipliers (see "Active-set start", limited leaves);
    /// `None` drops every row whose multiplier has the wrong sign at once (the
    /// second formulation the tests compare against).
    pub leave_cap: Option<usize>,
}

impl Default for StructuredOptions {
    fn default() -> Self {
        StructuredOptions {
            tol: 1e-8,
            max_iter: 60,
            warm_start: true,
            riccati: true,
            active_set: true,
            reuse_factorisation: true,
            early_flips: true,
            partial_refactor: true,
            separate_steps_above: Some(SEPARATE_STEPS_ABOVE),
            leave_cap: Some(AS_LEAVE_MIN),
        }
    }
}

impl StructuredOptions {
    /// The settings a scenario's `controller.solver` asks for (at least 60
    /// interior-point iterations; the Riccati path on).
    pub fn from_config(sc: &common::scenario::SolverConfig) -> StructuredOptions {
        StructuredOptions {
            tol: sc.qp_tol,
            max_iter: sc.qp_max_iter_for(common::scenario::QpBackend::Structured),
            warm_start: sc.qp_warm_start,
            riccati: true,
            active_set: true,
            reuse_factorisation: true,
            early_flips: true,
            partial_refactor: true,
            separate_steps_above: Some(SEPARATE_STEPS_ABOVE),
            leave_cap: Some(AS_LEAVE_MIN),
        }
    }
}

/// Merit above which the primal and dual variables take separate step lengths
/// (module docs, "Separate step lengths").
const SEPARATE_STEPS_ABOVE: f64 = 1e-4;
const STATIC_REG: f64 = 1e-11;
const DYN_EPS: f64 = 1e-13;
const DYN_DELTA: f64 = 1e-7;
const IR_MAX: usize = 3;
/// Shortest run of the Riccati assembly's copy list that is copied as a slice.
const RUN_MIN: usize = 16;
/// Iterative refinement stops once a correction fails to shrink the KKT residual
/// below this fraction of the previous one (and a correction that grew it is
/// undone). Late in a solve the residual sits at its rounding floor (W spans
/// ~20 decades): on the replayed UAV flight, every correction past the first
/// left it within 10 % of where it was, so the fixed IR_MAX rounds cost two
/// extra solves and KKT products per direction for nothing.
const IR_STALL: f64 = 0.5;
/// Merit (max of relative residuals and gap) below which the KKT solves are refined.
const REFINE_BELOW: f64 = 1e-4;
/// Merit accepted as [`QpStatus::AlmostSolved`] when the iteration stalls or breaks down.
const REDUCED_TOL: f64 = 1e-5;
/// Best merit, as a multiple of the tolerance, from which the first iteration that
/// fails to improve it ends the solve as [`QpStatus::AlmostSolved`] (Clarabel's
/// "insufficient progress" exit). Near the tolerance the KKT solves sit at their
/// rounding floor (W spans ~20 decades) and a step that worsens the merit is a
/// breakdown, not a detour: on the replayed UAV flight, the QPs that ended
/// `AlmostSolved` after three such steps spent 955 iterations past their best
/// iterate; with this exit their count fell from 319 to 200 of 17 900 QPs and the
/// IPM iterations per step from 3.36 to 3.28.
const STALL_NEAR: f64 = 10.0;
/// Step length below which an iteration counts as crawling.
const CRAWL_ALPHA: f64 = 0.05;
/// Crawling iterations in a row that trigger the one re-centring per solve.
const CRAWL_STEPS: u32 = 3;
/// Fraction to the boundary of the step length.
const TAU: f64 = 0.99;
/// Fraction to the boundary once the merit is below [`REFINE_BELOW`], and in
/// every iteration of a warm-started solve.
const TAU_LATE: f64 = 0.9999;
/// Largest relative primal residual at which an iterate may prove a value bound
/// ([`QpSolver::stop_at_value_bound`]).
const BOUND_PRES: f64 = 1e-4;
/// Largest relative dual residual at which an iterate may prove a value bound:
/// the bound is first-order in it.
const BOUND_DRES: f64 = 1e-5;
/// Warm start: complementarity floor relative to the last point's mean s∘λ.
const WARM_MU_FACTOR: f64 = 10.0;
/// Warm start: complementarity floor per unit of the new primal residual at the
/// old point (measured: UAV take-off 10.6 → 7.5 iterations per step, whole
/// 200-step UAV loop 4.7 → 3.7, ball-on-plate t1/t2 9.6/12.3 → 8.0/9.6).
const WARM_MU_RESIDUAL: f64 = 2e-4;
/// Warm start: complementarity floor per unit of the new dual residual at the old
/// point, relative like the dual test (measured, 1e-3…2e-2: UAV 200-step loop 5.19
/// → 5.13 IPM iterations per step, ball-on-plate t1 / t2 8.68 / 11.90 → 8.32 / 11.74,
/// the replayed flight 3.28 → 3.26; 2e-2 helps the ball-on-plate more, the UAV less).
const WARM_MU_DUAL: f64 = 2e-3;
/// Warm start: absolute complementarity floor.
const WARM_MU_MIN: f64 = 1e-8;
/// Warm start after a failed active-set start: the primal-residual factor of
/// μ_w, in place of [`WARM_MU_RESIDUAL`]. The interior-point method then only
/// runs on the QPs whose solution moved too far for the last active set (a newly
/// sensed obstacle, a saturation reached), and there 2e-4 left μ_w ~1e-5 against
/// a primal residual ~0.05: the first steps jammed at lengths 1e-8…1e-5 until the
/// crawl re-centring. Measured (interior-point iterations after the failed starts
/// of the replayed UAV flight, 14 QPs, plus its cold first step; factorisations per
/// step of the replayed ball-on-plate t1 and of the first 1500 steps of a replayed
/// N = 150 flight, all without deadlines, before the stall exit [`AS_STALL`]):
/// 2e-4: 185, 6.46, 8.67; 2e-3: 155, 6.08;
/// 2e-2: 157, 5.70; 5e-2: 150, 5.59; **0.1: 139, 5.66, 7.87**; 0.5: 136, 5.93; 1:
/// 136, 6.10.
const WARM_MU_RESIDUAL_AS: f64 = 0.1;
/// Active-set start: barrier weight of a row guessed active (an equality,
/// enforced by this penalty and the multiplier iteration), and of a row guessed
/// inactive (λ = 0; the small weight only keeps the pivots of variables whose
/// every row is inactive positive, and the iteration removes its bias).
const AS_W: f64 = 1e8;
/// See [`AS_W`]. Its bias is the first step's dual residual −A_offᵀ W_off A_off dz.
/// At 1e-8 it was ~4e-9 after the large first steps of the ball-on-plate, above
/// the settle threshold (`AS_SETTLE_DRES`·tol·dscale ≈ 1e-9), so those QPs took
/// a second solve. Measured (replays without deadlines, 1e-8 → 1e-10, code
/// `4714b5c`): ball-on-plate t1 102.2 → 93.8 M instructions, 4.74 → 4.44
/// factorisations per step; UAV 300-step take-off 3097.8 → 2847.7 M, obstacle
/// window 994.3 → 971.0 M; N = 150 take-off 7.74 per step either way. 1e-12 gave
/// the same counts; AS_W at 1e7 or 1e9 instead of 1e8 was worse.
const AS_W_OFF: f64 = 1e-10;
/// Active-set start: factorisations (active-set changes + 1) before the
/// interior-point method takes over, and multiplier iterations per factorisation.
const AS_FACT_MAX: u32 = 8;
const AS_SOLVES: usize = 4;
/// Active-set start: rows a change of guess after the first may drop at least
/// (module docs, "Active-set start", limited leaves).
const AS_LEAVE_MIN: usize = 4;
/// Active-set start: dual residual, relative to the tolerance, at which the
/// multiplier iteration counts as converged.
const AS_SETTLE_DRES: f64 = 1e-3;
/// Active-set start, early flips: the signs of a point are read once its
/// relative residuals are within this multiple of the tolerance (module docs,
/// "Active-set start", step 2).
const EARLY_FLIP_TOL: f64 = 10.0;
/// Active-set start: a multiplier iteration that shrinks the primal residual by
/// less than this factor in one solve, while it is still above
/// [`EARLY_FLIP_TOL`] times the tolerance, has met a guess that its rows cannot
/// all hold (more active rows than the QP can meet, or dependent ones: the
/// penalised iteration then only finds their least-squares compromise), and
/// hands over to the interior-point method at once instead of after
/// [`AS_SOLVES`] solves. In a 300-step N = 150 take-off, 77 of 150 failed starts
/// failed at their first factorisation that way, the primal residual stuck at
/// 1e-6…0.09 (with the exit: 7.87 → 7.75 factorisations per step over the first
/// 1500 steps of the N = 150 flight); the replayed N = 50 flight's starts finish
/// the same QPs with it.
const AS_STALL: f64 = 0.1;
/// Ruiz equilibration passes.
const RUIZ_ITERS: usize = 4;
/// Bounds of the equilibration factors.
const SCALE_MIN: f64 = 1e-4;
const SCALE_MAX: f64 = 1e4;
/// Column-norm drift (factor) up to which an update keeps the last equilibration.
const RESCALE_DRIFT: f64 = 2.0;

/// Where the diagonal blocks sit in the dense KKT storage.
#[derive(Debug, Clone)]
struct BlockShape {
    /// Offset of each diagonal block (stage blocks, then the global block).
    doff: Vec<usize>,
    /// Size of each diagonal block.
    bsz: Vec<usize>,
    /// Start of the E and G storage (after the diagonal blocks).
    tail: usize,
}

/// Σ a_i b_i c_i over the common length, in four independent partial sums:
/// a single running sum is bound by the floating-point add latency.
#[inline(always)]
fn dot3(a: &[f64], b: &[f64], c: &[f64]) -> f64 {
    let n = a.len().min(b.len()).min(c.len());
    let (a, b, c) = (&a[..n], &b[..n], &c[..n]);
    let mut acc = [0.0f64; 4];
    let (ac, bc, cc) = (a.chunks_exact(4), b.chunks_exact(4), c.chunks_exact(4));
    let (ar, br, cr) = (ac.remainder(), bc.remainder(), cc.remainder());
    for ((x, y), z) in ac.zip(bc).zip(cc) {
        for l in 0..4 {
            acc[l] += x[l] * y[l] * z[l];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for ((x, y), z) in ar.iter().zip(br).zip(cr) {
        s += x * y * z;
    }
    s
}

/// Σ a_i b_i over the common length, in four independent partial sums.
#[inline(always)]
fn dot2(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let (ac, bc) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ar, br) = (ac.remainder(), bc.remainder());
    for (x, y) in ac.zip(bc) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ar.iter().zip(br) {
        s += x * y;
    }
    s
}

/// dst ← (`SET`: 0, else dst) + Σ_t c_t · src\[o_t..o_t + dst.len()\] over the
/// terms (c_t, o_t), four per pass over `dst`: the one kernel of the dense
/// updates (the rank updates of the stage blocks, the Riccati products). The
/// vectors here are 4 to 20 entries long, so a pass (loads, stores, loop
/// control) costs more than its multiply–adds.
#[inline(always)]
fn comb_terms<const SET: bool>(
    dst: &mut [f64],
    src: &[f64],
    terms: impl IntoIterator<Item = (f64, usize)>,
) {
    let mut pend = [(0.0, 0usize); 4];
    let (mut np, mut first) = (0, SET);
    for t in terms {
        pend[np] = t;
        np += 1;
        if np == 4 {
            if first {
                comb::<true>(dst, src, &pend);
            } else {
                comb::<false>(dst, src, &pend);
            }
            (np, first) = (0, false);
        }
    }
    if first {
        if np == 0 {
            for x in dst.iter_mut() {
                *x = 0.0;
            }
        }
        comb::<true>(dst, src, &pend[..np]);
    } else {
        comb::<false>(dst, src, &pend[..np]);
    }
}

/// dst += Σ_t c_t · src\[o_t..o_t + dst.len()\] (`SET`: dst = Σ …) for up to four
/// terms (c_t, o_t), in one pass over `dst` (no terms: `dst` unchanged).
#[inline(always)]
fn comb<const SET: bool>(dst: &mut [f64], src: &[f64], terms: &[(f64, usize)]) {
    let len = dst.len();
    let sl = |o: usize| &src[o..o + len];
    let put = |x: &mut f64, v: f64| {
        if SET {
            *x = v;
        } else {
            *x += v;
        }
    };
    match *terms {
        [(c0, o0), (c1, o1), (c2, o2), (c3, o3)] => {
            let (a0, a1, a2, a3) = (sl(o0), sl(o1), sl(o2), sl(o3));
            for i in 0..len {
                put(
                    &mut dst[i],
                    c0 * a0[i] + c1 * a1[i] + c2 * a2[i] + c3 * a3[i],
                );
            }
        }
        [(c0, o0), (c1, o1), (c2, o2)] => {
            let (a0, a1, a2) = (sl(o0), sl(o1), sl(o2));
            for i in 0..len {
                put(&mut dst[i], c0 * a0[i] + c1 * a1[i] + c2 * a2[i]);
            }
        }
        [(c0, o0), (c1, o1)] => {
            let (a0, a1) = (sl(o0), sl(o1));
            for i in 0..len {
                put(&mut dst[i], c0 * a0[i] + c1 * a1[i]);
            }
        }
        [(c0, o0)] => {
            for (x, &a) in dst.iter_mut().zip(sl(o0)) {
                put(x, c0 * a);
            }
        }
        _ => {}
    }
}

/// Rows t..n of the four columns j..j+4 of the column-major n×n matrix `l`.
#[inline(always)]
fn below4(l: &[f64], n: usize, j: usize, t: usize) -> [&[f64]; 4] {
    let len = n - t;
    let col = |c: usize| &l[c * n + t..c * n + t + len];
    [col(j), col(j + 1), col(j + 2), col(j + 3)]
}

/// Block-tridiagonal-arrow LDLᵀ with dense stage blocks.
#[derive(Debug, Clone)]
struct BlockLdl {
    /// Number of stage blocks.
    nb: usize,
    /// Offsets of each block in the KKT vector (nb + 2 entries: stage blocks, global, end).
    boff: Vec<usize>,
    /// Offset of each diagonal block (nb + 1, global last) in `m`.
    doff: Vec<usize>,
    /// Offsets of E_k (k < nb − 1) in `m`.
    eoff: Vec<usize>,
    /// Active rows (positions in block k+1) of E_k, flattened with `erp`.
    erow: Vec<usize>,
    erp: Vec<usize>,
    /// Active global positions (rows of every G_k).
    gact: Vec<usize>,
    /// Offsets of G_k in `m`.
    goff: Vec<usize>,
    /// Expected pivot sign of each KKT position (+1 primal, −1 multiplier).
    signs: Vec<i8>,
    /// All dense storage (column-major diagonal blocks, row-major E and G rows).
    m: Vec<f64>,
    /// Pivots.
    d: Vec<f64>,
    /// Reciprocal pivots.
    dinv: Vec<f64>,
    /// Scratch for the global updates.
    tmp: Vec<f64>,
    /// First nonzero column of each E row (same indexing as `erow`).
    est: Vec<usize>,
    /// First nonzero column of each G row (k · |gact| + a).
    gst: Vec<usize>,
    /// Number of dynamic regularisations in the last factorisation.
    n_dyn: usize,
    /// Core (block) positions come first; leaves are positions ncore.. of the KKT vector.
    ncore: usize,
    /// Offset of the leaf pivots and of the leaf–core entries in `m`.
    ld_off: usize,
    lo_off: usize,
    /// Neighbours (core positions) of each leaf, CSR.
    lptr: Vec<usize>,
    lnbr: Vec<usize>,
    /// Schur updates (core destination, slot a, slot b) of each leaf, CSR.
    lsp: Vec<usize>,
    lsch: Vec<(u32, u32, u32)>,
    /// Leaves are ordered by stage block: those of blocks ..k are ..`lend[k]`
    /// (nb + 1 entries).
    lend: Vec<usize>,
    /// The leaves without neighbours (a pivot only, owned by no stage block:
    /// eliminated in every factorisation, partial or not), ascending.
    lfree: Vec<usize>,
    /// Owner of each leaf: its stage block, or nb for a free one.
    lown: Vec<u32>,
    /// Whether each leaf's L entries were all zero at its last elimination.
    lzero: Vec<bool>,
    /// Dynamically regularised leaf pivots of each owner at its last
    /// elimination (nb + 1 entries).
    ldyn: Vec<u32>,
    /// The Riccati elimination of the stage blocks, when it applies.
    ric: Option<riccati::Plan>,
    /// Whether the last factorisation is the Riccati one.
    ric_active: bool,
    /// Factorisations that fell back from the Riccati to the generic path (since
    /// construction; in the trace of every QP).
    ric_fallbacks: u64,
}

impl BlockLdl {
    fn bsize(&self, k: usize) -> usize {
        self.boff[k + 1] - self.boff[k]
    }

    /// The owner of storage location `l`, for the partial assembly: stage block
    /// k owns its diagonal block, G_k, E_{k−1} (the rows of block k) and its
    /// leaves' entries; the global block, the free leaves (and anything beyond
    /// the storage) belong to nb, which every assembly includes. The entries of
    /// an inequality row all lie in blocks up to the last one it touches.
    fn owner(&self, l: usize) -> usize {
        let nb = self.nb;
        let ng = self.bsize(nb);
        let e_start = self.doff[nb] + ng * ng;
        let g_start = self.goff.first().copied().unwrap_or(self.ld_off);
        if l < e_start {
            self.doff.partition_point(|&o| o <= l) - 1
        } else if l < g_start {
            self.eoff.partition_point(|&o| o <= l)
        } else if l < self.ld_off {
            self.goff.partition_point(|&o| o <= l) - 1
        } else if l < self.lo_off {
            self.lown[l - self.ld_off] as usize
        } else if l < self.m.len() {
            self.lown[self.lptr.partition_point(|&t| t <= l - self.lo_off) - 1] as usize
        } else {
            nb
        }
    }

    /// Dense LDLᵀ in place of the column-major n×n block `m` (lower part used),
    /// left-looking: column j is updated by the finished columns k < j with
    /// L\[j,k\] ≠ 0 (so the sparse slack columns placed first in the block cost
    /// almost nothing), four columns per pass over column j, then its pivot is
    /// taken with dynamic regularisation by expected sign. On return the strict
    /// lower part holds the unit L, `d` the pivots.
    fn factor_dense(m: &mut [f64], n: usize, d: &mut [f64], signs: &[i8], n_dyn: &mut usize) {
        let m = &mut m[..n * n];
        let d = &mut d[..n];
        for j in 0..n {
            let (done, rest) = m.split_at_mut(j * n);
            let colj = &mut rest[j..n];
            // colj −= Σ_k L[j, k] d_k L[j.., k] over the nonzero L[j, k]
            let terms = (0..j).filter_map(|k| {
                let ljk = done[k * n + j];
                (ljk != 0.0).then(|| (-(ljk * d[k]), k * n + j))
            });
            comb_terms::<false>(colj, done, terms);
            let mut p = colj[0];
            if signs[j] > 0 {
                if p <= DYN_EPS {
                    p = DYN_DELTA;
                    *n_dyn += 1;
                }
            } else if p >= -DYN_EPS {
                p = -DYN_DELTA;
                *n_dyn += 1;
            }
            d[j] = p;
            colj[0] = p;
            let inv = 1.0 / p;
            for v in &mut colj[1..] {
                *v *= inv;
            }
        }
    }

    /// In place: r ← L⁻¹ r, L unit lower (column-major n×n).
    fn fwd(l: &[f64], n: usize, r: &mut [f64]) {
        Self::fwd_from(l, n, r, 0);
    }

    /// In place: r ← L⁻¹ r where r\[..st\] = 0; four columns per pass.
    fn fwd_from(l: &[f64], n: usize, r: &mut [f64], st: usize) {
        let l = &l[..n * n];
        let r = &mut r[..n];
        let mut j = st;
        while j + 4 <= n {
            // the 4×4 diagonal triangle
            let c0 = j * n;
            let c1 = c0 + n;
            let c2 = c1 + n;
            let r0 = r[j];
            let r1 = r[j + 1] - l[c0 + j + 1] * r0;
            let r2 = r[j + 2] - l[c0 + j + 2] * r0 - l[c1 + j + 2] * r1;
            let r3 = r[j + 3] - l[c0 + j + 3] * r0 - l[c1 + j + 3] * r1 - l[c2 + j + 3] * r2;
            r[j + 1] = r1;
            r[j + 2] = r2;
            r[j + 3] = r3;
            if r0 != 0.0 || r1 != 0.0 || r2 != 0.0 || r3 != 0.0 {
                let t = j + 4;
                let len = n - t;
                let [a0, a1, a2, a3] = below4(l, n, j, t);
                let rr = &mut r[t..n];
                for i in 0..len {
                    rr[i] -= a0[i] * r0 + a1[i] * r1 + a2[i] * r2 + a3[i] * r3;
                }
            }
            j += 4;
        }
        while j < n {
            let v = r[j];
            if v != 0.0 {
                let col = &l[j * n + j + 1..(j + 1) * n];
                for (a, b) in r[j + 1..n].iter_mut().zip(col) {
                    *a -= b * v;
                }
            }
            j += 1;
        }
    }

    /// In place: r ← L⁻ᵀ r; four columns per pass, from the last.
    fn bwd(l: &[f64], n: usize, r: &mut [f64]) {
        let l = &l[..n * n];
        let r = &mut r[..n];
        // the n mod 4 last columns one by one
        let mut j = n;
        while !j.is_multiple_of(4) {
            j -= 1;
            let col = &l[j * n + j + 1..(j + 1) * n];
            r[j] -= dot2(&r[j + 1..n], col);
        }
        while j >= 4 {
            j -= 4;
            let c0 = j * n;
            let c1 = c0 + n;
            let c2 = c1 + n;
            let t = j + 4;
            let len = n - t;
            let [a0, a1, a2, a3] = below4(l, n, j, t);
            let rr = &r[t..n];
            let rr = &rr[..len];
            let (mut s0, mut s1, mut s2, mut s3) = (0.0, 0.0, 0.0, 0.0);
            for i in 0..len {
                let x = rr[i];
                s0 += a0[i] * x;
                s1 += a1[i] * x;
                s2 += a2[i] * x;
                s3 += a3[i] * x;
            }
            let x3 = r[j + 3] - s3;
            let x2 = r[j + 2] - s2 - l[c2 + j + 3] * x3;
            let x1 = r[j + 1] - s1 - l[c1 + j + 2] * x2 - l[c1 + j + 3] * x3;
            let x0 = r[j] - s0 - l[c0 + j + 1] * x1 - l[c0 + j + 2] * x2 - l[c0 + j + 3] * x3;
            r[j] = x0;
            r[j + 1] = x1;
            r[j + 2] = x2;
            r[j + 3] = x3;
        }
    }

    /// Scalar pivots of the leaves, and their Schur complements on the blocks
    /// (the first step of both factorisations; resets the regularisation count).
    fn eliminate_leaves(&mut self) {
        self.eliminate_leaves_from(self.nb);
    }

    /// [`BlockLdl::eliminate_leaves`] of the leaves of stage blocks `..redo` and
    /// of the free ones only; the others keep their last elimination (pivots, L
    /// entries and Schur updates in `m`, regularisation counts in `ldyn`), which
    /// the caller vouches for, as for [`riccati::Plan::factor`]. The leaves are
    /// eliminated in the order of a full elimination, so the entries they share
    /// come out the same to the bit.
    fn eliminate_leaves_from(&mut self, redo: usize) {
        let nb = self.nb;
        let redo = redo.min(nb);
        let end = self.lend[redo];
        self.ldyn[..redo].fill(0);
        self.ldyn[nb] = 0;
        for l in 0..end {
            self.eliminate_leaf(l);
        }
        let free = std::mem::take(&mut self.lfree);
        for &l in &free[free.partition_point(|&l| l < end)..] {
            self.eliminate_leaf(l);
        }
        self.lfree = free;
        self.n_dyn = self.ldyn.iter().map(|&c| c as usize).sum();
    }

    /// One leaf's pivot (regularised dynamically, counted in `ldyn` of its
    /// owner), its L entries and its Schur updates on the core.
    #[inline(always)]
    fn eliminate_leaf(&mut self, l: usize) {
        let mut p = self.m[self.ld_off + l];
        if p <= DYN_EPS {
            p = DYN_DELTA;
            self.ldyn[self.lown[l] as usize] += 1;
        }
        let pos = self.ncore + l;
        self.d[pos] = p;
        self.dinv[pos] = 1.0 / p;
        let inv = 1.0 / p;
        let (lo, hi) = (self.lo_off + self.lptr[l], self.lo_off + self.lptr[l + 1]);
        let mut coupled = false;
        for v in &mut self.m[lo..hi] {
            *v *= inv;
            coupled |= *v != 0.0;
        }
        // a leaf whose L entries are all zero (a vacant avoidance slot: its rows'
        // other coefficients are 0) changes nothing on the core: its Schur
        // updates, and its terms in the solve, are all p·0·0 or 0·r
        self.lzero[l] = !coupled;
        if !coupled {
            return;
        }
        for &(dst, ta, tb) in &self.lsch[self.lsp[l]..self.lsp[l + 1]] {
            let la = self.m[self.lo_off + ta as usize];
            let lb = self.m[self.lo_off + tb as usize];
            self.m[dst as usize] -= p * la * lb;
        }
    }

    /// The Riccati factorisation of the storage as assembled for it (only the
    /// entries it reads, without the closed-form slacks' rows); `w`, `a`: the
    /// barrier weights and the scaled A. Returns `false` (and leaves the storage
    /// unusable) when the recursion fails its tests: the caller re-assembles and
    /// takes [`BlockLdl::factor_generic`].
    ///
    /// `redo`: the number of leading stage blocks to factorise anew (see
    /// [`riccati::Plan::factor`]); the others keep the last factorisation, which
    /// must have been this path's. `asm` (≥ `redo`): the stage blocks assembled
    /// anew, whose leaves are eliminated anew ([`BlockLdl::eliminate_leaves_from`]).
    fn factor_riccati(&mut self, w: &[f64], a: &[f64], redo: usize, asm: usize) -> bool {
        self.ric_active = false;
        let Some(mut plan) = self.ric.take() else {
            return false;
        };
        self.eliminate_leaves_from(asm);
        let ok = plan.factor(self, w, a, redo);
        self.ric = Some(plan);
        if !ok {
            return false;
        }
        self.factor_global();
        let (g0, gd, ng) = (self.boff[self.nb], self.doff[self.nb], self.bsize(self.nb));
        self.ric_active =
            all_finite(&self.dinv[g0..g0 + ng]) && all_finite(&self.m[gd..gd + ng * ng]);
        self.ric_active
    }

    /// The generic factorisation of the fully assembled matrix in `m` (overwritten).
    fn factor_generic(&mut self) {
        self.ric_active = false;
        self.eliminate_leaves();
        self.factor_blocks();
        self.factor_global();
    }

    /// LDLᵀ of the global block (its Schur complement accumulated).
    fn factor_global(&mut self) {
        let nb = self.nb;
        let ng = self.bsize(nb);
        let gd = self.doff[nb];
        let g0 = self.boff[nb];
        Self::factor_dense(
            &mut self.m[gd..gd + ng * ng],
            ng,
            &mut self.d[g0..g0 + ng],
            &self.signs[g0..g0 + ng],
            &mut self.n_dyn,
        );
        for j in g0..g0 + ng {
            self.dinv[j] = 1.0 / self.d[j];
        }
    }

    /// The generic block LDLᵀ of the stage blocks (the global block's Schur
    /// complement accumulated, not factorised).
    fn factor_blocks(&mut self) {
        let nb = self.nb;
        let ng = self.bsize(nb);
        let na = self.gact.len();
        let gd = self.doff[nb];
        for k in 0..nb {
            let n = self.bsize(k);
            let b0 = self.boff[k];
            if k > 0 {
                // Schur update from block k−1 into M_k and G_k.
                let np = self.bsize(k - 1);
                let pb = self.boff[k - 1];
                let (e0, e1) = (self.erp[k - 1], self.erp[k]);
                let eo = self.eoff[k - 1];
                let dk = self.doff[k];
                let go = self.goff[k];
                let gp = self.goff[k - 1];
                for (ii, &pi) in self.erow[e0..e1].iter().enumerate() {
                    let ri = eo + ii * np;
                    let si = self.est[e0 + ii];
                    for (ll, &pl) in self.erow[e0..e1].iter().enumerate() {
                        if pl > pi {
                            continue;
                        }
                        let rl = eo + ll * np;
                        let j0 = si.max(self.est[e0 + ll]);
                        let s: f64 = dot3(
                            &self.m[ri + j0..ri + np],
                            &self.m[rl + j0..rl + np],
                            &self.dinv[pb + j0..pb + np],
                        );
                        self.m[dk + pl * n + pi] -= s;
                    }
                    for a in 0..na {
                        let rg = gp + a * np;
                        let j0 = si.max(self.gst[(k - 1) * na + a]);
                        let s: f64 = dot3(
                            &self.m[ri + j0..ri + np],
                            &self.m[rg + j0..rg + np],
                            &self.dinv[pb + j0..pb + np],
                        );
                        self.m[go + a * n + pi] -= s;
                    }
                }
            }
            let dk = self.doff[k];
            Self::factor_dense(
                &mut self.m[dk..dk + n * n],
                n,
                &mut self.d[b0..b0 + n],
                &self.signs[b0..b0 + n],
                &mut self.n_dyn,
            );
            for j in b0..b0 + n {
                self.dinv[j] = 1.0 / self.d[j];
            }
            // Ê_k = E_k L_k⁻ᵀ (rows solved in place).
            if k + 1 < nb {
                let eo = self.eoff[k];
                let e0 = self.erp[k];
                for ii in 0..self.erp[k + 1] - e0 {
                    let (lo, hi) = self.m.split_at_mut(eo);
                    let row = &mut hi[ii * n..(ii + 1) * n];
                    let st = row.iter().position(|v| *v != 0.0).unwrap_or(n);
                    self.est[e0 + ii] = st;
                    Self::fwd_from(&lo[dk..dk + n * n], n, row, st);
                }
            }
            // Ĝ_k = G_k L_k⁻ᵀ and M_G −= Ĝ_k D_k⁻¹ Ĝ_kᵀ.
            let go = self.goff[k];
            for a in 0..na {
                let (lo, hi) = self.m.split_at_mut(go);
                let row = &mut hi[a * n..(a + 1) * n];
                let st = row.iter().position(|v| *v != 0.0).unwrap_or(n);
                self.gst[k * na + a] = st;
                Self::fwd_from(&lo[dk..dk + n * n], n, row, st);
            }
            for a in 0..na {
                let pa = self.gact[a];
                for c in 0..=a {
                    let pc = self.gact[c];
                    let j0 = self.gst[k * na + a].max(self.gst[k * na + c]);
                    let s: f64 = dot3(
                        &self.m[go + a * n + j0..go + (a + 1) * n],
                        &self.m[go + c * n + j0..go + (c + 1) * n],
                        &self.dinv[b0 + j0..b0 + n],
                    );
                    let (r, cc) = if pa >= pc { (pa, pc) } else { (pc, pa) };
                    self.m[gd + cc * ng + r] -= s;
                }
            }
        }
    }

    /// Solves in place (r in KKT order).
    fn solve(&mut self, r: &mut [f64]) {
        let ncore = self.ncore;
        for l in 0..self.lptr.len() - 1 {
            let rl = r[ncore + l];
            if rl == 0.0 || self.lzero[l] {
                continue;
            }
            for t in self.lptr[l]..self.lptr[l + 1] {
                r[self.lnbr[t]] -= self.m[self.lo_off + t] * rl;
            }
        }
        match self.ric.take() {
            Some(mut plan) if self.ric_active => {
                plan.solve(self, r);
                self.ric = Some(plan);
            }
            other => {
                self.ric = other;
                self.solve_core(r);
            }
        }
        for l in 0..self.lptr.len() - 1 {
            let pos = ncore + l;
            let mut v = r[pos] * self.dinv[pos];
            if !self.lzero[l] {
                for t in self.lptr[l]..self.lptr[l + 1] {
                    v -= self.m[self.lo_off + t] * r[self.lnbr[t]];
                }
            }
            r[pos] = v;
        }
    }

    /// Solves the block part in place (positions ..ncore of r).
    fn solve_core(&mut self, r: &mut [f64]) {
        let nb = self.nb;
        let ng = self.bsize(nb);
        let na = self.gact.len();
        let g0 = self.boff[nb];
        // forward
        for k in 0..nb {
            let n = self.bsize(k);
            let b0 = self.boff[k];
            if k > 0 {
                let np = self.bsize(k - 1);
                let pb = self.boff[k - 1];
                let eo = self.eoff[k - 1];
                let e0 = self.erp[k - 1];
                for (ii, &pi) in self.erow[e0..self.erp[k]].iter().enumerate() {
                    let j0 = self.est[e0 + ii];
                    let s: f64 = dot3(
                        &self.m[eo + ii * np + j0..eo + (ii + 1) * np],
                        &r[pb + j0..pb + np],
                        &self.dinv[pb + j0..pb + np],
                    );
                    r[b0 + pi] -= s;
                }
            }
            let dk = self.doff[k];
            Self::fwd(&self.m[dk..dk + n * n], n, &mut r[b0..b0 + n]);
            let go = self.goff[k];
            for a in 0..na {
                let j0 = self.gst[k * na + a];
                let s: f64 = dot3(
                    &self.m[go + a * n + j0..go + (a + 1) * n],
                    &r[b0 + j0..b0 + n],
                    &self.dinv[b0 + j0..b0 + n],
                );
                r[g0 + self.gact[a]] -= s;
            }
        }
        let gd = self.doff[nb];
        Self::fwd(&self.m[gd..gd + ng * ng], ng, &mut r[g0..g0 + ng]);
        for (v, d) in r[..self.ncore].iter_mut().zip(&self.dinv) {
            *v *= d;
        }
        Self::bwd(&self.m[gd..gd + ng * ng], ng, &mut r[g0..g0 + ng]);
        for a in 0..na {
            self.tmp[a] = r[g0 + self.gact[a]];
        }
        for k in (0..nb).rev() {
            let n = self.bsize(k);
            let b0 = self.boff[k];
            let go = self.goff[k];
            for a in 0..na {
                let xa = self.tmp[a];
                if xa == 0.0 {
                    continue;
                }
                let j0 = self.gst[k * na + a];
                let row = &self.m[go + a * n + j0..go + (a + 1) * n];
                for ((x, g), di) in r[b0 + j0..b0 + n]
                    .iter_mut()
                    .zip(row)
                    .zip(&self.dinv[b0 + j0..b0 + n])
                {
                    *x -= g * di * xa;
                }
            }
            if k + 1 < nb {
                let nn = self.boff[k + 1];
                let eo = self.eoff[k];
                let e0 = self.erp[k];
                for (ii, &pi) in self.erow[e0..self.erp[k + 1]].iter().enumerate() {
                    let xa = r[nn + pi];
                    if xa == 0.0 {
                        continue;
                    }
                    let j0 = self.est[e0 + ii];
                    let row = &self.m[eo + ii * n + j0..eo + (ii + 1) * n];
                    for ((x, g), di) in r[b0 + j0..b0 + n]
                        .iter_mut()
                        .zip(row)
                        .zip(&self.dinv[b0 + j0..b0 + n])
                    {
                        *x -= g * di * xa;
                    }
                }
            }
            let dk = self.doff[k];
            Self::bwd(&self.m[dk..dk + n * n], n, &mut r[b0..b0 + n]);
        }
    }
}

/// One contribution w_r · a\[nz1\] · a\[nz2\] of an inequality row to the KKT matrix.
#[derive(Debug, Clone, Copy)]
struct Pair {
    dest: u32,
    row: u32,
    nz1: u32,
    nz2: u32,
}

/// The inequality contributions A_Iᵀ W A_I grouped by KKT destination: entry g
/// receives Σ_t w\[row_t\]·coef_t over t in ptr\[g\]..ptr\[g+1\], where
/// coef_t = a\[nz1_t\]·a\[nz2_t\] is refreshed whenever A changes (so one
/// assembly reads one weight and one coefficient per pair and writes each
/// destination once).
#[derive(Debug, Clone, Default)]
struct PairGroups {
    /// The pairs of each nonzero of A (CSR over the nonzeros: indices into `nz`
    /// and `coef`), for [`PairGroups::refresh_some`].
    by_nz_ptr: Vec<u32>,
    by_nz: Vec<u32>,
    dest: Vec<u32>,
    ptr: Vec<u32>,
    row: Vec<u32>,
    nz: Vec<(u32, u32)>,
    coef: Vec<f64>,
    /// The groups of each owner of their destination ([`BlockLdl::owner`]),
    /// `optr[o]..optr[o + 1]` (nb + 2 entries; empty when not set).
    optr: Vec<u32>,
}

impl PairGroups {
    /// Groups pairs sorted by destination (`nnz`: the number of nonzeros of A).
    fn new(pairs: &[Pair], nnz: usize) -> PairGroups {
        let mut g = PairGroups::default();
        g.ptr.push(0);
        for (t, p) in pairs.iter().enumerate() {
            if g.dest.last() != Some(&p.dest) {
                if t > 0 {
                    g.ptr.push(t as u32);
                }
                g.dest.push(p.dest);
            }
            g.row.push(p.row);
            g.nz.push((p.nz1, p.nz2));
        }
        if !pairs.is_empty() {
            g.ptr.push(pairs.len() as u32);
        }
        g.coef = vec![0.0; pairs.len()];
        let mut cnt = vec![0u32; nnz + 1];
        for &(i, j) in &g.nz {
            cnt[i as usize + 1] += 1;
            if j != i {
                cnt[j as usize + 1] += 1;
            }
        }
        for t in 0..nnz {
            cnt[t + 1] += cnt[t];
        }
        let mut next = cnt.clone();
        g.by_nz = vec![0; cnt[nnz] as usize];
        for (c, &(i, j)) in g.nz.iter().enumerate() {
            let both = [i, j];
            for &t in if j != i { &both[..] } else { &both[..1] } {
                let at = &mut next[t as usize];
                g.by_nz[*at as usize] = c as u32;
                *at += 1;
            }
        }
        g.by_nz_ptr = cnt;
        g
    }

    /// [`PairGroups::refresh`] of the pairs that hold one of the nonzeros `changed`.
    fn refresh_some(&mut self, a: &[f64], changed: &[u32]) {
        for &t in changed {
            let (lo, hi) = (self.by_nz_ptr[t as usize], self.by_nz_ptr[t as usize + 1]);
            for &c in &self.by_nz[lo as usize..hi as usize] {
                let (i, j) = self.nz[c as usize];
                self.coef[c as usize] = a[i as usize] * a[j as usize];
            }
        }
    }

    /// coef_t ← a\[nz1_t\]·a\[nz2_t\].
    fn refresh(&mut self, a: &[f64]) {
        for (c, &(i, j)) in self.coef.iter_mut().zip(&self.nz) {
            *c = a[i as usize] * a[j as usize];
        }
    }

    /// m\[dest_g\] += Σ_t w\[row_t\]·coef_t.
    fn add_to(&self, m: &mut [f64], w: &[f64]) {
        self.add_groups(m, w, 0..self.dest.len());
    }

    /// [`PairGroups::add_to`] of the groups `gs` only.
    fn add_groups(&self, m: &mut [f64], w: &[f64], gs: std::ops::Range<usize>) {
        for (g, &d) in self.dest[gs.clone()].iter().enumerate() {
            let g = gs.start + g;
            let (lo, hi) = (self.ptr[g] as usize, self.ptr[g + 1] as usize);
            let mut acc = 0.0;
            for (&r, &c) in self.row[lo..hi].iter().zip(&self.coef[lo..hi]) {
                acc += w[r as usize] * c;
            }
            m[d as usize] += acc;
        }
    }
}

/// The structured interior-point backend (see the module docs).
#[derive(Debug, Clone)]
pub struct StructuredQp {
    opt: StructuredOptions,
    n: usize,
    me: usize,
    mi: usize,
    // problem data as given (P is constant)
    p_orig: Vec<f64>,
    a_orig: Vec<f64>,
    q_orig: Vec<f64>,
    b_orig: Vec<f64>,
    /// Constant of the cost ([`QpData::obj_offset`]), unscaled.
    c_orig: f64,
    // Ruiz equilibration: z = D z̃, rows scaled by E, cost by c
    dsc: Vec<f64>,
    esc: Vec<f64>,
    csc: f64,
    /// Column norms of the scaled KKT matrix (Ruiz work buffers).
    nrm_d: Vec<f64>,
    nrm_e: Vec<f64>,
    /// Column norms right after the last full equilibration (D, E columns).
    ref_d: Vec<f64>,
    ref_e: Vec<f64>,
    /// Whether D, E hold a full equilibration (set by the first update).
    scaled: bool,
    /// Mean column norm of D P D for the current D (P never changes).
    mean_p: f64,
    /// The column norms of D P D alone for the current D (the P part of `nrm_d`).
    pnorm_d: Vec<f64>,
    /// In-place updates ([`StructuredQp::update_in_place`]): the changed nonzeros
    /// of A, the columns and rows they touch (and marks for them), and the
    /// positions of each nonzero of A in the row-wise copies (`u32::MAX`: none).
    chg: Vec<u32>,
    chg_cols: Vec<u32>,
    chg_rows: Vec<u32>,
    /// Rows that the last in-place update re-equilibrated, with their old E_r.
    resc_rows: Vec<(u32, f64)>,
    /// Rows re-equilibrated by in-place updates since construction (diagnostics).
    pub rows_rescaled: u64,
    mark_col: Vec<bool>,
    mark_row: Vec<bool>,
    ai_pos: Vec<u32>,
    ar_pos: Vec<u32>,
    /// Updates since construction that took the in-place path (diagnostics).
    pub in_place_updates: u64,
    // scaled problem data (what the iteration works on)
    p_colptr: Vec<usize>,
    p_rowval: Vec<u32>,
    p_nzval: Vec<f64>,
    /// End of each column's off-diagonal entries (`p_colptr[j + 1] − 1` when the
    /// column ends with its diagonal, as a sorted upper triangle does), so that
    /// [`StructuredQp::p_mul`] needs no per-entry branch; `None` when some
    /// column holds its diagonal elsewhere (then the general loop runs).
    p_offend: Option<Vec<usize>>,
    a_colptr: Vec<usize>,
    a_rowval: Vec<u32>,
    a_nzval: Vec<f64>,
    q: Vec<f64>,
    /// ‖q‖∞ of the scaled q (set with it, in [`StructuredQp::rescale`]).
    q_inf: f64,
    b: Vec<f64>,
    // KKT structure
    kpos: Vec<usize>,
    ldl: BlockLdl,
    base: Vec<f64>,
    /// Offsets and sizes of the diagonal blocks in the KKT storage (for the copy of `base`).
    ldl_shape: BlockShape,
    /// Destination of each nonzero of P in the KKT storage.
    p_dest: Vec<u32>,
    /// Whether no two nonzeros of P share a destination (then an update that
    /// keeps D and E rewrites only P's entries of `base`).
    p_dest_unique: bool,
    /// The rest of `base` (regularisation, A_E) at each of P's destinations.
    base_fix: Vec<f64>,
    /// Destination and value of the static regularisation.
    reg_dest: Vec<(u32, f64)>,
    /// (dest, nz) for the equality entries of A (added to `base` when A changes).
    eq_dest: Vec<(u32, u32)>,
    /// A_Iᵀ W A_I, grouped by destination (without the deferred rows).
    pairs: PairGroups,
    /// The rows of the slacks that the Riccati path eliminates in closed form:
    /// added to the KKT storage only for the generic factorisation.
    pairs_def: PairGroups,
    /// Runs (start, length) of the KKT storage that the Riccati assembly copies,
    /// the long ones; the entries of the short runs are listed one by one in
    /// `ric_single` (most runs are 1–4 entries: a `memcpy` call each cost more
    /// than the copy).
    ric_copy: Vec<(usize, usize)>,
    ric_single: Vec<u32>,
    /// `ric_copy` and `ric_single` are ordered by owner ([`BlockLdl::owner`]):
    /// owner o's entries are `ptr[o]..ptr[o + 1]` (nb + 2 entries).
    ric_copy_ptr: Vec<u32>,
    ric_single_ptr: Vec<u32>,
    /// Whether every location that the Riccati factorisation of stage block k
    /// reads is owned by k (checked at construction), so that a partial
    /// refactorisation may assemble the blocks it factorises only.
    part_asm: bool,
    /// The Riccati path failed earlier in this solve: the generic one is used.
    ric_off: bool,
    /// Refinement stalled at its first correction twice in a row in this solve:
    /// the residual is at its rounding floor, later directions are not refined
    /// (unless a dynamic pivot was regularised).
    ir_floor: bool,
    ir_stalls: u32,
    // iterates
    z: Vec<f64>,
    y: Vec<f64>,
    lam: Vec<f64>,
    s: Vec<f64>,
    best_z: Vec<f64>,
    /// The rest of the best iterate (y, λ, s): a solve that ends unconverged
    /// leaves it, not its last iterate, as the next warm start.
    best_y: Vec<f64>,
    best_l: Vec<f64>,
    best_s: Vec<f64>,
    /// The returned solution, unscaled.
    sol: Vec<f64>,
    /// The end point of the last solve, unscaled (warm start).
    wz: Vec<f64>,
    wy: Vec<f64>,
    wl: Vec<f64>,
    ws: Vec<f64>,
    // work
    w: Vec<f64>,
    /// 1 / s of the current iterate (one division per row and iteration; the
    /// right-hand sides and the recovery multiply by it).
    sinv: Vec<f64>,
    rd: Vec<f64>,
    rp: Vec<f64>,
    az: Vec<f64>,
    /// Whether `az` holds A z for the current z (set by the starting points and
    /// kept by each step, az += α A dz, so that the residuals need no product).
    az_ok: bool,
    pz: Vec<f64>,
    aty: Vec<f64>,
    dz: Vec<f64>,
    dy: Vec<f64>,
    dl: Vec<f64>,
    ds: Vec<f64>,
    dsa: Vec<f64>,
    dla: Vec<f64>,
    rhs_z: Vec<f64>,
    rhs_y: Vec<f64>,
    kv: Vec<f64>,
    kr: Vec<f64>,
    tz: Vec<f64>,
    ty: Vec<f64>,
    tm: Vec<f64>,
    rc: Vec<f64>,
    /// Iterative-refinement steps taken in the last solve (diagnostics).
    pub ir_steps: u32,
    /// Whether the corrector's KKT solves are refined (late iterations, where W is badly scaled).
    refine: bool,
    /// Warm start the next solve (set by [`QpSolver::warm_start_next`]).
    warm_next: bool,
    /// Floor of [`QpSolver::stop_at_value_bound`] for the next solve.
    value_floor: Option<f64>,
    /// Whether (z, y, λ, s) hold the end point of a previous solve.
    has_point: bool,
    /// The active-set start's guess: inequality rows held as equalities.
    act: Vec<bool>,
    /// Solves (since construction) that the active-set start finished
    /// (diagnostics).
    pub as_solved: u64,
    /// Factorisations the active-set start spent on solves it handed to the
    /// interior-point method (diagnostics).
    pub as_wasted: u64,
    /// Whether the factorisation in `ldl` is that of the active-set start's
    /// matrix for the guess `as_fact_act`, on the current data up to the rows
    /// outside that guess (whose weight there is [`AS_W_OFF`]).
    as_fact_valid: bool,
    /// The guess of the factorisation in `ldl` (meaningful while
    /// `as_fact_valid`).
    as_fact_act: Vec<bool>,
    /// The multipliers of the rows that may leave a guess, for the selection of
    /// `flip_signs` (capacity `mi`, allocated once).
    leave_buf: Vec<f64>,
    /// Whether the last solve ended on a guess of the active-set start (or of
    /// the polish) that passed the convergence test: `as_fact_act` then holds
    /// it, and the next active-set start begins from it whole (see
    /// "Active-set start" in the module docs, weakly active rows).
    guess_certified: bool,
    /// While `as_fact_valid`: `Some(k)` when rows inside the guess `as_fact_act`
    /// moved in place since that factorisation, all of them entering the first k
    /// stage blocks only (their `row_redo`), so the Riccati factorisation of
    /// blocks k.. still holds and the next one may start there (partial
    /// refactorisation); `None` when nothing inside the guess moved.
    fact_stale: Option<u32>,
    /// Active-set starts (since construction) that began from the factorisation
    /// of the previous solve instead of a new one (diagnostics).
    pub as_reused: u64,
    /// Solves that the last point's value bound ended before any factorisation
    /// (see `StructuredQp::last_point_bounds_value`; diagnostics).
    pub warm_bounds: u64,
    /// The next solve's value floor may be tested at the last point first
    /// ([`QpSolver::stop_at_value_bound`]'s `confirming`).
    floor_at_start: bool,
    /// Largest |ΔA_ij λ_i| over the entries that the last in-place update moved,
    /// at the last point, in the scaling but for the cost scale c (0 after a
    /// full update): a lower estimate of how far that update moved the last
    /// point's dual residual.
    moved_dual: f64,
    /// `az` holds A z of the last point, as `last_point_bounds_value` left it for
    /// the active-set start (which then skips that product).
    az_of_last_point: bool,
    /// The residuals of the last active-set solution, valid while `res_carry`:
    /// no residual evaluation and no rescaling since (see
    /// [`StructuredQp::residuals_carried`]).
    res_last: Residuals,
    res_carry: bool,
    /// Stalled interior-point solves that the polish finished exactly
    /// (diagnostics).
    pub polish_solved: u64,
    /// Factorisations all polishes spent (diagnostics).
    pub polish_facts: u64,
    /// A_I alone (CSC, rows 0..mi), for the products that need only the
    /// inequality rows; `ai_nz` maps its entries to A's, `ai_val` holds the scaled
    /// values (refreshed with A's).
    ai_colptr: Vec<usize>,
    ai_rowval: Vec<u32>,
    ai_nz: Vec<u32>,
    ai_val: Vec<f64>,
    /// A by rows (CSR, columns ascending in each row; `ar_nz` maps its entries to
    /// A's, `ar_val` holds the scaled values, refreshed with A's): A z as row dot
    /// products, with the sum of each row in the same order as a CSC scatter but
    /// without the scatter's zero fill and read-modify-write of the output.
    /// Per inequality row: the number of leading stage blocks its weight enters
    /// (its last stage block + 1, through a leaf's neighbours for a leaf; 0 for
    /// a row on the globals only), for the partial refactorisation.
    row_redo: Vec<u32>,
    ar_ptr: Vec<usize>,
    ar_col: Vec<u32>,
    ar_nz: Vec<u32>,
    ar_val: Vec<f64>,
    /// Elastic slack of each inequality row (nonzero index into A, `u32::MAX` if none).
    elastic: Vec<u32>,
    /// Column of each nonzero of A.
    a_col: Vec<u32>,
}

fn stage_of(l: &crate::qp::Layout, v: usize) -> Option<usize> {
    if v >= l.theta_off {
        return None;
    }
    // stage_off is increasing, N + 1 entries
    let k = l.stage_off.partition_point(|&o| o <= v);
    Some(k - 1)
}

impl StructuredQp {
    /// Detects the block structure from the layout and the patterns of P and A,
    /// and allocates every buffer.
    pub fn new(data: &QpData, opt: StructuredOptions) -> Result<StructuredQp, QpError> {
        let lay = &data.layout;
        let n = lay.nvar;
        let m = data.b.len();
        let me = data.n_eq;
        let mi = m - me;
        if data.p.n != n || data.a.n != n || data.a.m != m || data.q.len() != n {
            return Err(QpError("structured: inconsistent dimensions".into()));
        }
        // (row indices are stored as u32)
        if n.max(m) >= u32::MAX as usize {
            return Err(QpError(format!(
                "structured: {} variables and {} rows exceed the u32 indices",
                n, m
            )));
        }
        let nb = lay.horizon + 1;
        let gblk = nb;
        // block of each variable and each equality row
        let mut blk_of = vec![gblk; n + me];
        for v in 0..n {
            if let Some(k) = stage_of(lay, v) {
                blk_of[v] = k;
            }
        }
        // row stage ranges
        let mut rmin = vec![usize::MAX; m];
        let mut rmax = vec![0usize; m];
        for j in 0..n {
            if let Some(k) = stage_of(lay, j) {
                for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                    let r = data.a.rowval[t];
                    rmin[r] = rmin[r].min(k);
                    rmax[r] = rmax[r].max(k);
                }
            }
        }
        for r in 0..m {
            if rmin[r] != usize::MAX && rmax[r] > rmin[r] + 1 {
                return Err(QpError(format!(
                    "structured: row {r} couples stages {} and {}",
                    rmin[r], rmax[r]
                )));
            }
        }
        for r in 0..me {
            if rmin[r] != usize::MAX {
                blk_of[n + r] = rmin[r];
            }
        }
        // degree of each variable (for the order inside a block)
        let mut deg = vec![0usize; n];
        for j in 0..n {
            for t in data.p.colptr[j]..data.p.colptr[j + 1] {
                let i = data.p.rowval[t];
                deg[i] += 1;
                if i != j {
                    deg[j] += 1;
                }
            }
        }
        let mut row_cnt = vec![0usize; m];
        for j in 0..n {
            for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                row_cnt[data.a.rowval[t]] += 1;
            }
        }
        for j in 0..n {
            for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                deg[j] += row_cnt[data.a.rowval[t]];
            }
        }
        // KKT order: per block, primal by ascending degree, then equality rows.
        let mut members: Vec<Vec<usize>> = vec![Vec::new(); nb + 1];
        for v in 0..n {
            members[blk_of[v]].push(v);
        }
        for mb in members.iter_mut() {
            mb.sort_by_key(|&v| (deg[v], v));
        }
        for r in 0..me {
            members[blk_of[n + r]].push(n + r);
        }
        // KKT entries of P, A_E and the inequality pairs, in variable space (j < n:
        // primal variable j; n + r: multiplier of equality row r)
        let mut vents: Vec<(usize, usize)> = Vec::new();
        for j in 0..n {
            for t in data.p.colptr[j]..data.p.colptr[j + 1] {
                vents.push((data.p.rowval[t], j));
            }
        }
        for j in 0..n {
            for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                let r = data.a.rowval[t];
                if r < me {
                    vents.push((n + r, j));
                }
            }
        }
        // CSR of the inequality rows: (col, nz)
        let mut rptr = vec![0usize; mi + 1];
        for j in 0..n {
            for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                let r = data.a.rowval[t];
                if r >= me {
                    rptr[r - me + 1] += 1;
                }
            }
        }
        for i in 0..mi {
            rptr[i + 1] += rptr[i];
        }
        let mut fill = rptr.clone();
        let mut rent = vec![(0usize, 0usize); rptr[mi]];
        for j in 0..n {
            for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                let r = data.a.rowval[t];
                if r >= me {
                    rent[fill[r - me]] = (j, t);
                    fill[r - me] += 1;
                }
            }
        }
        let mut pair_src: Vec<(usize, usize, usize)> = Vec::new();
        for i in 0..mi {
            let es = &rent[rptr[i]..rptr[i + 1]];
            for a in 0..es.len() {
                for c in 0..=a {
                    vents.push((es[a].0, es[c].0));
                    pair_src.push((i, es[a].1, es[c].1));
                }
            }
        }
        // Leaves: primal stage variables (the slacks) whose every KKT neighbour is a
        // non-leaf of the same block. They are eliminated by scalar pivots before the
        // dense blocks (which then hold only states, inputs and multipliers) and sit
        // after the core positions in the KKT vector.
        let mut adj: Vec<Vec<usize>> = vec![Vec::new(); n + me];
        for &(a, c) in &vents {
            if a != c {
                adj[a].push(c);
                adj[c].push(a);
            }
        }
        for l in adj.iter_mut() {
            l.sort_unstable();
            l.dedup();
        }
        // Only slack-like variables qualify: a positive quadratic cost (the pivot is
        // bounded away from zero; the L1-priced bound slacks stay in the blocks) and
        // no equality row (states and inputs, coupled through the dynamics
        // multipliers, keep the blocks' ordering, which is what keeps the late,
        // badly scaled iterations accurate).
        let mut p_diag = vec![0.0f64; n];
        for j in 0..n {
            for t in data.p.colptr[j]..data.p.colptr[j + 1] {
                if data.p.rowval[t] == j {
                    p_diag[j] += data.p.nzval[t];
                }
            }
        }
        let mut is_leaf = vec![false; n + me];
        let mut leaves = Vec::new();
        // leaves of blocks ..k: ..lend[k]
        let mut lend = vec![0usize; nb + 1];
        for (k, mb) in members.iter().enumerate().take(nb) {
            lend[k] = leaves.len();
            for &v in mb {
                if v < n
                    && p_diag[v] > 0.0
                    && adj[v]
                        .iter()
                        .all(|&u| u < n && blk_of[u] == k && !is_leaf[u])
                {
                    is_leaf[v] = true;
                    leaves.push(v);
                }
            }
        }
        let nleaf = leaves.len();
        lend[nb] = nleaf;
        // Elastic slacks: for each inequality row, a leaf (a slack with a positive
        // quadratic cost, the avoidance slacks) entering it with a negative
        // coefficient, as its nonzero index into A.
        let mut elastic = vec![u32::MAX; mi];
        for j in 0..n {
            if !is_leaf[j] {
                continue;
            }
            for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                let r = data.a.rowval[t];
                if r >= me && data.a.nzval[t] < 0.0 && elastic[r - me] == u32::MAX {
                    elastic[r - me] = t as u32;
                }
            }
        }
        let mut a_col = vec![0u32; data.a.rowval.len()];
        for j in 0..n {
            for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                a_col[t] = j as u32;
            }
        }
        let mut kpos = vec![0usize; n + me];
        let mut boff = vec![0usize; nb + 2];
        let mut primal = vec![true; n + me];
        let mut off = 0;
        for (k, mb) in members.iter().enumerate() {
            boff[k] = off;
            for &v in mb.iter().filter(|&&v| !is_leaf[v]) {
                kpos[v] = off;
                primal[off] = v < n;
                off += 1;
            }
        }
        boff[nb + 1] = off;
        let ncore = off;
        for (l, &v) in leaves.iter().enumerate() {
            kpos[v] = ncore + l;
        }
        let ents: Vec<(usize, usize)> = vents.iter().map(|&(a, c)| (kpos[a], kpos[c])).collect();
        // leaf neighbour lists (core KKT positions, sorted)
        let mut lptr = vec![0usize];
        let mut lnbr = Vec::new();
        for &v in &leaves {
            let mut nb_pos: Vec<usize> = adj[v].iter().map(|&u| kpos[u]).collect();
            nb_pos.sort_unstable();
            lnbr.extend_from_slice(&nb_pos);
            lptr.push(lnbr.len());
        }
        let blk = |kp: usize| -> (usize, usize) {
            let k = boff.partition_point(|&o| o <= kp) - 1;
            (k.min(nb), kp - boff[k.min(nb)])
        };
        // active sets
        let mut eact: Vec<Vec<bool>> = (0..nb.saturating_sub(1))
            .map(|k| vec![false; boff[k + 2] - boff[k + 1]])
            .collect();
        let ng = boff[nb + 1] - boff[nb];
        let mut gmask = vec![false; ng];
        for &(a, c) in &ents {
            if a >= ncore || c >= ncore {
                continue; // a leaf: same block by construction
            }
            let (ba, pa) = blk(a);
            let (bc, pc) = blk(c);
            if ba == bc {
                continue;
            }
            if ba == gblk {
                gmask[pa] = true;
            } else if bc == gblk {
                gmask[pc] = true;
            } else if ba == bc + 1 {
                eact[bc][pa] = true;
            } else if bc == ba + 1 {
                eact[ba][pc] = true;
            } else {
                return Err(QpError(format!(
                    "structured: entry couples blocks {ba} and {bc}"
                )));
            }
        }
        let gact: Vec<usize> = (0..ng).filter(|&i| gmask[i]).collect();
        let mut ginv = vec![usize::MAX; ng];
        for (a, &p) in gact.iter().enumerate() {
            ginv[p] = a;
        }
        let mut erow = Vec::new();
        let mut erp = vec![0usize];
        let mut einv: Vec<Vec<usize>> = Vec::new();
        for ea in &eact {
            let mut inv = vec![usize::MAX; ea.len()];
            for (p, &on) in ea.iter().enumerate() {
                if on {
                    inv[p] = erow.len() - erp[erp.len() - 1];
                    erow.push(p);
                }
            }
            erp.push(erow.len());
            einv.push(inv);
        }
        // storage offsets
        let mut doff = Vec::with_capacity(nb + 1);
        let mut o = 0;
        for k in 0..=nb {
            doff.push(o);
            let s = boff[k + 1] - boff[k];
            o += s * s;
        }
        let mut eoff = Vec::with_capacity(nb);
        for k in 0..nb.saturating_sub(1) {
            eoff.push(o);
            o += (erp[k + 1] - erp[k]) * (boff[k + 1] - boff[k]);
        }
        let mut goff = Vec::with_capacity(nb);
        for k in 0..nb {
            goff.push(o);
            o += gact.len() * (boff[k + 1] - boff[k]);
        }
        // leaf storage after the blocks: pivots, then the leaf–core entries
        let ld_off = o;
        let lo_off = ld_off + nleaf;
        let total = lo_off + lnbr.len();
        if total >= u32::MAX as usize {
            return Err(QpError("structured: problem too large".into()));
        }
        let dest = |a: usize, c: usize| -> usize {
            if a >= ncore || c >= ncore {
                let (l, o) = if a >= ncore {
                    (a - ncore, c)
                } else {
                    (c - ncore, a)
                };
                if o >= ncore {
                    // a leaf's own pivot (two distinct leaves are never coupled)
                    return if o - ncore == l {
                        ld_off + l
                    } else {
                        usize::MAX
                    };
                }
                return match lnbr[lptr[l]..lptr[l + 1]].binary_search(&o) {
                    Ok(i) => lo_off + lptr[l] + i,
                    Err(_) => usize::MAX,
                };
            }
            let (ba, pa) = blk(a);
            let (bc, pc) = blk(c);
            let bs = |k: usize| boff[k + 1] - boff[k];
            if ba == bc {
                let (r, cc) = if pa >= pc { (pa, pc) } else { (pc, pa) };
                doff[ba] + cc * bs(ba) + r
            } else if ba == gblk {
                goff[bc] + ginv[pa] * bs(bc) + pc
            } else if bc == gblk {
                goff[ba] + ginv[pc] * bs(ba) + pa
            } else if ba == bc + 1 {
                eoff[bc] + einv[bc][pa] * bs(bc) + pc
            } else {
                eoff[ba] + einv[ba][pc] * bs(ba) + pa
            }
        };
        // constant part: P and regularisation
        let base = vec![0.0; total];
        let mut p_dest = vec![0u32; data.p.nzval.len()];
        for j in 0..n {
            for t in data.p.colptr[j]..data.p.colptr[j + 1] {
                p_dest[t] = dest(kpos[data.p.rowval[t]], kpos[j]) as u32;
            }
        }
        let p_dest_unique = {
            let mut d = p_dest.clone();
            d.sort_unstable();
            d.windows(2).all(|w| w[0] != w[1])
        };
        let reg_dest: Vec<(u32, f64)> = (0..n + me)
            .map(|kp| {
                let r = if primal[kp] { STATIC_REG } else { -STATIC_REG };
                (dest(kp, kp) as u32, r)
            })
            .collect();
        let mut eq_dest = Vec::new();
        for j in 0..n {
            for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                let r = data.a.rowval[t];
                if r < me {
                    eq_dest.push((dest(kpos[n + r], kpos[j]) as u32, t as u32));
                }
            }
        }
        let mut pairs: Vec<Pair> = pair_src
            .iter()
            .map(|&(i, t1, t2)| Pair {
                dest: 0,
                row: i as u32,
                nz1: t1 as u32,
                nz2: t2 as u32,
            })
            .collect();
        // destinations of the pairs, from the columns of their nonzeros
        for p in pairs.iter_mut() {
            let c1 = a_col[p.nz1 as usize] as usize;
            let c2 = a_col[p.nz2 as usize] as usize;
            p.dest = dest(kpos[c1], kpos[c2]) as u32;
        }
        // the owner of each leaf (its stage block, nb for a free one)
        let lown: Vec<u32> = (0..nleaf)
            .map(|l| {
                if lptr[l] == lptr[l + 1] {
                    nb as u32
                } else {
                    (lend.partition_point(|&e| e <= l) - 1) as u32
                }
            })
            .collect();
        let lfree: Vec<usize> = (0..nleaf).filter(|&l| lown[l] == nb as u32).collect();
        // Schur updates of each leaf onto its neighbours (core × core, same block)
        let mut lsp = vec![0usize];
        let mut lsch: Vec<(u32, u32, u32)> = Vec::new();
        for l in 0..nleaf {
            for ia in lptr[l]..lptr[l + 1] {
                for ib in lptr[l]..=ia {
                    lsch.push((dest(lnbr[ia], lnbr[ib]) as u32, ia as u32, ib as u32));
                }
            }
            lsp.push(lsch.len());
        }
        let bad = |d: usize| d >= total;
        if p_dest.iter().any(|&d| bad(d as usize))
            || reg_dest.iter().any(|&(d, _)| bad(d as usize))
            || eq_dest.iter().any(|&(d, _)| bad(d as usize))
            || pairs.iter().any(|p| bad(p.dest as usize))
            || lsch
                .iter()
                .any(|&(d, _, _)| bad(d as usize) || d as usize >= ld_off)
        {
            return Err(QpError(
                "structured: KKT entry outside the detected block structure".into(),
            ));
        }
        let nk = n + me;
        let erow_len = erow.len();
        let gact_len = gact.len();
        let ldl_shape = BlockShape {
            doff: doff.clone(),
            bsz: (0..=nb).map(|k| boff[k + 1] - boff[k]).collect(),
            tail: doff[nb] + (boff[nb + 1] - boff[nb]).pow(2),
        };
        // Slacks the Riccati path eliminates in closed form (see `riccati`): primal
        // stage variables of a block with states, no equality row, no coupling in P
        // but their own diagonal, every inequality row holding only the slack and at
        // most one state of the same stage (the L1-priced state-bound slack).
        let mut slacks: Vec<riccati::StableSlack> = Vec::new();
        let mut row_def = vec![false; mi];
        if opt.riccati {
            let mut xset = vec![false; ncore];
            for k in 1..nb {
                for &p in &erow[erp[k - 1]..erp[k]] {
                    xset[boff[k] + p] = true;
                }
            }
            let mut p_offdiag = vec![false; n];
            for j in 0..n {
                for t in data.p.colptr[j]..data.p.colptr[j + 1] {
                    let i = data.p.rowval[t];
                    if i != j {
                        p_offdiag[i] = true;
                        p_offdiag[j] = true;
                    }
                }
            }
            for v in 0..n {
                let kp = kpos[v];
                if is_leaf[v] || kp >= ncore || p_offdiag[v] {
                    continue;
                }
                let (k, pos) = blk(kp);
                if k == 0 || k >= nb {
                    continue;
                }
                let mut rows = Vec::new();
                let mut ok = true;
                for t in data.a.colptr[v]..data.a.colptr[v + 1] {
                    let r = data.a.rowval[t];
                    if r < me {
                        ok = false;
                        break;
                    }
                    let i = r - me;
                    let es = &rent[rptr[i]..rptr[i + 1]];
                    let mut alpha = (u32::MAX, u32::MAX);
                    for &(c, tc) in es {
                        if c == v {
                            continue;
                        }
                        if alpha.0 != u32::MAX || !xset[kpos[c]] || blk(kpos[c]).0 != k {
                            ok = false;
                        }
                        alpha = (tc as u32, (kpos[c] - boff[k]) as u32);
                    }
                    if !ok {
                        break;
                    }
                    rows.push(riccati::SlackRow {
                        row: i as u32,
                        beta: t as u32,
                        alpha: alpha.0,
                        xpos: alpha.1,
                    });
                }
                if ok && !rows.is_empty() {
                    slacks.push(riccati::StableSlack {
                        block: k,
                        pos,
                        rows,
                    });
                }
            }
        }
        // per inequality row: the stage blocks its weight enters (partial refactorisation)
        let stage = |kp: usize| -> u32 {
            let k = blk(kp).0;
            if k < nb { k as u32 + 1 } else { 0 }
        };
        let mut row_redo = vec![0u32; mi];
        for j in 0..n {
            let kp = kpos[j];
            let need = if kp < ncore {
                stage(kp)
            } else {
                let l = kp - ncore;
                lnbr[lptr[l]..lptr[l + 1]]
                    .iter()
                    .map(|&q| stage(q))
                    .max()
                    .unwrap_or(0)
            };
            for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                let r = data.a.rowval[t];
                if r >= me {
                    row_redo[r - me] = row_redo[r - me].max(need);
                }
            }
        }
        // structural pattern of the assembled matrix (after the leaves)
        let mut pat = vec![false; total];
        for &(a, c) in &ents {
            if a < ncore && c < ncore {
                pat[dest(a, c)] = true;
            }
        }
        for &(d, _, _) in &lsch {
            pat[d as usize] = true;
        }
        for &(d, _) in &reg_dest {
            pat[d as usize] = true;
        }
        let mut ldl = BlockLdl {
            nb,
            boff,
            doff,
            eoff,
            erow,
            erp,
            gact,
            goff,
            signs: primal.iter().map(|&p| if p { 1 } else { -1 }).collect(),
            m: vec![0.0; total],
            d: vec![0.0; nk],
            dinv: vec![0.0; nk],
            tmp: vec![0.0; ng.max(1)],
            est: vec![0; erow_len],
            gst: vec![0; nb * gact_len],
            n_dyn: 0,
            ncore,
            ld_off,
            lo_off,
            lptr,
            lnbr,
            lsp,
            lsch,
            lend,
            lfree,
            lown,
            lzero: vec![false; nleaf],
            ldyn: vec![0; nb + 1],
            ric: None,
            ric_active: false,
            ric_fallbacks: 0,
        };
        if opt.riccati {
            ldl.ric = riccati::Plan::detect(&ldl, &pat, &slacks);
        }
        // what the Riccati assembly copies from `base`, as contiguous runs of one
        // owner each, ordered by owner (`ric_copy_ptr`, `ric_single_ptr`: the
        // ranges of owners 0..=nb)
        let mut runs: Vec<(usize, usize, usize)> = Vec::new(); // (owner, start, length)
        if let Some(plan) = &ldl.ric {
            let mut locs = plan.locations();
            let gd = ldl.doff[nb];
            locs.extend(gd..gd + ng * ng);
            locs.extend(ld_off..total);
            locs.extend(ldl.lsch.iter().map(|&(d, _, _)| d as usize));
            let mut locs: Vec<(usize, usize)> =
                locs.into_iter().map(|l| (ldl.owner(l), l)).collect();
            locs.sort_unstable();
            locs.dedup();
            for (o, l) in locs {
                match runs.last_mut() {
                    Some((ro, a, len)) if *ro == o && *a + *len == l => *len += 1,
                    _ => runs.push((o, l, 1)),
                }
            }
        }
        let (mut ric_copy, mut ric_single) = (Vec::new(), Vec::new());
        let (mut ric_copy_ptr, mut ric_single_ptr) = (vec![0u32; nb + 2], vec![0u32; nb + 2]);
        for &(o, a, len) in &runs {
            if len < RUN_MIN {
                ric_single.extend((a..a + len).map(|l| l as u32));
                ric_single_ptr[o + 1] += len as u32;
            } else {
                ric_copy.push((a, len));
                ric_copy_ptr[o + 1] += 1;
            }
        }
        for o in 0..=nb {
            ric_copy_ptr[o + 1] += ric_copy_ptr[o];
            ric_single_ptr[o + 1] += ric_single_ptr[o];
        }
        if ldl.ric.is_some() {
            for sl in &slacks {
                for r in &sl.rows {
                    row_def[r.row as usize] = true;
                }
            }
        }
        // grouped by destination, the groups ordered by owner (a stable sort: a
        // destination's pairs keep their order)
        pairs.sort_by_key(|p| (ldl.owner(p.dest as usize), p.dest));
        // the deferred pairs: the rows of the closed-form slacks, assembled only
        // for the generic path
        let (pairs_def, pairs_main): (Vec<Pair>, Vec<Pair>) =
            pairs.iter().partition(|p| row_def[p.row as usize]);
        let mut pairs = PairGroups::new(&pairs_main, data.a.nzval.len());
        pairs.optr = vec![0; nb + 2];
        for &d in &pairs.dest {
            pairs.optr[ldl.owner(d as usize) + 1] += 1;
        }
        for o in 0..=nb {
            pairs.optr[o + 1] += pairs.optr[o];
        }
        // the partial assembly needs every location that block k's recursion
        // reads (and its leaves' Schur updates write) to be owned by k
        let part_asm = ldl.ric.as_ref().is_some_and(|plan| {
            (0..nb).all(|k| plan.block_locations(k).all(|l| ldl.owner(l) == k))
                && (0..nleaf).all(|l| {
                    ldl.lsch[ldl.lsp[l]..ldl.lsp[l + 1]]
                        .iter()
                        .all(|&(d, _, _)| ldl.owner(d as usize) == ldl.lown[l] as usize)
                })
        });
        let mut ai_colptr = vec![0usize];
        let (mut ai_rowval, mut ai_nz) = (Vec::new(), Vec::new());
        for j in 0..n {
            for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                let r = data.a.rowval[t];
                if r >= me {
                    ai_rowval.push((r - me) as u32);
                    ai_nz.push(t as u32);
                }
            }
            ai_colptr.push(ai_rowval.len());
        }
        let ai_val = vec![0.0; ai_nz.len()];
        let mut ar_ptr = vec![0usize; m + 1];
        for &r in &data.a.rowval {
            ar_ptr[r + 1] += 1;
        }
        for r in 0..m {
            ar_ptr[r + 1] += ar_ptr[r];
        }
        let nnz = data.a.nzval.len();
        let (mut ar_col, mut ar_nz) = (vec![0u32; nnz], vec![0u32; nnz]);
        let mut next = ar_ptr.clone();
        for j in 0..n {
            for t in data.a.colptr[j]..data.a.colptr[j + 1] {
                let r = data.a.rowval[t];
                ar_col[next[r]] = j as u32;
                ar_nz[next[r]] = t as u32;
                next[r] += 1;
            }
        }
        let ar_val = vec![0.0; nnz];
        let mut qp = StructuredQp {
            opt,
            n,
            me,
            mi,
            p_orig: data.p.nzval.clone(),
            a_orig: data.a.nzval.clone(),
            q_orig: data.q.clone(),
            c_orig: finite_or_zero(data.obj_offset),
            b_orig: data.b.clone(),
            dsc: vec![1.0; n],
            esc: vec![1.0; m],
            csc: 1.0,
            nrm_d: vec![0.0; n],
            nrm_e: vec![0.0; m],
            ref_d: vec![0.0; n],
            ref_e: vec![0.0; m],
            scaled: false,
            mean_p: 0.0,
            pnorm_d: vec![0.0; n],
            chg: Vec::with_capacity(data.a.nzval.len()),
            chg_cols: Vec::with_capacity(n),
            chg_rows: Vec::with_capacity(m),
            resc_rows: Vec::with_capacity(m),
            rows_rescaled: 0,
            mark_col: vec![false; n],
            mark_row: vec![false; m],
            ai_pos: positions(&ai_nz, data.a.nzval.len()),
            ar_pos: positions(&ar_nz, data.a.nzval.len()),
            in_place_updates: 0,
            p_colptr: data.p.colptr.clone(),
            p_rowval: data.p.rowval.iter().map(|&r| r as u32).collect(),
            p_nzval: data.p.nzval.clone(),
            p_offend: diag_last(&data.p.colptr, &data.p.rowval),
            a_colptr: data.a.colptr.clone(),
            a_rowval: data.a.rowval.iter().map(|&r| r as u32).collect(),
            a_nzval: data.a.nzval.clone(),
            q: data.q.clone(),
            q_inf: inf_norm(&data.q),
            b: data.b.clone(),
            kpos,
            ldl,
            base,
            ldl_shape,
            p_dest_unique,
            base_fix: vec![0.0; p_dest.len()],
            p_dest,
            reg_dest,
            eq_dest,
            pairs,
            pairs_def: PairGroups::new(&pairs_def, data.a.nzval.len()),
            ric_copy,
            ric_single,
            ric_copy_ptr,
            ric_single_ptr,
            part_asm,
            ric_off: false,
            ir_floor: false,
            ir_stalls: 0,
            z: vec![0.0; n],
            y: vec![0.0; me],
            lam: vec![0.0; mi],
            s: vec![0.0; mi],
            best_z: vec![0.0; n],
            best_y: vec![0.0; me],
            best_l: vec![0.0; mi],
            best_s: vec![0.0; mi],
            sol: vec![0.0; n],
            wz: vec![0.0; n],
            wy: vec![0.0; me],
            wl: vec![0.0; mi],
            ws: vec![0.0; mi],
            w: vec![0.0; mi],
            sinv: vec![0.0; mi],
            rd: vec![0.0; n],
            rp: vec![0.0; m],
            az: vec![0.0; m],
            az_ok: false,
            pz: vec![0.0; n],
            aty: vec![0.0; n],
            dz: vec![0.0; n],
            dy: vec![0.0; me],
            dl: vec![0.0; mi],
            ds: vec![0.0; mi],
            dsa: vec![0.0; mi],
            dla: vec![0.0; mi],
            rhs_z: vec![0.0; n],
            rhs_y: vec![0.0; me],
            kv: vec![0.0; nk],
            kr: vec![0.0; nk],
            tz: vec![0.0; n],
            ty: vec![0.0; me],
            tm: vec![0.0; m],
            rc: vec![0.0; mi],
            ir_steps: 0,
            refine: true,
            warm_next: false,
            value_floor: None,
            has_point: false,
            act: vec![false; mi],
            as_fact_valid: false,
            as_fact_act: vec![false; mi],
            leave_buf: Vec::with_capacity(mi),
            guess_certified: false,
            fact_stale: None,
            as_reused: 0,
            warm_bounds: 0,
            floor_at_start: false,
            moved_dual: 0.0,
            az_of_last_point: false,
            res_last: Residuals::default(),
            res_carry: false,
            polish_solved: 0,
            polish_facts: 0,
            as_solved: 0,
            as_wasted: 0,
            ai_colptr,
            ai_rowval,
            ai_nz,
            ai_val,
            row_redo,
            ar_ptr,
            ar_col,
            ar_nz,
            ar_val,
            elastic,
            a_col,
        };
        qp.rescale();
        let single = (0..m)
            .filter(|&r| qp.ar_ptr[r + 1] - qp.ar_ptr[r] == 1)
            .count();
        tracing::debug!(
            n,
            n_eq = me,
            n_ineq = mi,
            nnz_p = data.p.nzval.len(),
            nnz_a = data.a.nzval.len(),
            single_entry_rows = single,
            kkt_storage = qp.ldl.m.len(),
            riccati = qp.ldl.ric.is_some(),
            "structured QP built"
        );
        Ok(qp)
    }

    /// nrm_d ← max(nrm_d, column ∞-norms of D P D) (P symmetric, upper triangle stored).
    fn p_col_norms(&mut self) {
        for j in 0..self.n {
            for t in self.p_colptr[j]..self.p_colptr[j + 1] {
                let i = self.p_rowval[t] as usize;
                let v = (self.p_orig[t] * self.dsc[i] * self.dsc[j]).abs();
                self.nrm_d[j] = self.nrm_d[j].max(v);
                self.nrm_d[i] = self.nrm_d[i].max(v);
            }
        }
    }

    /// nrm_d, nrm_e ← column ∞-norms of the scaled KKT matrix [DPD DAᵀE; EAD 0].
    fn kkt_col_norms(&mut self) {
        self.nrm_d.fill(0.0);
        self.nrm_e.fill(0.0);
        self.p_col_norms();
        for j in 0..self.n {
            for t in self.a_colptr[j]..self.a_colptr[j + 1] {
                let i = self.a_rowval[t] as usize;
                let v = (self.a_orig[t] * self.esc[i] * self.dsc[j]).abs();
                self.nrm_d[j] = self.nrm_d[j].max(v);
                self.nrm_e[i] = self.nrm_e[i].max(v);
            }
        }
    }

    /// Whether the current D, E still equilibrate the new data: every column
    /// norm within a factor [`RESCALE_DRIFT`] of its value right after the
    /// last full equilibration (zero stays zero). Between SQP iterations and
    /// steps only the avoidance rows move, so this usually holds and saves the
    /// Ruiz passes; any other change triggers a full equilibration.
    fn scaling_holds(&mut self) -> bool {
        self.kkt_col_norms();
        self.nrm_d
            .iter()
            .zip(&self.ref_d)
            .all(|(a, b)| norm_holds(*a, *b))
            && self
                .nrm_e
                .iter()
                .zip(&self.ref_e)
                .all(|(a, b)| norm_holds(*a, *b))
    }

    /// The update of [`QpSolver::update`] when only a few inequality entries of A
    /// moved (an SQP iteration re-linearises the avoidance rows; q and the
    /// dynamics stay): if q is unchanged, at most a quarter of A's nonzeros
    /// changed, none in an equality row, and the column norms of the columns and
    /// rows they touch still pass the test of [`StructuredQp::scaling_holds`],
    /// only those entries are rescaled, with their row-wise copies and barrier
    /// pairs; `b` is rescaled whole. Everything else (D, E, c, P, the base
    /// matrix) is then what [`StructuredQp::rescale`] would compute, bit for bit.
    ///
    /// A moved row whose norm fails the test is re-equilibrated alone: its E_r
    /// is set so that the row's norm is again the one of the last full
    /// equilibration (within the factors' bounds), all its entries are
    /// rescaled, and the columns it enters must then pass the test. D, c, P and
    /// the base matrix stay, so only the scaling of those rows differs from what
    /// a full update would compute. The ball-on-plate's product rows change
    /// their norms by factors 0.04 to 4 along the plate's edge; each full
    /// update there cost about 335 k instructions, as much as a whole step at
    /// rest.
    ///
    /// Returns `false`, having changed nothing but the marks' scratch, when the
    /// full update must run.
    fn update_in_place(&mut self, data: &QpData) -> bool {
        if !self.scaled
            || self
                .q_orig
                .iter()
                .zip(&data.q)
                .any(|(a, b)| a.to_bits() != b.to_bits())
        {
            return false;
        }
        self.chg.clear();
        for (t, (a, b)) in self.a_orig.iter().zip(&data.a.nzval).enumerate() {
            if a.to_bits() != b.to_bits() {
                self.chg.push(t as u32);
            }
        }
        if self.chg.len() > self.a_orig.len() / 4 {
            return false;
        }
        self.chg_cols.clear();
        self.chg_rows.clear();
        for &t in &self.chg {
            let (j, r) = (
                self.a_col[t as usize] as usize,
                self.a_rowval[t as usize] as usize,
            );
            if r < self.me {
                // the equalities live in the base matrix and the Riccati plan
                self.clear_marks();
                return false;
            }
            if !self.mark_col[j] {
                self.mark_col[j] = true;
                self.chg_cols.push(j as u32);
            }
            if !self.mark_row[r] {
                self.mark_row[r] = true;
                self.chg_rows.push(r as u32);
            }
        }
        // The test of `scaling_holds`, on the new norms of the touched rows and
        // columns. A moved row whose norm drifted is first re-equilibrated alone
        // (its E_r brought back to the norm of the last full equilibration); the
        // columns it enters are then tested with the new E_r.
        let a_new = &data.a.nzval;
        self.resc_rows.clear();
        let mut holds = true;
        for &r in &self.chg_rows {
            let r = r as usize;
            let mut v = 0.0f64;
            for e in self.ar_ptr[r]..self.ar_ptr[r + 1] {
                let (t, j) = (self.ar_nz[e] as usize, self.ar_col[e] as usize);
                v = v.max((a_new[t] * self.esc[r] * self.dsc[j]).abs());
            }
            if norm_holds(v, self.ref_e[r]) {
                continue;
            }
            let e_new = self.esc[r] * self.ref_e[r] / v;
            if !(v > 0.0 && e_new.is_finite() && (SCALE_MIN..=SCALE_MAX).contains(&e_new)) {
                holds = false;
                break;
            }
            self.resc_rows.push((r as u32, self.esc[r]));
            self.esc[r] = e_new;
            for e in self.ar_ptr[r]..self.ar_ptr[r + 1] {
                let j = self.ar_col[e] as usize;
                if !self.mark_col[j] {
                    self.mark_col[j] = true;
                    self.chg_cols.push(j as u32);
                }
            }
        }
        holds = holds
            && self.chg_cols.iter().all(|&j| {
                let j = j as usize;
                let mut v = self.pnorm_d[j];
                for t in self.a_colptr[j]..self.a_colptr[j + 1] {
                    v = v.max((a_new[t] * self.esc[self.a_rowval[t] as usize] * self.dsc[j]).abs());
                }
                norm_holds(v, self.ref_d[j])
            });
        self.clear_marks();
        if !holds {
            for &(r, e) in &self.resc_rows {
                self.esc[r as usize] = e;
            }
            return false;
        }
        // the other entries of the re-equilibrated rows are rescaled below too
        for &(r, _) in &self.resc_rows {
            let r = r as usize;
            for e in self.ar_ptr[r]..self.ar_ptr[r + 1] {
                let t = self.ar_nz[e];
                if a_new[t as usize].to_bits() == self.a_orig[t as usize].to_bits() {
                    self.chg.push(t);
                }
            }
        }
        self.rows_rescaled += self.resc_rows.len() as u64;
        for &t in &self.chg {
            let t = t as usize;
            let (j, r) = (self.a_col[t] as usize, self.a_rowval[t] as usize);
            // a moved row inside the factorised guess changes its matrix (only in
            // the blocks it enters, for the partial refactorisation); one outside it
            // changes the matrix by its weight AS_W_OFF only
            if self.as_fact_act[r - self.me] {
                if self.partial_possible() {
                    let k = self.row_redo[r - self.me];
                    self.fact_stale = Some(self.fact_stale.map_or(k, |s| s.max(k)));
                    // the last residuals no longer hold at the guess's rows
                    self.res_carry = false;
                } else {
                    self.as_fact_valid = false;
                }
            }
            // the last point's dual residual moves by (ΔA)ᵀλ (scaled, but for c)
            let dl = ((a_new[t] - self.a_orig[t]) * self.dsc[j] * self.wl[r - self.me]).abs();
            self.moved_dual = self.moved_dual.max(dl);
            self.a_orig[t] = a_new[t];
            let v = self.a_orig[t] * self.esc[r] * self.dsc[j];
            self.a_nzval[t] = v;
            if let Some(p) = self.ai_val.get_mut(self.ai_pos[t] as usize) {
                *p = v;
            }
            if let Some(p) = self.ar_val.get_mut(self.ar_pos[t] as usize) {
                *p = v;
            }
        }
        self.pairs.refresh_some(&self.a_nzval, &self.chg);
        self.pairs_def.refresh_some(&self.a_nzval, &self.chg);
        for (bi, (&b0, &e)) in self.b.iter_mut().zip(self.b_orig.iter().zip(&self.esc)) {
            *bi = b0 * e;
        }
        true
    }

    /// Clears the marks of [`StructuredQp::update_in_place`].
    fn clear_marks(&mut self) {
        for &j in &self.chg_cols {
            self.mark_col[j as usize] = false;
        }
        for &r in &self.chg_rows {
            self.mark_row[r as usize] = false;
        }
    }

    /// Ruiz equilibration of the KKT matrix [P Aᵀ; A 0] (as in Clarabel and OSQP):
    /// D and E are refined [`RUIZ_ITERS`] times by the inverse square roots of the
    /// column norms, clamped to [1e-4, 1e4]; then the cost is scaled by
    /// c = 1 / max(mean column norm of D P D, ‖D q‖∞). The iteration works on
    /// (c D P D, c D q, E A D, E b); the weights here span 0.1 to 1e6, which an
    /// unscaled interior point crawls through. D and E are kept across updates
    /// while [`StructuredQp::scaling_holds`] (c is recomputed on every update);
    /// the warm-start point is kept unscaled.
    fn rescale(&mut self) {
        self.as_fact_valid = false;
        self.res_carry = false;
        let n = self.n;
        let full = !(self.scaled && self.scaling_holds());
        if full {
            self.dsc.fill(1.0);
            self.esc.fill(1.0);
            for _ in 0..RUIZ_ITERS {
                self.kkt_col_norms();
                for (d, &nv) in self.dsc.iter_mut().zip(&self.nrm_d) {
                    if nv > 0.0 && nv.is_finite() {
                        *d = (*d / nv.sqrt()).clamp(SCALE_MIN, SCALE_MAX);
                    }
                }
                for (e, &nv) in self.esc.iter_mut().zip(&self.nrm_e) {
                    if nv > 0.0 && nv.is_finite() {
                        *e = (*e / nv.sqrt()).clamp(SCALE_MIN, SCALE_MAX);
                    }
                }
            }
            self.kkt_col_norms();
            self.ref_d.copy_from_slice(&self.nrm_d);
            self.ref_e.copy_from_slice(&self.nrm_e);
            self.nrm_d.fill(0.0);
            self.p_col_norms();
            self.mean_p = self.nrm_d.iter().sum::<f64>() / n.max(1) as f64;
            self.pnorm_d.copy_from_slice(&self.nrm_d);
            self.scaled = true;
        }
        // cost scaling
        let mean_p = self.mean_p;
        let q_inf = self
            .q_orig
            .iter()
            .zip(&self.dsc)
            .fold(0.0f64, |a, (q, d)| a.max((q * d).abs()));
        let cn = mean_p.max(q_inf);
        self.csc = if cn > 0.0 && cn.is_finite() {
            (1.0 / cn).clamp(SCALE_MIN, SCALE_MAX)
        } else {
            1.0
        };
        let c = self.csc;
        for j in 0..n {
            for t in self.p_colptr[j]..self.p_colptr[j + 1] {
                let i = self.p_rowval[t] as usize;
                self.p_nzval[t] = c * self.p_orig[t] * self.dsc[i] * self.dsc[j];
            }
            for t in self.a_colptr[j]..self.a_colptr[j + 1] {
                let i = self.a_rowval[t] as usize;
                self.a_nzval[t] = self.a_orig[t] * self.esc[i] * self.dsc[j];
            }
            self.q[j] = c * self.q_orig[j] * self.dsc[j];
        }
        self.q_inf = inf_norm(&self.q);
        for (bi, (&b0, &e)) in self.b.iter_mut().zip(self.b_orig.iter().zip(&self.esc)) {
            *bi = b0 * e;
        }
        if full || !self.p_dest_unique {
            self.base.fill(0.0);
            for &(d, r) in &self.reg_dest {
                self.base[d as usize] += r;
            }
            // A_E is constant within a solve: its entries live in the base matrix.
            for &(d, t) in &self.eq_dest {
                self.base[d as usize] += self.a_nzval[t as usize];
            }
            for (f, &d) in self.base_fix.iter_mut().zip(&self.p_dest) {
                *f = self.base[d as usize];
            }
            for (t, &d) in self.p_dest.iter().enumerate() {
                self.base[d as usize] += self.p_nzval[t];
            }
            if let Some(plan) = &mut self.ldl.ric {
                plan.refresh_dynamics(&self.base);
            }
        } else {
            // D and E kept: only the cost scale c moved, which touches P's entries
            // alone (the regularisation and A_E at the same places are kept in
            // `base_fix`), so the 0.5 MB constant matrix is not rebuilt.
            for ((&d, &f), &p) in self.p_dest.iter().zip(&self.base_fix).zip(&self.p_nzval) {
                self.base[d as usize] = f + p;
            }
        }
        self.pairs.refresh(&self.a_nzval);
        self.pairs_def.refresh(&self.a_nzval);
        for (v, &t) in self.ai_val.iter_mut().zip(&self.ai_nz) {
            *v = self.a_nzval[t as usize];
        }
        for (v, &t) in self.ar_val.iter_mut().zip(&self.ar_nz) {
            *v = self.a_nzval[t as usize];
        }
    }

    /// out = P z (P symmetric, upper triangle stored).
    fn p_mul(&self, z: &[f64], out: &mut [f64]) {
        out.fill(0.0);
        let Some(offend) = &self.p_offend else {
            for j in 0..self.n {
                let zj = z[j];
                let mut acc = 0.0;
                for t in self.p_colptr[j]..self.p_colptr[j + 1] {
                    let i = self.p_rowval[t] as usize;
                    let v = self.p_nzval[t];
                    if i == j {
                        acc += v * zj;
                    } else {
                        out[i] += v * zj;
                        acc += v * z[i];
                    }
                }
                out[j] += acc;
            }
            return;
        };
        // the same sums in the same order: off-diagonals, then the diagonal (last)
        for (j, (w, &oe)) in self.p_colptr.windows(2).zip(offend).enumerate() {
            let zj = z[j];
            let mut acc = 0.0;
            for (&i, &v) in self.p_rowval[w[0]..oe].iter().zip(&self.p_nzval[w[0]..oe]) {
                let i = i as usize;
                out[i] += v * zj;
                acc += v * z[i];
            }
            if oe < w[1] {
                acc += self.p_nzval[oe] * zj;
            }
            out[j] += acc;
        }
    }

    /// out = A z (all rows).
    fn a_mul(&self, z: &[f64], out: &mut [f64]) {
        self.rows_mul(0, z, out);
    }

    /// out = A_I z (the inequality rows only, `out` mi long).
    fn ai_mul(&self, z: &[f64], out: &mut [f64]) {
        self.rows_mul(self.me, z, out);
    }

    /// out\[i\] = (A z)\[r0 + i\] for the rows r0.. of A, by the CSR copy.
    fn rows_mul(&self, r0: usize, z: &[f64], out: &mut [f64]) {
        let ptr = &self.ar_ptr[r0..];
        for (o, w) in out.iter_mut().zip(ptr.windows(2)) {
            let (lo, hi) = (w[0], w[1]);
            let mut s = 0.0;
            for (&c, &v) in self.ar_col[lo..hi].iter().zip(&self.ar_val[lo..hi]) {
                s += v * z[c as usize];
            }
            *o = s;
        }
    }

    /// out = A_Iᵀ v (v over the inequality rows).
    fn ait_mul(&self, v: &[f64], out: &mut [f64]) {
        for (j, o) in out.iter_mut().enumerate().take(self.n) {
            let (lo, hi) = (self.ai_colptr[j], self.ai_colptr[j + 1]);
            let mut s = 0.0;
            for (&r, &a) in self.ai_rowval[lo..hi].iter().zip(&self.ai_val[lo..hi]) {
                s += a * v[r as usize];
            }
            *o = s;
        }
    }

    /// out = Aᵀ v (v over all rows).
    fn at_mul(&self, v: &[f64], out: &mut [f64]) {
        for (o, w) in out[..self.n].iter_mut().zip(self.a_colptr.windows(2)) {
            let (lo, hi) = (w[0], w[1]);
            let mut s = 0.0;
            for (&a, &r) in self.a_nzval[lo..hi].iter().zip(&self.a_rowval[lo..hi]) {
                s += a * v[r as usize];
            }
            *o = s;
        }
    }

    /// Assembles and factorises the reduced KKT matrix for the current W: by the
    /// Riccati path when it applies (copying from `base` only the entries it
    /// reads, `ric_copy`), else, or when the recursion fails its tests, by the
    /// generic path on the full matrix.
    fn assemble_factor(&mut self) {
        self.assemble_factor_from(usize::MAX);
    }

    /// [`StructuredQp::assemble_factor`] where the Riccati recursion factorises
    /// only the stage blocks `..redo` anew (the caller vouches that the last
    /// factorisation was the Riccati one and that nothing in blocks `redo..`
    /// changed since). The assembly and the leaves' elimination cover those
    /// blocks and the global block only ([`BlockLdl::owner`]; in full if the
    /// plan reads a location another block owns): the storage of blocks `redo..`
    /// still holds their last assembly, with their leaves eliminated.
    fn assemble_factor_from(&mut self, redo: usize) {
        self.as_fact_valid = false;
        self.fact_stale = None;
        if self.ldl.ric.is_some() && !self.ric_off {
            // the owners 0..redo and the global one (all of them for redo ≥ nb)
            let nb = self.ldl.nb;
            let asm = if self.part_asm { redo.min(nb) } else { nb };
            let m = &mut self.ldl.m;
            // (one range when every owner is in)
            let parts = if asm < nb {
                [0..asm, nb..nb + 1]
            } else {
                [0..nb + 1, nb + 1..nb + 1]
            };
            for os in parts {
                let run = |p: &[u32]| p[os.start] as usize..p[os.end] as usize;
                for &(a, len) in &self.ric_copy[run(&self.ric_copy_ptr)] {
                    m[a..a + len].copy_from_slice(&self.base[a..a + len]);
                }
                for &l in &self.ric_single[run(&self.ric_single_ptr)] {
                    m[l as usize] = self.base[l as usize];
                }
                self.pairs.add_groups(m, &self.w, run(&self.pairs.optr));
            }
            if !self.ldl.factor_riccati(&self.w, &self.a_nzval, redo, asm) {
                self.riccati_failed();
            }
            return;
        }
        self.assemble_full();
        self.ldl.factor_generic();
    }

    /// Whether the factorisation in storage may be refactorised in part: the
    /// option is on and the last factorisation took the Riccati path.
    fn partial_possible(&self) -> bool {
        self.opt.partial_refactor && self.ldl.ric_active && !self.ric_off
    }

    /// Replaces a failed Riccati factorisation (its tests, or an overflow in the
    /// solve) by the generic one on the fully assembled matrix. The weights that
    /// failed the recursion only grow in the remaining iterations, so the rest of
    /// this solve takes the generic path at once.
    fn riccati_failed(&mut self) {
        self.ldl.ric_fallbacks += 1;
        self.ric_off = true;
        self.assemble_full();
        self.ldl.factor_generic();
    }

    /// The KKT right-hand side (rhs_z, rhs_y) into `kv`, in KKT order.
    fn load_rhs(&mut self) {
        for v in 0..self.n {
            self.kv[self.kpos[v]] = self.rhs_z[v];
        }
        for r in 0..self.me {
            self.kv[self.kpos[self.n + r]] = self.rhs_y[r];
        }
    }

    /// The full reduced KKT matrix for the current W in the storage (all rows).
    fn assemble_full(&mut self) {
        let m = &mut self.ldl.m;
        // Only the lower triangles of the diagonal blocks are ever read: copy
        // those column by column, and E and G (stored after them) in one go.
        let ldl = &self.ldl_shape;
        for (k, &off) in ldl.doff.iter().enumerate() {
            let nb = ldl.bsz[k];
            for c in 0..nb {
                let a = off + c * nb + c;
                let b = off + (c + 1) * nb;
                m[a..b].copy_from_slice(&self.base[a..b]);
            }
        }
        m[ldl.tail..].copy_from_slice(&self.base[ldl.tail..]);
        self.pairs.add_to(m, &self.w);
        self.pairs_def.add_to(m, &self.w);
    }

    /// Unregularised reduced KKT times (vz, vy) into (oz, oy); uses `tm`.
    fn kkt_mul(&mut self, vz: &[f64], vy: &[f64], oz: &mut [f64], oy: &mut [f64]) {
        let mut tm = std::mem::take(&mut self.tm);
        self.a_mul(vz, &mut tm);
        oy.copy_from_slice(&tm[..self.me]);
        tm[..self.me].copy_from_slice(vy);
        for (t, w) in tm[self.me..].iter_mut().zip(&self.w) {
            *t *= w;
        }
        self.at_mul(&tm, oz);
        self.tm = tm;
        let mut pz = std::mem::take(&mut self.pz);
        self.p_mul(vz, &mut pz);
        for (o, p) in oz.iter_mut().zip(&pz) {
            *o += p;
        }
        self.pz = pz;
    }

    /// Solves K [dz; dy] = [rhs_z; rhs_y], refined when the caller asks for it
    /// (`refine`) and the QP has not hit its refinement floor; a dynamically
    /// regularised pivot is refined away in every direction.
    ///
    /// The corrector passes the solve's `refine` flag (late iterations only), the
    /// starting point `true`, and the predictor `false`: its direction only sets the
    /// centring σ and the second-order term of the corrector, and an
    /// unrefined one changed neither enough to matter (replayed UAV flight:
    /// 2.41 IPM iterations per step either way, steps with 1/2/3 QPs
    /// 8318/4680/3 → 8316/4682/3; ball-on-plate t1 7.79 either way), while the
    /// refinement's residual check alone is a KKT product per direction
    /// (callgrind, 300-step UAV window: 6.79 → 6.62 G instructions, −2.6 %;
    /// ball-on-plate t1 −3.1 %).
    fn kkt_solve(&mut self, refine: bool) {
        let (n, me) = (self.n, self.me);
        self.load_rhs();
        self.ldl.solve(&mut self.kv);
        if self.ldl.ric_active && !all_finite(&self.kv) {
            // a Riccati factorisation that overflows in the solve
            self.riccati_failed();
            self.load_rhs();
            self.ldl.solve(&mut self.kv);
        }
        for v in 0..n {
            self.dz[v] = self.kv[self.kpos[v]];
        }
        for r in 0..me {
            self.dy[r] = self.kv[self.kpos[n + r]];
        }
        if (!refine || self.ir_floor) && self.ldl.n_dyn == 0 {
            return;
        }
        let rn = inf_norm(&self.rhs_z).max(inf_norm(&self.rhs_y));
        let thr = 1e-10 * (1.0 + rn);
        let mut e_prev = f64::INFINITY;
        let mut corrections = 0usize;
        while corrections < IR_MAX {
            let (dz, dy) = (std::mem::take(&mut self.dz), std::mem::take(&mut self.dy));
            let (mut tz, mut ty) = (std::mem::take(&mut self.tz), std::mem::take(&mut self.ty));
            self.kkt_mul(&dz, &dy, &mut tz, &mut ty);
            self.dz = dz;
            self.dy = dy;
            let e = self
                .rhs_z
                .iter()
                .zip(&tz)
                .chain(self.rhs_y.iter().zip(&ty))
                .fold(0.0f64, |a, (r, t)| a.max((r - t).abs()));
            let stalled = corrections > 0 && e > IR_STALL * e_prev;
            if stalled && corrections == 1 {
                self.ir_stalls += 1;
                self.ir_floor = self.ir_stalls >= 2;
            } else if e <= thr {
                self.ir_stalls = 0;
            }
            if e <= thr || stalled {
                if stalled && e > e_prev {
                    // the last correction (still in `kr`) made it worse: undo it
                    for v in 0..n {
                        self.dz[v] -= self.kr[self.kpos[v]];
                    }
                    for r in 0..me {
                        self.dy[r] -= self.kr[self.kpos[n + r]];
                    }
                }
                self.tz = tz;
                self.ty = ty;
                break;
            }
            for v in 0..n {
                self.kr[self.kpos[v]] = self.rhs_z[v] - tz[v];
            }
            for r in 0..me {
                self.kr[self.kpos[n + r]] = self.rhs_y[r] - ty[r];
            }
            self.tz = tz;
            self.ty = ty;
            e_prev = e;
            corrections += 1;
            self.ir_steps += 1;
            self.ldl.solve(&mut self.kr);
            for v in 0..n {
                self.dz[v] += self.kr[self.kpos[v]];
            }
            for r in 0..me {
                self.dy[r] += self.kr[self.kpos[n + r]];
            }
        }
    }

    /// Residuals at the current iterate; returns (pres, dres, pobj, dobj) with norms.
    fn residuals(&mut self) -> Residuals {
        let me = self.me;
        if !self.az_ok {
            let mut az = std::mem::take(&mut self.az);
            self.a_mul(&self.z, &mut az);
            self.az = az;
            self.az_ok = true;
        }
        let mut pz = std::mem::take(&mut self.pz);
        self.p_mul(&self.z, &mut pz);
        self.pz = pz;
        let mut tm = std::mem::take(&mut self.tm);
        tm[..me].copy_from_slice(&self.y);
        tm[me..].copy_from_slice(&self.lam);
        let mut aty = std::mem::take(&mut self.aty);
        self.at_mul(&tm, &mut aty);
        self.tm = tm;
        self.aty = aty;
        self.residuals_from_products()
    }

    /// The residuals from the products P z in `pz`, Aᵀ(y, λ) in `aty` and A z in
    /// `az`, which must be those of the current point: [`StructuredQp::residuals`]
    /// forms them first; the active-set start reuses them after a change of guess
    /// at the same point (see [`StructuredQp::flip_signs`]).
    fn residuals_from_products(&mut self) -> Residuals {
        self.res_carry = false;
        let pz = std::mem::take(&mut self.pz);
        let aty = std::mem::take(&mut self.aty);
        let mut zpz = 0.0;
        let mut qz = 0.0;
        let mut rdz = 0.0;
        for (((rd, p), (q, a)), z) in self
            .rd
            .iter_mut()
            .zip(&pz)
            .zip(self.q.iter().zip(&aty))
            .zip(&self.z)
        {
            *rd = p + q + a;
            zpz += z * p;
            qz += q * z;
            rdz += *rd * z;
        }
        let (by, prel) = self.primal_residuals();
        let aty_norm = inf_norm(&aty);
        let res = Residuals {
            pres: prel,
            dres: inf_norm(&self.rd),
            dscale: dual_scale(self.q_inf, &pz, aty_norm),
            pobj: 0.5 * zpz + qz,
            dobj: -0.5 * zpz - by + rdz,
            by,
            aty_norm,
        };
        self.pz = pz;
        self.aty = aty;
        res
    }

    /// r_p = A z (+ s) − b into `rp` from the A z in `az`; returns bᵀ(y, λ) and the
    /// largest row-wise relative primal residual.
    fn primal_residuals(&mut self) -> (f64, f64) {
        let me = self.me;
        let az = &self.az;
        let mut by = 0.0;
        // Row-wise relative primal residual: a row with a large right-hand side (a
        // far bound, ~1e4 after scaling) must not loosen the test of the dynamics
        // rows, whose residual the controller's re-simulated plan accumulates.
        // |v| / den > prel ⇔ |v| > prel·den: divide only on a new maximum; and as
        // den ≥ 1, a row with |v| ≤ prel (most rows: an inactive one's is 0 in the
        // active-set start) needs no den at all.
        let mut prel = 0.0f64;
        let mut row = |v: f64, a: f64, b: f64| {
            let va = v.abs();
            if va > prel {
                let den = 1.0 + b.abs().max(a.abs());
                if va > prel * den {
                    prel = prel.max(va / den);
                }
            }
        };
        for ((rp, (&a, &b)), y) in self.rp[..me]
            .iter_mut()
            .zip(az[..me].iter().zip(&self.b[..me]))
            .zip(&self.y)
        {
            *rp = a - b;
            by += b * y;
            row(*rp, a, b);
        }
        for ((rp, (&a, &b)), (s, l)) in self.rp[me..]
            .iter_mut()
            .zip(az[me..].iter().zip(&self.b[me..]))
            .zip(self.s.iter().zip(&self.lam))
        {
            *rp = a + s - b;
            by += b * l;
            row(*rp, a, b);
        }
        (by, prel)
    }

    /// The residuals at the start of an active-set start that reuses the last
    /// factorisation (see "Reusing the last factorisation"), from those of the
    /// last solve's end point: only rows outside the guess moved, where λ = 0, and
    /// q, P are unchanged, so r_d = P z + q + Aᵀ(y, λ) and its norms are those of
    /// the last evaluation (z differs by the rounding of its unscaling); r_p and
    /// bᵀ(y, λ) are recomputed from the new A z and b.
    fn residuals_carried(&mut self) -> Residuals {
        let last = self.res_last;
        let (by, prel) = self.primal_residuals();
        Residuals {
            pres: prel,
            dobj: last.dobj + last.by - by,
            by,
            ..last
        }
    }

    /// Largest step in (0, 1] keeping s + α ds ≥ 0 and λ + α dλ ≥ 0.
    fn max_step(s: &[f64], ds: &[f64], l: &[f64], dl: &[f64]) -> f64 {
        Self::step_to_boundary(s, ds).min(Self::step_to_boundary(l, dl))
    }

    /// The largest a ≤ 1 with x + a·d ≥ 0 (x > 0).
    fn step_to_boundary(x: &[f64], d: &[f64]) -> f64 {
        // −x/d < a ⇔ x < a·(−d) for d < 0: divide only when the bound tightens.
        // With x > 0 (s and λ stay positive) and a > 0, x < −a·d already implies
        // d < 0: one test per entry, almost always false, so a branch the CPU
        // predicts (the sign test alone was a coin flip per entry).
        let mut a: f64 = 1.0;
        for (x, d) in x.iter().zip(d) {
            if *x < -a * *d {
                a = a.min(-x / d);
            }
        }
        a
    }

    /// dλ and ds from dz for a given r_c (stored in `rc`; r_c ⊘ s as r_c ∘ `sinv`).
    fn recover(&mut self) {
        let me = self.me;
        let mut tm = std::mem::take(&mut self.tm);
        self.ai_mul(&self.dz, &mut tm[me..]);
        for ((((ds, dl), (adz, ri)), w), (rc, si)) in self
            .ds
            .iter_mut()
            .zip(self.dl.iter_mut())
            .zip(tm[me..].iter().zip(&self.rp[me..]))
            .zip(&self.w)
            .zip(self.rc.iter().zip(&self.sinv))
        {
            *ds = -ri - adz;
            *dl = w * (adz + ri) - rc * si;
        }
        self.tm = tm;
    }

    /// [`StructuredQp::build_rhs`] of the active-set start (r_c = 0): W r_i is
    /// formed over the rows of the guess only, A_Iᵀ(W r_i) as a scatter over their
    /// entries. An inactive row's r_i is s + A z − b with s = b − A z, zero up to
    /// one rounding, and its weight is [`AS_W_OFF`]: its term is ~1e-26 of an
    /// active row's, so leaving it out changes nothing but rounding, and the
    /// product costs the guess's entries instead of all of A_I's.
    fn build_rhs_active_set(&mut self) {
        let me = self.me;
        let mut tz = std::mem::take(&mut self.tz);
        tz[..self.n].fill(0.0);
        for (i, (&a, (&w, &rp))) in self
            .act
            .iter()
            .zip(self.w.iter().zip(&self.rp[me..]))
            .enumerate()
        {
            if a {
                self.add_row(me + i, w * rp, &mut tz);
            }
        }
        self.rhs_from(&tz);
        self.tz = tz;
    }

    /// rhs_z = −r_d − A_Iᵀ(W r_i − r_c ⊘ s), rhs_y = −r_e.
    fn build_rhs(&mut self) {
        let me = self.me;
        let mut tm = std::mem::take(&mut self.tm);
        for ((t, (w, rp)), (rc, si)) in tm[me..]
            .iter_mut()
            .zip(self.w.iter().zip(&self.rp[me..]))
            .zip(self.rc.iter().zip(&self.sinv))
        {
            *t = w * rp - rc * si;
        }
        let mut tz = std::mem::take(&mut self.tz);
        self.ait_mul(&tm[me..], &mut tz);
        self.rhs_from(&tz);
        self.tm = tm;
        self.tz = tz;
    }

    /// rhs_z = −r_d − t, rhs_y = −r_e, for t = A_Iᵀ(W r_i − r_c ⊘ s) in `tz`.
    fn rhs_from(&mut self, tz: &[f64]) {
        for ((h, rd), t) in self.rhs_z.iter_mut().zip(&self.rd).zip(tz) {
            *h = -rd - t;
        }
        for (h, rp) in self.rhs_y.iter_mut().zip(&self.rp[..self.me]) {
            *h = -rp;
        }
    }

    /// out += c · (row r of A) over that row's entries (the scaled A, by rows).
    fn add_row(&self, r: usize, c: f64, out: &mut [f64]) {
        for e in self.ar_ptr[r]..self.ar_ptr[r + 1] {
            out[self.ar_col[e] as usize] += self.ar_val[e] * c;
        }
    }

    /// The end point of the last solve (unscaled `wz`, `wy`, `wl`) in the current
    /// scaling: z̃ = z ⊘ D, ỹ = c y ⊘ E, λ̃ = c λ ⊘ E.
    fn load_last_point(&mut self) {
        let me = self.me;
        let c = self.csc;
        for j in 0..self.n {
            self.z[j] = self.wz[j] / self.dsc[j];
        }
        for r in 0..me {
            self.y[r] = c * self.wy[r] / self.esc[r];
        }
        for i in 0..self.mi {
            self.lam[i] = c * self.wl[i] / self.esc[me + i];
        }
    }

    /// Whether the last solve's end point, against the new data, already proves
    /// the value bound `floor` (scaled objective, without its constant): the
    /// corrected dual objective d̃ (module docs, "Value bound") at (z, y, λ) of
    /// the last point, with s = max(b_I − A_I z, 0) and violated elastic rows'
    /// slacks raised, under the same residual limits as in the interior-point
    /// method. The primal residual is tested first, from A z alone; that A z is
    /// handed to the active-set start (`az_of_last_point`) when z was not moved.
    /// Leaves (z, y, λ, s) overwritten; every path of `solve` reloads them.
    fn last_point_bounds_value(&mut self, floor: f64) -> bool {
        // The dual residual, first estimated from the moved entries alone
        // (`moved_dual`; the last point's own is at the tolerance) against the
        // lower end 1 + ‖q‖∞ of its scale: a re-linearised row with a multiplier
        // (the UAV's confirming QPs: 2e-4 against 1e-5) fails the test anyway,
        // and the products below cost as much as a residual evaluation.
        if !floor.is_finite() || self.csc * self.moved_dual > BOUND_DRES * (1.0 + self.q_inf) {
            return false;
        }
        let me = self.me;
        self.load_last_point();
        let mut az = std::mem::take(&mut self.az);
        self.a_mul(&self.z, &mut az);
        let moved = self.raise_elastic_slacks(&mut az);
        for i in 0..self.mi {
            self.s[i] = (self.b[me + i] - az[me + i]).max(0.0);
        }
        self.az = az;
        self.az_of_last_point = !moved;
        let (_, prel) = self.primal_residuals();
        if prel.is_nan() || prel > BOUND_PRES {
            return false;
        }
        self.az_ok = true;
        let r = self.residuals();
        self.az_ok = false;
        r.dres.is_finite()
            && r.dobj.is_finite()
            && r.dres <= BOUND_DRES * r.dscale
            && r.dobj >= floor
    }

    /// Raises the elastic slack of every row that z violates (A z in `az`) until
    /// the row holds, and brings `az` up to date; returns whether z moved.
    fn raise_elastic_slacks(&mut self, az: &mut [f64]) -> bool {
        let me = self.me;
        let mut moved = false;
        for i in 0..self.mi {
            let t = self.elastic[i];
            if t == u32::MAX {
                continue;
            }
            let v = az[me + i] - self.b[me + i];
            let a = self.a_nzval[t as usize];
            if v > 0.0 && a < 0.0 {
                self.z[self.a_col[t as usize] as usize] += v / -a;
                moved = true;
            }
        }
        if moved {
            self.a_mul(&self.z, az);
        }
        moved
    }

    /// The per-solve state of the factorisation path, the refinement and A z, as
    /// a solve starts (and as the interior-point method starts after a failed
    /// active-set start).
    fn reset_solve_state(&mut self) {
        self.az_of_last_point = false;
        self.ric_off = false;
        self.ir_floor = false;
        self.ir_stalls = 0;
        self.refine = true;
        self.az_ok = false;
    }

    /// Warm start: the last (z, y) with the slacks recomputed for the new data,
    /// s = max(b_I − A_I z, ·) and λ pushed away from the boundary so that every
    /// s_i λ_i ≥ μ_w, with μ_w = max(10·mean(s∘λ) of the last point, 2e-4 · the new
    /// primal residual at z, 2e-3 · the new dual residual, 1e-8): re-centring keeps the
    /// first Newton steps long.
    /// Elastic slacks of violated rows are raised first.
    ///
    /// After a failed active-set start (`after_as`) the new QP is by that token far
    /// from the last solution, and the primal-residual factor is
    /// [`WARM_MU_RESIDUAL_AS`].
    ///
    /// Measured against shifted starts (UAV, 200 closed-loop steps, 8 obstacles,
    /// with this re-centring but before the residual term, qp_tol 1e-6): the
    /// unshifted point needed 3.8 IPM iterations per step; shifted by one stage
    /// (primal and the multipliers of matching rows) 14.0, the shifted primal with
    /// unshifted multipliers 8.0, the Lemma-3 candidate plan as primal 8.0. At
    /// Ts = 10 ms the unshifted pair is close and, unlike the others, consistent.
    fn warm_point(&mut self, after_as: bool) {
        let me = self.me;
        let c = self.csc;
        self.load_last_point();
        // the scaled complementarity s̃ λ̃ = c s λ
        let mut mu = 0.0;
        for i in 0..self.mi {
            mu += c * self.ws[i] * self.wl[i];
        }
        let mut az = std::mem::take(&mut self.az);
        self.a_mul(&self.z, &mut az);
        // A row that the new data violates at the old point (a newly sensed
        // obstacle, a re-linearised one) and that has an elastic slack: raise the
        // slack until the row holds. Without this the first iterations crawl with
        // tiny steps (a replayed UAV flight: p99 11.8 → 6.5 ms, 4.0 → 3.5 IPM
        // iterations per step).
        self.raise_elastic_slacks(&mut az);
        // The new data's primal residual at the old point (row-relative; an
        // inequality counts only when violated) raises the floor: a QP that moved
        // far from the old solution (the UAV's take-off) needs a wider
        // neighbourhood of the central path than one that barely moved.
        let mut pw = 0.0f64;
        for r in 0..me {
            pw = pw.max((az[r] - self.b[r]).abs() / (1.0 + self.b[r].abs()));
        }
        for i in 0..self.mi {
            let r = me + i;
            pw = pw.max((az[r] - self.b[r]).max(0.0) / (1.0 + self.b[r].abs()));
        }
        // ... and so does its dual residual (a re-linearised penalty changes Aᵀλ even
        // where the primal point still fits).
        let dw = self.dual_residual_rel();
        let mu_res = if after_as {
            WARM_MU_RESIDUAL_AS
        } else {
            WARM_MU_RESIDUAL
        };
        let mu_w = (WARM_MU_FACTOR * mu / self.mi.max(1) as f64)
            .max(WARM_MU_MIN)
            .max(mu_res * pw)
            .max(WARM_MU_DUAL * dw);
        let floor = mu_w.sqrt();
        for i in 0..self.mi {
            let s0 = self.b[me + i] - az[me + i];
            let l0 = self.lam[i];
            // Only the smaller of the pair is floored, and the other is raised just
            // enough for s λ ≥ μ_w: flooring both at √μ_w would give a row with a
            // large slack (a far bound, s̃ ~ 1e4 after scaling) a product s √μ_w far
            // above μ_w, and a few such rows make the mean complementarity (and the
            // first steps' centring) orders of magnitude too large.
            if s0 >= l0 {
                let sl = s0.max(floor);
                self.s[i] = sl;
                self.lam[i] = l0.max(mu_w / sl);
            } else {
                let l = l0.max(floor);
                self.lam[i] = l;
                self.s[i] = s0.max(mu_w / l);
            }
        }
        self.az = az;
        self.az_ok = true;
    }

    /// ‖P z + q + Aᵀ(y, λ)‖∞ relative to 1 + the largest of ‖q‖∞, ‖P z‖∞, ‖Aᵀ(y, λ)‖∞
    /// (the dual test's measure) at the current point.
    fn dual_residual_rel(&mut self) -> f64 {
        let me = self.me;
        let mut tm = std::mem::take(&mut self.tm);
        tm[..me].copy_from_slice(&self.y);
        tm[me..].copy_from_slice(&self.lam);
        let mut aty = std::mem::take(&mut self.aty);
        self.at_mul(&tm, &mut aty);
        let mut pz = std::mem::take(&mut self.pz);
        self.p_mul(&self.z, &mut pz);
        let mut rd: f64 = 0.0;
        for ((p, q), a) in pz.iter().zip(&self.q).zip(&aty) {
            rd = rd.max((p + q + a).abs());
        }
        let sc = dual_scale(self.q_inf, &pz, inf_norm(&aty));
        self.tm = tm;
        self.aty = aty;
        self.pz = pz;
        rd / sc
    }

    fn initial_point(&mut self) {
        let me = self.me;
        self.w.fill(1.0);
        self.assemble_factor();
        // (P + A_IᵀA_I) z + A_Eᵀ y = −q + A_Iᵀ b_I,  A_E z = b_E
        let mut tm = std::mem::take(&mut self.tm);
        tm[..me].fill(0.0);
        tm[me..].copy_from_slice(&self.b[me..]);
        let mut tz = std::mem::take(&mut self.tz);
        self.at_mul(&tm, &mut tz);
        for v in 0..self.n {
            self.rhs_z[v] = -self.q[v] + tz[v];
        }
        self.rhs_y.copy_from_slice(&self.b[..me]);
        self.tm = tm;
        self.tz = tz;
        self.kkt_solve(true);
        self.z.copy_from_slice(&self.dz);
        self.y.copy_from_slice(&self.dy);
        let mut az = std::mem::take(&mut self.az);
        self.a_mul(&self.z, &mut az);
        for i in 0..self.mi {
            let sl = self.b[me + i] - az[me + i];
            self.s[i] = sl;
            self.lam[i] = -sl;
        }
        self.az = az;
        self.az_ok = true;
        if self.mi == 0 {
            return;
        }
        let smin = self.s.iter().copied().fold(f64::INFINITY, f64::min);
        let lmin = self.lam.iter().copied().fold(f64::INFINITY, f64::min);
        let ds = (-1.5 * smin).max(0.0);
        let dl = (-1.5 * lmin).max(0.0);
        for v in &mut self.s {
            *v += ds;
        }
        for v in &mut self.lam {
            *v += dl;
        }
        let sl: f64 = self.s.iter().zip(&self.lam).map(|(a, b)| a * b).sum();
        let ssum: f64 = self.s.iter().sum();
        let lsum: f64 = self.lam.iter().sum();
        let ds2 = if lsum > 0.0 { 0.5 * sl / lsum } else { 0.0 };
        let dl2 = if ssum > 0.0 { 0.5 * sl / ssum } else { 0.0 };
        for v in &mut self.s {
            *v = (*v + ds2).max(1e-8);
        }
        for v in &mut self.lam {
            *v = (*v + dl2).max(1e-8);
        }
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct Residuals {
    /// Largest row-wise relative primal residual.
    pres: f64,
    dres: f64,
    dscale: f64,
    pobj: f64,
    /// The corrected dual objective d̃ = −½zᵀPz − bᵀ(y, λ) + r_dᵀz of the module
    /// docs (the gap test's and the value bound's).
    dobj: f64,
    by: f64,
    aty_norm: f64,
}

/// `v`, or 0 if it is not finite (an unusable cost constant only loses its scaling role).
/// Whether a column norm `now` is still equilibrated by the scaling that gave
/// `r` right after the last full equilibration: within a factor
/// [`RESCALE_DRIFT`] of it (zero stays zero).
fn norm_holds(now: f64, r: f64) -> bool {
    if r == 0.0 {
        now == 0.0
    } else {
        now.is_finite() && now <= RESCALE_DRIFT * r && now * RESCALE_DRIFT >= r
    }
}

/// For each of `len` indices, its position in `map` (`u32::MAX`: absent).
fn positions(map: &[u32], len: usize) -> Vec<u32> {
    let mut v = vec![u32::MAX; len];
    for (i, &t) in map.iter().enumerate() {
        v[t as usize] = i as u32;
    }
    v
}

/// One iterate update x ← (x or `from`) + α d, floored at 1e-300 when
/// `positive` (s and λ).
fn advance(x: &mut [f64], from: Option<&[f64]>, d: &[f64], alpha: f64, positive: bool) {
    match from {
        Some(b) => {
            for ((x, b), d) in x.iter_mut().zip(b).zip(d) {
                let v = b + alpha * d;
                *x = if positive { v.max(1e-300) } else { v };
            }
        }
        None => {
            for (x, d) in x.iter_mut().zip(d) {
                let v = *x + alpha * d;
                *x = if positive { v.max(1e-300) } else { v };
            }
        }
    }
}

fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() { v } else { 0.0 }
}

/// 1 + max(‖q‖∞, ‖P z‖∞, ‖Aᵀ(y, λ)‖∞): what the dual residual is measured against
/// (from ‖q‖∞ and ‖Aᵀ(y, λ)‖∞, which the caller has at hand).
fn dual_scale(q_inf: f64, pz: &[f64], aty_inf: f64) -> f64 {
    1.0 + q_inf.max(inf_norm(pz)).max(aty_inf)
}

/// For an upper-triangular CSC pattern: the end of each column's off-diagonal
/// entries, when every column holds its diagonal (if at all) as its last entry
/// and nowhere else; `None` otherwise.
fn diag_last(colptr: &[usize], rowval: &[usize]) -> Option<Vec<usize>> {
    let mut ends = Vec::with_capacity(colptr.len().saturating_sub(1));
    for (j, w) in colptr.windows(2).enumerate() {
        let rows = rowval.get(w[0]..w[1])?;
        let end = match rows.last() {
            Some(&r) if r == j => w[1] - 1,
            _ => w[1],
        };
        if rows[..end - w[0]].contains(&j) {
            return None;
        }
        ends.push(end);
    }
    Some(ends)
}

/// ‖v‖∞ (NaN entries ignored, as `f64::max` does), in eight independent lanes: the
/// single-accumulator fold is a serial dependency chain the compiler may not reorder.
fn inf_norm(v: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let ch = v.chunks_exact(8);
    let rem = ch.remainder();
    for c in ch {
        for l in 0..8 {
            acc[l] = acc[l].max(c[l].abs());
        }
    }
    let m = acc.iter().fold(0.0f64, |a, &x| a.max(x));
    rem.iter().fold(m, |a, x| a.max(x.abs()))
}

/// Whether every entry of `v` is finite, without a branch per entry: x · 0 is ±0
/// for finite x and NaN otherwise, and a NaN survives the sums.
fn all_finite(v: &[f64]) -> bool {
    let mut acc = [0.0f64; 4];
    let ch = v.chunks_exact(4);
    let rem = ch.remainder();
    for c in ch {
        for l in 0..4 {
            acc[l] += c[l] * 0.0;
        }
    }
    let r: f64 = rem.iter().map(|x| x * 0.0).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + r == 0.0
}

impl QpSolver for StructuredQp {
    fn name(&self) -> &'static str {
        "structured"
    }

    fn update(&mut self, data: &QpData) -> Result<(), QpError> {
        if data.q.len() != self.q.len()
            || data.b.len() != self.b.len()
            || data.a.nzval.len() != self.a_nzval.len()
        {
            return Err(QpError("structured: data size changed".into()));
        }
        self.c_orig = finite_or_zero(data.obj_offset);
        self.b_orig.copy_from_slice(&data.b);
        self.moved_dual = 0.0;
        if self.update_in_place(data) {
            self.in_place_updates += 1;
        } else {
            self.q_orig.copy_from_slice(&data.q);
            self.a_orig.copy_from_slice(&data.a.nzval);
            self.rescale();
        }
        Ok(())
    }

    fn solve(&mut self, deadline: Option<Instant>) -> QpOutcome {
        let tol = self.opt.tol;
        self.ir_steps = 0;
        self.reset_solve_state();
        let warm = self.opt.warm_start && self.warm_next && self.has_point;
        let mut as_ok = false;
        let mut polished = false;
        let mut iters = 0u32;
        let confirming = std::mem::take(&mut self.floor_at_start);
        if warm
            && confirming
            && let Some(f) = self.value_floor
            && self.last_point_bounds_value(self.csc * (f - self.c_orig))
        {
            self.value_floor = None;
            self.warm_next = false;
            self.warm_bounds += 1;
            tracing::trace!("structured QP: the last point bounds the value");
            return QpOutcome {
                status: QpStatus::NoDescent,
                iterations: 0,
            };
        }
        if warm && self.opt.active_set && self.mi > 0 {
            let (ok, facts) = self.active_set_solve(deadline);
            as_ok = ok;
            iters = facts;
            if ok {
                self.as_solved += 1;
            } else {
                self.as_wasted += u64::from(facts);
                // the interior-point method starts as if the attempt had not run
                self.reset_solve_state();
                self.warm_point(true);
            }
        } else if warm {
            self.az_of_last_point = false;
            self.warm_point(false);
        } else {
            self.initial_point();
        }
        self.warm_next = false;
        // the value floor in the scaled objective (without its constant)
        let floor = self
            .value_floor
            .take()
            .map(|f| self.csc * (f - self.c_orig))
            .filter(|f| f.is_finite());
        let mut best = f64::INFINITY;
        let mut since_best = 0u32;
        let mut short = 0u32;
        let mut recentred = false;
        // whether the current iterate is the best so far and not yet in best_*
        let mut cur_best = false;
        let status;
        let mi = self.mi;
        if as_ok {
            status = QpStatus::Solved;
        } else {
            loop {
                let r = self.residuals();
                if !(r.pres.is_finite() && r.dres.is_finite() && r.pobj.is_finite()) {
                    status = if best <= REDUCED_TOL {
                        QpStatus::AlmostSolved
                    } else {
                        QpStatus::Failed
                    };
                    break;
                }
                let (gap, gap_rel) = self.gaps(&r);

                tracing::trace!(
                    iters,
                    pres = r.pres,
                    dres = r.dres / r.dscale,
                    gap,
                    gap_rel,
                    pobj = r.pobj,
                    n_dyn = self.ldl.n_dyn,
                    "structured IPM"
                );
                let merit = r.pres.max(r.dres / r.dscale).max(gap_rel.min(gap));
                // A new best is not copied: the step below writes the next iterate into
                // the best buffers' storage after swapping them (see `cur_best`).
                cur_best = merit < best;
                if cur_best {
                    best = merit;
                    since_best = 0;
                } else {
                    since_best += 1;
                }
                // Refinement pays only once W = λ⊘s spans many decades.
                self.refine = merit < REFINE_BELOW;
                if r.pres <= tol && r.dres <= tol * r.dscale && (gap <= tol || gap_rel <= tol) {
                    status = QpStatus::Solved;
                    break;
                }
                if let Some(f) = floor
                    && r.pres <= BOUND_PRES
                    && r.dres <= BOUND_DRES * r.dscale
                    && r.dobj >= f
                {
                    status = QpStatus::NoDescent;
                    break;
                }
                // primal infeasibility certificate
                if r.by < 0.0 && r.aty_norm <= 1e-7 * (-r.by) {
                    status = QpStatus::Infeasible;
                    break;
                }
                // Stalled at the accuracy floor: the best iterate is as good as it gets
                // after three iterations without a new best, or after one once the best
                // is within STALL_NEAR of the tolerance.
                let patience = if best <= STALL_NEAR * tol { 1 } else { 3 };
                if since_best >= patience && best <= REDUCED_TOL {
                    // before settling for the reduced accuracy, polish the best
                    // iterate: the active set it points to, solved exactly (a failed
                    // polish leaves best_* as they are, for the exit below)
                    if self.opt.active_set && mi > 0 {
                        self.z.copy_from_slice(&self.best_z);
                        self.y.copy_from_slice(&self.best_y);
                        self.lam.copy_from_slice(&self.best_l);
                        self.s.copy_from_slice(&self.best_s);
                        let (ok, facts) = self.active_set_polish(deadline);
                        iters += facts;
                        self.polish_facts += u64::from(facts);
                        if ok {
                            self.polish_solved += 1;
                            polished = true;
                            status = QpStatus::Solved;
                            break;
                        }
                    }
                    status = QpStatus::AlmostSolved;
                    break;
                }
                if iters >= self.opt.max_iter {
                    status = QpStatus::MaxIterations;
                    break;
                }
                if let Some(dl) = deadline
                    && Instant::now() >= dl
                {
                    status = QpStatus::Deadline;
                    break;
                }
                iters += 1;
                for ((w, si), (l, s)) in self
                    .w
                    .iter_mut()
                    .zip(self.sinv.iter_mut())
                    .zip(self.lam.iter().zip(&self.s))
                {
                    *si = 1.0 / s;
                    *w = l * *si;
                }
                self.assemble_factor();
                // predictor
                for ((rc, s), l) in self.rc.iter_mut().zip(&self.s).zip(&self.lam) {
                    *rc = s * l;
                }
                self.build_rhs();
                self.kkt_solve(false);
                // dual infeasibility: a recession direction
                if self.check_dual_infeasible() {
                    status = QpStatus::Infeasible;
                    break;
                }
                self.recover();
                let a_aff = Self::max_step(&self.s, &self.ds, &self.lam, &self.dl);
                let mu = self.mean_complementarity();
                let mut mu_aff = 0.0;
                for (((s, ds), l), dl) in self.s.iter().zip(&self.ds).zip(&self.lam).zip(&self.dl) {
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
                self.dsa.copy_from_slice(&self.ds);
                self.dla.copy_from_slice(&self.dl);
                // corrector
                let smu = sigma * mu;
                for ((rc, (s, l)), (da, la)) in self
                    .rc
                    .iter_mut()
                    .zip(self.s.iter().zip(&self.lam))
                    .zip(self.dsa.iter().zip(&self.dla))
                {
                    *rc = s * l + da * la - smu;
                }
                self.build_rhs();
                self.kkt_solve(self.refine);
                self.recover();
                // the primal and the dual fractions to the boundary, each scanned once
                let amax_p = Self::step_to_boundary(&self.s, &self.ds);
                let amax_d = Self::step_to_boundary(&self.lam, &self.dl);
                let amax = amax_p.min(amax_d);
                // Fraction to the boundary: 0.99, and 0.9999 in the late iterations, so
                // that the last steps remove the primal residual (it shrinks by 1 − α)
                // to far below the tolerance at no extra iteration, and in every
                // iteration of a warm start, whose first steps remove the new data's
                // residual (replayed UAV flight 2.56 → 2.41 IPM iterations per step,
                // ball-on-plate t1 8.05 → 7.82; cold starts keep 0.99, the robust choice
                // far from the solution: 0.9999 there changes the N = 150 take-off and
                // a cold-started flight by < 1 %).
                let tau = if self.refine || warm { TAU_LATE } else { TAU };
                let alpha = (tau * amax).min(1.0);
                // far from the solution, the primal and the dual variables each go
                // as far as their own boundary allows (module docs, "Separate step
                // lengths"); `alpha` (the shorter) still drives the crawl test
                let (alpha_p, alpha_d) = match self.opt.separate_steps_above {
                    Some(t) if merit > t => ((tau * amax_p).min(1.0), (tau * amax_d).min(1.0)),
                    _ => (alpha, alpha),
                };
                if cur_best {
                    // keep the current (best) iterate: it becomes best_*, and the next
                    // iterate is written over the old best (the same arithmetic as the
                    // in-place step, without copying four vectors per iteration)
                    std::mem::swap(&mut self.z, &mut self.best_z);
                    std::mem::swap(&mut self.y, &mut self.best_y);
                    std::mem::swap(&mut self.s, &mut self.best_s);
                    std::mem::swap(&mut self.lam, &mut self.best_l);
                    cur_best = false;
                    advance(&mut self.z, Some(&self.best_z), &self.dz, alpha_p, false);
                    advance(&mut self.y, Some(&self.best_y), &self.dy, alpha_d, false);
                    advance(&mut self.s, Some(&self.best_s), &self.ds, alpha_p, true);
                    advance(&mut self.lam, Some(&self.best_l), &self.dl, alpha_d, true);
                } else {
                    advance(&mut self.z, None, &self.dz, alpha_p, false);
                    advance(&mut self.y, None, &self.dy, alpha_d, false);
                    advance(&mut self.s, None, &self.ds, alpha_p, true);
                    advance(&mut self.lam, None, &self.dl, alpha_d, true);
                }
                // A z of the new iterate: A_I dz is in `tm` from `recover`; add A_E dz
                // (the next residuals then need no product with A; the drift is a
                // rounding error per step, far below the tolerances)
                {
                    let mut tm = std::mem::take(&mut self.tm);
                    self.rows_mul(0, &self.dz, &mut tm[..self.me]);
                    for (a, t) in self.az.iter_mut().zip(&tm) {
                        *a += alpha_p * t;
                    }
                    self.tm = tm;
                }
                // Crawling (CRAWL_STEPS steps in a row shorter than CRAWL_ALPHA, seen when
                // an L1 bound row and its slack's sign row are both nearly active): re-centre
                // the iterate once per solve, every s_i, λ_i ≥ √μ. Measured on the N = 150
                // take-off (200 replayed steps): 21.0 → 16.4 IPM iterations per step; the
                // N = 50 flight and the ball-on-plate are unchanged (3.50 → 3.51, 8.07 → 8.13).
                if alpha < CRAWL_ALPHA {
                    short += 1;
                } else {
                    short = 0;
                }
                if short >= CRAWL_STEPS && !recentred && mi > 0 {
                    let fl = self.mean_complementarity().sqrt();
                    for i in 0..mi {
                        self.s[i] = self.s[i].max(fl);
                        self.lam[i] = self.lam[i].max(fl);
                    }
                    recentred = true;
                    short = 0;
                }
            }
        }
        if cur_best {
            // stopped at a new best before stepping from it
            self.best_z.copy_from_slice(&self.z);
            self.best_y.copy_from_slice(&self.y);
            self.best_l.copy_from_slice(&self.lam);
            self.best_s.copy_from_slice(&self.s);
        }
        if matches!(status, QpStatus::Solved | QpStatus::NoDescent) {
            self.best_z.copy_from_slice(&self.z);
        } else if best.is_finite() {
            // Unconverged: the last iterate may be the one a breakdown produced (a
            // replayed UAV step: merit 1e-7, then one step to 1e-3); warm-starting
            // the next QP from it cost 23 iterations instead of 3.
            self.z.copy_from_slice(&self.best_z);
            self.y.copy_from_slice(&self.best_y);
            self.lam.copy_from_slice(&self.best_l);
            self.s.copy_from_slice(&self.best_s);
        }
        self.guess_certified = as_ok || polished;
        self.has_point = status.has_iterate() && self.z.iter().all(|v| v.is_finite());
        for j in 0..self.n {
            self.sol[j] = self.dsc[j] * self.best_z[j];
            self.wz[j] = self.dsc[j] * self.z[j];
        }
        let ic = 1.0 / self.csc;
        for r in 0..self.me {
            self.wy[r] = self.esc[r] * self.y[r] * ic;
        }
        for i in 0..self.mi {
            let e = self.esc[self.me + i];
            self.wl[i] = e * self.lam[i] * ic;
            self.ws[i] = self.s[i] / e;
        }
        tracing::trace!(
            ?status,
            iters,
            refinements = self.ir_steps,
            riccati_fallbacks = self.ldl.ric_fallbacks,
            "structured QP"
        );
        QpOutcome {
            status,
            iterations: iters,
        }
    }

    fn solution(&self) -> &[f64] {
        &self.sol
    }

    fn warm_start_next(&mut self, enable: bool) {
        self.warm_next = enable;
    }

    fn counters(&self) -> crate::qp::SolverCounters {
        crate::qp::SolverCounters {
            active_set_solved: self.as_solved,
            active_set_wasted: self.as_wasted,
            factorisations_reused: self.as_reused,
            stalls_polished: self.polish_solved,
            in_place_updates: self.in_place_updates,
            riccati_fallbacks: self.ldl.ric_fallbacks,
            bounded_at_start: self.warm_bounds,
        }
    }

    fn stop_at_value_bound(&mut self, floor: f64, confirming: bool) {
        self.value_floor = Some(floor);
        self.floor_at_start = confirming;
    }
}

impl StructuredQp {
    /// The duality gap at residuals `r`, absolute and relative to the whole cost,
    /// constant included (scaled like the objective).
    fn gaps(&self, r: &Residuals) -> (f64, f64) {
        let gap = (r.pobj - r.dobj).abs();
        let c = self.csc * self.c_orig;
        (
            gap,
            gap / 1f64.max((r.pobj + c).abs().min((r.dobj + c).abs())),
        )
    }

    /// The active-set start (module docs): solves the QP with the rows of the
    /// last solution's active set as equalities and the others dropped, updates
    /// the guess from the signs of the result, and returns whether the iterate
    /// passed the interior-point method's own convergence test, with the
    /// factorisations spent. On `false` the iterate is meaningless (the caller
    /// re-runs the warm start).
    fn active_set_solve(&mut self, deadline: Option<Instant>) -> (bool, u32) {
        self.guess_from_last_point();
        self.active_set_run(deadline)
    }

    /// Loads the last solve's end point and guesses its active set,
    /// 𝒜 = {λ_i > s̃_i}, with λ = 0 off it; after a certified active-set
    /// solve, 𝒜 also keeps that solve's guess whole (weakly active rows).
    fn guess_from_last_point(&mut self) {
        let me = self.me;
        self.load_last_point();
        let kept = self.guess_certified;
        for i in 0..self.mi {
            // s̃ = E s of the last point (`ws` holds s̃ / E); a certified guess's
            // rows stay, weakly active ones (λ = s = 0) included
            let act = (kept && self.as_fact_act[i]) || self.lam[i] > self.ws[i] * self.esc[me + i];
            self.act[i] = act;
            if !act {
                self.lam[i] = 0.0;
            }
        }
    }

    /// A z of the current z into `az`, which the residuals then use as it is.
    fn fresh_az(&mut self) {
        let mut az = std::mem::take(&mut self.az);
        self.a_mul(&self.z, &mut az);
        self.az = az;
        self.az_ok = true;
    }

    /// The polish of a stalled solve (module docs, "Termination"): from the
    /// interior-point iterate in (z, y, λ, s), the active set it points to
    /// ({λ_i > s_i}) goes through the active-set start's loop. Returns the same
    /// as [`StructuredQp::active_set_solve`]; on `false` the iterate is
    /// meaningless (the caller returns the best interior-point iterate, which
    /// `best_*` still hold).
    fn active_set_polish(&mut self, deadline: Option<Instant>) -> (bool, u32) {
        for i in 0..self.mi {
            let act = self.lam[i] > self.s[i];
            self.act[i] = act;
            if !act {
                self.lam[i] = 0.0;
            }
        }
        self.active_set_run(deadline)
    }

    /// The guess-and-correct loop of the active-set start and the polish, from
    /// the guess in `act` (with λ = 0 off it) at the point (z, y, λ).
    fn active_set_run(&mut self, deadline: Option<Instant>) -> (bool, u32) {
        let (me, mi, tol) = (self.me, self.mi, self.opt.tol);
        if std::mem::take(&mut self.az_of_last_point) {
            // the value-bound test's A z, at the same z (see `last_point_bounds_value`)
            self.az_ok = true;
        } else {
            self.fresh_az();
        }
        self.rc.fill(0.0);
        self.sinv.fill(0.0);
        let mut facts = 0u32;
        // the next guess starts at the point of the last residual evaluation, whose
        // products P z and Aᵀ(y, λ) `flip_signs` kept current
        let mut same_point = false;
        let mut products_ok = false;
        // the rows the last change of guess dropped (none before the first)
        let mut prev_left: Option<usize> = None;
        'guess: while facts < AS_FACT_MAX {
            if let Some(dl) = deadline
                && Instant::now() >= dl
            {
                return (false, facts);
            }
            for (w, &a) in self.w.iter_mut().zip(&self.act) {
                *w = if a { AS_W } else { AS_W_OFF };
            }
            let mut carry = false;
            if facts == 0
                && self.opt.reuse_factorisation
                && self.as_fact_valid
                && self.fact_stale.is_none()
                && self.act == self.as_fact_act
            {
                // the last solve ended on this guess's factorisation and the data
                // moved only outside the guess: the multiplier iteration below
                // corrects for that (its residuals use the new data)
                self.as_reused += 1;
                carry = self.res_carry;
            } else {
                facts += 1;
                // After a change of guess on the Riccati factorisation of the last
                // guess, only the blocks up to the last one a changed row touches
                // are factorised anew.
                let redo = if self.as_fact_valid && self.partial_possible() {
                    let mut redo = self.fact_stale.unwrap_or(0);
                    for ((&a, &f), &rr) in
                        self.act.iter().zip(&self.as_fact_act).zip(&self.row_redo)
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
                self.as_fact_act.copy_from_slice(&self.act);
                self.as_fact_valid = true;
            }
            // The multiplier iteration on the equality-constrained QP: each step is
            // the Newton step of the IPM with r_c = 0, s = 0 on the active rows and
            // λ = 0 on the others, so its fixed point is the exact solution; with
            // the weights above it contracts by ~1e-8 per step.
            let mut settled = None;
            let mut last_pres = f64::INFINITY;
            for solves in 0..AS_SOLVES {
                self.pin_active_set();
                // the carried residuals leave P z and Aᵀ(y, λ) unevaluated
                products_ok = !carry;
                let r = if std::mem::take(&mut carry) {
                    self.residuals_carried()
                } else if std::mem::take(&mut same_point) {
                    self.residuals_from_products()
                } else {
                    self.residuals()
                };
                if !(r.pres.is_finite() && r.dres.is_finite()) {
                    return (false, facts);
                }
                if r.pres <= 0.1 * tol && r.dres <= AS_SETTLE_DRES * tol * r.dscale {
                    settled = Some(r);
                    break;
                }
                if r.pres > AS_STALL * last_pres && r.pres > EARLY_FLIP_TOL * tol {
                    // stalled: the guess is inconsistent (see AS_STALL)
                    return (false, facts);
                }
                last_pres = r.pres;
                if self.opt.early_flips
                    && solves > 0
                    && r.pres <= EARLY_FLIP_TOL * tol
                    && r.dres <= EARLY_FLIP_TOL * tol * r.dscale
                    && self.flip_signs(r.dscale, &mut prev_left)
                {
                    // A point within 10× the IPM's own tolerance already shows rows
                    // whose sign is wrong: the guess changes, so the step that would
                    // settle a point about to be left is skipped.
                    same_point = products_ok;
                    continue 'guess;
                }
                // r_c = 0 (and 1 ⊘ s unused): rhs_z = −r_d − A_Iᵀ W r_i
                self.build_rhs_active_set();
                self.kkt_solve(false);
                let mut tm = std::mem::take(&mut self.tm);
                self.rows_mul(0, &self.dz, &mut tm);
                for i in 0..mi {
                    if self.act[i] {
                        self.lam[i] += self.w[i] * (tm[me + i] + self.rp[me + i]);
                    }
                }
                for (z, d) in self.z.iter_mut().zip(&self.dz) {
                    *z += d;
                }
                for (y, d) in self.y.iter_mut().zip(&self.dy) {
                    *y += d;
                }
                for (a, t) in self.az.iter_mut().zip(&tm) {
                    *a += t;
                }
                self.tm = tm;
            }
            let Some(last) = settled else {
                // the guess is inconsistent (more active rows than the QP can meet
                // at once, or a degenerate set): the interior-point method takes over
                return (false, facts);
            };
            if self.flip_signs(last.dscale, &mut prev_left) {
                same_point = products_ok;
                continue;
            }
            // a point of the IPM: s ≥ 0, λ ≥ 0, certified by its own test (the
            // residuals of the multiplier iteration's last point, unless this moved it)
            // A clamped λ_i leaves Aᵀ(y, λ) as in `flip_signs` (z and P z do not
            // move, nor A z), so the products of the last evaluation stay current
            // unless that evaluation carried them over unevaluated.
            let mut clamped = false;
            for i in 0..mi {
                if self.act[i] {
                    let l = self.lam[i];
                    if l < 0.0 {
                        self.lam[i] = 0.0;
                        clamped = true;
                        if products_ok {
                            let mut aty = std::mem::take(&mut self.aty);
                            self.add_row(me + i, -l, &mut aty);
                            self.aty = aty;
                        }
                    }
                } else if self.s[i] < 0.0 {
                    self.s[i] = 0.0;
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
                self.res_last = r;
                self.res_carry = true;
            }
            return (ok, facts);
        }
        (false, facts)
    }

    /// The active-set start's sign update: an active row with λ < −tol·`dscale`
    /// leaves (λ = 0), an inactive row that A z violates by more than the tolerance
    /// (row-relative) joins. Returns whether the guess changed. A leaving row's
    /// multiplier is taken out of Aᵀ(y, λ) in `aty`, so that the products of the
    /// last residual evaluation stay those of the point (the joining rows have
    /// λ = 0 already) and the next guess's first evaluation needs neither P z nor
    /// Aᵀ(y, λ) anew.
    ///
    /// `prev_left` holds the number of rows the run's last change dropped (`None`
    /// before its first change) and is set to this change's. After the first
    /// change, with [`StructuredOptions::leave_cap`] `Some(c)`, at most
    /// max(c, that number) rows leave: those with the most negative multipliers
    /// (ties at the cut leave together).
    fn flip_signs(&mut self, dscale: f64, prev_left: &mut Option<usize>) -> bool {
        let (me, tol) = (self.me, self.opt.tol);
        let lam_thr = tol * dscale;
        // the multiplier at or below which a row may leave
        let mut cut = -lam_thr;
        if let (Some(c), Some(p)) = (self.opt.leave_cap, *prev_left) {
            let cap = c.max(p).max(1);
            let mut buf = std::mem::take(&mut self.leave_buf);
            buf.clear();
            buf.extend(
                self.act
                    .iter()
                    .zip(&self.lam)
                    .filter(|&(&a, &l)| a && l < -lam_thr)
                    .map(|(_, &l)| l),
            );
            if buf.len() > cap {
                let (_, &mut kth, _) = buf.select_nth_unstable_by(cap - 1, f64::total_cmp);
                cut = kth;
            }
            self.leave_buf = buf;
        }
        let mut changed = false;
        let mut left = 0usize;
        let mut aty = std::mem::take(&mut self.aty);
        for i in 0..self.mi {
            let r = me + i;
            if self.act[i] {
                let l = self.lam[i];
                if l < -lam_thr && l <= cut {
                    self.act[i] = false;
                    self.lam[i] = 0.0;
                    changed = true;
                    left += 1;
                    self.add_row(r, -l, &mut aty);
                }
            } else if self.az[r] - self.b[r] > tol * (1.0 + self.b[r].abs()) {
                self.act[i] = true;
                changed = true;
            }
        }
        self.aty = aty;
        *prev_left = Some(left);
        changed
    }

    /// s = 0 on the rows guessed active, s = b − A z and λ = 0 on the others (so
    /// that the residual of an inactive row is zero and that of an active one is
    /// A z − b).
    fn pin_active_set(&mut self) {
        let me = self.me;
        for i in 0..self.mi {
            if self.act[i] {
                self.s[i] = 0.0;
            } else {
                self.s[i] = self.b[me + i] - self.az[me + i];
                self.lam[i] = 0.0;
            }
        }
    }

    /// Mean of s∘λ (0 without inequality rows).
    fn mean_complementarity(&self) -> f64 {
        if self.mi == 0 {
            return 0.0;
        }
        self.s
            .iter()
            .zip(&self.lam)
            .map(|(a, b)| a * b)
            .sum::<f64>()
            / self.mi as f64
    }

    /// Whether the predictor direction dz certifies dual infeasibility
    /// (P dz ≈ 0, A_E dz ≈ 0, A_I dz ≤ 0, qᵀdz < 0).
    fn check_dual_infeasible(&mut self) -> bool {
        let qdz: f64 = self.q.iter().zip(&self.dz).map(|(a, b)| a * b).sum();
        if qdz >= 0.0 {
            return false;
        }
        let nrm = inf_norm(&self.dz);
        if nrm == 0.0 || -qdz < 1e-6 * nrm * (1.0 + self.q_inf) {
            return false;
        }
        let eps = 1e-9 * (-qdz);
        let mut pz = std::mem::take(&mut self.pz);
        self.p_mul(&self.dz, &mut pz);
        let ok_p = inf_norm(&pz) <= eps;
        self.pz = pz;
        if !ok_p {
            return false;
        }
        let mut tm = std::mem::take(&mut self.tm);
        self.a_mul(&self.dz, &mut tm);
        let me = self.me;
        let ok = tm[..me].iter().all(|v| v.abs() <= eps) && tm[me..].iter().all(|v| *v <= eps);
        self.tm = tm;
        ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Controller;
    use crate::qp::{ClarabelOptions, ClarabelQp};
    use common::msg::Obstacle;
    use common::scenario::Scenario;
    use std::time::Duration;

    fn scenario(name: &str) -> Scenario {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios")
            .join(name);
        Scenario::load(p).expect("scenario")
    }

    /// Obstacles: `n` spheres of radius 2 about 3 m ahead of the UAV.
    fn spheres_ahead(n: usize, x: &[f64], t: &[f64]) -> Vec<Obstacle> {
        crate::penalty::spheres_ahead(n, x, t)
    }

    /// QPs of a closed loop (Clarabel controller, linear prediction model as plant).
    pub(crate) fn record_qps(
        s: &Scenario,
        steps: usize,
        n_obs: usize,
        every: usize,
    ) -> Vec<QpData> {
        let mut ctl = Controller::from_scenario(s).expect("design");
        let d = ctl.design().clone();
        let target = s.controller.target.clone();
        let mut x = s.plant.x0.clone();
        let mut out = Vec::new();
        for k in 0..steps {
            let obs = if n_obs == 0 {
                vec![]
            } else {
                spheres_ahead(n_obs, &x, &target)
            };
            let u = ctl
                .step(&x, &obs, &target, Duration::from_secs(5))
                .u
                .clone();
            if k % every == 0 {
                out.push(ctl.problem().qp.clone());
            }
            x = d.predict(&x, &u);
        }
        out
    }

    /// Clarabel at 1e-9 (the reference) and the structured backend with its
    /// defaults, both built for `qp`'s pattern.
    fn reference_pair(qp: &QpData) -> (ClarabelQp, StructuredQp) {
        let cl = ClarabelQp::new(
            qp,
            ClarabelOptions {
                tol: 1e-9,
                max_iter: 200,
            },
        )
        .unwrap();
        (
            cl,
            StructuredQp::new(qp, StructuredOptions::default()).unwrap(),
        )
    }

    /// Clarabel at 1e-10 on `qp`, if it converges.
    fn try_clarabel_optimum(qp: &QpData) -> Option<ClarabelQp> {
        let mut cl = ClarabelQp::new(
            qp,
            ClarabelOptions {
                tol: 1e-10,
                max_iter: 200,
            },
        )
        .unwrap();
        cl.solve(None).status.converged().then_some(cl)
    }

    /// Clarabel at 1e-10, solved (asserted converged) on `qp`.
    fn clarabel_optimum(qp: &QpData) -> ClarabelQp {
        try_clarabel_optimum(qp).expect("Clarabel converges")
    }

    /// The full update of `st` to `qp` (Ruiz equilibration from scratch), for
    /// comparison with the in-place one on the same state.
    fn full_update(st: &mut StructuredQp, qp: &QpData) {
        st.c_orig = finite_or_zero(qp.obj_offset);
        st.b_orig.copy_from_slice(&qp.b);
        st.q_orig.copy_from_slice(&qp.q);
        st.a_orig.copy_from_slice(&qp.a.nzval);
        st.rescale();
    }

    fn check_against_clarabel(qps: &[QpData], label: &str) {
        let (mut cl, mut st) = reference_pair(&qps[0]);
        let mut worst: f64 = 0.0;
        for (i, qp) in qps.iter().enumerate() {
            cl.update(qp).unwrap();
            let rc = cl.solve(None);
            assert!(
                rc.status.converged(),
                "{label} {i}: clarabel {:?}",
                rc.status
            );
            st.update(qp).unwrap();
            let rs = st.solve(None);
            // AlmostSolved = stalled at the accuracy floor just above tol; the
            // objective and violation checks below are the acceptance criterion.
            assert!(rs.status.converged(), "{label} {i}: {:?}", rs.status);
            let oc = qp.objective(cl.solution());
            let os = qp.objective(st.solution());
            let rel = (oc - os).abs() / oc.abs().max(1.0);
            let viol = qp.violation(st.solution());
            worst = worst.max(rel);
            assert!(
                rel <= 1e-6,
                "{label} {i}: objective {os} vs clarabel {oc} (rel {rel:e})"
            );
            assert!(viol <= 1e-6, "{label} {i}: violation {viol:e}");
        }
        eprintln!(
            "{label}: {} QPs, worst relative objective difference {worst:.1e}",
            qps.len()
        );
    }

    /// The active-set start on the consecutive QPs of a closed loop (every SQP
    /// iteration, warm-started as the controller does): every solve matches
    /// Clarabel, and the active-set start finishes at least a quarter of them
    /// on its own (measured: 25 of 30, 25 of 30, 26 of 40, 18 of 40).
    #[test]
    fn active_set_start_matches_clarabel_on_closed_loops() {
        for (name, steps, n_obs) in [
            ("uav_cluttered.toml", 30, 8),
            ("uav_cluttered.toml", 30, 0),
            ("ball_plate_t1.toml", 40, 0),
            ("ball_plate_t2.toml", 40, 0),
        ] {
            let s = scenario(name);
            let qps = record_qps(&s, steps, n_obs, 1);
            let (mut cl, mut st) = reference_pair(&qps[0]);
            // the same chain, refactorising at every active-set start and settling
            // every guess before its signs are looked at
            let mut fresh = StructuredQp::new(
                &qps[0],
                StructuredOptions {
                    reuse_factorisation: false,
                    early_flips: false,
                    ..StructuredOptions::default()
                },
            )
            .unwrap();
            let mut almost = 0;
            for (i, qp) in qps.iter().enumerate() {
                cl.update(qp).unwrap();
                assert!(cl.solve(None).status.converged());
                st.update(qp).unwrap();
                st.warm_start_next(i > 0);
                fresh.update(qp).unwrap();
                fresh.warm_start_next(i > 0);
                let before = st.as_solved + st.polish_solved;
                let reused = st.as_reused;
                let fresh_before = fresh.as_solved;
                let rs = st.solve(None);
                assert!(fresh.solve(None).status.converged());
                if st.as_reused > reused && st.as_solved > before && fresh.as_solved > fresh_before
                {
                    // reuse and early flips equal refactorisation and settling: both
                    // are the exact solution
                    let of = qp.objective(fresh.solution());
                    let os = qp.objective(st.solution());
                    assert!(
                        (of - os).abs() <= 1e-9 * of.abs().max(1.0),
                        "{name} {i}: reused {os} vs refactorised {of}"
                    );
                }
                assert!(rs.status.converged(), "{name} {i}: {:?}", rs.status);
                let (oc, os) = (qp.objective(cl.solution()), qp.objective(st.solution()));
                let rel = (oc - os).abs() / oc.abs().max(1.0);
                let viol = qp.violation(st.solution());
                // every QP to the issue's 1e-6, the interior-point stalls too: the
                // warm-started ball-on-plate t2 sequence has one or two, which the polish
                // finishes exactly (before it, one ended `AlmostSolved` 1.6e-5 above
                // Clarabel's objective)
                almost += u32::from(rs.status == QpStatus::AlmostSolved);
                assert!(rel <= 1e-6, "{name} {i}: objective {os} vs {oc} ({rel:e})");
                assert!(viol <= 1e-6, "{name} {i}: violation {viol:e}");
                if st.as_solved + st.polish_solved > before {
                    // an exact active-set solution: its multiplier iteration settles
                    // at a row-relative primal residual of 0.1·qp_tol (1e-9 ·
                    // (1 + |b| + |A z|) in the scaled rows), so in the QP's own units
                    // its violation is within qp_tol = 1e-8 (up to 1.6e-9 measured on
                    // the ball-on-plate t2 chain), a hundredth of the issue's bound
                    assert!(viol <= 1e-8, "{name} {i}: active-set violation {viol:e}");
                }
            }
            eprintln!(
                "{name} ({n_obs} obstacles): {} of {} QPs by the active-set start ({} from the last factorisation), {} factorisations handed on, {} stalls polished, {almost} AlmostSolved",
                st.as_solved,
                qps.len(),
                st.as_reused,
                st.as_wasted,
                st.polish_solved
            );
            assert_eq!(almost, 0, "{name}: {almost} QPs AlmostSolved");
            assert_eq!(fresh.as_reused, 0);
            let c = st.counters();
            assert_eq!(
                (
                    c.active_set_solved,
                    c.factorisations_reused,
                    c.stalls_polished
                ),
                (st.as_solved, st.as_reused, st.polish_solved)
            );
            if name.starts_with("uav") {
                // the UAV's active rows do not move between these QPs
                assert!(
                    st.as_reused * 2 >= qps.len() as u64,
                    "{name}: only {} of {} QPs from the last factorisation",
                    st.as_reused,
                    qps.len()
                );
            }
            // (the unreachable target of t2 keeps more of its QPs in the IPM)
            assert!(
                st.as_solved * 4 >= qps.len() as u64,
                "{name}: only {} of {} QPs by the active-set start",
                st.as_solved,
                qps.len()
            );
        }
    }

    /// A random feasible multistage QP from the generator seeded by `rng_seed`,
    /// with sizes from `seed` (horizon `n_min + seed % n_span`), and the generator.
    fn seeded_qp(
        rng_seed: u64,
        seed: u64,
        n_min: usize,
        n_span: usize,
    ) -> (rand_chacha::ChaCha8Rng, QpData) {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(rng_seed);
        let (n, nx, nu, nth) = (
            n_min + seed as usize % n_span,
            1 + seed as usize % 4,
            1 + seed as usize % 3,
            seed as usize % 3,
        );
        let qp = random_qp(&mut rng, n, nx, nu, nth, false);
        (rng, qp)
    }

    /// [`seeded_qp`] from the generator seeded by `base + seed` (horizon
    /// 2 + seed % 10), with a structured backend that has solved it cold.
    fn solved_random_qp(base: u64, seed: u64) -> (rand_chacha::ChaCha8Rng, QpData, StructuredQp) {
        let (rng, qp) = seeded_qp(base + seed, seed, 2, 10);
        let mut st = StructuredQp::new(&qp, StructuredOptions::default()).unwrap();
        assert_eq!(st.solve(None).status, QpStatus::Solved);
        (rng, qp, st)
    }

    /// Reuse of the active-set start's factorisation (module docs) on seeded
    /// random multistage QPs: after a warm solve, one inequality entry of A moves
    /// by 0.1 % (the in-place update). Moved inside the factorised guess, the
    /// factorisation must be dropped; moved outside it, kept. Either way the next
    /// warm solve must match Clarabel on the new QP, and some of them must have
    /// been finished from the reused factorisation.
    #[test]
    fn factorisation_reuse_follows_the_moved_rows() {
        use rand::Rng;
        let (mut reused_ok, mut dropped, mut carried) = (0u32, 0u32, 0u32);
        let mut stale_kept = 0u32;
        for seed in 0..60u64 {
            let (mut rng, mut qp, mut st) = solved_random_qp(5000, seed);
            st.warm_start_next(true);
            assert!(st.solve(None).status.converged());
            let ineq: Vec<usize> = (0..qp.a.nzval.len())
                .filter(|&t| qp.a.rowval[t] >= qp.n_eq)
                .collect();
            for _ in 0..6 {
                let t = ineq[rng.gen_range(0..ineq.len())];
                let row = qp.a.rowval[t] - qp.n_eq;
                qp.a.nzval[t] *= 1.001;
                let (valid, inside) = (st.as_fact_valid, st.as_fact_act[row]);
                let partial = st.ldl.ric_active && !st.ric_off;
                let in_place = st.in_place_updates;
                st.update(&qp).unwrap();
                if st.in_place_updates > in_place {
                    // inside the guess, the Riccati factorisation is kept for a
                    // partial refactorisation from the row's blocks on
                    assert_eq!(
                        st.as_fact_valid,
                        valid && (!inside || partial),
                        "seed {seed}"
                    );
                    let stale = valid && inside && partial;
                    assert_eq!(st.fact_stale.is_some(), stale, "seed {seed}");
                    stale_kept += u32::from(stale);
                } else {
                    assert!(!st.as_fact_valid, "seed {seed}: a full update keeps it");
                }
                dropped += u32::from(valid && !st.as_fact_valid);
                if st.as_fact_valid && st.res_carry {
                    carried += 1;
                    // the carried residuals of a reused start equal the evaluated ones
                    let mut c = st.clone();
                    c.guess_from_last_point();
                    c.fresh_az();
                    c.pin_active_set();
                    let (a, b) = (c.residuals_carried(), c.residuals());
                    let close =
                        |x: f64, y: f64| (x - y).abs() <= 1e-12 * (1.0 + x.abs().max(y.abs()));
                    assert!(
                        close(a.pres, b.pres) && close(a.dobj, b.dobj) && close(a.pobj, b.pobj),
                        "seed {seed}: carried {a:?} vs {b:?}"
                    );
                    assert!(
                        (a.dres - b.dres).abs() <= 1e-12 * (1.0 + b.dscale),
                        "seed {seed}: {a:?} vs {b:?}"
                    );
                }
                let (reused, solved) = (st.as_reused, st.as_solved);
                st.warm_start_next(true);
                let r = st.solve(None);
                assert!(r.status.converged(), "seed {seed}: {:?}", r.status);
                let cl = clarabel_optimum(&qp);
                let (oc, os) = (qp.objective(cl.solution()), qp.objective(st.solution()));
                assert!(
                    (oc - os).abs() <= 1e-6 * oc.abs().max(1.0),
                    "seed {seed}: {os} vs clarabel {oc}"
                );
                assert!(qp.violation(st.solution()) <= 1e-6, "seed {seed}");
                reused_ok += u32::from(st.as_reused > reused && st.as_solved > solved);
            }
        }
        eprintln!(
            "factorisation reuse: {reused_ok} solves finished from it, {dropped} dropped, {stale_kept} kept for a partial refactorisation, {carried} carried residuals checked"
        );
        assert!(carried >= 60, "{carried}");
        let c = QpSolver::counters(&solved_random_qp(5000, 0).2);
        assert_eq!((c.active_set_solved, c.factorisations_reused), (0, 0));
        assert!(
            reused_ok >= 60 && dropped + stale_kept >= 10 && stale_kept > 0,
            "{reused_ok} / {dropped} / {stale_kept}"
        );
    }

    /// The polish (module docs, "Termination") on its own. The closed-loop chains
    /// no longer stall often enough to exercise it (the ball-on-plate t2 chain had
    /// one or two stalls before the warm start after a failed active-set start
    /// changed, none after), so it is driven directly: interior-point iterates of
    /// recorded ball-on-plate t2 and UAV QPs, cold and stopped one to four
    /// iterations before convergence, go through `active_set_polish`. Every one it
    /// finishes must match Clarabel to the issue's 1e-6 and be feasible to qp_tol,
    /// and the polish must finish most of them.
    #[test]
    fn polish_finishes_late_interior_point_iterates() {
        let (mut tried, mut finished) = (0u32, 0u32);
        for (name, steps, n_obs, every) in [
            ("ball_plate_t2.toml", 40, 0, 4),
            ("uav_cluttered.toml", 12, 8, 4),
        ] {
            for qp in record_qps(&scenario(name), steps, n_obs, every) {
                let oc = qp.objective(clarabel_optimum(&qp).solution());
                let mut full = StructuredQp::new(&qp, StructuredOptions::default()).unwrap();
                let r = full.solve(None);
                assert_eq!(r.status, QpStatus::Solved, "{name}");
                for early in 1..=4u32 {
                    let Some(k) = r.iterations.checked_sub(early).filter(|k| *k > 0) else {
                        continue;
                    };
                    let mut st = StructuredQp::new(
                        &qp,
                        StructuredOptions {
                            max_iter: k,
                            ..StructuredOptions::default()
                        },
                    )
                    .unwrap();
                    if st.solve(None).status != QpStatus::MaxIterations {
                        continue;
                    }
                    tried += 1;
                    let (ok, _) = st.active_set_polish(None);
                    if !ok {
                        continue;
                    }
                    finished += 1;
                    let z: Vec<f64> = st.z.iter().zip(&st.dsc).map(|(z, d)| z * d).collect();
                    let os = qp.objective(&z);
                    let rel = (os - oc).abs() / oc.abs().max(1.0);
                    assert!(rel <= 1e-6, "{name}, {early} early: {os} vs {oc} ({rel:e})");
                    let viol = qp.violation(&z);
                    assert!(viol <= 1e-8, "{name}, {early} early: violation {viol:e}");
                }
            }
        }
        eprintln!("polish: {finished} of {tried} stopped iterates finished");
        assert!(
            tried >= 20 && 2 * finished >= tried,
            "{finished} of {tried}"
        );
    }

    /// The active-set start on seeded random multistage QPs whose linear cost is
    /// perturbed after a first solve (by 1e-6 … 1 of its size: the active set
    /// changes with the larger ones): the warm solve must match Clarabel on the new
    /// QP, and some of the QPs it finishes must have needed a corrected guess (more
    /// than one factorisation), which exercises the sign update.
    #[test]
    fn active_set_start_on_perturbed_random_qps() {
        use rand::Rng;
        let (mut solved, mut corrected, mut total) = (0u64, 0u64, 0u64);
        for seed in 0..150u64 {
            let (mut rng, mut qp, mut st) = solved_random_qp(1000, seed);
            for size in [1e-6, 1e-3, 0.1, 1.0] {
                for q in qp.q.iter_mut() {
                    *q += size * (1.0 + q.abs()) * rng.gen_range(-1.0..1.0);
                }
                let cl = clarabel_optimum(&qp);
                st.update(&qp).unwrap();
                st.warm_start_next(true);
                let before = st.as_solved;
                let r = st.solve(None);
                total += 1;
                assert_eq!(r.status, QpStatus::Solved, "seed {seed} size {size}");
                if st.as_solved > before {
                    solved += 1;
                    if r.iterations > 1 {
                        corrected += 1;
                    }
                }
                let (oc, os) = (qp.objective(cl.solution()), qp.objective(st.solution()));
                assert!(
                    (oc - os).abs() <= 1e-6 * oc.abs().max(1.0),
                    "seed {seed} size {size}: objective {os} vs {oc}"
                );
                assert!(
                    qp.violation(st.solution()) <= 1e-6,
                    "seed {seed} size {size}"
                );
            }
        }
        eprintln!(
            "perturbed random QPs: {solved} of {total} by the active-set start, {corrected} after a corrected guess"
        );
        assert!(solved * 2 >= total, "{solved} of {total}");
        assert!(corrected > 0);
    }

    /// A certified guess is kept whole by the next active-set start, weakly
    /// active rows included (module docs, "Active-set start"). On seeded random
    /// multistage QPs, an active row i of the optimum is made weakly active by
    /// q' = q + (1 + 1e-10) λ_i a_i (the optimum stays, with λ_i ≈ 0 and the row still
    /// tight); the warm solve of that QP is certified on the same guess. Solved
    /// warm again with the row strictly active (q), the QP takes one
    /// factorisation: the guess {λ > s} of the weakly active point would have
    /// dropped the row and needed more whenever λ_i came out 0 (with the rule
    /// turned off, 42 of the 60 rounds below take more: 5 finish in the
    /// active-set start after 3 to 7 factorisations, 37 go on to the
    /// interior-point method, 9 to 24 in all). Every solve matches Clarabel.
    #[test]
    fn certified_guess_keeps_weakly_active_rows() {
        let (mut rounds, mut one_fact) = (0u32, 0u32);
        for seed in 0..60u64 {
            let (_, qp, mut st) = solved_random_qp(7000, seed);
            st.warm_start_next(true);
            if st.solve(None).status != QpStatus::Solved || !st.guess_certified {
                continue;
            }
            // the active row with the largest multiplier
            let me = qp.n_eq;
            let Some((i, li)) = (0..st.mi)
                .filter(|&i| st.as_fact_act[i])
                .map(|i| (i, st.wl[i]))
                .max_by(|a, b| a.1.total_cmp(&b.1))
            else {
                continue;
            };
            if li < 1e-3 {
                continue;
            }
            let mut weak = qp.clone();
            for j in 0..qp.a.n {
                for t in qp.a.colptr[j]..qp.a.colptr[j + 1] {
                    if qp.a.rowval[t] == me + i {
                        // a hair more than λ_i: the multiplier comes out −1e-10 λ_i,
                        // inside the flip threshold, and is clamped to 0
                        weak.q[j] += (1.0 + 1e-10) * li * qp.a.nzval[t];
                    }
                }
            }
            for (label, data) in [("weak", &weak), ("strict", &qp)] {
                let cl = clarabel_optimum(data);
                st.update(data).unwrap();
                st.warm_start_next(true);
                let r = st.solve(None);
                assert_eq!(r.status, QpStatus::Solved, "seed {seed} {label}");
                let (oc, os) = (data.objective(cl.solution()), data.objective(st.solution()));
                assert!(
                    (oc - os).abs() <= 1e-6 * oc.abs().max(1.0),
                    "seed {seed} {label}: objective {os} vs {oc}"
                );
                assert!(data.violation(st.solution()) <= 1e-6, "seed {seed} {label}");
                if label == "weak" {
                    assert!(st.guess_certified && st.as_fact_act[i], "seed {seed}");
                } else {
                    rounds += 1;
                    if r.iterations == 1 {
                        one_fact += 1;
                    }
                }
            }
        }
        eprintln!(
            "weakly active rows: {one_fact} of {rounds} strict re-solves in one factorisation"
        );
        assert!(rounds >= 20, "{rounds} rounds");
        assert_eq!(one_fact, rounds);
    }

    /// A change of guess at the same point keeps the residual products current:
    /// after `flip_signs` drops rows with negative multipliers, the residuals from
    /// the kept P z and the updated Aᵀ(y, λ) must equal a fresh evaluation (to
    /// rounding), on seeded random multistage QPs.
    #[test]
    fn flip_keeps_the_residual_products_current() {
        use rand::Rng;
        let mut dropped = 0usize;
        for seed in 0..60u64 {
            let (mut rng, mut qp, mut st) = solved_random_qp(3000, seed);
            for q in qp.q.iter_mut() {
                *q += 0.1 * (1.0 + q.abs()) * rng.gen_range(-1.0..1.0);
            }
            st.update(&qp).unwrap();
            st.guess_from_last_point();
            st.fresh_az();
            // give some guessed-active rows a negative multiplier, so that they leave
            for i in 0..st.mi {
                if st.act[i] && rng.gen_bool(0.5) {
                    st.lam[i] = -rng.gen_range(0.1..10.0);
                }
            }
            st.pin_active_set();
            let r0 = st.residuals();
            let before = st.act.iter().filter(|a| **a).count();
            st.flip_signs(r0.dscale, &mut None);
            dropped += before.saturating_sub(st.act.iter().filter(|a| **a).count());
            st.pin_active_set();
            let kept = st.residuals_from_products();
            let rd_kept = st.rd.clone();
            let fresh = st.residuals();
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()));
            for (what, a, b) in [
                ("pres", kept.pres, fresh.pres),
                ("dres", kept.dres, fresh.dres),
                ("dscale", kept.dscale, fresh.dscale),
                ("pobj", kept.pobj, fresh.pobj),
                ("dobj", kept.dobj, fresh.dobj),
                ("by", kept.by, fresh.by),
                ("aty_norm", kept.aty_norm, fresh.aty_norm),
            ] {
                assert!(close(a, b), "seed {seed}: {what} {a} vs {b}");
            }
            for (j, (a, b)) in rd_kept.iter().zip(&st.rd).enumerate() {
                assert!(close(*a, *b), "seed {seed}: r_d[{j}] {a} vs {b}");
            }
        }
        assert!(dropped > 0, "no row left its guess");
    }

    /// The partial refactorisation after a change of guess is the full one, to
    /// the bit: on recorded UAV QPs with 8 obstacles and on seeded random
    /// multistage QPs, a random guess is factorised, rows whose weight enters
    /// only the first blocks change (in half of the trials their entries of A
    /// also move in place, as an SQP iteration moves the linearised rows), and
    /// the factorisation of the new guess from those blocks must give the same
    /// pivots, regularisation count and KKT solution as a factorisation of all of
    /// them.
    #[test]
    fn partial_refactorisation_equals_full() {
        use rand::{Rng, SeedableRng};
        let s = scenario("uav_cluttered.toml");
        // 8 obstacles fill every avoidance slot, 2 leave most of them vacant
        let mut qps = record_qps(&s, 24, 8, 4);
        qps.extend(record_qps(&s, 12, 2, 4));
        let n_uav = qps.len();
        for seed in 0..40u64 {
            qps.push(seeded_qp(4000 + seed, seed, 3, 12).1);
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (mut partial, mut cases, mut moved_cases) = (0usize, 0usize, 0usize);
        let (mut part_asm, mut vacant) = (0usize, 0usize);
        for (q, qp) in qps.iter().enumerate() {
            let Ok(mut st) = StructuredQp::new(qp, StructuredOptions::default()) else {
                continue;
            };
            if st.ldl.ric.is_none() || st.mi == 0 {
                continue;
            }
            // the recorded UAV QPs assemble in part too (block k's recursion reads
            // only what block k owns)
            assert!(st.part_asm || q >= n_uav, "QP {q}: full assembly only");
            let nb = st.ldl.nb;
            let mut cur = qp.clone();
            for trial in 0..4 {
                for i in 0..st.mi {
                    st.act[i] = rng.gen_bool(0.3);
                }
                let weights = |st: &mut StructuredQp| {
                    for (w, &a) in st.w.iter_mut().zip(&st.act) {
                        *w = if a { AS_W } else { AS_W_OFF };
                    }
                };
                weights(&mut st);
                st.ric_off = false;
                st.assemble_factor();
                if !st.ldl.ric_active {
                    continue;
                }
                // as the active-set start records its factorisation
                st.as_fact_act.copy_from_slice(&st.act);
                st.as_fact_valid = true;
                // change rows that enter blocks ..limit only: half of the trials also
                // move their entries of A in place first (inside and outside the guess)
                let limit = rng.gen_range(0..=nb) as u32;
                let mut redo = 0u32;
                if trial % 2 == 1 {
                    let mut moved = cur.clone();
                    for t in 0..moved.a.nzval.len() {
                        let r = moved.a.rowval[t];
                        if r >= moved.n_eq
                            && st.row_redo[r - moved.n_eq] <= limit
                            && rng.gen_bool(0.3)
                        {
                            moved.a.nzval[t] *= 1.0 + rng.gen_range(-1e-3..1e-3);
                            redo = redo.max(st.row_redo[r - moved.n_eq]);
                        }
                    }
                    let before = st.in_place_updates;
                    st.update(&moved).unwrap();
                    if st.in_place_updates == before {
                        continue;
                    }
                    assert!(
                        st.as_fact_valid,
                        "QP {q} trial {trial}: kept after the move"
                    );
                    assert!(st.fact_stale.unwrap_or(0) <= redo, "QP {q} trial {trial}");
                    cur = moved;
                    moved_cases += 1;
                }
                for i in 0..st.mi {
                    if st.row_redo[i] <= limit && rng.gen_bool(0.2) {
                        st.act[i] = !st.act[i];
                        redo = redo.max(st.row_redo[i]);
                    }
                }
                weights(&mut st);
                let rhs: Vec<f64> = (0..st.kv.len()).map(|_| rng.gen_range(-1.0..1.0)).collect();
                st.assemble_factor_from(redo as usize);
                let ok_part = st.ldl.ric_active;
                let (d1, n1) = (st.ldl.d.clone(), st.ldl.n_dyn);
                let mut x1 = rhs.clone();
                st.ldl.solve(&mut x1);
                st.assemble_factor();
                assert_eq!(ok_part, st.ldl.ric_active, "QP {q} trial {trial}");
                if !ok_part {
                    continue;
                }
                let mut x2 = rhs.clone();
                st.ldl.solve(&mut x2);
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(n1, st.ldl.n_dyn, "QP {q} trial {trial}: regularisations");
                assert_eq!(bits(&d1), bits(&st.ldl.d), "QP {q} trial {trial}: pivots");
                assert_eq!(bits(&x1), bits(&x2), "QP {q} trial {trial}: solution");
                cases += 1;
                partial += usize::from((redo as usize) < nb);
                part_asm += usize::from((redo as usize) < nb && st.part_asm);
                vacant += st.ldl.lzero.iter().filter(|&&z| z).count();
            }
        }
        eprintln!(
            "partial refactorisation: {partial} of {cases} cases skipped blocks ({part_asm} assembled in part), {moved_cases} after moving A in place; {vacant} uncoupled leaves"
        );
        assert!(
            cases >= 40 && partial * 2 >= cases && moved_cases >= 20,
            "{partial} of {cases}, {moved_cases}"
        );
        assert!(
            part_asm * 4 >= partial && vacant > 0,
            "{part_asm}, {vacant}"
        );
    }

    #[test]
    fn matches_clarabel_on_uav_closed_loop() {
        let s = scenario("uav_cluttered.toml");
        for n_obs in [0usize, 2, 8] {
            let qps = record_qps(&s, 24, n_obs, 4);
            check_against_clarabel(&qps, &format!("uav obs{n_obs}"));
        }
    }

    /// An update that keeps the equilibration rewrites only P's entries of the
    /// constant matrix; it must equal the full rebuild with the same D and E.
    #[test]
    fn cheap_base_update_equals_rebuild() {
        let s = scenario("uav_cluttered.toml");
        let qps = record_qps(&s, 12, 2, 1);
        let mut st = StructuredQp::new(&qps[0], StructuredOptions::default()).unwrap();
        assert!(st.p_dest_unique);
        let mut cheap = 0;
        for qp in &qps[1..] {
            let (d0, e0) = (st.dsc.clone(), st.esc.clone());
            st.update(qp).unwrap();
            if st.dsc != d0 || st.esc != e0 {
                continue; // a full equilibration: nothing cheap to check
            }
            cheap += 1;
            let mut full = st.clone();
            full.p_dest_unique = false;
            full.rescale();
            assert_eq!(full.dsc, st.dsc);
            let scale = inf_norm(&full.base).max(1.0);
            let diff = full
                .base
                .iter()
                .zip(&st.base)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(diff <= 1e-14 * scale, "base differs by {diff:e}");
        }
        assert!(cheap >= 5, "only {cheap} updates kept the equilibration");
    }

    /// The Riccati factorisation against the second formulation, the generic block
    /// LDLᵀ: on the same KKT systems (recorded closed-loop QPs, random barrier
    /// weights over 12 and 20 decades, random right-hand sides) the Riccati
    /// direction must satisfy the unregularised system as well as the generic one.
    /// The in-place update (a few avoidance entries of A moved) leaves every
    /// scaled array exactly as the full update does, and it is the path taken by
    /// most updates of a closed loop.
    #[test]
    fn in_place_update_equals_full_update() {
        let s = scenario("uav_cluttered.toml");
        let qps = record_qps(&s, 12, 2, 1);
        let mut st = StructuredQp::new(&qps[0], StructuredOptions::default()).unwrap();
        let mut checked = 0;
        for qp in &qps[1..] {
            let mut full = st.clone();
            let (before, rows) = (st.in_place_updates, st.rows_rescaled);
            st.update(qp).unwrap();
            if st.in_place_updates == before || st.rows_rescaled > rows {
                // a row re-equilibrated alone: test `in_place_row_equilibration_keeps_the_qp`
                continue;
            }
            checked += 1;
            // the full update on the same state
            full_update(&mut full, qp);
            assert_eq!(full.dsc, st.dsc);
            assert_eq!(full.esc, st.esc);
            assert_eq!(full.csc.to_bits(), st.csc.to_bits());
            assert_eq!(full.a_orig, st.a_orig);
            assert_eq!(full.a_nzval, st.a_nzval);
            assert_eq!(full.ai_val, st.ai_val);
            assert_eq!(full.ar_val, st.ar_val);
            assert_eq!(full.p_nzval, st.p_nzval);
            assert_eq!(full.q, st.q);
            assert_eq!(full.b, st.b);
            assert_eq!(full.base, st.base);
            assert_eq!(full.pairs.coef, st.pairs.coef);
            assert_eq!(full.pairs_def.coef, st.pairs_def.coef);
            // and the solves agree to the bit
            full.warm_start_next(false);
            st.warm_start_next(false);
            let (a, b) = (full.solve(None), st.solve(None));
            assert_eq!(a.status, b.status);
            assert_eq!(a.iterations, b.iterations);
            assert_eq!(full.solution(), st.solution());
        }
        assert!(
            checked * 2 >= qps.len() - 1,
            "only {checked} of {} updates were in place",
            qps.len() - 1
        );
    }

    /// The in-place update's re-equilibration of a single row (its norm drifted
    /// beyond the test of `scaling_holds`), on seeded random multistage QPs: a
    /// whole inequality row, b_r included, is multiplied by k = 10, 0.1 or 1e3,
    /// which leaves the QP itself unchanged. The update must stay in place,
    /// give that row its old scaled entries back (to rounding), keep D and c,
    /// and the warm solve must match Clarabel on the new data, and the full
    /// update's solve, to the issue's 1e-6.
    #[test]
    fn in_place_row_equilibration_keeps_the_qp() {
        use rand::Rng;
        let mut rescaled = 0u32;
        for seed in 0..60u64 {
            let (mut rng, mut qp, mut st) = solved_random_qp(9000, seed);
            if qp.n_ineq() == 0 {
                continue;
            }
            for k in [10.0, 0.1, 1e3] {
                let r = qp.n_eq + rng.gen_range(0..qp.n_ineq());
                let ts: Vec<usize> = (0..qp.a.nzval.len())
                    .filter(|&t| qp.a.rowval[t] == r)
                    .collect();
                if ts.is_empty() {
                    continue;
                }
                for &t in &ts {
                    qp.a.nzval[t] *= k;
                }
                qp.b[r] *= k;
                let old: Vec<f64> = ts.iter().map(|&t| st.a_nzval[t]).collect();
                let (dsc, csc) = (st.dsc.clone(), st.csc);
                let (before, rows) = (st.in_place_updates, st.rows_rescaled);
                let mut full = st.clone();
                st.update(&qp).unwrap();
                assert_eq!(st.in_place_updates, before + 1, "seed {seed} k {k}");
                assert_eq!(st.rows_rescaled, rows + 1, "seed {seed} k {k}");
                rescaled += 1;
                assert_eq!(st.dsc, dsc);
                assert_eq!(st.csc.to_bits(), csc.to_bits());
                for (&t, o) in ts.iter().zip(&old) {
                    let v = st.a_nzval[t];
                    assert!(
                        (v - o).abs() <= 1e-14 * o.abs().max(1e-300),
                        "seed {seed}: {v} vs {o}"
                    );
                }
                full_update(&mut full, &qp);
                st.warm_start_next(true);
                full.warm_start_next(true);
                assert!(st.solve(None).status.converged(), "seed {seed} k {k}");
                assert!(full.solve(None).status.converged(), "seed {seed} k {k}");
                let cl = clarabel_optimum(&qp);
                let oc = qp.objective(cl.solution());
                for (name, z) in [("in place", st.solution()), ("full", full.solution())] {
                    let os = qp.objective(z);
                    assert!(
                        (oc - os).abs() <= 1e-6 * oc.abs().max(1.0),
                        "seed {seed} k {k} {name}: {os} vs clarabel {oc}"
                    );
                    assert!(qp.violation(z) <= 1e-6, "seed {seed} k {k} {name}");
                }
            }
        }
        assert!(rescaled >= 100, "{rescaled}");
    }

    /// The branch-free P z (off-diagonals, then the diagonal) is the general
    /// loop's sum in the same order, bit for bit, on the controller's QPs; and
    /// `diag_last` declines a pattern whose diagonal is not last.
    #[test]
    fn p_mul_split_equals_general_loop() {
        assert_eq!(diag_last(&[0, 1, 3], &[0, 0, 1]), Some(vec![0, 2]));
        assert_eq!(diag_last(&[0, 0, 1], &[0]), Some(vec![0, 1]));
        assert_eq!(diag_last(&[0, 2], &[0, 0]), None);
        let mut checked = 0;
        for (name, n_obs) in [("uav_cluttered.toml", 8usize), ("ball_plate_t1.toml", 0)] {
            for qp in record_qps(&scenario(name), 3, n_obs, 2) {
                let st = StructuredQp::new(&qp, StructuredOptions::default()).unwrap();
                assert!(
                    st.p_offend.is_some(),
                    "{name}: P is a sorted upper triangle"
                );
                let mut general = st.clone();
                general.p_offend = None;
                let z: Vec<f64> = (0..st.n)
                    .map(|j| ((j * 7919) % 101) as f64 / 50.0 - 1.0)
                    .collect();
                let (mut a, mut b) = (vec![0.0; st.n], vec![0.0; st.n]);
                st.p_mul(&z, &mut a);
                general.p_mul(&z, &mut b);
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a), bits(&b), "{name}");
                assert!(a.iter().any(|v| *v != 0.0));
                checked += 1;
            }
        }
        assert!(checked >= 4);
    }

    #[test]
    fn riccati_kkt_solve_equals_generic() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut checked = 0;
        for (name, n_obs) in [
            ("uav_cluttered.toml", 8usize),
            ("ball_plate_t1.toml", 0),
            ("ball_plate_t2.toml", 0),
        ] {
            let s = scenario(name);
            for qp in record_qps(&s, 6, n_obs, 3) {
                let mut ric = StructuredQp::new(&qp, StructuredOptions::default()).unwrap();
                let generic = StructuredOptions {
                    riccati: false,
                    ..StructuredOptions::default()
                };
                let mut gen_qp = StructuredQp::new(&qp, generic).unwrap();
                assert!(ric.ldl.ric.is_some(), "{name}: the Riccati path must apply");
                // block 0's initial-state rows pair with their states
                let nx = Controller::from_scenario(&s).unwrap().design().nx;
                assert_eq!(
                    ric.ldl.ric.as_ref().map(|p| p.initial_pairs()),
                    Some(nx),
                    "{name}: initial-state pairs"
                );
                assert!(gen_qp.ldl.ric.is_none());
                for trial in 0..4 {
                    let span = if trial < 3 { 12.0 } else { 20.0 };
                    let w: Vec<f64> = (0..ric.mi)
                        .map(|_| 10f64.powf(span * next() - span / 2.0))
                        .collect();
                    let rz: Vec<f64> = (0..ric.n).map(|_| next() - 0.5).collect();
                    let ry: Vec<f64> = (0..ric.me).map(|_| next() - 0.5).collect();
                    for q in [&mut ric, &mut gen_qp] {
                        q.w.copy_from_slice(&w);
                        q.assemble_factor();
                        q.rhs_z.copy_from_slice(&rz);
                        q.rhs_y.copy_from_slice(&ry);
                        q.kkt_solve(false);
                    }
                    if trial < 3 {
                        assert!(ric.ldl.ric_active, "{name} trial {trial}: fell back");
                    }
                    // Random weights make ill-conditioned systems (the directions of the
                    // two factorisations differ along near-null directions), so the
                    // measure is the residual against the unregularised matrix: the
                    // Riccati one within 10× the generic one, and tiny relative to
                    // the solution.
                    let mut res = [0.0f64; 2];
                    for (k, q) in [&mut ric, &mut gen_qp].into_iter().enumerate() {
                        let (dz, dy) = (q.dz.clone(), q.dy.clone());
                        let (mut tz, mut ty) = (vec![0.0; q.n], vec![0.0; q.me]);
                        q.kkt_mul(&dz, &dy, &mut tz, &mut ty);
                        for (t, r) in tz.iter().zip(&rz).chain(ty.iter().zip(&ry)) {
                            res[k] = res[k].max((t - r).abs());
                        }
                    }
                    let scale = 1.0 + inf_norm(&ric.dz).max(inf_norm(&ric.dy));
                    assert!(
                        res[0] <= 10.0 * res[1] + 1e-12 && res[0] <= 1e-9 * scale,
                        "{name} trial {trial}: residual {:e} (generic {:e}, solution {scale:e})",
                        res[0],
                        res[1]
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked >= 12);
    }

    #[test]
    fn matches_clarabel_on_ball_plate_closed_loop() {
        for name in ["ball_plate_t1.toml", "ball_plate_t2.toml"] {
            let s = scenario(name);
            let qps = record_qps(&s, 40, 0, 2);
            check_against_clarabel(&qps, name);
        }
    }

    /// Solves the chain `qps` with one backend built with `opt` (each QP warm
    /// from the last one's solution if `warm`, else cold) and checks every
    /// solution against Clarabel's to the issue's 1e-6 in objective and
    /// violation. Returns the factorisations and the backend.
    fn chain_against_clarabel(
        qps: &[QpData],
        opt: StructuredOptions,
        warm: bool,
        label: &str,
    ) -> (u32, StructuredQp) {
        let mut st = StructuredQp::new(&qps[0], opt).unwrap();
        let mut facts = 0;
        for (i, qp) in qps.iter().enumerate() {
            let cl = clarabel_optimum(qp);
            st.update(qp).unwrap();
            st.warm_start_next(warm && i > 0);
            let rs = st.solve(None);
            assert!(rs.status.converged(), "{label} {i}: {:?}", rs.status);
            facts += rs.iterations;
            let (oc, os) = (qp.objective(cl.solution()), qp.objective(st.solution()));
            let rel = (oc - os).abs() / oc.abs().max(1.0);
            assert!(rel <= 1e-6, "{label} {i}: {os} vs {oc} ({rel:e})");
            let viol = qp.violation(st.solution());
            assert!(viol <= 1e-6, "{label} {i}: violation {viol:e}");
        }
        (facts, st)
    }

    /// The default options and, second, the default with `alt` applied (the
    /// second formulation a test compares against).
    fn default_and(alt: impl FnOnce(&mut StructuredOptions)) -> [StructuredOptions; 2] {
        let mut second = StructuredOptions::default();
        alt(&mut second);
        [StructuredOptions::default(), second]
    }

    /// Limited leaves against dropping every wrong-signed row at once (the
    /// second formulation), on the warm-started QPs of the UAV's take-off (one
    /// per step, as recorded) without obstacles and with 8 spheres ahead: every
    /// solve matches Clarabel to the issue's 1e-6 with either setting, and the
    /// cap does not cost factorisations in all (measured: 70 against 99 without
    /// obstacles, 78 against 101 with them).
    #[test]
    fn limited_leaves_match_clarabel() {
        let s = scenario("uav_cluttered.toml");
        for n_obs in [0, 8] {
            let qps = record_qps(&s, 24, n_obs, 1);
            let mut facts = [0u32; 2];
            let mut as_solved = [0u64; 2];
            for (k, opt) in default_and(|o| o.leave_cap = None).into_iter().enumerate() {
                let label = format!("{n_obs} spheres, cap {:?}", opt.leave_cap);
                let (f, st) = chain_against_clarabel(&qps, opt, true, &label);
                facts[k] = f;
                as_solved[k] = st.as_solved;
            }
            eprintln!(
                "take-off, {n_obs} spheres: {} warm QPs, {} factorisations ({} by the active-set start) with limited leaves, {} ({}) without",
                qps.len(),
                facts[0],
                as_solved[0],
                facts[1],
                as_solved[1]
            );
            assert!(facts[0] <= facts[1], "{n_obs} spheres: {facts:?}");
        }
    }

    /// Separate primal and dual step lengths against one length for both (the
    /// second formulation), on cold solves, where every QP runs the whole
    /// interior-point method: recorded closed-loop QPs of the UAV with 8 spheres
    /// and of both ball-on-plate scenarios, each matching Clarabel to the issue's
    /// 1e-6 with either setting.
    #[test]
    fn separate_step_lengths_match_clarabel() {
        let cases = [
            ("uav_cluttered.toml", 24, 8, 4),
            ("ball_plate_t1.toml", 40, 0, 4),
            ("ball_plate_t2.toml", 40, 0, 4),
        ];
        for (name, steps, n_obs, every) in cases {
            let qps = record_qps(&scenario(name), steps, n_obs, every);
            let mut iters = [0u32; 2];
            for (k, opt) in default_and(|o| o.separate_steps_above = None)
                .into_iter()
                .enumerate()
            {
                let label = format!("{name} ({:?})", opt.separate_steps_above);
                iters[k] = chain_against_clarabel(&qps, opt, false, &label).0;
            }
            eprintln!(
                "{name}: {} cold QPs, {} iterations with separate step lengths, {} with one",
                qps.len(),
                iters[0],
                iters[1]
            );
        }
    }

    #[test]
    fn past_deadline_returns_an_iterate() {
        let s = scenario("ball_plate_t1.toml");
        let qps = record_qps(&s, 2, 0, 1);
        let mut st = StructuredQp::new(&qps[0], StructuredOptions::default()).unwrap();
        st.update(&qps[0]).unwrap();
        let r = st.solve(Some(Instant::now()));
        assert_eq!(r.status, QpStatus::Deadline);
        assert!(r.status.has_iterate());
        assert_eq!(st.solution().len(), qps[0].layout.nvar);
        assert!(st.solution().iter().all(|v| v.is_finite()));
    }

    /// A random multistage QP: cost Σ_k ‖F_k [z_k; θ]‖² + linear, x0 = x̂,
    /// x_{k+1} = A x_k + B u_k, boxes on u, soft boxes on x with a slack,
    /// rows on (x_N, θ), boxes on θ. Feasible by construction around a random
    /// trajectory unless `infeasible` (then the u boxes contradict each other).
    pub(crate) fn random_qp(
        rng: &mut rand_chacha::ChaCha8Rng,
        n: usize,
        nx: usize,
        nu: usize,
        nth: usize,
        infeasible: bool,
    ) -> QpData {
        use crate::qp::{Layout, Triplets};
        use rand::Rng;
        let lay = Layout::new(n, nx, nu, nth, 1, 1, 0, 1);
        let nv = lay.nvar;
        let mut r = |s: f64| rng.gen_range(-s..s);
        let a: Vec<f64> = (0..nx * nx)
            .map(|i| if i % (nx + 1) == 0 { 1.0 } else { 0.0 } + r(0.3))
            .collect();
        let b: Vec<f64> = (0..nx * nu).map(|_| r(1.0)).collect();
        // reference trajectory
        let mut zbar = vec![0.0; nv];
        for i in 0..nx {
            zbar[lay.x(0) + i] = r(1.0);
        }
        for k in 0..n {
            for j in 0..nu {
                zbar[lay.u(k) + j] = r(1.0);
            }
            for i in 0..nx {
                let mut v = 0.0;
                for j in 0..nx {
                    v += a[i * nx + j] * zbar[lay.x(k) + j];
                }
                for j in 0..nu {
                    v += b[i * nu + j] * zbar[lay.u(k) + j];
                }
                zbar[lay.x(k + 1) + i] = v;
            }
        }
        for j in 0..nth {
            zbar[lay.theta_off + j] = r(1.0);
        }
        // cost
        let mut pt = Triplets::default();
        let mut dense = vec![0.0; nv * nv];
        for k in 0..=n {
            let mut cols: Vec<usize> = (0..nx).map(|i| lay.x(k) + i).collect();
            if k < n {
                cols.extend((0..nu).map(|j| lay.u(k) + j));
            }
            cols.push(lay.av(k));
            cols.extend((0..nth).map(|j| lay.theta_off + j));
            let rows = cols.len();
            let f: Vec<f64> = (0..rows * cols.len()).map(|_| r(1.0)).collect();
            let w = 10f64.powf(r(2.0));
            for (ia, &ca) in cols.iter().enumerate() {
                for (ib, &cb) in cols.iter().enumerate() {
                    let mut v = 0.0;
                    for t in 0..rows {
                        v += f[t * cols.len() + ia] * f[t * cols.len() + ib];
                    }
                    dense[ca * nv + cb] += 2.0 * w * v / k.max(1) as f64;
                }
            }
        }
        for i in 0..nv {
            dense[i * nv + i] += 1e-3;
        }
        for j in 0..nv {
            for i in 0..=j {
                if dense[i * nv + j] != 0.0 {
                    pt.push(i, j, dense[i * nv + j]);
                }
            }
        }
        let q: Vec<f64> = (0..nv)
            .map(|v| {
                if v == lay.sb(0) || (lay.sb(0)..nv).contains(&v) && v == lay.term() {
                    100.0
                } else {
                    r(1.0)
                }
            })
            .collect();
        let (p, _) = pt.to_csc(nv, nv);
        // constraints
        let mut at = Triplets::default();
        let mut bv = Vec::new();
        let mut row = 0;
        for i in 0..nx {
            at.push(row, lay.x(0) + i, 1.0);
            bv.push(zbar[lay.x(0) + i]);
            row += 1;
        }
        for k in 0..n {
            for i in 0..nx {
                at.push(row, lay.x(k + 1) + i, 1.0);
                for j in 0..nx {
                    at.push(row, lay.x(k) + j, -a[i * nx + j]);
                }
                for j in 0..nu {
                    at.push(row, lay.u(k) + j, -b[i * nu + j]);
                }
                bv.push(0.0);
                row += 1;
            }
        }
        let n_eq = row;
        let ineq = |at: &mut Triplets,
                    bv: &mut Vec<f64>,
                    row: &mut usize,
                    ent: &[(usize, f64)],
                    margin: f64| {
            let mut v = 0.0;
            for &(c, x) in ent {
                at.push(*row, c, x);
                v += x * zbar[c];
            }
            bv.push(v + margin);
            *row += 1;
        };
        for k in 0..=n {
            if k < n {
                for j in 0..nu {
                    let c = lay.u(k) + j;
                    let m1 = if infeasible && k == 0 && j == 0 {
                        -1.0
                    } else {
                        rng_margin(k + j)
                    };
                    ineq(&mut at, &mut bv, &mut row, &[(c, 1.0)], m1);
                    ineq(
                        &mut at,
                        &mut bv,
                        &mut row,
                        &[(c, -1.0)],
                        rng_margin(k + 2 * j + 1),
                    );
                }
            }
            for i in 0..nx {
                ineq(
                    &mut at,
                    &mut bv,
                    &mut row,
                    &[(lay.x(k) + i, 1.0), (lay.sb(k), -1.0)],
                    rng_margin(i + k),
                );
            }
            ineq(&mut at, &mut bv, &mut row, &[(lay.sb(k), -1.0)], 0.0);
            // avoidance-like row on x_k and its slack
            ineq(
                &mut at,
                &mut bv,
                &mut row,
                &[(lay.x(k), 0.7), (lay.av(k), -1.0)],
                -0.2,
            );
            ineq(&mut at, &mut bv, &mut row, &[(lay.av(k), -1.0)], 0.0);
        }
        // terminal rows on (x_N, θ) with the terminal slack
        for i in 0..nx {
            let mut ent = vec![(lay.x(n) + i, 1.0), (lay.term(), -1.0)];
            for j in 0..nth {
                ent.push((lay.theta_off + j, 0.5 / (1 + i + j) as f64));
            }
            ineq(&mut at, &mut bv, &mut row, &ent, 0.05);
        }
        ineq(&mut at, &mut bv, &mut row, &[(lay.term(), -1.0)], 0.0);
        for j in 0..nth {
            ineq(&mut at, &mut bv, &mut row, &[(lay.theta_off + j, 1.0)], 0.3);
            ineq(
                &mut at,
                &mut bv,
                &mut row,
                &[(lay.theta_off + j, -1.0)],
                0.3,
            );
        }
        ineq(&mut at, &mut bv, &mut row, &[(lay.ya_off, -1.0)], 0.0);
        let (a, _) = at.to_csc(row, nv);
        QpData {
            layout: lay,
            p,
            q,
            a,
            b: bv,
            n_eq,
            obj_offset: 0.0,
        }
    }

    /// The dense kernels (four-column passes, remainders, zero-skipping) against
    /// nalgebra: for quasi-definite blocks of every size 1..=40 (a positive part,
    /// then a negative one, some leading columns sparse, as the stage blocks are),
    /// L D Lᵀ reproduces the matrix, L⁻¹ then D⁻¹ then L⁻ᵀ solves it, and
    /// `fwd_from` with a zero head equals `fwd` (up to rounding).
    #[test]
    fn dense_kernels_match_nalgebra() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for n in 1..=40usize {
            let np = n.div_ceil(2) + n % 3;
            let np = np.min(n);
            // M = [H  Cᵀ; C  −(δ + C H⁻¹ Cᵀ)-ish] built as [H Cᵀ; C −G] with H, G SPD
            let mut h = nalgebra::DMatrix::<f64>::zeros(n, n);
            let b = nalgebra::DMatrix::<f64>::from_fn(n, n, |_, _| rng.gen_range(-1.0..1.0));
            let spd = &b * b.transpose() + nalgebra::DMatrix::identity(n, n) * 0.5;
            for i in 0..n {
                for j in 0..n {
                    let (pi, pj) = (i < np, j < np);
                    h[(i, j)] = match (pi, pj) {
                        (true, true) => spd[(i, j)],
                        (false, false) => -spd[(i, j)],
                        _ => rng.gen_range(-1.0..1.0),
                    };
                }
            }
            for i in 0..n {
                for j in 0..i {
                    h[(j, i)] = h[(i, j)];
                }
            }
            // the first two primal columns sparse (slack-like): diagonal plus one entry
            for c in 0..np.min(2) {
                for r in c + 1..n {
                    if r != n - 1 {
                        h[(r, c)] = 0.0;
                        h[(c, r)] = 0.0;
                    }
                }
            }
            let mut m = vec![0.0; n * n];
            for j in 0..n {
                for i in 0..n {
                    m[j * n + i] = h[(i, j)];
                }
            }
            let signs: Vec<i8> = (0..n).map(|i| if i < np { 1 } else { -1 }).collect();
            let (mut d, mut n_dyn) = (vec![0.0; n], 0usize);
            BlockLdl::factor_dense(&mut m, n, &mut d, &signs, &mut n_dyn);
            assert_eq!(n_dyn, 0, "n = {n}: a regularised pivot");
            let mut l = nalgebra::DMatrix::<f64>::identity(n, n);
            for j in 0..n {
                for i in j + 1..n {
                    l[(i, j)] = m[j * n + i];
                }
            }
            let rec = &l
                * nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&d))
                * l.transpose();
            let err = (&rec - &h).abs().max();
            assert!(
                err <= 1e-9 * (1.0 + h.abs().max()),
                "n = {n}: ‖LDLᵀ − M‖ = {err}"
            );
            let rhs: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mut x = rhs.clone();
            BlockLdl::fwd(&m, n, &mut x);
            for (v, di) in x.iter_mut().zip(&d) {
                *v /= di;
            }
            BlockLdl::bwd(&m, n, &mut x);
            let want = h
                .clone()
                .lu()
                .solve(&nalgebra::DVector::from_column_slice(&rhs))
                .unwrap();
            let e = x
                .iter()
                .zip(want.iter())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(
                e <= 1e-8 * (1.0 + want.abs().max()),
                "n = {n}: solve error {e}"
            );
            for st in 0..n {
                let mut r1: Vec<f64> = (0..n).map(|i| if i < st { 0.0 } else { rhs[i] }).collect();
                let mut r2 = r1.clone();
                BlockLdl::fwd(&m, n, &mut r1);
                BlockLdl::fwd_from(&m, n, &mut r2, st);
                // the passes group other columns: equal up to rounding
                for (a, b) in r1.iter().zip(&r2) {
                    assert!(
                        (a - b).abs() <= 1e-12 * (1.0 + a.abs()),
                        "n = {n}, st = {st}"
                    );
                }
            }
        }
    }

    /// The value bound of [`QpSolver::stop_at_value_bound`] against the optimum
    /// p* of Clarabel at 1e-10, on seeded random multistage QPs started cold (the
    /// largest residuals): a floor above p* must never stop the solve (it ends
    /// `Solved` at p*), and a floor below p* stops it with `NoDescent` (or it
    /// converges first) at an iterate whose corrected dual objective is a true
    /// lower bound up to its first-order error.
    #[test]
    fn value_bound_stops_only_below_the_optimum() {
        let (mut early, mut total, mut saved) = (0, 0, 0);
        let mut worst_above = f64::NEG_INFINITY;
        for seed in 0..300u64 {
            let (_, qp) = seeded_qp(seed, seed, 1, 11);
            let cl = clarabel_optimum(&qp);
            let pstar = qp.objective(cl.solution()) + qp.obj_offset;
            let scale = 1.0 + pstar.abs();
            let mut st = StructuredQp::new(&qp, StructuredOptions::default()).unwrap();
            let full = st.solve(None);
            assert_eq!(full.status, QpStatus::Solved);
            for rel in [1e-3, 1e-5, -1e-8, -1e-6, -1e-4, -1e-2] {
                st.update(&qp).unwrap();
                st.stop_at_value_bound(pstar - rel * scale, false);
                let r = st.solve(None);
                total += 1;
                if r.status == QpStatus::NoDescent {
                    early += 1;
                    saved += full.iterations - r.iterations;
                    worst_above = worst_above.max(-rel);
                } else {
                    assert_eq!(r.status, QpStatus::Solved, "seed {seed} rel {rel}");
                    assert_eq!(r.iterations, full.iterations, "seed {seed} rel {rel}");
                }
            }
        }
        eprintln!(
            "value bound: {early} of {total} solves stopped early, {saved} iterations saved; highest floor that stopped: p* + {worst_above:e}·(1 + |p*|)"
        );
        assert!(early > 0);
    }

    /// The value bound tested at the last point before any factorisation
    /// (`confirming`, [`StructuredQp::last_point_bounds_value`]), on seeded random
    /// multistage QPs after a warm solve whose inequality entries then move by
    /// 1e-7 … 1e-3 relative (a re-linearisation): against the new optimum p* of
    /// Clarabel at 1e-10, a floor above p* must never stop the solve, one below
    /// it may, and some must stop there with no factorisation at all.
    #[test]
    fn value_bound_at_the_last_point_stops_only_below_the_optimum() {
        use rand::Rng;
        let (mut at_start, mut total) = (0u32, 0u32);
        let mut worst_above = f64::NEG_INFINITY;
        for seed in 0..120u64 {
            let (mut rng, mut qp, mut st) = solved_random_qp(7000, seed);
            let ineq: Vec<usize> = (0..qp.a.nzval.len())
                .filter(|&t| qp.a.rowval[t] >= qp.n_eq)
                .collect();
            for delta in [1e-7, 1e-5, 1e-3] {
                let keep = qp.a.nzval.clone();
                for _ in 0..3 {
                    let t = ineq[rng.gen_range(0..ineq.len())];
                    qp.a.nzval[t] *= 1.0 + delta;
                }
                let Some(cl) = try_clarabel_optimum(&qp) else {
                    // the moved rows made it infeasible: keep the last QP
                    qp.a.nzval = keep;
                    continue;
                };
                st.update(&qp).unwrap();
                let pstar = qp.objective(cl.solution()) + qp.obj_offset;
                let scale = 1.0 + pstar.abs();
                for rel in [1e-3, 1e-6, -1e-8, -1e-6, -1e-4] {
                    let mut c = st.clone();
                    let before = c.warm_bounds;
                    c.warm_start_next(true);
                    c.stop_at_value_bound(pstar - rel * scale, true);
                    let r = c.solve(None);
                    total += 1;
                    if r.status == QpStatus::NoDescent {
                        if c.warm_bounds > before {
                            worst_above = worst_above.max(-rel);
                            assert!(
                                rel > 0.0,
                                "seed {seed} delta {delta}: stopped at p* + {}",
                                -rel
                            );
                            assert_eq!(r.iterations, 0, "seed {seed}");
                            at_start += 1;
                        }
                    } else {
                        assert_eq!(r.status, QpStatus::Solved, "seed {seed} rel {rel}");
                        let os = qp.objective(c.solution()) + qp.obj_offset;
                        assert!(
                            (os - pstar).abs() <= 1e-6 * scale,
                            "seed {seed}: {os} vs {pstar}"
                        );
                    }
                }
                st.warm_start_next(true);
                assert!(st.solve(None).status.converged(), "seed {seed}");
            }
        }
        eprintln!(
            "value bound at the last point: {at_start} of {total} solves stopped there; highest floor that stopped: p* + {worst_above:e}·(1 + |p*|)"
        );
        assert!(at_start >= 50, "{at_start}");
    }

    fn rng_margin(i: usize) -> f64 {
        [0.0, 0.02, 0.5, 1e-3, 2.0][i % 5]
    }

    mod prop {
        use super::*;
        use proptest::prelude::*;
        use rand::SeedableRng;

        proptest! {
            #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]
            #[test]
            fn random_feasible_multistage_matches_clarabel(
                seed in 0u64..1_000_000, n in 1usize..12, nx in 1usize..5, nu in 1usize..4, nth in 0usize..3
            ) {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
                let qp = random_qp(&mut rng, n, nx, nu, nth, false);
                let mut cl = ClarabelQp::new(&qp, ClarabelOptions { tol: 1e-10, max_iter: 200 }).unwrap();
                let rc = cl.solve(None);
                prop_assert!(rc.status.converged());
                let mut st = StructuredQp::new(&qp, StructuredOptions::default()).unwrap();
                st.update(&qp).unwrap();
                let rs = st.solve(None);
                prop_assert_eq!(rs.status, QpStatus::Solved);
                let oc = qp.objective(cl.solution());
                let os = qp.objective(st.solution());
                prop_assert!((oc - os).abs() <= 1e-6 * oc.abs().max(1.0), "obj {} vs {}", os, oc);
                prop_assert!(qp.violation(st.solution()) <= 1e-6);
            }

            #[test]
            fn contradictory_bounds_are_reported_infeasible(
                seed in 0u64..1_000_000, n in 1usize..8, nx in 1usize..4, nu in 1usize..3
            ) {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
                let qp = random_qp(&mut rng, n, nx, nu, 1, true);
                let mut cl = ClarabelQp::new(&qp, ClarabelOptions { tol: 1e-8, max_iter: 200 }).unwrap();
                prop_assert_eq!(cl.solve(None).status, QpStatus::Infeasible);
                let mut st = StructuredQp::new(&qp, StructuredOptions::default()).unwrap();
                st.update(&qp).unwrap();
                prop_assert_eq!(st.solve(None).status, QpStatus::Infeasible);
                // warm: from the solution of the feasible twin (same seed, same A, P
                // and q; only the contradictory bound differs), through the
                // active-set start, which cannot certify it and hands it on
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
                let twin = random_qp(&mut rng, n, nx, nu, 1, false);
                let mut sw = StructuredQp::new(&twin, StructuredOptions::default()).unwrap();
                prop_assert_eq!(sw.solve(None).status, QpStatus::Solved);
                sw.update(&qp).unwrap();
                sw.warm_start_next(true);
                prop_assert_eq!(sw.solve(None).status, QpStatus::Infeasible);
            }
        }
    }

    /// The controller with `qp_backend = "structured"` follows the Clarabel
    /// controller's closed loop: the same V_N at every step to
    /// 1e-4 relative (the SCP costs differ by the QP tolerances; the QP-level
    /// agreement to 1e-6 is tested above).
    #[test]
    fn controller_with_structured_backend_matches_clarabel_controller() {
        for (name, n_obs, steps) in [
            ("ball_plate_t1.toml", 0, 30),
            ("ball_plate_t2.toml", 0, 30),
            ("uav_cluttered.toml", 2, 15),
        ] {
            let s = scenario(name);
            let mut s2 = s.clone();
            s2.controller.solver.qp_backend = common::scenario::QpBackend::Structured;
            let mut c1 = Controller::from_scenario(&s).unwrap();
            let mut c2 = Controller::from_scenario(&s2).unwrap();
            let target = s.controller.target.clone();
            let d = c1.design().clone();
            let mut x = s.plant.x0.clone();
            for k in 0..steps {
                let obs = if n_obs == 0 {
                    vec![]
                } else {
                    spheres_ahead(n_obs, &x, &target)
                };
                let o1 = c1.step(&x, &obs, &target, Duration::from_secs(5)).clone();
                let o2 = c2.step(&x, &obs, &target, Duration::from_secs(5)).clone();
                let rel = (o1.cost - o2.cost).abs() / o1.cost.abs().max(1.0);
                assert!(
                    rel <= 1e-4,
                    "{name} step {k}: cost {} vs {} ({rel:e})",
                    o2.cost,
                    o1.cost
                );
                x = d.predict(&x, &o1.u);
            }
        }
    }

    /// Infeasible through the dynamics: x⁺ = x + u, |u| ≤ 1, x0 = 0, x_N ≥ N + 1.
    #[test]
    fn unreachable_terminal_bound_is_infeasible() {
        use crate::qp::{Layout, Triplets};
        let n = 10;
        let lay = Layout::new(n, 1, 1, 0, 0, 0, 0, 0);
        let nv = lay.nvar;
        let mut pt = Triplets::default();
        for v in 0..nv {
            pt.push(v, v, 1.0);
        }
        let (p, _) = pt.to_csc(nv, nv);
        let mut at = Triplets::default();
        let mut b = Vec::new();
        at.push(0, lay.x(0), 1.0);
        b.push(0.0);
        for k in 0..n {
            at.push(k + 1, lay.x(k + 1), 1.0);
            at.push(k + 1, lay.x(k), -1.0);
            at.push(k + 1, lay.u(k), -1.0);
            b.push(0.0);
        }
        let mut row = n + 1;
        for k in 0..n {
            at.push(row, lay.u(k), 1.0);
            at.push(row + 1, lay.u(k), -1.0);
            b.extend([1.0, 1.0]);
            row += 2;
        }
        at.push(row, lay.x(n), -1.0);
        b.push(-(n as f64 + 1.0));
        row += 1;
        let (a, _) = at.to_csc(row, nv);
        let qp = QpData {
            layout: lay,
            p,
            q: vec![0.0; nv],
            a,
            b,
            n_eq: n + 1,
            obj_offset: 0.0,
        };
        let mut st = StructuredQp::new(&qp, StructuredOptions::default()).unwrap();
        assert_eq!(st.solve(None).status, QpStatus::Infeasible);
        let mut cl = ClarabelQp::new(
            &qp,
            ClarabelOptions {
                tol: 1e-8,
                max_iter: 200,
            },
        )
        .unwrap();
        assert_eq!(cl.solve(None).status, QpStatus::Infeasible);
    }
}
