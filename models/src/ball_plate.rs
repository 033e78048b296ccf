//! The paper's ball-on-plate, eq. (27).

use common::scenario::BallPlateParams;

use crate::{Model, ModelError};

/// The paper's ball-on-plate, eq. (27).
///
/// x = [p1 p2 θ1 θ2 ṗ1 ṗ2 θ̇1 θ̇2], u = [a1 a2], y = [p1 p2]:
/// p̈_i = k (p_i θ̇_i² + p_j θ̇_1 θ̇_2 + g sin θ_i), θ̈_i = a_i, with k = m/(m + I_b/r²).
#[derive(Debug, Clone, Copy)]
pub struct BallPlate {
    /// Parameters.
    pub p: BallPlateParams,
    k: f64,
    dist: [f64; 2],
}

impl BallPlate {
    /// Builds the model from its parameters.
    pub fn new(p: BallPlateParams) -> Self {
        BallPlate {
            p,
            k: p.m / (p.m + p.ib / (p.r * p.r)),
            dist: [0.0; 2],
        }
    }

    /// The gain k = m/(m + I_b/r²).
    pub fn gain(&self) -> f64 {
        self.k
    }
}

impl Model for BallPlate {
    fn nx(&self) -> usize {
        8
    }
    fn nu(&self) -> usize {
        2
    }
    fn ny(&self) -> usize {
        2
    }
    fn f(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        let (p1, p2, t1, t2) = (x[0], x[1], x[2], x[3]);
        let (w1, w2) = (x[6], x[7]);
        dx[0] = x[4];
        dx[1] = x[5];
        dx[2] = w1;
        dx[3] = w2;
        dx[4] = self.k * (p1 * w1 * w1 + p2 * w1 * w2 + self.p.g * t1.sin()) + self.dist[0];
        dx[5] = self.k * (p2 * w2 * w2 + p1 * w1 * w2 + self.p.g * t2.sin()) + self.dist[1];
        dx[6] = u[0];
        dx[7] = u[1];
    }
    fn output(&self, x: &[f64], _u: &[f64], y: &mut [f64]) {
        y[0] = x[0];
        y[1] = x[1];
    }
    fn jacobians(&self, x: &[f64], _u: &[f64], a: &mut [f64], b: &mut [f64]) {
        a.fill(0.0);
        b.fill(0.0);
        let n = 8;
        let (p1, p2, t1, t2) = (x[0], x[1], x[2], x[3]);
        let (w1, w2) = (x[6], x[7]);
        let k = self.k;
        let g = self.p.g;
        a[0 * n + 4] = 1.0;
        a[1 * n + 5] = 1.0;
        a[2 * n + 6] = 1.0;
        a[3 * n + 7] = 1.0;
        // row 4: k (p1 w1² + p2 w1 w2 + g sin t1)
        a[4 * n] = k * w1 * w1;
        a[4 * n + 1] = k * w1 * w2;
        a[4 * n + 2] = k * g * t1.cos();
        a[4 * n + 6] = k * (2.0 * p1 * w1 + p2 * w2);
        a[4 * n + 7] = k * p2 * w1;
        // row 5: k (p2 w2² + p1 w1 w2 + g sin t2)
        a[5 * n] = k * w1 * w2;
        a[5 * n + 1] = k * w2 * w2;
        a[5 * n + 3] = k * g * t2.cos();
        a[5 * n + 6] = k * p1 * w2;
        a[5 * n + 7] = k * (2.0 * p2 * w2 + p1 * w1);
        b[6 * 2] = 1.0;
        b[7 * 2 + 1] = 1.0;
    }
    fn output_jacobians(&self, _x: &[f64], _u: &[f64], c: &mut [f64], d: &mut [f64]) {
        c.fill(0.0);
        d.fill(0.0);
        c[0] = 1.0;
        c[8 + 1] = 1.0;
    }
    fn input_limits(&self) -> (Vec<f64>, Vec<f64>) {
        (vec![-self.p.a_max; 2], vec![self.p.a_max; 2])
    }
    fn equilibrium(&self) -> (Vec<f64>, Vec<f64>) {
        (vec![0.0; 8], vec![0.0; 2])
    }
    fn disturbance_dim(&self) -> usize {
        2
    }
    fn set_disturbance(&mut self, d: &[f64]) -> Result<(), ModelError> {
        match d.len() {
            0 => self.dist = [0.0; 2],
            2 => self.dist = [d[0], d[1]],
            n => {
                return Err(ModelError::Config(format!(
                    "ball-on-plate disturbance needs 2 entries (m/s² on p̈), got {n}"
                )));
            }
        }
        Ok(())
    }
}
