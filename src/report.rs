//! Run reports: `summary.json` and the pictures, computed from the records a run leaves.
//!
//! Inputs (in the output dir): `trajectory.csv` (plant-sim), `controller.csv`
//! (controller telemetry), optionally `obstacles.csv` (lidar-sim) and
//! `plant_summary.json`. Safety is judged against the *true* geometry: the
//! map's boxes for the UAV (every sample and every RK4 substep), and the true
//! plate Y1∪Y2 (margin 0) for `keep_in_ellipses` regions.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use common::scenario::{Region, Scenario};
use common::{Map, msg::InputStatus};
use serde::Serialize;

/// One row of `trajectory.csv`.
#[derive(Debug, Clone)]
pub struct TrajRow {
    /// Simulation time, s.
    pub t: f64,
    /// `true` for published samples, `false` for RK4 substeps.
    pub sample: bool,
    /// State sequence number.
    pub seq: u64,
    /// True state.
    pub x: Vec<f64>,
    /// Applied input.
    pub u: Vec<f64>,
    /// Flag bitmask (see the plant protocol).
    pub flags: u32,
    /// Loop latency of the input applied from this sample, µs.
    pub latency_us: Option<f64>,
    /// Sequence number of the state the applied input answered.
    pub input_seq: Option<u64>,
}

/// One row of `controller.csv`.
#[derive(Debug, Clone, Default)]
pub struct CtrlRow {
    /// State sequence number answered.
    pub seq: u64,
    /// Simulation time of that state, s.
    pub t: f64,
    /// Status name.
    pub status: String,
    /// Solve time, µs.
    pub solve_us: f64,
    /// Obstacles used.
    pub n_obstacles: u32,
    /// Artificial output y_a.
    pub y_a: Vec<f64>,
    /// Target in force.
    pub target: Vec<f64>,
}

fn col_index(headers: &csv::StringRecord, name: &str) -> Option<usize> {
    headers.iter().position(|h| h == name)
}

fn prefixed(headers: &csv::StringRecord, prefix: &str) -> Vec<usize> {
    let mut v: Vec<(usize, usize)> = headers
        .iter()
        .enumerate()
        .filter_map(|(i, h)| {
            h.strip_prefix(prefix)
                .and_then(|n| n.parse::<usize>().ok())
                .map(|n| (n, i))
        })
        .collect();
    v.sort();
    v.into_iter().map(|(_, i)| i).collect()
}

fn num(rec: &csv::StringRecord, i: usize) -> f64 {
    rec.get(i)
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(f64::NAN)
}

/// Reads `trajectory.csv`.
pub fn read_trajectory(path: &Path) -> Result<Vec<TrajRow>> {
    let mut rd = csv::ReaderBuilder::new()
        .flexible(true)
        .from_path(path)
        .with_context(|| format!("open {}", path.display()))?;
    let h = rd.headers()?.clone();
    let (Some(it), Some(ik), Some(is)) = (
        col_index(&h, "t"),
        col_index(&h, "kind"),
        col_index(&h, "seq"),
    ) else {
        bail!("{}: header must have t, kind, seq", path.display());
    };
    let ix = prefixed(&h, "x");
    let iu = prefixed(&h, "u");
    let ifl = col_index(&h, "flags");
    let ilat = col_index(&h, "latency_us");
    let iis = col_index(&h, "input_seq");
    let mut rows = Vec::new();
    for rec in rd.records() {
        let Ok(rec) = rec else { break }; // a torn last line after a crash
        let t = num(&rec, it);
        if !t.is_finite() {
            continue;
        }
        rows.push(TrajRow {
            t,
            sample: rec.get(ik) == Some("sample"),
            seq: num(&rec, is) as u64,
            x: ix.iter().map(|&i| num(&rec, i)).collect(),
            u: iu.iter().map(|&i| num(&rec, i)).collect(),
            flags: ifl.map_or(0, |i| num(&rec, i) as u32),
            latency_us: ilat.map(|i| num(&rec, i)).filter(|v| v.is_finite()),
            input_seq: iis
                .map(|i| num(&rec, i))
                .filter(|v| v.is_finite())
                .map(|v| v as u64),
        });
    }
    Ok(rows)
}

/// Reads `controller.csv`.
pub fn read_controller(path: &Path) -> Result<Vec<CtrlRow>> {
    let mut rd = csv::ReaderBuilder::new()
        .flexible(true)
        .from_path(path)
        .with_context(|| format!("open {}", path.display()))?;
    let h = rd.headers()?.clone();
    let get = |n: &str| col_index(&h, n);
    let ia = prefixed(&h, "y_a");
    let itg = prefixed(&h, "target");
    let mut rows = Vec::new();
    for rec in rd.records() {
        let Ok(rec) = rec else { break };
        rows.push(CtrlRow {
            seq: get("seq").map_or(0, |i| num(&rec, i) as u64),
            t: get("t").map_or(f64::NAN, |i| num(&rec, i)),
            status: get("status")
                .and_then(|i| rec.get(i))
                .unwrap_or("")
                .to_string(),
            solve_us: get("solve_us").map_or(f64::NAN, |i| num(&rec, i)),
            n_obstacles: get("n_obstacles").map_or(0, |i| num(&rec, i) as u32),
            y_a: ia.iter().map(|&i| num(&rec, i)).collect(),
            target: itg.iter().map(|&i| num(&rec, i)).collect(),
        });
    }
    Ok(rows)
}

/// The applied input of a row, or the last finite one when the row has none (the
/// final state is recorded without an input), so y = h(x, u) stays finite.
pub fn input_or_last(u: &[f64], last: &mut Vec<f64>) -> Vec<f64> {
    if u.iter().all(|v| v.is_finite()) {
        last.clear();
        last.extend_from_slice(u);
        u.to_vec()
    } else if last.len() == u.len() {
        last.clone()
    } else {
        vec![0.0; u.len()]
    }
}

/// p50 / p99 / max of a sample.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

/// Nearest-rank percentiles of the finite values (zeros when empty).
pub fn percentiles(v: &[f64]) -> Percentiles {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return Percentiles::default();
    }
    s.sort_by(f64::total_cmp);
    let q = |p: f64| s[((p * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1];
    Percentiles {
        p50: q(0.5),
        p99: q(0.99),
        max: s[s.len() - 1],
    }
}

/// A static keep-out box: (centre, half extents, rotation rows box → world).
pub type StaticBox = (Vec<f64>, Vec<f64>, Vec<Vec<f64>>);

/// The true admissible/forbidden geometry a run is judged against.
pub enum Safety {
    /// Keep out of the map's obstacles; position = state indices.
    Map {
        /// The map.
        map: Map,
        /// State indices of the position.
        pos: [usize; 3],
    },
    /// Stay inside a union of ellipses (boundary sampled for the clearance).
    Plate {
        /// Output indices used.
        outs: Vec<usize>,
        /// Centre.
        center: [f64; 2],
        /// Shape matrices.
        shapes: Vec<[[f64; 2]; 2]>,
        /// Boundary points of the union.
        boundary: Vec<[f64; 2]>,
    },
    /// Keep out of static regions (spheres and boxes) on the avoidance outputs.
    KeepOut {
        /// Output indices used.
        outs: Vec<usize>,
        /// (centre, radius) of spheres.
        spheres: Vec<(Vec<f64>, f64)>,
        /// Boxes.
        boxes: Vec<StaticBox>,
    },
    /// Nothing to check.
    None,
}

fn ellipse_level(e: &[[f64; 2]; 2], d: [f64; 2]) -> f64 {
    d[0] * (e[0][0] * d[0] + e[0][1] * d[1]) + d[1] * (e[1][0] * d[0] + e[1][1] * d[1])
}

impl Safety {
    /// Builds the safety geometry of a scenario.
    pub fn from_scenario(s: &Scenario) -> Result<Safety> {
        if let (Some(sensor), Some(path)) = (&s.sensor, s.map_path()) {
            let map = Map::load(&path)?;
            return Ok(Safety::Map {
                map,
                pos: sensor.position_indices,
            });
        }
        let (_, _, ny) = s.plant.dims();
        let outs = s.controller.avoidance_outputs(ny);
        for r in &s.controller.avoidance.regions {
            if let Region::KeepInEllipses { center, shapes, .. } = r
                && outs.len() == 2
            {
                let shapes: Vec<[[f64; 2]; 2]> = shapes
                    .iter()
                    .map(|m| [[m[0][0], m[0][1]], [m[1][0], m[1][1]]])
                    .collect();
                let c = [center[0], center[1]];
                let mut boundary = Vec::new();
                for (i, e) in shapes.iter().enumerate() {
                    let n = 20_000;
                    for k in 0..n {
                        let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
                        let dir = [a.cos(), a.sin()];
                        let r = 1.0 / ellipse_level(e, dir).sqrt();
                        let d = [r * dir[0], r * dir[1]];
                        let inside_other = shapes
                            .iter()
                            .enumerate()
                            .any(|(j, f)| j != i && ellipse_level(f, d) < 1.0);
                        if !inside_other {
                            boundary.push([c[0] + d[0], c[1] + d[1]]);
                        }
                    }
                }
                return Ok(Safety::Plate {
                    outs,
                    center: c,
                    shapes,
                    boundary,
                });
            }
        }
        let mut spheres = Vec::new();
        let mut boxes = Vec::new();
        for r in &s.controller.avoidance.regions {
            match r {
                Region::Sphere { center, radius, .. } => spheres.push((center.clone(), *radius)),
                Region::Box {
                    center,
                    half_extents,
                    rotation,
                    ..
                } => {
                    let d = center.len();
                    let rot = rotation.clone().unwrap_or_else(|| {
                        (0..d)
                            .map(|i| (0..d).map(|j| if i == j { 1.0 } else { 0.0 }).collect())
                            .collect()
                    });
                    boxes.push((center.clone(), half_extents.clone(), rot));
                }
                _ => {}
            }
        }
        if !spheres.is_empty() || !boxes.is_empty() {
            return Ok(Safety::KeepOut {
                outs,
                spheres,
                boxes,
            });
        }
        Ok(Safety::None)
    }

    /// Signed clearance of output/state point: > 0 safe, < 0 in collision (m).
    pub fn clearance(&self, x: &[f64], y: &[f64]) -> f64 {
        match self {
            Safety::Map { map, pos } => {
                let p = [x[pos[0]], x[pos[1]], x[pos[2]]];
                map.min_signed_distance(p)
            }
            Safety::Plate {
                outs,
                center,
                shapes,
                boundary,
            } => {
                let p = [y[outs[0]], y[outs[1]]];
                let d = [p[0] - center[0], p[1] - center[1]];
                let inside = shapes.iter().any(|e| ellipse_level(e, d) <= 1.0);
                let dist = boundary
                    .iter()
                    .map(|b| ((b[0] - p[0]).powi(2) + (b[1] - p[1]).powi(2)).sqrt())
                    .fold(f64::INFINITY, f64::min);
                if inside { dist } else { -dist }
            }
            Safety::KeepOut {
                outs,
                spheres,
                boxes,
            } => {
                let p: Vec<f64> = outs.iter().map(|&o| y[o]).collect();
                let mut best = f64::INFINITY;
                for (c, r) in spheres {
                    let d = p
                        .iter()
                        .zip(c)
                        .map(|(a, b)| (a - b).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    best = best.min(d - r);
                }
                for (c, h, rot) in boxes {
                    // Local coordinates q = Rᵀ (p − c); exact signed distance to the box.
                    let d: Vec<f64> = p.iter().zip(c).map(|(a, b)| a - b).collect();
                    let e: Vec<f64> = (0..h.len())
                        .map(|j| (0..d.len()).map(|i| rot[i][j] * d[i]).sum::<f64>().abs() - h[j])
                        .collect();
                    let outside = e.iter().map(|v| v.max(0.0).powi(2)).sum::<f64>().sqrt();
                    let inside = e.iter().copied().fold(f64::NEG_INFINITY, f64::max).min(0.0);
                    best = best.min(outside + inside);
                }
                best
            }
            Safety::None => f64::INFINITY,
        }
    }
}

/// Exit status of one process, as reported by the supervisor.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessStatus {
    /// Process name.
    pub name: String,
    /// Exit code (128 + signal when killed).
    pub code: i32,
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
    /// Solve time percentiles, µs.
    pub solve_us: Percentiles,
    /// State send stamp → plant receiving the answering input, µs.
    pub loop_latency_us: Percentiles,
    /// Loop latency minus the solve time of the same step: the pure overhead of
    /// the three hops (state → controller, obstacles wait, input → plant), µs.
    pub loop_overhead_us: Percentiles,
    /// Process exit statuses.
    pub processes: Vec<ProcessStatus>,
    /// Everything went well: all processes exited 0, records complete, no collision.
    pub ok: bool,
    /// Why `ok` is false (empty when ok).
    pub reasons: Vec<String>,
}

/// Computes the summary of a run in `out`.
pub fn summarize(s: &Scenario, out: &Path, procs: &[ProcessStatus]) -> Result<Summary> {
    let mut reasons = Vec::new();
    let traj = match read_trajectory(&out.join("trajectory.csv")) {
        Ok(t) => t,
        Err(e) => {
            reasons.push(format!("trajectory.csv: {e:#}"));
            Vec::new()
        }
    };
    let ctrl = match read_controller(&out.join("controller.csv")) {
        Ok(c) => c,
        Err(e) => {
            reasons.push(format!("controller.csv: {e:#}"));
            Vec::new()
        }
    };
    let model = plant_sim::model::build_model(&s.plant, false)?;
    let ny = model.ny();
    let safety = Safety::from_scenario(s)?;
    let mut collisions = 0;
    let mut min_clear = f64::INFINITY;
    let mut y = vec![0.0; ny];
    let mut last_u: Vec<f64> = Vec::new();
    let samples: Vec<&TrajRow> = traj.iter().filter(|r| r.sample).collect();
    // Target in force per sample time: from the controller telemetry (set-points can change).
    let mut target_at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for c in &ctrl {
        if c.target.len() >= ny {
            target_at.insert(c.seq, c.target[..ny].to_vec());
        }
    }
    let final_target = target_at
        .values()
        .next_back()
        .cloned()
        .unwrap_or_else(|| s.controller.target.clone());
    for r in &traj {
        if r.x.len() != model.nx() || r.u.len() != model.nu() {
            continue;
        }
        model.output(
            &r.x,
            &crate::report::input_or_last(&r.u, &mut last_u),
            &mut y,
        );
        let c = safety.clearance(&r.x, &y);
        if c.is_finite() {
            min_clear = min_clear.min(c);
            if c < 0.0 {
                collisions += 1;
            }
        }
    }
    if collisions > 0 {
        reasons.push(format!("{collisions} samples/substeps in collision"));
    }
    // Arrival: ‖y − y_t‖ < 0.05 held for 2 s.
    let mut arrival = None;
    let mut since: Option<f64> = None;
    let mut final_output = vec![f64::NAN; ny];
    for r in &samples {
        if r.x.len() != model.nx() || r.u.len() != model.nu() {
            continue;
        }
        model.output(
            &r.x,
            &crate::report::input_or_last(&r.u, &mut last_u),
            &mut y,
        );
        final_output.copy_from_slice(&y);
        let yt = target_at
            .range(..=r.seq)
            .next_back()
            .map(|(_, v)| v.clone())
            .unwrap_or_else(|| s.controller.target.clone());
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
    let fallbacks = ctrl
        .iter()
        .filter(|c| c.status == InputStatus::DeadlineFallback.name())
        .count();
    let safe_stops = ctrl
        .iter()
        .filter(|c| c.status == InputStatus::SafeStop.name())
        .count();
    let solve: Vec<f64> = ctrl.iter().map(|c| c.solve_us).collect();
    let lat: Vec<f64> = traj.iter().filter_map(|r| r.latency_us).collect();
    let solve_by_seq: BTreeMap<u64, f64> = ctrl.iter().map(|c| (c.seq, c.solve_us)).collect();
    let overhead: Vec<f64> = traj
        .iter()
        .filter(|r| r.sample)
        .filter_map(|r| {
            let l = r.latency_us?;
            let s = solve_by_seq.get(&r.input_seq?)?;
            Some(l - s)
        })
        .collect();
    for p in procs {
        if p.code != 0 {
            reasons.push(format!("process {} exited with code {}", p.name, p.code));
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
        fallbacks,
        safe_stops,
        solve_us: percentiles(&solve),
        loop_latency_us: percentiles(&lat),
        loop_overhead_us: percentiles(&overhead),
        processes: procs.to_vec(),
        ok: reasons.is_empty(),
        reasons,
    })
}
