//! The N-scaling window of `benches/controller_step.rs` without criterion: the
//! UAV take-off with 2 spheres about 3 m ahead, one QP per step, 60 recorded
//! steps replayed in cycles with a cold start at each cycle's first step, as the
//! bench does (issue 11: "N = 150 within 3.5× the N = 50 time").
//!
//! Two kinds of sphere sets. `SPHERES=moving` (the default, the bench's
//! `uav_obs2_1qp_N*`): at every step the spheres are placed anew `AHEAD` metres
//! (3) ahead of that step's state, so they retreat with the UAV; only plans that
//! reach `AHEAD` − 2 m ever touch them (at N = 150, not at N = 50).
//! `SPHERES=static` (the bench's `uav_contact_*` with `AHEAD=2`): placed once,
//! `AHEAD` metres ahead of the start, and fixed in the world as a sensed
//! obstacle is. With `AHEAD=2` the plans of both horizons touch them (at N = 150
//! from the first step, at N = 50 from step 26 with 3 SQP iterations), so the
//! two horizons solve QPs of one kind. The report counts the steps whose plan
//! pays the avoidance penalty.
//!
//! ```text
//! NH=150 REPS=12 cargo run --release -p controller --example bench_window
//! ```
//!
//! Prints the factorisations per step of the last cycle and, with 3 cycles or
//! more, the wall time per step (the first cycle dropped, then the least and the
//! median over the others); with 2 or more, the percentiles of the single steps'
//! wall times over the cycles after the first. `NH` sets the horizon (50), `REPS` the cycles (2),
//! `OBS` the spheres (2; `OBS=0`: the take-off recorded and replayed without obstacles),
//! `SQP` the SQP iterations per step (1, as the bench; the scenario's default is 3),
//! `SPHERES` and `AHEAD` the spheres (above), `STEPS` the recorded steps (60),
//! `PER=1` prints every step of the last cycle, `RUST_LOG=controller=trace`
//! the solver's iterations (stderr). Under callgrind
//! (`--toggle-collect='*Controller::step*'`) a run with `REPS=2` minus one with
//! `REPS=1` is one cycle's instruction count (the recording pass counts too).

use std::fmt::Write as _;
use std::io::Write as _;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use common::scenario::Scenario;
use common::stats;
use controller::Controller;
use controller::penalty::spheres_at_distance;

/// The bench's sphere count, recorded steps and sphere distance (m).
const OBSTACLES: usize = 2;
const STEPS: usize = 60;
const AHEAD: f64 = 3.0;
/// A budget no step reaches (counts must not depend on the timing, even under
/// valgrind).
const BUDGET: Duration = Duration::from_secs(1000);

/// An integer of at least `min` from the environment variable `name`, else
/// `default`.
fn env_usize(name: &str, default: usize, min: usize) -> anyhow::Result<usize> {
    match std::env::var(name) {
        Err(_) => Ok(default),
        Ok(v) => match v.parse::<usize>() {
            Ok(n) if n >= min => Ok(n),
            _ => bail!("{name} = {v:?}: expected an integer of at least {min}"),
        },
    }
}

fn main() -> anyhow::Result<()> {
    // `RUST_LOG=controller=trace` prints the solver's iterations (to stderr)
    if let Ok(f) = tracing_subscriber::EnvFilter::try_from_default_env() {
        tracing_subscriber::fmt()
            .with_env_filter(f)
            .with_target(false)
            .with_writer(std::io::stderr)
            .init();
    }
    let horizon = env_usize("NH", 50, 1)?;
    let n_obs = env_usize("OBS", OBSTACLES, 0)?;
    let reps = env_usize("REPS", 2, 1)?;
    let per_step = std::env::var("PER").is_ok();
    let steps = env_usize("STEPS", STEPS, 1)?;
    let fixed = match std::env::var("SPHERES").as_deref() {
        Err(_) | Ok("moving") => false,
        Ok("static") => true,
        Ok(v) => bail!("SPHERES = {v:?}: expected \"moving\" or \"static\""),
    };
    let ahead = match std::env::var("AHEAD") {
        Err(_) => AHEAD,
        Ok(v) => match v.parse::<f64>() {
            Ok(a) if a.is_finite() && a >= 0.0 => a,
            _ => bail!("AHEAD = {v:?}: expected a distance in metres (≥ 0)"),
        },
    };
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/uav_cluttered.toml");
    let mut s = Scenario::load(&path).with_context(|| format!("{}", path.display()))?;
    s.controller.horizon = horizon;
    s.controller.solver.max_sqp_iters = env_usize("SQP", 1, 1)? as u32;
    s.validate().context("scenario with the horizon changed")?;
    let target = s.controller.target.clone();
    // the recorded states, on the linear prediction model (as the bench)
    let mut ctl = Controller::from_scenario(&s)?;
    let design = ctl.design().clone();
    let mut x = s.plant.x0.clone();
    let start = x.clone();
    let spheres =
        |x: &[f64]| spheres_at_distance(n_obs, if fixed { &start } else { x }, &target, ahead);
    let mut states = Vec::with_capacity(steps);
    for _ in 0..steps {
        states.push(x.clone());
        let obs = spheres(&x);
        let u = ctl.step(&x, &obs, &target, BUDGET).u.clone();
        x = design.predict(&x, &u);
    }
    let obstacles: Vec<_> = states.iter().map(|x| spheres(x)).collect();
    let mut ctl = Controller::from_scenario(&s)?;
    let mut times = Vec::with_capacity(reps);
    // every step's wall time in the cycles after the first (for the percentiles)
    let mut step_ms = Vec::with_capacity(steps * reps.saturating_sub(1));
    let mut facts = 0u64;
    // steps of the last cycle whose plan pays the avoidance penalty (touches a sphere)
    let mut touching = 0usize;
    // the report is written once at the end: no output inside the timed cycles,
    // and a closed stdout (piped into `head`) ends the program quietly
    let mut report = String::new();
    for r in 0..reps {
        ctl.reset();
        let last = r + 1 == reps;
        let t0 = Instant::now();
        for (k, (x, obs)) in states.iter().zip(&obstacles).enumerate() {
            let ts = Instant::now();
            let o = ctl.step(x, obs, &target, BUDGET);
            let ms = ts.elapsed().as_secs_f64() * 1e3;
            if r > 0 {
                step_ms.push(ms);
            }
            if last {
                facts += u64::from(o.qp_iters);
                touching += usize::from(o.cost_avoid > 0.0);
                if per_step {
                    writeln!(
                        report,
                        "step {k}: {} factorisations, {} SQP, {:?}, avoidance cost {:.3e}, {ms:.3} ms",
                        o.qp_iters, o.sqp_iters, o.status, o.cost_avoid
                    )?;
                }
            }
        }
        times.push(t0.elapsed().as_secs_f64() * 1e3 / steps as f64);
    }
    write!(
        report,
        "N = {horizon}: {:.2} factorisations per step, avoidance active in {touching} of {steps} steps",
        facts as f64 / steps as f64
    )?;
    if times.len() >= 3 {
        let t = stats::sorted(&times[1..]);
        let q = |p: f64| stats::percentile(&t, p).unwrap_or(f64::NAN);
        write!(
            report,
            "; {:.3} ms per step at least, {:.3} median ({} cycles)",
            q(0.0),
            q(50.0),
            t.len()
        )?;
    }
    if let Some(p) = stats::Percentiles::of(&step_ms) {
        write!(
            report,
            "; steps p50 / p99 / max {:.3} / {:.3} / {:.3} ms",
            p.p50, p.p99, p.max
        )?;
    }
    writeln!(report)?;
    let _ = std::io::stdout().write_all(report.as_bytes());
    Ok(())
}
