//! Offset-free tracking: a steady-state Kalman filter on the prediction model
//! augmented with a constant disturbance d (`[controller.estimator] kind = "kalman"`):
//!
//! ```text
//! z = [δx; d],  z⁺ = [A B_d; 0 I] z + [B; 0] δu + w,   x_m − x_eq = [I C_d] z + v
//! ```
//!
//! Each step predicts ẑ⁻ from the last estimate and the input last applied, then
//! corrects it with the measured state: ẑ = ẑ⁻ + L (x_m − x_eq − [I C_d] ẑ⁻), with L from
//! the filter DARE ([`design::FilterDesign`]). The first measurement after a (re)start
//! initialises x̂ = x_m − C_d·0, d̂ = 0. Per step: dense products of the fixed sizes,
//! no allocation.

pub mod design;

pub use design::FilterDesign;

/// The filter's run-time state.
#[derive(Debug, Clone)]
pub struct Estimator {
    nx: usize,
    nu: usize,
    nd: usize,
    /// Row-major copies of the matrices the step uses.
    a: Vec<f64>,
    b: Vec<f64>,
    bd: Vec<f64>,
    cd: Vec<f64>,
    gain: Vec<f64>,
    x_eq: Vec<f64>,
    u_eq: Vec<f64>,
    /// ẑ = [δx̂; d̂] and the prior ẑ⁻.
    z: Vec<f64>,
    zp: Vec<f64>,
    innov: Vec<f64>,
    /// δu of the input applied after the last estimate.
    du: Vec<f64>,
    started: bool,
    /// [x̂ (absolute); d̂], for the records.
    out: Vec<f64>,
}

fn row_major(m: &nalgebra::DMatrix<f64>) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

impl Estimator {
    /// The filter of `f` about the linearisation point (x_eq, u_eq) of `d`.
    pub fn new(f: &FilterDesign, d: &crate::design::Design) -> Estimator {
        let (nx, nu, nd) = (d.nx, d.nu, f.nd);
        Estimator {
            nx,
            nu,
            nd,
            a: row_major(&d.a),
            b: row_major(&d.b),
            bd: row_major(&f.bd),
            cd: row_major(&f.cd),
            gain: row_major(&f.gain),
            x_eq: d.x_eq.as_slice().to_vec(),
            u_eq: d.u_eq.as_slice().to_vec(),
            z: vec![0.0; nx + nd],
            zp: vec![0.0; nx + nd],
            innov: vec![0.0; nx],
            du: vec![0.0; nu],
            started: false,
            out: vec![0.0; nx + nd],
        }
    }

    /// Number of disturbance channels.
    pub fn nd(&self) -> usize {
        self.nd
    }

    /// Forgets the estimate: the next measurement starts the filter afresh.
    pub fn reset(&mut self) {
        self.started = false;
        self.z.fill(0.0);
        self.du.fill(0.0);
    }

    /// Records the input applied (absolute) until the next measurement.
    pub fn set_input(&mut self, u: &[f64]) {
        if u.len() == self.nu && u.iter().all(|v| v.is_finite()) {
            for i in 0..self.nu {
                self.du[i] = u[i] - self.u_eq[i];
            }
        }
    }

    /// One filter step with the measured state `x` (absolute, nx, finite).
    pub fn update(&mut self, x: &[f64]) {
        let (nx, nd) = (self.nx, self.nd);
        if x.len() != nx || !x.iter().all(|v| v.is_finite()) {
            return;
        }
        if !self.started {
            for i in 0..nx {
                self.z[i] = x[i] - self.x_eq[i];
            }
            self.z[nx..].fill(0.0);
            self.started = true;
        } else {
            // prior
            let (zx, zd) = self.z.split_at(nx);
            for i in 0..nx {
                let mut s = 0.0;
                for (a, v) in self.a[i * nx..(i + 1) * nx].iter().zip(zx) {
                    s += a * v;
                }
                for (b, v) in self.b[i * self.nu..(i + 1) * self.nu].iter().zip(&self.du) {
                    s += b * v;
                }
                for (b, v) in self.bd[i * nd..(i + 1) * nd].iter().zip(zd) {
                    s += b * v;
                }
                self.zp[i] = s;
            }
            self.zp[nx..].copy_from_slice(zd);
            // innovation and correction
            for i in 0..nx {
                let mut s = x[i] - self.x_eq[i] - self.zp[i];
                for (c, v) in self.cd[i * nd..(i + 1) * nd].iter().zip(&self.zp[nx..]) {
                    s -= c * v;
                }
                self.innov[i] = s;
            }
            for i in 0..nx + nd {
                let mut s = self.zp[i];
                for (l, e) in self.gain[i * nx..(i + 1) * nx].iter().zip(&self.innov) {
                    s += l * e;
                }
                self.z[i] = s;
            }
        }
        for i in 0..nx {
            self.out[i] = self.x_eq[i] + self.z[i];
        }
        self.out[nx..].copy_from_slice(&self.z[nx..]);
    }

    /// Whether an estimate exists (a measurement was taken since the last reset).
    pub fn started(&self) -> bool {
        self.started
    }

    /// The estimated state x̂ (absolute, nx).
    pub fn x_hat(&self) -> &[f64] {
        &self.out[..self.nx]
    }

    /// The estimated disturbance d̂ (n_d).
    pub fn d_hat(&self) -> &[f64] {
        &self.out[self.nx..]
    }

    /// [x̂; d̂], the columns of the records.
    pub fn record(&self) -> &[f64] {
        &self.out
    }
}
