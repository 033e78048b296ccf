//! `controller` process: command line and logging around [`controller::node`].
//!
//! ```text
//! controller --scenario FILE [--prefix P] [--out DIR]             run the controller
//! controller --scenario FILE --check [--json]                      validate, print the settings
//! controller setpoint --prefix P --y 1.0 -0.25                     publish a new target
//! controller monitor --prefix P [--scenario FILE]                live dashboard of a run
//! controller cleanup                                               remove dead nodes' resources
//! ```

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use controller::node::{RealtimeOptions, RunOptions};
use iceoryx2::prelude::{LogLevel, set_log_level_from_env_or};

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
    /// Live terminal dashboard of a running controller (a subscriber only; q quits).
    Monitor {
        /// Service prefix of the run.
        #[arg(long)]
        prefix: String,
        /// The run's scenario: adds the true output error |y - y_t| (state and input topics).
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Steps in the solve-time percentile window.
        #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
        window: u64,
        /// Poll period of the subscribers, ms.
        #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=1000))]
        poll_ms: u64,
        /// Quit after this many seconds.
        #[arg(long)]
        duration_s: Option<f64>,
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
    /// With --check: print the resolved run settings as one JSON object instead.
    #[arg(long, requires = "check")]
    json: bool,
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
    /// deep idle states, which shortens the wake-up of both loop hops.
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

/// `--check [--json]`: the validation, the design report and the warnings on stdout. A
/// closed stdout (`| head -1`) is not an error.
fn check(path: &Path, json: bool) -> Result<()> {
    let text = if json {
        controller::check::check_json(path)? + "\n"
    } else {
        controller::check::check(path)?.1
    };
    common::console::print(&text).context("write to stdout")?;
    Ok(())
}

fn run(a: &RunArgs) -> Result<()> {
    let scenario = a.scenario.clone().context("--scenario FILE is required")?;
    controller::node::run(&RunOptions {
        scenario,
        prefix: a.prefix.clone(),
        out: a.out.clone(),
        budget_ms: a.budget_ms,
        realtime: RealtimeOptions {
            cpu: a.cpu,
            fifo: a.fifo,
            mlockall: a.mlockall,
            pm_qos: !a.no_pm_qos,
        },
    })
}

fn monitor(
    prefix: &str,
    scenario: &Option<PathBuf>,
    window: u64,
    poll_ms: u64,
    duration_s: Option<f64>,
) -> Result<()> {
    if let Some(d) = duration_s
        && !(d.is_finite() && d > 0.0)
    {
        anyhow::bail!("--duration-s = {d}: must be a finite number > 0");
    }
    controller::monitor::run(&controller::monitor::MonitorOptions {
        prefix: prefix.to_string(),
        scenario: scenario.clone(),
        window: window as usize,
        poll_ms,
        duration_s,
    })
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
        Some(Cmd::Setpoint { prefix, y }) => controller::node::send_setpoint(prefix, y),
        Some(Cmd::Monitor {
            prefix,
            scenario,
            window,
            poll_ms,
            duration_s,
        }) => monitor(prefix, scenario, *window, *poll_ms, *duration_s),
        Some(Cmd::Cleanup) => controller::node::cleanup(),
        None if cli.run.check => match &cli.run.scenario {
            Some(p) => check(p, cli.run.json),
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
