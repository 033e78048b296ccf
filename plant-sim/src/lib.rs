//! # plant-sim — nonlinear plant simulators
//!
//! * [`model`] — the plant models (shared with the controller for linearisation);
//! * [`quadrotor`] — the quadrotor rigid body (Newton–Euler about the geometric centre);
//! * [`sim`] — the pure simulation core (RK4 substeps, ZOH, saturation, rejection, noise);
//! * [`record`] — `trajectory.csv` rows and `plant_summary.json`;
//! * [`run`] — the lockstep loop over an abstract [`run::Link`];
//! * [`ipc`] — the iceoryx2 wiring, the realtime loop and [`ipc::run`], the whole process.

pub mod ipc;
pub mod model;
pub mod quadrotor;
pub mod record;
pub mod run;
pub mod sim;
