//! Simulation-core tests: RK4 order, ZOH integration against closed forms,
//! saturation / rejection / miss handling, noise seeding, and lockstep determinism.

use std::time::Duration;

use common::Scenario;
use common::msg::{Input, InputStatus, State};
use common::scenario::{BallPlateParams, LinearParams, QuadrotorParams, TimeDomain};
use models::{BallPlate, Linear, Model, Quadrotor};
use plant_sim::record::{EndReason, TrajectoryWriter};
use plant_sim::run::{Link, LockstepConfig, RunError, Wake, run_lockstep, total_steps};
use plant_sim::sim::{SimSettings, Simulator, flags};

fn settings(x0: Vec<f64>, nu: usize, ts: f64, substeps: u32) -> SimSettings {
    SimSettings {
        ts,
        substeps,
        seed: 0,
        x0,
        process_std: vec![],
        measurement_std: vec![],
        wind: vec![],
        u_min: vec![f64::NEG_INFINITY; nu],
        u_max: vec![f64::INFINITY; nu],
        safe_input: vec![0.0; nu],
        failsafe: Default::default(),
    }
}

/// ẋ = x(1 − x): x(t) = 1 / (1 + (1/x0 − 1) e^{−t}).
struct Logistic;
impl Model for Logistic {
    fn nx(&self) -> usize {
        1
    }
    fn nu(&self) -> usize {
        1
    }
    fn ny(&self) -> usize {
        1
    }
    fn f(&self, x: &[f64], _u: &[f64], dx: &mut [f64]) {
        dx[0] = x[0] * (1.0 - x[0]);
    }
    fn output(&self, x: &[f64], _u: &[f64], y: &mut [f64]) {
        y[0] = x[0];
    }
    fn jacobians(&self, x: &[f64], _u: &[f64], a: &mut [f64], b: &mut [f64]) {
        a[0] = 1.0 - 2.0 * x[0];
        b[0] = 0.0;
    }
    fn output_jacobians(&self, _x: &[f64], _u: &[f64], c: &mut [f64], d: &mut [f64]) {
        c[0] = 1.0;
        d[0] = 0.0;
    }
    fn input_limits(&self) -> (Vec<f64>, Vec<f64>) {
        (vec![f64::NEG_INFINITY], vec![f64::INFINITY])
    }
    fn equilibrium(&self) -> (Vec<f64>, Vec<f64>) {
        (vec![1.0], vec![0.0])
    }
}

fn run_to(sim: &mut Simulator, steps: u64) {
    for _ in 0..steps {
        sim.advance(|_, _, _| {}).unwrap();
    }
}

#[test]
fn rk4_converges_with_fourth_order() {
    let x0 = 0.1;
    let t_end = 4.0;
    let exact = 1.0 / (1.0 + (1.0 / x0 - 1.0) * f64::exp(-t_end));
    let mut errors = vec![];
    for substeps in [2u32, 4, 8, 16, 32] {
        let mut sim =
            Simulator::new(Box::new(Logistic), &settings(vec![x0], 1, 1.0, substeps)).unwrap();
        run_to(&mut sim, 4);
        errors.push((sim.state()[0] - exact).abs());
    }
    for w in errors.windows(2) {
        let order = (w[0] / w[1]).log2();
        assert!(
            (3.7..4.3).contains(&order),
            "observed order {order}, errors {errors:?}"
        );
    }
    // Harmonic oscillator through the linear model: x = [cos t, −sin t].
    let lin = || {
        Box::new(Linear::from_config(&LinearParams {
            a: vec![vec![0.0, 1.0], vec![-1.0, 0.0]],
            b: vec![vec![0.0], vec![0.0]],
            c: vec![vec![1.0, 0.0]],
            d: None,
            time: TimeDomain::Continuous,
            u_min: None,
            u_max: None,
        }))
    };
    let mut prev: Option<f64> = None;
    for substeps in [5u32, 10, 20, 40] {
        let mut sim = Simulator::new(lin(), &settings(vec![1.0, 0.0], 1, 0.5, substeps)).unwrap();
        run_to(&mut sim, 12);
        let t = 6.0f64;
        let e = (sim.state()[0] - t.cos()).hypot(sim.state()[1] + t.sin());
        if let Some(p) = prev {
            let order = (p / e).log2();
            assert!((3.7..4.3).contains(&order), "oscillator order {order}");
        }
        prev = Some(e);
    }
}

#[test]
fn ball_on_plate_rolls_with_constant_acceleration_at_fixed_tilt() {
    let p = BallPlateParams::default();
    let theta = 0.05;
    let x0 = vec![0.2, -0.1, theta, 0.0, 0.0, 0.0, 0.0, 0.0];
    let mut sim = Simulator::new(Box::new(BallPlate::new(p)), &settings(x0, 2, 0.25, 4)).unwrap();
    sim.set_input(&[0.0, 0.0]);
    let mut subs = vec![];
    for _ in 0..8 {
        sim.advance(|_, t, x| subs.push((t, x[0]))).unwrap();
    }
    // p̈ = m g sin θ/(m + I_b/r²) is constant: RK4 is exact on the quadratic.
    let a = p.m * p.g * theta.sin() / (p.m + p.ib / (p.r * p.r));
    let t = 2.0;
    assert!((sim.state()[0] - (0.2 + 0.5 * a * t * t)).abs() < 1e-12);
    assert!((sim.state()[4] - a * t).abs() < 1e-12);
    assert!((sim.state()[1] + 0.1).abs() < 1e-15);
    // Interior substep points are reported and lie on the same parabola.
    assert_eq!(subs.len(), 8 * 3);
    for (t, p0) in subs {
        assert!((p0 - (0.2 + 0.5 * a * t * t)).abs() < 1e-12);
    }
}

#[test]
fn quadrotor_wind_accelerates_the_hovering_body() {
    let qp = QuadrotorParams::default();
    let q = Quadrotor::prediction(qp);
    let (xe, ue) = q.equilibrium();
    let mut s = settings(xe, 4, 0.01, 2);
    s.wind = vec![1.12, -0.56, 0.0];
    s.safe_input = ue.clone();
    let mut sim = Simulator::new(Box::new(q), &s).unwrap();
    sim.set_input(&ue);
    run_to(&mut sim, 100);
    // Force at the CoM = geometric centre: ξ = ½ (F/m) t², attitude untouched.
    let t = 1.0;
    assert!((sim.state()[0] - 0.5 * 1.12 / qp.m * t * t).abs() < 1e-10);
    assert!((sim.state()[1] + 0.5 * 0.56 / qp.m * t * t).abs() < 1e-10);
    assert!(sim.state()[2].abs() < 1e-10);
    assert!(sim.state()[3..6].iter().all(|v| v.abs() < 1e-12));
}

#[test]
fn saturation_rejection_and_misses_are_counted() {
    let p = BallPlateParams::default();
    let mut s = settings(vec![0.0; 8], 2, 0.1, 2);
    s.u_min = vec![-0.2; 2];
    s.u_max = vec![0.2; 2];
    s.safe_input = vec![0.01, -0.01];
    let mut sim = Simulator::new(Box::new(BallPlate::new(p)), &s).unwrap();
    assert_eq!(
        sim.input(),
        &[0.01, -0.01],
        "the safe input is held until the first input"
    );
    assert_eq!(sim.set_input(&[0.1, -0.1]), 0);
    assert_eq!(sim.set_input(&[0.5, -0.1]), flags::SATURATED);
    assert_eq!(sim.input(), &[0.2, -0.1]);
    assert_eq!(sim.set_input(&[f64::NAN, 0.0]), flags::REJECTED);
    assert_eq!(sim.input(), &[0.2, -0.1], "last good input held");
    assert_eq!(sim.set_input(&[0.0, f64::INFINITY]), flags::REJECTED);
    assert_eq!(sim.set_input(&[0.0]), flags::REJECTED, "wrong dimension");
    assert_eq!(sim.input(), &[0.2, -0.1]);
    assert_eq!(sim.miss(), flags::MISSED);
    assert_eq!(sim.miss(), flags::MISSED);
    assert_eq!(sim.input(), &[0.2, -0.1]);
    assert_eq!(sim.miss(), flags::MISSED | flags::SAFE);
    assert_eq!(sim.input(), &[0.01, -0.01]);
    assert_eq!(sim.set_input(&[0.0, 0.0]), 0);
    assert_eq!(
        sim.miss(),
        flags::MISSED,
        "a good input resets the miss count"
    );
    let c = sim.counters();
    assert_eq!(
        (
            c.inputs_applied,
            c.saturations,
            c.rejections,
            c.misses,
            c.safe_holds
        ),
        (3, 1, 3, 4, 1)
    );
}

#[test]
fn discrete_linear_plant_steps_once_per_sample() {
    let lin = Linear::from_config(&LinearParams {
        a: vec![vec![1.0, 0.1], vec![0.0, 1.0]],
        b: vec![vec![0.005], vec![0.1]],
        c: vec![vec![1.0, 0.0]],
        d: None,
        time: TimeDomain::Discrete,
        u_min: None,
        u_max: None,
    });
    let mut sim = Simulator::new(Box::new(lin), &settings(vec![1.0, 2.0], 1, 0.1, 10)).unwrap();
    sim.set_input(&[3.0]);
    let mut subs = 0;
    sim.advance(|_, _, _| subs += 1).unwrap();
    assert_eq!(subs, 0);
    assert_eq!(sim.substeps(), 1);
    assert!((sim.state()[0] - (1.0 + 0.2 + 0.015)).abs() < 1e-15);
    assert!((sim.state()[1] - (2.0 + 0.3)).abs() < 1e-15);
}

#[test]
fn noise_is_seeded_off_by_default_and_has_the_configured_spread() {
    let zero = || {
        Box::new(Linear::from_config(&LinearParams {
            a: vec![vec![0.0]],
            b: vec![vec![0.0]],
            c: vec![vec![1.0]],
            d: None,
            time: TimeDomain::Continuous,
            u_min: None,
            u_max: None,
        }))
    };
    // Off by default: measurement = truth, no drift.
    let mut sim = Simulator::new(zero(), &settings(vec![0.5], 1, 0.1, 1)).unwrap();
    let mut y = [0.0];
    run_to(&mut sim, 10);
    sim.measure(&mut y);
    assert_eq!((sim.state()[0], y[0]), (0.5, 0.5));
    // Process noise: with ẋ = w, w ~ N(0, σ²) held over a substep of h, each step adds σ n h.
    let sigma = 2.0;
    let h = 0.01;
    let mut s = settings(vec![0.0], 1, h, 1);
    s.process_std = vec![sigma];
    s.measurement_std = vec![0.3];
    s.seed = 11;
    let mut sim = Simulator::new(zero(), &s).unwrap();
    let n = 4000;
    let (mut sum2, mut msum2) = (0.0, 0.0);
    let mut prev = 0.0;
    for _ in 0..n {
        sim.measure(&mut y);
        msum2 += (y[0] - sim.state()[0]).powi(2);
        sim.advance(|_, _, _| {}).unwrap();
        let inc = (sim.state()[0] - prev) / h;
        prev = sim.state()[0];
        sum2 += inc * inc;
    }
    let std = (sum2 / n as f64).sqrt();
    let mstd = (msum2 / n as f64).sqrt();
    assert!((std / sigma - 1.0).abs() < 0.06, "process std {std}");
    assert!((mstd / 0.3 - 1.0).abs() < 0.06, "measurement std {mstd}");
    // Same seed → the same draws; another seed → different ones.
    let draw = |seed| {
        let mut s2 = s.clone();
        s2.seed = seed;
        let mut sim = Simulator::new(zero(), &s2).unwrap();
        run_to(&mut sim, 5);
        sim.state()[0]
    };
    assert_eq!(draw(11).to_bits(), draw(11).to_bits());
    assert_ne!(draw(11).to_bits(), draw(12).to_bits());
}

/// An in-process "controller": answers every published state with a deterministic law.
struct LawLink<F: FnMut(&State) -> Vec<f64>> {
    law: F,
    pending: Vec<Input>,
    published: Vec<State>,
    /// Sequences to leave unanswered (to exercise misses).
    skip: Vec<u64>,
    /// Also send a stale input (seq − 1) before each answer.
    send_stale: bool,
}

impl<F: FnMut(&State) -> Vec<f64>> LawLink<F> {
    fn new(law: F) -> Self {
        LawLink {
            law,
            pending: vec![],
            published: vec![],
            skip: vec![],
            send_stale: false,
        }
    }
}

impl<F: FnMut(&State) -> Vec<f64>> Link for LawLink<F> {
    fn publish(&mut self, s: &mut State) -> Result<(), RunError> {
        self.published.push(*s);
        if s.flags & State::FLAG_FINAL != 0 || self.skip.contains(&s.seq) {
            return Ok(());
        }
        let u = (self.law)(s);
        if self.send_stale && s.seq > 0 {
            self.pending.push(Input::new(
                s.seq - 1,
                &vec![f64::NAN; u.len()],
                InputStatus::Optimal,
            ));
        }
        self.pending
            .push(Input::new(s.seq, &u, InputStatus::Optimal));
        Ok(())
    }
    fn wait(&mut self, timeout: Duration) -> Result<Wake, RunError> {
        std::thread::sleep(timeout.min(Duration::from_millis(1)));
        Ok(Wake::Ready)
    }
    fn drain(&mut self, f: &mut dyn FnMut(&Input)) -> Result<(), RunError> {
        for i in self.pending.drain(..) {
            f(&i);
        }
        Ok(())
    }
}

fn uav_scenario() -> Scenario {
    let mut sc = crate::support::load("uav_cluttered.toml");
    sc.run.duration_s = 1.0;
    sc.plant.noise.process_std = vec![0.05];
    sc.plant.noise.measurement_std = vec![0.01];
    sc.plant.noise.wind = vec![0.3, -0.2, 0.1];
    sc
}

/// A hover PD law on the measured state (deterministic, saturating at times).
fn hover_law(s: &State) -> Vec<f64> {
    let x = s.values();
    let h = 2.24 * 9.81 / 4.0;
    let fz = -4.0 * (x[2] - 1.0) - 3.0 * x[8];
    let roll = -2.0 * x[3] - 0.5 * x[9];
    let pitch = -2.0 * x[4] - 0.5 * x[10];
    vec![
        h + fz - pitch,
        h + fz + roll,
        h + fz + pitch,
        h + fz - roll + if s.seq.is_multiple_of(7) { 20.0 } else { 0.0 },
    ]
}

fn lockstep_once(
    sc: &Scenario,
    cfg: &LockstepConfig,
) -> (Vec<u8>, Vec<State>, Simulator, plant_sim::run::LoopStats) {
    let mut sim = Simulator::from_scenario(sc).unwrap();
    let mut link = LawLink::new(hover_law);
    let mut rec = TrajectoryWriter::new(Vec::new(), sim.nx(), sim.nu()).unwrap();
    let stats = run_lockstep(&mut sim, &mut link, &mut rec, cfg).unwrap();
    (rec.into_inner(), link.published, sim, stats)
}

#[test]
fn lockstep_runs_are_bit_identical_for_the_same_seed() {
    let sc = uav_scenario();
    let cfg = LockstepConfig::new(sc.run.duration_s, 100.0);
    let (csv1, pub1, sim1, st1) = lockstep_once(&sc, &cfg);
    let (csv2, pub2, sim2, _) = lockstep_once(&sc, &cfg);
    assert_eq!(csv1, csv2, "trajectory.csv must be byte-identical");
    assert_eq!(pub1.len(), pub2.len());
    for (a, b) in pub1.iter().zip(&pub2) {
        assert_eq!(a.seq, b.seq);
        assert!(
            a.x.iter()
                .zip(&b.x)
                .all(|(p, q)| p.to_bits() == q.to_bits())
        );
    }
    assert!(
        sim1.state()
            .iter()
            .zip(sim2.state())
            .all(|(p, q)| p.to_bits() == q.to_bits())
    );
    assert_eq!(st1.end, Some(EndReason::Duration));
    // Structure: 100 steps of 0.01 s, 2 substeps → 101 sample rows, 100 sub rows.
    let n = total_steps(1.0, 0.01);
    assert_eq!(n, 100);
    let text = String::from_utf8(csv1.clone()).unwrap();
    let rows: Vec<&str> = text.lines().collect();
    assert!(rows[0].starts_with("t,kind,seq,x0,"));
    assert!(rows[0].ends_with("x11,u0,u1,u2,u3,input_seq,flags,latency_us"));
    assert_eq!(rows.iter().filter(|r| r.contains(",sample,")).count(), 101);
    assert_eq!(rows.iter().filter(|r| r.contains(",sub,")).count(), 100);
    let c = sim1.counters();
    assert_eq!(
        (c.steps, c.inputs_applied, c.misses, c.rejections),
        (100, 100, 0, 0)
    );
    assert!(
        c.saturations >= 14,
        "the law saturates rotor 4 every 7th step: {c:?}"
    );
    // The final state is published once, flagged FINAL, with seq = 100.
    let last = pub1.last().unwrap();
    assert_eq!(
        (last.seq, last.flags & State::FLAG_FINAL),
        (100, State::FLAG_FINAL)
    );
    // The published (measured) state differs from the recorded truth: noise is on.
    assert!((pub1[50].x[0] - sim1.state()[0]).abs() > 0.0);
    // A different seed changes the trajectory.
    let mut sc3 = sc.clone();
    sc3.run.seed += 1;
    let (csv3, ..) = lockstep_once(&sc3, &cfg);
    assert_ne!(csv1, csv3);
}

#[test]
fn lockstep_counts_misses_ignores_stale_inputs_and_holds_safe_input() {
    let sc = uav_scenario();
    let mut cfg = LockstepConfig::new(0.1, 2.0);
    cfg.first_timeout = Duration::from_millis(2);
    let mut sim = Simulator::from_scenario(&sc).unwrap();
    let mut link = LawLink::new(hover_law);
    link.skip = vec![3, 4, 5, 6];
    link.send_stale = true;
    let mut rec = TrajectoryWriter::new(Vec::new(), sim.nx(), sim.nu()).unwrap();
    let stats = run_lockstep(&mut sim, &mut link, &mut rec, &cfg).unwrap();
    let c = sim.counters();
    assert_eq!(c.misses, 4);
    assert_eq!(
        c.safe_holds, 2,
        "misses 3 and 4 in a row hold the safe input"
    );
    assert_eq!(c.rejections, 0, "stale NaN inputs are ignored, not applied");
    assert!(stats.stale_inputs >= 5);
    let text = String::from_utf8(rec.into_inner()).unwrap();
    let flags_of = |seq: u64| -> u32 {
        let row = text
            .lines()
            .find(|r| r.contains(&format!(",sample,{seq},")))
            .unwrap();
        let cols: Vec<&str> = row.split(',').collect();
        cols[cols.len() - 2].parse().unwrap()
    };
    assert_eq!(flags_of(3) & flags::MISSED, flags::MISSED);
    assert_eq!(flags_of(5), flags::MISSED | flags::SAFE);
    assert_eq!(flags_of(7) & (flags::MISSED | flags::SAFE), 0);
}

/// A wind step changes the disturbance from the first sample at or after its time on:
/// until then the run is the one without the step, bit for bit; after it, the wind acts.
#[test]
fn wind_step_applies_from_its_sample_on() {
    let s = settings(vec![0.0; 8], 2, 0.25, 4);
    let model = || Box::new(BallPlate::new(BallPlateParams::default()));
    let mut plain = Simulator::new(model(), &s).unwrap();
    let mut stepped = Simulator::new(model(), &s).unwrap();
    stepped.set_wind_step(0.5, &[0.05, 0.0]).unwrap();
    assert!(stepped.set_wind_step(f64::NAN, &[0.05, 0.0]).is_err());
    assert!(stepped.set_wind_step(0.5, &[0.05]).is_err());
    stepped.set_wind_step(0.5, &[0.05, 0.0]).unwrap();
    for k in 0..4 {
        plain.advance(|_, _, _| {}).unwrap();
        stepped.advance(|_, _, _| {}).unwrap();
        if k < 2 {
            assert_eq!(plain.state(), stepped.state(), "before the step, k = {k}");
        }
    }
    assert!(stepped.state()[4] > plain.state()[4], "the wind pushes ṗ1");
}
