//! The true geometry a run is judged against: the map's obstacles and its bounds for
//! the UAV (every sample and every RK4 substep), the true plate Y1∪Y2 (margin 0) for
//! `keep_in_ellipses` regions, or the scenario's static keep-out regions.
//!
//! Leaving the plate is a negative [`Safety::clearance`] (a collision, like touching an
//! obstacle). Leaving the map's bounds box (its walls, ceiling, or the floor at
//! `bounds.min[2]`) is [`Safety::bounds_clearance`]: only a crossing counts, so flying
//! at or resting on the floor (z = min) is inside.

use anyhow::Result;
use common::Map;
use common::scenario::{Region, Scenario};

use crate::nearest::PointGrid;

/// A static keep-out box: (centre, half extents, rotation rows box → world).
pub type StaticBox = (Vec<f64>, Vec<f64>, Vec<Vec<f64>>);

/// The true admissible/forbidden geometry a run is judged against.
pub enum Safety {
    /// Keep out of the map's obstacles; position = state indices.
    Map {
        /// The map.
        map: Map,
        /// State indices of the position.
        pos: [usize; 3],
    },
    /// Stay inside a union of ellipses (boundary sampled for the clearance).
    Plate {
        /// Output indices used.
        outs: Vec<usize>,
        /// Centre.
        center: [f64; 2],
        /// Shape matrices.
        shapes: Vec<[[f64; 2]; 2]>,
        /// Boundary points of the union.
        boundary: Vec<[f64; 2]>,
        /// The same points, bucketed for the nearest-distance query.
        grid: PointGrid,
    },
    /// Keep out of static regions (spheres and boxes) on the avoidance outputs.
    KeepOut {
        /// Output indices used.
        outs: Vec<usize>,
        /// (centre, radius) of spheres.
        spheres: Vec<(Vec<f64>, f64)>,
        /// Boxes.
        boxes: Vec<StaticBox>,
    },
    /// Nothing to check.
    None,
}

fn ellipse_level(e: &[[f64; 2]; 2], d: [f64; 2]) -> f64 {
    d[0] * (e[0][0] * d[0] + e[0][1] * d[1]) + d[1] * (e[1][0] * d[0] + e[1][1] * d[1])
}

impl Safety {
    /// Builds the safety geometry of a scenario.
    pub fn from_scenario(s: &Scenario) -> Result<Safety> {
        if let (Some(sensor), Some(path)) = (&s.sensor, s.map_path()) {
            let map = Map::load(&path)?;
            return Ok(Safety::Map {
                map,
                pos: sensor.position_indices,
            });
        }
        let (_, _, ny) = s.plant.dims();
        let outs = s.controller.avoidance_outputs(ny);
        for r in &s.controller.avoidance.regions {
            if let Region::KeepInEllipses { center, shapes, .. } = r
                && outs.len() == 2
            {
                let shapes: Vec<[[f64; 2]; 2]> = shapes
                    .iter()
                    .map(|m| [[m[0][0], m[0][1]], [m[1][0], m[1][1]]])
                    .collect();
                let c = [center[0], center[1]];
                let mut boundary = Vec::new();
                for (i, e) in shapes.iter().enumerate() {
                    let n = 20_000;
                    for k in 0..n {
                        let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
                        let dir = [a.cos(), a.sin()];
                        let r = 1.0 / ellipse_level(e, dir).sqrt();
                        let d = [r * dir[0], r * dir[1]];
                        let inside_other = shapes
                            .iter()
                            .enumerate()
                            .any(|(j, f)| j != i && ellipse_level(f, d) < 1.0);
                        if !inside_other {
                            boundary.push([c[0] + d[0], c[1] + d[1]]);
                        }
                    }
                }
                let grid = PointGrid::new(&boundary);
                return Ok(Safety::Plate {
                    outs,
                    center: c,
                    shapes,
                    boundary,
                    grid,
                });
            }
        }
        let mut spheres = Vec::new();
        let mut boxes = Vec::new();
        for r in &s.controller.avoidance.regions {
            match r {
                Region::Sphere { center, radius, .. } => spheres.push((center.clone(), *radius)),
                Region::Box {
                    center,
                    half_extents,
                    rotation,
                    ..
                } => {
                    let d = center.len();
                    let rot = rotation.clone().unwrap_or_else(|| {
                        (0..d)
                            .map(|i| (0..d).map(|j| if i == j { 1.0 } else { 0.0 }).collect())
                            .collect()
                    });
                    boxes.push((center.clone(), half_extents.clone(), rot));
                }
                _ => {}
            }
        }
        if !spheres.is_empty() || !boxes.is_empty() {
            return Ok(Safety::KeepOut {
                outs,
                spheres,
                boxes,
            });
        }
        Ok(Safety::None)
    }

    /// Signed clearance of output/state point: > 0 safe, < 0 in collision (m).
    pub fn clearance(&self, x: &[f64], y: &[f64]) -> f64 {
        match self {
            Safety::Map { map, pos } => {
                let p = [x[pos[0]], x[pos[1]], x[pos[2]]];
                map.min_signed_distance(p)
            }
            Safety::Plate {
                outs,
                center,
                shapes,
                grid,
                ..
            } => {
                let p = [y[outs[0]], y[outs[1]]];
                let d = [p[0] - center[0], p[1] - center[1]];
                let inside = shapes.iter().any(|e| ellipse_level(e, d) <= 1.0);
                let dist = grid.nearest_distance(p);
                if inside { dist } else { -dist }
            }
            Safety::KeepOut {
                outs,
                spheres,
                boxes,
            } => {
                let p: Vec<f64> = outs.iter().map(|&o| y[o]).collect();
                let mut best = f64::INFINITY;
                for (c, r) in spheres {
                    let d = p
                        .iter()
                        .zip(c)
                        .map(|(a, b)| (a - b).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    best = best.min(d - r);
                }
                for (c, h, rot) in boxes {
                    // Local coordinates q = Rᵀ (p − c); exact signed distance to the box.
                    let d: Vec<f64> = p.iter().zip(c).map(|(a, b)| a - b).collect();
                    let e: Vec<f64> = (0..h.len())
                        .map(|j| (0..d.len()).map(|i| rot[i][j] * d[i]).sum::<f64>().abs() - h[j])
                        .collect();
                    let outside = e.iter().map(|v| v.max(0.0).powi(2)).sum::<f64>().sqrt();
                    let inside = e.iter().copied().fold(f64::NEG_INFINITY, f64::max).min(0.0);
                    best = best.min(outside + inside);
                }
                best
            }
            Safety::None => f64::INFINITY,
        }
    }

    /// Signed distance outside the map's bounds box, m: negative (minus the distance to
    /// the box) once the position has crossed a wall, the ceiling or the floor; +∞ inside
    /// or on the box, and for geometries without bounds.
    pub fn bounds_clearance(&self, x: &[f64]) -> f64 {
        let Safety::Map { map, pos } = self else {
            return f64::INFINITY;
        };
        let b = &map.bounds;
        let out: f64 = (0..3)
            .map(|k| {
                let v = x[pos[k]];
                (b.min[k] - v).max(v - b.max[k]).max(0.0).powi(2)
            })
            .sum::<f64>()
            .sqrt();
        if out > 0.0 { -out } else { f64::INFINITY }
    }
}
