//! The detour planner: A* on a 2-D or 3-D grid over the output bounds, around the
//! remembered obstacles inflated by the clearance.
//!
//! A cell is free when its centre keeps `clearance_m` from every remembered ball's
//! surface and from the bounds (the interval hull of the outputs over Z). A move
//! (8- or 26-neighbour, Euclidean length) enters a free cell, the goal, or — only to
//! climb out of the inflated zone the vehicle stalls in — a cell whose clearance is
//! not smaller than the current one's. The Euclidean heuristic is consistent, so the
//! first time the goal is taken from the open set its path is shortest.
//!
//! A plan is resumable: [`Planner::run`] works until its deadline and returns
//! [`PlanState::InProgress`]; the next call continues (first resetting the
//! clearance field, then marking the remembered balls, then searching). Every buffer
//! is allocated once, one slot per cell: the open set is an indexed heap, and the
//! per-cell state is stamped with the plan's generation instead of being cleared.

use std::time::Instant;

use super::heap::CellHeap;
use super::memory::Remembered;

/// How far a plan has come.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlanState {
    /// No plan started.
    Idle,
    /// The plan needs more time: call [`Planner::run`] again.
    InProgress,
    /// A path was found ([`Planner::path_len`], [`Planner::path_point`]).
    Found,
    /// The goal cannot be reached on the grid.
    NoPath,
}

/// Phase of a resumable plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Idle,
    /// Copying the bounds' clearance into the field, from cell `next`.
    Reset {
        next: usize,
    },
    /// Marking remembered ball `next`.
    Mark {
        next: usize,
    },
    Search,
    Done(PlanState),
}

/// Cells copied between two deadline checks.
const RESET_CHUNK: usize = 16_384;
/// Balls marked between two deadline checks (each touches ≤ (2·reach/cell + 1)³ cells).
const MARK_CHUNK: usize = 4;
/// Cell expansions between two deadline checks.
const SEARCH_CHUNK: usize = 32;

/// The grid: lower corner, cell edge and cells per axis (1 on unused axes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridSpec {
    /// Lower corner of cell 0, m.
    pub lo: [f64; 3],
    /// Cell edge, m.
    pub cell: f64,
    /// Cells per axis.
    pub n: [usize; 3],
}

impl GridSpec {
    /// The grid covering the box [lo, hi] (d ≤ 3 axes) with cells of edge `cell`.
    pub fn covering(lo: &[f64], hi: &[f64], cell: f64) -> GridSpec {
        let mut g = GridSpec {
            lo: [0.0; 3],
            cell,
            n: [1; 3],
        };
        for i in 0..lo.len().min(3) {
            g.lo[i] = lo[i];
            g.n[i] = ((hi[i] - lo[i]) / cell).ceil().max(1.0) as usize;
        }
        g
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.n[0] * self.n[1] * self.n[2]
    }

    fn coords(&self, c: usize) -> [usize; 3] {
        [
            c % self.n[0],
            (c / self.n[0]) % self.n[1],
            c / (self.n[0] * self.n[1]),
        ]
    }

    fn index(&self, i: [usize; 3]) -> usize {
        i[0] + self.n[0] * (i[1] + self.n[1] * i[2])
    }

    /// Centre of cell `c` (unused axes at their lower corner).
    pub fn center(&self, c: usize) -> [f64; 3] {
        let i = self.coords(c);
        let mut p = self.lo;
        for a in 0..3 {
            if self.n[a] > 1 {
                p[a] += (i[a] as f64 + 0.5) * self.cell;
            }
        }
        p
    }

    /// The cell containing `p` (clamped into the grid).
    pub fn cell_of(&self, p: &[f64]) -> usize {
        let mut i = [0usize; 3];
        for a in 0..p.len().min(3) {
            let k = ((p[a] - self.lo[a]) / self.cell).floor();
            i[a] = if k.is_finite() {
                (k.max(0.0) as usize).min(self.n[a] - 1)
            } else {
                0
            };
        }
        self.index(i)
    }
}

/// Resumable A* planner with buffers allocated once.
#[derive(Debug, Clone)]
pub struct Planner {
    spec: GridSpec,
    clearance: f32,
    /// Clearance of each cell centre from the bounds (fixed).
    bound_clear: Vec<f32>,
    /// Clearance of each cell centre from the bounds and the plan's balls.
    clear: Vec<f32>,
    g: Vec<f32>,
    parent: Vec<u32>,
    seen: Vec<u32>,
    closed: Vec<u32>,
    generation: u32,
    open: CellHeap,
    /// The plan's snapshot of the memory (capacity: the memory's).
    balls: Vec<Remembered>,
    start: usize,
    goal: usize,
    phase: Phase,
    /// The path found, start → goal (cells).
    path: Vec<u32>,
    /// Neighbour offsets and their lengths.
    moves: Vec<([i32; 3], f32)>,
}

impl Planner {
    /// A planner on `spec` over the box [lo, hi] (d axes), keeping `clearance` from
    /// the bounds and the balls; room for `memory` balls.
    pub fn new(spec: GridSpec, lo: &[f64], hi: &[f64], clearance: f64, memory: usize) -> Planner {
        let n = spec.cells();
        let d = lo.len().min(3);
        let bound_clear = (0..n)
            .map(|c| {
                let p = spec.center(c);
                (0..d)
                    .map(|a| (p[a] - lo[a]).min(hi[a] - p[a]))
                    .fold(f64::INFINITY, f64::min) as f32
            })
            .collect();
        let mut moves = Vec::with_capacity(26);
        let span = |a: usize| if spec.n[a] > 1 { -1..=1 } else { 0..=0 };
        for dz in span(2) {
            for dy in span(1) {
                for dx in span(0) {
                    if (dx, dy, dz) != (0, 0, 0) {
                        let len = ((dx * dx + dy * dy + dz * dz) as f64).sqrt() * spec.cell;
                        moves.push(([dx, dy, dz], len as f32));
                    }
                }
            }
        }
        Planner {
            spec,
            clearance: clearance as f32,
            bound_clear,
            // Non-zero fills touch every page now, not on the first plan.
            clear: vec![f32::INFINITY; n],
            g: vec![f32::INFINITY; n],
            parent: vec![u32::MAX; n],
            seen: vec![u32::MAX; n],
            closed: vec![u32::MAX; n],
            generation: 0,
            open: CellHeap::new(n),
            balls: Vec::with_capacity(memory),
            start: 0,
            goal: 0,
            phase: Phase::Idle,
            path: Vec::with_capacity(n),
            moves,
        }
    }

    /// The grid.
    pub fn spec(&self) -> &GridSpec {
        &self.spec
    }

    /// Starts a plan from `start` to `goal` around `balls` (at most the memory's
    /// capacity are taken); the work happens in [`Planner::run`].
    pub fn begin(&mut self, balls: &[Remembered], start: &[f64], goal: &[f64]) {
        self.balls.clear();
        let room = self.balls.capacity();
        self.balls
            .extend_from_slice(&balls[..balls.len().min(room)]);
        self.start = self.spec.cell_of(start);
        self.goal = self.spec.cell_of(goal);
        self.path.clear();
        self.open.clear();
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 || self.generation == u32::MAX {
            // Stamps wrapped: clear them once so no stale stamp matches.
            self.seen.fill(0);
            self.closed.fill(0);
            self.generation = 1;
        }
        self.phase = Phase::Reset { next: 0 };
    }

    /// Drops the plan in progress (or the finished one's state; its path stays).
    pub fn cancel(&mut self) {
        self.phase = Phase::Idle;
    }

    /// Where the plan stands.
    pub fn state(&self) -> PlanState {
        match self.phase {
            Phase::Idle => PlanState::Idle,
            Phase::Done(s) => s,
            _ => PlanState::InProgress,
        }
    }

    /// Works on the plan until it is done or `deadline` passes.
    pub fn run(&mut self, deadline: Instant) -> PlanState {
        loop {
            match self.phase {
                Phase::Idle | Phase::Done(_) => return self.state(),
                Phase::Reset { next } => {
                    let end = (next + RESET_CHUNK).min(self.clear.len());
                    self.clear[next..end].copy_from_slice(&self.bound_clear[next..end]);
                    self.phase = if end == self.clear.len() {
                        Phase::Mark { next: 0 }
                    } else {
                        Phase::Reset { next: end }
                    };
                }
                Phase::Mark { next } => {
                    let end = (next + MARK_CHUNK).min(self.balls.len());
                    for b in next..end {
                        self.mark(b);
                    }
                    self.phase = if end == self.balls.len() {
                        self.open_start();
                        Phase::Search
                    } else {
                        Phase::Mark { next: end }
                    };
                }
                Phase::Search => {
                    if let Some(s) = self.search(SEARCH_CHUNK) {
                        self.phase = Phase::Done(s);
                    }
                }
            }
            if Instant::now() >= deadline {
                return self.state();
            }
        }
    }

    /// Lowers the clearance of the cells near ball `b` to their distance from its surface.
    fn mark(&mut self, b: usize) {
        let ball = self.balls[b];
        let s = self.spec;
        let reach = ball.radius + self.clearance as f64 + s.cell;
        let mut lo = [0usize; 3];
        let mut hi = [0usize; 3];
        for a in 0..3 {
            if s.n[a] == 1 {
                continue;
            }
            let f = |v: f64| {
                ((v - s.lo[a]) / s.cell)
                    .floor()
                    .clamp(0.0, (s.n[a] - 1) as f64)
            };
            lo[a] = f(ball.center[a] - reach) as usize;
            hi[a] = f(ball.center[a] + reach) as usize;
        }
        for iz in lo[2]..=hi[2] {
            for iy in lo[1]..=hi[1] {
                for ix in lo[0]..=hi[0] {
                    let c = s.index([ix, iy, iz]);
                    let p = s.center(c);
                    let d = ((0..3)
                        .filter(|&a| s.n[a] > 1)
                        .map(|a| (p[a] - ball.center[a]).powi(2))
                        .sum::<f64>())
                    .sqrt()
                        - ball.radius;
                    let d = d as f32;
                    if d < self.clear[c] {
                        self.clear[c] = d;
                    }
                }
            }
        }
    }

    fn open_start(&mut self) {
        let (s, stamp) = (self.start, self.generation);
        self.g[s] = 0.0;
        self.parent[s] = s as u32;
        self.seen[s] = stamp;
        let h = self.heuristic(s);
        self.open.push_or_decrease(s as u32, h);
    }

    fn heuristic(&self, c: usize) -> f32 {
        let (a, b) = (self.spec.coords(c), self.spec.coords(self.goal));
        let d2: f64 = (0..3).map(|i| (a[i] as f64 - b[i] as f64).powi(2)).sum();
        (d2.sqrt() * self.spec.cell) as f32
    }

    /// Whether the move from `from` into `to` is allowed.
    fn allowed(&self, from: usize, to: usize) -> bool {
        let k = self.clearance;
        to == self.goal
            || self.clear[to] >= k
            || (self.clear[from] < k && self.clear[to] >= self.clear[from])
    }

    /// Up to `budget` expansions; `Some` when the plan is decided.
    fn search(&mut self, budget: usize) -> Option<PlanState> {
        let stamp = self.generation;
        for _ in 0..budget {
            let Some(cur) = self.open.pop() else {
                return Some(PlanState::NoPath);
            };
            let cur = cur as usize;
            if cur == self.goal {
                self.extract();
                return Some(PlanState::Found);
            }
            self.closed[cur] = stamp;
            let ci = self.spec.coords(cur);
            for m in 0..self.moves.len() {
                let (off, len) = self.moves[m];
                let mut ni = [0usize; 3];
                let mut inside = true;
                for a in 0..3 {
                    let v = ci[a] as i64 + off[a] as i64;
                    inside &= v >= 0 && (v as usize) < self.spec.n[a];
                    ni[a] = v.max(0) as usize;
                }
                if !inside {
                    continue;
                }
                let nb = self.spec.index(ni);
                if self.closed[nb] == stamp || !self.allowed(cur, nb) {
                    continue;
                }
                let g = self.g[cur] + len;
                if self.seen[nb] != stamp || g < self.g[nb] {
                    self.seen[nb] = stamp;
                    self.g[nb] = g;
                    self.parent[nb] = cur as u32;
                    let f = g + self.heuristic(nb);
                    self.open.push_or_decrease(nb as u32, f);
                }
            }
        }
        None
    }

    fn extract(&mut self) {
        self.path.clear();
        let mut c = self.goal;
        while c != self.start && self.path.len() < self.path.capacity() {
            self.path.push(c as u32);
            c = self.parent[c] as usize;
        }
        self.path.push(self.start as u32);
        self.path.reverse();
    }

    /// Length of the path in metres (cell centres, start → goal) of a found plan.
    pub fn path_length(&self) -> f64 {
        self.path
            .windows(2)
            .map(|w| {
                let (a, b) = (
                    self.spec.center(w[0] as usize),
                    self.spec.center(w[1] as usize),
                );
                super::stall::dist(&a, &b)
            })
            .sum()
    }

    /// Points on the path of a found plan (0 = the start cell).
    pub fn path_len(&self) -> usize {
        self.path.len()
    }

    /// Centre of the `i`-th cell of the path.
    pub fn path_point(&self, i: usize) -> [f64; 3] {
        self.spec.center(self.path[i] as usize)
    }

    /// Clearance of cell `c` in the last plan's field.
    pub fn clearance_of(&self, c: usize) -> f32 {
        self.clear[c]
    }
}

#[cfg(test)]
#[path = "planner_tests.rs"]
mod tests;
