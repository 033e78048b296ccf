//! # plant-sim — nonlinear plant simulators
//!
//! * [`model`] — the plant models (shared with the controller for linearisation).

pub mod model;
