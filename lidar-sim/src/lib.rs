//! # lidar-sim — lidar-like obstacle sensing on a map
//!
//! The obstacle sensor of the paper's UAV example (Santos, Ferramosca & Raffo 2023, §5.2): the
//! controller does not know the map; it only sees what this crate reports — the obstacles within
//! a spherical range, each as a sphere of fixed radius centred at the closest measured point of
//! the obstacle's boundary.
//!
//! * [`world`] — the map as parry3d shapes in a BVH, built once ([`World::new`]);
//! * [`beams`] — the full-sphere beam pattern and its angular resolution ([`Beams`]);
//! * [`sensor`] — one scan: [`Sensor::scan_raycast`] (occlusion) or [`Sensor::scan_exact`]
//!   (the paper's idealisation), seeded noise, nearest-first truncation with an overflow count;
//! * [`responder`] — states in, obstacle sets out, without IPC: records `obstacles.csv` and
//!   `lidar_summary.json` ([`Responder`]);
//! * [`node`] — the iceoryx2 wiring: subscribe to states, publish obstacle sets (lockstep or
//!   realtime) through a [`Responder`] ([`node::run`]).

pub mod beams;
pub mod node;
pub mod responder;
pub mod sensor;
pub mod world;

pub use beams::Beams;
pub use responder::{Responder, RunSummary, ScanTimes};
pub use sensor::{
    Detection, FALSE_RETURN_ID, PositionError, ScanStats, Sensor, SensorSettings,
    position_from_state,
};
pub use world::{ClosestPoint, RayHit, World};
