//! The beam pattern: unit ray directions covering the full sphere.
//!
//! A [`BeamPattern`] of `A` azimuths × `E` elevation rings places rings at elevations
//! `e_j = −90° + j·Δe`, `Δe = 180°/(E−1)`, `j = 0..E`, and on every ring `A` rays at azimuths
//! `a_i = i·Δa`, `Δa = 360°/A`. The two polar rings collapse to one ray each, so the pattern
//! has `A·(E−2) + 2` distinct rays (default 180 × 91 → **16 022 rays**).
//!
//! # Angular resolution
//! Any direction `(a, e)` lies between two rings; the ring point at the same azimuth is at most
//! `Δe/2` away (along a meridian), and along that ring the nearest ray is at most `Δa/2` of
//! longitude away, i.e. at most `(Δa/2)·cos e ≤ Δa/2` of arc. By the triangle inequality every
//! direction is within
//!
//! ```text
//! γ = Δe/2 + Δa/2
//! ```
//!
//! of some ray ([`Beams::max_gap_rad`]). Default: Δa = Δe = 2°, **γ = 2°**.
//!
//! A convex object that contains a ball of radius ρ whose centre is at distance d > ρ fills the
//! cone of half-angle asin(ρ/d) around the centre direction, so it is hit by at least one ray if
//! asin(ρ/d) > γ, i.e. ρ > d·sin γ. At d = 4 m the default pattern therefore sees every object
//! thicker than 2·4·sin 2° = **0.28 m**; a 1 m object (ρ = 0.5 m, cone half-angle 7.2°) is hit
//! by many rays, the one nearest its centre at t ≤ d·cos γ − √(ρ² − d² sin² γ) ≈ 3.52 m, inside
//! the 4 m range, so the default in `common` suffices at that range.

use common::scenario::BeamPattern;
use parry3d::math::Vector;

use crate::world::{inverse_dir, v3};

/// Precomputed unit ray directions of a [`BeamPattern`].
#[derive(Debug, Clone)]
pub struct Beams {
    dirs: Vec<[f64; 3]>,
    /// `f32` copies for parry, and their slab-test inverses.
    dirs32: Vec<Vector>,
    inv32: Vec<Vector>,
    azimuth: u32,
    elevation: u32,
}

impl Beams {
    /// Builds the directions. `azimuth ≥ 1` and `elevation ≥ 2` are enforced by clamping
    /// (the scenario validator already requires `azimuth ≥ 3`, `elevation ≥ 2`).
    pub fn new(p: &BeamPattern) -> Beams {
        let na = p.azimuth.max(1);
        let ne = p.elevation.max(2);
        let de = std::f64::consts::PI / (ne - 1) as f64;
        let da = std::f64::consts::TAU / na as f64;
        let mut dirs = Vec::with_capacity((na as usize) * (ne as usize - 2) + 2);
        dirs.push([0.0, 0.0, -1.0]);
        for j in 1..ne - 1 {
            let e = -std::f64::consts::FRAC_PI_2 + j as f64 * de;
            let (se, ce) = e.sin_cos();
            for i in 0..na {
                let (sa, ca) = (i as f64 * da).sin_cos();
                dirs.push([ce * ca, ce * sa, se]);
            }
        }
        dirs.push([0.0, 0.0, 1.0]);
        let dirs32: Vec<Vector> = dirs.iter().map(|d| v3(*d)).collect();
        let inv32 = dirs32.iter().map(|d| inverse_dir(*d)).collect();
        Beams {
            dirs,
            dirs32,
            inv32,
            azimuth: na,
            elevation: ne,
        }
    }

    /// The unit directions, ring by ring from the south pole (−z) to the north pole (+z).
    pub fn dirs(&self) -> &[[f64; 3]] {
        &self.dirs
    }

    /// `f32` directions and their slab-test inverses (same order as [`Beams::dirs`]).
    pub(crate) fn dirs32(&self) -> (&[Vector], &[Vector]) {
        (&self.dirs32, &self.inv32)
    }

    /// Number of distinct rays, `A·(E−2) + 2`.
    pub fn len(&self) -> usize {
        self.dirs.len()
    }

    /// Never true (a pattern has at least the two polar rays).
    pub fn is_empty(&self) -> bool {
        self.dirs.is_empty()
    }

    /// Upper bound γ = Δe/2 + Δa/2 on the angle between any direction and its nearest ray, rad.
    pub fn max_gap_rad(&self) -> f64 {
        0.5 * std::f64::consts::PI / (self.elevation - 1) as f64
            + 0.5 * std::f64::consts::TAU / self.azimuth as f64
    }

    /// Diameter of the smallest convex object (diameter of its inscribed ball) guaranteed to be
    /// hit at centre distance `d`: `2·d·sin γ`, m.
    pub fn min_detectable_size(&self, d: f64) -> f64 {
        2.0 * d * self.max_gap_rad().sin()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_pattern_counts_and_resolution() {
        let b = Beams::new(&BeamPattern::default());
        assert_eq!(b.len(), 180 * 89 + 2);
        assert!((b.max_gap_rad().to_degrees() - 2.0).abs() < 1e-12);
        assert!(b.min_detectable_size(4.0) < 0.3);
        for d in b.dirs() {
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            assert!((n - 1.0).abs() < 1e-12);
        }
    }

    /// The bound γ is respected: for many random directions the nearest ray is within γ.
    #[test]
    fn every_direction_is_within_the_gap_bound() {
        use rand::{Rng, SeedableRng};
        let b = Beams::new(&BeamPattern {
            azimuth: 36,
            elevation: 19,
        });
        let g = b.max_gap_rad();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..2000 {
            let z: f64 = rng.gen_range(-1.0..1.0);
            let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
            let s = (1.0 - z * z).sqrt();
            let u = [s * a.cos(), s * a.sin(), z];
            let best = b
                .dirs()
                .iter()
                .map(|d| {
                    (d[0] * u[0] + d[1] * u[1] + d[2] * u[2])
                        .clamp(-1.0, 1.0)
                        .acos()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(best <= g + 1e-12, "gap {best} > bound {g}");
        }
    }
}
