//! # plant-sim — nonlinear plant simulators
//!
//! * [`model`] — the plant models (shared with the controller for linearisation);
//! * [`quadrotor`] — the quadrotor rigid body (Newton–Euler about the geometric centre).

pub mod model;
pub mod quadrotor;
