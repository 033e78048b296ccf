//! Computes (or loads) the terminal invariant set for tracking of a scenario
//! and prints its size and the time taken.
//!
//! `cargo run --release -p controller --example invariant_set -- scenarios/ball_plate_t1_invariant.toml [--no-cache]`

use std::path::PathBuf;

use clap::Parser;
use common::scenario::{Scenario, Terminal};

/// Computes (or loads from the scenario's cache) the terminal invariant set for
/// tracking of a scenario and prints its size and the time taken.
#[derive(Parser, Debug)]
struct Args {
    /// The scenario (default: `scenarios/ball_plate_t1_invariant.toml`).
    scenario: Option<PathBuf>,
    /// Compute the set without reading or writing the cache.
    #[arg(long)]
    no_cache: bool,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    tracing_subscriber::fmt().with_target(false).init();
    let path = args
        .scenario
        .clone()
        .unwrap_or_else(|| controller::testing::scenario_path("ball_plate_t1_invariant.toml"));
    let no_cache = args.no_cache;
    let mut s = Scenario::load(&path)?;
    // Design with the equality (cheap) to get A, B, K, M_θ; then the set.
    s.controller.terminal = Terminal::Equality;
    let d = controller::design::Design::from_scenario(&s)?;
    let cfg = &s.controller.invariant_set;
    let opt = controller::invariant::InvariantSetOptions {
        max_iterations: cfg.max_iterations as usize,
        max_rows: cfg.max_rows as usize,
        ..Default::default()
    };
    let dir = s.resolve(&cfg.cache_dir);
    let t = std::time::Instant::now();
    let (poly, stats, origin, file) =
        controller::invariant::load_or_compute(&d, (!no_cache).then_some(dir.as_path()), &opt)?;
    println!(
        "Ω_tᵃ: dim w = {}, facets = {}, Gilbert–Tan iterations k* = {}, LPs = {}, compute time {:.2} s ({:?}, wall now {:.3} s), ρ(A+BK) = {:.4}, file {:?}",
        poly.dim(),
        poly.rows(),
        stats.iterations,
        stats.lps,
        stats.seconds,
        origin,
        t.elapsed().as_secs_f64(),
        d.rho_closed_loop,
        file
    );
    Ok(())
}
