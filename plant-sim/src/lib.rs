//! # plant-sim — nonlinear plant simulators
//!
//! The plant models themselves live in the `models` crate (shared with the controller
//! and the run report); this crate simulates them and serves them over iceoryx2.
//!
//! * [`failsafe`] — the plant's own failsafe law once the controller is gone;
//! * [`gate`] — which received inputs the plant obeys (run token, seq, checks);
//! * [`sim`] — the pure simulation core (RK4 substeps, ZOH, saturation, rejection, noise);
//! * [`record`] — `trajectory.csv` rows and `plant_summary.json`;
//! * [`run`] — the lockstep loop over an abstract [`run::Link`];
//! * [`node`] — the iceoryx2 wiring, the realtime loop and [`node::run`], the whole process.

pub mod failsafe;
pub mod gate;
pub mod node;
pub mod record;
pub mod run;
pub mod sim;
