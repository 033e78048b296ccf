//! Never stuck: stall detection, a memory of what was seen, and detours out of the
//! avoidance penalty's local minima (`[controller.escape]`).
//!
//! The paper's MPC is unchanged underneath: this layer only chooses the set-point
//! y_t it is given, so the MPC's guarantees (safety, convergence to the best
//! reachable artificial target) hold for every waypoint.
//!
//! * [`stall`]: the vehicle is stalled when y and y_a stopped moving over a window,
//!   ‖y_a − y_t‖ is well above zero and a sensed obstacle is in contact with the plan.
//!   Always on: it only reads the step's outcome, and is reported in
//!   `controller_summary.json` (key `stall`) — a stall, never a convergence.
//! * [`memory`] (with `enabled`): the sensed obstacles, bounded by count and age.
//! * [`planner`] (with `enabled`): when stalled, A* over the remembered obstacles
//!   inflated by `clearance_m` and the output bounds, within `planner_budget_ms` per
//!   step (the MPC's budget shrinks by the time used, so the step's deadline holds).
//!   The waypoint fed to the MPC is `lookahead_m` ahead along the path; the user's
//!   target is handed back as soon as the segment from y to it keeps the clearance
//!   from everything remembered. While on a detour a new plan starts every `replan_s`
//!   (the memory grows as the vehicle moves).

mod heap;
pub mod memory;
pub mod planner;
pub mod stall;

use std::time::{Duration, Instant};

use common::msg::Obstacle;
use common::scenario::{EscapeConfig, MAX_ESCAPE_CELLS, Scenario};

use crate::control::StepOutcome;
use crate::design::{Design, DesignError};
use memory::Memory;
use planner::{GridSpec, PlanState, Planner};
use stall::{StallDetector, StallReport, StallThresholds};

/// Telemetry flag: the step was stalled (set only with `escape.enabled`).
pub const FLAG_STALLED: u32 = 64;
/// Telemetry flag: a detour's waypoint is the set-point (set only with `escape.enabled`).
pub const FLAG_DETOUR: u32 = 128;

/// What the detours did over the run (`controller_summary.json`, key `escape`).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct EscapeReport {
    /// Detours started (a path found while on the user's target).
    pub detours: u64,
    /// Plans started.
    pub plans: u64,
    /// Plans that found a path.
    pub paths_found: u64,
    /// Plans that found none.
    pub no_path: u64,
    /// Times the user's target was handed back (the line to it clear).
    pub handbacks: u64,
    /// Steps with a waypoint as the set-point.
    pub detour_steps: u64,
    /// Planner calls (steps on which the planner worked).
    pub planner_calls: u64,
    /// Longest planner call, µs.
    pub planner_us_max: f64,
    /// Planner time over the run, µs.
    pub planner_us_total: f64,
    /// Most entries the memory held.
    pub memory_max_entries: usize,
    /// The memory's capacity.
    pub memory_capacity: usize,
    /// Entries replaced because the memory was full.
    pub memory_evicted: u64,
    /// Entries forgotten for their age.
    pub memory_expired: u64,
}

/// The detour machinery, allocated only with `escape.enabled`.
#[derive(Debug, Clone)]
struct Detour {
    memory: Memory,
    planner: Planner,
    clearance: f64,
    budget: Duration,
    replan_s: f64,
    lookahead: f64,
    /// A waypoint is the set-point.
    active: bool,
    /// The path followed (cell centres), the index nearest to y, the last plan's time.
    path: Vec<[f64; 3]>,
    progress: usize,
    planned_at: f64,
    report: EscapeReport,
}

/// The escape layer between the user's target and the MPC.
#[derive(Debug, Clone)]
pub struct Escape {
    outs: Vec<usize>,
    nx: usize,
    nu: usize,
    /// Rows of C and D for the avoidance outputs (d·nx, d·nu), and the equilibrium.
    c_rows: Vec<f64>,
    d_rows: Vec<f64>,
    x_eq: Vec<f64>,
    u_eq: Vec<f64>,
    y_eq: Vec<f64>,
    contact_m: f64,
    detector: StallDetector,
    detour: Option<Detour>,
    /// The set-point in force (ny) and the last input (nu).
    set_point: Vec<f64>,
    last_u: Vec<f64>,
    planner_us: f64,
    /// Extra `controller.csv` values of the newest step.
    values: Vec<f64>,
}

impl Escape {
    /// The layer for a validated scenario and its design.
    pub fn new(s: &Scenario, design: &Design) -> Result<Escape, DesignError> {
        let c = &s.controller.escape;
        let outs = s.controller.avoidance_outputs(design.ny);
        let d = outs.len().min(3);
        let (nx, nu) = (design.nx, design.nu);
        let mut c_rows = Vec::with_capacity(d * nx);
        let mut d_rows = Vec::with_capacity(d * nu);
        for &o in &outs[..d] {
            c_rows.extend((0..nx).map(|j| design.c[(o, j)]));
            d_rows.extend((0..nu).map(|j| design.d[(o, j)]));
        }
        let detour = if c.enabled {
            Some(Detour::new(c, design, &outs[..d])?)
        } else {
            None
        };
        let n_values = if c.enabled { 4 + d } else { 0 };
        Ok(Escape {
            nx,
            nu,
            c_rows,
            d_rows,
            x_eq: design.x_eq.iter().copied().collect(),
            u_eq: design.u_eq.iter().copied().collect(),
            y_eq: outs[..d].iter().map(|&o| design.y_eq[o]).collect(),
            outs: outs[..d].to_vec(),
            contact_m: c.stall_contact_m,
            detector: StallDetector::new(StallThresholds::from_config(c, s.controller.ts), d),
            detour,
            set_point: s.controller.target.clone(),
            last_u: design.u_eq.iter().copied().collect(),
            planner_us: 0.0,
            values: vec![0.0; n_values],
        })
    }

    /// Whether detours are planned (`escape.enabled`).
    pub fn enabled(&self) -> bool {
        self.detour.is_some()
    }

    /// Forgets the run: the window, the memory, the detour and the reports.
    pub fn reset(&mut self) {
        self.detector.reset();
        if let Some(dt) = &mut self.detour {
            dt.memory.clear();
            dt.planner.cancel();
            dt.active = false;
            dt.report = EscapeReport {
                memory_capacity: dt.memory.capacity(),
                ..EscapeReport::default()
            };
        }
    }

    /// y on the avoidance outputs from the state x and the last input.
    fn output(&self, x: &[f64], y: &mut [f64; 3]) {
        for (i, yi) in y.iter_mut().enumerate().take(self.outs.len()) {
            let cx: f64 = (0..self.nx)
                .map(|j| self.c_rows[i * self.nx + j] * (x[j] - self.x_eq[j]))
                .sum();
            let du: f64 = (0..self.nu)
                .map(|j| self.d_rows[i * self.nu + j] * (self.last_u[j] - self.u_eq[j]))
                .sum();
            *yi = self.y_eq[i] + cx + du;
        }
    }

    /// The set-point for this step at simulation time `t`, state `x` (finite, nx),
    /// with the obstacles sensed now and the user's target: the target itself, or a
    /// detour's waypoint on the avoidance outputs. Also returns the planner's time,
    /// which the caller takes from the MPC's budget.
    pub fn set_point<'a>(
        &'a mut self,
        t: f64,
        x: &[f64],
        sensed: &[Obstacle],
        target: &'a [f64],
    ) -> (&'a [f64], Duration) {
        let d = self.outs.len();
        let mut y = [0.0; 3];
        self.output(x, &mut y);
        let stalled = self.detector.stalled();
        let mut goal = [0.0; 3];
        for (g, &o) in goal.iter_mut().zip(&self.outs) {
            *g = target[o];
        }
        let Some(dt) = &mut self.detour else {
            return (target, Duration::ZERO);
        };
        let used = dt.advance(t, &y[..d], &goal[..d], sensed, stalled);
        self.planner_us = used.as_secs_f64() * 1e6;
        self.set_point.copy_from_slice(target);
        if dt.active {
            let w = dt.waypoint(&y[..d], &goal[..d]);
            for (k, &o) in self.outs.iter().enumerate() {
                self.set_point[o] = w[k];
            }
            (&self.set_point, used)
        } else {
            (target, used)
        }
    }

    /// Takes the step's outcome: feeds the stall detector (y from `x` and the input,
    /// y_a, the set-point in force — the waypoint on a detour, else the user's
    /// `target` — and contact with `sensed`). Returns the telemetry flags of the
    /// layer (none without `escape.enabled`).
    pub fn observe(
        &mut self,
        t: f64,
        x: &[f64],
        out: &StepOutcome,
        sensed: &[Obstacle],
        target: &[f64],
    ) -> u32 {
        let on_detour = self.detour.as_ref().is_some_and(|d| d.active);
        let set_point: &[f64] = if on_detour { &self.set_point } else { target };
        if out.u.len() == self.nu {
            self.last_u.copy_from_slice(&out.u);
        }
        let (mut y, mut ya, mut sp) = ([0.0; 3], [0.0; 3], [0.0; 3]);
        let d = self.outs.len();
        for (k, &o) in self.outs.iter().enumerate() {
            ya[k] = out.y_a.get(o).copied().unwrap_or(f64::NAN);
            sp[k] = set_point.get(o).copied().unwrap_or(f64::NAN);
        }
        self.output(x, &mut y);
        let contact = stall::in_contact(sensed, &y[..d], &ya[..d], out.cost_avoid, self.contact_m);
        let stalled = self
            .detector
            .update(t, &y[..d], &ya[..d], &sp[..d], contact);
        let Some(dt) = &mut self.detour else {
            return 0;
        };
        if dt.active {
            dt.report.detour_steps += 1;
        }
        self.values[0] = f64::from(u8::from(stalled));
        self.values[1] = f64::from(u8::from(dt.active));
        self.values[2..2 + d].copy_from_slice(&sp[..d]);
        self.values[2 + d] = self.planner_us;
        self.values[3 + d] = dt.memory.entries().len() as f64;
        self.planner_us = 0.0;
        (if stalled { FLAG_STALLED } else { 0 }) | (if dt.active { FLAG_DETOUR } else { 0 })
    }

    /// Names of the extra `controller.csv` columns (none without `escape.enabled`):
    /// `stalled`, `detour`, `waypoint0..` (the avoidance outputs of the set-point in
    /// force), `planner_us`, `memory`.
    pub fn columns(&self) -> Vec<String> {
        if !self.enabled() {
            return Vec::new();
        }
        let mut c = vec!["stalled".to_string(), "detour".to_string()];
        c.extend((0..self.outs.len()).map(|i| format!("waypoint{i}")));
        c.push("planner_us".into());
        c.push("memory".into());
        c
    }

    /// The extra `controller.csv` values of the newest step (see [`Escape::columns`]).
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// The stall detector's report.
    pub fn stall_report(&self) -> StallReport {
        self.detector.report()
    }

    /// The detours' report (`None` without `escape.enabled`).
    pub fn escape_report(&self) -> Option<EscapeReport> {
        self.detour.as_ref().map(|d| EscapeReport {
            memory_evicted: d.memory.evicted,
            memory_expired: d.memory.expired,
            ..d.report
        })
    }
}

impl Detour {
    fn new(c: &EscapeConfig, design: &Design, outs: &[usize]) -> Result<Detour, DesignError> {
        let (lo, hi) = output_hull(design, outs);
        if let Some(i) = (0..outs.len()).find(|&i| !(lo[i].is_finite() && hi[i].is_finite())) {
            return Err(DesignError::Invalid(format!(
                "controller.escape.enabled = true: output {} has no finite bounds \
                 (controller.x_min/x_max, u_min/u_max); the planner's grid covers them",
                outs[i]
            )));
        }
        let spec = GridSpec::covering(&lo, &hi, c.cell_m);
        let cells = spec.cells() as f64;
        if cells > MAX_ESCAPE_CELLS {
            return Err(DesignError::Invalid(format!(
                "controller.escape.cell_m = {}: the planner's grid over the output bounds \
                 would have {cells} cells, more than {MAX_ESCAPE_CELLS}",
                c.cell_m
            )));
        }
        Ok(Detour {
            memory: Memory::new(
                c.memory_size,
                c.memory_merge_m,
                c.memory_max_age_s,
                outs.len(),
            ),
            planner: Planner::new(spec, &lo, &hi, c.clearance_m, c.memory_size),
            clearance: c.clearance_m,
            budget: Duration::from_secs_f64(c.planner_budget_ms * 1e-3),
            replan_s: c.replan_s,
            lookahead: c.lookahead_m,
            active: false,
            path: Vec::with_capacity(spec.cells()),
            progress: 0,
            planned_at: f64::NEG_INFINITY,
            report: EscapeReport {
                memory_capacity: c.memory_size,
                ..EscapeReport::default()
            },
        })
    }

    /// Remembers what is sensed, starts and runs plans, hands the target back.
    /// Returns the planner's time.
    fn advance(
        &mut self,
        t: f64,
        y: &[f64],
        goal: &[f64],
        sensed: &[Obstacle],
        stalled: bool,
    ) -> Duration {
        self.memory.expire(t);
        self.memory.observe(t, sensed);
        let r = &mut self.report;
        r.memory_max_entries = r.memory_max_entries.max(self.memory.entries().len());
        if self.active && self.memory.segment_clear(y, goal, self.clearance) {
            self.active = false;
            self.planner.cancel();
            self.report.handbacks += 1;
        }
        let idle = self.planner.state() != PlanState::InProgress;
        let due = t - self.planned_at >= self.replan_s;
        if idle && due && (stalled || self.active) {
            self.planner.begin(self.memory.entries(), y, goal);
            self.planned_at = t;
            self.report.plans += 1;
        }
        if self.planner.state() != PlanState::InProgress {
            return Duration::ZERO;
        }
        let t0 = Instant::now();
        let state = self.planner.run(t0 + self.budget);
        let used = t0.elapsed();
        let us = used.as_secs_f64() * 1e6;
        self.report.planner_calls += 1;
        self.report.planner_us_total += us;
        self.report.planner_us_max = self.report.planner_us_max.max(us);
        match state {
            PlanState::Found => {
                self.report.paths_found += 1;
                self.path.clear();
                self.path
                    .extend((0..self.planner.path_len()).map(|i| self.planner.path_point(i)));
                self.progress = 0;
                if !self.active {
                    self.report.detours += 1;
                }
                self.active = true;
                self.planner.cancel();
            }
            PlanState::NoPath => {
                self.report.no_path += 1;
                self.planner.cancel();
            }
            PlanState::InProgress | PlanState::Idle => {}
        }
        used
    }

    /// The waypoint: `lookahead` ahead along the path of its point nearest to y (the
    /// search for it only moves forward); the user's target past the path's end.
    fn waypoint(&mut self, y: &[f64], goal: &[f64]) -> [f64; 3] {
        let d = y.len();
        let n = self.path.len();
        let mut w = [0.0; 3];
        w[..d].copy_from_slice(goal);
        if n == 0 {
            return w;
        }
        let window = (self.progress + 32).min(n);
        let near = |p: &[f64; 3]| stall::dist(&p[..d], y);
        let mut best = self.progress;
        for i in self.progress..window {
            if near(&self.path[i]) < near(&self.path[best]) {
                best = i;
            }
        }
        self.progress = best;
        let mut left = self.lookahead;
        for i in best..n - 1 {
            let seg = stall::dist(&self.path[i][..d], &self.path[i + 1][..d]);
            if seg >= left {
                let s = left / seg;
                for (k, wk) in w.iter_mut().enumerate().take(d) {
                    *wk = self.path[i][k] + s * (self.path[i + 1][k] - self.path[i][k]);
                }
                return w;
            }
            left -= seg;
        }
        w
    }
}

/// The interval hull of the avoidance outputs over the design's state and input
/// bounds (absolute).
fn output_hull(d: &Design, outs: &[usize]) -> (Vec<f64>, Vec<f64>) {
    let mut lo = Vec::with_capacity(outs.len());
    let mut hi = Vec::with_capacity(outs.len());
    for &i in outs {
        let (l, h) = d.output_interval(i);
        lo.push(l);
        hi.push(h);
    }
    (lo, hi)
}

#[cfg(test)]
mod tests;
