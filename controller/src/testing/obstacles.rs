//! Synthetic sensed obstacles for tests and benchmarks: spheres of radius 2 m
//! placed ahead of the UAV on its way to the target.

use common::msg::Obstacle;

/// `n` spheres of radius 2 m about 3 m ahead of the position `x[0..3]`,
/// towards the target position `t[0..3]`, spread on a 1.5 m ring across the
/// direction of travel (one sphere: on the line). [`spheres_at_distance`] with
/// 3 m.
pub fn spheres_ahead(n: usize, x: &[f64], t: &[f64]) -> Vec<Obstacle> {
    spheres_at_distance(n, x, t, 3.0)
}

/// As [`spheres_ahead`], with the centres `ahead` metres from `x[0..3]` along
/// the direction to `t[0..3]` (before the ring's 1.5 m offset across it).
pub fn spheres_at_distance(n: usize, x: &[f64], t: &[f64], ahead: f64) -> Vec<Obstacle> {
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
            Obstacle::sphere(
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

/// The sensed set a window of steps sees.
#[derive(Clone, Debug)]
pub enum Spheres {
    /// `n` spheres placed anew `ahead` metres ahead of every step's state, so
    /// they retreat with the UAV (no spheres for `n = 0`).
    Moving {
        /// How many.
        n: usize,
        /// Distance ahead, m.
        ahead: f64,
    },
    /// A set fixed in the world, as a sensed obstacle is.
    Fixed(Vec<Obstacle>),
}

impl Spheres {
    /// `n` spheres fixed `ahead` metres ahead of `start` towards `target`.
    pub fn fixed(n: usize, start: &[f64], target: &[f64], ahead: f64) -> Spheres {
        Spheres::Fixed(spheres_at_distance(n, start, target, ahead))
    }

    /// The set seen at state `x` on the way to `target`.
    pub fn at(&self, x: &[f64], target: &[f64]) -> Vec<Obstacle> {
        match self {
            Spheres::Moving { n: 0, .. } => Vec::new(),
            Spheres::Moving { n, ahead } => spheres_at_distance(*n, x, target, *ahead),
            Spheres::Fixed(set) => set.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The default UAV scenario's start position and target position.
    fn start_and_target() -> ([f64; 3], [f64; 3]) {
        let s = crate::testing::load("uav_cluttered.toml");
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
    /// √(a² + 2.25 ± 3a·d_z) from the start (a hand computation). At a = 2 m the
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
