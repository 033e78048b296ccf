//! Runs a closed loop of the controller and exports, for an external solver
//! comparison (`scripts/ipopt_compare.py`), the problem data once and, per step,
//! the state, target, obstacles, our wall time, iteration counts, V_N and plan:
//!
//! ```text
//! cargo run --release -p controller --example export_steps -- SCENARIO.toml OUT.json [steps]
//! ```
//!
//! `steps` defaults to 300. The state is propagated with the controller's own
//! prediction model (the first predicted state x(1) of the returned plan), so
//! every exported state is exactly the one our controller saw.
//!
//! Obstacles: scenarios with a `[sensor]` map get the paper's idealised lidar,
//! one `sphere_radius` sphere at the closest point of every map obstacle within
//! `range` of the position (lidar-sim's `exact` mode without its BVH). The UAV
//! starts at the scenario's x0 lifted to z = 2.5 m, under the first box of
//! `maps/cluttered.json` (bottom at z = 6 m), so obstacles are in range from the
//! first step on.
//!
//! All matrices are row-major nested lists, everything in the deviation
//! coordinates of the design (δx = x − x_eq, δu = u − u_eq) except the states,
//! targets, obstacles and first inputs of the steps, which are absolute.
//! Infinite bounds are written as `null`.

use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use common::map::Map;
use common::msg::Obstacle;
use common::scenario::{ModelKind, Scenario};
use common::stats;
use controller::control::convert_obstacle;
use controller::design::{Design, TerminalKind};
use controller::penalty::KeepOut;
use controller::problem::StaticRegion;
use controller::{Controller, Status};
use nalgebra::DMatrix;
use serde_json::{Value, json};

/// Runs a closed loop of the controller (on its own prediction model) and
/// exports the problem data once and, per step, the state, target, obstacles,
/// wall time, iteration counts, V_N and plan, for `scripts/ipopt_compare.py`.
#[derive(Parser, Debug)]
struct Args {
    /// The scenario.
    scenario: PathBuf,
    /// The JSON file written.
    out: PathBuf,
    /// Steps.
    #[arg(default_value_t = 300)]
    steps: usize,
}

/// Start height of the UAV, m (under the overhang of `maps/cluttered.json`).
const UAV_START_Z: f64 = 2.5;

fn mat(m: &DMatrix<f64>) -> Value {
    let rows: Vec<Vec<f64>> = (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect())
        .collect();
    json!(rows)
}

fn keep_out(k: &KeepOut, d: usize) -> Value {
    let v = |a: &[f64; 3]| a[..d].to_vec();
    let m = |a: &[[f64; 3]; 3]| -> Vec<Vec<f64>> { a[..d].iter().map(&v).collect() };
    match k {
        KeepOut::Sphere { c, r } => json!({"type": "sphere", "c": v(c), "r": r}),
        KeepOut::Ellipsoid { c, e } => json!({"type": "ellipsoid", "c": v(c), "e": m(e)}),
        KeepOut::Box { c, h, rot, margin } => {
            json!({"type": "box", "c": v(c), "h": v(h), "rot": m(rot), "margin": margin})
        }
    }
}

fn problem_json(c: &Controller, s: &Scenario) -> Value {
    let d: &Design = c.design();
    let pb = c.problem();
    let dd = pb.d();
    let statics: Vec<Value> = pb
        .statics
        .iter()
        .map(|r| match r {
            StaticRegion::Out(k, mu) => json!({"kind": "out", "mu": mu, "region": keep_out(k, dd)}),
            StaticRegion::In(k, mu) => {
                let es: Vec<Vec<Vec<f64>>> = k
                    .es
                    .iter()
                    .map(|e| e[..dd].iter().map(|r| r[..dd].to_vec()).collect())
                    .collect();
                json!({"kind": "in", "mu": mu, "c": k.c[..dd].to_vec(), "es": es, "margin": k.margin})
            }
        })
        .collect();
    let t = &d.terminal;
    json!({
        "model": s.plant.model,
        "nx": d.nx, "nu": d.nu, "ny": d.ny, "ntheta": d.ntheta,
        "N": d.horizon, "ts": d.ts, "discretization": d.discretization,
        "A": mat(&d.a), "B": mat(&d.b), "C": mat(&d.c), "D": mat(&d.d),
        "x_eq": d.x_eq.as_slice(), "u_eq": d.u_eq.as_slice(), "y_eq": d.y_eq.as_slice(),
        "Q": mat(&d.q), "R": mat(&d.r), "P": mat(&d.p_term), "kappa": mat(&d.kappa),
        "K": mat(&d.k),
        "M_x": mat(&d.m_x), "M_u": mat(&d.m_u), "M_y": mat(&d.m_y),
        "u_lo": d.u_lo, "u_hi": d.u_hi, "x_lo": d.x_lo, "x_hi": d.x_hi,
        "rows_h": mat(&d.rows_h), "rows_rhs": d.rows_rhs,
        "lambda": d.lambda,
        "terminal": {
            "kind": match t.kind { TerminalKind::Equality => "equality", TerminalKind::Polyhedron => "polyhedron" },
            "g_x": mat(&t.g_x), "g_theta": mat(&t.g_theta), "rhs": t.rhs.as_slice(),
        },
        "avoid_outputs": pb.outputs,
        "epsilon": if pb.eps2 { 2 } else { 1 },
        "static_regions": statics,
        "sensed_mu": pb.sensed_mu,
        "margin": pb.margin,
        "max_sensed": pb.max_sensed,
        "soft_weight": pb.soft_weight,
        "solver": s.controller.solver,
        "budget_s": s.controller.budget_s(),
    })
}

/// One sphere at the closest point of every map obstacle within range.
fn sense(map: Option<&(Map, f64, f64)>, p: [f64; 3]) -> Vec<Obstacle> {
    let Some((map, range, radius)) = map else {
        return Vec::new();
    };
    map.obstacles
        .iter()
        .filter_map(|o| {
            let q = o.shape.closest_point(p);
            let dist = (0..3).map(|i| (q[i] - p[i]).powi(2)).sum::<f64>().sqrt();
            (dist <= *range).then(|| Obstacle::sphere(q, *radius))
        })
        .collect()
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let steps = args.steps;
    let s = Scenario::load(&args.scenario)?;
    let mut c = Controller::from_scenario(&s)?;
    let map = match &s.sensor {
        Some(sc) => Some((Map::load(&s.resolve(&sc.map))?, sc.range, sc.sphere_radius)),
        None => None,
    };
    let pos_idx = s
        .sensor
        .as_ref()
        .map_or([0, 1, 2], |sc| sc.position_indices);
    let mut x = s.plant.x0.clone();
    if s.plant.model == ModelKind::Quadrotor {
        x[2] = UAV_START_Z;
    }
    let target = s.controller.target.clone();
    let budget = Duration::from_secs_f64(s.controller.budget_s());
    let (nx, margin, cap) = (c.nx(), c.problem().margin, c.problem().max_sensed);
    let dd = c.problem().d();
    let x_eq: Vec<f64> = c.design().x_eq.iter().copied().collect();
    let mut out_steps = Vec::with_capacity(steps);
    let mut with_obstacles = 0usize;
    for k in 0..steps {
        let obs = sense(map.as_ref(), pos_idx.map(|i| x[i]));
        if obs.len() > cap {
            anyhow::bail!(
                "step {k}: {} obstacles in range but the controller keeps only the nearest {cap}; \
                 the export would not know which",
                obs.len()
            );
        }
        with_obstacles += usize::from(!obs.is_empty());
        let given: Vec<Value> = obs
            .iter()
            .filter_map(|o| convert_obstacle(o, margin))
            .map(|ko| keep_out(&ko, dd))
            .collect();
        let o = c.step(&x, &obs, &target, budget).clone();
        if o.status == Status::SafeStop {
            anyhow::bail!("step {k}: controller safe stop; no plan to export");
        }
        let plan = c.plan();
        out_steps.push(json!({
            "k": k,
            "x": x,
            "target": target,
            "obstacles": given,
            "time_us": o.solve_time.as_secs_f64() * 1e6,
            "qp_time_us": o.qp_time.as_secs_f64() * 1e6,
            "sqp_iters": o.sqp_iters,
            "qp_iters": o.qp_iters,
            "status": format!("{:?}", o.status),
            "cost": o.cost,
            "cost_parts": {"stage": o.cost_stage, "offset": o.cost_offset, "avoid": o.cost_avoid, "soft": o.cost_soft},
            "u0": o.u,
            "plan_u": plan.u,
            "plan_theta": plan.theta,
        }));
        x = (0..nx).map(|i| x_eq[i] + plan.x[nx + i]).collect();
    }
    let doc = json!({
        "scenario": args.scenario.display().to_string(),
        "problem": problem_json(&c, &s),
        "steps": out_steps,
    });
    std::fs::write(&args.out, serde_json::to_string(&doc)?)?;
    let mut t: Vec<f64> = doc["steps"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|v| v["time_us"].as_f64())
        .collect();
    stats::sort_samples(&mut t);
    eprintln!(
        "exported {steps} steps ({with_obstacles} with obstacles) to {}; median step {:.0} µs",
        args.out.display(),
        stats::percentile(&t, 50.0).unwrap_or(f64::NAN)
    );
    Ok(())
}
