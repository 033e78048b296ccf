//! The QP against an independent dense (condensed) formulation, the QP with the
//! dropped penalty sign rows restored, update-equals-rebuild,
//! fixed sparsity, Theorem 1 of the paper, the deadline and the safe stop.

use std::time::Duration;

use common::msg::Obstacle;
use common::scenario::{QpBackend, Scenario};
use controller::qp::structured::{Formulation, StructuredOptions, StructuredQp};
use controller::qp::{ClarabelOptions, ClarabelQp, QpData, QpSolver, QpStatus};
use controller::testing::{self, ClosedLoop, spheres_ahead};
use controller::{Controller, Status};
use nalgebra::{DMatrix, DVector};

/// Two decoupled double integrators, y = positions, |u| ≤ 1, |p| ≤ 1.
const DI2: &str = r#"
[run]
duration_s = 40.0
[plant]
model = "linear"
x0 = [0.0, 0.0, 0.0, 0.0]
substeps = 10
[plant.linear]
a = [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
b = [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
c = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]
time = "continuous"
u_min = [-1.0, -1.0]
u_max = [1.0, 1.0]
[controller]
ts = 0.2
horizon = 15
q = [1.0, 2.0, 0.5, 0.5]
r = [0.1, 0.2]
kappa = [100.0, 50.0]
lambda = 0.99
x_min = [-1.0, -1.0, -2.0, -2.0]
x_max = [1.0, 1.0, 2.0, 2.0]
target = [0.5, -0.5]
"#;

/// Independent dense formulation: w = [u(0..N); θ], x(k) = A^k x0 + Σ A^{k−1−j} B u(j);
/// min Σ‖x(k) − M_xθ‖²_Q + ‖u(k) − M_uθ‖²_R + ‖M_yθ + y_eq − y_t‖²_κ s.t. x(N) = M_xθ,
/// solved through its KKT system (no inequality is active in the test case).
fn dense_solution(ctl: &Controller, x0: &[f64], yt: &[f64]) -> DVector<f64> {
    let d = ctl.design();
    let (nx, nu, nth, n) = (d.nx, d.nu, d.ntheta, d.horizon);
    let nw = n * nu + nth;
    let x0 = DVector::from_column_slice(x0) - &d.x_eq;
    // state k as affine map of w: x(k) = S_k w + s_k
    let mut s_mats = vec![DMatrix::<f64>::zeros(nx, nw)];
    let mut s_vecs = vec![x0.clone()];
    for k in 0..n {
        let mut sm = &d.a * &s_mats[k];
        let mut bu = DMatrix::zeros(nx, nw);
        bu.view_mut((0, k * nu), (nx, nu)).copy_from(&d.b);
        sm += bu;
        s_vecs.push(&d.a * &s_vecs[k]);
        s_mats.push(sm);
    }
    let mut h = DMatrix::<f64>::zeros(nw, nw);
    let mut f = DVector::<f64>::zeros(nw);
    let mut theta_sel = DMatrix::zeros(nth, nw);
    theta_sel
        .view_mut((0, n * nu), (nth, nth))
        .copy_from(&DMatrix::identity(nth, nth));
    let mx = &d.m_x * &theta_sel;
    let mu = &d.m_u * &theta_sel;
    for k in 0..n {
        let ex = &s_mats[k] - &mx; // x(k) − x_a = ex w + s_k
        h += ex.transpose() * &d.q * &ex;
        f += ex.transpose() * &d.q * &s_vecs[k];
        let mut su = DMatrix::zeros(nu, nw);
        su.view_mut((0, k * nu), (nu, nu))
            .copy_from(&DMatrix::identity(nu, nu));
        let eu = su - &mu;
        h += eu.transpose() * &d.r * &eu;
    }
    let my = &d.m_y * &theta_sel;
    let off = &d.y_eq - DVector::from_column_slice(yt);
    h += my.transpose() * &d.kappa * &my;
    f += my.transpose() * &d.kappa * &off;
    // equality x(N) − M_xθ = 0: G w = −s_N
    let g = &s_mats[n] - &mx;
    let mut kkt = DMatrix::zeros(nw + nx, nw + nx);
    kkt.view_mut((0, 0), (nw, nw)).copy_from(&(&h * 2.0));
    kkt.view_mut((0, nw), (nw, nx)).copy_from(&g.transpose());
    kkt.view_mut((nw, 0), (nx, nw)).copy_from(&g);
    let mut rhs = DVector::zeros(nw + nx);
    rhs.rows_mut(0, nw).copy_from(&(-&f * 2.0));
    rhs.rows_mut(nw, nx).copy_from(&(-&s_vecs[n]));
    let sol = kkt.lu().solve(&rhs).expect("KKT solvable");
    sol.rows(0, nw).into_owned()
}

#[test]
fn qp_matches_dense_condensed_formulation() {
    let mut s = testing::parse(DI2);
    // The comparison is of formulations, so solve tightly.
    s.controller.solver.qp_tol = 1e-9;
    let mut ctl = Controller::from_scenario(&s).unwrap();
    let x0 = [0.1, -0.05, 0.0, 0.05];
    let yt = [0.3, 0.2];
    let plan = ctl.solve_single_qp(&x0, &yt).expect("QP solves");
    let w = dense_solution(&ctl, &x0, &yt);
    let d = ctl.design();
    let n = d.horizon * d.nu;
    let mut err: f64 = 0.0;
    for i in 0..n {
        err = err.max((plan.u[i] - w[i]).abs());
    }
    for t in 0..d.ntheta {
        err = err.max((plan.theta[t] - w[n + t]).abs());
    }
    let umax = w.rows(0, n).amax();
    eprintln!("dense vs sparse: max |Δ| = {err:.2e} (max |u| = {umax:.3})");
    assert!(umax < 0.9, "test case must keep the input bounds inactive");
    assert!(err < 1e-6, "max difference {err}");
    // The exact-penalty terminal slack is inactive: x(N) = x_a.
    let c = ctl.cost_of(&plan);
    assert!(!c.slack_active && c.soft < 1e-4, "{c:?}");
}

/// The UAV scenario.
fn uav() -> Scenario {
    testing::load("uav_cluttered.toml")
}

/// The sensed sets the update test steps through: none, one sphere, ten
/// spheres, one box.
fn obstacle_sets() -> Vec<Vec<Obstacle>> {
    vec![
        vec![],
        vec![Obstacle::sphere([-16.0, -11.5, 0.5], 2.0)],
        (0..10)
            .map(|i| Obstacle::sphere([-16.0 + 0.3 * i as f64, -11.0, 1.0], 2.0))
            .collect(),
        vec![Obstacle::oriented_box(
            [-15.0, -12.0, 1.0],
            [0.5, 0.5, 0.5],
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        )],
    ]
}

/// A solver of `backend` built afresh on `qp`, cold, without the structured
/// backend's warm-start machinery.
fn fresh_solver(
    backend: QpBackend,
    qp: &QpData,
    opt: ClarabelOptions,
    qp_max_iter: u32,
) -> Box<dyn QpSolver> {
    match backend {
        QpBackend::Clarabel => Box::new(ClarabelQp::new(qp, opt).unwrap()),
        QpBackend::Structured => Box::new(
            StructuredQp::new(
                qp,
                StructuredOptions {
                    tol: opt.tol,
                    max_iter: qp_max_iter,
                    warm_start: false,
                    formulation: Formulation {
                        riccati: true,
                        active_set: false,
                        reuse_factorisation: false,
                        early_flips: false,
                        partial_refactor: false,
                        separate_steps_above: Formulation::default().separate_steps_above,
                        leave_cap: None,
                    },
                },
            )
            .unwrap(),
        ),
    }
}

/// The largest difference of the decisions (u, θ) of `zf` and `zp`, relative
/// to the largest |(u, θ)| of `zf` (at least 1): slack variables with zero
/// cost may be non-unique, so they are left out.
fn decision_gap(qp: &QpData, zf: &[f64], zp: &[f64]) -> f64 {
    let lay = &qp.layout;
    let mut idx: Vec<usize> = (0..lay.horizon)
        .flat_map(|k| lay.u(k)..lay.u(k) + lay.nu)
        .collect();
    idx.extend(lay.theta_off..lay.theta_off + lay.ntheta);
    let scale = idx.iter().fold(1.0f64, |m, &i| m.max(zf[i].abs()));
    idx.iter()
        .fold(0.0f64, |m, &i| m.max((zf[i] - zp[i]).abs()))
        / scale
}

#[test]
fn update_equals_rebuild_and_pattern_is_fixed() {
    let scenarios = vec![testing::load("ball_plate_t1.toml"), uav()];
    // Each backend against a fresh instance of itself, both started cold (the UAV
    // QP is flat enough in (u, θ) that different interior-point paths end 3e-4
    // apart at equal objectives).
    let mut cases = Vec::new();
    for s in scenarios {
        for backend in [QpBackend::Clarabel, QpBackend::Structured] {
            let mut s = s.clone();
            s.controller.solver.qp_backend = backend;
            s.controller.solver.qp_warm_start = false;
            s.controller.solver.qp_tol = 1e-9;
            cases.push(s);
        }
    }
    for s in cases {
        let backend = s.controller.solver.qp_backend;
        // advanced with the linear prediction, good enough to change the data
        let mut cl = ClosedLoop::on_prediction(&s).unwrap();
        let a0 = cl.ctl.problem().qp.a.clone();
        let p0 = cl.ctl.problem().qp.p.clone();
        let ny = cl.ctl.ny();
        let opt = ClarabelOptions {
            tol: s.controller.solver.qp_tol,
            max_iter: 200,
        };
        for (k, obs) in obstacle_sets().iter().enumerate() {
            let out = cl.control(obs).clone();
            assert_ne!(out.status, Status::SafeStop);
            let qp = &cl.ctl.problem().qp;
            assert_eq!(qp.a.colptr, a0.colptr, "A pattern changed");
            assert_eq!(qp.a.rowval, a0.rowval, "A pattern changed");
            assert_eq!(qp.p, p0, "P changed");
            // Rebuild a fresh solver from the current data and compare.
            let mut fresh = fresh_solver(
                backend,
                qp,
                opt,
                s.controller.solver.qp_max_iter_for(QpBackend::Structured),
            );
            let r = fresh.solve(None);
            assert!(r.status.converged());
            let zf = fresh.solution().to_vec();
            let of = qp.objective(&zf);
            if out.last_qp == Some(QpStatus::NoDescent) {
                // The controller's QP stopped at its value bound (V_N − ½ sqp_tol |V_N|)
                // instead of solving: the fresh solve must confirm that bound.
                let tol = s.controller.solver.sqp_tol * out.cost.abs();
                let v = of + qp.obj_offset;
                eprintln!(
                    "{} {backend:?} set {k}: no descent, optimum {v:.9e} vs V_N {:.9e}",
                    s.name(),
                    out.cost
                );
                assert!(v >= out.cost - tol, "{v} < {} − {tol}", out.cost);
                cl.advance(&out.u);
                continue;
            }
            let zp = cl.ctl.last_qp_solution().to_vec();
            let op = qp.objective(&zp);
            let rel = (of - op).abs() / of.abs().max(1.0);
            let dz = decision_gap(qp, &zf, &zp);
            eprintln!(
                "{} {backend:?} set {k}: objective rel diff {rel:.2e}, max |Δ(u,θ)|/max|(u,θ)| {dz:.2e}, violation {:.1e}/{:.1e}",
                s.name(),
                qp.violation(&zf),
                qp.violation(&zp)
            );
            assert!(rel < 1e-5 && dz < 1e-4);
            cl.advance(&out.u);
            assert_eq!(out.y_a.len(), ny);
        }
    }
}

/// `steps` steps on the nonlinear plant towards `target`: the final state and
/// artificial output; V_N never above the candidate's.
fn closed_loop(s: &Scenario, target: &[f64], steps: usize) -> (Vec<f64>, Vec<f64>) {
    let mut cl = ClosedLoop::on_plant(s).expect("closed loop");
    cl.target = target.to_vec();
    let mut ya = vec![];
    for _ in 0..steps {
        let out = cl.step(&[]);
        assert!(out.cost <= out.cost_candidate);
        ya = out.y_a;
    }
    (cl.x, ya)
}

#[test]
fn theorem_1_reachable_and_unreachable_targets() {
    let s = testing::parse(DI2);
    // (i) reachable: converges to y_t.
    let (x, ya) = closed_loop(&s, &[0.5, -0.5], 150);
    eprintln!("reachable: y = [{:.6}, {:.6}], y_a = {ya:?}", x[0], x[1]);
    assert!((x[0] - 0.5).abs() < 1e-4 && (x[1] + 0.5).abs() < 1e-4);
    // (ii) unreachable (outside λY): converges to argmin over the reachable set of
    // ‖y_a − y_t‖²_κ. Steady outputs are the positions with (x_a, u_a) ∈ λZ, i.e. the box
    // |p_i| ≤ λ·1; κ is diagonal, so the minimiser is the componentwise clamp:
    // y* = (0.5, λ·1) = (0.5, 0.99) for y_t = (0.5, 3).
    let (x, ya) = closed_loop(&s, &[0.5, 3.0], 200);
    eprintln!("unreachable: y = [{:.6}, {:.6}], y_a = {ya:?}", x[0], x[1]);
    assert!(
        (x[0] - 0.5).abs() < 1e-4 && (x[1] - 0.99).abs() < 1e-4,
        "{x:?}"
    );
    assert!((ya[1] - 0.99).abs() < 1e-6);
}

#[test]
fn deadline_with_absurd_budget_falls_back_inside_bounds() {
    let cases = vec![testing::load("ball_plate_t1.toml"), uav()];
    for s in cases {
        let mut ctl = Controller::from_scenario(&s).unwrap();
        let (lo, hi) = s.input_bounds();
        let x = s.plant.x0.clone();
        let target = s.controller.target.clone();
        let check_u = |u: &[f64]| {
            for i in 0..u.len() {
                assert!(u[i] >= lo[i] - 1e-12 && u[i] <= hi[i] + 1e-12, "u = {u:?}");
            }
        };
        // cold, 1 ns
        let out = ctl.step(&x, &[], &target, Duration::from_nanos(1)).clone();
        eprintln!(
            "{}: cold 1 ns budget → {:?} in {:?}",
            s.name(),
            out.status,
            out.solve_time
        );
        assert_eq!(out.status, Status::DeadlineFallback);
        assert_eq!(out.qp_iters, 0);
        check_u(&out.u);
        // a normal step, then 1 ns again: the shifted plan (Lemma 3) is used
        let good = ctl.step(&x, &[], &target, Duration::from_secs(10)).clone();
        assert_ne!(good.status, Status::DeadlineFallback);
        let plan_u1: Vec<f64> = (0..ctl.nu())
            .map(|i| ctl.plan().u[ctl.nu() + i] + ctl.design().u_eq[i])
            .collect();
        let out = ctl.step(&x, &[], &target, Duration::from_nanos(1)).clone();
        assert_eq!(out.status, Status::DeadlineFallback);
        check_u(&out.u);
        for i in 0..ctl.nu() {
            assert!(
                (out.u[i] - plan_u1[i]).abs() < 1e-12,
                "shifted plan expected"
            );
        }
        assert!(out.cost.is_finite());
        // a budget of 30 % of one QP: the callback stops the solver mid-way
        let out = ctl
            .step(&x, &[], &target, good.solve_time.mul_f64(0.3))
            .clone();
        eprintln!(
            "{}: 30% budget → {:?}, {} IPM iterations, {:?}",
            s.name(),
            out.status,
            out.qp_iters,
            out.solve_time
        );
        check_u(&out.u);
        assert!(out.cost <= out.cost_candidate);
    }
}

#[test]
fn non_finite_state_gives_safe_stop_with_steady_input() {
    let s = testing::load("ball_plate_t1.toml");
    let mut ctl = Controller::from_scenario(&s).unwrap();
    let target = s.controller.target.clone();
    let _ = ctl.step(&s.plant.x0, &[], &target, Duration::from_secs(1));
    let mut x = s.plant.x0.clone();
    x[3] = f64::NAN;
    let out = ctl.step(&x, &[], &target, Duration::from_secs(1));
    assert_eq!(out.status, Status::SafeStop);
    // ball-on-plate: every steady input is zero plate acceleration
    assert!(out.u.iter().all(|u| u.abs() < 1e-12));
    let out = ctl.step(
        &s.plant.x0,
        &[],
        &[f64::INFINITY, 0.0],
        Duration::from_secs(1),
    );
    assert_eq!(out.status, Status::SafeStop);
    let out = ctl.step(&s.plant.x0[..3], &[], &target, Duration::from_secs(1));
    assert_eq!(out.status, Status::SafeStop);
}

/// The QP with every quadratically priced penalty slack given back its sign row
/// σ ≥ 0 (the row the formulation drops for ε = 2, because min μσ² s.t. σ ≥ ĝ
/// already gives σ = max(0, ĝ)).
fn with_sign_rows(qp: &QpData) -> QpData {
    use clarabel::algebra::CscMatrix;
    let lay = &qp.layout;
    let mut priced = vec![false; lay.nvar];
    for j in 0..lay.nvar {
        for t in qp.p.colptr[j]..qp.p.colptr[j + 1] {
            if qp.p.rowval[t] == j && qp.p.nzval[t] > 0.0 {
                priced[j] = true;
            }
        }
    }
    let mut slack = vec![false; lay.nvar];
    for k in 0..=lay.horizon + 1 {
        let r = lay.av(k)..lay.av(k) + lay.n_av;
        slack[r.clone()].copy_from_slice(&priced[r]);
    }
    let m0 = qp.b.len();
    let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
    let mut extra = 0;
    for j in 0..lay.nvar {
        for t in qp.a.colptr[j]..qp.a.colptr[j + 1] {
            rowval.push(qp.a.rowval[t]);
            nzval.push(qp.a.nzval[t]);
        }
        if slack[j] {
            rowval.push(m0 + extra);
            nzval.push(-1.0);
            extra += 1;
        }
        colptr.push(rowval.len());
    }
    let mut out = qp.clone();
    out.a = CscMatrix::new(m0 + extra, lay.nvar, colptr, rowval, nzval);
    out.b.extend(std::iter::repeat_n(0.0, extra));
    out
}

/// Solves with Clarabel at 1e-10; returns (objective, solution).
fn clarabel_solve(qp: &QpData) -> (f64, Vec<f64>) {
    let opt = ClarabelOptions {
        tol: 1e-10,
        max_iter: 200,
    };
    let mut s = ClarabelQp::new(qp, opt).expect("clarabel");
    let out = s.solve(None);
    assert!(out.status.converged(), "{:?}", out.status);
    let z = s.solution().to_vec();
    let mut obj = 0.0;
    for j in 0..qp.layout.nvar {
        obj += qp.q[j] * z[j];
        for t in qp.p.colptr[j]..qp.p.colptr[j + 1] {
            let i = qp.p.rowval[t];
            let v = qp.p.nzval[t] * z[i] * z[j];
            obj += if i == j { 0.5 * v } else { v };
        }
    }
    (obj, z)
}

/// Dropping the sign rows of the quadratic penalty slacks changes nothing: on QPs of
/// closed loops with active penalties (UAV with spheres ahead, the ball-on-plate's
/// keep-in ellipses), the QP with the rows added back has the same optimum and the
/// same (x, u, θ), and the slacks of the reduced QP come out non-negative.
/// The QP `qp` of step `k` and the same QP with its sign rows restored have
/// the same optimum and the same (x, u, θ), and the reduced QP's slacks are
/// non-negative; returns whether a penalty slack is active.
fn sign_rows_are_redundant_in(name: &str, k: usize, qp: &QpData) -> bool {
    let full = with_sign_rows(qp);
    assert!(full.b.len() > qp.b.len(), "{name}: no priced slack");
    let (o1, z1) = clarabel_solve(qp);
    let (o2, z2) = clarabel_solve(&full);
    let scale = 1.0 + o1.abs().max(o2.abs()) + qp.obj_offset.abs();
    assert!(
        (o1 - o2).abs() <= 1e-7 * scale,
        "{name} step {k}: objective {o1} vs {o2}"
    );
    let lay = &qp.layout;
    let mut max_slack: f64 = 0.0;
    for j in 0..lay.theta_off + lay.ntheta {
        let in_av = (0..=lay.horizon + 1).any(|p| j >= lay.av(p) && j < lay.av(p) + lay.n_av);
        if in_av {
            max_slack = max_slack.max(z1[j]);
            assert!(z1[j] >= -1e-7, "{name} step {k}: slack {j} = {}", z1[j]);
        } else {
            // Loose: the UAV's cost is ~1e6 with input weights of 0.1, so a
            // 1e-10 relative optimum fixes z only to ~1e-4. Equality of the
            // optima plus feasibility of z1 for the full QP (its slacks are
            // ≥ 0) is the exact argument; this catches gross differences.
            assert!(
                (z1[j] - z2[j]).abs() <= 1e-3 * (1.0 + z2[j].abs()),
                "{name} step {k}: z[{j}] {} vs {}",
                z1[j],
                z2[j]
            );
        }
    }
    max_slack > 1e-6
}

/// Dropping the sign rows of the quadratic penalty slacks changes nothing: on QPs of
/// closed loops with active penalties (UAV with spheres ahead, the ball-on-plate's
/// keep-in ellipses), the QP with the rows added back has the same optimum and the
/// same (x, u, θ), and the slacks of the reduced QP come out non-negative.
#[test]
fn dropped_sign_rows_are_redundant() {
    let cases = [
        ("ball_plate_t1.toml", 0usize, 30usize),
        ("uav_cluttered.toml", 8, 40),
    ];
    let (mut checked, mut active) = (0, 0);
    for (name, spheres, steps) in cases {
        let s = testing::load(name);
        let mut cl = ClosedLoop::on_prediction(&s)
            .expect("controller")
            .with_budget(Duration::from_secs(5));
        for k in 0..steps {
            let obs = if spheres > 0 {
                spheres_ahead(spheres, &cl.x, &cl.target)
            } else {
                Vec::new()
            };
            let u = cl.control(&obs).u.clone();
            if k % 5 == 4 {
                let qp = cl.ctl.problem().qp.clone();
                checked += 1;
                active += usize::from(sign_rows_are_redundant_in(name, k, &qp));
            }
            cl.advance(&u);
        }
    }
    assert!(
        checked >= 6 && active >= 1,
        "{checked} QPs, {active} with a penalty"
    );
}

/// A QP cut short (deadline or iteration cap) hands on an unconverged iterate,
/// whose plan replaces the current one only if it lowers V_N without raising
/// the avoidance cost. On the UAV take-off towards two spheres at N = 150 (the
/// horizon whose plans reach them) with every QP capped at 16 interior-point
/// iterations (Clarabel with `qp_max_iter = 16`: the QPs end `MaxIterations`),
/// trials that would have gone deeper into the spheres occur and are refused,
/// and no step ends with a plan whose avoidance cost exceeds its candidate's,
/// while the capped QPs still improve plans.
#[test]
fn unconverged_plans_never_raise_the_avoidance_cost() {
    let mut s = uav();
    s.controller.horizon = 150;
    s.controller.solver.qp_backend = QpBackend::Clarabel;
    s.controller.solver.qp_max_iter = Some(16);
    s.validate().unwrap();
    let mut cl = ClosedLoop::on_prediction(&s)
        .unwrap()
        .with_budget(Duration::from_secs(30));
    let (mut refused, mut unconverged, mut moved) = (0, 0, 0);
    for _ in 0..40 {
        let obs = spheres_ahead(2, &cl.x, &cl.target);
        let out = cl.step(&obs);
        assert!(out.cost <= out.cost_candidate);
        assert!(
            out.cost_avoid <= out.cost_candidate_avoid,
            "{:?}: avoidance cost {} above the candidate's {}",
            out.last_qp,
            out.cost_avoid,
            out.cost_candidate_avoid
        );
        refused += out.refused_trials;
        unconverged += usize::from(matches!(out.last_qp, Some(QpStatus::MaxIterations)));
        moved += usize::from(out.cost < out.cost_candidate);
    }
    eprintln!("{refused} trials refused, {unconverged} steps ending unconverged, {moved} moved");
    assert!(refused > 0, "no trial went deeper: the test shows nothing");
    assert!(unconverged > 0 && moved > 0);
}
