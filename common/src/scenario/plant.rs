//! `[plant]`: the model and its parameters, the initial state, integration and noise.

use serde::{Deserialize, Serialize};

/// Built-in plant models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// The paper's ball-on-plate, eq. (27): x=[p1 p2 θ1 θ2 ṗ1 ṗ2 θ̇1 θ̇2], u=[a1 a2], y=[p1 p2].
    BallPlate,
    /// Quadrotor, x=[ξ η ξ̇ η̇] (12), u=[f1..f4] rotor thrusts (N), y=[x y z ψ].
    Quadrotor,
    /// User matrices A, B, C, D from `[plant.linear]`.
    Linear,
}

/// `[plant.ball_plate]` — parameters of eq. (27).
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BallPlateParams {
    /// Ball mass, kg. Default 0.05.
    pub m: f64,
    /// Ball radius, m. Default 0.01.
    pub r: f64,
    /// Ball moment of inertia, kg·m². Default 2.5e-6.
    pub ib: f64,
    /// Gravity, m/s². Default 9.81.
    pub g: f64,
    /// Bound on the plate angular accelerations |a_i|, rad/s². Default 0.2.
    pub a_max: f64,
}

impl Default for BallPlateParams {
    fn default() -> Self {
        BallPlateParams {
            m: 0.05,
            r: 0.01,
            ib: 2.5e-6,
            g: 9.81,
            a_max: 0.2,
        }
    }
}

/// `[plant.quadrotor]` — rigid body, "+" rotor layout.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct QuadrotorParams {
    /// Mass, kg. Default 2.24.
    pub m: f64,
    /// Arm length (centre to rotor), m. Default 0.332.
    pub l: f64,
    /// Inertia about body x at the centre of mass, kg·m². Default 0.0363.
    pub ixx: f64,
    /// Inertia about body y, kg·m². Default 0.0363.
    pub iyy: f64,
    /// Inertia about body z, kg·m². Default 0.0615.
    pub izz: f64,
    /// Rotor drag-torque coefficient τ = k_τ f, m. Default 0.005.
    pub k_tau: f64,
    /// Gravity, m/s². Default 9.81.
    pub g: f64,
    /// Minimum rotor thrust, N. Default 0.
    pub f_min: f64,
    /// Maximum rotor thrust, N. Default 12.
    pub f_max: f64,
    /// Centre of mass relative to the geometric centre, body frame, m (simulation only). Default (0,0,−0.03).
    pub r_g: [f64; 3],
}

impl Default for QuadrotorParams {
    fn default() -> Self {
        QuadrotorParams {
            m: 2.24,
            l: 0.332,
            ixx: 0.0363,
            iyy: 0.0363,
            izz: 0.0615,
            k_tau: 0.005,
            g: 9.81,
            f_min: 0.0,
            f_max: 12.0,
            r_g: [0.0, 0.0, -0.03],
        }
    }
}

/// Whether `[plant.linear]` matrices are continuous (ẋ=Ax+Bu) or discrete (x⁺=Ax+Bu at Ts).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeDomain {
    /// ẋ = A x + B u.
    #[default]
    Continuous,
    /// x(k+1) = A x(k) + B u(k) with the controller's Ts.
    Discrete,
}

/// `[plant.linear]` — a user's linear plant.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LinearParams {
    /// nx × nx, row-major rows.
    pub a: Vec<Vec<f64>>,
    /// nx × nu.
    pub b: Vec<Vec<f64>>,
    /// ny × nx.
    pub c: Vec<Vec<f64>>,
    /// ny × nu; default zero.
    #[serde(default)]
    pub d: Option<Vec<Vec<f64>>>,
    /// `continuous` (default) or `discrete`.
    #[serde(default)]
    pub time: TimeDomain,
    /// Actuator lower limits (nu); default unbounded.
    #[serde(default)]
    pub u_min: Option<Vec<f64>>,
    /// Actuator upper limits (nu); default unbounded.
    #[serde(default)]
    pub u_max: Option<Vec<f64>>,
}

/// `[plant.noise]` — all off by default; seeded by `run.seed`.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Std-dev of additive white process noise on ẋ, per state (or one value for all), state units/s.
    pub process_std: Vec<f64>,
    /// Std-dev of additive measurement noise on the published state, per state (or one value), state units.
    pub measurement_std: Vec<f64>,
    /// Constant disturbance force in the world frame (quadrotor: N; ball: m/s² on p̈). Empty = none.
    pub wind: Vec<f64>,
    /// A step of the disturbance: from simulation time `t_s` on, `wind` replaces
    /// `plant.noise.wind`. Absent = none.
    pub wind_step: Option<WindStep>,
}

/// `plant.noise.wind_step`: the disturbance changes once, at a given time.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct WindStep {
    /// Simulation time of the step, s (≥ 0).
    pub t_s: f64,
    /// The disturbance from then on (same units and length as `plant.noise.wind`).
    pub wind: Vec<f64>,
}

/// `plant.failsafe`: what the plant applies once the controller is presumed gone
/// (3 consecutive missed inputs, or the controller's node reported dead).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FailsafeKind {
    /// A stabilising law of the plant's own about the state where the failsafe engaged
    /// (quadrotor only: a position/attitude hold that brings the vehicle to rest).
    Hold,
    /// Hold `plant.safe_input` open-loop.
    Constant,
}

/// `[plant]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// `ball_plate`, `quadrotor` or `linear`.
    pub model: ModelKind,
    /// Initial state (nx).
    pub x0: Vec<f64>,
    /// RK4 substeps per sample. Default 10.
    #[serde(default = "d_substeps")]
    pub substeps: u32,
    /// Ball-on-plate parameters.
    #[serde(default)]
    pub ball_plate: BallPlateParams,
    /// Quadrotor parameters.
    #[serde(default)]
    pub quadrotor: QuadrotorParams,
    /// Linear plant matrices (required for `model = "linear"`).
    #[serde(default)]
    pub linear: Option<LinearParams>,
    /// Noise and disturbances.
    #[serde(default)]
    pub noise: NoiseConfig,
    /// Input held when the controller is gone (nu). Default zero, or hover thrust for the quadrotor.
    #[serde(default)]
    pub safe_input: Option<Vec<f64>>,
    /// Failsafe once the controller is gone. Default `hold` for the quadrotor, `constant` otherwise.
    #[serde(default)]
    pub failsafe: Option<FailsafeKind>,
    /// Custom plant process to launch instead of plant-sim (argv), e.g. `["python3", "plant.py"]`.
    #[serde(default)]
    pub command: Option<Vec<String>>,
}

fn d_substeps() -> u32 {
    10
}

impl PlantConfig {
    /// (nx, nu, ny) of the configured model.
    pub fn dims(&self) -> (usize, usize, usize) {
        match self.model {
            ModelKind::BallPlate => (8, 2, 2),
            ModelKind::Quadrotor => (12, 4, 4),
            ModelKind::Linear => match &self.linear {
                Some(l) => (l.a.len(), l.b.first().map_or(0, |r| r.len()), l.c.len()),
                None => (0, 0, 0),
            },
        }
    }

    /// Actuator limits (u_min, u_max) of the configured model (±inf where unbounded).
    pub fn actuator_limits(&self) -> (Vec<f64>, Vec<f64>) {
        let (_, nu, _) = self.dims();
        match self.model {
            ModelKind::BallPlate => {
                let a = self.ball_plate.a_max;
                (vec![-a; 2], vec![a; 2])
            }
            ModelKind::Quadrotor => (vec![self.quadrotor.f_min; 4], vec![self.quadrotor.f_max; 4]),
            ModelKind::Linear => {
                let l = self.linear.as_ref();
                (
                    l.and_then(|l| l.u_min.clone())
                        .unwrap_or_else(|| vec![f64::NEG_INFINITY; nu]),
                    l.and_then(|l| l.u_max.clone())
                        .unwrap_or_else(|| vec![f64::INFINITY; nu]),
                )
            }
        }
    }

    /// The failsafe in effect: the configured one, or the model's default
    /// (`hold` for the quadrotor, the only model with a hold law; `constant` otherwise).
    pub fn failsafe(&self) -> FailsafeKind {
        self.failsafe.unwrap_or(match self.model {
            ModelKind::Quadrotor => FailsafeKind::Hold,
            _ => FailsafeKind::Constant,
        })
    }

    /// The input the plant holds when no controller answers.
    pub fn safe_input(&self) -> Vec<f64> {
        if let Some(u) = &self.safe_input {
            return u.clone();
        }
        let (_, nu, _) = self.dims();
        match self.model {
            ModelKind::Quadrotor => vec![self.quadrotor.m * self.quadrotor.g / 4.0; 4],
            _ => vec![0.0; nu],
        }
    }
}
