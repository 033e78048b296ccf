//! Pictures of a run, like the paper's figures (PNG, plotters).
//!
//! * `trajectory.png` — the path over the admissible region (plate) or the map
//!   (top and side views), with the artificial output y_a dashed;
//! * `errors.png` — |y_i − y_t,i| against time;
//! * `inputs.png` — the inputs against time, with their bounds dashed;
//! * `obstacles.png` — the number of perceived obstacles against time;
//! * `disturbance.png` — with the estimator on, d̂ against time and, when the plant is
//!   plant-sim with a built-in model's default disturbance channels, the true
//!   disturbance of `plant.noise` (`wind`, `wind_step`) dashed beside it.

use std::path::Path;

use anyhow::{Result, anyhow};
use common::Scenario;
use models::Model;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::records::{CtrlRow, TrajRow, input_or_last};
use crate::safety::Safety;

const FONTS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Registers a system TrueType font as "sans-serif" (once). Without one, text is not drawn.
pub fn register_font() -> Result<()> {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        for f in FONTS {
            if let Ok(bytes) = std::fs::read(f) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    });
    if ok {
        Ok(())
    } else {
        Err(anyhow!(
            "no TrueType font found (tried {FONTS:?}); install fonts-dejavu-core"
        ))
    }
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

fn e<E: std::fmt::Debug>(x: E) -> anyhow::Error {
    anyhow!("plot: {x:?}")
}

fn range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in v.filter(|x| x.is_finite()) {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-3);
    (lo - pad, hi + pad)
}

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

fn dashed(
    pts: Vec<(f64, f64)>,
    color: RGBColor,
) -> DashedLineSeries<std::vec::IntoIter<(f64, f64)>, i32> {
    DashedLineSeries::new(pts, 6, 4, color.stroke_width(2))
}

/// One curve of a time panel: (label, points, dashed, colour).
type Series = (String, Vec<(f64, f64)>, bool, RGBColor);

/// Time series panel.
fn time_panel(area: &Area, title: &str, ylabel: &str, series: &[Series]) -> Result<()> {
    let (x0, x1) = range(series.iter().flat_map(|s| s.1.iter().map(|p| p.0)));
    let (y0, y1) = range(series.iter().flat_map(|s| s.1.iter().map(|p| p.1)));
    let mut ch = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(e)?;
    ch.configure_mesh()
        .x_desc("t [s]")
        .y_desc(ylabel)
        .draw()
        .map_err(e)?;
    for (label, pts, is_dashed, color) in series {
        let c = *color;
        if *is_dashed {
            ch.draw_series(dashed(pts.clone(), c))
                .map_err(e)?
                .label(label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c));
        } else {
            ch.draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
                .map_err(e)?
                .label(label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c));
        }
    }
    ch.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    Ok(())
}

/// Writes the four pictures into `out`; returns the names of those written.
pub fn write_plots(
    s: &Scenario,
    out: &Path,
    traj: &[TrajRow],
    ctrl: &[CtrlRow],
) -> Result<Vec<String>> {
    register_font()?;
    let model = models::build_model(&s.plant, false)?;
    let (nx, nu, ny) = (model.nx(), model.nu(), model.ny());
    let samples: Vec<&TrajRow> = traj
        .iter()
        .filter(|r| r.sample && r.x.len() == nx && r.u.len() == nu)
        .collect();
    let all: Vec<&TrajRow> = traj
        .iter()
        .filter(|r| r.x.len() == nx && r.u.len() == nu)
        .collect();
    let mut ys: Vec<(f64, Vec<f64>)> = Vec::with_capacity(all.len());
    let mut y = vec![0.0; ny];
    let mut last_u: Vec<f64> = Vec::new();
    for r in &all {
        model.output(&r.x, &input_or_last(&r.u, &mut last_u), &mut y);
        ys.push((r.t, y.clone()));
    }
    let mut written = Vec::new();
    let safety = Safety::from_scenario(s)?;
    trajectory_png(&out.join("trajectory.png"), &safety, ny, &all, &ys, ctrl)?;
    written.push("trajectory.png".to_string());
    errors_png(&out.join("errors.png"), model.as_ref(), &samples, ctrl)?;
    written.push("errors.png".to_string());
    inputs_png(&out.join("inputs.png"), s, nu, &samples)?;
    written.push("inputs.png".to_string());
    if s.sensor.is_some() {
        obstacles_png(&out.join("obstacles.png"), ctrl)?;
        written.push("obstacles.png".to_string());
    }
    if ctrl.iter().any(|c| !c.d_hat.is_empty()) {
        disturbance_png(&out.join("disturbance.png"), s, ctrl)?;
        written.push("disturbance.png".to_string());
    }
    Ok(written)
}

type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// `trajectory.png`: the path over the map (top and side views) or the output plane.
fn trajectory_png(
    path: &Path,
    safety: &Safety,
    ny: usize,
    all: &[&TrajRow],
    ys: &[(f64, Vec<f64>)],
    ctrl: &[CtrlRow],
) -> Result<()> {
    let root = BitMapBackend::new(path, (1400, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let views: Vec<(usize, usize, &str)> = match safety {
        Safety::Map { pos, .. } => vec![
            (pos[0], pos[1], "top view (x–y)"),
            (pos[0], pos[2], "side view (x–z)"),
        ],
        _ => vec![(0, 1.min(ny.saturating_sub(1)), "output plane (y1–y2)")],
    };
    let panels = root.split_evenly((1, views.len()));
    for (&(i, j, title), area) in views.iter().zip(panels.iter()) {
        trajectory_view(area, (i, j), title, safety, all, ys, ctrl)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// One view of `trajectory.png`: coordinates (i, j) of the state (map) or output.
fn trajectory_view(
    area: &Area,
    (i, j): (usize, usize),
    title: &str,
    safety: &Safety,
    all: &[&TrajRow],
    ys: &[(f64, Vec<f64>)],
    ctrl: &[CtrlRow],
) -> Result<()> {
    let (px, py): (Vec<f64>, Vec<f64>) = match safety {
        Safety::Map { .. } => (
            all.iter().map(|r| r.x[i]).collect(),
            all.iter().map(|r| r.x[j]).collect(),
        ),
        _ => (
            ys.iter().map(|r| r.1[i]).collect(),
            ys.iter().map(|r| r.1[j]).collect(),
        ),
    };
    let (mut x0, mut x1) = range(px.iter().copied());
    let (mut y0, mut y1) = range(py.iter().copied());
    if let Safety::Map { map, .. } = safety {
        let bi = |k: usize| [0usize, 1, 2].iter().position(|&q| q == k).unwrap_or(0);
        let (a, b) = (bi(i), bi(j));
        x0 = map.bounds.min[a];
        x1 = map.bounds.max[a];
        y0 = map.bounds.min[b];
        y1 = map.bounds.max[b];
    }
    if let Safety::Plate { .. } = safety {
        x0 = x0.min(-2.0);
        x1 = x1.max(2.0);
        y0 = y0.min(-2.0);
        y1 = y1.max(2.0);
    }
    let mut ch = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(e)?;
    ch.configure_mesh().draw().map_err(e)?;
    draw_geometry(&mut ch, safety, (i, j))?;
    ch.draw_series(LineSeries::new(
        px.iter().copied().zip(py.iter().copied()),
        COLORS[0].stroke_width(2),
    ))
    .map_err(e)?
    .label("true path")
    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], COLORS[0]));
    // y_a dashed (only for output coordinates the artificial output has).
    let out_idx = |k: usize| -> Option<usize> {
        match safety {
            Safety::Map { pos, .. } => pos.iter().position(|&q| q == k),
            _ => Some(k),
        }
    };
    if let (Some(a), Some(b)) = (out_idx(i), out_idx(j)) {
        let min_step = 0.004 * ((x1 - x0).abs() + (y1 - y0).abs());
        draw_artificial_output(&mut ch, ctrl, (a, b), min_step)?;
    }
    ch.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    Ok(())
}

/// The true geometry in view (i, j): the map's boxes, the plate's boundary or the
/// static spheres' circles (static boxes are not drawn).
fn draw_geometry(ch: &mut Chart, safety: &Safety, (i, j): (usize, usize)) -> Result<()> {
    match safety {
        Safety::Map { map, .. } => {
            for o in &map.obstacles {
                if let Some((c, h, _)) = o.shape.as_box() {
                    let a = if i < 3 { i } else { 0 };
                    let b = if j < 3 { j } else { 1 };
                    ch.draw_series(std::iter::once(Rectangle::new(
                        [(c[a] - h[a], c[b] - h[b]), (c[a] + h[a], c[b] + h[b])],
                        RGBColor(120, 120, 120).mix(0.35).filled(),
                    )))
                    .map_err(e)?;
                }
            }
        }
        Safety::Plate { boundary, .. } => {
            ch.draw_series(
                boundary
                    .iter()
                    .step_by(20)
                    .map(|p| Circle::new((p[0], p[1]), 1, BLACK.filled())),
            )
            .map_err(e)?;
        }
        Safety::KeepOut { outs, spheres, .. } if outs.len() >= 2 => {
            for (c, r) in spheres {
                let pts: Vec<(f64, f64)> = (0..=100)
                    .map(|k| {
                        let a = 2.0 * std::f64::consts::PI * k as f64 / 100.0;
                        (c[0] + r * a.cos(), c[1] + r * a.sin())
                    })
                    .collect();
                ch.draw_series(LineSeries::new(pts, BLACK.stroke_width(2)))
                    .map_err(e)?;
            }
        }
        Safety::KeepOut { .. } | Safety::None => {}
    }
    Ok(())
}

/// The artificial output y_a (components a, b) dashed and the final target as a cross.
fn draw_artificial_output(
    ch: &mut Chart,
    ctrl: &[CtrlRow],
    (a, b): (usize, usize),
    min_step: f64,
) -> Result<()> {
    // Thin the points so each dashed segment is long enough to show its dashes.
    let mut pts: Vec<(f64, f64)> = Vec::new();
    for c in ctrl.iter().filter(|c| c.y_a.len() > a.max(b)) {
        let p = (c.y_a[a], c.y_a[b]);
        if pts
            .last()
            .is_none_or(|q: &(f64, f64)| (p.0 - q.0).abs() + (p.1 - q.1).abs() >= min_step)
        {
            pts.push(p);
        }
    }
    ch.draw_series(dashed(pts, COLORS[1]))
        .map_err(e)?
        .label("artificial output y_a")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], COLORS[1]));
    if let Some(t) = ctrl.last().filter(|c| c.target.len() > a.max(b)) {
        ch.draw_series(std::iter::once(Cross::new(
            (t.target[a], t.target[b]),
            8,
            COLORS[3].stroke_width(3),
        )))
        .map_err(e)?
        .label("target")
        .legend(|(x, y)| Cross::new((x + 8, y), 5, COLORS[3]));
    }
    Ok(())
}

/// `errors.png`: |y_i − y_t,i| against time. One pass over the samples; the target in
/// force is looked up by seq ([`Targets`]), so the cost is O(n log n) in the run length.
fn errors_png(
    path: &Path,
    model: &dyn Model,
    samples: &[&TrajRow],
    ctrl: &[CtrlRow],
) -> Result<()> {
    let ny = model.ny();
    let root = BitMapBackend::new(path, (1000, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    // The target of the last step at or before the sample, else the first step's.
    let mut by_seq: std::collections::BTreeMap<u64, &[f64]> = std::collections::BTreeMap::new();
    for c in ctrl {
        by_seq.insert(c.seq, &c.target);
    }
    let first = ctrl.first().map(|c| c.target.as_slice());
    let mut pts: Vec<Vec<(f64, f64)>> = vec![Vec::with_capacity(samples.len()); ny];
    let mut yy = vec![0.0; ny];
    for r in samples {
        let Some(target) = by_seq
            .range(..=r.seq)
            .next_back()
            .map(|(_, t)| *t)
            .or(first)
        else {
            continue;
        };
        model.output(&r.x, &r.u, &mut yy);
        for (k, p) in pts.iter_mut().enumerate() {
            if let Some(t) = target.get(k) {
                p.push((r.t, (yy[k] - t).abs()));
            }
        }
    }
    let series: Vec<Series> = pts
        .into_iter()
        .enumerate()
        .map(|(k, p)| (format!("|e_{}|", k + 1), p, false, COLORS[k % COLORS.len()]))
        .collect();
    time_panel(&root, "absolute tracking error", "|y − y_t|", &series)?;
    root.present().map_err(e)?;
    Ok(())
}

/// `inputs.png`: the inputs against time, with their bounds dashed.
fn inputs_png(path: &Path, s: &Scenario, nu: usize, samples: &[&TrajRow]) -> Result<()> {
    let root = BitMapBackend::new(path, (1000, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (lo, hi) = s.input_bounds();
    let t_end = samples.last().map_or(1.0, |r| r.t);
    let mut series = Vec::new();
    for k in 0..nu {
        let pts = samples.iter().map(|r| (r.t, r.u[k])).collect();
        series.push((format!("u{}", k + 1), pts, false, COLORS[k % COLORS.len()]));
    }
    for (name, b) in [("u_min", &lo), ("u_max", &hi)] {
        if let Some(v) = b.iter().copied().find(|v| v.is_finite()) {
            series.push((name.to_string(), vec![(0.0, v), (t_end, v)], true, BLACK));
        }
    }
    time_panel(&root, "inputs", "u", &series)?;
    root.present().map_err(e)?;
    Ok(())
}

/// `obstacles.png`: the number of perceived obstacles against time.
fn obstacles_png(path: &Path, ctrl: &[CtrlRow]) -> Result<()> {
    let root = BitMapBackend::new(path, (1000, 400)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let pts = ctrl.iter().map(|c| (c.t, c.n_obstacles as f64)).collect();
    time_panel(
        &root,
        "perceived obstacles",
        "count",
        &[("obstacles".into(), pts, false, COLORS[2])],
    )?;
    root.present().map_err(e)?;
    Ok(())
}

/// The disturbance plant-sim applies at time t, in the units of the estimator's default
/// channels (quadrotor: forces in N, then the yaw torque, never simulated, 0; ball: m/s²),
/// or `None` when it is not known (another plant process, a user `bd`, a linear plant).
fn true_disturbance(s: &Scenario, t: f64) -> Option<Vec<f64>> {
    use common::scenario::ModelKind;
    if s.plant.command.is_some() || s.controller.estimator.bd.is_some() {
        return None;
    }
    let nd = match s.plant.model {
        ModelKind::Quadrotor => 4,
        ModelKind::BallPlate => 2,
        ModelKind::Linear => return None,
    };
    let n = &s.plant.noise;
    let w = match &n.wind_step {
        // plant-sim applies the step from the first sample at or after t_s
        Some(ws) if t >= ws.t_s - 1e-9 * s.controller.ts => &ws.wind,
        _ => &n.wind,
    };
    let mut d = vec![0.0; nd];
    for (o, v) in d.iter_mut().zip(w) {
        *o = *v;
    }
    Some(d)
}

/// `disturbance.png`: d̂ against time, the true disturbance dashed (when known).
fn disturbance_png(path: &Path, s: &Scenario, ctrl: &[CtrlRow]) -> Result<()> {
    let root = BitMapBackend::new(path, (1000, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let nd = ctrl.iter().map(|c| c.d_hat.len()).max().unwrap_or(0);
    let mut series: Vec<Series> = Vec::new();
    for i in 0..nd {
        let color = COLORS[i % COLORS.len()];
        let pts = ctrl
            .iter()
            .filter_map(|c| c.d_hat.get(i).filter(|v| v.is_finite()).map(|v| (c.t, *v)))
            .collect();
        series.push((format!("estimate d{i}"), pts, false, color));
        let truth: Vec<(f64, f64)> = ctrl
            .iter()
            .filter_map(|c| true_disturbance(s, c.t).and_then(|d| d.get(i).map(|v| (c.t, *v))))
            .collect();
        if !truth.is_empty() {
            series.push((format!("true d{i} (plant-sim)"), truth, true, color));
        }
    }
    time_panel(&root, "estimated disturbance", "d", &series)?;
    root.present().map_err(e)?;
    Ok(())
}
