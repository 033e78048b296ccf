//! Unit tests of the problem: the cost's dead zone, the sparse outputs and the
//! quadratic forms.

use super::Plan;
use super::evaluate::{diagonal_of, quad, quad_w};
use crate::design::TerminalKind;

/// A scenario of `scenarios/` and its controller.
fn scenario_controller(name: &str) -> (common::scenario::Scenario, crate::Controller) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios")
        .join(name);
    let s = common::scenario::Scenario::load(path).expect("scenario");
    let ctl = crate::Controller::from_scenario(&s).expect("design");
    (s, ctl)
}

/// The exact-penalty term's dead zone: on the UAV design (terminal equality
/// x(N) = x_a, state bounds), a plan at the steady state costs nothing; moving
/// x(N) or a state past its bound by rounding-sized amounts costs nothing
/// either, and by 1e-5 costs ρ·(1e-5 − τ(1 + m)), m the row's magnitude.
#[test]
fn soft_term_prices_violations_beyond_the_qp_tolerance() {
    let (s, ctl) = scenario_controller("uav_cluttered.toml");
    let pb = ctl.problem();
    let d = &pb.design;
    let (nx, n) = (d.nx, d.horizon);
    let (rho, tau) = (pb.soft_weight, pb.soft_tol);
    assert_eq!(tau, s.controller.solver.qp_tol);
    assert_eq!(d.terminal.kind, TerminalKind::Equality);
    let at_rest = Plan::zeros(d);
    assert_eq!(pb.cost(&at_rest, &[]).soft, 0.0);
    for (delta, priced) in [(1e-13, false), (1e-10, false), (1e-5, true)] {
        // x(N)_0 off x_a: the equality rows on x(N)_0 carry it (the row of
        // component 0 of x(N) − x_a, magnitude δ)
        let mut p = Plan::zeros(d);
        p.x[n * nx] = delta;
        let c = pb.cost(&p, &[]);
        let g = &d.terminal.g_x;
        let want: f64 = (0..g.nrows())
            .map(|i| {
                let r = (g[(i, 0)] * delta).abs();
                (r - tau * (1.0 + r)).max(0.0)
            })
            .sum::<f64>()
            * rho;
        assert!(
            (c.soft - want).abs() <= 1e-9 * want.max(1e-300),
            "{delta}: {} vs {want}",
            c.soft
        );
        assert_eq!(c.soft > 0.0, priced, "{delta}: {}", c.soft);
        // a state at stage 1 past its upper bound by δ
        let j = (0..nx)
            .find(|&j| d.x_hi[j].is_finite())
            .expect("a bounded state");
        let mut p = Plan::zeros(d);
        p.x[nx + j] = d.x_hi[j] + delta;
        let xv = p.x[nx + j];
        let want = rho * ((xv - d.x_hi[j]) - tau * (1.0 + xv.abs())).max(0.0);
        let c = pb.cost(&p, &[]);
        assert!(
            (c.soft - want).abs() <= 1e-6 * want.max(1e-300),
            "{delta}: {} vs {want}",
            c.soft
        );
        assert_eq!(c.soft > 0.0, priced, "{delta}: {}", c.soft);
    }
}

/// `point_output` over the nonzeros of C, D and M_y equals the dense rows'
/// sums bit for bit, at every stage, the terminal point (u_N = M_u θ) and
/// y_a, on the ball-on-plate and UAV designs with seeded random plans.
#[test]
fn point_output_equals_the_dense_rows() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(13);
    for name in ["ball_plate_t1.toml", "uav_cluttered.toml"] {
        let (_, ctl) = scenario_controller(name);
        let pb = ctl.problem();
        let d = &pb.design;
        let (nx, nu, n) = (d.nx, d.nu, d.horizon);
        for _ in 0..20 {
            let mut plan = Plan::zeros(d);
            for v in plan.x.iter_mut().chain(&mut plan.u).chain(&mut plan.theta) {
                *v = rng.gen_range(-3.0..3.0);
            }
            for p in 0..n + 2 {
                let mut y = [0.0; 3];
                pb.point_output(&plan, p, &mut y);
                for (oi, &o) in pb.outputs.iter().enumerate() {
                    let mut want = d.y_eq[o];
                    if p <= n {
                        for j in 0..nx {
                            want += d.c[(o, j)] * plan.x[p * nx + j];
                        }
                        for j in 0..nu {
                            let uj: f64 = if p < n {
                                plan.u[p * nu + j]
                            } else {
                                (0..d.ntheta).map(|t| d.m_u[(j, t)] * plan.theta[t]).sum()
                            };
                            want += d.d[(o, j)] * uj;
                        }
                    } else {
                        for t in 0..d.ntheta {
                            want += d.m_y[(o, t)] * plan.theta[t];
                        }
                    }
                    assert_eq!(
                        y[oi].to_bits(),
                        want.to_bits(),
                        "{name} point {p} output {oi}"
                    );
                }
            }
        }
    }
}

/// The slice-wise vᵀ M v equals nalgebra's product, for non-symmetric M of
/// sizes 0 to 12; a size mismatch gives NaN.
#[test]
fn quad_equals_nalgebra() {
    for n in 0..=12usize {
        let m = nalgebra::DMatrix::from_fn(n, n, |i, j| (i as f64 + 1.0) * 0.3 - j as f64 * 0.7);
        let v: Vec<f64> = (0..n).map(|i| (i as f64 * 1.3).sin()).collect();
        let dv = nalgebra::DVector::from_column_slice(&v);
        let want = (dv.transpose() * &m * &dv)[(0, 0)];
        assert!(
            (quad(&m, &v) - want).abs() <= 1e-12 * (1.0 + want.abs()),
            "n = {n}"
        );
    }
    assert!(quad(&nalgebra::DMatrix::zeros(3, 3), &[1.0, 2.0]).is_nan());
}

/// The diagonal shortcut of the cost's vᵀ Q v gives the dense sum's value bit
/// for bit (seeded random diagonals and vectors, sizes 0 to 12), and a matrix
/// with one off-diagonal entry has no diagonal form.
#[test]
fn diagonal_quad_equals_dense_bitwise() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for n in 0..=12usize {
        for _ in 0..20 {
            let dg: Vec<f64> = (0..n).map(|_| rng.gen_range(0.0..1e4)).collect();
            let m = nalgebra::DMatrix::from_fn(n, n, |i, j| if i == j { dg[i] } else { 0.0 });
            let v: Vec<f64> = (0..n).map(|_| rng.gen_range(-50.0..50.0)).collect();
            let diag = diagonal_of(&m).expect("diagonal");
            assert_eq!(diag, dg);
            let (a, b) = (quad_w(&m, Some(&diag), &v), quad(&m, &v));
            assert!(
                a.to_bits() == b.to_bits() || (a == 0.0 && b == 0.0),
                "n = {n}: {a} vs {b}"
            );
        }
    }
    let mut m = nalgebra::DMatrix::<f64>::identity(4, 4);
    m[(1, 2)] = 1e-300;
    assert!(diagonal_of(&m).is_none());
    assert!(quad_w(&m, None, &[1.0; 4]).to_bits() == quad(&m, &[1.0; 4]).to_bits());
}
