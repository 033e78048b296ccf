//! Offline design: discretisation, DARE against an independent scipy fixture,
//! Jacobians against finite differences, and the design checks with clear errors.

use common::scenario::{Discretization, Scenario};
use controller::design::{Design, discretize};
use controller::testing;
use controller::{DesignError, check_scenario};
use nalgebra::DMatrix;

fn fixture() -> serde_json::Value {
    let p =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ball_plate_lqr.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn mat(v: &serde_json::Value) -> DMatrix<f64> {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

fn rel(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).norm() / b.norm().max(1e-300)
}

#[test]
fn zoh_and_dare_match_scipy_fixture() {
    let s = testing::load("ball_plate_t1.toml");
    let d = Design::from_scenario(&s).unwrap();
    let f = fixture();
    assert!(
        rel(&d.a, &mat(&f["A"])) < 1e-12,
        "A {}",
        rel(&d.a, &mat(&f["A"]))
    );
    assert!(rel(&d.b, &mat(&f["B"])) < 1e-12, "B");
    assert!(d.dare_residual < 1e-9, "residual {}", d.dare_residual);
    let ep = rel(&d.p_lqr, &mat(&f["P"]));
    let ek = rel(&d.k, &mat(&f["K"]));
    eprintln!(
        "P rel err {ep:.2e}, K rel err {ek:.2e}, DARE residual {:.2e}",
        d.dare_residual
    );
    assert!(ep < 1e-8 && ek < 1e-8);
    // Steady states of the ball on the plate: any position, zero angles/velocities/inputs.
    assert_eq!(d.ntheta, 2);
    let res = (&d.a - DMatrix::identity(8, 8)) * &d.m_x + &d.b * &d.m_u;
    assert!(res.norm() < 1e-12);
    assert!(d.m_u.norm() < 1e-12);
}

#[test]
fn euler_is_first_order_and_differs_from_zoh() {
    let ac = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
    let bc = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
    let (ae, be) = discretize(&ac, &bc, 0.25, Discretization::Euler);
    let (az, bz) = discretize(&ac, &bc, 0.25, Discretization::Zoh);
    // Double integrator: exact ZOH is [[1, T], [0, 1]], [T²/2, T].
    assert!((az[(0, 1)] - 0.25).abs() < 1e-14 && (bz[(0, 0)] - 0.03125).abs() < 1e-14);
    assert!((bz[(1, 0)] - 0.25).abs() < 1e-14);
    assert!(
        (ae[(0, 1)] - 0.25).abs() < 1e-14 && be[(0, 0)] == 0.0 && (be[(1, 0)] - 0.25).abs() < 1e-14
    );
}

#[test]
fn analytic_jacobians_match_finite_differences() {
    for name in ["ball_plate_t1.toml", "uav_cluttered.toml"] {
        let s = testing::load(name);
        let m = testing::build_model(&s.plant, true)
            .unwrap_or_else(|e| panic!("{name}: the prediction model builds: {e}"));
        let (nx, nu) = (m.nx(), m.nu());
        let (xe, ue) = m.equilibrium();
        // a non-trivial point near the equilibrium
        let x: Vec<f64> = (0..nx)
            .map(|i| xe[i] + 0.05 * ((i as f64) * 0.7).sin())
            .collect();
        let u: Vec<f64> = (0..nu).map(|i| ue[i] + 0.01 * (i as f64 + 1.0)).collect();
        let mut a = vec![0.0; nx * nx];
        let mut b = vec![0.0; nx * nu];
        m.jacobians(&x, &u, &mut a, &mut b);
        let h = 1e-6;
        let mut fp = vec![0.0; nx];
        let mut fm = vec![0.0; nx];
        let mut err: f64 = 0.0;
        for j in 0..nx + nu {
            let (mut xp, mut xm, mut up, mut um) = (x.clone(), x.clone(), u.clone(), u.clone());
            if j < nx {
                xp[j] += h;
                xm[j] -= h;
            } else {
                up[j - nx] += h;
                um[j - nx] -= h;
            }
            m.f(&xp, &up, &mut fp);
            m.f(&xm, &um, &mut fm);
            for i in 0..nx {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                let an = if j < nx {
                    a[i * nx + j]
                } else {
                    b[i * nu + j - nx]
                };
                err = err.max((fd - an).abs() / (1.0 + an.abs()));
            }
        }
        eprintln!("{name}: max Jacobian FD error {err:.2e}");
        assert!(err < 1e-6, "{name}: {err}");
    }
}

#[test]
fn rank_condition_failure_is_named() {
    let text =
        std::fs::read_to_string(testing::scenario_path("fixtures/invalid-rank.toml")).unwrap();
    let s = testing::parse_unvalidated(&text);
    match Controller_from(&s) {
        Err(DesignError::RankCondition { rank, needed }) => assert!(rank < needed),
        other => panic!("expected RankCondition, got {other:?}"),
    }
}

#[allow(non_snake_case)]
fn Controller_from(s: &Scenario) -> Result<controller::DesignReport, DesignError> {
    check_scenario(s)
}

const UNCONTROLLABLE: &str = r#"
[run]
duration_s = 1.0
[plant]
model = "linear"
x0 = [0.0, 0.0]
[plant.linear]
a = [[0.5, 0.0], [0.0, 0.9]]
b = [[1.0], [0.0]]
c = [[1.0, 0.0]]
time = "discrete"
u_min = [-1.0]
u_max = [1.0]
[controller]
ts = 0.1
horizon = 5
q = [1.0, 1.0]
r = [1.0]
kappa = [10.0]
lambda = 0.99
target = [0.1]
"#;

#[test]
fn uncontrollable_is_named() {
    let s = testing::parse_unvalidated(UNCONTROLLABLE);
    match check_scenario(&s) {
        Err(DesignError::Uncontrollable { rank, nx }) => assert_eq!((rank, nx), (1, 2)),
        other => panic!("expected Uncontrollable, got {other:?}"),
    }
}

#[test]
fn short_horizon_fails_remark_1() {
    let mut s = testing::load("ball_plate_t1.toml");
    s.controller.horizon = 3; // 2 inputs × 3 steps < 8 states
    match check_scenario(&s) {
        Err(DesignError::NotNStepControllable {
            rank,
            nx: 8,
            horizon: 3,
        }) => assert!(rank < 8),
        other => panic!("expected NotNStepControllable, got {other:?}"),
    }
}

#[test]
fn check_reports_sizes() {
    let s = testing::load("ball_plate_t1.toml");
    let r = check_scenario(&s).unwrap();
    eprintln!("{r}");
    assert_eq!(r.dims, (8, 2, 2));
    assert_eq!(r.horizon, 8);
    assert_eq!(r.ntheta, 2);
    assert_eq!(r.rank6, 10);
    assert!(r.n_var > 0 && r.n_eq == 9 * 8);
    let r = check_scenario(&testing::load("uav_cluttered.toml")).expect("the UAV scenario designs");
    eprintln!("UAV: {r}");
    assert_eq!(r.dims, (12, 4, 4));
    assert_eq!(r.ntheta, 4);
}
