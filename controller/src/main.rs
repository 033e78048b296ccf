//! `controller` process: wires [`controller::runtime::Runtime`] to iceoryx2.
//!
//! ```text
//! controller --scenario FILE [--prefix P] [--out DIR] [--check]   run the controller
//! controller setpoint --prefix P --y 1.0 -0.25                     publish a new target
//! controller cleanup                                               remove dead nodes' resources
//! ```
//!
//! The loop sleeps in a WaitSet on the state, obstacle and set-point listeners
//! (no busy polling). Per state: take the newest state, take the obstacle set
//! for it (lockstep: wait for the set with the same sequence number; realtime:
//! use the newest and count its age), solve within the budget, publish the
//! input, then the telemetry.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use common::msg::{SetPoint, State, monotonic_ns};
use common::scenario::{RunMode, Scenario};
use common::topics::{
    InputTopic, ObstacleTopic, Receiver, Sender, SetPointTopic, StateTopic, TelemetryTopic,
    create_node, node_alive, node_name,
};
use controller::runtime::{Answer, Recorder, Runtime};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use plant_sim::record::Percentiles;

/// Set-point tracking MPC with avoidance (Santos, Ferramosca & Raffo 2023) as an iceoryx2 service.
#[derive(Parser, Debug)]
#[command(version, about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Publish a new target output y_t to a running controller.
    Setpoint {
        /// Service prefix of the run.
        #[arg(long)]
        prefix: String,
        /// Target output values (ny numbers).
        #[arg(long, num_args = 1.., allow_negative_numbers = true, required = true)]
        y: Vec<f64>,
    },
    /// Remove the iceoryx2 resources of dead nodes (after a crash).
    Cleanup,
}

#[derive(Args, Debug)]
struct RunArgs {
    /// Scenario file (TOML).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Service prefix (default `tmpc/<scenario name>`).
    #[arg(long)]
    prefix: Option<String>,
    /// Output dir (default: the scenario's `run.output_dir`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Validate the scenario and the controller design, print the result and exit.
    #[arg(long)]
    check: bool,
    /// Override the per-step solve budget, ms.
    #[arg(long)]
    budget_ms: Option<f64>,
    /// Pin the process to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// Run with SCHED_FIFO at this priority (1–99).
    #[arg(long)]
    fifo: Option<i32>,
    /// Lock all memory (mlockall).
    #[arg(long)]
    mlockall: bool,
    /// Do not hold a PM QoS request (`/dev/cpu_dma_latency` = 0) in realtime mode.
    /// By default the controller holds it for its lifetime: it keeps idle CPUs out of
    /// deep idle states and halves the wake-up latency of both loop hops on the
    /// reference VM (100 Hz round trip p50 46 → 16 µs, p99 151 → 78 µs).
    #[arg(long)]
    no_pm_qos: bool,
}

fn init_logs(iox_default: LogLevel) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .try_init();
    set_log_level_from_env_or(iox_default);
}

fn realtime_settings(a: &RunArgs) {
    if let Some(cpu) = a.cpu {
        // SAFETY: plain libc calls on a zero-initialised cpu_set_t owned by this frame.
        let ok = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
        };
        if ok {
            tracing::info!(cpu, "pinned to CPU");
        } else {
            tracing::warn!(cpu, err = %std::io::Error::last_os_error(), "CPU affinity not permitted; continuing unpinned");
        }
    }
    if let Some(prio) = a.fifo {
        let p = libc::sched_param {
            sched_priority: prio,
        };
        // SAFETY: valid sched_param for the calling thread.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } == 0 {
            tracing::info!(prio, "SCHED_FIFO");
        } else {
            tracing::warn!(prio, err = %std::io::Error::last_os_error(), "SCHED_FIFO not permitted; continuing with the default scheduler");
        }
    }
    if a.mlockall {
        // SAFETY: mlockall has no memory-safety preconditions.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            tracing::info!("memory locked");
        } else {
            tracing::warn!(err = %std::io::Error::last_os_error(), "mlockall not permitted; continuing");
        }
    }
}

/// Holds a PM QoS CPU-latency request of 0 µs while alive (the kernel drops it when the
/// file is closed). `None`, with a warning, where it is not permitted.
fn pm_qos_request() -> Option<File> {
    use std::io::Write;
    let open = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency");
    match open.and_then(|mut f| f.write_all(&0i32.to_ne_bytes()).map(|()| f)) {
        Ok(f) => {
            tracing::info!("PM QoS: cpu_dma_latency = 0 µs held");
            Some(f)
        }
        Err(e) => {
            tracing::warn!(err = %e, "PM QoS request (/dev/cpu_dma_latency) not permitted; continuing");
            None
        }
    }
}

fn check(path: &Path) -> Result<()> {
    let s = Scenario::load(path)?;
    let report = controller::control::check_scenario(&s)?;
    println!("OK {}", path.display());
    let mode = match s.run.mode {
        RunMode::Lockstep => "lockstep",
        RunMode::Realtime => "realtime",
    };
    println!("run: mode={mode} ts={} s", s.controller.ts);
    println!("{report}");
    Ok(())
}

fn setpoint(prefix: &str, y: &[f64]) -> Result<()> {
    if let Some(v) = y.iter().find(|v| !v.is_finite()) {
        bail!("--y: {v} is not finite");
    }
    if y.len() > common::msg::MAX_OUTPUT {
        bail!(
            "--y: {} values exceed the capacity {}",
            y.len(),
            common::msg::MAX_OUTPUT
        );
    }
    let node = create_node("controller-setpoint")?;
    let tx = Sender::<SetPointTopic>::open(&node, prefix)?;
    let mut sp = SetPoint::new(y);
    sp.stamp_ns = monotonic_ns();
    tx.send(&sp)?;
    // Keep the port alive briefly so the sample is surely delivered.
    std::thread::sleep(Duration::from_millis(100));
    println!("sent set-point {y:?} to {}", tx.name());
    Ok(())
}

fn cleanup() -> Result<()> {
    let mut dead = 0;
    let mut cleaned = 0;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            dead += 1;
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    });
    println!("iceoryx2 cleanup: {dead} dead nodes, {cleaned} cleaned");
    Ok(())
}

/// The controller loop. Returns when the plant's final state was answered or on SIGINT/SIGTERM.
fn run(a: &RunArgs) -> Result<()> {
    let path = a.scenario.as_ref().context("--scenario FILE is required")?;
    let s = Scenario::load(path)?;
    let prefix = a
        .prefix
        .clone()
        .unwrap_or_else(|| format!("tmpc/{}", s.name()));
    let out = a.out.clone().unwrap_or_else(|| s.output_dir());
    std::fs::create_dir_all(&out).with_context(|| format!("create {}", out.display()))?;
    let (_, nu, ny) = s.plant.dims();
    let mut rt = Runtime::new(&s)?;
    if let Some(b) = a.budget_ms {
        if !(b.is_finite() && b > 0.0) {
            bail!("--budget-ms: {b} must be > 0");
        }
        rt.set_budget(Duration::from_secs_f64(b * 1e-3));
    }
    tracing::info!(scenario = %path.display(), %prefix, budget_ms = rt.budget().as_secs_f64() * 1e3, "controller designed");
    realtime_settings(a);
    let _pm_qos = (s.run.mode == RunMode::Realtime && !a.no_pm_qos)
        .then(pm_qos_request)
        .flatten();

    let node = create_node(&node_name("controller", &prefix))?;
    let lidar_node = node_name("lidar", &prefix);
    let state_rx = Receiver::<StateTopic>::open(&node, &prefix)?;
    let obs_rx = if rt.has_sensor() {
        Some(Receiver::<ObstacleTopic>::open(&node, &prefix)?)
    } else {
        None
    };
    let sp_rx = Receiver::<SetPointTopic>::open(&node, &prefix)?;
    let input_tx = Sender::<InputTopic>::open(&node, &prefix)?;
    let tel_tx = Sender::<TelemetryTopic>::open(&node, &prefix)?;
    let ws = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("create waitset: {e:?}"))?;
    let _g_state = ws
        .attach_notification(state_rx.listener())
        .map_err(|e| anyhow::anyhow!("attach state listener: {e:?}"))?;
    let _g_sp = ws
        .attach_notification(sp_rx.listener())
        .map_err(|e| anyhow::anyhow!("attach setpoint listener: {e:?}"))?;
    let _g_obs = match &obs_rx {
        Some(o) => Some(
            ws.attach_notification(o.listener())
                .map_err(|e| anyhow::anyhow!("attach obstacle listener: {e:?}"))?,
        ),
        None => None,
    };

    let csv_path = out.join("controller.csv");
    let mut rec = Recorder::new(
        BufWriter::new(
            File::create(&csv_path).with_context(|| format!("create {}", csv_path.display()))?,
        ),
        ny,
        nu,
    )?;
    std::fs::write(out.join(".ready-controller"), b"ready\n").context("write ready file")?;
    tracing::info!("ready");

    // Loop timing split (allocated once; recorded while capacity lasts): the state
    // hop (controller wake − State.stamp_ns) and the residence outside the solve
    // (input send − wake − solve time).
    let cap = (s.run.duration_s / s.controller.ts) as usize + 16;
    let mut state_hop_us: Vec<f64> = Vec::with_capacity(cap);
    let mut residence_us: Vec<f64> = Vec::with_capacity(cap);
    let lockstep = s.run.mode == RunMode::Lockstep;
    let obstacle_wait = if lockstep {
        Duration::from_secs(2)
    } else {
        Duration::ZERO
    };
    let mut progress = Progress::new(out.join("progress.txt"), s.controller.target.len());
    let mut finished = false;
    while !finished {
        let r = ws.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(200),
        );
        match r {
            Ok(WaitSetRunResult::TerminationRequest) | Ok(WaitSetRunResult::Interrupt) => {
                tracing::info!("termination requested");
                break;
            }
            Ok(_) => {}
            Err(e) => bail!("waitset: {e:?}"),
        }
        state_rx.drain_events();
        sp_rx.drain_events();
        sp_rx.for_each(|sp| {
            rt.on_setpoint(sp, monotonic_ns());
        })?;
        if let Some(o) = &obs_rx {
            o.drain_events();
            if let Some(set) = o.latest()? {
                rt.on_obstacles(&set, monotonic_ns());
            }
        }
        let Some(st) = state_rx.latest()? else {
            continue;
        };
        let t_wake = monotonic_ns();
        // Lockstep: the obstacle set for this very state must be used.
        // A dead sensor (iceoryx2 dead-node detection) is not waited for: the last set
        // is used until it is too stale, then the step is a safe stop.
        if let Some(o) = &obs_rx
            && lockstep
            && rt.obstacles_seq() != Some(st.seq)
            && (rt.obstacles_seq().is_none() || node_alive(&lidar_node))
        {
            let until = Instant::now() + obstacle_wait;
            while rt.obstacles_seq().is_none_or(|q| q < st.seq) {
                let left = until.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    break;
                }
                let _ = o
                    .listener()
                    .timed_wait(|_| {}, left.min(Duration::from_millis(50)));
                if let Some(set) = o.latest()? {
                    rt.on_obstacles(&set, monotonic_ns());
                }
            }
        }
        finished = st.flags & State::FLAG_FINAL != 0;
        match rt.on_state(&st, monotonic_ns()) {
            Some(Answer::Fresh(mut input, mut tel)) => {
                input.stamp_ns = monotonic_ns();
                input_tx.send(&input)?;
                if state_hop_us.len() < cap && st.stamp_ns != 0 && st.stamp_ns <= t_wake {
                    state_hop_us.push((t_wake - st.stamp_ns) as f64 * 1e-3);
                    let stay = input.stamp_ns.saturating_sub(t_wake);
                    residence_us.push(stay.saturating_sub(tel.solve_ns) as f64 * 1e-3);
                }
                tel.stamp_ns = monotonic_ns();
                tel_tx.send(&tel)?;
                rec.record(st.t_sim_ns as f64 * 1e-9, rt.last_staleness(), &input, &tel)?;
                progress.update(&st, &tel, rt.counters());
            }
            Some(Answer::Duplicate(mut input)) => {
                input.stamp_ns = monotonic_ns();
                input_tx.send(&input)?;
            }
            None => {}
        }
    }
    rec.flush()?;
    let c = *rt.counters();
    let mut summary = serde_json::to_value(c)?;
    if let Some(m) = summary.as_object_mut() {
        // The plant's percentile type, so both summaries read alike.
        let state_hop = Percentiles::of(&mut state_hop_us);
        let residence = Percentiles::of(&mut residence_us);
        m.insert("state_hop_us".into(), serde_json::to_value(state_hop)?);
        m.insert("residence_us".into(), serde_json::to_value(residence)?);
        m.insert(
            "qp_counters".into(),
            serde_json::to_value(rt.controller().solver_counters())?,
        );
    }
    std::fs::write(
        out.join("controller_summary.json"),
        serde_json::to_string_pretty(&summary)? + "\n",
    )?;
    tracing::info!(?c, "controller done");
    Ok(())
}

/// A once-per-second progress line for the supervisor (`progress.txt`).
struct Progress {
    path: PathBuf,
    last: Instant,
    solve_us: Vec<f64>,
    sorted: Vec<f64>,
    ny: usize,
}

impl Progress {
    fn new(path: PathBuf, ny: usize) -> Self {
        Progress {
            path,
            last: Instant::now(),
            solve_us: Vec::with_capacity(1024),
            sorted: Vec::with_capacity(1024),
            ny,
        }
    }

    fn update(&mut self, st: &State, tel: &common::Telemetry, c: &controller::runtime::Counters) {
        if self.solve_us.len() == 1024 {
            self.solve_us.remove(0);
        }
        self.solve_us.push(tel.solve_ns as f64 * 1e-3);
        if self.last.elapsed() < Duration::from_secs(1) {
            return;
        }
        self.last = Instant::now();
        self.sorted.clear();
        self.sorted.extend_from_slice(&self.solve_us);
        self.sorted.sort_by(f64::total_cmp);
        let p99 = self.sorted[(self.sorted.len() * 99 / 100).min(self.sorted.len() - 1)];
        let ny = self.ny.min(tel.ny as usize);
        let err: f64 = (0..ny)
            .map(|i| (tel.y_a[i] - tel.target[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let line = format!(
            "t={:7.2}s  |y_a-y_t|={:.3}  obstacles={:2}  solve p99={:6.0}us  fallbacks={} safe_stops={} x0=[{:.2},{:.2}]",
            st.t_sim_ns as f64 * 1e-9,
            err,
            tel.n_obstacles,
            p99,
            c.fallbacks,
            c.safe_stops,
            st.x[0],
            st.x[1],
        );
        let _ = std::fs::write(&self.path, line);
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // One-shot tools stay quiet about iceoryx2's missing-config notice; the service warns.
    init_logs(if cli.cmd.is_some() {
        LogLevel::Error
    } else {
        LogLevel::Warn
    });
    let res = match &cli.cmd {
        Some(Cmd::Setpoint { prefix, y }) => setpoint(prefix, y),
        Some(Cmd::Cleanup) => cleanup(),
        None if cli.run.check => match &cli.run.scenario {
            Some(p) => check(p),
            None => Err(anyhow::anyhow!("--check needs --scenario FILE")),
        },
        None => run(&cli.run),
    };
    match res {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("controller: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
