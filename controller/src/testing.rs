//! Test support shared by the tests, examples and benches (cargo feature
//! `testing`; not part of the product).
//!
//! * [`scenarios`]: the reference scenarios of `scenarios/` by name, and
//!   scenarios from inline TOML;
//! * [`plant`]: the nonlinear plant model integrated by RK4 between samples;
//! * [`closed_loop`]: a controller stepped against the plant model or against
//!   its own prediction model, and recorded windows of such runs;
//! * [`obstacles`]: synthetic sensed spheres placed ahead of the UAV.
//!
//! The helpers that return values (not `Result`) panic with a message on
//! failure, as an assertion in a test would; tools use the `try_`/`Result`
//! forms.

pub mod closed_loop;
pub mod obstacles;
pub mod plant;
pub mod scenarios;

pub use closed_loop::{ClosedLoop, record_states};
pub use obstacles::{Spheres, spheres_ahead, spheres_at_distance};
pub use plant::{Model, Plant, build_model, rk4};
pub use scenarios::{load, parse, parse_unvalidated, scenario_path, try_load};
