//! Histogram PNGs of a merged campaign: clearance, arrival time, solve-time p99.

use std::path::Path;

use anyhow::{Result, anyhow};
use plotters::prelude::*;

use crate::merge::CaseResult;

/// Bins of each histogram.
const BINS: usize = 20;

fn e<E: std::fmt::Debug>(x: E) -> anyhow::Error {
    anyhow!("plot: {x:?}")
}

/// Draws a histogram of `v` (finite values) into `path`; an empty sample gives a
/// picture that says so.
pub fn histogram(path: &Path, title: &str, xlabel: &str, v: &[f64]) -> Result<()> {
    let v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    let root = BitMapBackend::new(path, (800, 450)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (lo, hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let (lo, hi) = if v.is_empty() {
        (0.0, 1.0)
    } else if hi - lo < 1e-9 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    };
    let w = (hi - lo) / BINS as f64;
    let mut counts = [0u32; BINS];
    for x in &v {
        counts[(((x - lo) / w) as usize).min(BINS - 1)] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(0).max(1);
    let caption = if v.is_empty() {
        format!("{title} (no values)")
    } else {
        format!("{title} (n = {})", v.len())
    };
    let mut ch = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(lo..hi, 0u32..top + 1)
        .map_err(e)?;
    ch.configure_mesh()
        .x_desc(xlabel)
        .y_desc("cases")
        .draw()
        .map_err(e)?;
    ch.draw_series(counts.iter().enumerate().map(|(i, &c)| {
        let x0 = lo + i as f64 * w;
        Rectangle::new([(x0, 0), (x0 + w, c)], BLUE.mix(0.6).filled())
    }))
    .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

/// Writes `clearance.png`, `arrival_time.png` and `solve_p99.png` into `dir`.
pub fn write_histograms(dir: &Path, rows: &[CaseResult]) -> Result<()> {
    report::plots::register_font()?;
    let col = |f: fn(&CaseResult) -> Option<f64>| rows.iter().filter_map(f).collect::<Vec<_>>();
    histogram(
        &dir.join("clearance.png"),
        "minimum clearance to the true boxes",
        "clearance (m)",
        &col(|r| r.min_clearance_m),
    )?;
    histogram(
        &dir.join("arrival_time.png"),
        "arrival time (arrived cases)",
        "arrival time (s)",
        &col(|r| r.arrival_time_s),
    )?;
    histogram(
        &dir.join("solve_p99.png"),
        "solve time p99 per case",
        "solve p99 (us)",
        &col(|r| r.solve_p99_us),
    )
}
