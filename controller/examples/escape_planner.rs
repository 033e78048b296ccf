//! Times the escape planner on the UAV's grid (48 × 30 × 20 m, `cell_m`), around a
//! remembered block face of `n` balls: a whole plan in one call, and the same plan
//! sliced by the per-call budget (calls, longest call).
//!
//! `cargo run --release -p controller --example escape_planner -- [--balls N] [--cell M] [--budget-ms B] [--repeat R]`

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use controller::escape::memory::Remembered;
use controller::escape::planner::{GridSpec, PlanState, Planner};

fn arg(args: &[String], name: &str, default: f64) -> Result<f64> {
    match args.iter().position(|a| a == name) {
        None => Ok(default),
        Some(i) => {
            let v: f64 = args
                .get(i + 1)
                .with_context(|| format!("{name} needs a value"))?
                .parse()
                .with_context(|| format!("{name}: not a number"))?;
            if !(v.is_finite() && v > 0.0) {
                bail!("{name} = {v} must be > 0");
            }
            Ok(v)
        }
    }
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n = arg(&args, "--balls", 1024.0)? as usize;
    let cell = arg(&args, "--cell", 1.0)?;
    let budget = Duration::from_secs_f64(arg(&args, "--budget-ms", 1.0)? * 1e-3);
    let repeat = arg(&args, "--repeat", 20.0)? as usize;
    let (lo, hi) = ([-24.0, -15.0, 0.0], [24.0, 15.0, 20.0]);
    let spec = GridSpec::covering(&lo, &hi, cell);
    let mut p = Planner::new(spec, &lo, &hi, 1.5, n);
    // Balls on the block's face x = −1.5, |y| ≤ 4, 6 ≤ z ≤ 14 (a square lattice).
    let side = (n as f64).sqrt().ceil() as usize;
    let balls: Vec<Remembered> = (0..n)
        .map(|k| Remembered {
            center: [
                -1.5,
                -4.0 + 8.0 * (k % side) as f64 / side as f64,
                6.0 + 8.0 * (k / side) as f64 / side as f64,
            ],
            radius: 2.0,
            last_seen: 0.0,
        })
        .collect();
    let (start, goal) = ([-3.5, 0.0, 10.0], [17.0, 0.0, 10.0]);
    let mut whole = Vec::with_capacity(repeat);
    let mut calls = Vec::with_capacity(repeat);
    let mut call_us = Vec::new();
    let mut len = 0.0;
    for _ in 0..repeat {
        p.begin(&balls, &start, &goal);
        let t0 = Instant::now();
        let s = p.run(t0 + Duration::from_secs(60));
        whole.push(t0.elapsed());
        if s != PlanState::Found {
            bail!("no path: {s:?}");
        }
        len = p.path_length();
        p.begin(&balls, &start, &goal);
        let mut k = 0;
        loop {
            let t = Instant::now();
            let s = p.run(t + budget);
            call_us.push(t.elapsed().as_secs_f64() * 1e6);
            k += 1;
            if s != PlanState::InProgress {
                break;
            }
        }
        calls.push(k);
    }
    whole.sort();
    call_us.sort_by(f64::total_cmp);
    let pct = |q: f64| call_us[((call_us.len() - 1) as f64 * q).round() as usize];
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    println!(
        "grid {}x{}x{} cells of {cell} m, {n} balls: path {len:.1} m; whole plan p50 {:.0} us, max {:.0} us; \
         sliced at {:.0} us: {}..{} calls, call p50 {:.0} us, p99 {:.0} us, max {:.0} us",
        spec.n[0],
        spec.n[1],
        spec.n[2],
        us(whole[whole.len() / 2]),
        us(whole[whole.len() - 1]),
        us(budget),
        calls.iter().min().unwrap_or(&0),
        calls.iter().max().unwrap_or(&0),
        pct(0.5),
        pct(0.99),
        pct(1.0)
    );
    Ok(())
}
