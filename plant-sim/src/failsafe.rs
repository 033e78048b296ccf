//! The plant's own failsafe: what it applies once the controller is presumed gone
//! (`plant.failsafe`, see [`crate::sim::MISSES_BEFORE_SAFE`]).
//!
//! * [`FailsafeLaw::Constant`] holds `plant.safe_input` open-loop (the ball-on-plate
//!   and linear plants; for the quadrotor, hover thrust, which keeps any velocity and
//!   rotation the vehicle had, so it drifts on or tumbles).
//! * [`FailsafeLaw::QuadrotorHold`] is what a flight controller's own failsafe does: a
//!   position hold about the point where the failsafe engaged. A PD law on position
//!   and velocity gives a desired acceleration (bounded: climb/sink rate, tilt), hence
//!   a desired thrust vector; its direction and the yaw at engagement give attitude
//!   targets; a PD law on the Euler angles (computed torque through W(η) and the
//!   inertia) gives the body torques; the mixer turns thrust and torques into rotor
//!   thrusts inside [f_min, f_max], giving up collective thrust before roll/pitch
//!   torque and yaw torque first. It acts on the plant's true state (the vehicle's
//!   own estimator), once per sample, held over the sample like any input.
//!
//! The law is a pure function of (state, engage point); [`QuadrotorHold::input`]
//! never allocates and its output is always finite and inside the limits for a
//! finite state.

use common::scenario::QuadrotorParams;

/// Gains and bounds of the quadrotor hold (natural frequency ω and damping ζ per loop).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoldGains {
    /// Position loop ω, rad/s.
    pub pos_omega: f64,
    /// Position loop ζ.
    pub pos_zeta: f64,
    /// Roll/pitch loop ω, rad/s.
    pub att_omega: f64,
    /// Roll/pitch loop ζ.
    pub att_zeta: f64,
    /// Yaw loop ω, rad/s (the rotor drag couple is weak).
    pub yaw_omega: f64,
    /// Yaw loop ζ.
    pub yaw_zeta: f64,
    /// Largest commanded tilt of the thrust vector, rad.
    pub max_tilt: f64,
    /// Largest commanded upward acceleration, in g.
    pub max_up_g: f64,
    /// Largest commanded downward acceleration, in g (< 1: thrust stays positive).
    pub max_down_g: f64,
}

impl Default for HoldGains {
    fn default() -> Self {
        HoldGains {
            pos_omega: 1.2,
            pos_zeta: 1.0,
            att_omega: 12.0,
            att_zeta: 0.9,
            yaw_omega: 3.0,
            yaw_zeta: 1.0,
            max_tilt: 0.5,
            max_up_g: 0.6,
            max_down_g: 0.5,
        }
    }
}

/// Where the hold engaged: position and yaw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoldPoint {
    /// World position [x y z], m.
    pub position: [f64; 3],
    /// Yaw ψ, rad.
    pub yaw: f64,
}

impl HoldPoint {
    /// The hold point of quadrotor state `x` (its position and yaw).
    pub fn of(x: &[f64]) -> HoldPoint {
        HoldPoint {
            position: [x[0], x[1], x[2]],
            yaw: x[5],
        }
    }
}

/// The quadrotor's stabilising hold (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadrotorHold {
    /// The vehicle's parameters (mass, arm, drag coefficient, inertia, rotor limits).
    pub p: QuadrotorParams,
    /// Gains and bounds.
    pub gains: HoldGains,
}

/// Wraps an angle to (−π, π].
fn wrap(a: f64) -> f64 {
    let r = a.rem_euclid(std::f64::consts::TAU);
    if r > std::f64::consts::PI {
        r - std::f64::consts::TAU
    } else {
        r
    }
}

impl QuadrotorHold {
    /// The hold with the default gains.
    pub fn new(p: QuadrotorParams) -> Self {
        QuadrotorHold {
            p,
            gains: HoldGains::default(),
        }
    }

    /// Rotor thrusts `u` (4) that hold state `x` (12) at `at`.
    pub fn input(&self, x: &[f64], at: &HoldPoint, u: &mut [f64]) {
        let (p, g) = (&self.p, &self.gains);
        // Position loop → desired force F = m (a + g e₃), bounded.
        let kp = g.pos_omega * g.pos_omega;
        let kd = 2.0 * g.pos_zeta * g.pos_omega;
        let mut a = [0.0; 3];
        for i in 0..3 {
            a[i] = -kp * (x[i] - at.position[i]) - kd * x[6 + i];
        }
        a[2] = a[2].clamp(-g.max_down_g * p.g, g.max_up_g * p.g);
        let fz = p.m * (a[2] + p.g);
        let (mut fx, mut fy) = (p.m * a[0], p.m * a[1]);
        let h = fx.hypot(fy);
        let h_max = fz * g.max_tilt.tan();
        if h > h_max {
            fx *= h_max / h;
            fy *= h_max / h;
        }
        // Roll/pitch targets: the force's direction seen from the current heading (ZYX
        // Euler angles: R e₃ rotated by −ψ is [sθ cφ, −sφ, cθ cφ]); the yaw target is
        // the engaged yaw.
        let f_norm = (fx * fx + fy * fy + fz * fz).sqrt();
        let (sy, cy) = x[5].sin_cos();
        let bx = (cy * fx + sy * fy) / f_norm;
        let by = (-sy * fx + cy * fy) / f_norm;
        let bz = fz / f_norm;
        let phi_d = (-by).clamp(-1.0, 1.0).asin();
        let theta_d = bx.atan2(bz);
        // Collective: the force's component along the current body z axis.
        let (sp, cp) = x[3].sin_cos();
        let (st, ct) = x[4].sin_cos();
        let (ss, cs) = x[5].sin_cos();
        let b3 = [cs * st * cp + ss * sp, ss * st * cp - cs * sp, ct * cp];
        let thrust = (fx * b3[0] + fy * b3[1] + fz * b3[2]).max(0.0);
        // Attitude loop on the Euler angles: η̈_d = kp e − kd η̇, α = W η̈_d, τ = I α + ω × I ω.
        let (ka, kda) = (g.att_omega * g.att_omega, 2.0 * g.att_zeta * g.att_omega);
        let (ky, kdy) = (g.yaw_omega * g.yaw_omega, 2.0 * g.yaw_zeta * g.yaw_omega);
        let eta_dd = [
            ka * wrap(phi_d - x[3]) - kda * x[9],
            ka * wrap(theta_d - x[4]) - kda * x[10],
            ky * wrap(at.yaw - x[5]) - kdy * x[11],
        ];
        // W = [[1, 0, −sθ], [0, cφ, sφ cθ], [0, −sφ, cφ cθ]].
        let w = |v: [f64; 3]| {
            [
                v[0] - st * v[2],
                cp * v[1] + sp * ct * v[2],
                -sp * v[1] + cp * ct * v[2],
            ]
        };
        let alpha = w(eta_dd);
        let om = w([x[9], x[10], x[11]]);
        let inertia = [p.ixx, p.iyy, p.izz];
        let io = [inertia[0] * om[0], inertia[1] * om[1], inertia[2] * om[2]];
        let gyro = [
            om[1] * io[2] - om[2] * io[1],
            om[2] * io[0] - om[0] * io[2],
            om[0] * io[1] - om[1] * io[0],
        ];
        let tau = [
            inertia[0] * alpha[0] + gyro[0],
            inertia[1] * alpha[1] + gyro[1],
            inertia[2] * alpha[2] + gyro[2],
        ];
        self.mix(thrust, tau, u);
    }

    /// Rotor thrusts for collective `thrust` and body torques `tau` ("+" layout:
    /// τ = [l(f2−f4), l(f3−f1), k_τ(f1−f2+f3−f4)]), inside [f_min, f_max]. Priorities:
    /// roll/pitch torque, then collective, then yaw: the yaw torque gets only the room
    /// the other two leave, the roll/pitch part is scaled down only if it alone exceeds
    /// the rotor range, and the collective is moved into the range that it leaves.
    fn mix(&self, thrust: f64, tau: [f64; 3], u: &mut [f64]) {
        let p = &self.p;
        let span = p.f_max - p.f_min;
        let rp = [tau[0] / (2.0 * p.l), tau[1] / (2.0 * p.l)];
        let rp_max = rp[0].abs().max(rp[1].abs());
        let c_want = (0.25 * thrust).clamp(p.f_min, p.f_max);
        let yaw_room = ((c_want - p.f_min).min(p.f_max - c_want) - rp_max).max(0.0);
        let y = (tau[2] / (4.0 * p.k_tau)).clamp(-yaw_room, yaw_room);
        // f_i = thrust/4 + d_i.
        let mut d = [y - rp[1], -y + rp[0], y + rp[1], -y - rp[0]];
        let (lo, hi) = d
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                (l.min(*v), h.max(*v))
            });
        if hi - lo > span {
            let s = span / (hi - lo);
            d.iter_mut().for_each(|v| *v *= s);
        }
        let (lo, hi) = d
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                (l.min(*v), h.max(*v))
            });
        let c_lo = p.f_min - lo;
        let c_hi = (p.f_max - hi).max(c_lo);
        let c = (0.25 * thrust).clamp(c_lo, c_hi);
        for (ui, di) in u.iter_mut().zip(d) {
            let v = c + di;
            *ui = if v.is_finite() {
                v.clamp(p.f_min, p.f_max)
            } else {
                p.f_min
            };
        }
    }
}

/// The failsafe a simulator applies (from `plant.failsafe`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum FailsafeLaw {
    /// Hold the safe input.
    #[default]
    Constant,
    /// The quadrotor's stabilising hold.
    QuadrotorHold(QuadrotorHold),
}

#[cfg(test)]
mod tests {
    use super::*;
    use models::{Model, Quadrotor};

    fn rk4(m: &Quadrotor, x: &mut [f64; 12], u: &[f64], h: f64) {
        let f = |x: &[f64; 12]| {
            let mut d = [0.0; 12];
            m.f(x, u, &mut d);
            d
        };
        let add = |a: &[f64; 12], k: &[f64; 12], s: f64| {
            let mut r = *a;
            r.iter_mut().zip(k).for_each(|(r, k)| *r += s * k);
            r
        };
        let k1 = f(x);
        let k2 = f(&add(x, &k1, 0.5 * h));
        let k3 = f(&add(x, &k2, 0.5 * h));
        let k4 = f(&add(x, &k3, h));
        for i in 0..12 {
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
    }

    /// Flies the truth model (centre of mass offset included) under the hold for
    /// `secs` at Ts = 10 ms; returns the final state and the largest excursion from the
    /// engage point, checking every input against the rotor limits.
    fn fly(x0: [f64; 12], secs: f64) -> ([f64; 12], f64) {
        let p = QuadrotorParams::default();
        let hold = QuadrotorHold::new(p);
        let plant = Quadrotor::new(p);
        let at = HoldPoint::of(&x0);
        let mut x = x0;
        let mut u = [0.0; 4];
        let mut excursion: f64 = 0.0;
        for _ in 0..(secs / 0.01).round() as usize {
            hold.input(&x, &at, &mut u);
            for f in u {
                assert!(f.is_finite() && (p.f_min..=p.f_max).contains(&f), "{u:?}");
            }
            for _ in 0..4 {
                rk4(&plant, &mut x, &u, 0.0025);
            }
            let d = (0..3).map(|i| (x[i] - at.position[i]).powi(2)).sum::<f64>();
            excursion = excursion.max(d.sqrt());
        }
        (x, excursion)
    }

    #[test]
    fn hold_brings_a_moving_tilted_spinning_quadrotor_to_rest_near_the_engage_point() {
        // 3.9 m/s, 29° roll, −23° pitch, spinning at 2–3 rad/s about every axis.
        let x0 = [
            1.0, -2.0, 8.0, 0.5, -0.4, 1.0, 3.0, -2.0, 1.5, 3.0, -2.0, 2.0,
        ];
        let (x, excursion) = fly(x0, 8.0);
        let speed = (x[6] * x[6] + x[7] * x[7] + x[8] * x[8]).sqrt();
        let rates = (x[9] * x[9] + x[10] * x[10] + x[11] * x[11]).sqrt();
        assert!(speed < 0.02, "still moving at {speed} m/s: {x:?}");
        assert!(rates < 0.01, "still rotating at {rates} rad/s: {x:?}");
        assert!(x[3].abs() < 0.01 && x[4].abs() < 0.01, "not level: {x:?}");
        assert!(wrap(x[5] - x0[5]).abs() < 0.05, "yaw not held: {x:?}");
        for i in 0..3 {
            assert!(
                (x[i] - x0[i]).abs() < 0.1,
                "not back at the engage point: {x:?}"
            );
        }
        // Braking distance from 3.9 m/s at ≤ tan(0.5 rad)·g plus the settling overshoot.
        assert!(excursion < 4.0, "excursion {excursion} m");
    }

    #[test]
    fn hold_at_rest_is_hover_and_stops_within_seconds() {
        let p = QuadrotorParams::default();
        let hold = QuadrotorHold::new(p);
        let mut u = [0.0; 4];
        let x = [0.0, 0.0, 5.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        hold.input(&x, &HoldPoint::of(&x), &mut u);
        for f in u {
            assert!((f - p.m * p.g / 4.0).abs() < 1e-12, "{u:?}");
        }
        // From 2 m/s sideways and level: at rest (< 5 cm/s) within 4 s.
        let x0 = [0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0];
        let (x, _) = fly(x0, 4.0);
        let speed = (x[6] * x[6] + x[7] * x[7] + x[8] * x[8]).sqrt();
        assert!(speed < 0.05, "{x:?}");
    }

    #[test]
    fn mixer_stays_inside_the_rotor_limits_for_any_demand() {
        let hold = QuadrotorHold::new(QuadrotorParams::default());
        let mut u = [0.0; 4];
        for thrust in [-10.0, 0.0, 22.0, 100.0] {
            for tau in [[0.0, 0.0, 0.0], [50.0, -50.0, 5.0], [-0.1, 0.2, -40.0]] {
                hold.mix(thrust, tau, &mut u);
                assert!(u.iter().all(|f| (0.0..=12.0).contains(f)), "{u:?}");
            }
        }
        // Roll torque alone is realised exactly when it fits.
        hold.mix(22.0, [1.0, 0.0, 0.0], &mut u);
        assert!((0.332 * (u[1] - u[3]) - 1.0).abs() < 1e-12, "{u:?}");
        assert!((u.iter().sum::<f64>() - 22.0).abs() < 1e-12);
    }
}
