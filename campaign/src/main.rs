//! `tmpc-campaign`: command line around the [`campaign`] library.
//!
//! ```text
//! tmpc-campaign generate --out DIR [--base FILE] [--n 50] [--seed 1] [--wind-max N] ...
//! tmpc-campaign run DIR [--jobs 2]          every case on a local worker pool, then merge
//! tmpc-campaign run DIR --index I           one case (GNU parallel, Slurm, Kubernetes)
//! tmpc-campaign merge DIR                   campaign.json, campaign.csv, histograms
//! ```

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use campaign::generator::GenConfig;
use campaign::run::Tools;
use clap::{Parser, Subcommand};

/// Seeded Monte Carlo campaigns of missions: generate, run (all, or one by index), merge.
#[derive(Parser, Debug)]
#[command(name = "tmpc-campaign", version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
    /// Repository root (scripts/, the default base scenario).
    #[arg(long, default_value = ".", global = true)]
    root: PathBuf,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Generate the missions and the case list into a campaign folder.
    Generate {
        /// Campaign folder to create.
        #[arg(long)]
        out: PathBuf,
        /// Base scenario whose keys the missions keep [default: ROOT/scenarios/campaign/uav_base.toml].
        #[arg(long)]
        base: Option<PathBuf>,
        /// Number of missions.
        #[arg(long, default_value_t = 50)]
        n: usize,
        /// Campaign seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Boxes tried per map.
        #[arg(long)]
        boxes: Option<usize>,
        /// Simulated duration per mission, s.
        #[arg(long)]
        duration_s: Option<f64>,
        /// Half-width of the guaranteed free corridor, m.
        #[arg(long)]
        corridor_half_width: Option<f64>,
        /// Largest horizontal wind force, N (0: none).
        #[arg(long)]
        wind_max: Option<f64>,
        /// Measurement noise std-dev on every state (0: none).
        #[arg(long)]
        measurement_std: Option<f64>,
        /// Map size x y z, m.
        #[arg(long, num_args = 3)]
        size: Option<Vec<f64>>,
    },
    /// Run the cases: all of them on a worker pool (then merge), or one by index.
    Run {
        /// Campaign folder.
        dir: PathBuf,
        /// Run only this case (exit 0 when it ran, whatever its verdict).
        #[arg(long)]
        index: Option<usize>,
        /// Workers of the local pool.
        #[arg(long, default_value_t = 2)]
        jobs: usize,
        /// First part of each case's iceoryx2 prefix (default: "camp" followed by the seed).
        #[arg(long)]
        prefix_base: Option<String>,
    },
    /// Merge the cases' results into campaign.json, campaign.csv and histogram PNGs.
    Merge {
        /// Campaign folder.
        dir: PathBuf,
    },
}

fn say(text: &str) {
    let _ = writeln!(std::io::stderr(), "{text}");
}

fn abs(p: &Path) -> PathBuf {
    std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf())
}

fn seed_of(dir: &Path) -> Result<u64> {
    let p = dir.join("generator.json");
    let text = std::fs::read_to_string(&p)
        .with_context(|| format!("read {} (run `generate` first)", p.display()))?;
    let cfg: GenConfig =
        serde_json::from_str(&text).with_context(|| format!("parse {}", p.display()))?;
    Ok(cfg.seed)
}

fn merge_and_print(root: &Path, dir: &Path) -> Result<()> {
    let s = campaign::merge::merge(root, dir)?;
    say(&format!(
        "campaign {}: {} cases, {} arrived ({:.1} %), {} with collisions, min clearance p10 {:?} m; {}/campaign.json",
        dir.display(),
        s.cases,
        s.arrived,
        100.0 * s.arrival_rate,
        s.collision_cases,
        s.clearance_m.p10,
        dir.display()
    ));
    for f in &s.failures {
        say(&format!(
            "failed case {}: {}\n  replay: {}",
            f.index, f.reasons, f.replay
        ));
    }
    Ok(())
}

fn generate(root: &Path, out: &Path, base: Option<PathBuf>, cfg: GenConfig) -> Result<()> {
    let base = base.unwrap_or_else(|| root.join("scenarios/campaign/uav_base.toml"));
    let cases = campaign::case::generate_all(out, &base, &cfg)?;
    say(&format!(
        "generated {} cases from {} into {} (cases.txt, cases.json)",
        cases.len(),
        base.display(),
        out.display()
    ));
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    let root = abs(&cli.root);
    let bin_dir = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("."));
    let tools = Tools {
        bin_dir,
        root: root.clone(),
    };
    match cli.cmd {
        Cmd::Generate {
            out,
            base,
            n,
            seed,
            boxes,
            duration_s,
            corridor_half_width,
            wind_max,
            measurement_std,
            size,
        } => {
            let d = GenConfig::default();
            let cfg = GenConfig {
                seed,
                n,
                boxes: boxes.unwrap_or(d.boxes),
                duration_s: duration_s.unwrap_or(d.duration_s),
                corridor_half_width: corridor_half_width.unwrap_or(d.corridor_half_width),
                wind_max: wind_max.unwrap_or(d.wind_max),
                measurement_std: measurement_std.unwrap_or(d.measurement_std),
                size: size.map_or(d.size, |s| [s[0], s[1], s[2]]),
                ..d
            };
            generate(&root, &out, base, cfg)
        }
        Cmd::Run {
            dir,
            index,
            jobs,
            prefix_base,
        } => {
            let dir = abs(&dir);
            let base = match prefix_base {
                Some(b) => b,
                None => format!("camp{}", seed_of(&dir)?),
            };
            match index {
                Some(i) => {
                    let o = campaign::run::run_case(&tools, &dir, &base, i)?;
                    let r = campaign::merge::case_result(&root, &dir, i);
                    say(&format!(
                        "case {i}: exit {:?} in {:.1} s, arrived {}, collisions {}, min clearance {:?} m{}",
                        o.exit_code,
                        o.wall_s,
                        r.arrived,
                        r.collisions,
                        r.min_clearance_m,
                        if r.reasons.is_empty() {
                            String::new()
                        } else {
                            format!(" ({})", r.reasons)
                        }
                    ));
                    anyhow::ensure!(
                        r.completed,
                        "case {i} left no summary (see {}/cases/{i:04}/supervise.log)",
                        dir.display()
                    );
                    Ok(())
                }
                None => {
                    let t0 = std::time::Instant::now();
                    let res = campaign::run::run_all(&tools, &dir, &base, jobs)?;
                    say(&format!(
                        "ran {} cases on {jobs} workers in {:.1} s",
                        res.len(),
                        t0.elapsed().as_secs_f64()
                    ));
                    merge_and_print(&root, &dir)
                }
            }
        }
        Cmd::Merge { dir } => merge_and_print(&root, &abs(&dir)),
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            say(&format!("tmpc-campaign: error: {e:#}"));
            ExitCode::from(2)
        }
    }
}
