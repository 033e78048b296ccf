//! `[sensor]`: the obstacle map, the lidar's range, mode, beams and noise.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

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
