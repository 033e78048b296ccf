//! `tmpc-supervise`: command line around [`supervisor::node::run`].
//!
//! ```text
//! tmpc-supervise [SCENARIO] [--out DIR] [--prefix P] [--quiet] [--root DIR]
//! ```

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

/// Runs a scenario's processes (controller, lidar-sim, plant), supervises them and
/// writes the run's summary.json and pictures. Exit status: 0 if every process exited
/// 0 and the summary is ok, 1 if not, 2 on bad usage or scenario, 130 when stopped by
/// SIGINT/SIGTERM/SIGHUP.
#[derive(Parser, Debug)]
#[command(name = "tmpc-supervise", version)]
struct Cli {
    /// Scenario file [default: ROOT/scenarios/uav_cluttered.toml].
    scenario: Option<PathBuf>,
    /// Output dir [default: ROOT/runs/NAME, NAME the scenario file's stem].
    #[arg(long)]
    out: Option<PathBuf>,
    /// iceoryx2 service prefix [default: tmpc/NAME/PID].
    #[arg(long)]
    prefix: Option<String>,
    /// No progress line and no informational messages.
    #[arg(long)]
    quiet: bool,
    /// Accepted for scripts/supervise.sh, which does the building.
    #[arg(long, hide = true)]
    no_build: bool,
    /// Repository root, for the defaults [default: the current dir].
    #[arg(long, default_value = ".")]
    root: PathBuf,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let bin_dir = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("."));
    ExitCode::from(supervisor::node::run(&supervisor::node::Request {
        scenario: cli.scenario,
        out: cli.out,
        prefix: cli.prefix,
        quiet: cli.quiet,
        root: cli.root,
        bin_dir,
    }))
}
