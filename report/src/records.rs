//! Reading the records a run leaves: `trajectory.csv` (plant-sim) and `controller.csv`
//! (controller telemetry). Columns are found by name; a torn last line (after a
//! crash) ends the read, a missing number reads as NaN.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};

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
    /// Estimated disturbance d̂ (`dhat0..`; empty without the estimator, NaN before
    /// its first measurement).
    pub d_hat: Vec<f64>,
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
    let idh = prefixed(&h, "dhat");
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
            d_hat: idh.iter().map(|&i| num(&rec, i)).collect(),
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

/// The target in force at each state seq: set by the controller step of the greatest
/// seq ≤ it (set-points can change during a run). Built once, queried in O(log n), so a
/// pass over the samples stays O(n log n) in the run length.
#[derive(Debug, Clone, Default)]
pub struct Targets {
    by_seq: BTreeMap<u64, Vec<f64>>,
}

impl Targets {
    /// The targets of the controller rows that carry at least `ny` target entries.
    pub fn new(ctrl: &[CtrlRow], ny: usize) -> Targets {
        let mut by_seq = BTreeMap::new();
        for c in ctrl.iter().filter(|c| c.target.len() >= ny) {
            by_seq.insert(c.seq, c.target[..ny].to_vec());
        }
        Targets { by_seq }
    }

    /// The target in force at `seq`; `None` before the first step.
    pub fn at(&self, seq: u64) -> Option<&[f64]> {
        self.by_seq
            .range(..=seq)
            .next_back()
            .map(|(_, v)| v.as_slice())
    }

    /// The target of the smallest seq (the first one in force).
    pub fn first(&self) -> Option<&[f64]> {
        self.by_seq.values().next().map(Vec::as_slice)
    }

    /// The target of the greatest seq (the last one in force).
    pub fn last(&self) -> Option<&[f64]> {
        self.by_seq.values().next_back().map(Vec::as_slice)
    }
}
