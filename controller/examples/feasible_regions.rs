//! Feasible initial states of the ball-on-plate
//! MPC (N = 8) with the terminal invariant set Ω_tᵃ against the terminal
//! equality, and a closed loop from a state where only the set is feasible.
//!
//! Feasibility is that of the **hard-constrained** P_N (the production QP
//! softens the state bounds and the terminal rows by exact L1 penalties):
//! [`controller::invariant::hard_infeasibility`] returns the smallest uniform
//! relaxation t* of those constraints; feasible ⇔ t* ≤ 1e-7.
//!
//! Two grids (the rest of the state zero):
//! * (a) positions (p1, p2) over the plate [−2, 2]² with the ball rolling at
//!   ṗ = (0, V) (default V = 0.4 m/s, along the plate's long axis; at rest both terminal conditions are
//!   feasible everywhere on the plate);
//! * (b) the phase plane (p1, ṗ1) ∈ [−2, 2] × [−1.2, 1.2].
//!
//! Writes `docs/feasible_regions.png` and prints the counts and ratios, then
//! runs both controllers on the nonlinear plant (RK4) from
//! x0 = (0, −1.2, 0, 0, 0, V, 0, 0) (a point of grid (a)).
//!
//! `cargo run --release -p controller --example feasible_regions [-- --grid 41 --speed 0.4 --out docs/feasible_regions.png]`

use std::time::Instant;

use clap::Parser;
use common::scenario::{Scenario, Terminal};
use controller::design::Design;
use controller::invariant::hard_infeasibility;
use controller::testing::{self, ClosedLoop};
use plotters::prelude::*;

const FONTS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Feasible initial states of the ball-on-plate MPC with the terminal
/// invariant set against the terminal equality (hard-constrained P_N, two
/// grids), written as a picture, and both controllers in closed loop on the
/// nonlinear plant from x0 = (0, −1.2, 0, 0, 0, V, 0, 0).
#[derive(Parser, Debug)]
struct Args {
    /// Points per axis of each grid.
    #[arg(long, default_value_t = 41, value_parser = at_least_two)]
    grid: usize,
    /// The ball's rolling speed V along the plate's long axis in grid (a), m/s.
    #[arg(long, default_value_t = 0.4, allow_negative_numbers = true, value_parser = finite)]
    speed: f64,
    /// The picture written.
    #[arg(long, default_value = "docs/feasible_regions.png")]
    out: String,
}

/// An integer of at least 2 (a grid spans its interval).
fn at_least_two(v: &str) -> Result<usize, String> {
    match v.parse::<usize>() {
        Ok(n) if n >= 2 => Ok(n),
        _ => Err("expected an integer of at least 2".into()),
    }
}

/// A finite number.
fn finite(v: &str) -> Result<f64, String> {
    match v.parse::<f64>() {
        Ok(a) if a.is_finite() => Ok(a),
        _ => Err("expected a finite number".into()),
    }
}

struct Grid {
    xs: Vec<f64>,
    ys: Vec<f64>,
    eq: Vec<bool>,
    inv: Vec<bool>,
}

fn grid(
    de: &Design,
    di: &Design,
    n: usize,
    (xlo, xhi): (f64, f64),
    (ylo, yhi): (f64, f64),
    state: &dyn Fn(f64, f64) -> [f64; 8],
) -> anyhow::Result<Grid> {
    let mut g = Grid {
        xs: vec![],
        ys: vec![],
        eq: vec![],
        inv: vec![],
    };
    for i in 0..n {
        for j in 0..n {
            let a = xlo + (xhi - xlo) * i as f64 / (n - 1) as f64;
            let b = ylo + (yhi - ylo) * j as f64 / (n - 1) as f64;
            let x = state(a, b);
            let dx: Vec<f64> = (0..8).map(|k| x[k] - de.x_eq[k]).collect();
            g.xs.push(a);
            g.ys.push(b);
            g.eq.push(hard_infeasibility(de, &dx)? <= 1e-7);
            g.inv.push(hard_infeasibility(di, &dx)? <= 1e-7);
        }
    }
    Ok(g)
}

struct Closed {
    path: Vec<(f64, f64)>,
    slack_steps: usize,
    max_abs_p: f64,
    final_err: f64,
    max_u: f64,
    statuses: std::collections::BTreeMap<String, usize>,
}

fn closed_loop(s: &Scenario, x0: &[f64], seconds: f64) -> anyhow::Result<Closed> {
    let mut cl = ClosedLoop::on_plant(s)?;
    cl.x = x0.to_vec();
    let ts = s.controller.ts;
    let target = cl.target.clone();
    let mut c = Closed {
        path: vec![],
        slack_steps: 0,
        max_abs_p: 0.0,
        final_err: 0.0,
        max_u: 0.0,
        statuses: Default::default(),
    };
    for _ in 0..(seconds / ts).round() as usize {
        c.path.push((cl.x[0], cl.x[1]));
        let out = cl.control(&[]).clone();
        *c.statuses.entry(format!("{:?}", out.status)).or_default() += 1;
        c.slack_steps += usize::from(out.slack_active);
        c.max_u = out.u.iter().fold(c.max_u, |m, v| m.max(v.abs()));
        let max_abs_p = &mut c.max_abs_p;
        cl.advance_observed(&out.u, |x| {
            *max_abs_p = max_abs_p.max(x[0].abs()).max(x[1].abs());
        });
    }
    let x = &cl.x;
    c.path.push((x[0], x[1]));
    c.final_err = ((x[0] - target[0]).powi(2) + (x[1] - target[1]).powi(2)).sqrt();
    Ok(c)
}

/// Closed-loop paths (with Ω_tᵃ, with the equality).
type Paths<'a> = (&'a [(f64, f64)], &'a [(f64, f64)]);

fn panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    g: &Grid,
    title: &str,
    (xl, yl): (&str, &str),
    path: Option<Paths<'_>>,
) -> anyhow::Result<()> {
    let e = |x: &dyn std::fmt::Debug| anyhow::anyhow!("plot: {x:?}");
    let (x0, x1) = (g.xs[0], g.xs[g.xs.len() - 1]);
    let (y0, y1) = (g.ys[0], g.ys[g.ys.len() - 1]);
    let mut ch = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(x0 - 0.05..x1 + 0.05, y0 - 0.05..y1 + 0.05)
        .map_err(|x| e(&x))?;
    ch.configure_mesh()
        .x_desc(xl)
        .y_desc(yl)
        .draw()
        .map_err(|x| e(&x))?;
    let inv_only = RGBColor(90, 160, 230);
    let both = RGBColor(20, 120, 40);
    ch.draw_series(
        g.xs.iter()
            .zip(&g.ys)
            .zip(g.eq.iter().zip(&g.inv))
            .filter(|(_, (_, i))| **i)
            .map(|((a, b), (eq, _))| {
                Circle::new((*a, *b), 3, if *eq { both } else { inv_only }.filled())
            }),
    )
    .map_err(|x| e(&x))?
    .label("feasible with Ω_tᵃ only")
    .legend(move |(x, y)| Circle::new((x + 8, y), 4, inv_only.filled()));
    ch.draw_series(std::iter::once(Circle::new(
        (x0 - 10.0, y0 - 10.0),
        3,
        both.filled(),
    )))
    .map_err(|x| e(&x))?
    .label("feasible with both (equality ⊂ Ω_tᵃ)")
    .legend(move |(x, y)| Circle::new((x + 8, y), 4, both.filled()));
    ch.draw_series(
        g.xs.iter()
            .zip(&g.ys)
            .zip(&g.inv)
            .filter(|(_, i)| !**i)
            .map(|((a, b), _)| Cross::new((*a, *b), 2, RGBColor(200, 200, 200))),
    )
    .map_err(|x| e(&x))?
    .label("infeasible with both")
    .legend(|(x, y)| Cross::new((x + 8, y), 3, RGBColor(160, 160, 160)));
    if let Some((pi, pe)) = path {
        // The plate Y1 ∪ Y2 (keep-in ellipses yᵀE y ≤ 1 of ball_plate_t1).
        for em in [[16.0, 0.0, 0.5], [5.8551, 7.3707, 10.6449]] {
            let pts: Vec<(f64, f64)> = (0..=200)
                .filter_map(|k| {
                    let a = std::f64::consts::TAU * k as f64 / 200.0;
                    let (c, s) = (a.cos(), a.sin());
                    let q = em[0] * c * c + 2.0 * em[1] * c * s + em[2] * s * s;
                    (q > 0.0).then(|| (c / q.sqrt(), s / q.sqrt()))
                })
                .collect();
            ch.draw_series(LineSeries::new(
                pts,
                RGBColor(120, 120, 120).stroke_width(1),
            ))
            .map_err(|x| e(&x))?;
        }
        ch.draw_series(LineSeries::new(pi.iter().copied(), RED.stroke_width(2)))
            .map_err(|x| e(&x))?
            .label("closed loop, Ω_tᵃ")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED.stroke_width(2)));
        ch.draw_series(LineSeries::new(pe.iter().copied(), BLACK.stroke_width(1)))
            .map_err(|x| e(&x))?
            .label("closed loop, equality (soft)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK.stroke_width(1)));
    }
    ch.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(|x| e(&x))?;
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_target(false)
        .with_writer(std::io::stderr)
        .init();
    let (n, v, out) = (args.grid, args.speed, args.out);
    let si = testing::try_load("ball_plate_t1_invariant.toml")?;
    let mut se = si.clone();
    se.controller.terminal = Terminal::Equality;
    let t = Instant::now();
    let di = Design::from_scenario(&si)?;
    println!(
        "design with Ω_tᵃ: {} terminal rows (design incl. set/cache {:.2} s)",
        di.terminal.rhs.len(),
        t.elapsed().as_secs_f64()
    );
    let de = Design::from_scenario(&se)?;
    let t = Instant::now();
    let ga = grid(&de, &di, n, (-2.0, 2.0), (-2.0, 2.0), &|a, b| {
        [a, b, 0.0, 0.0, 0.0, v, 0.0, 0.0]
    })?;
    let gb = grid(&de, &di, n, (-2.0, 2.0), (-1.2, 1.2), &|a, b| {
        [a, 0.0, 0.0, 0.0, b, 0.0, 0.0, 0.0]
    })?;
    let count = |g: &Grid| {
        (
            g.eq.iter().filter(|&&b| b).count(),
            g.inv.iter().filter(|&&b| b).count(),
            g.eq.iter().zip(&g.inv).filter(|(e, i)| **e && !**i).count(),
        )
    };
    let (ea, ia, viol_a) = count(&ga);
    let (eb, ib, viol_b) = count(&gb);
    println!("grid {n}×{n}, {:.1} s of LPs", t.elapsed().as_secs_f64());
    println!(
        "(a) positions, ṗ = (0, {v}): equality {ea}, invariant set {ia} of {} (ratio {}), equality-feasible but not set-feasible: {viol_a}",
        n * n,
        if ea > 0 {
            format!("{:.2}", ia as f64 / ea as f64)
        } else {
            "∞".into()
        }
    );
    println!(
        "(b) phase plane (p1, ṗ1): equality {eb}, invariant set {ib} of {} (ratio {:.2}), equality-feasible but not set-feasible: {viol_b}",
        n * n,
        ib as f64 / eb.max(1) as f64
    );
    // Closed loop from a state where only the set is feasible.
    let x0 = [0.0, -1.2, 0.0, 0.0, 0.0, v, 0.0, 0.0];
    let dx0: Vec<f64> = (0..8).map(|k| x0[k] - de.x_eq[k]).collect();
    println!(
        "x0 = {x0:?}: t*(equality) = {:.3e}, t*(Ω_tᵃ) = {:.3e}",
        hard_infeasibility(&de, &dx0)?,
        hard_infeasibility(&di, &dx0)?
    );
    let ci = closed_loop(&si, &x0, 15.0)?;
    let ce = closed_loop(&se, &x0, 15.0)?;
    for (name, c) in [("Ω_tᵃ", &ci), ("equality", &ce)] {
        println!(
            "closed loop ({name}): final |y − y_t| = {:.2e} m, steps with active slack {}, max |p_i| {:.3} m, max |u| {:.3}, statuses {:?}",
            c.final_err, c.slack_steps, c.max_abs_p, c.max_u, c.statuses
        );
    }
    // Picture.
    for f in FONTS {
        if let Ok(bytes) = std::fs::read(f) {
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                break;
            }
        }
    }
    if let Some(p) = std::path::Path::new(&out).parent() {
        std::fs::create_dir_all(p)?;
    }
    let root = BitMapBackend::new(&out, (1400, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| anyhow::anyhow!("{x:?}"))?;
    let (l, r) = root.split_horizontally(700);
    panel(
        &l,
        &ga,
        &format!(
            "(a) ball rolling at ṗ=(0,{v}) m/s: eq {ea}, Ω_tᵃ {ia} of {}",
            n * n
        ),
        ("p1 [m]", "p2 [m]"),
        Some((&ci.path, &ce.path)),
    )?;
    panel(
        &r,
        &gb,
        &format!("(b) phase plane, p2=0: eq {eb}, Ω_tᵃ {ib} of {}", n * n),
        ("p1 [m]", "ṗ1 [m/s]"),
        None,
    )?;
    root.present().map_err(|x| anyhow::anyhow!("{x:?}"))?;
    println!("wrote {out}");
    Ok(())
}
