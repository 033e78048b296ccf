//! A primal–dual point (z, y, λ, s) and the step along a direction.

/// A primal–dual point: the variables z, the equality multipliers y, the
/// inequality multipliers λ and slacks s.
#[derive(Debug, Clone)]
pub(super) struct Point {
    pub(super) z: Vec<f64>,
    pub(super) y: Vec<f64>,
    pub(super) lam: Vec<f64>,
    pub(super) s: Vec<f64>,
}

impl Point {
    /// The zero point for n variables, `me` equality and `mi` inequality rows.
    pub(super) fn zeros(n: usize, me: usize, mi: usize) -> Point {
        Point {
            z: vec![0.0; n],
            y: vec![0.0; me],
            lam: vec![0.0; mi],
            s: vec![0.0; mi],
        }
    }

    /// Copies every part of `other`.
    pub(super) fn copy_from(&mut self, other: &Point) {
        self.z.copy_from_slice(&other.z);
        self.y.copy_from_slice(&other.y);
        self.lam.copy_from_slice(&other.lam);
        self.s.copy_from_slice(&other.s);
    }

    /// Mean of s∘λ (0 without inequality rows).
    pub(super) fn mean_complementarity(&self) -> f64 {
        let mi = self.s.len();
        if mi == 0 {
            return 0.0;
        }
        self.s
            .iter()
            .zip(&self.lam)
            .map(|(a, b)| a * b)
            .sum::<f64>()
            / mi as f64
    }
}

/// Largest step in (0, 1] keeping s + α ds ≥ 0 and λ + α dλ ≥ 0.
pub(super) fn max_step(s: &[f64], ds: &[f64], l: &[f64], dl: &[f64]) -> f64 {
    step_to_boundary(s, ds).min(step_to_boundary(l, dl))
}

/// The largest a ≤ 1 with x + a·d ≥ 0 (x > 0).
pub(super) fn step_to_boundary(x: &[f64], d: &[f64]) -> f64 {
    // −x/d < a ⇔ x < a·(−d) for d < 0: divide only when the bound tightens.
    // With x > 0 (s and λ stay positive) and a > 0, x < −a·d already implies
    // d < 0: one test per entry, almost always false, so a branch the CPU
    // predicts.
    let mut a: f64 = 1.0;
    for (x, d) in x.iter().zip(d) {
        if *x < -a * *d {
            a = a.min(-x / d);
        }
    }
    a
}

/// One iterate update x ← (x or `from`) + α d, floored at 1e-300 when
/// `positive` (s and λ).
pub(super) fn advance(x: &mut [f64], from: Option<&[f64]>, d: &[f64], alpha: f64, positive: bool) {
    match from {
        Some(b) => {
            for ((x, b), d) in x.iter_mut().zip(b).zip(d) {
                let v = b + alpha * d;
                *x = if positive { v.max(1e-300) } else { v };
            }
        }
        None => {
            for (x, d) in x.iter_mut().zip(d) {
                let v = *x + alpha * d;
                *x = if positive { v.max(1e-300) } else { v };
            }
        }
    }
}
