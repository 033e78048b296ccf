//! Avoidance penalties F(y, O) and their convexifications.
//!
//! All regions live in the coordinates of the avoidance outputs
//! (d = `avoidance.outputs.len()` ≤ 3 components of y).
//!
//! * **Keep-out** regions (spheres, ellipsoids, boxes, sensed obstacles) have
//!   one concave function g with F = max(0, g)^ε:
//!   - sphere: g = (r + σ)² − ‖y − c‖² (σ the safety margin);
//!   - ellipsoid {(y−c)'E(y−c) ≤ 1}: g = 1 − (y−c)'E_σ(y−c), where E_σ has
//!     every semi-axis grown by σ;
//!   - oriented box: g = σ − sd(y), sd the signed distance to the box
//!     (negative inside), i.e. the penetration depth of the σ-inflated box.
//!
//!   g is concave in all three cases, so its linearisation ĝ at ȳ is an upper
//!   bound (convex–concave procedure): max(0, ĝ)^ε ≥ F.
//! * **Keep-in** unions of ellipsoids (the ball-on-plate plate) have
//!   F = (Π_i max(0, g_i))^ε with convex g_i = (y−c)'E_i(y−c) − 1 + σ.
//!   Writing a_i = max(0, g_i), the product is linearised by the product rule
//!   about ā_i = a_i(ȳ): Π a_i ≈ Σ_i c_i a_i − (n−1)Π ā, c_i = Π_{j≠i} ā_j ≥ 0,
//!   and each a_i is kept as the convex max(0, ĝ_i) of the linearised g_i.
//!   This keeps the "stay inside ellipse i" information even where F is
//!   locally flat (one factor zero), which a plain Gauss–Newton linearisation
//!   of F would lose.

/// A keep-out primitive with its margin already applied.
#[derive(Debug, Clone, Copy)]
pub enum KeepOut {
    /// Ball: g = r² − ‖y − c‖² (r includes the margin).
    Sphere {
        /// Centre.
        c: [f64; 3],
        /// Inflated radius.
        r: f64,
    },
    /// Ellipsoid: g = 1 − (y−c)'E(y−c) (E inflated by the margin).
    Ellipsoid {
        /// Centre.
        c: [f64; 3],
        /// Shape matrix (row-major d×d in the top-left of 3×3).
        e: [[f64; 3]; 3],
    },
    /// Oriented box: g = margin − sd(y).
    Box {
        /// Centre.
        c: [f64; 3],
        /// Half extents.
        h: [f64; 3],
        /// Rotation box → world (columns are the box axes).
        rot: [[f64; 3]; 3],
        /// Safety margin.
        margin: f64,
    },
}

/// A keep-in union of ellipsoids with common centre.
#[derive(Debug, Clone)]
pub struct KeepIn {
    /// Centre.
    pub c: [f64; 3],
    /// Shape matrices E_i.
    pub es: Vec<[[f64; 3]; 3]>,
    /// Margin level σ in g_i = (y−c)'E_i(y−c) − 1 + σ.
    pub margin: f64,
}

/// Inflates an ellipsoid shape matrix so that every semi-axis grows by `m`.
pub fn inflate_ellipsoid(e: &[[f64; 3]; 3], d: usize, m: f64) -> [[f64; 3]; 3] {
    if m == 0.0 {
        return *e;
    }
    let mat = nalgebra::DMatrix::from_fn(d, d, |i, j| e[i][j]);
    let eig = nalgebra::SymmetricEigen::new(mat);
    let mut out = [[0.0; 3]; 3];
    for k in 0..d {
        let lam = eig.eigenvalues[k].max(1e-300);
        let a = 1.0 / lam.sqrt() + m;
        let l2 = 1.0 / (a * a);
        for i in 0..d {
            for j in 0..d {
                out[i][j] += l2 * eig.eigenvectors[(i, k)] * eig.eigenvectors[(j, k)];
            }
        }
    }
    out
}

fn quad(e: &[[f64; 3]; 3], v: &[f64; 3], d: usize, ev: &mut [f64; 3]) -> f64 {
    let mut s = 0.0;
    for i in 0..d {
        let mut t = 0.0;
        for j in 0..d {
            t += e[i][j] * v[j];
        }
        ev[i] = t;
        s += v[i] * t;
    }
    s
}

impl KeepOut {
    /// g(y) and ∇g(y) (first d components).
    pub fn eval(&self, y: &[f64; 3], d: usize, grad: &mut [f64; 3]) -> f64 {
        *grad = [0.0; 3];
        match self {
            KeepOut::Sphere { c, r } => {
                let mut s = 0.0;
                for i in 0..d {
                    let v = y[i] - c[i];
                    s += v * v;
                    grad[i] = -2.0 * v;
                }
                r * r - s
            }
            KeepOut::Ellipsoid { c, e } => {
                let mut v = [0.0; 3];
                for i in 0..d {
                    v[i] = y[i] - c[i];
                }
                let mut ev = [0.0; 3];
                let s = quad(e, &v, d, &mut ev);
                for i in 0..d {
                    grad[i] = -2.0 * ev[i];
                }
                1.0 - s
            }
            KeepOut::Box { c, h, rot, margin } => {
                // local coordinates q = Rᵀ (y − c)
                let mut q = [0.0; 3];
                for k in 0..d {
                    for i in 0..d {
                        q[k] += rot[i][k] * (y[i] - c[i]);
                    }
                }
                let mut out = [0.0; 3];
                let mut outside = 0.0;
                let mut best = f64::NEG_INFINITY;
                let mut kbest = 0;
                for k in 0..d {
                    let e = q[k].abs() - h[k];
                    if e > 0.0 {
                        out[k] = e * q[k].signum();
                        outside += e * e;
                    }
                    if e > best {
                        best = e;
                        kbest = k;
                    }
                }
                let (sd, gl) = if outside > 0.0 {
                    let n = outside.sqrt();
                    let mut gl = [0.0; 3];
                    for k in 0..d {
                        gl[k] = out[k] / n;
                    }
                    (n, gl)
                } else {
                    let mut gl = [0.0; 3];
                    gl[kbest] = if q[kbest] >= 0.0 { 1.0 } else { -1.0 };
                    (best, gl)
                };
                // ∇sd (world) = R gl ; g = margin − sd
                for i in 0..d {
                    let mut s = 0.0;
                    for k in 0..d {
                        s += rot[i][k] * gl[k];
                    }
                    grad[i] = -s;
                }
                margin - sd
            }
        }
    }

    /// A rough distance of `y` to the region (for choosing the nearest obstacles).
    pub fn distance(&self, y: &[f64; 3], d: usize) -> f64 {
        let mut g = [0.0; 3];
        match self {
            KeepOut::Sphere { c, r } => {
                let s: f64 = (0..d).map(|i| (y[i] - c[i]).powi(2)).sum();
                s.sqrt() - r
            }
            KeepOut::Box { .. } => -self.eval(y, d, &mut g),
            KeepOut::Ellipsoid { c, .. } => {
                let v = self.eval(y, d, &mut g);
                let s: f64 = (0..d).map(|i| (y[i] - c[i]).powi(2)).sum();
                s.sqrt() * (-v).max(-1.0)
            }
        }
    }
}

impl KeepIn {
    /// g_i(y) and ∇g_i(y) for every ellipse, written into `g` and `grads`.
    pub fn eval(&self, y: &[f64; 3], d: usize, g: &mut [f64], grads: &mut [[f64; 3]]) {
        let mut v = [0.0; 3];
        for i in 0..d {
            v[i] = y[i] - self.c[i];
        }
        for (k, e) in self.es.iter().enumerate() {
            let mut ev = [0.0; 3];
            let s = quad(e, &v, d, &mut ev);
            g[k] = s - 1.0 + self.margin;
            grads[k] = [0.0; 3];
            for i in 0..d {
                grads[k][i] = 2.0 * ev[i];
            }
        }
    }

    /// The residual r = Π max(0, g_i).
    pub fn residual(&self, y: &[f64; 3], d: usize) -> f64 {
        let mut g = [0.0; 4];
        let mut gr = [[0.0; 3]; 4];
        let n = self.es.len();
        self.eval(y, d, &mut g[..n], &mut gr[..n]);
        g[..n].iter().map(|v| v.max(0.0)).product()
    }
}

/// max(0, v)^ε.
#[inline]
pub fn pow_eps(v: f64, eps2: bool) -> f64 {
    let m = v.max(0.0);
    if eps2 { m * m } else { m }
}

/// Synthetic sensed obstacles for tests and benchmarks: `n` spheres of radius 2 m
/// about 3 m ahead of the position `x[0..3]`, towards the target position `t[0..3]`,
/// spread on a 1.5 m ring across the direction of travel (one sphere: on the line).
/// [`spheres_at_distance`] with 3 m.
pub fn spheres_ahead(n: usize, x: &[f64], t: &[f64]) -> Vec<common::msg::Obstacle> {
    spheres_at_distance(n, x, t, 3.0)
}

/// As [`spheres_ahead`], with the centres `ahead` metres from `x[0..3]` along the
/// direction to `t[0..3]` (before the ring's 1.5 m offset across it).
pub fn spheres_at_distance(
    n: usize,
    x: &[f64],
    t: &[f64],
    ahead: f64,
) -> Vec<common::msg::Obstacle> {
    let mut dir = [t[0] - x[0], t[1] - x[1], t[2] - x[2]];
    let l = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2])
        .sqrt()
        .max(1e-9);
    for v in dir.iter_mut() {
        *v /= l;
    }
    (0..n)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / n.max(1) as f64;
            let lat = if n == 1 { 0.0 } else { 1.5 };
            common::msg::Obstacle::sphere(
                [
                    x[0] + ahead * dir[0] - lat * a.sin() * dir[1],
                    x[1] + ahead * dir[1] + lat * a.sin() * dir[0],
                    x[2] + ahead * dir[2] + lat * a.cos(),
                ],
                2.0,
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The default UAV scenario's start position and target position.
    fn start_and_target() -> ([f64; 3], [f64; 3]) {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios/uav_cluttered.toml");
        let s = common::scenario::Scenario::load(&p).expect("the UAV scenario loads");
        let (x, t) = (&s.plant.x0, &s.controller.target);
        ([x[0], x[1], x[2]], [t[0], t[1], t[2]])
    }

    /// Distances from `x` to the two centres of [`spheres_at_distance`] (radius
    /// 2 m).
    fn centre_distances(x: &[f64; 3], t: &[f64; 3], ahead: f64) -> Vec<f64> {
        spheres_at_distance(2, x, t, ahead)
            .iter()
            .map(|o| {
                assert_eq!(o.radius, 2.0);
                (0..3)
                    .map(|i| (o.center[i] - x[i]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .collect()
    }

    /// The benches' placements from the UAV scenario's start: the pair sits
    /// ±1.5 m in z off the line of travel d, so its centres lie
    /// √(a² + 2.25 ± 3a·d_z) from the start. At a = 2 m the
    /// start is outside both spheres (2.046 m from the lower centre), at 1.5 m
    /// inside the lower one (1.718 m): 2 m is the closest placement in steps of
    /// 0.5 m with the start outside both (`benches/controller_step.rs`,
    /// `uav_contact_*`). `spheres_ahead` is the 3 m placement.
    #[test]
    fn sphere_pair_distances_from_the_start() {
        let (x, t) = start_and_target();
        let d: Vec<f64> = (0..3).map(|i| t[i] - x[i]).collect();
        let dz = d[2] / (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        for a in [1.5, 2.0, 3.0] {
            let got = centre_distances(&x, &t, a);
            let want = [
                (a * a + 2.25 + 3.0 * a * dz).sqrt(),
                (a * a + 2.25 - 3.0 * a * dz).sqrt(),
            ];
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 1e-12, "a = {a}: {g} against {w}");
            }
        }
        assert!(centre_distances(&x, &t, 2.0).iter().all(|&r| r > 2.0));
        assert!(centre_distances(&x, &t, 1.5).iter().any(|&r| r < 2.0));
        let a = spheres_ahead(2, &x, &t);
        let b = spheres_at_distance(2, &x, &t, 3.0);
        assert_eq!(a.len(), 2);
        for (p, q) in a.iter().zip(&b) {
            assert_eq!(p.center, q.center);
        }
    }
}
