//! The terminal invariant set for tracking Ω_tᵃ: closed form,
//! brute force, invariance, redundancy, limits, cache, and the enlarged
//! feasible region.

use common::scenario::{Scenario, Terminal};
use controller::design::{Design, TerminalKind};
use controller::invariant::{
    InvariantSetError, InvariantSetOptions, LpMax, Origin, Polytope, hard_infeasibility,
    load_or_compute, lp_max, maximal_admissible_set, tracking_set, tracking_system,
};
use controller::testing::{self, ClosedLoop};
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn design(s: &Scenario) -> Design {
    let mut s = s.clone();
    s.controller.terminal = Terminal::Equality;
    Design::from_scenario(&s).expect("design")
}

fn support(p: &Polytope, c: &[f64]) -> f64 {
    match lp_max(&p.h, &p.g, c, None).unwrap() {
        LpMax::Bounded(v) => v,
        o => panic!("support LP: {o:?}"),
    }
}

fn unit_dirs(n: usize, count: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            let v: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let nv = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            v.iter().map(|x| x / nv).collect()
        })
        .collect()
}

const SCALAR: &str = r#"
[run]
duration_s = 1.0
[plant]
model = "linear"
x0 = [0.0]
[plant.linear]
a = [[1.0]]
b = [[1.0]]
c = [[1.0]]
time = "discrete"
u_min = [-1.0]
u_max = [1.0]
[controller]
ts = 1.0
horizon = 3
q = [1.0]
r = [1.0]
kappa = [10.0]
lambda = 0.9
x_min = [-1.0]
x_max = [1.0]
target = [0.1]
"#;

/// x⁺ = x + u, Q = R = 1: P = (1+√5)/2, K = −P/(1+P), e⁺ = (1+K) e with
/// e = x − x_a ∈ (0,1)·e. x⁺ lies between x and x_a, so O_0 is already
/// invariant: Ω = {|x| ≤ 1, |K||x − x_a| ≤ 1, |x_a| ≤ λ} (6 facets, none redundant).
#[test]
fn scalar_integrator_matches_closed_form() {
    let s = testing::parse(SCALAR);
    let d = design(&s);
    let p_exact = (1.0 + 5f64.sqrt()) / 2.0;
    let k = -p_exact / (1.0 + p_exact);
    assert!((d.k[(0, 0)] - k).abs() < 1e-9, "K = {}", d.k);
    let (set, stats) = tracking_set(&d, &InvariantSetOptions::default()).unwrap();
    assert_eq!(set.rows(), 6, "{}", set.h);
    assert_eq!(stats.iterations, 1);
    // Closed form in w = (x, θ), x_a = m θ.
    let m = d.m_x[(0, 0)];
    let ka = k.abs();
    let h = DMatrix::from_row_slice(
        6,
        2,
        &[
            1.0,
            0.0,
            -1.0,
            0.0,
            ka,
            -ka * m,
            -ka,
            ka * m,
            0.0,
            m,
            0.0,
            -m,
        ],
    );
    let g = DVector::from_vec(vec![1.0, 1.0, 1.0, 1.0, 0.9, 0.9]);
    let exact = Polytope { h, g };
    for c in unit_dirs(2, 50, 1) {
        let (a, b) = (support(&set, &c), support(&exact, &c));
        assert!((a - b).abs() < 1e-6, "support {c:?}: {a} vs {b}");
    }
}

/// Brute force: O_T = {H A_w^i w ≤ h, i = 0..T} with T = k* + 100, no pruning
/// and no frontier shortcut, versus the computed set, by support functions;
/// and membership by long simulations of random points.
#[test]
fn double_integrator_matches_brute_force() {
    let s = testing::load("fixtures/valid-double-integrator.toml");
    let d = design(&s);
    let (aw, h0, g0) = tracking_system(&d).unwrap();
    let (set, stats) =
        maximal_admissible_set(&aw, &h0, &g0, &InvariantSetOptions::default()).expect("converges");
    eprintln!(
        "double integrator: k* = {}, facets = {}, LPs = {}, ρ = {:.4}",
        stats.iterations, stats.facets, stats.lps, d.rho_closed_loop
    );
    let t = stats.iterations + 100;
    let (m0, n) = (h0.nrows(), h0.ncols());
    let mut hb = DMatrix::zeros(m0 * (t + 1), n);
    let mut gb = DVector::zeros(m0 * (t + 1));
    let mut pw = DMatrix::<f64>::identity(n, n);
    for i in 0..=t {
        hb.view_mut((i * m0, 0), (m0, n)).copy_from(&(&h0 * &pw));
        gb.rows_mut(i * m0, m0).copy_from(&g0);
        pw = &aw * pw;
    }
    let brute = Polytope { h: hb, g: gb };
    for c in unit_dirs(n, 60, 2) {
        let (a, b) = (support(&set, &c), support(&brute, &c));
        assert!(
            (a - b).abs() < 1e-5 * (1.0 + b.abs()),
            "support {c:?}: {a} vs {b}"
        );
    }
    // Membership by simulation (independent of any LP).
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let ranges: Vec<f64> = (0..n)
        .map(|j| {
            let mut e = vec![0.0; n];
            e[j] = 1.0;
            support(&set, &e).max(1e-3) * 1.3
        })
        .collect();
    let (mut inside, mut agree) = (0, 0);
    let total = 4000;
    for _ in 0..total {
        let w: Vec<f64> = ranges.iter().map(|r| rng.gen_range(-r..*r)).collect();
        let mut sim_ok = true;
        let mut x = DVector::from_vec(w.clone());
        let mut worst: f64 = f64::NEG_INFINITY;
        for _ in 0..3000 {
            let v = (&h0 * &x - &g0).max();
            worst = worst.max(v);
            x = &aw * x;
        }
        sim_ok &= worst <= 0.0;
        let viol = set.violation(&w);
        let in_set = viol <= 0.0;
        inside += usize::from(in_set);
        if in_set == sim_ok {
            agree += 1;
        } else {
            // Disagreements only within round-off of the boundary.
            assert!(
                viol.abs() < 1e-6 && worst.abs() < 1e-6,
                "w {w:?}: set {viol}, sim {worst}"
            );
        }
    }
    eprintln!("membership: {inside} of {total} inside, {agree} agree");
    assert!(
        inside > 50 && inside < total,
        "sampling box: {inside} of {total} inside"
    );
}

fn ball_plate_set() -> (Design, Polytope) {
    let s = testing::load("ball_plate_t1_invariant.toml");
    let d = design(&s);
    let (set, stats) = tracking_set(&d, &InvariantSetOptions::default()).unwrap();
    eprintln!(
        "ball-on-plate: k* = {}, facets = {}, LPs = {}, {:.2} s",
        stats.iterations, stats.facets, stats.lps, stats.seconds
    );
    (d, set)
}

/// Random points of Ω (hit-and-run from the origin, plus LP maximisers of
/// random directions, i.e. boundary points) satisfy (x, K(x−x_a)+u_a) ∈ Z and
/// (x_a, u_a) ∈ λZ_s, and stay in Ω under the terminal law for 50 steps.
#[test]
fn ball_plate_set_is_invariant_and_admissible() {
    let (d, set) = ball_plate_set();
    let (aw, _, _) = tracking_system(&d).unwrap();
    let (nx, nth) = (d.nx, d.ntheta);
    let n = nx + nth;
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut pts: Vec<DVector<f64>> = Vec::new();
    let mut w = DVector::zeros(n);
    assert!(set.contains(w.as_slice(), 0.0));
    for _ in 0..2000 {
        let dir: Vec<f64> = unit_dirs(n, 1, rng.r#gen())[0].clone();
        let dv = DVector::from_vec(dir);
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for i in 0..set.rows() {
            let a = set.h.row(i).transpose().dot(&dv);
            let slack = set.g[i] - set.h.row(i).transpose().dot(&w);
            if a > 1e-14 {
                hi = hi.min(slack / a);
            } else if a < -1e-14 {
                lo = lo.max(slack / a);
            }
        }
        assert!(
            lo.is_finite() && hi.is_finite(),
            "set unbounded along a chord"
        );
        w += &dv * rng.gen_range(lo..hi);
        pts.push(w.clone());
    }
    // Boundary points: maximisers of random directions (vertices/faces).
    for c in unit_dirs(n, 100, 5) {
        // one step of bisection along the ray from 0 to the support point
        let s = support(&set, &c);
        let cv = DVector::from_vec(c);
        // the point t·c with t maximal inside the set lies on the boundary
        let (mut lo, mut hi) = (0.0, s.max(1e-9) * 10.0);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if set.contains((&cv * mid).as_slice(), 0.0) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        pts.push(&cv * lo);
    }
    let l = &d.m_u - &d.k * &d.m_x;
    for p in &pts {
        let mut w = p.clone();
        for step in 0..50 {
            let x = w.rows(0, nx).into_owned();
            let th = w.rows(nx, nth).into_owned();
            let u = &d.k * &x + &l * &th;
            let xa = &d.m_x * &th;
            let ua = &d.m_u * &th;
            for i in 0..nx {
                assert!(
                    x[i] <= d.x_hi[i] + 1e-7 && x[i] >= d.x_lo[i] - 1e-7,
                    "x step {step}"
                );
                assert!(
                    xa[i] <= d.lambda * d.x_hi[i] + 1e-7 && xa[i] >= d.lambda * d.x_lo[i] - 1e-7
                );
            }
            for i in 0..d.nu {
                assert!(
                    u[i] <= d.u_hi[i] + 1e-7 && u[i] >= d.u_lo[i] - 1e-7,
                    "u step {step}"
                );
                assert!(
                    ua[i] <= d.lambda * d.u_hi[i] + 1e-7 && ua[i] >= d.lambda * d.u_lo[i] - 1e-7
                );
            }
            w = &aw * w;
            assert!(set.violation(w.as_slice()) <= 1e-7, "left Ω at step {step}");
        }
    }
}

/// Every row of the pruned set is needed: dropping it strictly enlarges the
/// set (the LP over the other rows exceeds its right-hand side), and no two
/// rows are parallel duplicates.
#[test]
fn ball_plate_set_has_no_redundant_rows() {
    let (_, set) = ball_plate_set();
    let m = set.rows();
    assert!(m > 10);
    for i in 0..m {
        let mut active = vec![true; m];
        active[i] = false;
        let c: Vec<f64> = set.h.row(i).iter().copied().collect();
        match lp_max(&set.h, &set.g, &c, Some(&active)).unwrap() {
            LpMax::Bounded(v) => {
                assert!(v > set.g[i] + 1e-8, "row {i} redundant: {v} ≤ {}", set.g[i])
            }
            LpMax::Unbounded => {}
            LpMax::Infeasible => panic!("empty"),
        }
        for j in 0..i {
            let d = (set.h.row(i) - set.h.row(j)).amax();
            assert!(d > 1e-9, "rows {i} and {j} are duplicates");
        }
    }
}

#[test]
fn iteration_limit_gives_a_clear_error() {
    let s = testing::load("fixtures/valid-double-integrator.toml");
    let d = design(&s);
    let opt = InvariantSetOptions {
        max_iterations: 2,
        ..Default::default()
    };
    let e = tracking_set(&d, &opt).unwrap_err();
    assert!(matches!(e, InvariantSetError::NotConverged { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("terminal = \"equality\"") && msg.contains("coarser"),
        "{msg}"
    );
    let opt = InvariantSetOptions {
        max_rows: 5,
        ..Default::default()
    };
    assert!(matches!(
        tracking_set(&d, &opt),
        Err(InvariantSetError::NotConverged { .. })
    ));
    // Through the scenario: a design error naming the remedy.
    let mut s2 = s.clone();
    s2.controller.terminal = Terminal::InvariantSet;
    s2.controller.invariant_set.max_iterations = 2;
    s2.controller.invariant_set.cache_dir =
        std::env::temp_dir().join(format!("inv-limit-{}", std::process::id()));
    let e = Design::from_scenario(&s2).unwrap_err();
    assert!(e.to_string().contains("equality"), "{e}");
}

#[test]
fn cache_roundtrip_and_key() {
    let s = testing::load("ball_plate_t1_invariant.toml");
    let d = design(&s);
    let dir = std::env::temp_dir().join(format!("inv-cache-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let opt = InvariantSetOptions::default();
    let (p1, _, o1, path) = load_or_compute(&d, Some(&dir), &opt).unwrap();
    assert_eq!(o1, Origin::Computed);
    let path = path.unwrap();
    assert!(path.exists());
    let (p2, _, o2, _) = load_or_compute(&d, Some(&dir), &opt).unwrap();
    assert_eq!(o2, Origin::Cache);
    assert_eq!(p1, p2);
    // Another weight → another key (another file).
    let mut s3 = s.clone();
    s3.controller.r = common::scenario::Weight::Diag(vec![0.02, 0.02]);
    let d3 = design(&s3);
    let (_, _, o3, path3) = load_or_compute(&d3, Some(&dir), &opt).unwrap();
    assert_eq!(o3, Origin::Computed);
    assert_ne!(path3.unwrap(), path);
    // A corrupted file is recomputed, not trusted.
    std::fs::write(&path, "{not json").unwrap();
    let (p4, _, o4, _) = load_or_compute(&d, Some(&dir), &opt).unwrap();
    assert_eq!(o4, Origin::Computed);
    assert_eq!(p4, p1);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The scenario path: terminal rows are the set (polyhedron), the terminal
/// cost is the DARE's P, and the QP is built.
#[test]
fn invariant_set_scenario_designs_with_p_and_polyhedron() {
    let mut s = testing::load("ball_plate_t1_invariant.toml");
    s.controller.invariant_set.cache_dir =
        std::env::temp_dir().join(format!("inv-scn-{}", std::process::id()));
    let d = Design::from_scenario(&s).unwrap();
    assert_eq!(d.terminal.kind, TerminalKind::Polyhedron);
    assert!(d.terminal.rhs.len() > 10);
    assert_eq!(d.p_term, d.p_lqr);
    let r = controller::check_scenario(&s).unwrap();
    let se = testing::load("ball_plate_t1.toml");
    let re = controller::check_scenario(&se).unwrap();
    // Same variables except one slack per terminal row.
    assert_eq!(r.n_var - re.n_var, d.terminal.rhs.len() - d.nx);
}

/// Terminal equality ⊂ Ω (every equality-feasible state is set-feasible) and
/// the set is strictly larger: at rolling speed 0.4 m/s no state is feasible
/// with the equality within N = 8 while most of the plate is with Ω.
#[test]
fn invariant_set_enlarges_the_feasible_region() {
    let s = testing::load("ball_plate_t1_invariant.toml");
    let de = design(&s);
    let mut s2 = s.clone();
    s2.controller.invariant_set.cache_dir =
        std::env::temp_dir().join(format!("inv-feas-{}", std::process::id()));
    let di = Design::from_scenario(&s2).unwrap();
    let (mut ne, mut ni) = (0, 0);
    for i in 0..9 {
        for j in 0..9 {
            let p1 = -2.0 + 0.5 * i as f64;
            let v1 = -0.8 + 0.2 * j as f64;
            let x = [p1, 0.0, 0.0, 0.0, v1, 0.0, 0.0, 0.0];
            let fe = hard_infeasibility(&de, &x).unwrap() <= 1e-7;
            let fi = hard_infeasibility(&di, &x).unwrap() <= 1e-7;
            assert!(!fe || fi, "equality-feasible but not set-feasible at {x:?}");
            ne += usize::from(fe);
            ni += usize::from(fi);
        }
    }
    eprintln!("phase plane 9×9: equality {ne}, Ω {ni}");
    assert!(ni as f64 >= 2.0 * ne as f64 && ne > 0, "{ne} vs {ni}");
    let x0 = [0.0, -1.2, 0.0, 0.0, 0.0, 0.4, 0.0, 0.0];
    assert!(hard_infeasibility(&de, &x0).unwrap() > 1e-3);
    assert!(hard_infeasibility(&di, &x0).unwrap() <= 1e-7);
    let _ = std::fs::remove_dir_all(&s2.controller.invariant_set.cache_dir);
}

/// Closed loop on the nonlinear plant from x0 = (0, −1.2, 0, 0, 0, 0.4, 0, 0),
/// where the terminal equality is infeasible: with Ω the soft constraints are
/// never active, the ball stays inside Z and converges to y_t1.
#[test]
fn closed_loop_from_state_infeasible_for_equality() {
    let mut s = testing::load("ball_plate_t1_invariant.toml");
    s.controller.invariant_set.cache_dir =
        std::env::temp_dir().join(format!("inv-cl-{}", std::process::id()));
    let mut cl = ClosedLoop::on_plant(&s).expect("closed loop");
    cl.x = vec![0.0, -1.2, 0.0, 0.0, 0.0, 0.4, 0.0, 0.0];
    let target = cl.target.clone();
    let ts = s.controller.ts;
    let mut slack = 0;
    for _ in 0..(20.0 / ts) as usize {
        let out = cl.control(&[]).clone();
        slack += usize::from(out.slack_active);
        cl.advance_observed(&out.u, |x| {
            assert!(x[0].abs() <= 2.0 && x[1].abs() <= 2.0);
        });
    }
    let x = &cl.x;
    let err = ((x[0] - target[0]).powi(2) + (x[1] - target[1]).powi(2)).sqrt();
    assert_eq!(slack, 0);
    assert!(err < 2e-3, "final error {err}");
    let _ = std::fs::remove_dir_all(&s.controller.invariant_set.cache_dir);
}
