//! `controller monitor --prefix P`: a live terminal dashboard of a running controller.
//!
//! The monitor is only a subscriber: it opens the run's telemetry topic (and, with
//! `--scenario`, the state and input topics, to show the true output error) and never
//! publishes. Every topic is created with safe overflow, so a slow or stopped monitor
//! only loses its own oldest samples; the controller's `send` never waits for it. Each
//! data service admits [`common::topics::MAX_SUBSCRIBERS`] subscribers; a monitor
//! beyond that is refused with the service named, and the run carries on.
//!
//! * [`state`] — the pure aggregate (status counts, sliding-window percentiles, errors);
//! * [`view`] — one rendering function from the aggregate to a ratatui frame;
//! * [`node`] — the wiring: iceoryx2 ports, the terminal and the key handling.

pub mod node;
pub mod state;
pub mod view;

pub use node::{MonitorOptions, run};
pub use state::MonitorState;
