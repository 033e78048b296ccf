//! Obstacle maps (JSON), shared by lidar-sim (sensing) and the run summary (true clearance).
//!
//! ```json
//! { "bounds": { "min": [-24, -15, 0], "max": [24, 15, 20] },
//!   "obstacles": [
//!     { "name": "towerA", "kind": "aabb", "min": [-7, -11, 0], "max": [-4, -3, 18] },
//!     { "name": "crate",  "kind": "obb", "center": [0, 0, 1], "half_extents": [1, 1, 1], "rpy": [0, 0, 0.5] },
//!     { "name": "ball",   "kind": "sphere", "center": [3, 3, 3], "radius": 1 } ] }
//! ```
//! Units are metres and radians; `rpy` is roll–pitch–yaw (ZYX) of the box axes.

use std::path::Path;

use serde::{Deserialize, Serialize};

/// Axis-aligned workspace bounds, m.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Bounds {
    /// Minimum corner.
    pub min: [f64; 3],
    /// Maximum corner.
    pub max: [f64; 3],
}

/// Geometry of one map obstacle.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum Shape {
    /// Axis-aligned box from `min` to `max` corner.
    Aabb {
        /// Minimum corner, m.
        min: [f64; 3],
        /// Maximum corner, m.
        max: [f64; 3],
    },
    /// Oriented box.
    Obb {
        /// Centre, m.
        center: [f64; 3],
        /// Half extents along the box axes, m.
        half_extents: [f64; 3],
        /// Roll, pitch, yaw of the box axes (ZYX), rad. Default zero.
        #[serde(default)]
        rpy: [f64; 3],
    },
    /// Ball.
    Sphere {
        /// Centre, m.
        center: [f64; 3],
        /// Radius, m.
        radius: f64,
    },
}

/// A named obstacle.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
pub struct MapObstacle {
    /// Unique name.
    pub name: String,
    /// Geometry.
    #[serde(flatten)]
    pub shape: Shape,
}

/// A map: bounds plus named obstacles.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Map {
    /// Workspace bounds.
    pub bounds: Bounds,
    /// Obstacles.
    pub obstacles: Vec<MapObstacle>,
}

/// Why a map was rejected.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// Cannot read the file.
    #[error("cannot read map `{0}`: {1}")]
    Io(String, std::io::Error),
    /// JSON syntax or schema error.
    #[error("cannot parse map `{0}`: {1}")]
    Parse(String, String),
    /// A field has an invalid value.
    #[error("invalid map field `{field}`: {reason}")]
    Invalid {
        /// Field path, e.g. `obstacles[2].max`.
        field: String,
        /// Reason, naming the value.
        reason: String,
    },
}

/// Rotation matrix (row-major, body → world) from roll, pitch, yaw (ZYX).
pub fn rpy_matrix(rpy: [f64; 3]) -> [[f64; 3]; 3] {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

/// A box as (centre, half extents, rotation body → world).
pub type BoxGeom = ([f64; 3], [f64; 3], [[f64; 3]; 3]);

impl Shape {
    /// (centre, half extents, rotation) of a box shape; `None` for spheres.
    pub fn as_box(&self) -> Option<BoxGeom> {
        match *self {
            Shape::Aabb { min, max } => Some((
                [0, 1, 2].map(|i| 0.5 * (min[i] + max[i])),
                [0, 1, 2].map(|i| 0.5 * (max[i] - min[i])),
                [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            )),
            Shape::Obb {
                center,
                half_extents,
                rpy,
            } => Some((center, half_extents, rpy_matrix(rpy))),
            Shape::Sphere { .. } => None,
        }
    }

    /// Signed distance from `p` to the shape's boundary (negative inside), m. Analytic.
    pub fn signed_distance(&self, p: [f64; 3]) -> f64 {
        match *self {
            Shape::Sphere { center, radius } => norm(sub(p, center)) - radius,
            _ => {
                let Some((c, h, r)) = self.as_box() else {
                    return f64::INFINITY;
                };
                let d = sub(p, c);
                // Local coordinates: q = Rᵀ d.
                let q = [0, 1, 2].map(|j| r[0][j] * d[0] + r[1][j] * d[1] + r[2][j] * d[2]);
                let e = [0, 1, 2].map(|i| q[i].abs() - h[i]);
                let outside = norm(e.map(|v| v.max(0.0)));
                let inside = e[0].max(e[1]).max(e[2]).min(0.0);
                outside + inside
            }
        }
    }

    /// Closest point of the shape (solid) to `p`; `p` itself if inside. Analytic.
    pub fn closest_point(&self, p: [f64; 3]) -> [f64; 3] {
        match *self {
            Shape::Sphere { center, radius } => {
                let d = sub(p, center);
                let n = norm(d);
                if n <= radius {
                    p
                } else {
                    [0, 1, 2].map(|i| center[i] + d[i] * radius / n)
                }
            }
            _ => {
                let Some((c, h, r)) = self.as_box() else {
                    return p;
                };
                let d = sub(p, c);
                let q = [0, 1, 2].map(|j| r[0][j] * d[0] + r[1][j] * d[1] + r[2][j] * d[2]);
                let ql = [0, 1, 2].map(|i| q[i].clamp(-h[i], h[i]));
                [0, 1, 2].map(|i| c[i] + r[i][0] * ql[0] + r[i][1] * ql[1] + r[i][2] * ql[2])
            }
        }
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

impl Map {
    /// Reads and validates a JSON map.
    pub fn load(path: &Path) -> Result<Map, MapError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| MapError::Io(path.display().to_string(), e))?;
        let map: Map = serde_json::from_str(&text)
            .map_err(|e| MapError::Parse(path.display().to_string(), e.to_string()))?;
        map.validate()?;
        Ok(map)
    }

    /// Checks finiteness, non-degenerate shapes and unique names.
    pub fn validate(&self) -> Result<(), MapError> {
        let inv = |field: String, reason: String| MapError::Invalid { field, reason };
        let fin = |f: &str, v: &[f64]| -> Result<(), MapError> {
            if let Some(x) = v.iter().find(|x| !x.is_finite()) {
                return Err(inv(f.into(), format!("{x} is not finite")));
            }
            Ok(())
        };
        fin("bounds.min", &self.bounds.min)?;
        fin("bounds.max", &self.bounds.max)?;
        for i in 0..3 {
            if self.bounds.min[i] >= self.bounds.max[i] {
                return Err(inv(
                    format!("bounds.max[{i}]"),
                    format!(
                        "{} must exceed min {}",
                        self.bounds.max[i], self.bounds.min[i]
                    ),
                ));
            }
        }
        let mut names = std::collections::HashSet::new();
        for (k, o) in self.obstacles.iter().enumerate() {
            if !names.insert(o.name.as_str()) {
                return Err(inv(
                    format!("obstacles[{k}].name"),
                    format!("duplicate name `{}`", o.name),
                ));
            }
            match o.shape {
                Shape::Aabb { min, max } => {
                    fin(&format!("obstacles[{k}].min"), &min)?;
                    fin(&format!("obstacles[{k}].max"), &max)?;
                    for i in 0..3 {
                        if min[i] >= max[i] {
                            return Err(inv(
                                format!("obstacles[{k}].max[{i}]"),
                                format!(
                                    "degenerate box `{}`: max {} ≤ min {}",
                                    o.name, max[i], min[i]
                                ),
                            ));
                        }
                    }
                }
                Shape::Obb {
                    center,
                    half_extents,
                    rpy,
                } => {
                    fin(&format!("obstacles[{k}].center"), &center)?;
                    fin(&format!("obstacles[{k}].rpy"), &rpy)?;
                    if let Some(h) = half_extents.iter().find(|h| !(h.is_finite() && **h > 0.0)) {
                        return Err(inv(
                            format!("obstacles[{k}].half_extents"),
                            format!("{h} must be > 0"),
                        ));
                    }
                }
                Shape::Sphere { center, radius } => {
                    fin(&format!("obstacles[{k}].center"), &center)?;
                    if !(radius.is_finite() && radius > 0.0) {
                        return Err(inv(
                            format!("obstacles[{k}].radius"),
                            format!("{radius} must be > 0"),
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// Smallest signed distance from `p` to any obstacle (negative = inside one), m.
    pub fn min_signed_distance(&self, p: [f64; 3]) -> f64 {
        self.obstacles
            .iter()
            .map(|o| o.shape.signed_distance(p))
            .fold(f64::INFINITY, f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_distance_analytic() {
        let s = Shape::Aabb {
            min: [0.0; 3],
            max: [1.0, 2.0, 3.0],
        };
        assert!((s.signed_distance([2.0, 1.0, 1.0]) - 1.0).abs() < 1e-12);
        assert!((s.signed_distance([0.5, 1.0, 1.5]) + 0.5).abs() < 1e-12);
        assert!((s.signed_distance([2.0, 3.0, 1.0]) - 2f64.sqrt()).abs() < 1e-12);
        let c = s.closest_point([2.0, 3.0, 1.0]);
        assert_eq!(c, [1.0, 2.0, 1.0]);
        let o = Shape::Obb {
            center: [0.5, 1.0, 1.5],
            half_extents: [0.5, 1.0, 1.5],
            rpy: [0.0; 3],
        };
        assert!((o.signed_distance([2.0, 3.0, 1.0]) - 2f64.sqrt()).abs() < 1e-12);
    }
}
