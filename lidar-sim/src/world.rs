//! The static world: the map's obstacles as parry3d shapes in a bounding-volume hierarchy.
//!
//! The world is built once from a [`Map`]. Every query afterwards (a ray, the obstacles
//! within a range, a closest point) goes through the BVH ([`parry3d::partitioning::Bvh`]),
//! so a scan costs O(rays · log n) and not O(rays · n).
//!
//! parry3d is compiled for `f32` (`dim3 + f32`); the map is in `f64`. Coordinates of the
//! map (tens of metres) keep about 2·10⁻⁶ m of resolution in `f32`, far below the
//! sensor's tolerances. Results are handed back in `f64`.
//!
//! Shapes:
//! * `aabb` → [`Cuboid`] with its centre as translation, identity rotation;
//! * `obb`  → [`Cuboid`] posed by the roll–pitch–yaw rotation of [`common::map::rpy_matrix`];
//! * `sphere` → [`Ball`].

use common::Map;
use common::map::{MapError, Shape};
use parry3d::bounding_volume::Aabb;
use parry3d::math::{Mat3, Pose, Rot3, Vector};
use parry3d::partitioning::{Bvh, BvhBuildStrategy};
use parry3d::query::{PointQuery, Ray, RayCast};
use parry3d::shape::{Ball, Cuboid};

/// The geometry of one body.
#[derive(Debug, Clone, Copy)]
enum Geom {
    Cuboid(Cuboid),
    Ball(Ball),
}

/// One map obstacle as a posed parry shape.
#[derive(Debug, Clone, Copy)]
struct Body {
    geom: Geom,
    pose: Pose,
    /// `Some((min, max))` for map `aabb`s (kept in `f64` for the per-scan local frame).
    aabb64: Option<([f64; 3], [f64; 3])>,
    /// Centre in `f64`.
    center64: [f64; 3],
}

/// An obstacle prepared for a scan from a fixed origin: the shape in a frame where the
/// sensor sits at the origin (axis-aligned boxes and balls: translated; oriented boxes: also
/// rotated), so each ray only needs its direction transformed.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Prepared {
    obstacle: u32,
    local: Local,
}

#[derive(Debug, Clone, Copy)]
enum Local {
    /// Box relative to the sensor position; rays start at 0.
    Aabb(Aabb),
    /// Oriented box: ray origin in the box frame, inverse rotation for directions.
    Obb {
        cuboid: Cuboid,
        origin: Vector,
        inv_rot: Rot3,
    },
    /// Ball: ray origin relative to the centre.
    Ball { ball: Ball, origin: Vector },
}

impl Body {
    fn cast_ray(&self, ray: &Ray, max_toi: f32) -> Option<f32> {
        match &self.geom {
            Geom::Cuboid(c) => c.cast_ray(&self.pose, ray, max_toi, true),
            Geom::Ball(b) => b.cast_ray(&self.pose, ray, max_toi, true),
        }
    }

    /// Closest point of the solid and whether `p` is inside.
    fn project(&self, p: Vector) -> (Vector, bool) {
        let proj = match &self.geom {
            Geom::Cuboid(c) => c.project_point(&self.pose, p, true),
            Geom::Ball(b) => b.project_point(&self.pose, p, true),
        };
        (proj.point, proj.is_inside)
    }

    fn aabb(&self) -> Aabb {
        match &self.geom {
            Geom::Cuboid(c) => c.aabb(&self.pose),
            Geom::Ball(b) => b.aabb(&self.pose),
        }
    }
}

/// A first hit of a ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHit {
    /// Index of the map obstacle hit.
    pub obstacle: u32,
    /// Distance along the (unit) ray, m.
    pub toi: f64,
}

/// The closest point of one obstacle to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestPoint {
    /// Index of the map obstacle.
    pub obstacle: u32,
    /// The closest point of the (solid) obstacle; the query point itself when inside, m.
    pub point: [f64; 3],
    /// Euclidean distance from the query point to `point` (0 inside), m.
    pub distance: f64,
}

/// The obstacles of a map, posed, in a BVH. Built once; immutable afterwards.
#[derive(Debug, Clone)]
pub struct World {
    bodies: Vec<Body>,
    names: Vec<String>,
    bvh: Bvh,
}

pub(crate) fn v3(p: [f64; 3]) -> Vector {
    Vector::new(p[0] as f32, p[1] as f32, p[2] as f32)
}

pub(crate) fn a3(v: Vector) -> [f64; 3] {
    [v.x as f64, v.y as f64, v.z as f64]
}

impl World {
    /// Builds the world from a map (validated again here, so a hand-made map cannot
    /// put NaNs into the BVH).
    pub fn new(map: &Map) -> Result<World, MapError> {
        map.validate()?;
        let mut bodies = Vec::with_capacity(map.obstacles.len());
        let mut names = Vec::with_capacity(map.obstacles.len());
        for o in &map.obstacles {
            let body = match o.shape {
                Shape::Sphere { center, radius } => Body {
                    geom: Geom::Ball(Ball::new(radius as f32)),
                    pose: Pose::from_translation(v3(center)),
                    aabb64: None,
                    center64: center,
                },
                _ => {
                    let Some((c, h, r)) = o.shape.as_box() else {
                        continue;
                    };
                    // Columns of the body → world rotation are the box axes in world coordinates.
                    let col =
                        |j: usize| Vector::new(r[0][j] as f32, r[1][j] as f32, r[2][j] as f32);
                    let rot = Rot3::from_mat3(&Mat3::from_cols(col(0), col(1), col(2))).normalize();
                    Body {
                        geom: Geom::Cuboid(Cuboid::new(v3(h))),
                        pose: Pose::from_parts(v3(c), rot),
                        aabb64: match o.shape {
                            Shape::Aabb { min, max } => Some((min, max)),
                            _ => None,
                        },
                        center64: c,
                    }
                }
            };
            bodies.push(body);
            names.push(o.name.clone());
        }
        let leaves: Vec<Aabb> = bodies.iter().map(Body::aabb).collect();
        let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &leaves);
        Ok(World { bodies, names, bvh })
    }

    /// Number of obstacles.
    pub fn len(&self) -> usize {
        self.bodies.len()
    }

    /// True if the map has no obstacles.
    pub fn is_empty(&self) -> bool {
        self.bodies.is_empty()
    }

    /// Name of obstacle `i` (as in the map).
    pub fn name(&self, i: u32) -> Option<&str> {
        self.names.get(i as usize).map(String::as_str)
    }

    /// First obstacle hit by the ray `origin + t·dir`, 0 ≤ t ≤ `max_toi`, with `dir` a unit
    /// vector (so `toi` is a distance). Obstacles are solid: a ray starting inside one hits
    /// it at t = 0. Occlusion is inherent: only the first hit is returned.
    pub fn cast_ray(&self, origin: [f64; 3], dir: [f64; 3], max_toi: f64) -> Option<RayHit> {
        self.cast_ray_f32(&Ray::new(v3(origin), v3(dir)), max_toi as f32)
            .map(|(obstacle, toi)| RayHit {
                obstacle,
                toi: toi as f64,
            })
    }

    /// `f32` ray cast on the BVH: best-first traversal, exact shape test at the leaves.
    pub(crate) fn cast_ray_f32(&self, ray: &Ray, max_toi: f32) -> Option<(u32, f32)> {
        if self.bodies.is_empty() {
            return None;
        }
        self.bvh.cast_ray(ray, max_toi, |leaf, best| {
            self.bodies.get(leaf as usize)?.cast_ray(ray, best)
        })
    }

    /// Closest point of obstacle `i` to `p` (exact, parry's point projection on the solid).
    pub fn closest_point(&self, i: u32, p: [f64; 3]) -> Option<ClosestPoint> {
        let body = self.bodies.get(i as usize)?;
        let (q, inside) = body.project(v3(p));
        let point = if inside { p } else { a3(q) };
        let d = [0, 1, 2].map(|k| point[k] - p[k]);
        Some(ClosestPoint {
            obstacle: i,
            point,
            distance: (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt(),
        })
    }

    /// Calls `f` with the closest point of every obstacle within `range` of `p`
    /// (distance ≤ `range`). Broad phase: the BVH leaves whose AABB meets the cube
    /// `[p − range, p + range]`; narrow phase: exact projection on each candidate.
    pub fn for_each_within(&self, p: [f64; 3], range: f64, mut f: impl FnMut(ClosestPoint)) {
        if self.bodies.is_empty() {
            return;
        }
        let r = range as f32;
        let c = v3(p);
        let cube = Aabb::new(c - Vector::splat(r), c + Vector::splat(r));
        for leaf in self.bvh.intersect_aabb(&cube) {
            if let Some(cp) = self.closest_point(leaf, p)
                && cp.distance <= range
            {
                f(cp);
            }
        }
    }

    /// Broad + narrow phase for a scan from `p`: collects into `out` every obstacle within
    /// `range` (BVH query, then exact distance), in a sensor-centred frame. Returns false if
    /// none is in range.
    pub(crate) fn prepare(&self, p: [f64; 3], range: f64, out: &mut Vec<Prepared>) -> bool {
        out.clear();
        self.for_each_within(p, range, |cp| {
            let Some(b) = self.bodies.get(cp.obstacle as usize) else {
                return;
            };
            let rel = |q: [f64; 3]| v3([q[0] - p[0], q[1] - p[1], q[2] - p[2]]);
            let local = match (&b.geom, b.aabb64) {
                (Geom::Cuboid(_), Some((min, max))) => Local::Aabb(Aabb::new(rel(min), rel(max))),
                (Geom::Cuboid(c), None) => {
                    let inv_rot = b.pose.rotation.inverse();
                    let d = [0, 1, 2].map(|k| p[k] - b.center64[k]);
                    Local::Obb {
                        cuboid: *c,
                        origin: inv_rot * v3(d),
                        inv_rot,
                    }
                }
                (Geom::Ball(ball), _) => Local::Ball {
                    ball: *ball,
                    origin: v3([0, 1, 2].map(|k| p[k] - b.center64[k])),
                },
            };
            out.push(Prepared {
                obstacle: cp.obstacle,
                local,
            });
        });
        !out.is_empty()
    }

    /// First hit of the unit direction `dir` from the prepared origin among `prep`
    /// (every obstacle that can be hit within `max_toi`, so occlusion is exact).
    ///
    /// `inv_dir` is the componentwise inverse of `dir` with `f32::MAX` for zero components
    /// (see [`crate::Beams`]); axis-aligned boxes use the slab test with it, which is the same
    /// test as parry's `Aabb::cast_local_ray` without the divisions.
    pub(crate) fn cast_prepared(
        prep: &[Prepared],
        dir: Vector,
        inv_dir: Vector,
        max_toi: f32,
    ) -> Option<(u32, f32)> {
        let mut best = max_toi;
        let mut hit = None;
        for pr in prep {
            let t = match &pr.local {
                Local::Aabb(a) => slab(a, inv_dir, best),
                Local::Obb {
                    cuboid,
                    origin,
                    inv_rot,
                } => cuboid.cast_local_ray(&Ray::new(*origin, *inv_rot * dir), best, true),
                Local::Ball { ball, origin } => {
                    ball.cast_local_ray(&Ray::new(*origin, dir), best, true)
                }
            };
            if let Some(t) = t
                && (t < best || hit.is_none())
            {
                best = t;
                hit = Some((pr.obstacle, t));
            }
        }
        hit
    }
}

/// Slab test of a ray from the origin with inverse direction `inv` against `a`, solid:
/// the entry time max(0, maxᵢ min(t1ᵢ, t2ᵢ)) if it does not exceed the exit time
/// minᵢ max(t1ᵢ, t2ᵢ) (nor `max_toi`), with t1 = a.min·inv, t2 = a.max·inv. A zero direction
/// component has inv = `f32::MAX` (finite, so 0·inv = 0 and no NaN appears): its slab is then
/// all of ℝ if the origin lies strictly inside it, else empty or a single point t = 0.
#[inline]
fn slab(a: &Aabb, inv: Vector, max_toi: f32) -> Option<f32> {
    let t1 = a.mins * inv;
    let t2 = a.maxs * inv;
    let tmin = t1.min(t2).max_element().max(0.0);
    let tmax = t1.max(t2).min_element().min(max_toi);
    (tmin <= tmax).then_some(tmin)
}

/// The inverse direction used by the slab test: 1/dᵢ, or `f32::MAX` where dᵢ = 0.
pub(crate) fn inverse_dir(d: Vector) -> Vector {
    let inv = |x: f32| if x == 0.0 { f32::MAX } else { 1.0 / x };
    Vector::new(inv(d.x), inv(d.y), inv(d.z))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The division-free slab test agrees with parry's `Aabb::cast_local_ray` (solid).
    #[test]
    fn slab_matches_parry_aabb_cast() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut hits = 0;
        for k in 0..20000 {
            let c = Vector::new(
                rng.gen_range(-3.0..3.0),
                rng.gen_range(-3.0..3.0),
                rng.gen_range(-3.0..3.0),
            );
            let h = Vector::new(
                rng.gen_range(0.1..2.0),
                rng.gen_range(0.1..2.0),
                rng.gen_range(0.1..2.0),
            );
            let a = Aabb::new(c - h, c + h);
            // Some axis-parallel directions to exercise zero components.
            let d = match k % 4 {
                0 => Vector::new(0.0, rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)),
                1 => Vector::new(1.0, 0.0, 0.0),
                _ => Vector::new(
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                ),
            }
            .normalize();
            let max = 4.0;
            let ours = slab(&a, inverse_dir(d), max);
            let theirs = a.cast_local_ray(&Ray::new(Vector::ZERO, d), max, true);
            match (ours, theirs) {
                (Some(x), Some(y)) => {
                    hits += 1;
                    assert!((x - y).abs() < 1e-5, "{x} vs {y}")
                }
                (None, None) => {}
                // Grazing cases may differ by rounding only: the hit point must be on the box surface.
                (Some(t), None) | (None, Some(t)) => {
                    let q = d * t;
                    let dist = a.distance_to_local_point(q, true);
                    assert!(
                        dist < 1e-4,
                        "disagreement away from a grazing hit: t={t}, dist={dist}"
                    );
                }
            }
        }
        assert!(hits > 1000);
    }
}
