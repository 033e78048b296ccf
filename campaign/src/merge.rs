//! Merging the cases' results into `campaign.json`, `campaign.csv` and the histograms.
//!
//! Each case contributes its run's `summary.json` (written by the supervisor's report),
//! its `outcome.json` (exit status and wall time, when `run` made it) and its
//! `mission.json`. A case without a readable summary counts as failed ("no summary"),
//! so a case that never ran on a scheduler shows up instead of vanishing. A case fails
//! when it has no summary, is not `ok`, did not arrive or collided; every failed case is
//! listed with the command that replays it.

use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;
use serde_json::Value;

use crate::case::{case_dir, read_cases};
use crate::generator::Mission;
use crate::run::replay_command;

/// One row of `campaign.csv`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CaseResult {
    /// Case index.
    pub index: usize,
    /// Boxes in the map.
    pub boxes: usize,
    /// Straight-line start–target distance, m.
    pub distance_m: f64,
    /// Wind force magnitude, N.
    pub wind_n: f64,
    /// Exit status of the supervisor, if `run` recorded one.
    pub exit_code: Option<i32>,
    /// A readable `summary.json` exists.
    pub completed: bool,
    /// The summary's verdict.
    pub ok: bool,
    /// The target was reached and held.
    pub arrived: bool,
    /// Arrival time, s.
    pub arrival_time_s: Option<f64>,
    /// Samples or substeps in collision (out of bounds included).
    pub collisions: u64,
    /// Samples or substeps out of bounds.
    pub out_of_bounds: u64,
    /// Minimum clearance to the true boxes, m.
    pub min_clearance_m: Option<f64>,
    /// Median solve time, µs.
    pub solve_p50_us: Option<f64>,
    /// 99th-percentile solve time, µs.
    pub solve_p99_us: Option<f64>,
    /// Longest solve, µs.
    pub solve_max_us: Option<f64>,
    /// Steps on the shifted fallback plan.
    pub fallbacks: u64,
    /// Steps in safe stop.
    pub safe_stops: u64,
    /// Inputs the plant did not get in time.
    pub deadline_misses: u64,
    /// Wall time of the run, s.
    pub wall_s: Option<f64>,
    /// No summary, not ok, not arrived or a collision.
    pub failed: bool,
    /// The summary's reasons (or why there is none), `; `-separated.
    pub reasons: String,
    /// The command that replays this case.
    pub replay: String,
}

/// Nearest-rank distribution of a sample.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Dist {
    /// Sample size.
    pub n: usize,
    /// Smallest value.
    pub min: Option<f64>,
    /// 10th percentile.
    pub p10: Option<f64>,
    /// Median.
    pub p50: Option<f64>,
    /// 90th percentile.
    pub p90: Option<f64>,
    /// Largest value.
    pub max: Option<f64>,
    /// Mean.
    pub mean: Option<f64>,
}

impl Dist {
    /// The distribution of the finite values in `v`.
    pub fn of(v: impl IntoIterator<Item = f64>) -> Dist {
        let mut s: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
        s.sort_by(f64::total_cmp);
        let n = s.len();
        if n == 0 {
            return Dist::default();
        }
        let q = |p: f64| Some(s[((p * n as f64).ceil() as usize).clamp(1, n) - 1]);
        Dist {
            n,
            min: Some(s[0]),
            p10: q(0.10),
            p50: q(0.50),
            p90: q(0.90),
            max: Some(s[n - 1]),
            mean: Some(s.iter().sum::<f64>() / n as f64),
        }
    }
}

/// A failed case in `campaign.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Failure {
    /// Case index.
    pub index: usize,
    /// Why it failed.
    pub reasons: String,
    /// The command that replays it.
    pub replay: String,
}

/// `campaign.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CampaignSummary {
    /// Cases in the case list.
    pub cases: usize,
    /// Cases with a readable summary.
    pub completed: usize,
    /// Cases that arrived.
    pub arrived: usize,
    /// `arrived / cases`.
    pub arrival_rate: f64,
    /// Cases with at least one collision.
    pub collision_cases: usize,
    /// Collision samples over all cases.
    pub collision_samples: u64,
    /// Cases that left the map's bounds.
    pub out_of_bounds_cases: usize,
    /// Minimum clearance per case, m.
    pub clearance_m: Dist,
    /// Arrival time per arrived case, s.
    pub arrival_time_s: Dist,
    /// Solve-time p99 per case, µs.
    pub solve_p99_us: Dist,
    /// Longest solve over all cases, µs.
    pub solve_max_us: Option<f64>,
    /// Steps on a fallback plan or in safe stop, over all cases.
    pub fallback_steps: u64,
    /// Wall time per case, s.
    pub wall_s: Dist,
    /// The failed cases with their replay commands.
    pub failures: Vec<Failure>,
}

fn num(v: &Value, path: &[&str]) -> Option<f64> {
    path.iter().try_fold(v, |v, k| v.get(k))?.as_f64()
}

fn count(v: &Value, key: &str) -> u64 {
    v.get(key).and_then(Value::as_u64).unwrap_or(0)
}

fn read_json(p: &Path) -> Option<Value> {
    serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok()
}

/// The result of case `index` from its folder.
pub fn case_result(root: &Path, campaign: &Path, index: usize) -> CaseResult {
    let dir = case_dir(campaign, index);
    let mut r = CaseResult {
        index,
        replay: replay_command(root, campaign, index),
        ..CaseResult::default()
    };
    if let Some(m) = std::fs::read_to_string(dir.join("mission.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Mission>(&t).ok())
    {
        r.boxes = m.map.obstacles.len();
        r.distance_m = (0..3)
            .map(|d| (m.target[d] - m.start[d]).powi(2))
            .sum::<f64>()
            .sqrt();
        r.wind_n = m.wind.iter().map(|w| w * w).sum::<f64>().sqrt();
    }
    if let Some(o) = read_json(&dir.join("outcome.json")) {
        r.exit_code = o.get("exit_code").and_then(Value::as_i64).map(|c| c as i32);
        r.wall_s = num(&o, &["wall_s"]);
    }
    let Some(s) = read_json(&dir.join("run").join("summary.json")) else {
        r.failed = true;
        r.reasons = "no summary (the case did not run or its report failed)".into();
        return r;
    };
    r.completed = true;
    r.ok = s.get("ok").and_then(Value::as_bool).unwrap_or(false);
    r.arrived = s.get("arrived").and_then(Value::as_bool).unwrap_or(false);
    r.arrival_time_s = num(&s, &["arrival_time_s"]);
    r.collisions = count(&s, "collisions");
    r.out_of_bounds = count(&s, "out_of_bounds");
    r.min_clearance_m = num(&s, &["min_clearance_m"]);
    r.solve_p50_us = num(&s, &["solve_us", "p50"]);
    r.solve_p99_us = num(&s, &["solve_us", "p99"]);
    r.solve_max_us = num(&s, &["solve_us", "max"]);
    r.fallbacks = count(&s, "fallbacks");
    r.safe_stops = count(&s, "safe_stops");
    r.deadline_misses = count(&s, "deadline_misses");
    r.failed = !r.ok || !r.arrived || r.collisions > 0;
    let reasons: Vec<&str> = s
        .get("reasons")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    r.reasons = reasons.join("; ");
    r
}

/// Aggregates the rows.
pub fn summarize(rows: &[CaseResult]) -> CampaignSummary {
    let n = rows.len();
    let arrived = rows.iter().filter(|r| r.arrived).count();
    CampaignSummary {
        cases: n,
        completed: rows.iter().filter(|r| r.completed).count(),
        arrived,
        arrival_rate: if n > 0 {
            arrived as f64 / n as f64
        } else {
            0.0
        },
        collision_cases: rows.iter().filter(|r| r.collisions > 0).count(),
        collision_samples: rows.iter().map(|r| r.collisions).sum(),
        out_of_bounds_cases: rows.iter().filter(|r| r.out_of_bounds > 0).count(),
        clearance_m: Dist::of(rows.iter().filter_map(|r| r.min_clearance_m)),
        arrival_time_s: Dist::of(rows.iter().filter_map(|r| r.arrival_time_s)),
        solve_p99_us: Dist::of(rows.iter().filter_map(|r| r.solve_p99_us)),
        solve_max_us: Dist::of(rows.iter().filter_map(|r| r.solve_max_us)).max,
        fallback_steps: rows.iter().map(|r| r.fallbacks + r.safe_stops).sum(),
        wall_s: Dist::of(rows.iter().filter_map(|r| r.wall_s)),
        failures: rows
            .iter()
            .filter(|r| r.failed)
            .map(|r| Failure {
                index: r.index,
                reasons: r.reasons.clone(),
                replay: r.replay.clone(),
            })
            .collect(),
    }
}

/// Merges every case of `campaign`: writes `campaign.json`, `campaign.csv` and the
/// histogram PNGs into the campaign folder; returns the summary.
pub fn merge(root: &Path, campaign: &Path) -> Result<CampaignSummary> {
    let cases = read_cases(campaign)?;
    let rows: Vec<CaseResult> = cases
        .iter()
        .map(|c| case_result(root, campaign, c.index))
        .collect();
    let summary = summarize(&rows);
    let p = campaign.join("campaign.json");
    std::fs::write(&p, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("write {}", p.display()))?;
    let p = campaign.join("campaign.csv");
    let mut w = csv::Writer::from_path(&p).with_context(|| format!("write {}", p.display()))?;
    for r in &rows {
        w.serialize(r)
            .with_context(|| format!("write {}", p.display()))?;
    }
    w.flush()
        .with_context(|| format!("write {}", p.display()))?;
    crate::plots::write_histograms(campaign, &rows)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dist_uses_nearest_rank_and_skips_non_finite() {
        let d = Dist::of((1..=10).map(f64::from).chain([f64::NAN]));
        assert_eq!(d.n, 10);
        assert_eq!(
            (d.min, d.p10, d.p50, d.p90, d.max),
            (Some(1.0), Some(1.0), Some(5.0), Some(9.0), Some(10.0))
        );
        assert_eq!(d.mean, Some(5.5));
        assert_eq!(Dist::of([]), Dist::default());
    }
}
