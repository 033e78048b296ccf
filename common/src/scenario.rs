//! Typed scenario files (TOML): the single source of truth for all three processes.
//!
//! A scenario is loaded with [`Scenario::load`], which parses with
//! `deny_unknown_fields`, resolves relative paths against the scenario file's
//! folder and runs [`Scenario::validate`]. Every error names the field and the
//! offending value.
//!
//! # Sections
//! * `[run]` — [`RunConfig`]: duration, mode, seed, output directory.
//! * `[plant]` — [`PlantConfig`]: model, parameters, `x0`, RK4 substeps, noise.
//! * `[controller]` — [`ControllerConfig`]: Ts, N, weights, bounds, target, avoidance.
//! * `[sensor]` (optional) — [`SensorConfig`]: map, range, mode, beams.
//!
//! Units are SI throughout: seconds, metres, radians, newtons, kilograms.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::map::Map;
use crate::msg::{MAX_INPUT, MAX_OBSTACLES, MAX_OUTPUT, MAX_STATE};

/// Why a scenario was rejected.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read scenario `{path}`: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// TOML syntax, an unknown key or a wrong type (the message names the key and line).
    #[error("cannot parse scenario `{path}`: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A field has an invalid value.
    #[error("invalid scenario field `{field}` = {value}: {reason}")]
    Invalid {
        /// Dotted key of the field, e.g. `controller.q`.
        field: String,
        /// The offending value, formatted.
        value: String,
        /// Why it is rejected.
        reason: String,
    },
}

impl ScenarioError {
    /// The dotted field name for `Invalid`, `None` otherwise.
    pub fn field(&self) -> Option<&str> {
        match self {
            ScenarioError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}

fn invalid(
    field: impl Into<String>,
    value: impl Serialize,
    reason: impl Into<String>,
) -> ScenarioError {
    ScenarioError::Invalid {
        field: field.into(),
        value: serde_json::to_string(&value).unwrap_or_else(|_| "?".into()),
        reason: reason.into(),
    }
}

type Res = Result<(), ScenarioError>;

/// A complete scenario.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Run settings.
    pub run: RunConfig,
    /// The plant.
    pub plant: PlantConfig,
    /// The controller.
    pub controller: ControllerConfig,
    /// The obstacle sensor; absent means no lidar-sim process.
    #[serde(default)]
    pub sensor: Option<SensorConfig>,
    /// Folder of the scenario file (relative paths resolve against it). Not read from TOML.
    #[serde(skip)]
    pub base_dir: PathBuf,
    /// The scenario file itself. Not read from TOML.
    #[serde(skip)]
    pub source: PathBuf,
}

/// Whether the plant waits for each input (deterministic) or runs on a wall clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RunMode {
    /// Publish state k, wait for the input answering k, integrate. Deterministic.
    #[default]
    Lockstep,
    /// Advance on a periodic absolute-time timer; apply the newest input.
    Realtime,
}

/// What the supervisor does when a process dies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RestartPolicy {
    /// Report and stop the run.
    #[default]
    Never,
    /// Restart the failed process, at most `run.max_restarts` times.
    OnFailure,
}

/// `[run]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Simulated duration, s. Must be > 0.
    pub duration_s: f64,
    /// `lockstep` (default) or `realtime`.
    #[serde(default)]
    pub mode: RunMode,
    /// Seed of every random stream (noise, sensor faults). Default 0.
    #[serde(default)]
    pub seed: u64,
    /// Output folder, relative to the scenario file. Default `../runs/<scenario name>`.
    #[serde(default)]
    pub output_dir: Option<PathBuf>,
    /// Lockstep: how long the plant waits for the answering input before holding the last one, ms. Default 2000.
    #[serde(default = "d_lockstep_timeout")]
    pub lockstep_timeout_ms: f64,
    /// Supervisor restart policy. Default `never`.
    #[serde(default)]
    pub restart: RestartPolicy,
    /// Maximum restarts per process under `on_failure`. Default 3.
    #[serde(default = "d_max_restarts")]
    pub max_restarts: u32,
}

fn d_lockstep_timeout() -> f64 {
    2000.0
}
fn d_max_restarts() -> u32 {
    3
}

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

/// Discretisation of a continuous prediction model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Discretization {
    /// Exact zero-order hold (matrix exponential). Default.
    #[default]
    Zoh,
    /// Forward Euler, A_d = I + Ts A (the paper's choice).
    Euler,
}

/// Terminal ingredient.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Terminal {
    /// x(N) = x_a (the paper's Remark 1).
    #[default]
    Equality,
    /// (x(N), θ) ∈ Ω_tᵃ, the invariant set for tracking (Assumption 5c).
    InvariantSet,
}

/// A weight matrix: a diagonal (list of numbers) or a full square matrix (list of rows).
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(untagged)]
pub enum Weight {
    /// Diagonal entries.
    Diag(Vec<f64>),
    /// Full matrix, row-major rows.
    Full(Vec<Vec<f64>>),
}

impl Weight {
    /// Dimension of the square matrix.
    pub fn dim(&self) -> usize {
        match self {
            Weight::Diag(d) => d.len(),
            Weight::Full(m) => m.len(),
        }
    }

    /// Dense row-major copy.
    pub fn dense(&self) -> Vec<Vec<f64>> {
        match self {
            Weight::Diag(d) => (0..d.len())
                .map(|i| {
                    (0..d.len())
                        .map(|j| if i == j { d[i] } else { 0.0 })
                        .collect()
                })
                .collect(),
            Weight::Full(m) => m.clone(),
        }
    }

    fn check(&self, field: &str, n: usize, definite: bool) -> Res {
        if self.dim() != n {
            return Err(invalid(
                field,
                self,
                format!(
                    "must be {n}×{n} (or {n} diagonal entries), got dimension {}",
                    self.dim()
                ),
            ));
        }
        let m = self.dense();
        for (i, row) in m.iter().enumerate() {
            if row.len() != n {
                return Err(invalid(
                    format!("{field}[{i}]"),
                    row,
                    format!("row must have {n} entries"),
                ));
            }
            check_finite_vec(&format!("{field}[{i}]"), row)?;
        }
        let mat = nalgebra::DMatrix::from_fn(n, n, |i, j| m[i][j]);
        let asym = (&mat - mat.transpose()).abs().max();
        if asym > 1e-9 * mat.abs().max().max(1.0) {
            return Err(invalid(
                field,
                self,
                format!("must be symmetric (asymmetry {asym:.3e})"),
            ));
        }
        let eig = nalgebra::SymmetricEigen::new(mat).eigenvalues;
        let min = eig.min();
        if definite && min <= 0.0 {
            return Err(invalid(
                field,
                self,
                format!("must be positive definite (min eigenvalue {min:.3e})"),
            ));
        }
        if !definite && min < -1e-12 {
            return Err(invalid(
                field,
                self,
                format!("must be positive semidefinite (min eigenvalue {min:.3e})"),
            ));
        }
        Ok(())
    }
}

/// A linearisation point of the built-in nonlinear model.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LinPoint {
    /// State (nx).
    pub x: Vec<f64>,
    /// Input (nu).
    pub u: Vec<f64>,
}

/// General constraint rows H·[x; u] ≤ h on every stage.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GeneralRows {
    /// Rows of H, each of length nx + nu.
    pub h: Vec<Vec<f64>>,
    /// Right-hand side h.
    pub rhs: Vec<f64>,
}

/// One entry of the set-point schedule.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SetpointChange {
    /// Simulation time at which the target changes, s.
    pub t_s: f64,
    /// New target output (ny).
    pub target: Vec<f64>,
}

/// Exponent ε of the penalty F = Σ max(0, g)^ε.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(try_from = "u8", into = "u8")]
pub enum Epsilon {
    /// ε = 1 (exact penalty).
    One,
    /// ε = 2 (smooth quadratic penalty). Default.
    #[default]
    Two,
}

impl TryFrom<u8> for Epsilon {
    type Error = String;
    fn try_from(v: u8) -> Result<Self, String> {
        match v {
            1 => Ok(Epsilon::One),
            2 => Ok(Epsilon::Two),
            _ => Err(format!("epsilon must be 1 or 2, got {v}")),
        }
    }
}

impl From<Epsilon> for u8 {
    fn from(e: Epsilon) -> u8 {
        match e {
            Epsilon::One => 1,
            Epsilon::Two => 2,
        }
    }
}

/// A region known in advance (static), in the coordinates of the avoidance outputs.
///
/// The dimension of every vector/matrix is the number of `avoidance.outputs`.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum Region {
    /// Keep out of a ball: g = r² − ‖p − c‖².
    Sphere {
        /// Centre.
        center: Vec<f64>,
        /// Radius, > 0.
        radius: f64,
        /// Weight μ_i; default `avoidance.mu`.
        #[serde(default)]
        mu: Option<f64>,
    },
    /// Keep out of an ellipsoid {p : (p−c)ᵀE(p−c) ≤ 1}: g = 1 − (p−c)ᵀE(p−c).
    Ellipsoid {
        /// Centre.
        center: Vec<f64>,
        /// Shape matrix E (symmetric positive definite).
        shape: Vec<Vec<f64>>,
        /// Weight μ_i; default `avoidance.mu`.
        #[serde(default)]
        mu: Option<f64>,
    },
    /// Keep out of an oriented box (penetration depth of the margin-inflated box).
    Box {
        /// Centre.
        center: Vec<f64>,
        /// Half extents along the box axes, > 0.
        half_extents: Vec<f64>,
        /// Rotation (box → world), default identity.
        #[serde(default)]
        rotation: Option<Vec<Vec<f64>>>,
        /// Weight μ_i; default `avoidance.mu`.
        #[serde(default)]
        mu: Option<f64>,
    },
    /// Stay inside a union of ellipsoids Y_i = {p : (p−c)ᵀE_i(p−c) ≤ 1} (the ball-on-plate plate):
    /// F = (Π_i max(0, g_i))^ε with g_i = (p−c)ᵀE_i(p−c) − 1 + margin.
    KeepInEllipses {
        /// Common centre.
        center: Vec<f64>,
        /// Shape matrices E_i (symmetric positive definite).
        shapes: Vec<Vec<Vec<f64>>>,
        /// Weight μ_i; default `avoidance.mu`.
        #[serde(default)]
        mu: Option<f64>,
    },
}

/// `[controller.avoidance]`.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct AvoidanceConfig {
    /// Default penalty weight μ of static regions. Default 0.
    pub mu: f64,
    /// Penalty weight μ of each sensed obstacle. Default 0.
    pub sensed_mu: f64,
    /// Exponent ε ∈ {1, 2}. Default 2.
    pub epsilon: Epsilon,
    /// Safety margin σ (m for keep-out; dimensionless level for `keep_in_ellipses`). Default 0.
    pub margin: f64,
    /// Output components the regions act on (indices into y). Default: all outputs, up to 3.
    pub outputs: Option<Vec<usize>>,
    /// Static regions known in advance.
    pub regions: Vec<Region>,
    /// Capacity for sensed obstacles in the QP (rows are allocated once). Default 8, ≤ 32.
    pub max_sensed: usize,
}

impl Default for AvoidanceConfig {
    fn default() -> Self {
        AvoidanceConfig {
            mu: 0.0,
            sensed_mu: 0.0,
            epsilon: Epsilon::Two,
            margin: 0.0,
            outputs: None,
            regions: Vec::new(),
            max_sensed: 8,
        }
    }
}

/// QP backend for the SQP iterations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum QpBackend {
    /// Clarabel interior point (the reference; no warm start in 0.11).
    Clarabel,
    /// Structure-exploiting interior point (block-tridiagonal-arrow LDLᵀ over
    /// stages, equilibrated, warm-started). The default: same cost per
    /// iteration as Clarabel here, half the iterations or fewer.
    #[default]
    Structured,
}

/// `[controller.solver]`.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SolverConfig {
    /// QP backend. Default `structured`.
    pub qp_backend: QpBackend,
    /// Maximum SQP (convexify-and-solve) iterations per step. Default 3.
    pub max_sqp_iters: u32,
    /// Relative cost decrease below which the SQP loop stops. Default 1e-4.
    pub sqp_tol: f64,
    /// QP tolerance (relative gap and feasibility). Default 1e-8: the exact L1
    /// penalties turn a primal residual r into up to ρ·r (`soft_weight` = 1e6) of
    /// V_N, so 1e-6 left plans up to 0.4 % above the optimum near the set point.
    /// It is also the dead zone of those penalties in the controller's V_N: a row
    /// that a plan misses by less than `qp_tol`·(1 + the magnitudes of its terms)
    /// is rounding and not priced.
    pub qp_tol: f64,
    /// Maximum interior-point iterations per QP. Default 50. The `structured`
    /// backend takes at least 60; the deadline bounds every QP's time either way.
    pub qp_max_iter: u32,
    /// Warm start each QP from the last interior-point solution (previous SQP
    /// iteration or previous step), with re-centred slacks and multipliers.
    /// Used by the `structured` backend (Clarabel 0.11 has no warm start). Default true.
    pub qp_warm_start: bool,
    /// L1 weight ρ of the exact-penalty slacks on the terminal constraint, the state
    /// bounds and the general rows. The soft problem equals the paper's hard one
    /// only while ρ exceeds every multiplier of those constraints (about 2·κ·‖y_a − y_t‖;
    /// up to 7e5 on the UAV map, measured with IPOPT): 1e5 relaxed the terminal
    /// equality at every UAV step. Default 1e6.
    pub soft_weight: f64,
}

impl Default for SolverConfig {
    fn default() -> Self {
        SolverConfig {
            qp_backend: QpBackend::Structured,
            max_sqp_iters: 3,
            sqp_tol: 1e-4,
            qp_tol: 1e-8,
            qp_max_iter: 50,
            qp_warm_start: true,
            soft_weight: 1e6,
        }
    }
}

/// `[controller]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Sample time Ts, s (also the plant's sample period).
    pub ts: f64,
    /// Prediction horizon N (steps), ≥ 1.
    pub horizon: usize,
    /// `zoh` (default) or `euler`.
    #[serde(default)]
    pub discretization: Discretization,
    /// Linearisation point of a built-in model. Default: the model's equilibrium (origin; hover).
    #[serde(default)]
    pub linearization: Option<LinPoint>,
    /// State weight Q (nx), positive semidefinite.
    pub q: Weight,
    /// Input weight R (nu), positive definite.
    pub r: Weight,
    /// Offset weight κ of V_of = ‖y_a − y_t‖²_κ (ny), positive definite.
    pub kappa: Weight,
    /// Scaling λ ∈ (0, 1) of the steady-state set λZ_s.
    pub lambda: f64,
    /// `equality` (default) or `invariant_set`.
    #[serde(default)]
    pub terminal: Terminal,
    /// Input lower bounds (nu). Default: the actuator limits.
    #[serde(default)]
    pub u_min: Option<Vec<f64>>,
    /// Input upper bounds (nu). Default: the actuator limits.
    #[serde(default)]
    pub u_max: Option<Vec<f64>>,
    /// State lower bounds (nx); `-inf` = unbounded. Default unbounded.
    #[serde(default)]
    pub x_min: Option<Vec<f64>>,
    /// State upper bounds (nx); `inf` = unbounded. Default unbounded.
    #[serde(default)]
    pub x_max: Option<Vec<f64>>,
    /// Optional general rows H·[x; u] ≤ h.
    #[serde(default)]
    pub rows: Option<GeneralRows>,
    /// Initial target output y_t (ny).
    pub target: Vec<f64>,
    /// Set-point schedule (times strictly increasing).
    #[serde(default)]
    pub schedule: Vec<SetpointChange>,
    /// Per-step solve budget, ms. Default 0.6·Ts. At most Ts in realtime; in lockstep
    /// (not real time) it may exceed Ts, up to 10 s.
    #[serde(default)]
    pub budget_ms: Option<f64>,
    /// Realtime: obstacle sets older than this many samples trigger `safe_stop`. Default 10.
    #[serde(default = "d_staleness")]
    pub obstacle_staleness_limit: u64,
    /// Avoidance penalty settings.
    #[serde(default)]
    pub avoidance: AvoidanceConfig,
    /// Solver settings.
    #[serde(default)]
    pub solver: SolverConfig,
    /// Settings of the terminal invariant set (used when `terminal = "invariant_set"`).
    #[serde(default)]
    pub invariant_set: InvariantSetConfig,
}

/// `[controller.invariant_set]`: offline computation of Ω_tᵃ and its cache.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct InvariantSetConfig {
    /// Folder of the cache files (relative to the scenario file). Default `../cache`.
    pub cache_dir: PathBuf,
    /// Maximum Gilbert–Tan iterations before giving up. Default 200.
    pub max_iterations: u32,
    /// Maximum rows of the set before giving up. Default 3000.
    pub max_rows: u32,
}

impl Default for InvariantSetConfig {
    fn default() -> Self {
        InvariantSetConfig {
            cache_dir: PathBuf::from("../cache"),
            max_iterations: 200,
            max_rows: 3000,
        }
    }
}

fn d_staleness() -> u64 {
    10
}

impl ControllerConfig {
    /// The per-step budget, s.
    pub fn budget_s(&self) -> f64 {
        self.budget_ms.map_or(0.6 * self.ts, |b| b * 1e-3)
    }

    /// Output indices the avoidance regions act on.
    pub fn avoidance_outputs(&self, ny: usize) -> Vec<usize> {
        self.avoidance
            .outputs
            .clone()
            .unwrap_or_else(|| (0..ny.min(3)).collect())
    }
}

/// Lidar mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SensorMode {
    /// Cast the beam pattern; occlusion applies. Default.
    #[default]
    Raycast,
    /// Exact closest point of every obstacle in range (the paper's idealisation).
    Exact,
}

/// `[sensor.beams]` — a full-sphere pattern of `azimuth × elevation` rays.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BeamPattern {
    /// Rays around the vertical axis. Default 180 (2°).
    pub azimuth: u32,
    /// Rings from −90° to +90° elevation. Default 91 (2°).
    pub elevation: u32,
}

impl Default for BeamPattern {
    fn default() -> Self {
        BeamPattern {
            azimuth: 180,
            elevation: 91,
        }
    }
}

/// `[sensor.noise]` — seeded by `run.seed`; all off by default.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SensorNoise {
    /// Std-dev of range noise, m.
    pub range_std: f64,
    /// Probability that a ray returns nothing.
    pub dropout: f64,
    /// Probability that a ray returns a spurious hit at a random range.
    pub false_return_rate: f64,
}

/// `[sensor]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Map file (JSON), relative to the scenario file.
    pub map: PathBuf,
    /// Sensing range, m. Default 4.
    #[serde(default = "d_range")]
    pub range: f64,
    /// `raycast` (default) or `exact`.
    #[serde(default)]
    pub mode: SensorMode,
    /// Radius of the sphere reported at each closest point, m. Default 2.
    #[serde(default = "d_sphere")]
    pub sphere_radius: f64,
    /// State indices of the sensor position. Default [0, 1, 2].
    #[serde(default = "d_pos")]
    pub position_indices: [usize; 3],
    /// Beam pattern.
    #[serde(default)]
    pub beams: BeamPattern,
    /// Realtime scan rate, Hz. Default 100.
    #[serde(default = "d_rate")]
    pub rate_hz: f64,
    /// Noise and faults.
    #[serde(default)]
    pub noise: SensorNoise,
}

fn d_range() -> f64 {
    4.0
}
fn d_sphere() -> f64 {
    2.0
}
fn d_pos() -> [usize; 3] {
    [0, 1, 2]
}
fn d_rate() -> f64 {
    100.0
}

fn check_finite_vec(field: &str, v: &[f64]) -> Res {
    for (i, x) in v.iter().enumerate() {
        if !x.is_finite() {
            return Err(invalid(
                format!("{field}[{i}]"),
                format!("{x}"),
                "must be finite",
            ));
        }
    }
    Ok(())
}

fn check_len(field: &str, v: &[f64], n: usize) -> Res {
    if v.len() != n {
        return Err(invalid(
            field,
            v,
            format!("must have {n} entries, got {}", v.len()),
        ));
    }
    Ok(())
}

fn check_no_nan(field: &str, v: &[f64]) -> Res {
    for (i, x) in v.iter().enumerate() {
        if x.is_nan() {
            return Err(invalid(format!("{field}[{i}]"), "NaN", "must be a number"));
        }
    }
    Ok(())
}

fn check_matrix(field: &str, m: &[Vec<f64>], rows: usize, cols: usize) -> Res {
    if m.len() != rows {
        return Err(invalid(
            field,
            m,
            format!("must have {rows} rows, got {}", m.len()),
        ));
    }
    for (i, r) in m.iter().enumerate() {
        if r.len() != cols {
            return Err(invalid(
                format!("{field}[{i}]"),
                r,
                format!("must have {cols} columns, got {}", r.len()),
            ));
        }
        check_finite_vec(&format!("{field}[{i}]"), r)?;
    }
    Ok(())
}

fn check_pos(field: &str, v: f64) -> Res {
    if !(v.is_finite() && v > 0.0) {
        return Err(invalid(field, format!("{v}"), "must be finite and > 0"));
    }
    Ok(())
}

fn check_nonneg(field: &str, v: f64) -> Res {
    if !(v.is_finite() && v >= 0.0) {
        return Err(invalid(field, format!("{v}"), "must be finite and ≥ 0"));
    }
    Ok(())
}

fn check_spd(field: &str, m: &[Vec<f64>], n: usize) -> Res {
    check_matrix(field, m, n, n)?;
    Weight::Full(m.to_vec()).check(field, n, true)
}

/// Rank of a dense matrix (SVD, relative tolerance).
pub fn matrix_rank(m: &nalgebra::DMatrix<f64>) -> usize {
    if m.is_empty() {
        return 0;
    }
    let sv = m.clone().svd(false, false).singular_values;
    let tol = sv.max() * 1e-10 * m.nrows().max(m.ncols()) as f64;
    sv.iter().filter(|s| **s > tol).count()
}

/// The paper's rank condition, eq. (6): rank [A−I B; C D] = nx + ny, which
/// guarantees a unique steady state for every target output. `a`, `b`, `c`,
/// `d` are the discrete-time (or, equivalently for A−I vs A, continuous with
/// A instead of A−I) matrices. Returns the rank found on failure.
pub fn rank_condition(
    a_minus_i: &nalgebra::DMatrix<f64>,
    b: &nalgebra::DMatrix<f64>,
    c: &nalgebra::DMatrix<f64>,
    d: &nalgebra::DMatrix<f64>,
) -> Result<(), usize> {
    let (nx, nu, ny) = (a_minus_i.nrows(), b.ncols(), c.nrows());
    let mut m = nalgebra::DMatrix::zeros(nx + ny, nx + nu);
    m.view_mut((0, 0), (nx, nx)).copy_from(a_minus_i);
    m.view_mut((0, nx), (nx, nu)).copy_from(b);
    m.view_mut((nx, 0), (ny, nx)).copy_from(c);
    m.view_mut((nx, nx), (ny, nu)).copy_from(d);
    let r = matrix_rank(&m);
    if r == nx + ny { Ok(()) } else { Err(r) }
}

impl Scenario {
    /// Reads, parses, resolves and validates a scenario file.
    pub fn load(path: impl AsRef<Path>) -> Result<Scenario, ScenarioError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut s = Self::parse(&text, path)?;
        s.validate()?;
        Ok(s)
    }

    /// Parses TOML text (no validation). `path` is used for messages and to resolve relative paths.
    pub fn parse(text: &str, path: &Path) -> Result<Scenario, ScenarioError> {
        let mut s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        s.source = path.to_path_buf();
        s.base_dir = path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        if s.base_dir.as_os_str().is_empty() {
            s.base_dir = PathBuf::from(".");
        }
        Ok(s)
    }

    /// The scenario's name (file stem).
    pub fn name(&self) -> String {
        self.source
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scenario".into())
    }

    /// Resolves a path relative to the scenario file's folder.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }

    /// The output folder (resolved).
    pub fn output_dir(&self) -> PathBuf {
        match &self.run.output_dir {
            Some(p) => self.resolve(p),
            None => self.base_dir.join("..").join("runs").join(self.name()),
        }
    }

    /// The resolved map path, if there is a sensor.
    pub fn map_path(&self) -> Option<PathBuf> {
        self.sensor.as_ref().map(|s| self.resolve(&s.map))
    }

    /// Effective input bounds (controller override, else actuator limits).
    pub fn input_bounds(&self) -> (Vec<f64>, Vec<f64>) {
        let (lo, hi) = self.plant.actuator_limits();
        (
            self.controller.u_min.clone().unwrap_or(lo),
            self.controller.u_max.clone().unwrap_or(hi),
        )
    }

    /// Effective state bounds (±inf where unbounded).
    pub fn state_bounds(&self) -> (Vec<f64>, Vec<f64>) {
        let (nx, _, _) = self.plant.dims();
        (
            self.controller
                .x_min
                .clone()
                .unwrap_or_else(|| vec![f64::NEG_INFINITY; nx]),
            self.controller
                .x_max
                .clone()
                .unwrap_or_else(|| vec![f64::INFINITY; nx]),
        )
    }

    /// Checks every field; the error names the field and the offending value.
    pub fn validate(&mut self) -> Res {
        self.validate_run()?;
        self.validate_plant()?;
        self.validate_controller()?;
        self.validate_sensor()?;
        Ok(())
    }

    fn validate_run(&self) -> Res {
        check_pos("run.duration_s", self.run.duration_s)?;
        check_pos("run.lockstep_timeout_ms", self.run.lockstep_timeout_ms)?;
        Ok(())
    }

    fn validate_plant(&self) -> Res {
        let p = &self.plant;
        if p.model == ModelKind::Linear {
            let Some(l) = &p.linear else {
                return Err(invalid(
                    "plant.linear",
                    "missing",
                    "required when plant.model = \"linear\"",
                ));
            };
            let nx = l.a.len();
            if nx == 0 {
                return Err(invalid("plant.linear.a", &l.a, "must be non-empty"));
            }
            check_matrix("plant.linear.a", &l.a, nx, nx)?;
            let nu = l.b.first().map_or(0, |r| r.len());
            if nu == 0 {
                return Err(invalid(
                    "plant.linear.b",
                    &l.b,
                    "must have at least one column",
                ));
            }
            check_matrix("plant.linear.b", &l.b, nx, nu)?;
            let ny = l.c.len();
            if ny == 0 {
                return Err(invalid(
                    "plant.linear.c",
                    &l.c,
                    "must have at least one row",
                ));
            }
            check_matrix("plant.linear.c", &l.c, ny, nx)?;
            if let Some(d) = &l.d {
                check_matrix("plant.linear.d", d, ny, nu)?;
            }
            for (f, v) in [
                ("plant.linear.u_min", &l.u_min),
                ("plant.linear.u_max", &l.u_max),
            ] {
                if let Some(v) = v {
                    check_len(f, v, nu)?;
                    check_no_nan(f, v)?;
                }
            }
        } else if p.linear.is_some() {
            return Err(invalid(
                "plant.linear",
                "present",
                format!(
                    "only allowed when plant.model = \"linear\" (model is {:?})",
                    p.model
                ),
            ));
        }
        let (nx, nu, ny) = p.dims();
        if nx > MAX_STATE {
            return Err(invalid(
                "plant.linear.a",
                nx,
                format!("nx = {nx} exceeds the wire capacity {MAX_STATE}"),
            ));
        }
        if nu > MAX_INPUT {
            return Err(invalid(
                "plant.linear.b",
                nu,
                format!("nu = {nu} exceeds the wire capacity {MAX_INPUT}"),
            ));
        }
        if ny > MAX_OUTPUT {
            return Err(invalid(
                "plant.linear.c",
                ny,
                format!("ny = {ny} exceeds the wire capacity {MAX_OUTPUT}"),
            ));
        }
        check_len("plant.x0", &p.x0, nx)?;
        check_finite_vec("plant.x0", &p.x0)?;
        if p.substeps == 0 || p.substeps > 10_000 {
            return Err(invalid(
                "plant.substeps",
                p.substeps,
                "must be in 1..=10000",
            ));
        }
        let bp = &p.ball_plate;
        check_pos("plant.ball_plate.m", bp.m)?;
        check_pos("plant.ball_plate.r", bp.r)?;
        check_nonneg("plant.ball_plate.ib", bp.ib)?;
        check_nonneg("plant.ball_plate.g", bp.g)?;
        check_pos("plant.ball_plate.a_max", bp.a_max)?;
        let q = &p.quadrotor;
        for (f, v) in [
            ("plant.quadrotor.m", q.m),
            ("plant.quadrotor.l", q.l),
            ("plant.quadrotor.ixx", q.ixx),
            ("plant.quadrotor.iyy", q.iyy),
            ("plant.quadrotor.izz", q.izz),
        ] {
            check_pos(f, v)?;
        }
        check_nonneg("plant.quadrotor.k_tau", q.k_tau)?;
        check_nonneg("plant.quadrotor.g", q.g)?;
        check_nonneg("plant.quadrotor.f_min", q.f_min)?;
        check_pos("plant.quadrotor.f_max", q.f_max)?;
        if q.f_max <= q.f_min {
            return Err(invalid(
                "plant.quadrotor.f_max",
                q.f_max,
                format!("must exceed f_min = {}", q.f_min),
            ));
        }
        check_finite_vec("plant.quadrotor.r_g", &q.r_g)?;
        if p.model == ModelKind::Quadrotor && 4.0 * q.f_max <= q.m * q.g {
            return Err(invalid(
                "plant.quadrotor.f_max",
                q.f_max,
                format!("4·f_max must exceed the weight m·g = {:.3} N", q.m * q.g),
            ));
        }
        for (f, v) in [
            ("plant.noise.process_std", &p.noise.process_std),
            ("plant.noise.measurement_std", &p.noise.measurement_std),
        ] {
            if !(v.is_empty() || v.len() == 1 || v.len() == nx) {
                return Err(invalid(f, v, format!("must have 0, 1 or {nx} entries")));
            }
            for (i, x) in v.iter().enumerate() {
                check_nonneg(&format!("{f}[{i}]"), *x)?;
            }
        }
        if !p.noise.wind.is_empty() {
            let n = if p.model == ModelKind::Quadrotor {
                3
            } else if p.model == ModelKind::BallPlate {
                2
            } else {
                nx
            };
            check_len("plant.noise.wind", &p.noise.wind, n)?;
            check_finite_vec("plant.noise.wind", &p.noise.wind)?;
        }
        if let Some(u) = &p.safe_input {
            check_len("plant.safe_input", u, nu)?;
            check_finite_vec("plant.safe_input", u)?;
        }
        if let Some(cmd) = &p.command
            && cmd.is_empty()
        {
            return Err(invalid("plant.command", cmd, "must name a program"));
        }
        Ok(())
    }

    fn validate_controller(&mut self) -> Res {
        let (nx, nu, ny) = self.plant.dims();
        let c = &self.controller;
        check_pos("controller.ts", c.ts)?;
        if c.horizon == 0 {
            return Err(invalid("controller.horizon", c.horizon, "N must be ≥ 1"));
        }
        if c.horizon > 2000 {
            return Err(invalid("controller.horizon", c.horizon, "N must be ≤ 2000"));
        }
        if let Some(lp) = &c.linearization {
            check_len("controller.linearization.x", &lp.x, nx)?;
            check_finite_vec("controller.linearization.x", &lp.x)?;
            check_len("controller.linearization.u", &lp.u, nu)?;
            check_finite_vec("controller.linearization.u", &lp.u)?;
        }
        c.q.check("controller.q", nx, false)?;
        c.r.check("controller.r", nu, true)?;
        c.kappa.check("controller.kappa", ny, true)?;
        if !(c.lambda > 0.0 && c.lambda < 1.0) {
            return Err(invalid(
                "controller.lambda",
                format!("{}", c.lambda),
                "λ must lie in the open interval (0, 1)",
            ));
        }
        let (umin, umax) = self.input_bounds();
        check_len("controller.u_min", &umin, nu)?;
        check_len("controller.u_max", &umax, nu)?;
        check_no_nan("controller.u_min", &umin)?;
        check_no_nan("controller.u_max", &umax)?;
        for i in 0..nu {
            if umin[i] >= umax[i] {
                return Err(invalid(
                    format!("controller.u_max[{i}]"),
                    umax[i],
                    format!("must exceed u_min[{i}] = {}", umin[i]),
                ));
            }
        }
        let (xmin, xmax) = self.state_bounds();
        check_len("controller.x_min", &xmin, nx)?;
        check_len("controller.x_max", &xmax, nx)?;
        check_no_nan("controller.x_min", &xmin)?;
        check_no_nan("controller.x_max", &xmax)?;
        for i in 0..nx {
            if xmin[i] >= xmax[i] {
                return Err(invalid(
                    format!("controller.x_max[{i}]"),
                    xmax[i],
                    format!("must exceed x_min[{i}] = {}", xmin[i]),
                ));
            }
            let x0 = self.plant.x0[i];
            if x0 < xmin[i] || x0 > xmax[i] {
                return Err(invalid(
                    format!("plant.x0[{i}]"),
                    x0,
                    format!("outside the state constraints [{}, {}]", xmin[i], xmax[i]),
                ));
            }
        }
        if let Some(rows) = &c.rows {
            check_matrix("controller.rows.h", &rows.h, rows.h.len(), nx + nu)?;
            check_len("controller.rows.rhs", &rows.rhs, rows.h.len())?;
            check_finite_vec("controller.rows.rhs", &rows.rhs)?;
        }
        check_len("controller.target", &c.target, ny)?;
        check_finite_vec("controller.target", &c.target)?;
        let mut last_t = f64::NEG_INFINITY;
        for (i, s) in c.schedule.iter().enumerate() {
            if !(s.t_s.is_finite() && s.t_s >= 0.0 && s.t_s > last_t) {
                return Err(invalid(
                    format!("controller.schedule[{i}].t_s"),
                    format!("{}", s.t_s),
                    "must be finite, ≥ 0 and strictly increasing",
                ));
            }
            last_t = s.t_s;
            check_len(&format!("controller.schedule[{i}].target"), &s.target, ny)?;
            check_finite_vec(&format!("controller.schedule[{i}].target"), &s.target)?;
        }
        if let Some(b) = c.budget_ms {
            check_pos("controller.budget_ms", b)?;
            // In realtime the answer must come within the period; lockstep is not real
            // time, so a slower-than-real-time simulation may give the solver more room.
            if self.run.mode == RunMode::Realtime && b * 1e-3 > c.ts {
                return Err(invalid(
                    "controller.budget_ms",
                    b,
                    format!("must not exceed Ts = {} ms in realtime mode", c.ts * 1e3),
                ));
            }
            if b > 10_000.0 {
                return Err(invalid("controller.budget_ms", b, "must not exceed 10 s"));
            }
        }
        if c.obstacle_staleness_limit == 0 {
            return Err(invalid(
                "controller.obstacle_staleness_limit",
                0,
                "must be ≥ 1",
            ));
        }
        let av = &c.avoidance;
        check_nonneg("controller.avoidance.mu", av.mu)?;
        check_nonneg("controller.avoidance.sensed_mu", av.sensed_mu)?;
        check_nonneg("controller.avoidance.margin", av.margin)?;
        if av.max_sensed > MAX_OBSTACLES {
            return Err(invalid(
                "controller.avoidance.max_sensed",
                av.max_sensed,
                format!("must be ≤ {MAX_OBSTACLES}"),
            ));
        }
        let outs = c.avoidance_outputs(ny);
        if outs.is_empty() && (!av.regions.is_empty() || self.sensor.is_some()) {
            return Err(invalid(
                "controller.avoidance.outputs",
                &outs,
                "must name at least one output",
            ));
        }
        for (i, o) in outs.iter().enumerate() {
            if *o >= ny {
                return Err(invalid(
                    format!("controller.avoidance.outputs[{i}]"),
                    o,
                    format!("must be < ny = {ny}"),
                ));
            }
        }
        let d = outs.len();
        for (i, r) in av.regions.iter().enumerate() {
            let f = format!("controller.avoidance.regions[{i}]");
            let mu = match r {
                Region::Sphere { center, radius, mu } => {
                    check_len(&format!("{f}.center"), center, d)?;
                    check_finite_vec(&format!("{f}.center"), center)?;
                    check_pos(&format!("{f}.radius"), *radius)?;
                    mu
                }
                Region::Ellipsoid { center, shape, mu } => {
                    check_len(&format!("{f}.center"), center, d)?;
                    check_finite_vec(&format!("{f}.center"), center)?;
                    check_spd(&format!("{f}.shape"), shape, d)?;
                    mu
                }
                Region::Box {
                    center,
                    half_extents,
                    rotation,
                    mu,
                } => {
                    check_len(&format!("{f}.center"), center, d)?;
                    check_finite_vec(&format!("{f}.center"), center)?;
                    check_len(&format!("{f}.half_extents"), half_extents, d)?;
                    for (j, h) in half_extents.iter().enumerate() {
                        check_pos(&format!("{f}.half_extents[{j}]"), *h)?;
                    }
                    if let Some(rot) = rotation {
                        check_matrix(&format!("{f}.rotation"), rot, d, d)?;
                        let m = nalgebra::DMatrix::from_fn(d, d, |a, b| rot[a][b]);
                        let err = (m.transpose() * &m - nalgebra::DMatrix::identity(d, d))
                            .abs()
                            .max();
                        if err > 1e-6 {
                            return Err(invalid(
                                format!("{f}.rotation"),
                                rot,
                                "must be orthonormal",
                            ));
                        }
                    }
                    mu
                }
                Region::KeepInEllipses { center, shapes, mu } => {
                    check_len(&format!("{f}.center"), center, d)?;
                    check_finite_vec(&format!("{f}.center"), center)?;
                    if shapes.is_empty() || shapes.len() > 4 {
                        return Err(invalid(
                            format!("{f}.shapes"),
                            shapes.len(),
                            "must hold 1 to 4 ellipses",
                        ));
                    }
                    for (j, s) in shapes.iter().enumerate() {
                        check_spd(&format!("{f}.shapes[{j}]"), s, d)?;
                    }
                    mu
                }
            };
            if let Some(mu) = mu {
                check_nonneg(&format!("{f}.mu"), *mu)?;
            }
        }
        let s = &c.solver;
        if s.max_sqp_iters == 0 || s.max_sqp_iters > 100 {
            return Err(invalid(
                "controller.solver.max_sqp_iters",
                s.max_sqp_iters,
                "must be in 1..=100",
            ));
        }
        check_pos("controller.solver.sqp_tol", s.sqp_tol)?;
        check_pos("controller.solver.qp_tol", s.qp_tol)?;
        if s.qp_max_iter == 0 {
            return Err(invalid("controller.solver.qp_max_iter", 0, "must be ≥ 1"));
        }
        check_pos("controller.solver.soft_weight", s.soft_weight)?;
        // Rank condition (6) for user-supplied linear plants; built-in models are
        // checked by the controller on its linearisation.
        if self.plant.model == ModelKind::Linear
            && let Some(l) = &self.plant.linear
        {
            let a = nalgebra::DMatrix::from_fn(nx, nx, |i, j| l.a[i][j]);
            let b = nalgebra::DMatrix::from_fn(nx, nu, |i, j| l.b[i][j]);
            let cm = nalgebra::DMatrix::from_fn(ny, nx, |i, j| l.c[i][j]);
            let dm = match &l.d {
                Some(d) => nalgebra::DMatrix::from_fn(ny, nu, |i, j| d[i][j]),
                None => nalgebra::DMatrix::zeros(ny, nu),
            };
            let a_minus_i = match l.time {
                TimeDomain::Discrete => a - nalgebra::DMatrix::identity(nx, nx),
                TimeDomain::Continuous => a,
            };
            if let Err(r) = rank_condition(&a_minus_i, &b, &cm, &dm) {
                return Err(invalid(
                    "plant.linear",
                    format!("rank {r}"),
                    format!(
                        "rank condition (6) fails: rank [A−I B; C D] = {r} but must be nx + ny = {}",
                        nx + ny
                    ),
                ));
            }
        }
        Ok(())
    }

    fn validate_sensor(&self) -> Res {
        let Some(s) = &self.sensor else { return Ok(()) };
        let (nx, _, _) = self.plant.dims();
        check_pos("sensor.range", s.range)?;
        check_pos("sensor.sphere_radius", s.sphere_radius)?;
        check_pos("sensor.rate_hz", s.rate_hz)?;
        for (i, p) in s.position_indices.iter().enumerate() {
            if *p >= nx {
                return Err(invalid(
                    format!("sensor.position_indices[{i}]"),
                    p,
                    format!("must be < nx = {nx}"),
                ));
            }
        }
        if s.beams.azimuth < 3 || s.beams.elevation < 2 {
            return Err(invalid(
                "sensor.beams",
                serde_json::json!({"azimuth": s.beams.azimuth, "elevation": s.beams.elevation}),
                "need azimuth ≥ 3 and elevation ≥ 2",
            ));
        }
        if (s.beams.azimuth as u64) * (s.beams.elevation as u64) > 1_000_000 {
            return Err(invalid(
                "sensor.beams",
                s.beams.azimuth as u64 * s.beams.elevation as u64,
                "at most 1e6 rays",
            ));
        }
        check_nonneg("sensor.noise.range_std", s.noise.range_std)?;
        for (f, v) in [
            ("sensor.noise.dropout", s.noise.dropout),
            ("sensor.noise.false_return_rate", s.noise.false_return_rate),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(invalid(
                    f,
                    format!("{v}"),
                    "must be a probability in [0, 1]",
                ));
            }
        }
        let path = self.resolve(&s.map);
        if !path.is_file() {
            return Err(invalid(
                "sensor.map",
                path.display().to_string(),
                "map file not found",
            ));
        }
        Map::load(&path)
            .map_err(|e| invalid("sensor.map", path.display().to_string(), e.to_string()))?;
        Ok(())
    }
}
