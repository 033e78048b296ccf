//! What the 3D panel draws: the true geometry of the run (the map's boxes, spheres and
//! bounds; the plate's ellipses; static keep-out regions), the vehicle's body, its path,
//! the sensed spheres, and the artificial output y_a beside the target.
//!
//! Positions are in frame `map`: the map's coordinates
//! for a run with a sensor (the state's `sensor.position_indices`), else the avoidance
//! outputs (two outputs lie in the plane z = 0).

use common::map::Shape;
use common::scenario::{ModelKind, Scenario};
use serde_json::Value;

use super::foxglove::{
    IDENTITY, LineType, MAP_FRAME, Primitives, VEHICLE_FRAME, color, cube, entity, line,
    quat_from_matrix, quat_from_rpy, sphere,
};
use crate::safety::Safety;

/// How a recorded row becomes a point and an attitude in the map frame.
#[derive(Debug, Clone)]
pub struct Placement {
    /// State indices of the position (a run with a map), or none.
    state_pos: Option<[usize; 3]>,
    /// Output indices of the position otherwise (the first ≤ 3 used).
    outs: Vec<usize>,
    /// The state holds roll, pitch, yaw at 3..6 (the quadrotor).
    attitude: bool,
}

fn get(v: &[f64], i: usize) -> f64 {
    v.get(i).copied().unwrap_or(0.0)
}

impl Placement {
    /// The placement of a scenario's records.
    pub fn new(s: &Scenario, safety: &Safety) -> Placement {
        let (_, _, ny) = s.plant.dims();
        let state_pos = match safety {
            Safety::Map { pos, .. } => Some(*pos),
            _ => None,
        };
        let mut outs = s.controller.avoidance_outputs(ny);
        outs.truncate(3);
        Placement {
            state_pos,
            outs,
            attitude: s.plant.model == ModelKind::Quadrotor,
        }
    }

    /// The position of state `x` with output `y`.
    pub fn position(&self, x: &[f64], y: &[f64]) -> [f64; 3] {
        match self.state_pos {
            Some(p) => p.map(|i| get(x, i)),
            None => self.of_outputs(y),
        }
    }

    /// The point of an output vector (y_a, a target): its position outputs.
    pub fn of_outputs(&self, y: &[f64]) -> [f64; 3] {
        let mut p = [0.0; 3];
        for (k, &i) in self.outs.iter().enumerate() {
            p[k] = get(y, i);
        }
        p
    }

    /// The attitude of state `x` (identity unless the state carries one).
    pub fn attitude(&self, x: &[f64]) -> [f64; 4] {
        if self.attitude && x.len() >= 6 && x[3..6].iter().all(|v| v.is_finite()) {
            quat_from_rpy([x[3], x[4], x[5]])
        } else {
            IDENTITY
        }
    }

    /// The vehicle is the quadrotor (drawn with arms).
    pub fn is_quadrotor(&self) -> bool {
        self.attitude
    }
}

fn box_color() -> Value {
    color(0.55, 0.6, 0.7, 0.75)
}

fn region_color() -> Value {
    color(0.9, 0.3, 0.3, 0.5)
}

/// Points of the ellipse {c + d : dᵀ E d = 1} in the plane z = 0.
fn ellipse_points(c: [f64; 2], e: &[[f64; 2]; 2], n: usize) -> Vec<[f64; 3]> {
    (0..n)
        .filter_map(|k| {
            let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            let d = [a.cos(), a.sin()];
            let level =
                d[0] * (e[0][0] * d[0] + e[0][1] * d[1]) + d[1] * (e[1][0] * d[0] + e[1][1] * d[1]);
            let r = 1.0 / level.sqrt();
            r.is_finite()
                .then(|| [c[0] + r * d[0], c[1] + r * d[1], 0.0])
        })
        .collect()
}

/// The 12 edges of the box `[lo, hi]` as a line list.
fn wire_box(lo: [f64; 3], hi: [f64; 3]) -> Vec<[f64; 3]> {
    let corner = |i: usize| {
        [
            if i & 1 == 0 { lo[0] } else { hi[0] },
            if i & 2 == 0 { lo[1] } else { hi[1] },
            if i & 4 == 0 { lo[2] } else { hi[2] },
        ]
    };
    let mut pts = Vec::with_capacity(24);
    for i in 0..8 {
        for bit in [1, 2, 4] {
            if i & bit == 0 {
                pts.push(corner(i));
                pts.push(corner(i | bit));
            }
        }
    }
    pts
}

fn pad3(v: &[f64], fill: f64) -> [f64; 3] {
    [0, 1, 2].map(|i| v.get(i).copied().unwrap_or(fill))
}

/// The true geometry as one entity `geometry` (drawn once, at t = 0).
pub fn geometry(safety: &Safety) -> Value {
    let mut p = Primitives::default();
    match safety {
        Safety::Map { map, .. } => {
            for o in &map.obstacles {
                match o.shape {
                    Shape::Aabb { min, max } => p.cubes.push(cube(
                        [0, 1, 2].map(|i| 0.5 * (min[i] + max[i])),
                        IDENTITY,
                        [0, 1, 2].map(|i| max[i] - min[i]),
                        &box_color(),
                    )),
                    Shape::Obb {
                        center,
                        half_extents,
                        rpy,
                    } => p.cubes.push(cube(
                        center,
                        quat_from_rpy(rpy),
                        half_extents.map(|h| 2.0 * h),
                        &box_color(),
                    )),
                    Shape::Sphere { center, radius } => {
                        p.spheres.push(sphere(center, radius, &box_color()));
                    }
                }
            }
            let pts = wire_box(map.bounds.min, map.bounds.max);
            p.lines
                .push(line(LineType::List, &pts, 1.0, &color(0.5, 0.5, 0.5, 1.0)));
        }
        Safety::Plate { center, shapes, .. } => {
            for e in shapes {
                let pts = ellipse_points(*center, e, 180);
                p.lines
                    .push(line(LineType::Loop, &pts, 2.0, &color(0.2, 0.6, 0.3, 1.0)));
            }
        }
        Safety::KeepOut { spheres, boxes, .. } => {
            for (c, r) in spheres {
                p.spheres.push(sphere(pad3(c, 0.0), *r, &region_color()));
            }
            for (c, h, rot) in boxes {
                // A planar box is drawn as a thin slab about z = 0.
                let thin = h.iter().take(2).fold(f64::INFINITY, |a, b| a.min(*b)) * 0.05;
                let size = pad3(h, thin).map(|v| 2.0 * v);
                let m = [0, 1, 2].map(|i| {
                    [0, 1, 2].map(|j| {
                        rot.get(i)
                            .and_then(|r| r.get(j))
                            .copied()
                            .unwrap_or(if i == j { 1.0 } else { 0.0 })
                    })
                });
                p.cubes.push(cube(
                    pad3(c, 0.0),
                    quat_from_matrix(m),
                    size,
                    &region_color(),
                ));
            }
        }
        Safety::None => {}
    }
    entity(0, MAP_FRAME, "geometry", false, p)
}

/// The vehicle's body in its own frame, following it (`frame_locked`): the quadrotor
/// as two crossed arms and a hub, any other vehicle as a ball of diameter `size`.
pub fn vehicle(placement: &Placement, size: f64) -> Value {
    let mut p = Primitives::default();
    let c = color(0.1, 0.3, 0.9, 1.0);
    if placement.is_quadrotor() {
        let (arm, w) = (size, 0.08 * size);
        p.cubes.push(cube(
            [0.0; 3],
            quat_from_rpy([0.0, 0.0, std::f64::consts::FRAC_PI_4]),
            [arm, w, w],
            &c,
        ));
        p.cubes.push(cube(
            [0.0; 3],
            quat_from_rpy([0.0, 0.0, -std::f64::consts::FRAC_PI_4]),
            [arm, w, w],
            &c,
        ));
        p.spheres.push(sphere([0.0; 3], 0.15 * size, &c));
    } else {
        p.spheres.push(sphere([0.0; 3], 0.5 * size, &c));
    }
    entity(0, VEHICLE_FRAME, "vehicle", true, p)
}

/// The whole true path (the published samples) as one line strip.
pub fn path(points: &[[f64; 3]]) -> Value {
    let mut p = Primitives::default();
    p.lines.push(line(
        LineType::Strip,
        points,
        2.0,
        &color(0.1, 0.3, 0.9, 0.6),
    ));
    entity(0, MAP_FRAME, "path", false, p)
}

/// The sensed spheres of one obstacle set (replacing the previous set).
pub fn sensed(ns: u64, spheres: &[[f64; 4]]) -> Value {
    let mut p = Primitives::default();
    let c = color(1.0, 0.55, 0.0, 0.35);
    for s in spheres {
        p.spheres.push(sphere([s[0], s[1], s[2]], s[3], &c));
    }
    entity(ns, MAP_FRAME, "sensed", false, p)
}

/// The artificial output y_a (green) and the target in force (red) of one step.
pub fn setpoints(ns: u64, y_a: [f64; 3], target: [f64; 3], size: f64) -> Vec<Value> {
    let one = |id: &str, at: [f64; 3], c: Value| {
        let mut p = Primitives::default();
        p.spheres.push(sphere(at, 0.5 * size, &c));
        entity(ns, MAP_FRAME, id, false, p)
    };
    vec![
        one("y_a", y_a, color(0.1, 0.8, 0.2, 0.8)),
        one("target", target, color(0.9, 0.1, 0.1, 0.8)),
    ]
}

/// A marker size for a scene whose points span `points`: 1/40 of the largest extent,
/// at least 1 cm.
pub fn marker_size(points: &[[f64; 3]]) -> f64 {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
        for i in 0..3 {
            lo[i] = lo[i].min(p[i]);
            hi[i] = hi[i].max(p[i]);
        }
    }
    let span = (0..3).map(|i| hi[i] - lo[i]).fold(0.0, f64::max);
    if span.is_finite() {
        (span / 40.0).max(0.01)
    } else {
        0.01
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wire_box_has_twelve_edges_along_the_axes() {
        let pts = wire_box([0.0; 3], [1.0, 2.0, 3.0]);
        assert_eq!(pts.len(), 24);
        for e in pts.chunks(2) {
            let differ = (0..3).filter(|&i| e[0][i] != e[1][i]).count();
            assert_eq!(differ, 1, "{e:?}");
        }
    }

    #[test]
    fn ellipse_points_lie_on_the_ellipse() {
        let e = [[4.0, 1.0], [1.0, 9.0]];
        for p in ellipse_points([0.5, -0.5], &e, 36) {
            let d = [p[0] - 0.5, p[1] + 0.5];
            let level =
                d[0] * (e[0][0] * d[0] + e[0][1] * d[1]) + d[1] * (e[1][0] * d[0] + e[1][1] * d[1]);
            assert!((level - 1.0).abs() < 1e-12);
        }
    }
}
