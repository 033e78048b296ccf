//! Offset-free tracking with the disturbance estimator (the Theorem-1 analogue):
//! a constant disturbance unknown to the controller is estimated and rejected.
//!
//! The linear example has an analytic answer: x⁺ = ½x + u + d, y = x, |u_i| ≤ 1,
//! B_d = I. Its disturbed steady states are u = ½x − d, and the minimum-norm
//! particular solution of (A − I)x_s + u_s = −d is (x_s, u_s) = (0.4 d, −0.8 d), so
//! λZ_s about it bounds u_a,i to [(1−λ)u_s,i − λ, (1−λ)u_s,i + λ] and y_a,i = 2(u_a,i + d_i).

use std::time::Duration;

use controller::Controller;
use controller::testing::{self, plant};
use rand::{Rng, SeedableRng};

const LINEAR: &str = r#"
[run]
duration_s = 10.0
[plant]
model = "linear"
x0 = [0.0, 0.0]
[plant.linear]
a = [[0.5, 0.0], [0.0, 0.5]]
b = [[1.0, 0.0], [0.0, 1.0]]
c = [[1.0, 0.0], [0.0, 1.0]]
time = "discrete"
u_min = [-1.0, -1.0]
u_max = [1.0, 1.0]
[controller]
ts = 0.1
horizon = 5
q = [1.0, 1.0]
r = [0.1, 0.1]
kappa = [100.0, 100.0]
lambda = 0.99
target = [0.5, 0.3]
[controller.estimator]
kind = "kalman"
bd = [[1.0, 0.0], [0.0, 1.0]]
"#;

const LAMBDA: f64 = 0.99;

/// Runs the linear example against the true disturbance `d` for `steps` samples;
/// returns the last outcome's y_a, the plant's output and the estimate d̂.
fn run_linear(d: [f64; 2], target: [f64; 2], steps: usize) -> ([f64; 2], [f64; 2], Vec<f64>) {
    let s = testing::parse(LINEAR);
    let mut ctl = Controller::from_scenario(&s).expect("design");
    let mut x = [0.0, 0.0];
    let mut ya = [0.0; 2];
    for _ in 0..steps {
        let out = ctl.step(&x, &[], &target, Duration::from_secs(5));
        ya.copy_from_slice(&out.y_a);
        let u = [out.u[0], out.u[1]];
        assert!(
            u.iter().all(|v| v.abs() <= 1.0 + 1e-9),
            "input within bounds: {u:?}"
        );
        x = [0.5 * x[0] + u[0] + d[0], 0.5 * x[1] + u[1] + d[1]];
    }
    let dh = ctl.estimate().expect("estimate")[2..].to_vec();
    (ya, x, dh)
}

/// A reachable disturbed target: the plant output converges to y_t, zero offset,
/// and d̂ to d.
#[test]
fn estimator_linear_reachable_target_has_zero_offset() {
    let d = [0.2, -0.1];
    let target = [0.5, 0.3];
    let (ya, y, dh) = run_linear(d, target, 150);
    for i in 0..2 {
        assert!(
            (y[i] - target[i]).abs() < 1e-6,
            "y = {y:?}, target {target:?}"
        );
        assert!((ya[i] - target[i]).abs() < 1e-6, "y_a = {ya:?}");
        assert!((dh[i] - d[i]).abs() < 1e-6, "d̂ = {dh:?}, d = {d:?}");
    }
}

/// Without the estimator the same disturbance leaves an offset (the test above is
/// not trivially passed).
#[test]
fn estimator_off_leaves_an_offset() {
    let text = LINEAR.replace("kind = \"kalman\"", "kind = \"none\"");
    let s = testing::parse(&text);
    let mut ctl = Controller::from_scenario(&s).expect("design");
    let (d, target) = ([0.2, -0.1], [0.5, 0.3]);
    let mut x = [0.0, 0.0];
    for _ in 0..150 {
        let out = ctl.step(&x, &[], &target, Duration::from_secs(5));
        x = [0.5 * x[0] + out.u[0] + d[0], 0.5 * x[1] + out.u[1] + d[1]];
    }
    assert!((x[0] - target[0]).abs() > 1e-2, "offset expected: {x:?}");
}

/// An unreachable target: y_a converges to the minimiser of V_of over the disturbed
/// reachable set (analytic, see the module docs) and the plant output to y_a.
#[test]
fn estimator_linear_unreachable_target_converges_to_the_disturbed_optimum() {
    let d = [0.2, -0.1];
    let target = [3.0, 0.0];
    let (ya, y, _) = run_linear(d, target, 200);
    let us1 = -0.8 * d[0];
    let ua1 = (1.0 - LAMBDA) * us1 + LAMBDA;
    let expect = [2.0 * (ua1 + d[0]), 0.0];
    for i in 0..2 {
        assert!(
            (ya[i] - expect[i]).abs() < 1e-5,
            "y_a = {ya:?}, expected {expect:?}"
        );
        assert!(
            (y[i] - expect[i]).abs() < 1e-5,
            "y = {y:?}, expected {expect:?}"
        );
    }
}

/// Random constant disturbances (the rank condition holds for every d, B_d = I)
/// are rejected on the linear model: zero offset at a reachable target.
#[test]
fn estimator_linear_random_disturbances_rejected() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for _ in 0..4 {
        let d = [rng.gen_range(-0.3..0.3), rng.gen_range(-0.3..0.3)];
        let target = [rng.gen_range(-0.8..0.8), rng.gen_range(-0.8..0.8)];
        let (_, y, _) = run_linear(d, target, 150);
        for i in 0..2 {
            assert!(
                (y[i] - target[i]).abs() < 1e-6,
                "d = {d:?}: y = {y:?}, target {target:?}"
            );
        }
    }
}

/// Random constant accelerations on the ball (the model's default B_d) are rejected
/// on the nonlinear ball-on-plate: the ball ends at the target.
#[test]
fn estimator_ball_plate_random_wind_rejected() {
    let text = std::fs::read_to_string(testing::scenario_path("ball_plate_t1.toml")).unwrap();
    let text = format!("{text}\n[controller.estimator]\nkind = \"kalman\"\n");
    let s = testing::parse(&text);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for _ in 0..2 {
        let wind = [rng.gen_range(-0.05..0.05), rng.gen_range(-0.05..0.05)];
        let mut model = plant::build_model(&s.plant, false).unwrap();
        model.set_disturbance(&wind).unwrap();
        let mut ctl = Controller::from_scenario(&s).expect("design");
        let mut x = s.plant.x0.clone();
        let h = s.controller.ts / f64::from(s.plant.substeps);
        let steps = (30.0 / s.controller.ts) as usize;
        for _ in 0..steps {
            let u = ctl
                .step(&x, &[], &s.controller.target, Duration::from_secs(5))
                .u
                .clone();
            for _ in 0..s.plant.substeps {
                plant::rk4(model.as_ref(), &mut x, &u, h);
            }
        }
        let t = &s.controller.target;
        let err = ((x[0] - t[0]).powi(2) + (x[1] - t[1]).powi(2)).sqrt();
        assert!(err < 1e-3, "wind {wind:?}: final error {err:.3e}");
        let dh = &ctl.estimate().unwrap()[8..];
        for i in 0..2 {
            assert!((dh[i] - wind[i]).abs() < 2e-3, "d̂ = {dh:?}, wind {wind:?}");
        }
    }
}

/// A user B_d of a built-in model whose disturbances cannot be told apart is refused
/// by the design (what `--check` runs), naming the key.
#[test]
fn estimator_undetectable_bd_is_refused_naming_the_key() {
    let text = std::fs::read_to_string(testing::scenario_path("ball_plate_t1.toml")).unwrap();
    let rows: Vec<String> = (0..8)
        .map(|i| {
            if i == 4 {
                "[1.0, 1.0]".into()
            } else {
                "[0.0, 0.0]".into()
            }
        })
        .collect();
    let text = format!(
        "{text}\n[controller.estimator]\nkind = \"kalman\"\nbd = [{}]\n",
        rows.join(", ")
    );
    let s = testing::parse(&text);
    let err = Controller::from_scenario(&s).err().expect("refused");
    assert!(err.to_string().contains("controller.estimator.bd"), "{err}");
}

/// The estimate is reset on request (a plant restart): the next step starts the
/// filter afresh with d̂ = 0.
#[test]
fn estimator_reset_forgets_the_disturbance() {
    let s = testing::parse(LINEAR);
    let mut ctl = Controller::from_scenario(&s).expect("design");
    let mut x = [0.0, 0.0];
    for _ in 0..50 {
        let out = ctl.step(&x, &[], &[0.5, 0.3], Duration::from_secs(5));
        x = [0.5 * x[0] + out.u[0] + 0.2, 0.5 * x[1] + out.u[1]];
    }
    assert!(ctl.estimate().unwrap()[2] > 0.1);
    ctl.reset_estimate();
    assert!(ctl.estimate().is_none());
    ctl.step(&x, &[], &[0.5, 0.3], Duration::from_secs(5));
    assert_eq!(&ctl.estimate().unwrap()[2..], &[0.0, 0.0]);
}

/// A non-finite state is not hidden behind the last estimate: the step stops safely.
#[test]
fn estimator_non_finite_state_stops_safely() {
    let s = testing::parse(LINEAR);
    let mut ctl = Controller::from_scenario(&s).expect("design");
    ctl.step(&[0.1, 0.0], &[], &[0.5, 0.3], Duration::from_secs(5));
    let out = ctl.step(&[f64::NAN, 0.0], &[], &[0.5, 0.3], Duration::from_secs(5));
    assert_eq!(out.status, controller::Status::SafeStop);
}
