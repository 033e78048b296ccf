//! Replays a recorded closed-loop run through [`Controller::step`], without IPC,
//! and prints the whole-run percentiles of the step time: see `--help`.
//!
//! ```text
//! scripts/supervise.sh --out runs/uav          # any recorded run
//! cargo run --release -p controller --example replay -- runs/uav [clarabel|structured]
//! ```

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Parser, ValueEnum};
use common::msg::Obstacle;
use common::scenario::{QpBackend, Scenario};
use common::stats;
use controller::{Controller, Status};

/// Replays a recorded run (`summary.json` for the scenario path,
/// `trajectory.csv` for the measured state of every sample, `obstacles.csv` for
/// the sphere set the controller received with it) through one controller, so
/// its warm starts see what the controller process saw; the plans differ from
/// the recorded ones only by floating-point noise.
///
/// Prints one line: percentiles of the wall time per step, SQP iterations and
/// factorisations (interior-point iterations, plus the structured backend's
/// active-set factorisations), how many steps used 1, 2 or 3 QPs; then the
/// backend's counters, the factorisations' percentiles, the percentiles of the
/// time outside the QP solves, how many steps ended with each status (with a
/// short `--budget-s`, the steps cut by the deadline), and the floors on the
/// step time that a second core could reach (see `bounds`). `--worst` lists
/// each slow step's time in factorisations and solves and in failed
/// active-set starts.
#[derive(Parser, Debug)]
#[command(verbatim_doc_comment)]
struct Args {
    /// The recorded run's directory.
    run_dir: PathBuf,
    /// The QP backend (default: the scenario's).
    #[arg(value_enum)]
    backend: Option<Backend>,
    /// Skip the first K samples (the controller then starts cold there).
    #[arg(long, value_name = "K")]
    from: Option<usize>,
    /// Stop after K steps.
    #[arg(long, value_name = "K")]
    steps: Option<usize>,
    /// Run the sequence R times (for profilers).
    #[arg(long, value_name = "R", default_value_t = 1, value_parser = at_least_one)]
    repeat: usize,
    /// List the K slowest steps.
    #[arg(long, value_name = "K")]
    worst: Option<usize>,
    /// Per-step budget, s. Raise it under valgrind, where a step can take that
    /// long and a deadline would make the iteration counts depend on the timing.
    #[arg(long, value_name = "B", default_value_t = 1.0, value_parser = positive_seconds)]
    budget_s: f64,
    /// Print the solver's trace (every interior-point iteration) for the step
    /// with this sequence number.
    #[arg(long, value_name = "SEQ")]
    trace_at: Option<u64>,
    /// Solve the first replayed state's problem once before the replay, as the
    /// realtime controller does before its first state (its factorisations count
    /// in the solver's line, not in the steps').
    #[arg(long)]
    warm_up: bool,
    /// Sleep this long before each step, as the realtime loop waits for the
    /// next state: on some machines a step after a pause runs much slower than
    /// back to back (2–3× on the VM of `docs/measurements.md`), as in the real
    /// loop.
    #[arg(long, value_name = "MS", value_parser = pause_ms)]
    pause_ms: Option<f64>,
}

/// A pause of 0 to 1 000 ms.
fn pause_ms(v: &str) -> Result<f64, String> {
    match v.parse::<f64>() {
        Ok(p) if (0.0..=1000.0).contains(&p) => Ok(p),
        _ => Err("expected a pause in milliseconds (0 to 1000)".into()),
    }
}

/// The QP backends.
#[derive(Clone, Copy, Debug, ValueEnum)]
enum Backend {
    /// The reference backend.
    Clarabel,
    /// The structured (Riccati) backend.
    Structured,
}

/// An integer of at least 1.
fn at_least_one(v: &str) -> Result<usize, String> {
    match v.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err("expected an integer of at least 1".into()),
    }
}

/// A finite duration above 0 s.
fn positive_seconds(v: &str) -> Result<f64, String> {
    match v.parse::<f64>() {
        Ok(b) if b.is_finite() && b > 0.0 => Ok(b),
        _ => Err("expected a duration in seconds (> 0)".into()),
    }
}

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
fn states(path: &Path) -> anyhow::Result<States> {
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

/// One replayed step.
struct Step {
    /// Wall time, ms.
    ms: f64,
    seq: u64,
    /// QPs solved.
    qps: u32,
    /// Factorisations (all paths).
    facts: u32,
    status: Status,
    /// Wall time outside the QP solves, ms.
    outside: f64,
    /// Factorisations and wall time (ms) of the active-set starts that handed
    /// their QP on to the interior-point method.
    as_facts: u64,
    as_ms: f64,
    /// Wall time inside the factorisations and the KKT solves, ms.
    kkt_ms: f64,
}

/// Recorded states by sequence number.
type States = Vec<(u64, Vec<f64>)>;

/// The scenario of the recorded run with the backend of `args`, and the
/// recorded states in the window of `args`.
fn recorded(args: &Args) -> anyhow::Result<(Scenario, States)> {
    let dir = &args.run_dir;
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("summary.json")).context("summary.json")?,
    )?;
    let sc_path = summary["scenario"]
        .as_str()
        .context("summary.json: no scenario")?;
    let mut s = Scenario::load(sc_path)?;
    match args.backend {
        Some(Backend::Clarabel) => s.controller.solver.qp_backend = QpBackend::Clarabel,
        Some(Backend::Structured) => s.controller.solver.qp_backend = QpBackend::Structured,
        None => {}
    }
    let mut xs = states(&dir.join("trajectory.csv"))?;
    if let Some(k) = args.from {
        xs.drain(..k.min(xs.len()));
    }
    if let Some(k) = args.steps {
        xs.truncate(k);
    }
    Ok((s, xs))
}

/// Steps `ctl` through the recorded states `--repeat` times.
fn replay(
    ctl: &mut Controller,
    xs: &[(u64, Vec<f64>)],
    obs: &HashMap<u64, Vec<Obstacle>>,
    target: &[f64],
    args: &Args,
) -> Vec<Step> {
    let none = Vec::new();
    let budget = Duration::from_secs_f64(args.budget_s);
    let mut steps = Vec::with_capacity(xs.len() * args.repeat);
    for (seq, x) in std::iter::repeat_n(xs, args.repeat).flatten() {
        let o = obs.get(seq).unwrap_or(&none);
        if args.trace_at == Some(*seq) {
            let _ = tracing_subscriber::fmt()
                .with_env_filter("controller=trace")
                .try_init();
        }
        if let Some(p) = args.pause_ms {
            std::thread::sleep(Duration::from_secs_f64(p * 1e-3));
        }
        let c0 = ctl.solver_counters();
        let t0 = Instant::now();
        let out = ctl.step(x, o, target, budget);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let (qps, facts, status, qp_time) = (out.sqp_iters, out.qp_iters, out.status, out.qp_time);
        let c1 = ctl.solver_counters();
        let kkt_ns = (c1.factor_ns + c1.kkt_solve_ns) - (c0.factor_ns + c0.kkt_solve_ns);
        steps.push(Step {
            ms,
            seq: *seq,
            qps,
            facts,
            status,
            outside: ms - qp_time.as_secs_f64() * 1e3,
            as_facts: c1.active_set_wasted - c0.active_set_wasted,
            as_ms: (c1.active_set_wasted_ns - c0.active_set_wasted_ns) as f64 * 1e-6,
            kkt_ms: kkt_ns as f64 * 1e-6,
        });
    }
    steps
}

/// The report of the replayed `steps` (not empty).
fn report(ctl: &Controller, s: &Scenario, steps: &mut [Step], args: &Args) -> anyhow::Result<()> {
    let n = steps.len();
    let mut t: Vec<f64> = steps.iter().map(|s| s.ms).collect();
    let (mut sqp, mut ipm) = (0u64, 0u64);
    let mut by_qps = [0usize; 4];
    for st in steps.iter() {
        sqp += u64::from(st.qps);
        ipm += u64::from(st.facts);
        by_qps[(st.qps as usize).min(3)] += 1;
    }
    let total: f64 = t.iter().sum();
    stats::sort_samples(&mut t);
    let q = |p: f64| stats::percentile(&t, p).unwrap_or(f64::NAN);
    outln!(
        "[replay] {} ({:?} backend), {n} steps: median {:.3} ms  p90 {:.3}  p99 {:.3}  max {:.3} | QPs/step {:.2} (1/2/3 QPs: {}/{}/{})  factorisations/step {:.2} | {:.1} µs per factorisation (whole steps)",
        args.run_dir.display(),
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
    if c.factorisations > 0 {
        outln!(
            "[replay] time inside the QP solver: {} factorisations, {:.1} µs each; {} KKT solves, {:.1} µs each; together {:.1} % of the steps' time",
            c.factorisations,
            c.factor_ns as f64 * 1e-3 / c.factorisations as f64,
            c.kkt_solves,
            c.kkt_solve_ns as f64 * 1e-3 / c.kkt_solves.max(1) as f64,
            (c.factor_ns + c.kkt_solve_ns) as f64 * 1e-4 / total.max(1e-9),
        );
    }
    let mut it: Vec<u32> = steps.iter().map(|s| s.facts).collect();
    it.sort_unstable();
    let qi = |p: f64| stats::percentile(&it, p).unwrap_or(0);
    outln!(
        "[replay] factorisations per step: median {}  p90 {}  p99 {}  max {}",
        qi(50.0),
        qi(90.0),
        qi(99.0),
        qi(100.0)
    );
    let mut o: Vec<f64> = steps.iter().map(|s| s.outside).collect();
    stats::sort_samples(&mut o);
    let qo = |p: f64| stats::percentile(&o, p).unwrap_or(f64::NAN);
    outln!(
        "[replay] time outside the QP solves per step (model, costs, line search, publish check): median {:.3} ms  p99 {:.3}  max {:.3}",
        qo(50.0),
        qo(99.0),
        qo(100.0)
    );
    let mut by_status = std::collections::BTreeMap::<String, usize>::new();
    for st in steps.iter() {
        *by_status.entry(format!("{:?}", st.status)).or_default() += 1;
    }
    let list: Vec<String> = by_status.iter().map(|(k, v)| format!("{k} {v}")).collect();
    outln!("[replay] step statuses: {}", list.join(", "));
    outln!("{}", bounds(steps));
    if let Some(k) = args.worst {
        steps.sort_by(|a, b| b.ms.total_cmp(&a.ms));
        for st in steps.iter().take(k) {
            outln!(
                "  seq {}: {:.3} ms ({:.3} outside the QPs, {:.3} in factorisations and solves), {} QPs, {} factorisations ({} in failed active-set starts, {:.3} ms), {:?}",
                st.seq,
                st.ms,
                st.outside,
                st.kkt_ms,
                st.qps,
                st.facts,
                st.as_facts,
                st.as_ms,
                st.status
            );
        }
    }
    Ok(())
}

/// What a second core could at most buy on these steps: the step-time
/// percentiles without the failed active-set starts (the interior-point method
/// run beside them from the start), and with the factorisations and KKT solves
/// twice as fast (the stage recursion split across two cores), synchronisation
/// and contention left out.
fn bounds(steps: &[Step]) -> String {
    let pct = |mut v: Vec<f64>| {
        stats::sort_samples(&mut v);
        let q = |p: f64| stats::percentile(&v, p).unwrap_or(f64::NAN);
        format!("p99 {:.3}  max {:.3} ms", q(99.0), q(100.0))
    };
    let parallel_start = pct(steps.iter().map(|s| s.ms - s.as_ms).collect());
    let halved_kkt = pct(steps.iter().map(|s| s.ms - 0.5 * s.kkt_ms).collect());
    let wasted: u64 = steps.iter().map(|s| s.as_facts).sum();
    format!(
        "[replay] second-core bounds: without the failed active-set starts ({wasted} factorisations): {parallel_start} | factorisations and solves twice as fast: {halved_kkt}"
    )
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let (s, xs) = recorded(&args)?;
    let obs = obstacles(&args.run_dir.join("obstacles.csv"))?;
    let mut ctl = Controller::from_scenario(&s)?;
    let target = s.controller.target.clone();
    if args.warm_up
        && let Some((_, x)) = xs.first()
    {
        ctl.warm_up(x, &target, Duration::from_secs(2));
    }
    let mut steps = replay(&mut ctl, &xs, &obs, &target, &args);
    if steps.is_empty() {
        bail!("no samples in {}", args.run_dir.display());
    }
    report(&ctl, &s, &mut steps, &args)
}
