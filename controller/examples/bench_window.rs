//! The N-scaling window of `benches/controller_step.rs` without criterion, for
//! wall-clock and callgrind measurements: see `--help`.
//!
//! ```text
//! cargo run --release -p controller --example bench_window -- --horizon 150 --reps 12
//! ```

use std::fmt::Write as _;
use std::io::Write as _;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{Parser, ValueEnum};
use common::msg::Obstacle;
use common::stats;
use controller::Controller;
use controller::testing::{self, Spheres, record_states};

/// A budget no step reaches (counts must not depend on the timing, even under
/// valgrind).
const BUDGET: Duration = Duration::from_secs(1000);

/// The UAV take-off with 2 spheres about 3 m ahead, one QP per step: the
/// recorded steps replayed in cycles, with a cold start at each cycle's first
/// step, as the criterion bench does.
///
/// Two kinds of sphere sets. `--spheres moving` (the bench's `uav_obs2_1qp_N*`):
/// at every step the spheres are placed anew `--ahead` metres ahead of that
/// step's state, so they retreat with the UAV; only plans that reach
/// `--ahead` − 2 m touch them. `--spheres static` (the bench's `uav_contact_*`
/// with `--ahead 2`): placed once, `--ahead` metres ahead of the start, and
/// fixed in the world as a sensed obstacle is, so that the plans of short and
/// long horizons touch them and solve QPs of one kind.
///
/// Prints the factorisations per step of the last cycle, the steps whose plan
/// pays the avoidance penalty and, with 3 cycles or more, the wall time per step
/// (the first cycle dropped, then the least and the median over the others);
/// with 2 or more, the percentiles of the single steps' wall times over the
/// cycles after the first. `RUST_LOG=controller=trace` prints the solver's
/// iterations (stderr). Under callgrind (`--toggle-collect='*Controller::step*'`)
/// a run with `--reps 2` minus one with `--reps 1` is one cycle's instruction
/// count (the recording pass counts too).
#[derive(Parser, Debug)]
#[command(verbatim_doc_comment)]
struct Args {
    /// The prediction horizon N.
    #[arg(long, default_value_t = 50, value_parser = at_least_one)]
    horizon: usize,
    /// Cycles over the recorded steps.
    #[arg(long, default_value_t = 2, value_parser = at_least_one)]
    reps: usize,
    /// Spheres (0: the take-off recorded and replayed without obstacles).
    #[arg(long, default_value_t = 2)]
    obstacles: usize,
    /// SQP iterations per step (the bench's 1; the scenario's default is 3).
    #[arg(long, default_value_t = 1, value_parser = at_least_one)]
    sqp_iters: usize,
    /// Whether the spheres move with the UAV or stay where they were placed.
    #[arg(long, value_enum, default_value_t = Placement::Moving)]
    spheres: Placement,
    /// Distance of the spheres ahead, m (≥ 0).
    #[arg(long, default_value_t = 3.0, allow_negative_numbers = true, value_parser = distance)]
    ahead: f64,
    /// Recorded steps.
    #[arg(long, default_value_t = 60, value_parser = at_least_one)]
    steps: usize,
    /// Print every step of the last cycle.
    #[arg(long)]
    per_step: bool,
}

/// Where the spheres are.
#[derive(Clone, Copy, Debug, ValueEnum)]
enum Placement {
    /// Placed anew ahead of every step's state.
    Moving,
    /// Placed once ahead of the start.
    Static,
}

/// An integer of at least 1.
fn at_least_one(v: &str) -> Result<usize, String> {
    match v.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err("expected an integer of at least 1".into()),
    }
}

/// A finite distance of at least 0 m.
fn distance(v: &str) -> Result<f64, String> {
    match v.parse::<f64>() {
        Ok(a) if a.is_finite() && a >= 0.0 => Ok(a),
        _ => Err("expected a distance in metres (≥ 0)".into()),
    }
}

/// What the last cycle and the timed cycles measured.
struct Measured {
    /// Mean wall time per step of every cycle, ms.
    cycle_ms: Vec<f64>,
    /// Every step's wall time in the cycles after the first, ms.
    step_ms: Vec<f64>,
    /// Factorisations in the last cycle.
    facts: u64,
    /// Steps of the last cycle whose plan pays the avoidance penalty.
    touching: usize,
}

/// Runs the cycles; the per-step lines of the last cycle go to `report` (no
/// output inside the timed cycles).
fn run_cycles(
    ctl: &mut Controller,
    states: &[Vec<f64>],
    obstacles: &[Vec<Obstacle>],
    target: &[f64],
    args: &Args,
    report: &mut String,
) -> anyhow::Result<Measured> {
    let (reps, steps) = (args.reps, states.len());
    let mut m = Measured {
        cycle_ms: Vec::with_capacity(reps),
        step_ms: Vec::with_capacity(steps * reps.saturating_sub(1)),
        facts: 0,
        touching: 0,
    };
    for r in 0..reps {
        ctl.reset();
        let last = r + 1 == reps;
        let t0 = Instant::now();
        for (k, (x, obs)) in states.iter().zip(obstacles).enumerate() {
            let ts = Instant::now();
            let o = ctl.step(x, obs, target, BUDGET);
            let ms = ts.elapsed().as_secs_f64() * 1e3;
            if r > 0 {
                m.step_ms.push(ms);
            }
            if last {
                m.facts += u64::from(o.qp_iters);
                m.touching += usize::from(o.cost_avoid > 0.0);
                if args.per_step {
                    writeln!(
                        report,
                        "step {k}: {} factorisations, {} SQP, {:?}, avoidance cost {:.3e}, {ms:.3} ms",
                        o.qp_iters, o.sqp_iters, o.status, o.cost_avoid
                    )?;
                }
            }
        }
        m.cycle_ms
            .push(t0.elapsed().as_secs_f64() * 1e3 / steps as f64);
    }
    Ok(m)
}

/// The summary line.
fn summarise(
    report: &mut String,
    horizon: usize,
    steps: usize,
    m: &mut Measured,
) -> anyhow::Result<()> {
    write!(
        report,
        "N = {horizon}: {:.2} factorisations per step, avoidance active in {} of {steps} steps",
        m.facts as f64 / steps as f64,
        m.touching
    )?;
    if m.cycle_ms.len() >= 3 {
        let t = stats::sorted(&m.cycle_ms[1..]);
        let q = |p: f64| stats::percentile(&t, p).unwrap_or(f64::NAN);
        write!(
            report,
            "; {:.3} ms per step at least, {:.3} median ({} cycles)",
            q(0.0),
            q(50.0),
            t.len()
        )?;
    }
    if let Some(p) = stats::Percentiles::of(&m.step_ms) {
        write!(
            report,
            "; steps p50 / p99 / max {:.3} / {:.3} / {:.3} ms",
            p.p50, p.p99, p.max
        )?;
    }
    writeln!(report)?;
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    // `RUST_LOG=controller=trace` prints the solver's iterations (to stderr)
    if let Ok(f) = tracing_subscriber::EnvFilter::try_from_default_env() {
        tracing_subscriber::fmt()
            .with_env_filter(f)
            .with_target(false)
            .with_writer(std::io::stderr)
            .init();
    }
    let mut s = testing::try_load("uav_cluttered.toml").with_context(|| {
        testing::scenario_path("uav_cluttered.toml")
            .display()
            .to_string()
    })?;
    s.controller.horizon = args.horizon;
    s.controller.solver.max_sqp_iters = args.sqp_iters as u32;
    s.validate().context("scenario with the horizon changed")?;
    let target = s.controller.target.clone();
    let spheres = match args.spheres {
        Placement::Moving => Spheres::Moving {
            n: args.obstacles,
            ahead: args.ahead,
        },
        Placement::Static => Spheres::fixed(args.obstacles, &s.plant.x0, &target, args.ahead),
    };
    // the recorded states, on the linear prediction model (as the bench)
    let states = record_states(&s, args.steps, BUDGET, &|x, t| spheres.at(x, t))?;
    let obstacles: Vec<_> = states.iter().map(|x| spheres.at(x, &target)).collect();
    let mut ctl = Controller::from_scenario(&s)?;
    // the report is written once at the end: no output inside the timed cycles,
    // and a closed stdout (piped into `head`) ends the program quietly
    let mut report = String::new();
    let mut m = run_cycles(&mut ctl, &states, &obstacles, &target, &args, &mut report)?;
    summarise(&mut report, args.horizon, args.steps, &mut m)?;
    let _ = std::io::stdout().write_all(report.as_bytes());
    Ok(())
}
