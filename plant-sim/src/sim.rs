//! The pure simulation core: RK4 with substeps, zero-order-hold input,
//! saturation, input rejection and seeded noise. No I/O, no clocks.
//!
//! # Integration
//! One sample of length Ts is split into `substeps` RK4 steps of h = Ts/substeps
//! with the input held constant (ZOH). A discrete-time model
//! ([`TimeDomain::Discrete`]) is stepped once per sample, x⁺ = f(x, u).
//!
//! # Input handling ([`Simulator::set_input`])
//! * wrong dimension or a non-finite entry → rejected: the last good input is held,
//!   [`flags::REJECTED`] is returned and counted;
//! * otherwise every entry is clamped to the actuator limits; if any was clamped
//!   [`flags::SATURATED`] is returned and counted.
//!
//! # Noise (all off by default, seeded by `run.seed`)
//! * process noise: before every RK4 substep a vector w ~ N(0, diag σ_p²) is drawn
//!   and added to ẋ in all four stages (piecewise-constant noise on ẋ, held over the
//!   substep; discrete plants add it to x⁺). σ_p in state units / s;
//! * measurement noise: [`Simulator::measure`] adds v ~ N(0, diag σ_m²) to the true
//!   state; the recorded trajectory is always the true one;
//! * wind: a constant disturbance set on the model ([`Model::set_disturbance`]); with
//!   `plant.noise.wind_step` it is replaced once, at the first sample at or after the
//!   step's time (so within a sample the disturbance is constant).
//!
//! Process and measurement noise use independent ChaCha8 streams derived from the
//! seed, so turning one on does not change the other's draws.

use common::Scenario;
use common::scenario::TimeDomain;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use common::scenario::{FailsafeKind, ModelKind};
use models::{Model, ModelError, build_model};

use crate::failsafe::{FailsafeLaw, HoldPoint, QuadrotorHold};

/// Bit flags of an applied input (the `flags` column of `trajectory.csv`).
pub mod flags {
    /// The input was clamped to the actuator limits.
    pub const SATURATED: u32 = 1;
    /// No answering input arrived in time; the previous one was held.
    pub const MISSED: u32 = 2;
    /// The input was rejected (non-finite or wrong dimension); the last good one was held.
    pub const REJECTED: u32 = 4;
    /// The controller is presumed dead; the failsafe is applied.
    pub const SAFE: u32 = 8;
    /// Inputs received for this sample were discarded (another run's token, malformed,
    /// or a seq not awaited) besides the one the row shows (see `crate::gate`).
    pub const DISCARDED: u32 = 16;
}

/// Number of consecutive misses after which the safe input is held.
pub const MISSES_BEFORE_SAFE: u32 = 3;

/// Why a simulator could not be built or stepped.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The model could not be built.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Inconsistent settings.
    #[error("simulator settings: {0}")]
    Settings(String),
    /// The state became non-finite.
    #[error("state diverged at step {step}: x[{index}] = {value}")]
    Diverged {
        /// Sample index k at which it was detected.
        step: u64,
        /// First offending entry.
        index: usize,
        /// Its value.
        value: f64,
    },
}

/// Simulator settings, usually taken from a scenario.
#[derive(Debug, Clone)]
pub struct SimSettings {
    /// Sample time Ts, s.
    pub ts: f64,
    /// RK4 substeps per sample (≥ 1).
    pub substeps: u32,
    /// Seed of the noise streams.
    pub seed: u64,
    /// Initial state (nx).
    pub x0: Vec<f64>,
    /// Process-noise std-dev per state (empty = off, one value = all states).
    pub process_std: Vec<f64>,
    /// Measurement-noise std-dev per state (empty = off, one value = all states).
    pub measurement_std: Vec<f64>,
    /// Constant disturbance for [`Model::set_disturbance`] (empty = none).
    pub wind: Vec<f64>,
    /// Actuator lower limits (nu).
    pub u_min: Vec<f64>,
    /// Actuator upper limits (nu).
    pub u_max: Vec<f64>,
    /// Input held before the first input arrives, and after [`MISSES_BEFORE_SAFE`] misses
    /// under [`FailsafeLaw::Constant`] (nu).
    pub safe_input: Vec<f64>,
    /// What the plant applies after [`MISSES_BEFORE_SAFE`] misses.
    pub failsafe: FailsafeLaw,
}

impl SimSettings {
    /// Settings of a (validated) scenario: Ts = `controller.ts`, the `[plant]` section, `run.seed`.
    pub fn from_scenario(sc: &Scenario) -> Self {
        let p = &sc.plant;
        let (u_min, u_max) = p.actuator_limits();
        SimSettings {
            ts: sc.controller.ts,
            substeps: p.substeps,
            seed: sc.run.seed,
            x0: p.x0.clone(),
            process_std: p.noise.process_std.clone(),
            measurement_std: p.noise.measurement_std.clone(),
            wind: p.noise.wind.clone(),
            u_min,
            u_max,
            safe_input: p.safe_input(),
            failsafe: match (p.failsafe(), p.model) {
                (FailsafeKind::Hold, ModelKind::Quadrotor) => {
                    FailsafeLaw::QuadrotorHold(QuadrotorHold::new(p.quadrotor))
                }
                // Validation allows `hold` only for the quadrotor.
                _ => FailsafeLaw::Constant,
            },
        }
    }
}

/// Event counters of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counters {
    /// Samples integrated.
    pub steps: u64,
    /// Inputs accepted (possibly after saturation).
    pub inputs_applied: u64,
    /// Inputs clamped to the actuator limits.
    pub saturations: u64,
    /// Inputs rejected (non-finite or wrong dimension).
    pub rejections: u64,
    /// Samples with no answering input (previous input held).
    pub misses: u64,
    /// Samples on which the safe input was held.
    pub safe_holds: u64,
}

fn expand(v: &[f64], n: usize, what: &str) -> Result<Vec<f64>, SimError> {
    match v.len() {
        0 => Ok(vec![0.0; n]),
        1 => Ok(vec![v[0]; n]),
        m if m == n => Ok(v.to_vec()),
        m => Err(SimError::Settings(format!(
            "{what} has {m} entries, expected 0, 1 or {n}"
        ))),
    }
}

/// The plant simulator: true state, held input, noise streams and counters.
pub struct Simulator {
    model: Box<dyn Model>,
    discrete: bool,
    ts: f64,
    substeps: u32,
    x: Vec<f64>,
    u: Vec<f64>,
    last_good: Vec<f64>,
    u_min: Vec<f64>,
    u_max: Vec<f64>,
    safe: Vec<f64>,
    failsafe: FailsafeLaw,
    /// Where the hold engaged (`None` while the controller is in charge).
    hold_point: Option<HoldPoint>,
    process_std: Vec<f64>,
    measurement_std: Vec<f64>,
    process_on: bool,
    measurement_on: bool,
    rng_process: ChaCha8Rng,
    rng_measurement: ChaCha8Rng,
    consecutive_misses: u32,
    k: u64,
    counters: Counters,
    // RK4 work buffers, allocated once.
    k1: Vec<f64>,
    k2: Vec<f64>,
    k3: Vec<f64>,
    k4: Vec<f64>,
    tmp: Vec<f64>,
    w: Vec<f64>,
    /// The pending wind step: (sample index from which it applies, the new wind).
    wind_step: Option<(u64, Vec<f64>)>,
}

impl Simulator {
    /// Builds a simulator around `model` (the truth model).
    pub fn new(mut model: Box<dyn Model>, s: &SimSettings) -> Result<Self, SimError> {
        let (nx, nu) = (model.nx(), model.nu());
        if !(s.ts.is_finite() && s.ts > 0.0) {
            return Err(SimError::Settings(format!("Ts = {} must be > 0", s.ts)));
        }
        if s.substeps == 0 {
            return Err(SimError::Settings("substeps must be ≥ 1".into()));
        }
        for (what, v, n) in [
            ("x0", &s.x0, nx),
            ("u_min", &s.u_min, nu),
            ("u_max", &s.u_max, nu),
            ("safe_input", &s.safe_input, nu),
        ] {
            if v.len() != n {
                return Err(SimError::Settings(format!(
                    "{what} has {} entries, expected {n}",
                    v.len()
                )));
            }
        }
        if let Some(i) = s.x0.iter().position(|v| !v.is_finite()) {
            return Err(SimError::Settings(format!("x0[{i}] is not finite")));
        }
        if matches!(s.failsafe, FailsafeLaw::QuadrotorHold(_)) && (nx, nu) != (12, 4) {
            return Err(SimError::Settings(format!(
                "failsafe = \"hold\" is the quadrotor's law (nx = 12, nu = 4), not for nx = {nx}, nu = {nu}"
            )));
        }
        model.set_disturbance(&s.wind)?;
        let process_std = expand(&s.process_std, nx, "process_std")?;
        let measurement_std = expand(&s.measurement_std, nx, "measurement_std")?;
        let mut rng_process = ChaCha8Rng::seed_from_u64(s.seed);
        rng_process.set_stream(1);
        let mut rng_measurement = ChaCha8Rng::seed_from_u64(s.seed);
        rng_measurement.set_stream(2);
        let safe: Vec<f64> = s
            .safe_input
            .iter()
            .zip(s.u_min.iter().zip(&s.u_max))
            .map(|(v, (lo, hi))| v.clamp(*lo, *hi))
            .collect();
        Ok(Simulator {
            discrete: model.time_domain() == TimeDomain::Discrete,
            model,
            ts: s.ts,
            substeps: s.substeps,
            x: s.x0.clone(),
            u: safe.clone(),
            last_good: safe.clone(),
            u_min: s.u_min.clone(),
            u_max: s.u_max.clone(),
            safe,
            failsafe: s.failsafe,
            hold_point: None,
            process_on: process_std.iter().any(|v| *v > 0.0),
            measurement_on: measurement_std.iter().any(|v| *v > 0.0),
            process_std,
            measurement_std,
            rng_process,
            rng_measurement,
            consecutive_misses: 0,
            k: 0,
            counters: Counters::default(),
            k1: vec![0.0; nx],
            k2: vec![0.0; nx],
            k3: vec![0.0; nx],
            k4: vec![0.0; nx],
            tmp: vec![0.0; nx],
            w: vec![0.0; nx],
            wind_step: None,
        })
    }

    /// Schedules a change of the disturbance to `wind` from simulation time `t_s` on
    /// (the first sample k with k·Ts ≥ t_s); checked against the model now.
    pub fn set_wind_step(&mut self, t_s: f64, wind: &[f64]) -> Result<(), SimError> {
        if !(t_s.is_finite() && t_s >= 0.0) {
            return Err(SimError::Settings(format!(
                "wind_step.t_s = {t_s} must be finite and ≥ 0"
            )));
        }
        let dim = self.model.disturbance_dim();
        if wind.len() != dim || !wind.iter().all(|v| v.is_finite()) {
            return Err(SimError::Settings(format!(
                "wind_step.wind must have {dim} finite entries, got {wind:?}"
            )));
        }
        let k = (t_s / self.ts - 1e-9).ceil().max(0.0) as u64;
        self.wind_step = Some((k, wind.to_vec()));
        Ok(())
    }

    /// Builds the truth model (`build_model(.., false)`) and simulator of a validated scenario.
    pub fn from_scenario(sc: &Scenario) -> Result<Self, SimError> {
        let mut sim = Self::new(
            build_model(&sc.plant, false)?,
            &SimSettings::from_scenario(sc),
        )?;
        if let Some(ws) = &sc.plant.noise.wind_step {
            sim.set_wind_step(ws.t_s, &ws.wind)?;
        }
        Ok(sim)
    }

    /// The model.
    pub fn model(&self) -> &dyn Model {
        self.model.as_ref()
    }
    /// State dimension.
    pub fn nx(&self) -> usize {
        self.x.len()
    }
    /// Input dimension.
    pub fn nu(&self) -> usize {
        self.u.len()
    }
    /// Current sample index k.
    pub fn k(&self) -> u64 {
        self.k
    }
    /// Sample time Ts, s.
    pub fn ts(&self) -> f64 {
        self.ts
    }
    /// Substeps per sample (1 for a discrete plant).
    pub fn substeps(&self) -> u32 {
        if self.discrete { 1 } else { self.substeps }
    }
    /// Simulation time k·Ts, s.
    pub fn t(&self) -> f64 {
        self.k as f64 * self.ts
    }
    /// The true state x(k).
    pub fn state(&self) -> &[f64] {
        &self.x
    }
    /// The input currently held (applied over the next sample).
    pub fn input(&self) -> &[f64] {
        &self.u
    }
    /// The counters so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Writes the measured state (true state + measurement noise) into `out` (nx).
    pub fn measure(&mut self, out: &mut [f64]) {
        out.copy_from_slice(&self.x);
        if self.measurement_on {
            for (o, s) in out.iter_mut().zip(&self.measurement_std) {
                let n: f64 = StandardNormal.sample(&mut self.rng_measurement);
                *o += s * n;
            }
        }
    }

    /// Validates, saturates and holds `u` for the next sample; returns its [`flags`].
    pub fn set_input(&mut self, u: &[f64]) -> u32 {
        if u.len() != self.u.len() || u.iter().any(|v| !v.is_finite()) {
            return self.reject();
        }
        self.consecutive_misses = 0;
        self.hold_point = None;
        let mut saturated = false;
        for i in 0..u.len() {
            let c = u[i].clamp(self.u_min[i], self.u_max[i]);
            saturated |= c != u[i];
            self.u[i] = c;
        }
        self.last_good.copy_from_slice(&self.u);
        self.counters.inputs_applied += 1;
        if saturated {
            self.counters.saturations += 1;
            flags::SATURATED
        } else {
            0
        }
    }

    /// Rejects an invalid input: counts it and holds the last good input. Returns [`flags::REJECTED`].
    pub fn reject(&mut self) -> u32 {
        self.consecutive_misses = 0;
        self.counters.rejections += 1;
        self.u.copy_from_slice(&self.last_good);
        flags::REJECTED
    }

    /// Records that no answering input arrived: holds the last good input, or applies
    /// the failsafe after [`MISSES_BEFORE_SAFE`] consecutive misses. Returns its [`flags`].
    pub fn miss(&mut self) -> u32 {
        self.counters.misses += 1;
        self.consecutive_misses = self.consecutive_misses.saturating_add(1);
        if self.consecutive_misses >= MISSES_BEFORE_SAFE {
            self.counters.safe_holds += 1;
            self.apply_failsafe();
            flags::MISSED | flags::SAFE
        } else {
            self.u.copy_from_slice(&self.last_good);
            flags::MISSED
        }
    }

    /// The failsafe input for the current state: the safe input, or the hold law about
    /// the point where the hold engaged (the current state, the first time).
    fn apply_failsafe(&mut self) {
        match &self.failsafe {
            FailsafeLaw::Constant => self.u.copy_from_slice(&self.safe),
            FailsafeLaw::QuadrotorHold(h) => {
                let at = *self
                    .hold_point
                    .get_or_insert_with(|| HoldPoint::of(&self.x));
                h.input(&self.x, &at, &mut self.u);
            }
        }
    }

    /// Where the hold law engaged, while it is in charge.
    pub fn hold_point(&self) -> Option<HoldPoint> {
        self.hold_point
    }

    /// Holds the safe input for the next sample without counting a miss (start-up, shutdown).
    pub fn hold_safe(&mut self) {
        self.u.copy_from_slice(&self.safe);
    }

    /// Integrates from k to k+1 with the held input. `on_sub(j, t, x)` is called at
    /// the interior substep points j = 1..substeps−1 (t = k·Ts + j·h).
    pub fn advance(&mut self, mut on_sub: impl FnMut(u32, f64, &[f64])) -> Result<(), SimError> {
        let n = self.x.len();
        if let Some((k, _)) = &self.wind_step
            && self.k >= *k
            && let Some((_, wind)) = self.wind_step.take()
        {
            self.model.set_disturbance(&wind)?;
        }
        if self.discrete {
            self.draw_process_noise();
            self.model.f(&self.x, &self.u, &mut self.k1);
            for i in 0..n {
                self.x[i] = self.k1[i] + self.w[i];
            }
        } else {
            let h = self.ts / self.substeps as f64;
            for j in 1..=self.substeps {
                self.draw_process_noise();
                self.rk4_step(h);
                if j < self.substeps {
                    let t = self.k as f64 * self.ts + j as f64 * h;
                    on_sub(j, t, &self.x);
                }
            }
        }
        self.k += 1;
        self.counters.steps += 1;
        if let Some(i) = self.x.iter().position(|v| !v.is_finite()) {
            return Err(SimError::Diverged {
                step: self.k,
                index: i,
                value: self.x[i],
            });
        }
        Ok(())
    }

    fn draw_process_noise(&mut self) {
        if self.process_on {
            for (w, s) in self.w.iter_mut().zip(&self.process_std) {
                let n: f64 = StandardNormal.sample(&mut self.rng_process);
                *w = s * n;
            }
        }
    }

    /// One classical RK4 step of length h on ẋ = f(x, u) + w.
    fn rk4_step(&mut self, h: f64) {
        let n = self.x.len();
        let (m, u, w) = (&self.model, &self.u, &self.w);
        m.f(&self.x, u, &mut self.k1);
        for i in 0..n {
            self.k1[i] += w[i];
            self.tmp[i] = self.x[i] + 0.5 * h * self.k1[i];
        }
        m.f(&self.tmp, u, &mut self.k2);
        for i in 0..n {
            self.k2[i] += w[i];
            self.tmp[i] = self.x[i] + 0.5 * h * self.k2[i];
        }
        m.f(&self.tmp, u, &mut self.k3);
        for i in 0..n {
            self.k3[i] += w[i];
            self.tmp[i] = self.x[i] + h * self.k3[i];
        }
        m.f(&self.tmp, u, &mut self.k4);
        for i in 0..n {
            self.k4[i] += w[i];
            self.x[i] += h / 6.0 * (self.k1[i] + 2.0 * self.k2[i] + 2.0 * self.k3[i] + self.k4[i]);
        }
    }
}
