//! Quadrotor rigid body, Newton–Euler about the geometric centre.
//!
//! # State, input, output
//! x = [ξ η ξ̇ η̇] (12): ξ = [x y z] is the position of the **geometric centre** O
//! (the body-frame origin, where the rotor plane lies) in the world frame (z up,
//! gravity −g e₃), η = [φ θ ψ] are ZYX Euler angles, so the body → world rotation
//! is R = R_z(ψ) R_y(θ) R_x(φ); ξ̇ is the world-frame velocity of O and η̇ the
//! Euler-angle rates. u = [f1 f2 f3 f4] are rotor thrusts along body z, y = [x y z ψ].
//!
//! # Forces and torques ("+" layout)
//! Rotor i sits in the body plane z = 0 at 1: (+l,0,0), 2: (0,+l,0), 3: (−l,0,0),
//! 4: (0,−l,0). The thrust T = Σf_i and the rotor torque about O (body frame) are
//! τ_r = [l(f2−f4), l(f3−f1), k_τ(f1−f2+f3−f4)] (the z part is the rotor drag couple).
//! Gravity m g and the optional constant wind force F_w (world frame) act at the
//! centre of mass G = O + R r_G.
//!
//! # Equations (about O, body angular velocity ω = W(η) η̇, α = ω̇)
//! * Linear momentum of G: m (ξ̈ + R(α × r_G + ω × (ω × r_G))) = R e₃ T − m g e₃ + F_w.
//! * Angular momentum about the body-fixed point O:
//!   I_O α + ω × I_O ω + m r_G × (Rᵀ ξ̈) = τ_r + r_G × Rᵀ(−m g e₃ + F_w),
//!   with the parallel-axis inertia I_O = I_G + m(|r_G|² I − r_G r_Gᵀ).
//!
//! Writing h₁ = R e₃ T − m g e₃ + F_w − m R(ω × (ω × r_G)) and
//! h₂ = τ_O − ω × I_O ω, the first equation gives ξ̈ = h₁/m + R(r_G × α); substituting
//! into the second, (I_O + m S(r_G)²) α = h₂ − r_G × Rᵀh₁ (S(r) the cross-product
//! matrix, S(r) v = r × v), and since S(r)² = r rᵀ − |r|² I the bracket is exactly I_G, so
//! α = I_G⁻¹ (h₂ − r_G × Rᵀ h₁) — no 6×6 solve is needed.
//! Finally η̈ = W⁻¹(α − Ẇ η̇) with
//! W = [[1, 0, −sθ], [0, cφ, sφcθ], [0, −sφ, cφcθ]] (singular at θ = ±π/2).
//!
//! With r_G = 0 (the prediction model) this is the textbook m ξ̈ = R e₃ T − m g e₃,
//! I α + ω × I ω = τ_r.
//!
//! # Jacobians
//! [`Model::jacobians`] is hand-written forward-mode (tangent-linear) code of the
//! same computation: every primal line has its exact derivative, so the Jacobians
//! are analytic (no finite differences). ξ and ξ̇ do not enter the accelerations.

use common::scenario::QuadrotorParams;
use nalgebra::{Matrix3, Vector3};

use crate::{Model, ModelError};

/// The quadrotor model (see the module docs for the equations).
#[derive(Debug, Clone, Copy)]
pub struct Quadrotor {
    /// Parameters (with `r_g` as used by this instance).
    pub p: QuadrotorParams,
    r: Vector3<f64>,
    i_g: Matrix3<f64>,
    i_g_inv: Matrix3<f64>,
    i_o: Matrix3<f64>,
    wind: Vector3<f64>,
}

/// Primal intermediates at one (x, u), reused by every tangent direction.
struct Primal {
    eta: [f64; 3],
    eta_dot: Vector3<f64>,
    thrust: f64,
    rot: Matrix3<f64>,
    /// ∂R/∂φ, ∂R/∂θ, ∂R/∂ψ.
    d_rot: [Matrix3<f64>; 3],
    w: Matrix3<f64>,
    w_inv: Matrix3<f64>,
    w_dot: Matrix3<f64>,
    omega: Vector3<f64>,
    h1: Vector3<f64>,
    /// −m g e₃ + F_w (world): the forces acting at G other than thrust.
    f_ext: Vector3<f64>,
    alpha: Vector3<f64>,
    xi_dd: Vector3<f64>,
    eta_dd: Vector3<f64>,
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// W(η) mapping Euler rates to body angular velocity, and ∂W/∂φ, ∂W/∂θ.
fn w_and_partials(phi: f64, theta: f64) -> [Matrix3<f64>; 3] {
    let (sp, cp) = phi.sin_cos();
    let (st, ct) = theta.sin_cos();
    let w = Matrix3::new(1.0, 0.0, -st, 0.0, cp, sp * ct, 0.0, -sp, cp * ct);
    let w_phi = Matrix3::new(0.0, 0.0, 0.0, 0.0, -sp, cp * ct, 0.0, -cp, -sp * ct);
    let w_theta = Matrix3::new(0.0, 0.0, -ct, 0.0, 0.0, -sp * st, 0.0, 0.0, -cp * st);
    [w, w_phi, w_theta]
}

/// Second partials of W: ∂²W/∂φ², ∂²W/∂φ∂θ, ∂²W/∂θ².
fn w_second_partials(phi: f64, theta: f64) -> [Matrix3<f64>; 3] {
    let (sp, cp) = phi.sin_cos();
    let (st, ct) = theta.sin_cos();
    let pp = Matrix3::new(0.0, 0.0, 0.0, 0.0, -cp, -sp * ct, 0.0, sp, -cp * ct);
    let pt = Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, -cp * st, 0.0, 0.0, sp * st);
    let tt = Matrix3::new(0.0, 0.0, st, 0.0, 0.0, -sp * ct, 0.0, 0.0, -cp * ct);
    [pp, pt, tt]
}

/// W⁻¹ in closed form: [[1, sφ tθ, cφ tθ], [0, cφ, −sφ], [0, sφ/cθ, cφ/cθ]].
fn w_inv(phi: f64, theta: f64) -> Matrix3<f64> {
    let (sp, cp) = phi.sin_cos();
    let (st, ct) = theta.sin_cos();
    let tt = st / ct;
    Matrix3::new(1.0, sp * tt, cp * tt, 0.0, cp, -sp, 0.0, sp / ct, cp / ct)
}

/// R = R_z(ψ) R_y(θ) R_x(φ) and its three partials.
fn rotation_and_partials(phi: f64, theta: f64, psi: f64) -> (Matrix3<f64>, [Matrix3<f64>; 3]) {
    let (sp, cp) = phi.sin_cos();
    let (st, ct) = theta.sin_cos();
    let (ss, cs) = psi.sin_cos();
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cp, -sp, 0.0, sp, cp);
    let ry = Matrix3::new(ct, 0.0, st, 0.0, 1.0, 0.0, -st, 0.0, ct);
    let rz = Matrix3::new(cs, -ss, 0.0, ss, cs, 0.0, 0.0, 0.0, 1.0);
    let rot = rz * ry * rx;
    // A single-axis rotation satisfies R_a' = R_a [e_a]× = [e_a]× R_a.
    let d_phi = rot * skew(&Vector3::x());
    let d_theta = rz * ry * skew(&Vector3::y()) * rx;
    let d_psi = skew(&Vector3::z()) * rot;
    (rot, [d_phi, d_theta, d_psi])
}

impl Quadrotor {
    /// Builds the model; `r_g` is taken from `p` (pass `r_g = [0; 3]` for the prediction model).
    pub fn new(p: QuadrotorParams) -> Self {
        let r = Vector3::from(p.r_g);
        let i_g = Matrix3::from_diagonal(&Vector3::new(p.ixx, p.iyy, p.izz));
        let i_o = i_g + p.m * (r.norm_squared() * Matrix3::identity() - r * r.transpose());
        Quadrotor {
            p,
            r,
            i_g,
            i_g_inv: Matrix3::from_diagonal(&Vector3::new(1.0 / p.ixx, 1.0 / p.iyy, 1.0 / p.izz)),
            i_o,
            wind: Vector3::zeros(),
        }
    }

    /// The prediction model: the same body with r_G = 0 (centre of mass at the geometric centre).
    pub fn prediction(mut p: QuadrotorParams) -> Self {
        p.r_g = [0.0; 3];
        Self::new(p)
    }

    /// Inertia about the centre of mass, body frame.
    pub fn inertia_cm(&self) -> Matrix3<f64> {
        self.i_g
    }

    /// Inertia about the geometric centre (parallel-axis theorem), body frame.
    pub fn inertia_origin(&self) -> Matrix3<f64> {
        self.i_o
    }

    /// The constant wind force (world frame, N) acting at the centre of mass.
    pub fn wind(&self) -> [f64; 3] {
        self.wind.into()
    }

    /// Body → world rotation R = R_z(ψ) R_y(θ) R_x(φ).
    pub fn rotation(eta: &[f64]) -> Matrix3<f64> {
        rotation_and_partials(eta[0], eta[1], eta[2]).0
    }

    /// Body angular velocity ω = W(η) η̇.
    pub fn body_rate(eta: &[f64], eta_dot: &[f64]) -> Vector3<f64> {
        w_and_partials(eta[0], eta[1])[0] * Vector3::new(eta_dot[0], eta_dot[1], eta_dot[2])
    }

    /// Rotor torque about the geometric centre, body frame: [l(f2−f4), l(f3−f1), k_τ(f1−f2+f3−f4)].
    pub fn rotor_torque(&self, u: &[f64]) -> Vector3<f64> {
        let l = self.p.l;
        Vector3::new(
            l * (u[1] - u[3]),
            l * (u[2] - u[0]),
            self.p.k_tau * (u[0] - u[1] + u[2] - u[3]),
        )
    }

    fn primal(&self, x: &[f64], u: &[f64]) -> Primal {
        let (phi, theta, psi) = (x[3], x[4], x[5]);
        let eta_dot = Vector3::new(x[9], x[10], x[11]);
        let (rot, d_rot) = rotation_and_partials(phi, theta, psi);
        let [w, w_phi, w_theta] = w_and_partials(phi, theta);
        let w_dot = w_phi * eta_dot.x + w_theta * eta_dot.y;
        let omega = w * eta_dot;
        let m = self.p.m;
        let thrust = u[0] + u[1] + u[2] + u[3];
        let f_ext = Vector3::new(0.0, 0.0, -m * self.p.g) + self.wind;
        let r = &self.r;
        let h1 =
            rot * Vector3::new(0.0, 0.0, thrust) + f_ext - m * rot * omega.cross(&omega.cross(r));
        let tau_o = self.rotor_torque(u) + r.cross(&(rot.transpose() * f_ext));
        let h2 = tau_o - omega.cross(&(self.i_o * omega));
        let alpha = self.i_g_inv * (h2 - r.cross(&(rot.transpose() * h1)));
        let xi_dd = h1 / m + rot * r.cross(&alpha);
        let w_inv = w_inv(phi, theta);
        let eta_dd = w_inv * (alpha - w_dot * eta_dot);
        Primal {
            eta: [phi, theta, psi],
            eta_dot,
            thrust,
            rot,
            d_rot,
            w,
            w_inv,
            w_dot,
            omega,
            h1,
            f_ext,
            alpha,
            xi_dd,
            eta_dd,
        }
    }

    /// Tangent of (ξ̈, η̈) along (dη, dη̇, du).
    fn tangent(
        &self,
        pr: &Primal,
        d_eta: &[f64; 3],
        d_eta_dot: &Vector3<f64>,
        du: &[f64; 4],
    ) -> (Vector3<f64>, Vector3<f64>) {
        let m = self.p.m;
        let r = &self.r;
        let [phi, theta, _] = pr.eta;
        let d_r = pr.d_rot[0] * d_eta[0] + pr.d_rot[1] * d_eta[1] + pr.d_rot[2] * d_eta[2];
        let [_, w_phi, w_theta] = w_and_partials(phi, theta);
        let [w_pp, w_pt, w_tt] = w_second_partials(phi, theta);
        let d_w = w_phi * d_eta[0] + w_theta * d_eta[1];
        let ed = &pr.eta_dot;
        let d_w_dot = w_phi * d_eta_dot.x
            + w_theta * d_eta_dot.y
            + (w_pp * ed.x + w_pt * ed.y) * d_eta[0]
            + (w_pt * ed.x + w_tt * ed.y) * d_eta[1];
        let d_omega = d_w * ed + pr.w * d_eta_dot;
        let d_thrust = du[0] + du[1] + du[2] + du[3];
        let om = &pr.omega;
        let oor = om.cross(&om.cross(r));
        let d_oor = d_omega.cross(&om.cross(r)) + om.cross(&d_omega.cross(r));
        let d_h1 = d_r * Vector3::new(0.0, 0.0, pr.thrust)
            + pr.rot * Vector3::new(0.0, 0.0, d_thrust)
            - m * (d_r * oor + pr.rot * d_oor);
        let d_tau_o = self.rotor_torque(du) + r.cross(&(d_r.transpose() * pr.f_ext));
        let d_h2 = d_tau_o - d_omega.cross(&(self.i_o * om)) - om.cross(&(self.i_o * d_omega));
        let d_alpha =
            self.i_g_inv * (d_h2 - r.cross(&(d_r.transpose() * pr.h1 + pr.rot.transpose() * d_h1)));
        let d_xi_dd = d_h1 / m + d_r * r.cross(&pr.alpha) + pr.rot * r.cross(&d_alpha);
        let d_eta_dd = pr.w_inv * (d_alpha - d_w_dot * ed - pr.w_dot * d_eta_dot - d_w * pr.eta_dd);
        (d_xi_dd, d_eta_dd)
    }
}

impl Model for Quadrotor {
    fn nx(&self) -> usize {
        12
    }
    fn nu(&self) -> usize {
        4
    }
    fn ny(&self) -> usize {
        4
    }
    fn f(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        let pr = self.primal(x, u);
        dx[..3].copy_from_slice(&x[6..9]);
        dx[3..6].copy_from_slice(&x[9..12]);
        dx[6..9].copy_from_slice(pr.xi_dd.as_slice());
        dx[9..12].copy_from_slice(pr.eta_dd.as_slice());
    }
    fn output(&self, x: &[f64], _u: &[f64], y: &mut [f64]) {
        y[..3].copy_from_slice(&x[..3]);
        y[3] = x[5];
    }
    fn jacobians(&self, x: &[f64], u: &[f64], a: &mut [f64], b: &mut [f64]) {
        const N: usize = 12;
        a.fill(0.0);
        b.fill(0.0);
        for i in 0..6 {
            a[i * N + i + 6] = 1.0;
        }
        let pr = self.primal(x, u);
        let put_col = |dst: &mut [f64],
                       ncols: usize,
                       col: usize,
                       (dxi, deta): (Vector3<f64>, Vector3<f64>)| {
            for i in 0..3 {
                dst[(6 + i) * ncols + col] = dxi[i];
                dst[(9 + i) * ncols + col] = deta[i];
            }
        };
        for j in 0..3 {
            let mut de = [0.0; 3];
            de[j] = 1.0;
            put_col(
                a,
                N,
                3 + j,
                self.tangent(&pr, &de, &Vector3::zeros(), &[0.0; 4]),
            );
            let mut ded = Vector3::zeros();
            ded[j] = 1.0;
            put_col(a, N, 9 + j, self.tangent(&pr, &[0.0; 3], &ded, &[0.0; 4]));
        }
        for j in 0..4 {
            let mut du = [0.0; 4];
            du[j] = 1.0;
            put_col(
                b,
                4,
                j,
                self.tangent(&pr, &[0.0; 3], &Vector3::zeros(), &du),
            );
        }
    }
    fn output_jacobians(&self, _x: &[f64], _u: &[f64], c: &mut [f64], d: &mut [f64]) {
        c.fill(0.0);
        d.fill(0.0);
        c[0] = 1.0;
        c[12 + 1] = 1.0;
        c[2 * 12 + 2] = 1.0;
        c[3 * 12 + 5] = 1.0;
    }
    fn input_limits(&self) -> (Vec<f64>, Vec<f64>) {
        (vec![self.p.f_min; 4], vec![self.p.f_max; 4])
    }
    /// Level hover at the origin. With r_G = 0 every rotor carries m g/4; a lateral
    /// r_G is balanced by the thrust split f1,3 = mg/4 ± mg r_x/(2l), f2,4 = mg/4 ± mg r_y/(2l),
    /// which cancels the gravity torque r_G × (−m g e₃) about O.
    fn equilibrium(&self) -> (Vec<f64>, Vec<f64>) {
        let w = self.p.m * self.p.g;
        let (rx, ry) = (self.r.x, self.r.y);
        let l = self.p.l;
        let u = vec![
            w / 4.0 + w * rx / (2.0 * l),
            w / 4.0 + w * ry / (2.0 * l),
            w / 4.0 - w * rx / (2.0 * l),
            w / 4.0 - w * ry / (2.0 * l),
        ];
        (vec![0.0; 12], u)
    }
    fn disturbance_dim(&self) -> usize {
        3
    }
    fn set_disturbance(&mut self, d: &[f64]) -> Result<(), ModelError> {
        match d.len() {
            0 => self.wind = Vector3::zeros(),
            3 => self.wind = Vector3::new(d[0], d[1], d[2]),
            n => {
                return Err(ModelError::Config(format!(
                    "quadrotor wind needs 3 entries (world-frame force, N), got {n}"
                )));
            }
        }
        Ok(())
    }
}
