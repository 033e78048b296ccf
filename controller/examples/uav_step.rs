//! Runs a few warm UAV controller steps (N = 50, two sensed spheres) for instruction
//! counting:
//!
//! ```text
//! cargo build --release -p controller --example uav_step
//! valgrind --tool=callgrind --toggle-collect='*Controller*step*' \
//!     target/release/examples/uav_step [clarabel|structured] [steps] [budget_ms] [scenario.toml]
//! ```
//!
//! Without valgrind it prints the wall-clock time of each step.

use std::time::{Duration, Instant};

use common::msg::Obstacle;
use common::scenario::{QpBackend, Scenario};
use controller::Controller;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let backend = args.get(1).map_or("clarabel", String::as_str);
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    // Budget per step, ms (large under valgrind so the count covers whole solves).
    let budget_ms: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1000.0);
    let default = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/uav_cluttered.toml"
    );
    let path = args.get(4).map_or(default, String::as_str);
    let mut s = Scenario::load(path)?;
    s.controller.solver.qp_backend = match backend {
        "structured" => QpBackend::Structured,
        _ => QpBackend::Clarabel,
    };
    // `RUST_LOG=controller=trace` prints the solver's iterations.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .try_init();
    let mut c = Controller::from_scenario(&s)?;
    let x = {
        let mut x = s.plant.x0.clone();
        x[2] = 5.0;
        x
    };
    let target = s.controller.target.clone();
    let obstacles = [
        Obstacle::sphere([-15.5, -11.0, 5.5], 2.0),
        Obstacle::sphere([-18.0, -9.5, 5.0], 2.0),
    ];
    for k in 0..steps {
        let t0 = Instant::now();
        let out = c.step(
            &x,
            &obstacles,
            &target,
            Duration::from_secs_f64(budget_ms * 1e-3),
        );
        println!(
            "step {k}: {:?} (last QP {:?}) {:.2} ms, {} QPs, {} factorisations",
            out.status,
            out.last_qp,
            t0.elapsed().as_secs_f64() * 1e3,
            out.sqp_iters,
            out.qp_iters
        );
    }
    Ok(())
}
