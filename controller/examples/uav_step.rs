//! A few warm UAV controller steps for instruction counting: see `--help`.
//!
//! ```text
//! cargo build --release -p controller --example uav_step
//! valgrind --tool=callgrind --toggle-collect='*Controller*step*' \
//!     target/release/examples/uav_step [clarabel|structured] [steps] [budget_ms] [scenario.toml]
//! ```

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::{Parser, ValueEnum};
use common::msg::Obstacle;
use common::scenario::{QpBackend, Scenario};
use controller::Controller;
use controller::testing;

/// Runs a few warm UAV controller steps (N = 50, two sensed spheres) at one
/// state, for instruction counting under callgrind
/// (`--toggle-collect='*Controller*step*'`); without valgrind it prints the
/// wall-clock time of each step. `RUST_LOG=controller=trace` prints the
/// solver's iterations.
#[derive(Parser, Debug)]
struct Args {
    /// The QP backend.
    #[arg(value_enum, default_value_t = Backend::Clarabel)]
    backend: Backend,
    /// Steps.
    #[arg(default_value_t = 5)]
    steps: usize,
    /// Budget per step, ms (large under valgrind so the count covers whole
    /// solves).
    #[arg(default_value_t = 1000.0, value_parser = positive_ms)]
    budget_ms: f64,
    /// The scenario (default: `scenarios/uav_cluttered.toml`).
    scenario: Option<PathBuf>,
}

/// The QP backends.
#[derive(Clone, Copy, Debug, ValueEnum)]
enum Backend {
    /// The reference backend.
    Clarabel,
    /// The structured (Riccati) backend.
    Structured,
}

/// A finite budget above 0 ms.
fn positive_ms(v: &str) -> Result<f64, String> {
    match v.parse::<f64>() {
        Ok(b) if b.is_finite() && b > 0.0 => Ok(b),
        _ => Err("expected a budget in milliseconds (> 0)".into()),
    }
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let path = args
        .scenario
        .clone()
        .unwrap_or_else(|| testing::scenario_path("uav_cluttered.toml"));
    let mut s = Scenario::load(path)?;
    s.controller.solver.qp_backend = match args.backend {
        Backend::Structured => QpBackend::Structured,
        Backend::Clarabel => QpBackend::Clarabel,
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
    for k in 0..args.steps {
        let t0 = Instant::now();
        let out = c.step(
            &x,
            &obstacles,
            &target,
            Duration::from_secs_f64(args.budget_ms * 1e-3),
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
