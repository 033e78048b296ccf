//! Running cases: one by index (what a scheduler's array task calls), or all of them
//! through a local worker pool.
//!
//! Each case runs `tmpc-supervise` on its folder's `scenario.toml` with `--out
//! cases/NNNN/run` and a prefix `<base>/<index>/<pid>` (base `camp<seed>` unless given):
//! the index separates the
//! cases of one campaign, the pid separates two processes running the same case (a
//! retry beside a straggler) or two campaigns with the same seed on one host. The
//! outcome (exit status, wall time, the command) goes to `cases/NNNN/outcome.json`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::case::{case_dir, read_cases};

/// Where the binaries and the repository are.
#[derive(Debug, Clone)]
pub struct Tools {
    /// Folder of `tmpc-supervise` (and the process binaries).
    pub bin_dir: PathBuf,
    /// Repository root (`--root` of the supervisor; where `scripts/` lives).
    pub root: PathBuf,
}

/// `cases/NNNN/outcome.json`: how the case's run ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// Case index.
    pub index: usize,
    /// Exit status of `tmpc-supervise` (0 ok, 1 not ok, 2 bad scenario, null: killed).
    pub exit_code: Option<i32>,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// The iceoryx2 prefix used.
    pub prefix: String,
}

/// The command that replays case `index` exactly (same folder, same scenario, same seed).
pub fn replay_command(root: &Path, campaign: &Path, index: usize) -> String {
    format!(
        "{}/scripts/campaign.sh run {} --index {index}",
        root.display(),
        campaign.display()
    )
}

/// Runs case `index` of `campaign` and writes its `outcome.json`.
pub fn run_case(
    tools: &Tools,
    campaign: &Path,
    prefix_base: &str,
    index: usize,
) -> Result<Outcome> {
    let dir = case_dir(campaign, index);
    let scenario = dir.join("scenario.toml");
    if !scenario.is_file() {
        bail!(
            "--index {index}: no case {} (the campaign has fewer cases?)",
            scenario.display()
        );
    }
    let out = dir.join("run");
    if out.exists() {
        std::fs::remove_dir_all(&out).with_context(|| format!("clear {}", out.display()))?;
    }
    let prefix = format!("{prefix_base}/{index}/{}", std::process::id());
    let sup = tools.bin_dir.join("tmpc-supervise");
    let log = std::fs::File::create(dir.join("supervise.log"))
        .with_context(|| format!("create {}/supervise.log", dir.display()))?;
    let t0 = Instant::now();
    let status = Command::new(&sup)
        .arg(&scenario)
        .arg("--out")
        .arg(&out)
        .arg("--prefix")
        .arg(&prefix)
        .arg("--quiet")
        .arg("--root")
        .arg(&tools.root)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .status()
        .with_context(|| format!("start {}", sup.display()))?;
    let outcome = Outcome {
        index,
        exit_code: status.code(),
        wall_s: t0.elapsed().as_secs_f64(),
        prefix,
    };
    let p = dir.join("outcome.json");
    std::fs::write(&p, serde_json::to_string_pretty(&outcome)?)
        .with_context(|| format!("write {}", p.display()))?;
    Ok(outcome)
}

/// Runs every case of `campaign` on `jobs` workers; prints one line per finished case.
/// Returns each case's outcome (or why it could not run) in index order.
pub fn run_all(
    tools: &Tools,
    campaign: &Path,
    prefix_base: &str,
    jobs: usize,
) -> Result<Vec<(usize, Result<Outcome>)>> {
    let cases = read_cases(campaign)?;
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<(usize, Result<Outcome>)>> = Mutex::new(Vec::new());
    std::thread::scope(|sc| {
        for _ in 0..jobs.clamp(1, 64) {
            sc.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(c) = cases.get(k) else { break };
                    let r = run_case(tools, campaign, prefix_base, c.index);
                    let line = match &r {
                        Ok(o) => format!(
                            "case {:>4}: exit {:?} in {:.1} s",
                            o.index, o.exit_code, o.wall_s
                        ),
                        Err(e) => format!("case {:>4}: error: {e:#}", c.index),
                    };
                    let _ = writeln!(std::io::stderr(), "{line}");
                    if let Ok(mut v) = results.lock() {
                        v.push((c.index, r));
                    }
                }
            });
        }
    });
    let mut v = results.into_inner().unwrap_or_default();
    v.sort_by_key(|(i, _)| *i);
    Ok(v)
}
