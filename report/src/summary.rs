//! `summary.json`: what a finished run achieved, computed from its records.
//!
//! Inputs (in the output dir): `trajectory.csv` (plant-sim), `controller.csv`
//! (controller telemetry), `plant_summary.json` and, when present,
//! `controller_summary.json`. Safety is judged against the *true* geometry ([`Safety`]),
//! on the plant's true trajectory, every sample and substep.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use common::msg::InputStatus;
use common::scenario::Scenario;
use common::stats::Percentiles;
use serde::Serialize;

use models::Model;

use crate::records::{CtrlRow, Targets, TrajRow, input_or_last, read_controller, read_trajectory};
use crate::safety::Safety;

/// Exit status of one process, as reported by the supervisor (`--process NAME=CODE`,
/// `NAME#N=CODE` for the N-th failed instance before a restart, `NAME=never_started`).
#[derive(Debug, Clone, Serialize)]
pub struct ProcessStatus {
    /// Process name (`NAME#N` for a restarted instance).
    pub name: String,
    /// Exit code (128 + signal when killed); `null` when it never started.
    pub code: Option<i32>,
    /// The process was started.
    pub started: bool,
}

impl ProcessStatus {
    /// Parses `NAME=CODE` or `NAME=never_started`.
    pub fn parse(s: &str) -> Result<ProcessStatus, String> {
        let (name, code) = s
            .split_once('=')
            .filter(|(n, _)| !n.is_empty())
            .ok_or_else(|| format!("expected NAME=CODE or NAME=never_started, got `{s}`"))?;
        let code =
            match code {
                "never_started" => None,
                c => Some(c.parse().map_err(|_| {
                    format!("bad exit code in `{s}` (an integer or `never_started`)")
                })?),
            };
        Ok(ProcessStatus {
            name: name.to_string(),
            started: code.is_some(),
            code,
        })
    }

    /// An instance that failed and was restarted (`NAME#N`).
    pub fn is_restart(&self) -> bool {
        self.name.contains('#')
    }
}

/// Inputs rejected where they entered, by kind (`controller_summary.json`
/// `rejected_*`, `plant_summary.json` `rejections`).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Rejections {
    /// States the controller rejected.
    pub states: u64,
    /// Obstacle sets the controller rejected.
    pub obstacles: u64,
    /// Set-points the controller rejected.
    pub setpoints: u64,
    /// Inputs the plant rejected (and replaced by the last good one).
    pub inputs: u64,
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
    /// The target was reached and held (`arrival_time_s` is set).
    pub arrived: bool,
    /// Samples or substeps inside a true obstacle, outside the plate, or out of bounds.
    pub collisions: usize,
    /// Samples or substeps outside the map's bounds (walls, ceiling, below the floor) or
    /// with a non-finite state; included in `collisions`.
    pub out_of_bounds: usize,
    /// Minimum signed clearance to the true geometry, m (null if none to check).
    pub min_clearance_m: Option<f64>,
    /// Inputs the plant did not get in time (held).
    pub deadline_misses: u64,
    /// Controller steps that used the shifted fallback plan.
    pub fallbacks: usize,
    /// Controller steps in safe_stop.
    pub safe_stops: usize,
    /// Plant samples that held the safe input (controller lost or repeated misses).
    pub safe_holds: u64,
    /// Rejected inputs, by kind.
    pub rejections: Rejections,
    /// Process instances that failed and were restarted.
    pub restarts: usize,
    /// Solve time percentiles, µs (`null` without controller steps).
    pub solve_us: Option<Percentiles>,
    /// State send stamp → plant receiving the answering input, µs (`null` without inputs).
    pub loop_latency_us: Option<Percentiles>,
    /// Loop latency minus the solve time of the same step: the pure overhead of
    /// the three hops (state → controller, obstacles wait, input → plant), µs.
    pub loop_overhead_us: Option<Percentiles>,
    /// Process exit statuses.
    pub processes: Vec<ProcessStatus>,
    /// No collision and nothing out of bounds.
    pub safe: bool,
    /// Every process started and exited 0, the records are complete to the scenario's
    /// duration, no input was missed, the run was safe, and (with `run.expect_arrival`)
    /// the target was reached.
    pub ok: bool,
    /// Every failed condition of `ok`, then every non-zero counter beside it (fallbacks,
    /// safe stops, safe holds, rejections, restarts) and an unreached target: may be
    /// non-empty when `ok` is true.
    pub reasons: Vec<String>,
}

/// The CSV records of a run, read once for the summary and the pictures.
#[derive(Debug, Clone, Default)]
pub struct Records {
    /// `trajectory.csv` (empty if unreadable).
    pub traj: Vec<TrajRow>,
    /// `controller.csv` (empty if unreadable).
    pub ctrl: Vec<CtrlRow>,
    /// Why a file could not be read (a failed condition of `ok`).
    pub errors: Vec<String>,
}

impl Records {
    /// Reads `trajectory.csv` and `controller.csv` from `out`.
    pub fn read(out: &Path) -> Records {
        let mut errors = Vec::new();
        let traj = read_or_note(out, "trajectory.csv", read_trajectory, &mut errors);
        let ctrl = read_or_note(out, "controller.csv", read_controller, &mut errors);
        Records { traj, ctrl, errors }
    }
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

/// What the true trajectory did against the true geometry.
struct Clearance {
    /// Rows in an obstacle, off the plate or out of bounds.
    collisions: usize,
    /// Rows out of the map's bounds or with a non-finite state.
    out_of_bounds: usize,
    /// Smallest finite clearance (obstacles, plate; the bounds only once crossed).
    min: f64,
}

/// Collisions and the minimum clearance over every sample and substep.
fn clearances(
    model: &dyn Model,
    safety: &Safety,
    traj: &[TrajRow],
    last_u: &mut Vec<f64>,
) -> Clearance {
    let mut c = Clearance {
        collisions: 0,
        out_of_bounds: 0,
        min: f64::INFINITY,
    };
    let mut y = vec![0.0; model.ny()];
    for r in traj {
        if r.x.len() != model.nx() || r.u.len() != model.nu() {
            continue;
        }
        if r.x.iter().any(|v| !v.is_finite()) {
            // A diverged state is nowhere inside the admissible region.
            c.out_of_bounds += 1;
            c.collisions += 1;
            continue;
        }
        model.output(&r.x, &input_or_last(&r.u, last_u), &mut y);
        let geo = safety.clearance(&r.x, &y);
        let bounds = safety.bounds_clearance(&r.x);
        if bounds < 0.0 {
            c.out_of_bounds += 1;
        }
        if geo < 0.0 || bounds < 0.0 {
            c.collisions += 1;
        }
        for v in [geo, bounds] {
            if v.is_finite() {
                c.min = c.min.min(v);
            }
        }
    }
    c
}

/// Arrival (the first time ‖y − y_t‖ < 0.05 held for 2 s) and the final output.
fn arrival(
    model: &dyn Model,
    samples: &[&TrajRow],
    targets: &Targets,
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
        let yt = targets.at(r.seq).unwrap_or(default_target);
        let e = y
            .iter()
            .zip(yt)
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

/// A JSON document of the run (`null` with the reason noted if missing or unreadable).
fn read_json(out: &Path, name: &str) -> Result<serde_json::Value, String> {
    let text = std::fs::read_to_string(out.join(name)).map_err(|e| format!("{name}: {e}"))?;
    serde_json::from_str(&text).map_err(|e| format!("{name}: {e}"))
}

/// The failed conditions about the processes.
fn process_reasons(procs: &[ProcessStatus], reasons: &mut Vec<String>) {
    for p in procs {
        match p.code {
            None => reasons.push(format!("{} never started", p.name)),
            Some(0) => {}
            Some(c) => reasons.push(format!("process {} exited with code {c}", p.name)),
        }
    }
}

/// The counters beside `ok`, one reason each when non-zero.
fn counter_notes(s: &Summary) -> Vec<String> {
    let r = &s.rejections;
    [
        (s.fallbacks as u64, "deadline fallbacks (controller steps)"),
        (s.safe_stops as u64, "safe stops (controller steps)"),
        (s.safe_holds, "safe-input holds (plant samples)"),
        (r.states, "rejected states (controller)"),
        (r.obstacles, "rejected obstacle sets (controller)"),
        (r.setpoints, "rejected set-points (controller)"),
        (r.inputs, "rejected inputs (plant)"),
        (s.restarts as u64, "restarts"),
    ]
    .into_iter()
    .filter(|(n, _)| *n > 0)
    .map(|(n, what)| format!("{n} {what}"))
    .collect()
}

/// Computes the summary of a run in `out`. The rule of `ok` is on [`Summary::ok`].
pub fn summarize(s: &Scenario, out: &Path, procs: &[ProcessStatus]) -> Result<Summary> {
    summarize_records(s, out, procs, &Records::read(out))
}

/// [`summarize`] on records already read; `out` holds the JSON summaries of the processes.
pub fn summarize_records(
    s: &Scenario,
    out: &Path,
    procs: &[ProcessStatus],
    rec: &Records,
) -> Result<Summary> {
    let mut reasons = Vec::new();
    process_reasons(procs, &mut reasons);
    reasons.extend(rec.errors.iter().cloned());
    let (traj, ctrl) = (&rec.traj, &rec.ctrl);
    let model = models::build_model(&s.plant, false)?;
    let safety = Safety::from_scenario(s)?;
    let mut last_u: Vec<f64> = Vec::new();
    let samples: Vec<&TrajRow> = traj.iter().filter(|r| r.sample).collect();
    let targets = Targets::new(ctrl, model.ny());
    let final_target = targets
        .last()
        .map_or_else(|| s.controller.target.clone(), <[f64]>::to_vec);
    let clear = clearances(model.as_ref(), &safety, traj, &mut last_u);
    let (arrival, final_output) = arrival(
        model.as_ref(),
        &samples,
        &targets,
        &s.controller.target,
        &mut last_u,
    );
    let final_error: Vec<f64> = final_output
        .iter()
        .zip(&final_target)
        .map(|(a, b)| a - b)
        .collect();
    let final_error_norm = final_error.iter().map(|e| e * e).sum::<f64>().sqrt();
    // A missing controller summary (a custom or killed controller) leaves its counters 0.
    let ctrl_summary = read_json(out, "controller_summary.json").unwrap_or_default();
    let count = |v: &serde_json::Value, k: &str| v[k].as_u64().unwrap_or(0);
    let count_status = |st: InputStatus| ctrl.iter().filter(|c| c.status == st.name()).count();
    let solve: Vec<f64> = ctrl.iter().map(|c| c.solve_us).collect();
    let lat: Vec<f64> = traj.iter().filter_map(|r| r.latency_us).collect();
    if samples.is_empty() {
        reasons.push("no samples recorded".into());
    }
    let sim_time_s = samples.last().map_or(0.0, |r| r.t);
    if sim_time_s + 1e-9 < s.run.duration_s {
        reasons.push(format!(
            "run ended at {sim_time_s} s before its duration {} s",
            s.run.duration_s
        ));
    }
    let plant = read_json(out, "plant_summary.json").unwrap_or_else(|e| {
        reasons.push(format!("{e} (deadline misses unknown)"));
        serde_json::Value::Null
    });
    let deadline_misses = count(&plant, "misses");
    if deadline_misses > 0 {
        reasons.push(format!(
            "{deadline_misses} deadline misses (plant held an input)"
        ));
    }
    if clear.collisions > 0 {
        reasons.push(format!(
            "{} samples/substeps in collision",
            clear.collisions
        ));
    }
    if clear.out_of_bounds > 0 {
        reasons.push(format!(
            "{} samples/substeps out of bounds (outside the map, below its floor, or not finite)",
            clear.out_of_bounds
        ));
    }
    let arrived = arrival.is_some();
    if !arrived && s.run.expect_arrival {
        reasons.push("target not reached (arrived: false; run.expect_arrival is set)".into());
    }
    // Everything up to here is a failed condition of `ok`; what follows is counted beside it.
    let ok = reasons.is_empty();
    let mut summary = Summary {
        scenario: s.source.display().to_string(),
        steps: samples.len(),
        sim_time_s,
        target: final_target,
        final_output,
        final_error,
        final_error_norm,
        artificial_output_final: ctrl.last().map(|c| c.y_a.clone()).unwrap_or_default(),
        arrival_time_s: arrival,
        arrived,
        collisions: clear.collisions,
        out_of_bounds: clear.out_of_bounds,
        min_clearance_m: clear.min.is_finite().then_some(clear.min),
        deadline_misses,
        fallbacks: count_status(InputStatus::DeadlineFallback),
        safe_stops: count_status(InputStatus::SafeStop),
        safe_holds: count(&plant, "safe_holds"),
        rejections: Rejections {
            states: count(&ctrl_summary, "rejected_states"),
            obstacles: count(&ctrl_summary, "rejected_obstacles"),
            setpoints: count(&ctrl_summary, "rejected_setpoints"),
            inputs: count(&plant, "rejections"),
        },
        restarts: procs.iter().filter(|p| p.is_restart()).count(),
        solve_us: Percentiles::of(&solve),
        loop_latency_us: Percentiles::of(&lat),
        loop_overhead_us: Percentiles::of(&loop_overhead(traj, ctrl)),
        processes: procs.to_vec(),
        safe: clear.collisions == 0 && clear.out_of_bounds == 0,
        ok,
        reasons,
    };
    let notes = counter_notes(&summary);
    summary.reasons.extend(notes);
    if !arrived && !s.run.expect_arrival {
        summary
            .reasons
            .push("target not reached (arrived: false)".into());
    }
    Ok(summary)
}
