//! The hard clearance (`controller.avoidance.min_clearance`): regions that no
//! predicted output may enter, and their convexification.
//!
//! A [`HardRegion`] is an obstacle grown by the clearance r:
//!
//! * a sensed sphere's point c: the ball of radius r about c, widened to the
//!   half-space nᵀ(y − c) < r, n the unit direction from c to the sensor
//!   ([`HardRegion::Sensed`]; the sensor reports each obstacle's closest point,
//!   so the convex obstacle lies behind the plane through c facing the sensor
//!   and the half-space keeps r from all of it, not only from the point);
//! * a ball ‖y − c‖ < r (a static sphere of radius R grown to R + r);
//! * an oriented box grown by r: signed distance sd(y) < r;
//! * an ellipsoid with every semi-axis grown by r (a superset of the points
//!   within r of the ellipsoid, so staying out of it keeps the clearance).
//!
//! The constraint "y outside the region" is not convex. About a point ȳ it is
//! replaced by one half-space {y : nᵀy ≥ h(n)} with h the support function of
//! the region in the unit direction n ([`HardRegion::halfspace`]). Every point
//! of that half-space lies outside the region whatever n is (inner
//! approximation): an iterate that meets the linearised rows meets the true
//! constraint. For a ball, n = (ȳ − c)/‖ȳ − c‖ gives the tangent plane, the
//! linearisation of ‖y − c‖² ≥ r² about ȳ rescaled to the point where it
//! touches the ball. A sensed point's region is a half-space already: its row
//! is exact.

use common::msg::{Obstacle, ObstacleKind};
use common::scenario::Region;

use crate::penalty::{KeepOut, inflate_ellipsoid};

/// Deficits up to this (m) count as met: well above the QP's residuals, far
/// below any geometric meaning.
pub const CLEAR_TOL: f64 = 1e-5;

/// An obstacle grown by the clearance, in the d ≤ 3 avoidance outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HardRegion {
    /// A sensed point c, seen from the sensor position s: n = (s − c)/‖s − c‖,
    /// nᵀ(y − c) < r. The point is the closest one of a convex obstacle to the
    /// sensor, so that obstacle lies behind the plane through c facing s: this
    /// region holds it grown by r, and it holds the ball of radius r about c.
    Sensed {
        /// The reported point.
        c: [f64; 3],
        /// Unit normal towards the sensor.
        n: [f64; 3],
        /// Clearance.
        r: f64,
    },
    /// ‖y − c‖ < r.
    Ball {
        /// Centre.
        c: [f64; 3],
        /// Radius (clearance included).
        r: f64,
    },
    /// sd(y) < r for the oriented box (c, h, rot).
    Box {
        /// Centre.
        c: [f64; 3],
        /// Half extents.
        h: [f64; 3],
        /// Rotation box → world (columns are the box axes).
        rot: [[f64; 3]; 3],
        /// Clearance.
        r: f64,
    },
    /// (y − c)ᵀE(y − c) < 1, E with every semi-axis grown by the clearance.
    Ellipsoid {
        /// Centre.
        c: [f64; 3],
        /// Grown shape matrix.
        e: [[f64; 3]; 3],
        /// E⁻¹ (for the support function).
        e_inv: [[f64; 3]; 3],
        /// The smallest grown semi-axis (scales the deficit to metres).
        a_min: f64,
    },
}

/// The first (up to) 3 entries of v, zero-padded.
fn vec3(v: &[f64]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (i, x) in v.iter().take(3).enumerate() {
        out[i] = *x;
    }
    out
}

/// The top-left d×d block of a row-major matrix, zero-padded.
fn mat3(m: &[Vec<f64>], d: usize) -> [[f64; 3]; 3] {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in m.iter().take(d).enumerate() {
        for (j, v) in row.iter().take(d).enumerate() {
            out[i][j] = *v;
        }
    }
    out
}

fn dot(a: &[f64; 3], b: &[f64; 3], d: usize) -> f64 {
    (0..d).map(|i| a[i] * b[i]).sum()
}

/// A unit vector along v, or the first axis when v is (nearly) zero.
fn unit(v: [f64; 3], d: usize) -> [f64; 3] {
    let n = dot(&v, &v, d).sqrt();
    if n > 1e-12 && n.is_finite() {
        let mut out = [0.0; 3];
        for i in 0..d {
            out[i] = v[i] / n;
        }
        out
    } else {
        [1.0, 0.0, 0.0]
    }
}

impl HardRegion {
    /// The ellipsoid {(y−c)ᵀE(y−c) < 1} with every semi-axis grown by `r`.
    fn ellipsoid(c: [f64; 3], e: &[[f64; 3]; 3], d: usize, r: f64) -> Option<HardRegion> {
        let eg = inflate_ellipsoid(e, d, r);
        let m = nalgebra::DMatrix::from_fn(d, d, |i, j| eg[i][j]);
        let eig = nalgebra::SymmetricEigen::new(m.clone());
        let lmax = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
        let inv = m.try_inverse()?;
        let mut e_inv = [[0.0; 3]; 3];
        for i in 0..d {
            for j in 0..d {
                e_inv[i][j] = inv[(i, j)];
            }
        }
        (lmax > 0.0 && lmax.is_finite()).then(|| HardRegion::Ellipsoid {
            c,
            e: eg,
            e_inv,
            a_min: 1.0 / lmax.sqrt(),
        })
    }

    /// A static keep-out region grown by `r` (`None` for keep-in regions).
    pub fn from_region(reg: &Region, d: usize, r: f64) -> Option<HardRegion> {
        match reg {
            Region::Sphere { center, radius, .. } => Some(HardRegion::Ball {
                c: vec3(center),
                r: radius + r,
            }),
            Region::Ellipsoid { center, shape, .. } => {
                Self::ellipsoid(vec3(center), &mat3(shape, d), d, r)
            }
            Region::Box {
                center,
                half_extents,
                rotation,
                ..
            } => {
                let mut rot = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
                if let Some(rm) = rotation {
                    rot = mat3(rm, d);
                }
                Some(HardRegion::Box {
                    c: vec3(center),
                    h: vec3(half_extents),
                    rot,
                    r,
                })
            }
            Region::KeepInEllipses { .. } => None,
        }
    }

    /// A sensed obstacle (validated here) grown by `r`, seen from the sensor at
    /// `s`: a sphere is its reported point ([`HardRegion::Sensed`]; the ball of
    /// radius `r` about it when s is at the point).
    pub fn from_obstacle(ob: &Obstacle, r: f64, s: &[f64; 3]) -> Option<HardRegion> {
        let kind = ob.check().ok()?;
        let m = &ob.matrix;
        match kind {
            ObstacleKind::Sphere => {
                let c = ob.center;
                let v = [s[0] - c[0], s[1] - c[1], s[2] - c[2]];
                if dot(&v, &v, 3).sqrt() <= 1e-9 {
                    return Some(HardRegion::Ball { c, r });
                }
                Some(HardRegion::Sensed {
                    c,
                    n: unit(v, 3),
                    r,
                })
            }
            ObstacleKind::Box => Some(HardRegion::Box {
                c: ob.center,
                h: ob.half_extents,
                rot: [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]],
                r,
            }),
            ObstacleKind::Ellipsoid => {
                let e = [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]];
                Self::ellipsoid(ob.center, &e, 3, r)
            }
        }
    }

    /// How far (m) y lies inside the region: positive inside, ≤ 0 outside
    /// (for the ellipsoid, 1 − √q scaled by the smallest semi-axis: its sign is exact).
    pub fn deficit(&self, y: &[f64; 3], d: usize) -> f64 {
        match self {
            HardRegion::Sensed { c, n, r } => r - (0..d).map(|i| n[i] * (y[i] - c[i])).sum::<f64>(),
            HardRegion::Ball { c, r } => {
                let s: f64 = (0..d).map(|i| (y[i] - c[i]).powi(2)).sum();
                r - s.sqrt()
            }
            HardRegion::Box { c, h, rot, r } => {
                let mut g = [0.0; 3];
                let ko = unit_box(c, h, rot);
                // g = −sd
                r + ko.eval(y, d, &mut g)
            }
            HardRegion::Ellipsoid { c, e, a_min, .. } => {
                let mut q = 0.0;
                for i in 0..d {
                    for j in 0..d {
                        q += (y[i] - c[i]) * e[i][j] * (y[j] - c[j]);
                    }
                }
                (1.0 - q.max(0.0).sqrt()) * a_min
            }
        }
    }

    /// The half-space {y : nᵀy ≥ h} (n unit) about ȳ that lies outside the
    /// region: h is the region's support function in direction n, so the
    /// half-space is an inner approximation of "outside" for any n; n is the
    /// outward direction at ȳ.
    pub fn halfspace(&self, ybar: &[f64; 3], d: usize) -> ([f64; 3], f64) {
        match self {
            HardRegion::Sensed { c, n, r } => (*n, dot(n, c, d) + r),
            HardRegion::Ball { c, r } => {
                let mut v = [0.0; 3];
                for i in 0..d {
                    v[i] = ybar[i] - c[i];
                }
                let n = unit(v, d);
                (n, dot(&n, c, d) + r)
            }
            HardRegion::Box { c, h, rot, r } => {
                let mut g = [0.0; 3];
                let ko = unit_box(c, h, rot);
                ko.eval(ybar, d, &mut g);
                // ∇sd = −g
                let n = unit([-g[0], -g[1], -g[2]], d);
                let mut s = dot(&n, c, d) + r;
                for k in 0..d {
                    let ak: f64 = (0..d).map(|i| rot[i][k] * n[i]).sum();
                    s += h[k] * ak.abs();
                }
                (n, s)
            }
            HardRegion::Ellipsoid { c, e, e_inv, .. } => {
                let mut v = [0.0; 3];
                for i in 0..d {
                    v[i] = (0..d).map(|j| e[i][j] * (ybar[j] - c[j])).sum();
                }
                let n = unit(v, d);
                let mut q = 0.0;
                for i in 0..d {
                    for j in 0..d {
                        q += n[i] * e_inv[i][j] * n[j];
                    }
                }
                (n, dot(&n, c, d) + q.max(0.0).sqrt())
            }
        }
    }
}

/// The box as a keep-out region without margin: its signed distance is the clearance's.
fn unit_box(c: &[f64; 3], h: &[f64; 3], rot: &[[f64; 3]; 3]) -> KeepOut {
    KeepOut::Box {
        c: *c,
        h: *h,
        rot: *rot,
        margin: 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn regions() -> Vec<HardRegion> {
        let c = 30f64.to_radians();
        let rot = [
            [c.cos(), -c.sin(), 0.0],
            [c.sin(), c.cos(), 0.0],
            [0.0, 0.0, 1.0],
        ];
        let e = [[0.25, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 4.0]];
        vec![
            HardRegion::Ball {
                c: [1.0, -0.5, 2.0],
                r: 1.0,
            },
            HardRegion::Box {
                c: [0.0, 1.0, 0.5],
                h: [2.0, 0.5, 1.0],
                rot,
                r: 1.0,
            },
            HardRegion::ellipsoid([0.5, 0.0, -1.0], &e, 3, 1.0).unwrap(),
            HardRegion::from_obstacle(
                &Obstacle::sphere([2.0, 2.0, 0.0], 2.0),
                1.0,
                &[4.0, 1.0, 1.0],
            )
            .unwrap(),
        ]
    }

    proptest! {
        /// Inner approximation: every point meeting the linearised row about any
        /// ȳ keeps the true clearance.
        #[test]
        fn linearised_clearance_is_an_inner_approximation(
            yb in prop::array::uniform3(-5.0f64..5.0),
            y in prop::array::uniform3(-6.0f64..6.0),
        ) {
            for reg in regions() {
                let (n, h) = reg.halfspace(&yb, 3);
                if dot(&n, &y, 3) >= h {
                    prop_assert!(reg.deficit(&y, 3) <= 1e-9, "{reg:?} ȳ={yb:?} y={y:?}");
                }
            }
        }
    }

    /// The tangent plane of a ball touches it: the closest point of the row's
    /// boundary to the centre is at distance r.
    #[test]
    fn ball_row_is_the_tangent_plane() {
        let reg = HardRegion::Ball {
            c: [0.0, 0.0, 0.0],
            r: 1.0,
        };
        let (n, h) = reg.halfspace(&[3.0, 4.0, 0.0], 3);
        assert!((n[0] - 0.6).abs() < 1e-12 && (n[1] - 0.8).abs() < 1e-12);
        assert!((h - 1.0).abs() < 1e-12);
        assert!((reg.deficit(&[0.6, 0.8, 0.0], 3)).abs() < 1e-12);
    }

    /// A sensed point keeps the clearance to the plane through it facing the
    /// sensor, which holds the ball of the clearance about the point and the
    /// convex obstacle whose closest point it is.
    #[test]
    fn sensed_point_keeps_the_clearance_to_its_supporting_plane() {
        let ob = Obstacle::sphere([1.0, 2.0, 3.0], 2.0);
        let reg = HardRegion::from_obstacle(&ob, 0.5, &[4.0, 2.0, 3.0]).unwrap();
        assert!(matches!(reg, HardRegion::Sensed { n, .. } if n == [1.0, 0.0, 0.0]));
        // the box x ≤ 1 whose closest point to the sensor is c: every point of
        // it, and every point within 0.5 of the ball about c, is in the region
        for y in [[1.0, -5.0, 3.0], [0.0, 9.0, -4.0], [1.4, 2.2, 3.1]] {
            assert!(reg.deficit(&y, 3) > 0.0, "{y:?}");
        }
        assert!(reg.deficit(&[1.5, 40.0, 3.0], 3) <= 0.0);
        let at = HardRegion::from_obstacle(&ob, 0.5, &[1.0, 2.0, 3.0]).unwrap();
        assert_eq!(
            at,
            HardRegion::Ball {
                c: [1.0, 2.0, 3.0],
                r: 0.5
            }
        );
    }
}
