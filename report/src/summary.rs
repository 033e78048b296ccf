//! `summary.json`: what a finished run achieved, computed from its records.
//!
//! Inputs (in the output dir): `trajectory.csv` (plant-sim), `controller.csv`
//! (controller telemetry) and optionally `plant_summary.json`. Safety is judged
//! against the *true* geometry ([`Safety`]), on the plant's true trajectory.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use common::msg::InputStatus;
use common::scenario::Scenario;
use common::stats::Percentiles;
use serde::Serialize;

use models::Model;

use crate::records::{CtrlRow, TrajRow, input_or_last, read_controller, read_trajectory};
use crate::safety::Safety;

/// Exit status of one process, as reported by the supervisor.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessStatus {
    /// Process name.
    pub name: String,
    /// Exit code (128 + signal when killed); null if the process never started.
    pub code: Option<i32>,
}

/// The keys of `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Scenario file.
    pub scenario: String,
    /// Published samples.
    pub steps: usize,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// Final target y_t.
    pub target: Vec<f64>,
    /// Final true output y.
    pub final_output: Vec<f64>,
    /// y − y_t at the end, per component.
    pub final_error: Vec<f64>,
    /// ‖y − y_t‖ at the end.
    pub final_error_norm: f64,
    /// y_a at the last controller step.
    pub artificial_output_final: Vec<f64>,
    /// First time ‖y − y_t‖ < 0.05 held for 2 s; null if never.
    pub arrival_time_s: Option<f64>,
    /// Samples or substeps inside a true obstacle / outside the admissible region.
    pub collisions: usize,
    /// Minimum signed clearance to the true geometry, m (null if none to check).
    pub min_clearance_m: Option<f64>,
    /// Inputs the plant did not get in time (held).
    pub deadline_misses: u64,
    /// Controller steps that used the shifted fallback plan.
    pub fallbacks: usize,
    /// Controller steps in safe_stop.
    pub safe_stops: usize,
    /// Solve time percentiles, µs (`null` without controller steps).
    pub solve_us: Option<Percentiles>,
    /// State send stamp → plant receiving the answering input, µs (`null` without inputs).
    pub loop_latency_us: Option<Percentiles>,
    /// Loop latency minus the solve time of the same step: the pure overhead of
    /// the three hops (state → controller, obstacles wait, input → plant), µs.
    pub loop_overhead_us: Option<Percentiles>,
    /// Process exit statuses.
    pub processes: Vec<ProcessStatus>,
    /// Everything went well: all processes exited 0, records complete, no collision.
    pub ok: bool,
    /// Why `ok` is false (empty when ok).
    pub reasons: Vec<String>,
}

/// The records of `name` in `out`, or none with the reason noted.
fn read_or_note<T>(
    out: &Path,
    name: &str,
    read: fn(&Path) -> Result<Vec<T>>,
    reasons: &mut Vec<String>,
) -> Vec<T> {
    match read(&out.join(name)) {
        Ok(t) => t,
        Err(e) => {
            reasons.push(format!("{name}: {e:#}"));
            Vec::new()
        }
    }
}

/// Target in force from each controller step on (set-points can change), by state seq.
fn targets_by_seq(ctrl: &[CtrlRow], ny: usize) -> BTreeMap<u64, Vec<f64>> {
    let mut target_at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for c in ctrl {
        if c.target.len() >= ny {
            target_at.insert(c.seq, c.target[..ny].to_vec());
        }
    }
    target_at
}

/// Collisions (samples and substeps with clearance < 0) and the minimum finite clearance.
fn clearances(
    model: &dyn Model,
    safety: &Safety,
    traj: &[TrajRow],
    last_u: &mut Vec<f64>,
) -> (usize, f64) {
    let mut collisions = 0;
    let mut min_clear = f64::INFINITY;
    let mut y = vec![0.0; model.ny()];
    for r in traj {
        if r.x.len() != model.nx() || r.u.len() != model.nu() {
            continue;
        }
        model.output(&r.x, &input_or_last(&r.u, last_u), &mut y);
        let c = safety.clearance(&r.x, &y);
        if c.is_finite() {
            min_clear = min_clear.min(c);
            if c < 0.0 {
                collisions += 1;
            }
        }
    }
    (collisions, min_clear)
}

/// Arrival (the first time ‖y − y_t‖ < 0.05 held for 2 s) and the final output.
fn arrival(
    model: &dyn Model,
    samples: &[&TrajRow],
    target_at: &BTreeMap<u64, Vec<f64>>,
    default_target: &[f64],
    last_u: &mut Vec<f64>,
) -> (Option<f64>, Vec<f64>) {
    let ny = model.ny();
    let mut y = vec![0.0; ny];
    let mut arrival = None;
    let mut since: Option<f64> = None;
    let mut final_output = vec![f64::NAN; ny];
    for r in samples {
        if r.x.len() != model.nx() || r.u.len() != model.nu() {
            continue;
        }
        model.output(&r.x, &input_or_last(&r.u, last_u), &mut y);
        final_output.copy_from_slice(&y);
        let yt = target_at
            .range(..=r.seq)
            .next_back()
            .map(|(_, v)| v.clone())
            .unwrap_or_else(|| default_target.to_vec());
        let e = y
            .iter()
            .zip(&yt)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        if e < 0.05 {
            let t0 = *since.get_or_insert(r.t);
            if arrival.is_none() && r.t - t0 >= 2.0 - 1e-9 {
                arrival = Some(t0);
            }
        } else {
            since = None;
        }
    }
    (arrival, final_output)
}

/// Loop latency minus the solve time of the step it answered, per sample, µs.
fn loop_overhead(traj: &[TrajRow], ctrl: &[CtrlRow]) -> Vec<f64> {
    let solve_by_seq: BTreeMap<u64, f64> = ctrl.iter().map(|c| (c.seq, c.solve_us)).collect();
    traj.iter()
        .filter(|r| r.sample)
        .filter_map(|r| {
            let l = r.latency_us?;
            let s = solve_by_seq.get(&r.input_seq?)?;
            Some(l - s)
        })
        .collect()
}

/// Computes the summary of a run in `out`.
pub fn summarize(s: &Scenario, out: &Path, procs: &[ProcessStatus]) -> Result<Summary> {
    let mut reasons = Vec::new();
    let traj = read_or_note(out, "trajectory.csv", read_trajectory, &mut reasons);
    let ctrl = read_or_note(out, "controller.csv", read_controller, &mut reasons);
    let model = models::build_model(&s.plant, false)?;
    let ny = model.ny();
    let safety = Safety::from_scenario(s)?;
    let mut last_u: Vec<f64> = Vec::new();
    let samples: Vec<&TrajRow> = traj.iter().filter(|r| r.sample).collect();
    let target_at = targets_by_seq(&ctrl, ny);
    let final_target = target_at
        .values()
        .next_back()
        .cloned()
        .unwrap_or_else(|| s.controller.target.clone());
    let (collisions, min_clear) = clearances(model.as_ref(), &safety, &traj, &mut last_u);
    if collisions > 0 {
        reasons.push(format!("{collisions} samples/substeps in collision"));
    }
    let (arrival, final_output) = arrival(
        model.as_ref(),
        &samples,
        &target_at,
        &s.controller.target,
        &mut last_u,
    );
    let final_error: Vec<f64> = final_output
        .iter()
        .zip(&final_target)
        .map(|(a, b)| a - b)
        .collect();
    let final_error_norm = final_error.iter().map(|e| e * e).sum::<f64>().sqrt();
    let plant_summary: serde_json::Value = std::fs::read_to_string(out.join("plant_summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    let deadline_misses = plant_summary["misses"].as_u64().unwrap_or(0);
    let count_status = |st: InputStatus| ctrl.iter().filter(|c| c.status == st.name()).count();
    let solve: Vec<f64> = ctrl.iter().map(|c| c.solve_us).collect();
    let lat: Vec<f64> = traj.iter().filter_map(|r| r.latency_us).collect();
    for p in procs {
        match p.code {
            Some(0) => {}
            Some(c) => reasons.push(format!("process {} exited with code {c}", p.name)),
            None => reasons.push(format!("process {} never started", p.name)),
        }
    }
    if samples.is_empty() {
        reasons.push("no samples recorded".into());
    }
    let sim_time_s = samples.last().map_or(0.0, |r| r.t);
    if sim_time_s + 1e-9 < s.run.duration_s && reasons.is_empty() {
        reasons.push(format!(
            "run ended at {sim_time_s} s before its duration {} s",
            s.run.duration_s
        ));
    }
    Ok(Summary {
        scenario: s.source.display().to_string(),
        steps: samples.len(),
        sim_time_s,
        target: final_target,
        final_output,
        final_error,
        final_error_norm,
        artificial_output_final: ctrl.last().map(|c| c.y_a.clone()).unwrap_or_default(),
        arrival_time_s: arrival,
        collisions,
        min_clearance_m: min_clear.is_finite().then_some(min_clear),
        deadline_misses,
        fallbacks: count_status(InputStatus::DeadlineFallback),
        safe_stops: count_status(InputStatus::SafeStop),
        solve_us: Percentiles::of(&solve),
        loop_latency_us: Percentiles::of(&lat),
        loop_overhead_us: Percentiles::of(&loop_overhead(&traj, &ctrl)),
        processes: procs.to_vec(),
        ok: reasons.is_empty(),
        reasons,
    })
}
