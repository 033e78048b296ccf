//! `[controller.avoidance]`: the penalty weights, the exponent ε, the margin and
//! the static regions.

use serde::{Deserialize, Serialize};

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
    /// Hard clearance (m) to every sensed obstacle and every static keep-out region,
    /// on every predicted output y(1..N) and on y_a: a sensed sphere becomes a ball of
    /// this radius about its reported point, a static region is grown by it. Priced
    /// by an exact (L1) penalty far above the soft ones. Default 0 (off).
    pub min_clearance: f64,
    /// Clearance rows reserved per predicted output when `min_clearance` > 0 (the
    /// nearest regions of each point get them). Default 4, 1..=32.
    pub clearance_rows: usize,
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
            min_clearance: 0.0,
            clearance_rows: 4,
        }
    }
}
