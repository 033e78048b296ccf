//! Model tests: Jacobians against central finite differences, and physics checks
//! against independent closed-form expectations.

use common::scenario::{BallPlateParams, LinearParams, QuadrotorParams, TimeDomain};
use nalgebra::{Matrix3, Vector3};
use plant_sim::model::{BallPlate, Linear, Model, Quadrotor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Central finite-difference Jacobians of f and h.
fn fd_jacobians(m: &dyn Model, x: &[f64], u: &[f64]) -> [Vec<f64>; 4] {
    let (nx, nu, ny) = (m.nx(), m.nu(), m.ny());
    let mut a = vec![0.0; nx * nx];
    let mut b = vec![0.0; nx * nu];
    let mut c = vec![0.0; ny * nx];
    let mut d = vec![0.0; ny * nu];
    let (mut fp, mut fm) = (vec![0.0; nx], vec![0.0; nx]);
    let (mut yp, mut ym) = (vec![0.0; ny], vec![0.0; ny]);
    for j in 0..nx + nu {
        let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
        let (mut up, mut um) = (u.to_vec(), u.to_vec());
        let base = if j < nx { x[j] } else { u[j - nx] };
        let h = 1e-6 * base.abs().max(1.0);
        if j < nx {
            xp[j] += h;
            xm[j] -= h;
        } else {
            up[j - nx] += h;
            um[j - nx] -= h;
        }
        m.f(&xp, &up, &mut fp);
        m.f(&xm, &um, &mut fm);
        m.output(&xp, &up, &mut yp);
        m.output(&xm, &um, &mut ym);
        for i in 0..nx {
            let g = (fp[i] - fm[i]) / (2.0 * h);
            if j < nx {
                a[i * nx + j] = g;
            } else {
                b[i * nu + j - nx] = g;
            }
        }
        for i in 0..ny {
            let g = (yp[i] - ym[i]) / (2.0 * h);
            if j < nx {
                c[i * nx + j] = g;
            } else {
                d[i * nu + j - nx] = g;
            }
        }
    }
    [a, b, c, d]
}

fn check_jacobians(name: &str, m: &dyn Model, x: &[f64], u: &[f64]) {
    let (nx, nu, ny) = (m.nx(), m.nu(), m.ny());
    let mut a = vec![f64::NAN; nx * nx];
    let mut b = vec![f64::NAN; nx * nu];
    let mut c = vec![f64::NAN; ny * nx];
    let mut d = vec![f64::NAN; ny * nu];
    m.jacobians(x, u, &mut a, &mut b);
    m.output_jacobians(x, u, &mut c, &mut d);
    let fd = fd_jacobians(m, x, u);
    for (label, an, num) in [
        ("A", &a, &fd[0]),
        ("B", &b, &fd[1]),
        ("C", &c, &fd[2]),
        ("D", &d, &fd[3]),
    ] {
        for (k, (p, q)) in an.iter().zip(num.iter()).enumerate() {
            let tol = 1e-6 * (1.0 + q.abs());
            assert!(
                (p - q).abs() <= tol,
                "{name}: {label}[{k}] analytic {p} vs finite difference {q} at x={x:?} u={u:?}"
            );
        }
    }
}

fn random_quad_point(rng: &mut ChaCha8Rng) -> (Vec<f64>, Vec<f64>) {
    let mut x = vec![0.0; 12];
    for i in 0..3 {
        x[i] = rng.gen_range(-5.0..5.0);
        x[3 + i] = rng.gen_range(-1.0..1.0);
        x[6 + i] = rng.gen_range(-3.0..3.0);
        x[9 + i] = rng.gen_range(-2.0..2.0);
    }
    let u = (0..4).map(|_| rng.gen_range(0.0..12.0)).collect();
    (x, u)
}

fn linear_example() -> Linear {
    Linear::from_config(&LinearParams {
        a: vec![vec![0.0, 1.0], vec![-2.0, -0.3]],
        b: vec![vec![0.0], vec![1.0]],
        c: vec![vec![1.0, 0.0]],
        d: Some(vec![vec![0.5]]),
        time: TimeDomain::Continuous,
        u_min: None,
        u_max: None,
    })
}

#[test]
fn jacobians_match_central_differences_at_random_points() {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let ball = BallPlate::new(BallPlateParams::default());
    let quad_pred = Quadrotor::prediction(QuadrotorParams::default());
    let mut quad_sim = Quadrotor::new(QuadrotorParams {
        r_g: [0.01, -0.02, -0.03],
        ..QuadrotorParams::default()
    });
    quad_sim.set_disturbance(&[0.7, -0.4, 0.2]).unwrap();
    let lin = linear_example();
    for _ in 0..25 {
        let xb: Vec<f64> = (0..8).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let ub: Vec<f64> = (0..2).map(|_| rng.gen_range(-0.2..0.2)).collect();
        check_jacobians("ball_plate", &ball, &xb, &ub);
        let (xq, uq) = random_quad_point(&mut rng);
        check_jacobians("quadrotor (prediction, r_G = 0)", &quad_pred, &xq, &uq);
        check_jacobians("quadrotor (simulation, r_G ≠ 0, wind)", &quad_sim, &xq, &uq);
        let xl: Vec<f64> = (0..2).map(|_| rng.gen_range(-3.0..3.0)).collect();
        check_jacobians("linear", &lin, &xl, &[rng.gen_range(-1.0..1.0)]);
    }
}

#[test]
fn ball_plate_acceleration_at_fixed_tilt_from_rest() {
    let p = BallPlateParams::default();
    let ball = BallPlate::new(p);
    for (t1, t2) in [(0.1, -0.05), (-0.3, 0.2), (0.0, 0.01)] {
        let x = [0.4, -0.7, t1, t2, 0.0, 0.0, 0.0, 0.0];
        let mut dx = [0.0; 8];
        ball.f(&x, &[0.0, 0.0], &mut dx);
        // Independent expectation: p̈ = m g sin θ / (m + I_b/r²) (rolling without slipping).
        let denom = p.m + p.ib / (p.r * p.r);
        assert!((dx[4] - p.m * p.g * f64::sin(t1) / denom).abs() < 1e-14);
        assert!((dx[5] - p.m * p.g * f64::sin(t2) / denom).abs() < 1e-14);
        assert_eq!(&dx[..4], &[0.0; 4]);
        assert_eq!(&dx[6..], &[0.0; 2]);
    }
    // m = 0.05, I_b/r² = 0.025 → the rolling gain is exactly 2/3.
    assert!((ball.gain() - 2.0 / 3.0).abs() < 1e-15);
}

#[test]
fn quadrotor_stays_at_rest_in_hover() {
    let p = QuadrotorParams::default();
    let q = Quadrotor::prediction(p);
    let hover = vec![p.m * p.g / 4.0; 4];
    assert!((hover[0] - 5.4936).abs() < 1e-3, "hover ≈ 5.49 N per rotor");
    let (xe, ue) = q.equilibrium();
    assert_eq!(ue, hover);
    let mut dx = [1.0; 12];
    q.f(&xe, &ue, &mut dx);
    assert!(dx.iter().all(|v| v.abs() < 1e-12), "{dx:?}");
    // Anywhere, any heading: still at rest.
    let mut x = [0.0; 12];
    x[..3].copy_from_slice(&[3.0, -2.0, 7.5]);
    x[5] = 1.2;
    q.f(&x, &hover, &mut dx);
    assert!(dx.iter().all(|v| v.abs() < 1e-12), "{dx:?}");
    // The simulation model with a lateral r_G hovers level with the documented thrust split.
    let qs = Quadrotor::new(QuadrotorParams {
        r_g: [0.02, -0.01, -0.03],
        ..p
    });
    let (xe, ue) = qs.equilibrium();
    qs.f(&xe, &ue, &mut dx);
    assert!(dx.iter().all(|v| v.abs() < 1e-12), "{dx:?}");
    assert!((ue.iter().sum::<f64>() - p.m * p.g).abs() < 1e-12);
}

#[test]
fn quadrotor_falls_freely_with_zero_thrust() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for r_g in [[0.0; 3], [0.0, 0.0, -0.03], [0.02, -0.015, -0.04]] {
        let q = Quadrotor::new(QuadrotorParams {
            r_g,
            ..QuadrotorParams::default()
        });
        for _ in 0..5 {
            let mut x = [0.0; 12];
            for i in 0..6 {
                x[i] = rng.gen_range(-1.0..1.0);
            }
            for i in 6..9 {
                x[i] = rng.gen_range(-2.0..2.0);
            }
            let mut dx = [0.0; 12];
            q.f(&x, &[0.0; 4], &mut dx);
            // Gravity acts at the centre of mass: no torque, pure free fall at g.
            let expect = [0.0, 0.0, -9.81, 0.0, 0.0, 0.0];
            for i in 0..6 {
                assert!((dx[6 + i] - expect[i]).abs() < 1e-12, "r_g {r_g:?}: {dx:?}");
            }
            assert_eq!(&dx[..3], &x[6..9]);
        }
    }
}

#[test]
fn quadrotor_torque_signs() {
    let p = QuadrotorParams::default();
    let q = Quadrotor::prediction(p);
    let h = p.m * p.g / 4.0;
    let d = 0.5;
    let x = [0.0; 12];
    let mut dx = [0.0; 12];
    // f2 > f4 → positive roll acceleration φ̈ = l·2d/Ixx.
    q.f(&x, &[h, h + d, h, h - d], &mut dx);
    assert!(dx[9] > 0.0 && (dx[9] - p.l * 2.0 * d / p.ixx).abs() < 1e-12);
    assert!(dx[10].abs() < 1e-12 && dx[11].abs() < 1e-12 && dx[8].abs() < 1e-12);
    // f3 > f1 → positive pitch θ̈ = l·2d/Iyy.
    q.f(&x, &[h - d, h, h + d, h], &mut dx);
    assert!(dx[10] > 0.0 && (dx[10] - p.l * 2.0 * d / p.iyy).abs() < 1e-12);
    assert!(dx[9].abs() < 1e-12 && dx[11].abs() < 1e-12);
    // f1 + f3 > f2 + f4 → positive yaw ψ̈ = k_τ·4d/Izz, no net thrust change.
    q.f(&x, &[h + d, h - d, h + d, h - d], &mut dx);
    assert!(dx[11] > 0.0 && (dx[11] - p.k_tau * 4.0 * d / p.izz).abs() < 1e-12);
    assert!(dx[9].abs() < 1e-12 && dx[10].abs() < 1e-12 && dx[8].abs() < 1e-12);
    // Positive pitch tilts the thrust towards +x, positive roll towards −y (R = Rz Ry Rx).
    let mut xt = [0.0; 12];
    xt[4] = 0.1;
    q.f(&xt, &[h; 4], &mut dx);
    assert!(dx[6] > 0.0 && dx[7].abs() < 1e-12);
    xt[4] = 0.0;
    xt[3] = 0.1;
    q.f(&xt, &[h; 4], &mut dx);
    assert!(dx[7] < 0.0 && dx[6].abs() < 1e-12);
}

#[test]
fn quadrotor_prediction_linearisation_at_hover() {
    let p = QuadrotorParams::default();
    let q = Quadrotor::prediction(p);
    let (xe, ue) = q.equilibrium();
    let mut a = vec![0.0; 144];
    let mut b = vec![0.0; 48];
    q.jacobians(&xe, &ue, &mut a, &mut b);
    let at = |i: usize, j: usize| a[i * 12 + j];
    // ẍ = g θ, ÿ = −g φ (small angles), z̈ = Σδf/m.
    assert!((at(6, 4) - p.g).abs() < 1e-12);
    assert!((at(7, 3) + p.g).abs() < 1e-12);
    for j in 0..4 {
        assert!((b[8 * 4 + j] - 1.0 / p.m).abs() < 1e-12);
    }
    assert!((b[9 * 4 + 1] - p.l / p.ixx).abs() < 1e-12);
    assert!((b[10 * 4 + 0] + p.l / p.iyy).abs() < 1e-12);
    assert!((b[11 * 4 + 2] - p.k_tau / p.izz).abs() < 1e-12);
    let nonzero = a.iter().filter(|v| v.abs() > 1e-12).count();
    assert_eq!(
        nonzero,
        6 + 2,
        "only the kinematic identity and the two gravity-tilt terms"
    );
}

/// Linear momentum p = m v_G and angular momentum about the CoM H_G = R I_G ω,
/// an independent formulation (about G, with I_G) of the equations the model writes about O.
fn momenta(q: &Quadrotor, x: &[f64]) -> (Vector3<f64>, Vector3<f64>) {
    let r = Vector3::from(q.p.r_g);
    let rot = Quadrotor::rotation(&x[3..6]);
    let w = Quadrotor::body_rate(&x[3..6], &x[9..12]);
    let v_o = Vector3::new(x[6], x[7], x[8]);
    let p = q.p.m * (v_o + rot * w.cross(&r));
    let h = rot * (q.inertia_cm() * w);
    (p, h)
}

#[test]
fn quadrotor_momentum_balances_with_offset_cm_along_random_trajectory() {
    let params = QuadrotorParams {
        r_g: [0.015, -0.01, -0.03],
        ..QuadrotorParams::default()
    };
    let mut q = Quadrotor::new(params);
    let wind = Vector3::new(0.8, -0.5, 0.3);
    q.set_disturbance(wind.as_slice()).unwrap();
    // Parallel-axis theorem sanity: I_O − I_G = m(|r|² I − r rᵀ).
    let r = Vector3::from(params.r_g);
    let shift = q.inertia_origin() - q.inertia_cm();
    let expect = params.m * (r.norm_squared() * Matrix3::identity() - r * r.transpose());
    assert!((shift - expect).abs().max() < 1e-15);

    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut x = vec![0.0; 12];
    x[9] = 0.3;
    x[10] = -0.2;
    x[11] = 0.5;
    let h = 1e-3;
    let (mut k1, mut k2, mut k3, mut k4) =
        (vec![0.0; 12], vec![0.0; 12], vec![0.0; 12], vec![0.0; 12]);
    let mut tmp = vec![0.0; 12];
    let mut checked = 0;
    for seg in 0..20 {
        let u: Vec<f64> = (0..4).map(|_| rng.gen_range(4.0..7.0)).collect();
        // Check the balances at this point: d/dt along ẋ = f(x,u) by a central
        // directional difference, against the external forces / torques about G.
        let mut f = vec![0.0; 12];
        q.f(&x, &u, &mut f);
        let eps = 1e-6;
        let xp: Vec<f64> = x.iter().zip(&f).map(|(a, b)| a + eps * b).collect();
        let xm: Vec<f64> = x.iter().zip(&f).map(|(a, b)| a - eps * b).collect();
        let (pp, hp) = momenta(&q, &xp);
        let (pm, hm) = momenta(&q, &xm);
        let dp = (pp - pm) / (2.0 * eps);
        let dh = (hp - hm) / (2.0 * eps);
        let rot = Quadrotor::rotation(&x[3..6]);
        let thrust: f64 = u.iter().sum();
        let force = rot * Vector3::new(0.0, 0.0, thrust)
            - Vector3::new(0.0, 0.0, params.m * params.g)
            + wind;
        // Thrust acts at the rotors (plane through O), gravity and wind at G:
        // torque about G = τ_rotors(about O) − r_G × thrust (body), expressed in the world.
        let tau_g = rot * (q.rotor_torque(&u) - r.cross(&Vector3::new(0.0, 0.0, thrust)));
        assert!(
            (dp - force).norm() < 1e-6 * (1.0 + force.norm()),
            "segment {seg}: dp/dt {dp:?} vs F {force:?}"
        );
        assert!(
            (dh - tau_g).norm() < 1e-6 * (1.0 + tau_g.norm()),
            "segment {seg}: dH/dt {dh:?} vs τ {tau_g:?}"
        );
        checked += 1;
        // Advance 50 ms with RK4 under this input.
        for _ in 0..50 {
            q.f(&x, &u, &mut k1);
            for i in 0..12 {
                tmp[i] = x[i] + 0.5 * h * k1[i];
            }
            q.f(&tmp, &u, &mut k2);
            for i in 0..12 {
                tmp[i] = x[i] + 0.5 * h * k2[i];
            }
            q.f(&tmp, &u, &mut k3);
            for i in 0..12 {
                tmp[i] = x[i] + h * k3[i];
            }
            q.f(&tmp, &u, &mut k4);
            for i in 0..12 {
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        assert!(x.iter().all(|v| v.is_finite()));
    }
    assert_eq!(checked, 20);
    // The trajectory really did rotate (the test is not trivially at rest).
    assert!(x[3].abs() + x[4].abs() + x[5].abs() > 0.05, "{x:?}");
}
