//! Wire messages exchanged over iceoryx2.
//!
//! Every message is `#[repr(C)]`, fixed-capacity, holds no pointers and has an
//! explicit, stable `#[type_name]`, so a plant written in another language can
//! open the same services with a byte-identical layout (see
//! `common/python/wire.py` and `docs/plant-contract.md`). Field order is chosen
//! so that there is no implicit padding: every `u32` pair is followed by `f64`
//! data only after an even number of `u32`s.
//!
//! Units: times are nanoseconds (`u64`), everything else is SI.

use iceoryx2::prelude::ZeroCopySend;

/// Capacity of [`State::x`].
pub const MAX_STATE: usize = 16;
/// Capacity of [`Input::u`].
pub const MAX_INPUT: usize = 8;
/// Capacity of [`SetPoint::y`] and of the output vectors in [`Telemetry`].
pub const MAX_OUTPUT: usize = 8;
/// Capacity of [`ObstacleSet::items`].
pub const MAX_OBSTACLES: usize = 32;

/// Reads `CLOCK_MONOTONIC` in nanoseconds: the clock of every send stamp, so
/// latency can be measured across processes on one host.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// The first (at most `N`) values of `v` in a zero-padded array, and how many
/// were taken: the `dim` and the values of a fixed-capacity message.
fn padded<const N: usize>(v: &[f64]) -> (u32, [f64; N]) {
    let n = v.len().min(N);
    let mut a = [0.0; N];
    a[..n].copy_from_slice(&v[..n]);
    (n as u32, a)
}

/// The valid part of a fixed-capacity array: its first `dim` entries, clamped to
/// the capacity (never panics).
fn valid<const N: usize>(a: &[f64; N], dim: u32) -> &[f64] {
    &a[..(dim as usize).min(N)]
}

/// Why a message's `check` (e.g. [`State::check`]) rejected it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MessageError {
    /// A dimension or count field exceeds the fixed capacity or the expected size.
    #[error("{message}.{field} = {value} (expected {expected})")]
    Dimension {
        /// Message type name.
        message: &'static str,
        /// Offending field.
        field: &'static str,
        /// Value received.
        value: u64,
        /// What was expected.
        expected: String,
    },
    /// A number that must be finite is NaN or infinite.
    #[error("{message}.{field}[{index}] = {value} is not finite")]
    NonFinite {
        /// Message type name.
        message: &'static str,
        /// Offending field.
        field: &'static str,
        /// Index within the field.
        index: usize,
        /// Value received.
        value: f64,
    },
    /// A value violates a semantic rule (radius ≤ 0, shape not positive definite, …).
    #[error("{message}.{field}: {reason}")]
    Invalid {
        /// Message type name.
        message: &'static str,
        /// Offending field.
        field: &'static str,
        /// Human-readable reason, naming the value.
        reason: String,
    },
}

fn check_finite(message: &'static str, field: &'static str, v: &[f64]) -> Result<(), MessageError> {
    for (index, &value) in v.iter().enumerate() {
        if !value.is_finite() {
            return Err(MessageError::NonFinite {
                message,
                field,
                index,
                value,
            });
        }
    }
    Ok(())
}

fn check_dim(
    message: &'static str,
    field: &'static str,
    value: u32,
    expected: usize,
) -> Result<(), MessageError> {
    if value as usize != expected {
        return Err(MessageError::Dimension {
            message,
            field,
            value: value as u64,
            expected: expected.to_string(),
        });
    }
    Ok(())
}

/// Plant state, published by the plant once per sample.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tmpc::State")]
#[repr(C)]
pub struct State {
    /// Step sequence number k (0 for the initial state), strictly increasing.
    pub seq: u64,
    /// Simulation time of this state, ns.
    pub t_sim_ns: u64,
    /// `CLOCK_MONOTONIC` at send time, ns (see [`monotonic_ns`]).
    pub stamp_ns: u64,
    /// The run token of the sending plant (see [`crate::token`]); 0 outside a supervised run.
    pub token: u64,
    /// Number of valid entries in `x`.
    pub dim: u32,
    /// Bit flags: [`State::FLAG_FINAL`] marks the last state of a run.
    pub flags: u32,
    /// State values; entries past `dim` are zero.
    pub x: [f64; MAX_STATE],
}

impl State {
    /// Set on the last state the plant publishes before it exits.
    pub const FLAG_FINAL: u32 = 1;

    /// Builds a state message from a slice (truncated to the capacity).
    pub fn new(seq: u64, t_sim_ns: u64, x: &[f64]) -> Self {
        let (dim, x) = padded(x);
        State {
            seq,
            t_sim_ns,
            stamp_ns: 0,
            token: 0,
            dim,
            flags: 0,
            x,
        }
    }

    /// The valid part of `x` (clamped to the capacity, never panics).
    pub fn values(&self) -> &[f64] {
        valid(&self.x, self.dim)
    }

    /// Checks the dimension against `nx` and that every value is finite.
    pub fn check(&self, nx: usize) -> Result<(), MessageError> {
        check_dim("State", "dim", self.dim, nx)?;
        check_finite("State", "x", self.values())
    }
}

/// Status of the input the controller publishes, mirrored by `controller::Status`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum InputStatus {
    /// The SQP loop converged.
    Optimal = 0,
    /// The SQP loop stopped at its iteration limit (the best iterate is used).
    IterationLimit = 1,
    /// No QP finished inside the budget: the shifted Lemma-3 plan is used.
    DeadlineFallback = 2,
    /// No valid plan exists: the documented safe input is used.
    SafeStop = 3,
}

impl InputStatus {
    /// Decodes a raw status; unknown values give `None`.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Optimal,
            1 => Self::IterationLimit,
            2 => Self::DeadlineFallback,
            3 => Self::SafeStop,
            _ => return None,
        })
    }

    /// Stable lower-case name used in CSV files and logs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Optimal => "optimal",
            Self::IterationLimit => "iteration_limit",
            Self::DeadlineFallback => "deadline_fallback",
            Self::SafeStop => "safe_stop",
        }
    }
}

/// Control input, published by the controller in answer to a [`State`].
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tmpc::Input")]
#[repr(C)]
pub struct Input {
    /// Sequence number of the state this input answers.
    pub seq: u64,
    /// Echo of [`State::stamp_ns`] of that state, ns, for loop-latency measurement.
    pub state_stamp_ns: u64,
    /// `CLOCK_MONOTONIC` at send time, ns.
    pub stamp_ns: u64,
    /// Wall-clock time the solve took, ns.
    pub solve_ns: u64,
    /// The run token of the sending controller (see [`crate::token`]).
    pub token: u64,
    /// Number of valid entries in `u`.
    pub dim: u32,
    /// Raw [`InputStatus`].
    pub status: u32,
    /// Input values; entries past `dim` are zero.
    pub u: [f64; MAX_INPUT],
}

impl Input {
    /// Builds an input message from a slice (truncated to the capacity).
    pub fn new(seq: u64, u: &[f64], status: InputStatus) -> Self {
        let (dim, u) = padded(u);
        Input {
            seq,
            state_stamp_ns: 0,
            stamp_ns: 0,
            solve_ns: 0,
            token: 0,
            dim,
            status: status as u32,
            u,
        }
    }

    /// The valid part of `u`.
    pub fn values(&self) -> &[f64] {
        valid(&self.u, self.dim)
    }

    /// Checks the dimension, the status code and that every value is finite.
    pub fn check(&self, nu: usize) -> Result<(), MessageError> {
        check_dim("Input", "dim", self.dim, nu)?;
        if InputStatus::from_u32(self.status).is_none() {
            return Err(MessageError::Invalid {
                message: "Input",
                field: "status",
                reason: format!("unknown status code {}", self.status),
            });
        }
        check_finite("Input", "u", self.values())
    }
}

/// Kind of an [`Obstacle`] primitive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ObstacleKind {
    /// Ball: `center`, `radius`.
    Sphere = 0,
    /// Oriented box: `center`, `half_extents`, `matrix` = rotation (body → world, row-major).
    Box = 1,
    /// Ellipsoid {p : (p−c)ᵀ E (p−c) ≤ 1}: `center`, `matrix` = E (symmetric positive definite, row-major).
    Ellipsoid = 2,
}

impl ObstacleKind {
    /// Decodes a raw kind; unknown values give `None`.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Sphere,
            1 => Self::Box,
            2 => Self::Ellipsoid,
            _ => return None,
        })
    }
}

/// One obstacle primitive in world coordinates (m).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("tmpc::Obstacle")]
#[repr(C)]
pub struct Obstacle {
    /// Raw [`ObstacleKind`].
    pub kind: u32,
    /// Sensor-specific id of the map object this primitive came from (`u32::MAX` if none).
    pub source_id: u32,
    /// Centre, m.
    pub center: [f64; 3],
    /// Radius of a sphere, m (unused otherwise).
    pub radius: f64,
    /// Half extents of a box along its body axes, m (unused otherwise).
    pub half_extents: [f64; 3],
    /// Row-major 3×3: the rotation of a box, or the shape matrix E of an ellipsoid (1/m²).
    pub matrix: [f64; 9],
}

impl Obstacle {
    /// A sphere primitive.
    pub fn sphere(center: [f64; 3], radius: f64) -> Self {
        Obstacle {
            kind: ObstacleKind::Sphere as u32,
            source_id: u32::MAX,
            center,
            radius,
            half_extents: [0.0; 3],
            matrix: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        }
    }

    /// An oriented box primitive (`rotation` row-major, body → world).
    pub fn oriented_box(center: [f64; 3], half_extents: [f64; 3], rotation: [f64; 9]) -> Self {
        Obstacle {
            kind: ObstacleKind::Box as u32,
            source_id: u32::MAX,
            center,
            radius: 0.0,
            half_extents,
            matrix: rotation,
        }
    }

    /// An ellipsoid primitive with shape matrix `shape` (row-major, SPD).
    pub fn ellipsoid(center: [f64; 3], shape: [f64; 9]) -> Self {
        Obstacle {
            kind: ObstacleKind::Ellipsoid as u32,
            source_id: u32::MAX,
            center,
            radius: 0.0,
            half_extents: [0.0; 3],
            matrix: shape,
        }
    }

    /// Validates one primitive: known kind, finite numbers, positive radius,
    /// non-degenerate box, symmetric positive-definite ellipsoid.
    pub fn check(&self) -> Result<ObstacleKind, MessageError> {
        const M: &str = "Obstacle";
        let kind = ObstacleKind::from_u32(self.kind).ok_or_else(|| MessageError::Invalid {
            message: M,
            field: "kind",
            reason: format!("unknown kind {}", self.kind),
        })?;
        check_finite(M, "center", &self.center)?;
        match kind {
            ObstacleKind::Sphere => {
                check_finite(M, "radius", &[self.radius])?;
                if self.radius <= 0.0 {
                    return Err(MessageError::Invalid {
                        message: M,
                        field: "radius",
                        reason: format!("radius {} must be > 0", self.radius),
                    });
                }
            }
            ObstacleKind::Box => {
                check_finite(M, "half_extents", &self.half_extents)?;
                check_finite(M, "matrix", &self.matrix)?;
                if let Some(h) = self.half_extents.iter().find(|h| **h <= 0.0) {
                    return Err(MessageError::Invalid {
                        message: M,
                        field: "half_extents",
                        reason: format!("degenerate box: half extent {h} must be > 0"),
                    });
                }
                let r = nalgebra::Matrix3::from_row_slice(&self.matrix);
                let orth = (r.transpose() * r - nalgebra::Matrix3::identity())
                    .abs()
                    .max();
                if orth > 1e-6 || (r.determinant() - 1.0).abs() > 1e-6 {
                    return Err(MessageError::Invalid {
                        message: M,
                        field: "matrix",
                        reason: format!(
                            "box rotation is not a proper rotation (‖RᵀR−I‖max = {orth:.3e}, det = {:.6})",
                            r.determinant()
                        ),
                    });
                }
            }
            ObstacleKind::Ellipsoid => {
                check_finite(M, "matrix", &self.matrix)?;
                let e = nalgebra::Matrix3::from_row_slice(&self.matrix);
                let asym = (e - e.transpose()).abs().max();
                let min_eig = nalgebra::SymmetricEigen::new(0.5 * (e + e.transpose()))
                    .eigenvalues
                    .min();
                if asym > 1e-9 * e.abs().max().max(1.0) || min_eig <= 0.0 {
                    return Err(MessageError::Invalid {
                        message: M,
                        field: "matrix",
                        reason: format!(
                            "ellipsoid shape is not symmetric positive definite (asymmetry {asym:.3e}, min eigenvalue {min_eig:.3e})"
                        ),
                    });
                }
            }
        }
        Ok(kind)
    }
}

/// The obstacles a sensor reports for one state.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tmpc::ObstacleSet")]
#[repr(C)]
pub struct ObstacleSet {
    /// Sequence number of the [`State`] the set was sensed at.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` at send time, ns.
    pub stamp_ns: u64,
    /// The run token of the sending sensor (see [`crate::token`]).
    pub token: u64,
    /// Number of valid entries in `items`.
    pub count: u32,
    /// Obstacles in view that did not fit (the nearest `MAX_OBSTACLES` are sent).
    pub overflow: u32,
    /// The primitives; entries past `count` are zeroed.
    pub items: [Obstacle; MAX_OBSTACLES],
}

impl Default for ObstacleSet {
    fn default() -> Self {
        ObstacleSet {
            seq: 0,
            stamp_ns: 0,
            token: 0,
            count: 0,
            overflow: 0,
            items: [Obstacle::default(); MAX_OBSTACLES],
        }
    }
}

impl ObstacleSet {
    /// The valid primitives (clamped to the capacity).
    pub fn valid(&self) -> &[Obstacle] {
        &self.items[..(self.count as usize).min(MAX_OBSTACLES)]
    }

    /// Checks the count and every primitive.
    pub fn check(&self) -> Result<(), MessageError> {
        if self.count as usize > MAX_OBSTACLES {
            return Err(MessageError::Dimension {
                message: "ObstacleSet",
                field: "count",
                value: self.count as u64,
                expected: format!("≤ {MAX_OBSTACLES}"),
            });
        }
        for o in self.valid() {
            o.check()?;
        }
        Ok(())
    }
}

/// A new target output y_t for a running controller.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tmpc::SetPoint")]
#[repr(C)]
pub struct SetPoint {
    /// `CLOCK_MONOTONIC` at send time, ns.
    pub stamp_ns: u64,
    /// Number of valid entries in `y`.
    pub dim: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Target output values.
    pub y: [f64; MAX_OUTPUT],
}

impl SetPoint {
    /// Builds a set-point from a slice (truncated to the capacity).
    pub fn new(y: &[f64]) -> Self {
        let (dim, y) = padded(y);
        SetPoint {
            stamp_ns: 0,
            dim,
            reserved: 0,
            y,
        }
    }

    /// The valid part of `y`.
    pub fn values(&self) -> &[f64] {
        valid(&self.y, self.dim)
    }

    /// Checks the dimension against `ny` and finiteness.
    pub fn check(&self, ny: usize) -> Result<(), MessageError> {
        check_dim("SetPoint", "dim", self.dim, ny)?;
        check_finite("SetPoint", "y", self.values())
    }
}

/// Per-step controller telemetry, published after each input.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tmpc::Telemetry")]
#[repr(C)]
pub struct Telemetry {
    /// Sequence number of the state this step answered.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` at send time, ns.
    pub stamp_ns: u64,
    /// Solve wall-clock time, ns.
    pub solve_ns: u64,
    /// Raw [`InputStatus`].
    pub status: u32,
    /// SQP (outer) iterations.
    pub sqp_iters: u32,
    /// Total QP (inner) iterations over all SQP iterations.
    pub qp_iters: u32,
    /// Number of obstacle regions used in this step.
    pub n_obstacles: u32,
    /// Number of valid entries in `y_a` and `target`.
    pub ny: u32,
    /// Bit flags: 1 = a soft-constraint slack was active, 2 = obstacle set stale, 4 = bad input data rejected;
    /// with `controller.escape.enabled` also 64 = stalled, 128 = a detour's waypoint is the
    /// MPC's set-point (`target` stays the user's).
    pub flags: u32,
    /// Optimal total cost V_N.
    pub cost: f64,
    /// Stage + terminal part of the cost.
    pub cost_stage: f64,
    /// Offset cost V_of(y_a, y_t).
    pub cost_offset: f64,
    /// Avoidance penalty part.
    pub cost_avoid: f64,
    /// Artificial output y_a = C x_a + D u_a.
    pub y_a: [f64; MAX_OUTPUT],
    /// Target y_t in force at this step.
    pub target: [f64; MAX_OUTPUT],
}

impl Telemetry {
    /// Soft-constraint slack active.
    pub const FLAG_SLACK: u32 = 1;
    /// The obstacle set used was stale: older than the state in lockstep, older
    /// than the previous sample in realtime (the scan of the current state arrives
    /// after the answer, so one sample of lag is the pipeline's own).
    pub const FLAG_STALE_OBSTACLES: u32 = 2;
    /// Some input data were rejected this step.
    pub const FLAG_REJECTED_DATA: u32 = 4;
}

impl Default for Telemetry {
    fn default() -> Self {
        Telemetry {
            seq: 0,
            stamp_ns: 0,
            solve_ns: 0,
            status: 0,
            sqp_iters: 0,
            qp_iters: 0,
            n_obstacles: 0,
            ny: 0,
            flags: 0,
            cost: 0.0,
            cost_stage: 0.0,
            cost_offset: 0.0,
            cost_avoid: 0.0,
            y_a: [0.0; MAX_OUTPUT],
            target: [0.0; MAX_OUTPUT],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_rejects_nan_and_wrong_dim() {
        let mut s = State::new(1, 0, &[0.0; 8]);
        assert!(s.check(8).is_ok());
        assert!(matches!(s.check(12), Err(MessageError::Dimension { .. })));
        s.x[3] = f64::NAN;
        let e = s.check(8).unwrap_err();
        assert!(e.to_string().contains("State.x[3]"), "{e}");
        s.dim = 99;
        assert!(s.values().len() == MAX_STATE);
    }

    #[test]
    fn obstacle_checks() {
        assert!(Obstacle::sphere([0.0; 3], 1.0).check().is_ok());
        assert!(Obstacle::sphere([0.0; 3], 0.0).check().is_err());
        assert!(Obstacle::sphere([0.0; 3], -1.0).check().is_err());
        let id = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert!(
            Obstacle::oriented_box([0.0; 3], [1.0, 1.0, 1.0], id)
                .check()
                .is_ok()
        );
        assert!(
            Obstacle::oriented_box([0.0; 3], [1.0, 0.0, 1.0], id)
                .check()
                .is_err()
        );
        let bad = [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0];
        assert!(Obstacle::ellipsoid([0.0; 3], bad).check().is_err());
        assert!(Obstacle::ellipsoid([0.0; 3], id).check().is_ok());
        let mut set = ObstacleSet {
            count: 40,
            ..Default::default()
        };
        assert!(set.check().is_err());
        set.count = 1;
        set.items[0] = Obstacle::sphere([f64::INFINITY, 0.0, 0.0], 1.0);
        assert!(set.check().is_err());
    }
}
