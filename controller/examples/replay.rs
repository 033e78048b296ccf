//! Replays a recorded closed-loop run through [`Controller::step`], without IPC,
//! and prints the whole-run percentiles of the step time (issue 11: the bench's
//! 20-step window lies in the take-off transient; a whole flight is the headline):
//!
//! ```text
//! scripts/supervise.sh --out runs/uav          # any recorded run
//! cargo run --release -p controller --example replay -- runs/uav [clarabel|structured]
//! ```
//!
//! Reads the run's `summary.json` (the scenario path), `trajectory.csv` (the
//! measured state of every sample) and `obstacles.csv` (the sphere set the
//! controller received with it), and steps one controller through the same
//! sequence, so its warm starts see what the controller process saw. The
//! plans differ from the recorded ones only by floating-point noise
//! (same code, same inputs). Prints one line: percentiles of the wall time per
//! step, SQP iterations and factorisations (`QpOutcome::iterations`: interior-point
//! iterations, plus the structured backend's active-set factorisations), how many
//! steps used 1, 2 or 3 QPs,
//! then the backend's counters ([`controller::qp::SolverCounters`]), the
//! factorisations' percentiles and how many steps ended with each status (with a
//! budget, `REPLAY_BUDGET_S`, the steps cut by the deadline).
//! `TRACE_AT=SEQ` prints the solver's trace (every interior-point iteration) for
//! the step with that sequence number; `REPLAY_FROM=K` skips the first K samples
//! (the controller then starts cold there); `REPLAY_STEPS=K` stops after K steps;
//! `REPLAY_REPEAT=R` runs the sequence R times (for profilers); `REPLAY_WORST=K`
//! lists the K slowest steps; `REPLAY_BUDGET_S=B` sets the per-step budget (1 s;
//! raise it under valgrind, where a step can take that long and a deadline would
//! make the iteration counts depend on the timing).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use common::msg::Obstacle;
use common::scenario::{QpBackend, Scenario};
use common::stats;
use controller::Controller;

/// `println!` that ends the program quietly (like a Unix filter) once stdout is
/// closed, e.g. when piped into `head`, instead of panicking.
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        if writeln!(std::io::stdout(), $($t)*).is_err() {
            return Ok(());
        }
    }};
}

/// The measured state of every sample, by sequence number.
fn states(path: &Path) -> anyhow::Result<Vec<(u64, Vec<f64>)>> {
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    let mut lines = text.lines();
    let head: Vec<&str> = lines
        .next()
        .context("empty trajectory.csv")?
        .split(',')
        .collect();
    let col = |name: &str| head.iter().position(|h| *h == name);
    let (Some(kind), Some(seq), Some(x0)) = (col("kind"), col("seq"), col("x0")) else {
        bail!("trajectory.csv: no kind/seq/x0 columns");
    };
    let nx = head
        .iter()
        .filter(|h| h.starts_with('x') && h[1..].parse::<u32>().is_ok())
        .count();
    let mut out = Vec::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        if f.get(kind) != Some(&"sample") {
            continue;
        }
        let s: u64 = f[seq].parse().with_context(|| format!("seq in {l}"))?;
        let x = f[x0..x0 + nx]
            .iter()
            .map(|v| v.parse::<f64>())
            .collect::<Result<Vec<_>, _>>()
            .with_context(|| format!("state in {l}"))?;
        out.push((s, x));
    }
    Ok(out)
}

/// The sphere sets of `obstacles.csv` (seq, count, overflow, then cx, cy, cz, r per sphere).
fn obstacles(path: &Path) -> anyhow::Result<HashMap<u64, Vec<Obstacle>>> {
    let mut out = HashMap::new();
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(out); // a scenario without a sensor
    };
    for l in text.lines().skip(1) {
        let f: Vec<f64> = l
            .split(',')
            .map(|v| v.parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("obstacles.csv row {l}"))?;
        if f.len() < 3 || !(f.len() - 3).is_multiple_of(4) {
            bail!("obstacles.csv row {l}: expected seq,count,overflow then 4 values per sphere");
        }
        let set = f[3..]
            .chunks_exact(4)
            .map(|c| Obstacle::sphere([c[0], c[1], c[2]], c[3]))
            .collect();
        out.insert(f[0] as u64, set);
    }
    Ok(out)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let Some(dir) = args.get(1).map(PathBuf::from) else {
        bail!("usage: replay RUN_DIR [structured|clarabel]");
    };
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("summary.json")).context("summary.json")?,
    )?;
    let sc_path = summary["scenario"]
        .as_str()
        .context("summary.json: no scenario")?;
    let mut s = Scenario::load(sc_path)?;
    match args.get(2).map(String::as_str) {
        Some("clarabel") => s.controller.solver.qp_backend = QpBackend::Clarabel,
        Some("structured") => s.controller.solver.qp_backend = QpBackend::Structured,
        Some(other) => bail!("unknown backend {other}"),
        None => {}
    }
    let mut xs = states(&dir.join("trajectory.csv"))?;
    if let Some(k) = std::env::var("REPLAY_FROM")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    {
        xs.drain(..k.min(xs.len()));
    }
    if let Some(k) = std::env::var("REPLAY_STEPS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    {
        xs.truncate(k);
    }
    let obs = obstacles(&dir.join("obstacles.csv"))?;
    let mut ctl = Controller::from_scenario(&s)?;
    let target = s.controller.target.clone();
    let none = Vec::new();
    let mut t = Vec::with_capacity(xs.len());
    let (mut sqp, mut ipm) = (0u64, 0u64);
    let mut steps = Vec::with_capacity(xs.len());
    let mut by_qps = [0usize; 4];
    let repeat = std::env::var("REPLAY_REPEAT")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .unwrap_or(1);
    // per-step budget, s (under valgrind a step can take a second: raise it there so
    // that no deadline cuts the solves and the counts do not depend on the timing)
    let budget = std::env::var("REPLAY_BUDGET_S")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|v| v.is_finite() && *v > 0.0)
        .unwrap_or(1.0);
    for (seq, x) in std::iter::repeat_n(&xs, repeat).flatten() {
        let o = obs.get(seq).unwrap_or(&none);
        if std::env::var("TRACE_AT")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            == Some(*seq)
        {
            let _ = tracing_subscriber::fmt()
                .with_env_filter("controller=trace")
                .try_init();
        }
        let t0 = Instant::now();
        let out = ctl.step(x, o, &target, Duration::from_secs_f64(budget));
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        t.push(ms);
        steps.push((ms, *seq, out.sqp_iters, out.qp_iters, out.status));
        sqp += u64::from(out.sqp_iters);
        ipm += u64::from(out.qp_iters);
        by_qps[(out.sqp_iters as usize).min(3)] += 1;
    }
    if t.is_empty() {
        bail!("no samples in {}", dir.display());
    }
    let n = t.len();
    let total: f64 = t.iter().sum();
    stats::sort_samples(&mut t);
    let q = |p: f64| stats::percentile(&t, p).unwrap_or(f64::NAN);
    outln!(
        "[replay] {} ({:?} backend), {n} steps: median {:.3} ms  p90 {:.3}  p99 {:.3}  max {:.3} | QPs/step {:.2} (1/2/3 QPs: {}/{}/{})  factorisations/step {:.2} | {:.1} µs per factorisation (whole steps)",
        dir.display(),
        s.controller.solver.qp_backend,
        q(50.0),
        q(90.0),
        q(99.0),
        q(100.0),
        sqp as f64 / n as f64,
        by_qps[1],
        by_qps[2],
        by_qps[3],
        ipm as f64 / n as f64,
        1e3 * total / ipm.max(1) as f64
    );
    let c = ctl.solver_counters();
    outln!(
        "[replay] solver: active-set start finished {} QPs ({} started from the last factorisation, {} factorisations handed on), {} stalls polished, {} in-place updates, {} Riccati fallbacks, {} bounded at the start",
        c.active_set_solved,
        c.factorisations_reused,
        c.active_set_wasted,
        c.stalls_polished,
        c.in_place_updates,
        c.riccati_fallbacks,
        c.bounded_at_start
    );
    let mut it: Vec<u32> = steps.iter().map(|s| s.3).collect();
    it.sort_unstable();
    let qi = |p: f64| stats::percentile(&it, p).unwrap_or(0);
    outln!(
        "[replay] factorisations per step: median {}  p90 {}  p99 {}  max {}",
        qi(50.0),
        qi(90.0),
        qi(99.0),
        qi(100.0)
    );
    let mut by_status = std::collections::BTreeMap::<String, usize>::new();
    for st in &steps {
        *by_status.entry(format!("{:?}", st.4)).or_default() += 1;
    }
    let list: Vec<String> = by_status.iter().map(|(k, v)| format!("{k} {v}")).collect();
    outln!("[replay] step statuses: {}", list.join(", "));
    if let Some(k) = std::env::var("REPLAY_WORST")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    {
        steps.sort_by(|a, b| b.0.total_cmp(&a.0));
        for (ms, seq, sqp, ipm, status) in steps.iter().take(k) {
            outln!("  seq {seq}: {ms:.3} ms, {sqp} QPs, {ipm} factorisations, {status:?}");
        }
    }
    Ok(())
}
