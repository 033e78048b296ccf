//! A user's linear plant, continuous (ẋ = A x + B u) or discrete (x⁺ = A x + B u).

use common::scenario::{LinearParams, TimeDomain};

use crate::{Model, ModelError};

/// A user's linear plant from `[plant.linear]`.
#[derive(Debug, Clone)]
pub struct Linear {
    nx: usize,
    nu: usize,
    ny: usize,
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    d: Vec<f64>,
    time: TimeDomain,
    u_min: Vec<f64>,
    u_max: Vec<f64>,
    dist: Vec<f64>,
}

impl Linear {
    /// Builds the model from validated scenario matrices.
    pub fn from_config(l: &LinearParams) -> Self {
        let nx = l.a.len();
        let nu = l.b.first().map_or(0, |r| r.len());
        let ny = l.c.len();
        let flat = |m: &[Vec<f64>]| m.iter().flatten().copied().collect::<Vec<f64>>();
        Linear {
            nx,
            nu,
            ny,
            a: flat(&l.a),
            b: flat(&l.b),
            c: flat(&l.c),
            d: l.d.as_ref().map_or_else(|| vec![0.0; ny * nu], |d| flat(d)),
            time: l.time,
            u_min: l
                .u_min
                .clone()
                .unwrap_or_else(|| vec![f64::NEG_INFINITY; nu]),
            u_max: l.u_max.clone().unwrap_or_else(|| vec![f64::INFINITY; nu]),
            dist: vec![0.0; nx],
        }
    }
}

impl Model for Linear {
    fn nx(&self) -> usize {
        self.nx
    }
    fn nu(&self) -> usize {
        self.nu
    }
    fn ny(&self) -> usize {
        self.ny
    }
    fn time_domain(&self) -> TimeDomain {
        self.time
    }
    fn f(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        for i in 0..self.nx {
            let mut s = 0.0;
            for j in 0..self.nx {
                s += self.a[i * self.nx + j] * x[j];
            }
            for j in 0..self.nu {
                s += self.b[i * self.nu + j] * u[j];
            }
            dx[i] = s + self.dist[i];
        }
    }
    fn output(&self, x: &[f64], u: &[f64], y: &mut [f64]) {
        for i in 0..self.ny {
            let mut s = 0.0;
            for j in 0..self.nx {
                s += self.c[i * self.nx + j] * x[j];
            }
            for j in 0..self.nu {
                s += self.d[i * self.nu + j] * u[j];
            }
            y[i] = s;
        }
    }
    fn jacobians(&self, _x: &[f64], _u: &[f64], a: &mut [f64], b: &mut [f64]) {
        a.copy_from_slice(&self.a);
        b.copy_from_slice(&self.b);
    }
    fn output_jacobians(&self, _x: &[f64], _u: &[f64], c: &mut [f64], d: &mut [f64]) {
        c.copy_from_slice(&self.c);
        d.copy_from_slice(&self.d);
    }
    fn input_limits(&self) -> (Vec<f64>, Vec<f64>) {
        (self.u_min.clone(), self.u_max.clone())
    }
    fn equilibrium(&self) -> (Vec<f64>, Vec<f64>) {
        (vec![0.0; self.nx], vec![0.0; self.nu])
    }
    fn disturbance_dim(&self) -> usize {
        self.nx
    }
    fn set_disturbance(&mut self, d: &[f64]) -> Result<(), ModelError> {
        if d.is_empty() {
            self.dist.fill(0.0);
        } else if d.len() == self.nx {
            self.dist.copy_from_slice(d);
        } else {
            return Err(ModelError::Config(format!(
                "linear-plant disturbance needs nx = {} entries, got {}",
                self.nx,
                d.len()
            )));
        }
        Ok(())
    }
}
