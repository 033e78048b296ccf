//! Offset-free tracking in the step: the filter's estimate replaces the measured
//! state, and d̂ moves the problem to the disturbed equilibrium
//! ([`Problem::set_disturbance`](crate::problem::Problem::set_disturbance)) before the
//! usual step runs on x̂. The warm start is carried over into the new coordinates, so
//! the Lemma-3 candidate keeps its absolute inputs; the fallbacks then act about the
//! disturbed steady states.

use std::time::Duration;

use common::msg::Obstacle;

use super::{Controller, StepOutcome};
use crate::design::Design;
use crate::estimator::{Estimator, FilterDesign};

/// The filter and the scratch of the shift.
pub(super) struct Offset {
    est: Estimator,
    /// S ((nx + nu) × n_d, row-major): [x_s; u_s] = S d̂.
    shift: Vec<f64>,
    /// [x_s; u_s] of the current and of the previous step, y_s = C x_s + D u_s.
    zs: Vec<f64>,
    zs_old: Vec<f64>,
    ys: Vec<f64>,
}

impl Offset {
    pub(super) fn new(f: &FilterDesign, d: &Design) -> Offset {
        Offset {
            est: Estimator::new(f, d),
            shift: f.shift.transpose().as_slice().to_vec(),
            zs: vec![0.0; d.nx + d.nu],
            zs_old: vec![0.0; d.nx + d.nu],
            ys: vec![0.0; d.ny],
        }
    }
}

impl Controller {
    /// The step with the estimator on (see the module docs).
    pub(super) fn step_estimated(
        &mut self,
        x: &[f64],
        sensed: &[Obstacle],
        target: &[f64],
        budget: Duration,
    ) -> &StepOutcome {
        let Some(mut off) = self.offset.take() else {
            return self.step_measured(x, sensed, target, budget);
        };
        off.est.update(x);
        // A state the filter cannot take goes to the measured-state step as is (which
        // stops safely on it) rather than leaving the last estimate in charge.
        let usable = x.len() == self.nx() && x.iter().all(|v| v.is_finite());
        if off.est.started() && usable {
            self.apply_shift(&mut off);
            if target.len() == self.ny() && target.iter().all(|v| v.is_finite()) {
                self.pb.set_target(target);
            }
            self.step_measured(off.est.x_hat(), sensed, target, budget);
        } else {
            self.step_measured(x, sensed, target, budget);
        }
        off.est.set_input(&self.out.u);
        self.offset = Some(off);
        &self.out
    }

    /// [x_s; u_s] = S d̂ into the problem; the warm start moved along.
    fn apply_shift(&mut self, off: &mut Offset) {
        let d = &self.pb.design;
        let (nx, nu, nd) = (d.nx, d.nu, off.est.nd());
        let dh = off.est.d_hat();
        off.zs_old.copy_from_slice(&off.zs);
        for (i, z) in off.zs.iter_mut().enumerate() {
            *z = off.shift[i * nd..(i + 1) * nd]
                .iter()
                .zip(dh)
                .map(|(s, v)| s * v)
                .sum();
        }
        for (o, y) in off.ys.iter_mut().enumerate() {
            let mut s = 0.0;
            for j in 0..nx {
                s += d.c[(o, j)] * off.zs[j];
            }
            for j in 0..nu {
                s += d.d[(o, j)] * off.zs[nx + j];
            }
            *y = s;
        }
        self.pb.set_disturbance(&off.zs, &off.ys);
        if self.has_prev {
            let n = self.pb.design.horizon;
            for k in 0..=n {
                for i in 0..nx {
                    self.prev.x[k * nx + i] += off.zs_old[i] - off.zs[i];
                }
                if k < n {
                    for i in 0..nu {
                        self.prev.u[k * nu + i] += off.zs_old[nx + i] - off.zs[nx + i];
                    }
                }
            }
        }
    }

    /// Forgets the disturbance estimate (a plant restart): the next measurement
    /// starts the filter afresh and the problem returns to the undisturbed equilibrium.
    pub fn reset_estimate(&mut self) {
        if let Some(off) = self.offset.as_mut() {
            off.est.reset();
            off.zs.fill(0.0);
            off.zs_old.fill(0.0);
            off.ys.fill(0.0);
            self.pb.set_disturbance(&off.zs, &off.ys);
        }
    }

    /// Tells the filter the input applied when no step ran (a safe stop of the service).
    pub fn note_input(&mut self, u: &[f64]) {
        if let Some(off) = self.offset.as_mut() {
            off.est.set_input(u);
        }
    }

    /// [x̂ (absolute); d̂] of the last step, when the estimator is on and started.
    pub fn estimate(&self) -> Option<&[f64]> {
        self.offset
            .as_ref()
            .filter(|o| o.est.started())
            .map(|o| o.est.record())
    }

    /// (nx, n_d) of the estimate, when the estimator is on.
    pub fn estimate_dims(&self) -> Option<(usize, usize)> {
        self.offset.as_ref().map(|o| (self.nx(), o.est.nd()))
    }
}
