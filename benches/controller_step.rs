//! Criterion benches of one controller step.
//!
//! * ball-on-plate (N = 8), warm and cold;
//! * UAV (N = 50, 12 states, 4 inputs) with 0, 2 and 8 sphere obstacles, warm
//!   (default 3 SQP iterations, and 1 QP per step) and cold;
//! * UAV with 2 obstacles at N = 25, 50, 100, 150, and without obstacles at
//!   N = 50 and 150 (the spheres are placed anew 3 m ahead of every step's state,
//!   where only the longer horizons' plans reach them: the N = 50 plans never
//!   touch them, the N = 150 plans in 57 of the 60 steps, so that pair separates
//!   the cost of the horizon from that of its QPs' extra active-set changes);
//! * UAV at N = 50 and 150 with the 2 spheres fixed in the world 2 m ahead of the
//!   start (in steps of 0.5 m the closest placement with the start outside both:
//!   0.05 m from the lower one), whole steps (the scenario's SQP iterations) and
//!   one QP per step (`uav_contact_*`): the plans of both horizons touch them
//!   (with 3 SQP iterations the N = 150 plans from the first step, the N = 50
//!   plans from step 26: 60 and 34 of the 60 steps), so the pair compares QPs of
//!   one kind (the cost's growth in N).
//!
//! Before the criterion runs, a plain timing pass prints median / p99 wall
//! clock, SQP iteration and factorisation counts per step over a recorded closed loop
//! (criterion reports no p99). Run: `cargo bench --bench controller_step`.

#![allow(missing_docs)] // criterion's macros generate undocumented items

use std::time::{Duration, Instant};

use common::msg::Obstacle;
use common::scenario::{QpBackend, Scenario};
use common::stats;
use controller::Controller;
use controller::testing::{self, Spheres, record_states};
use criterion::{Criterion, criterion_group, criterion_main};

/// Loads a scenario; `QP_BACKEND=clarabel|structured` overrides its QP backend.
fn scenario(name: &str) -> Scenario {
    let mut s = testing::load(name);
    match std::env::var("QP_BACKEND").as_deref() {
        Err(_) => {}
        Ok("structured") => s.controller.solver.qp_backend = QpBackend::Structured,
        Ok("clarabel") => s.controller.solver.qp_backend = QpBackend::Clarabel,
        Ok(v) => panic!("QP_BACKEND = {v:?}: expected \"clarabel\" or \"structured\""),
    }
    s
}

/// The recording's budget per step.
const RECORD_BUDGET: Duration = Duration::from_secs(1);

struct Case {
    ctl: Controller,
    states: Vec<Vec<f64>>,
    obs: Vec<Vec<Obstacle>>,
    target: Vec<f64>,
    cold: bool,
    i: usize,
}

impl Case {
    /// The window with `n_obs` spheres placed anew 3 m ahead of every step.
    fn new(s: &Scenario, n_obs: usize, steps: usize, cold: bool) -> Case {
        Case::with_spheres(
            s,
            &Spheres::Moving {
                n: n_obs,
                ahead: 3.0,
            },
            steps,
            cold,
        )
    }
    /// The window with `n_obs` spheres fixed in the world, `ahead` metres ahead of
    /// the start towards the target.
    fn fixed_spheres(s: &Scenario, n_obs: usize, ahead: f64, steps: usize) -> Case {
        let set = Spheres::fixed(n_obs, &s.plant.x0, &s.controller.target, ahead);
        Case::with_spheres(s, &set, steps, false)
    }
    fn with_spheres(s: &Scenario, spheres: &Spheres, steps: usize, cold: bool) -> Case {
        let states = record_states(s, steps, RECORD_BUDGET, &|x, t| spheres.at(x, t))
            .expect("the window records");
        let target = s.controller.target.clone();
        let obs = states.iter().map(|x| spheres.at(x, &target)).collect();
        Case {
            ctl: Controller::from_scenario(s).expect("design"),
            states,
            obs,
            target,
            cold,
            i: 0,
        }
    }
    fn step(&mut self) -> (u32, u32, f64) {
        let k = self.i % self.states.len();
        if k == 0 || self.cold {
            self.ctl.reset();
        }
        self.i += 1;
        let o = self.ctl.step(
            &self.states[k],
            &self.obs[k],
            &self.target,
            Duration::from_secs(1),
        );
        (o.sqp_iters, o.qp_iters, o.qp_time.as_secs_f64() * 1e3)
    }
}

fn summary(label: &str, case: &mut Case, n: usize) {
    let mut t = Vec::with_capacity(n);
    let (mut sqp, mut ipm, mut tq) = (0u64, 0u64, 0.0f64);
    for _ in 0..5 {
        case.step();
    }
    for _ in 0..n {
        let t0 = Instant::now();
        let (a, b, q) = case.step();
        t.push(t0.elapsed().as_secs_f64() * 1e3);
        tq += q;
        sqp += a as u64;
        ipm += b as u64;
    }
    stats::sort_samples(&mut t);
    let q = |p: f64| stats::percentile(&t, p).unwrap_or(f64::NAN);
    println!(
        "[summary] {label:<34} median {:8.3} ms  p99 {:8.3} ms  max {:8.3} ms | QPs/step {:.2}  factorisations/step {:.1}  in-QP share {:.0}%  ms/factorisation {:.3}",
        q(50.0),
        q(99.0),
        q(100.0),
        sqp as f64 / n as f64,
        ipm as f64 / n as f64,
        100.0 * tq / t.iter().sum::<f64>(),
        tq / ipm.max(1) as f64
    );
}

fn benches(c: &mut Criterion) {
    let quick = std::env::var("BENCH_QUICK").is_ok();
    let n_sum = if quick { 40 } else { 200 };
    let bp = scenario("ball_plate_t1.toml");
    let mut g = c.benchmark_group("controller_step");
    g.sample_size(if quick { 10 } else { 50 });
    g.measurement_time(Duration::from_secs(if quick { 1 } else { 5 }));
    for cold in [false, true] {
        let label = format!("ball_plate_N8_{}", if cold { "cold" } else { "warm" });
        let mut case = Case::new(&bp, 0, 60, cold);
        summary(&label, &mut case, n_sum);
        g.bench_function(&label, |b| b.iter(|| case.step()));
    }
    let uav = scenario("uav_cluttered.toml");
    for n_obs in [0usize, 2, 8] {
        for (tag, sqp, cold) in [
            ("warm", 3u32, false),
            ("warm_1qp", 1, false),
            ("cold", 3, true),
        ] {
            if cold && n_obs != 2 {
                continue;
            }
            let mut s = uav.clone();
            s.controller.solver.max_sqp_iters = sqp;
            let label = format!("uav_N50_obs{n_obs}_{tag}");
            let mut case = Case::new(&s, n_obs, 120, cold);
            summary(&label, &mut case, n_sum / 2);
            g.bench_function(&label, |b| b.iter(|| case.step()));
        }
    }
    // N-scaling: the window with 2 spheres (which only the longer horizons reach)
    // and, at N = 50 / 150, the take-off window recorded without obstacles
    for (n, n_obs) in [
        (25usize, 2usize),
        (50, 2),
        (100, 2),
        (150, 2),
        (50, 0),
        (150, 0),
    ] {
        let mut s = uav.clone();
        s.controller.horizon = n;
        s.controller.solver.max_sqp_iters = 1;
        let label = format!("uav_obs{n_obs}_1qp_N{n}");
        let mut case = Case::new(&s, n_obs, 60, false);
        summary(&label, &mut case, n_sum / 4);
        g.bench_function(&label, |b| b.iter(|| case.step()));
    }
    // N-scaling on QPs of one kind: 2 spheres fixed 2 m ahead of the start, which
    // the plans of both horizons touch
    for (tag, sqp) in [("", uav.controller.solver.max_sqp_iters), ("_1qp", 1)] {
        for n in [50usize, 150] {
            let mut s = uav.clone();
            s.controller.horizon = n;
            s.controller.solver.max_sqp_iters = sqp;
            let label = format!("uav_contact{tag}_N{n}");
            let mut case = Case::fixed_spheres(&s, 2, 2.0, 60);
            summary(&label, &mut case, n_sum / 4);
            g.bench_function(&label, |b| b.iter(|| case.step()));
        }
    }
    g.finish();
}

criterion_group!(controller_step, benches);
criterion_main!(controller_step);
