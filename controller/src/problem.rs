//! The optimisation problem P_N^O (eq. 15) with cost (11): the true nonlinear
//! cost V_N, and its fixed-sparsity convex QP model about an iterate.
//!
//! See the crate documentation for the mathematics.

use common::scenario::{Epsilon, Region, Scenario};

use crate::design::{Design, TerminalKind};
use crate::penalty::{KeepIn, KeepOut, inflate_ellipsoid, pow_eps};
use crate::qp::{Layout, QpData, Triplets};

/// A plan: inputs, the steady-state parameter θ and the predicted states
/// (deviation coordinates).
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Predicted states x(0..=N), (N+1)·nx.
    pub x: Vec<f64>,
    /// Inputs u(0..N), N·nu.
    pub u: Vec<f64>,
    /// θ, (x_a, u_a) = M_θ θ.
    pub theta: Vec<f64>,
}

impl Plan {
    /// A zero plan of the right size.
    pub fn zeros(d: &Design) -> Plan {
        Plan {
            x: vec![0.0; (d.horizon + 1) * d.nx],
            u: vec![0.0; d.horizon * d.nu],
            theta: vec![0.0; d.ntheta],
        }
    }
    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        self.x
            .iter()
            .chain(&self.u)
            .chain(&self.theta)
            .all(|v| v.is_finite())
    }
}

/// The parts of V_N.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CostParts {
    /// Σ ‖x−x_a‖²_Q + ‖u−u_a‖²_R + ‖x(N)−x_a‖²_P.
    pub stage: f64,
    /// ‖y_a − y_t‖²_κ.
    pub offset: f64,
    /// Σ_i μ_i [F(y_a, O_i) + Σ_j F(y(j), O_i)].
    pub avoid: f64,
    /// Exact-penalty cost ρ·(violations of state bounds, general rows, terminal constraint).
    pub soft: f64,
    /// Whether any soft constraint is violated (by more than 1e-7).
    pub slack_active: bool,
}

impl CostParts {
    /// The total V_N.
    pub fn total(&self) -> f64 {
        self.stage + self.offset + self.avoid + self.soft
    }
}

/// A static avoidance region.
#[derive(Debug, Clone)]
pub enum StaticRegion {
    /// Keep out, weight μ.
    Out(KeepOut, f64),
    /// Keep inside a union of ellipsoids, weight μ.
    In(KeepIn, f64),
}

#[derive(Debug, Clone, Copy)]
enum Slot {
    Static(usize),
    Sensed(usize),
}

impl Slot {
    /// The penalty weight μ of the slot.
    fn weight(&self, statics: &[StaticRegion], sensed_mu: f64) -> f64 {
        match self {
            Slot::Static(i) => match &statics[*i] {
                StaticRegion::Out(_, mu) | StaticRegion::In(_, mu) => *mu,
            },
            Slot::Sensed(_) => sensed_mu,
        }
    }
}

/// vᵀ M v for a square M of v's size (column-major; the sum runs column by
/// column, over slices). NaN for a size mismatch.
fn quad(m: &nalgebra::DMatrix<f64>, v: &[f64]) -> f64 {
    let n = v.len();
    if m.nrows() != n || m.ncols() != n {
        return f64::NAN;
    }
    m.as_slice()
        .chunks_exact(n.max(1))
        .zip(v)
        .map(|(col, &vj)| vj * col.iter().zip(v).map(|(a, b)| a * b).sum::<f64>())
        .sum()
}

/// out = a − b, entry by entry.
fn deviation(a: &[f64], b: &[f64], out: &mut [f64]) {
    for ((o, x), y) in out.iter_mut().zip(a).zip(b) {
        *o = x - y;
    }
}

/// Whether a penalty slack σ of weight μ gets the row σ ≥ 0. With ε = 2 and μ > 0 it
/// does not: min μσ² s.t. σ ≥ ĝ already gives σ = max(0, ĝ), so the row is redundant,
/// and dropping it removes the complementary pair (σ ≥ ĝ, σ ≥ 0) that an
/// interior-point method must resolve wherever ĝ ≈ 0. With ε = 1 (cost μσ) it is
/// needed.
fn has_sign_row(eps2: bool, mu: f64) -> bool {
    !(eps2 && mu > 0.0)
}

#[derive(Debug, Clone)]
struct RowH {
    row: usize,
    h_y: Vec<usize>,
    h_s: usize,
}

#[derive(Debug, Clone)]
enum SlotRows {
    Out(RowH),
    In {
        w: Vec<RowH>,
        sig_row: usize,
        h_w: Vec<usize>,
        h_sig: usize,
    },
}

#[derive(Debug, Clone)]
struct PointRows {
    /// Variables that enter this point's avoidance outputs.
    cols: Vec<usize>,
    /// ∂y_o/∂z_col for each col (first d entries).
    lmap: Vec<[f64; 3]>,
    slots: Vec<SlotRows>,
}

/// The nonzeros of one avoidance output's rows of C, D and M_y, in ascending
/// column order, for [`Problem::point_output`] (fixed at construction, as C and D
/// are): the avoidance outputs are usually positions, rows of C with one entry.
#[derive(Debug, Clone)]
struct OutTerms {
    /// (j, C\[o, j\]) for the nonzero entries.
    c: Vec<(usize, f64)>,
    /// (j, D\[o, j\]) for the nonzero entries.
    d: Vec<(usize, f64)>,
    /// (t, M_y\[o, t\]) for the nonzero entries.
    my: Vec<(usize, f64)>,
}

impl OutTerms {
    fn new(d: &Design, o: usize) -> OutTerms {
        let nz = |m: &nalgebra::DMatrix<f64>| -> Vec<(usize, f64)> {
            (0..m.ncols())
                .filter_map(|j| {
                    let v = m[(o, j)];
                    (v != 0.0).then_some((j, v))
                })
                .collect()
        };
        OutTerms {
            c: nz(&d.c),
            d: nz(&d.d),
            my: nz(&d.m_y),
        }
    }
}

/// The formulation: design, regions, QP data and the maps needed to update it.
#[derive(Debug, Clone)]
pub struct Problem {
    /// The design.
    pub design: Design,
    /// QP data (current values).
    pub qp: QpData,
    /// Avoidance output indices.
    pub outputs: Vec<usize>,
    /// Static regions.
    pub statics: Vec<StaticRegion>,
    /// Sensed-obstacle capacity.
    pub max_sensed: usize,
    /// μ of sensed obstacles.
    pub sensed_mu: f64,
    /// Margin added to sensed obstacles.
    pub margin: f64,
    /// ε = 2?
    pub eps2: bool,
    /// Exact-penalty weight ρ.
    pub soft_weight: f64,
    /// Dead zone of the L1-priced rows in [`Problem::cost`]: a violation up to
    /// `soft_tol`·(1 + the row's magnitude) is not priced (`qp_tol`, the QP's own
    /// row-wise feasibility test; see [`Problem::cost`]).
    pub soft_tol: f64,
    slots: Vec<Slot>,
    points: Vec<PointRows>,
    a_pos: Vec<usize>,
    x0_rows: usize,
    q_base: Vec<f64>,
    /// Current target (absolute).
    pub target: Vec<f64>,
    scratch_g: Vec<f64>,
    scratch_gr: Vec<[f64; 3]>,
    /// The diagonals of Q and R when they are diagonal (the scenario's `q = [...]`
    /// form), for [`quad_w`] in the cost; fixed at construction, like the QP's P.
    q_diag: Option<Vec<f64>>,
    r_diag: Option<Vec<f64>>,
    /// The nonzeros of each avoidance output's rows of C, D and M_y.
    out_terms: Vec<OutTerms>,
}

/// The diagonal of a square matrix whose off-diagonal entries are all exactly zero.
fn diagonal_of(m: &nalgebra::DMatrix<f64>) -> Option<Vec<f64>> {
    let n = m.nrows();
    if m.ncols() != n {
        return None;
    }
    let off_zero = (0..n).all(|j| (0..n).all(|i| i == j || m[(i, j)] == 0.0));
    off_zero.then(|| (0..n).map(|i| m[(i, i)]).collect())
}

/// vᵀ M v as [`quad`], from M's diagonal `diag` when M is diagonal: the same sum,
/// term for term (v_j (m_jj v_j) in column order), without the zero products.
fn quad_w(m: &nalgebra::DMatrix<f64>, diag: Option<&[f64]>, v: &[f64]) -> f64 {
    match diag {
        Some(dg) if dg.len() == v.len() => dg.iter().zip(v).map(|(&a, &x)| x * (a * x)).sum(),
        _ => quad(m, v),
    }
}

fn mat3(m: &[Vec<f64>], d: usize) -> [[f64; 3]; 3] {
    let mut out = [[0.0; 3]; 3];
    for i in 0..d {
        for j in 0..d {
            out[i][j] = m[i][j];
        }
    }
    out
}

fn vec3(v: &[f64]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (i, x) in v.iter().take(3).enumerate() {
        out[i] = *x;
    }
    out
}

impl Problem {
    /// Builds the formulation and the QP with fixed sparsity.
    pub fn new(design: Design, s: &Scenario) -> Problem {
        let c = &s.controller;
        let av = &c.avoidance;
        let outputs = c.avoidance_outputs(design.ny);
        let d = outputs.len();
        let margin = av.margin;
        let statics: Vec<StaticRegion> = av
            .regions
            .iter()
            .map(|r| match r {
                Region::Sphere { center, radius, mu } => StaticRegion::Out(
                    KeepOut::Sphere {
                        c: vec3(center),
                        r: radius + margin,
                    },
                    mu.unwrap_or(av.mu),
                ),
                Region::Ellipsoid { center, shape, mu } => StaticRegion::Out(
                    KeepOut::Ellipsoid {
                        c: vec3(center),
                        e: inflate_ellipsoid(&mat3(shape, d), d, margin),
                    },
                    mu.unwrap_or(av.mu),
                ),
                Region::Box {
                    center,
                    half_extents,
                    rotation,
                    mu,
                } => {
                    let mut rot = [[0.0; 3]; 3];
                    for i in 0..3 {
                        rot[i][i] = 1.0;
                    }
                    if let Some(rm) = rotation {
                        rot = mat3(rm, d);
                    }
                    StaticRegion::Out(
                        KeepOut::Box {
                            c: vec3(center),
                            h: vec3(half_extents),
                            rot,
                            margin,
                        },
                        mu.unwrap_or(av.mu),
                    )
                }
                Region::KeepInEllipses { center, shapes, mu } => StaticRegion::In(
                    KeepIn {
                        c: vec3(center),
                        es: shapes.iter().map(|e| mat3(e, d)).collect(),
                        margin,
                    },
                    mu.unwrap_or(av.mu),
                ),
            })
            .collect();
        // Sensed obstacles need 3-D avoidance outputs.
        let max_sensed = if d == 3 { av.max_sensed } else { 0 };
        let mut slots: Vec<Slot> = (0..statics.len()).map(Slot::Static).collect();
        slots.extend((0..max_sensed).map(Slot::Sensed));
        let n_av: usize = slots
            .iter()
            .map(|s| match s {
                Slot::Static(i) => match &statics[*i] {
                    StaticRegion::Out(..) => 1,
                    StaticRegion::In(k, _) => k.es.len() + 1,
                },
                Slot::Sensed(_) => 1,
            })
            .sum();
        let (nx, nu, nth, n) = (design.nx, design.nu, design.ntheta, design.horizon);
        let has_xb = design
            .x_lo
            .iter()
            .chain(&design.x_hi)
            .any(|v| v.is_finite());
        let n_sb = usize::from(has_xb);
        let n_g = usize::from(design.rows_h.nrows() > 0);
        let n_term = design.terminal.g_x.nrows();
        let lay = Layout::new(n, nx, nu, nth, n_av, n_sb, n_g, n_term);
        let eps2 = av.epsilon == Epsilon::Two;
        let rho = c.solver.soft_weight;

        // ---------------- cost ----------------
        let mut pt = Triplets::default();
        let mut q = vec![0.0; lay.nvar];
        let th = lay.theta_off;
        let add_block =
            |pt: &mut Triplets, r0: usize, c0: usize, m: &nalgebra::DMatrix<f64>, s: f64| {
                for i in 0..m.nrows() {
                    for j in 0..m.ncols() {
                        let v = m[(i, j)] * s;
                        if v != 0.0 && (r0 + i) <= (c0 + j) {
                            pt.push(r0 + i, c0 + j, v);
                        }
                    }
                }
            };
        let qmx = &design.q * &design.m_x;
        let rmu = &design.r * &design.m_u;
        let pmx = &design.p_term * &design.m_x;
        for k in 0..n {
            add_block(&mut pt, lay.x(k), lay.x(k), &design.q, 2.0);
            add_block(&mut pt, lay.u(k), lay.u(k), &design.r, 2.0);
            add_block(&mut pt, lay.x(k), th, &qmx, -2.0);
            add_block(&mut pt, lay.u(k), th, &rmu, -2.0);
        }
        add_block(&mut pt, lay.x(n), lay.x(n), &design.p_term, 2.0);
        add_block(&mut pt, lay.x(n), th, &pmx, -2.0);
        let tt = (design.m_x.transpose() * &qmx + design.m_u.transpose() * &rmu) * (n as f64)
            + design.m_x.transpose() * &pmx
            + design.m_y.transpose() * &design.kappa * &design.m_y;
        add_block(&mut pt, th, th, &tt, 2.0);
        // avoidance slack costs
        for p in 0..n + 2 {
            let mut off = lay.av(p);
            for s in &slots {
                let mu = s.weight(&statics, av.sensed_mu);
                let (width, sig) = match s {
                    Slot::Static(i) => match &statics[*i] {
                        StaticRegion::Out(..) => (1, 0),
                        StaticRegion::In(k, _) => (k.es.len() + 1, k.es.len()),
                    },
                    Slot::Sensed(_) => (1, 0),
                };
                if eps2 {
                    if mu > 0.0 {
                        pt.push(off + sig, off + sig, 2.0 * mu);
                    }
                } else {
                    q[off + sig] = mu;
                }
                off += width;
            }
        }
        for k in 0..=n {
            if n_sb == 1 {
                q[lay.sb(k)] = rho;
            }
            if n_g == 1 && k < n {
                q[lay.g(k)] = rho;
            }
        }
        for i in 0..n_term {
            q[lay.term() + i] = rho;
        }
        let (p_csc, _) = pt.to_csc(lay.nvar, lay.nvar);

        // ---------------- constraints ----------------
        let mut at = Triplets::default();
        let mut b: Vec<f64> = Vec::new();
        let mut row = 0usize;
        // x(0) = x̂
        for i in 0..nx {
            at.push(row, lay.x(0) + i, 1.0);
            b.push(0.0);
            row += 1;
        }
        for k in 0..n {
            for i in 0..nx {
                at.push(row, lay.x(k + 1) + i, 1.0);
                for j in 0..nx {
                    let v = design.a[(i, j)];
                    if v != 0.0 {
                        at.push(row, lay.x(k) + j, -v);
                    }
                }
                for j in 0..nu {
                    let v = design.b[(i, j)];
                    if v != 0.0 {
                        at.push(row, lay.u(k) + j, -v);
                    }
                }
                b.push(0.0);
                row += 1;
            }
        }
        let n_eq = row;
        // output maps of the avoidance points
        let yo = |o: usize| outputs[o];
        let mut points: Vec<PointRows> = Vec::with_capacity(n + 2);
        for p in 0..n + 2 {
            let mut cols = Vec::new();
            let mut lmap = Vec::new();
            let mut push_col = |col: usize, f: &dyn Fn(usize) -> f64| {
                let mut l = [0.0; 3];
                let mut any = false;
                for oi in 0..d {
                    l[oi] = f(yo(oi));
                    any |= l[oi] != 0.0;
                }
                if any {
                    cols.push(col);
                    lmap.push(l);
                }
            };
            if p < n {
                for j in 0..nx {
                    push_col(lay.x(p) + j, &|o| design.c[(o, j)]);
                }
                for j in 0..nu {
                    push_col(lay.u(p) + j, &|o| design.d[(o, j)]);
                }
            } else if p == n {
                for j in 0..nx {
                    push_col(lay.x(p) + j, &|o| design.c[(o, j)]);
                }
                let dmu = &design.d * &design.m_u;
                for j in 0..nth {
                    push_col(th + j, &|o| dmu[(o, j)]);
                }
            } else {
                for j in 0..nth {
                    push_col(th + j, &|o| design.m_y[(o, j)]);
                }
            }
            points.push(PointRows {
                cols,
                lmap,
                slots: Vec::new(),
            });
        }
        let rep = 1.0 / (d.max(1) as f64).sqrt();
        // A keep-out-style row: coef·y(z) − slack ≤ 0 with representative values,
        // and, if `sign`, the row −slack ≤ 0.
        let mk_row = |at: &mut Triplets,
                      b: &mut Vec<f64>,
                      row: &mut usize,
                      pr: &PointRows,
                      svar: usize,
                      sign: bool|
         -> RowH {
            let r = *row;
            let h_y = pr
                .cols
                .iter()
                .zip(&pr.lmap)
                .map(|(&col, l)| {
                    let v: f64 = l.iter().take(d).map(|x| x * rep).sum();
                    at.push(r, col, if v == 0.0 { rep } else { v })
                })
                .collect();
            let h_s = at.push(r, svar, -1.0);
            b.push(0.0);
            *row += 1;
            if sign {
                at.push(*row, svar, -1.0);
                b.push(0.0);
                *row += 1;
            }
            RowH { row: r, h_y, h_s }
        };
        let add_avoid = |p: usize,
                         at: &mut Triplets,
                         b: &mut Vec<f64>,
                         row: &mut usize,
                         points: &mut Vec<PointRows>| {
            let mut off = lay.av(p);
            let pr = points[p].clone();
            let mut rows = Vec::with_capacity(slots.len());
            for s in &slots {
                match s {
                    Slot::Static(i) if matches!(statics[*i], StaticRegion::In(..)) => {
                        let ne = match &statics[*i] {
                            StaticRegion::In(k, _) => k.es.len(),
                            StaticRegion::Out(..) => 0,
                        };
                        // the w_e carry no cost: their sign rows stay
                        let w: Vec<RowH> = (0..ne)
                            .map(|e| mk_row(at, b, row, &pr, off + e, true))
                            .collect();
                        let sig_row = *row;
                        let h_w = (0..ne).map(|e| at.push(sig_row, off + e, 1.0)).collect();
                        let h_sig = at.push(sig_row, off + ne, -1.0);
                        b.push(0.0);
                        *row += 1;
                        if has_sign_row(eps2, s.weight(&statics, av.sensed_mu)) {
                            at.push(*row, off + ne, -1.0);
                            b.push(0.0);
                            *row += 1;
                        }
                        rows.push(SlotRows::In {
                            w,
                            sig_row,
                            h_w,
                            h_sig,
                        });
                        off += ne + 1;
                    }
                    _ => {
                        let sign = has_sign_row(eps2, s.weight(&statics, av.sensed_mu));
                        rows.push(SlotRows::Out(mk_row(at, b, row, &pr, off, sign)));
                        off += 1;
                    }
                }
            }
            points[p].slots = rows;
        };
        for k in 0..=n {
            if k < n {
                for i in 0..nu {
                    if design.u_hi[i].is_finite() {
                        at.push(row, lay.u(k) + i, 1.0);
                        b.push(design.u_hi[i]);
                        row += 1;
                    }
                    if design.u_lo[i].is_finite() {
                        at.push(row, lay.u(k) + i, -1.0);
                        b.push(-design.u_lo[i]);
                        row += 1;
                    }
                }
            }
            if n_sb == 1 {
                let t = lay.sb(k);
                for i in 0..nx {
                    if design.x_hi[i].is_finite() {
                        at.push(row, lay.x(k) + i, 1.0);
                        at.push(row, t, -1.0);
                        b.push(design.x_hi[i]);
                        row += 1;
                    }
                    if design.x_lo[i].is_finite() {
                        at.push(row, lay.x(k) + i, -1.0);
                        at.push(row, t, -1.0);
                        b.push(-design.x_lo[i]);
                        row += 1;
                    }
                }
                at.push(row, t, -1.0);
                b.push(0.0);
                row += 1;
            }
            if n_g == 1 && k < n {
                let t = lay.g(k);
                for j in 0..design.rows_h.nrows() {
                    for i in 0..nx {
                        let v = design.rows_h[(j, i)];
                        if v != 0.0 {
                            at.push(row, lay.x(k) + i, v);
                        }
                    }
                    for i in 0..nu {
                        let v = design.rows_h[(j, nx + i)];
                        if v != 0.0 {
                            at.push(row, lay.u(k) + i, v);
                        }
                    }
                    at.push(row, t, -1.0);
                    b.push(design.rows_rhs[j]);
                    row += 1;
                }
                at.push(row, t, -1.0);
                b.push(0.0);
                row += 1;
            }
            add_avoid(k, &mut at, &mut b, &mut row, &mut points);
            if k == n {
                let ts = &design.terminal;
                for i in 0..n_term {
                    let t = lay.term() + i;
                    let signs: &[f64] = match ts.kind {
                        TerminalKind::Equality => &[1.0, -1.0],
                        TerminalKind::Polyhedron => &[1.0],
                    };
                    for &sg in signs {
                        for j in 0..nx {
                            let v = ts.g_x[(i, j)];
                            if v != 0.0 {
                                at.push(row, lay.x(n) + j, sg * v);
                            }
                        }
                        for j in 0..nth {
                            let v = ts.g_theta[(i, j)];
                            if v != 0.0 {
                                at.push(row, th + j, sg * v);
                            }
                        }
                        at.push(row, t, -1.0);
                        b.push(sg * ts.rhs[i]);
                        row += 1;
                    }
                    at.push(row, t, -1.0);
                    b.push(0.0);
                    row += 1;
                }
            }
        }
        add_avoid(n + 1, &mut at, &mut b, &mut row, &mut points);
        // λZ_s on θ
        let lam = design.lambda;
        let theta_row = |m: &nalgebra::DMatrix<f64>,
                         i: usize,
                         lo: f64,
                         hi: f64,
                         at: &mut Triplets,
                         b: &mut Vec<f64>,
                         row: &mut usize| {
            let nz: Vec<(usize, f64)> = (0..nth)
                .filter(|&j| m[(i, j)].abs() > 1e-14)
                .map(|j| (j, m[(i, j)]))
                .collect();
            if nz.is_empty() {
                return;
            }
            if hi.is_finite() {
                for &(j, v) in &nz {
                    at.push(*row, th + j, v);
                }
                b.push(lam * hi);
                *row += 1;
            }
            if lo.is_finite() {
                for &(j, v) in &nz {
                    at.push(*row, th + j, -v);
                }
                b.push(-lam * lo);
                *row += 1;
            }
        };
        for i in 0..nx {
            theta_row(
                &design.m_x,
                i,
                design.x_lo[i],
                design.x_hi[i],
                &mut at,
                &mut b,
                &mut row,
            );
        }
        for i in 0..nu {
            theta_row(
                &design.m_u,
                i,
                design.u_lo[i],
                design.u_hi[i],
                &mut at,
                &mut b,
                &mut row,
            );
        }
        if design.rows_h.nrows() > 0 {
            let mut mz = nalgebra::DMatrix::zeros(nx + nu, nth);
            mz.view_mut((0, 0), (nx, nth)).copy_from(&design.m_x);
            mz.view_mut((nx, 0), (nu, nth)).copy_from(&design.m_u);
            let hm = &design.rows_h * mz;
            for j in 0..hm.nrows() {
                theta_row(
                    &hm,
                    j,
                    f64::NEG_INFINITY,
                    design.rows_rhs[j],
                    &mut at,
                    &mut b,
                    &mut row,
                );
            }
        }
        let (a_csc, a_pos) = at.to_csc(row, lay.nvar);
        let q_base = q.clone();
        let target = design.y_eq.iter().copied().collect();
        let qp = QpData {
            layout: lay,
            p: p_csc,
            q,
            a: a_csc,
            b,
            n_eq,
            obj_offset: 0.0,
        };
        let (q_diag, r_diag) = (diagonal_of(&design.q), diagonal_of(&design.r));
        let out_terms = outputs.iter().map(|&o| OutTerms::new(&design, o)).collect();
        let mut pb = Problem {
            design,
            qp,
            outputs,
            statics,
            max_sensed,
            sensed_mu: av.sensed_mu,
            margin,
            eps2,
            soft_weight: rho,
            soft_tol: c.solver.qp_tol,
            slots,
            points,
            a_pos,
            x0_rows: 0,
            q_base,
            target,
            scratch_g: vec![0.0; 4],
            scratch_gr: vec![[0.0; 3]; 4],
            q_diag,
            r_diag,
            out_terms,
        };
        let t = c.target.clone();
        pb.set_target(&t);
        pb
    }

    /// Dimension of the avoidance outputs.
    pub fn d(&self) -> usize {
        self.outputs.len()
    }

    /// Writes x̂ (deviation) into the x(0) rows.
    pub fn set_x0(&mut self, dx0: &[f64]) {
        let r0 = self.x0_rows;
        self.qp.b[r0..r0 + dx0.len()].copy_from_slice(dx0);
    }

    /// Sets the target y_t (absolute): q_θ = 2 M_yᵀκ(y_eq − y_t).
    pub fn set_target(&mut self, yt: &[f64]) {
        let d = &self.design;
        self.target.clear();
        self.target.extend_from_slice(yt);
        self.qp.q.copy_from_slice(&self.q_base);
        let th = self.qp.layout.theta_off;
        for j in 0..d.ntheta {
            let mut s = 0.0;
            for o in 0..d.ny {
                for p in 0..d.ny {
                    s += d.m_y[(o, j)] * d.kappa[(o, p)] * (d.y_eq[p] - yt[p]);
                }
            }
            self.qp.q[th + j] = 2.0 * s;
        }
        let mut c = 0.0;
        for o in 0..d.ny {
            for p in 0..d.ny {
                c += (d.y_eq[o] - yt[o]) * d.kappa[(o, p)] * (d.y_eq[p] - yt[p]);
            }
        }
        self.qp.obj_offset = c;
    }

    /// Simulates the prediction model from x(0) = `plan.x[..nx]` with `plan.u`.
    pub fn simulate(&self, plan: &mut Plan) {
        let d = &self.design;
        let (nx, nu) = (d.nx, d.nu);
        // column by column (A and B are column-major): each x_{k+1,i} is summed
        // in the order j = 0.. of A, then of B, as a row-wise dot product would
        let (ca, cb) = (d.a.as_slice(), d.b.as_slice());
        for k in 0..d.horizon {
            let (cur, next) = plan.x.split_at_mut((k + 1) * nx);
            let xk = &cur[k * nx..(k + 1) * nx];
            let uk = &plan.u[k * nu..(k + 1) * nu];
            let next = &mut next[..nx];
            next.fill(0.0);
            for (col, &v) in ca.chunks_exact(nx.max(1)).zip(xk) {
                for (o, c) in next.iter_mut().zip(col) {
                    *o += c * v;
                }
            }
            for (col, &v) in cb.chunks_exact(nx.max(1)).zip(uk) {
                for (o, c) in next.iter_mut().zip(col) {
                    *o += c * v;
                }
            }
        }
    }

    /// Absolute avoidance outputs at point p (0..=N stage outputs, N+1 = y_a):
    /// y_o = y_eq,o + C\[o, :\] x_p + D\[o, :\] u_p (u_N = M_u θ), or
    /// y_eq,o + M_y\[o, :\] θ at y_a, over the nonzero entries only (in the order
    /// of a full row, so the sums are those of the dense rows).
    pub fn point_output(&self, plan: &Plan, p: usize, y: &mut [f64; 3]) {
        let d = &self.design;
        let (nx, nu, n) = (d.nx, d.nu, d.horizon);
        *y = [0.0; 3];
        for ((yo, ot), &o) in y.iter_mut().zip(&self.out_terms).zip(&self.outputs) {
            let mut s = d.y_eq[o];
            if p <= n {
                let xp = &plan.x[p * nx..(p + 1) * nx];
                for &(j, c) in &ot.c {
                    s += c * xp[j];
                }
                for &(j, dv) in &ot.d {
                    let uj = if p < n {
                        plan.u[p * nu + j]
                    } else {
                        (0..d.ntheta).map(|t| d.m_u[(j, t)] * plan.theta[t]).sum()
                    };
                    s += dv * uj;
                }
            } else {
                for &(t, m) in &ot.my {
                    s += m * plan.theta[t];
                }
            }
            *yo = s;
        }
    }

    /// Absolute full output y at point p (ny values).
    pub fn full_output(&self, plan: &Plan, p: usize, y: &mut [f64]) {
        let d = &self.design;
        let (nx, nu, n) = (d.nx, d.nu, d.horizon);
        for o in 0..d.ny {
            let mut s = d.y_eq[o];
            if p <= n {
                for j in 0..nx {
                    s += d.c[(o, j)] * plan.x[p * nx + j];
                }
                if p < n {
                    for j in 0..nu {
                        s += d.d[(o, j)] * plan.u[p * nu + j];
                    }
                }
            } else {
                for t in 0..d.ntheta {
                    s += d.m_y[(o, t)] * plan.theta[t];
                }
            }
            y[o] = s;
        }
    }

    /// μF(y) summed over all slots at one point.
    fn avoid_at(&self, y: &[f64; 3], sensed: &[Option<KeepOut>]) -> f64 {
        let d = self.d();
        let mut g = [0.0; 3];
        let mut total = 0.0;
        for s in &self.slots {
            match s {
                Slot::Static(i) => match &self.statics[*i] {
                    StaticRegion::Out(ko, mu) => {
                        total += mu * pow_eps(ko.eval(y, d, &mut g), self.eps2);
                    }
                    StaticRegion::In(ki, mu) => {
                        total += mu * pow_eps(ki.residual(y, d), self.eps2);
                    }
                },
                Slot::Sensed(j) => {
                    if let Some(Some(ko)) = sensed.get(*j) {
                        total += self.sensed_mu * pow_eps(ko.eval(y, d, &mut g), self.eps2);
                    }
                }
            }
        }
        total
    }

    /// The true cost V_N of a plan (states must be simulated). Infeasible hard
    /// constraints (input bounds, λZ_s) give +inf.
    ///
    /// The exact-penalty part ρ·Σ v_i prices each violation v_i of an L1 row (state
    /// bound, general row, terminal constraint) beyond a dead zone: v_i = max(0,
    /// r_i − τ(1 + m_i)), with r_i the row's residual, m_i the sum of the magnitudes
    /// of its terms (|x_j| for a state bound) and τ = [`Problem::soft_tol`]
    /// (`qp_tol`, about the tolerance within which the QP itself counts a row as
    /// met). Without it, V_N near a set point is rounding: the plan is re-simulated
    /// from the QP's inputs, so x(N) misses x_a by the QP's dynamics residuals
    /// carried through N steps, about 1e-12 per row at N = 150, which ρ = 1e6 turns
    /// into 1e-5 of a V_N whose real part is 1e-9. The SQP loop then chased that
    /// noise: on the replayed N = 150 UAV flight 1962 hover steps ran all 3 QPs
    /// (line searches cut to α = 1/32) and ended `iteration_limit`; with the dead
    /// zone none does (p90 step 0.89 → 0.49 ms).
    pub fn cost(&self, plan: &Plan, sensed: &[Option<KeepOut>]) -> CostParts {
        let d = &self.design;
        let (nx, nu, nth, n) = (d.nx, d.nu, d.ntheta, d.horizon);
        let mut out = CostParts::default();
        if !plan.is_finite() {
            out.stage = f64::INFINITY;
            return out;
        }
        let mut xa = [0.0; 64];
        let mut ua = [0.0; 64];
        let xa = &mut xa[..nx.min(64)];
        let ua = &mut ua[..nu.min(64)];
        if nx > 64 || nu > 64 {
            out.stage = f64::INFINITY;
            return out;
        }
        for i in 0..nx {
            xa[i] = (0..nth).map(|t| d.m_x[(i, t)] * plan.theta[t]).sum();
        }
        for i in 0..nu {
            ua[i] = (0..nth).map(|t| d.m_u[(i, t)] * plan.theta[t]).sum();
        }
        // hard: λZ_s and input bounds
        let lam = d.lambda;
        let tol = |b: f64| 1e-6 * (1.0 + b.abs());
        for i in 0..nx {
            if xa[i] > lam * d.x_hi[i] + tol(d.x_hi[i]) || xa[i] < lam * d.x_lo[i] - tol(d.x_lo[i])
            {
                out.stage = f64::INFINITY;
                return out;
            }
        }
        for i in 0..nu {
            if ua[i] > lam * d.u_hi[i] + tol(d.u_hi[i]) || ua[i] < lam * d.u_lo[i] - tol(d.u_lo[i])
            {
                out.stage = f64::INFINITY;
                return out;
            }
        }
        let mut soft = 0.0;
        // deviations from the artificial steady state (nx, nu ≤ 64, checked above)
        let mut dx = [0.0; 64];
        let mut du = [0.0; 64];
        for k in 0..=n {
            let xk = &plan.x[k * nx..(k + 1) * nx];
            if k < n {
                let uk = &plan.u[k * nu..(k + 1) * nu];
                for i in 0..nu {
                    if uk[i] > d.u_hi[i] + tol(d.u_hi[i]) || uk[i] < d.u_lo[i] - tol(d.u_lo[i]) {
                        out.stage = f64::INFINITY;
                        return out;
                    }
                }
                deviation(xk, xa, &mut dx[..nx]);
                deviation(uk, ua, &mut du[..nu]);
                out.stage += quad_w(&d.q, self.q_diag.as_deref(), &dx[..nx])
                    + quad_w(&d.r, self.r_diag.as_deref(), &du[..nu]);
                if d.rows_h.nrows() > 0 {
                    let mut mv: f64 = 0.0;
                    for j in 0..d.rows_h.nrows() {
                        let (mut s, mut mag) = (0.0, d.rows_rhs[j].abs());
                        for i in 0..nx {
                            s += d.rows_h[(j, i)] * xk[i];
                            mag += (d.rows_h[(j, i)] * xk[i]).abs();
                        }
                        for i in 0..nu {
                            s += d.rows_h[(j, nx + i)] * uk[i];
                            mag += (d.rows_h[(j, nx + i)] * uk[i]).abs();
                        }
                        mv = mv.max(s - d.rows_rhs[j] - self.soft_tol * (1.0 + mag));
                    }
                    soft += mv;
                }
            } else {
                deviation(xk, xa, &mut dx[..nx]);
                out.stage += quad(&d.p_term, &dx[..nx]);
            }
            let mut mv: f64 = 0.0;
            for i in 0..nx {
                let t = self.soft_tol * (1.0 + xk[i].abs());
                mv = mv.max(xk[i] - d.x_hi[i] - t).max(d.x_lo[i] - xk[i] - t);
            }
            soft += mv;
        }
        // terminal
        let xn = &plan.x[n * nx..(n + 1) * nx];
        let ts = &d.terminal;
        for i in 0..ts.g_x.nrows() {
            let (mut s, mut mag) = (-ts.rhs[i], ts.rhs[i].abs());
            for j in 0..nx {
                s += ts.g_x[(i, j)] * xn[j];
                mag += (ts.g_x[(i, j)] * xn[j]).abs();
            }
            for j in 0..nth {
                s += ts.g_theta[(i, j)] * plan.theta[j];
                mag += (ts.g_theta[(i, j)] * plan.theta[j]).abs();
            }
            let t = self.soft_tol * (1.0 + mag);
            soft += match ts.kind {
                TerminalKind::Equality => (s.abs() - t).max(0.0),
                TerminalKind::Polyhedron => (s - t).max(0.0),
            };
        }
        out.slack_active = soft > 1e-7;
        out.soft = self.soft_weight * soft;
        // offset
        let mut ya = [0.0; 16];
        let ny = d.ny.min(16);
        for o in 0..ny {
            ya[o] = d.y_eq[o] + (0..nth).map(|t| d.m_y[(o, t)] * plan.theta[t]).sum::<f64>()
                - self.target[o];
        }
        out.offset = quad(&d.kappa, &ya[..ny]);
        // avoidance
        let mut y = [0.0; 3];
        for p in 0..n + 2 {
            self.point_output(plan, p, &mut y);
            out.avoid += self.avoid_at(&y, sensed);
        }
        out
    }

    /// Number of regions with non-zero weight currently present.
    pub fn n_regions(&self, sensed: &[Option<KeepOut>]) -> u32 {
        (self.statics.len() + sensed.iter().filter(|s| s.is_some()).count()) as u32
    }

    /// Linearises every avoidance penalty about `plan` and writes the rows of A and b.
    pub fn linearize(&mut self, plan: &Plan, sensed: &[Option<KeepOut>]) {
        let d = self.d();
        let n = self.design.horizon;
        let mut yeq = [0.0; 3];
        for (oi, &o) in self.outputs.iter().enumerate() {
            yeq[oi] = self.design.y_eq[o];
        }
        let mut g = std::mem::take(&mut self.scratch_g);
        let mut gr = std::mem::take(&mut self.scratch_gr);
        for p in 0..n + 2 {
            let mut y = [0.0; 3];
            self.point_output(plan, p, &mut y);
            for si in 0..self.slots.len() {
                let mut grad = [0.0; 3];
                match self.slots[si] {
                    Slot::Static(i) => match &self.statics[i] {
                        StaticRegion::Out(ko, _) => {
                            let gv = ko.eval(&y, d, &mut grad);
                            self.write_out(p, si, None, gv, &grad, &y, &yeq);
                        }
                        StaticRegion::In(ki, _) => {
                            let ne = ki.es.len();
                            if g.len() < ne {
                                g.resize(ne, 0.0);
                                gr.resize(ne, [0.0; 3]);
                            }
                            ki.eval(&y, d, &mut g[..ne], &mut gr[..ne]);
                            for e in 0..ne {
                                self.write_out(p, si, Some(e), g[e], &gr[e], &y, &yeq);
                            }
                            // σ ≥ Σ c_i w_i − (n−1)Π ā
                            let prod: f64 = g[..ne].iter().map(|v| v.max(0.0)).product();
                            let SlotRows::In {
                                sig_row,
                                h_w,
                                h_sig,
                                ..
                            } = &self.points[p].slots[si]
                            else {
                                continue;
                            };
                            let mut cmax: f64 = 1.0;
                            let mut cs = [0.0; 4];
                            for e in 0..ne.min(4) {
                                let mut c = 1.0;
                                for f in 0..ne {
                                    if f != e {
                                        c *= g[f].max(0.0);
                                    }
                                }
                                cs[e] = c;
                                cmax = cmax.max(c);
                            }
                            for e in 0..ne.min(4) {
                                self.qp.a.nzval[self.a_pos[h_w[e]]] = cs[e] / cmax;
                            }
                            self.qp.a.nzval[self.a_pos[*h_sig]] = -1.0 / cmax;
                            self.qp.b[*sig_row] = (ne as f64 - 1.0) * prod / cmax;
                        }
                    },
                    Slot::Sensed(j) => match sensed.get(j).copied().flatten() {
                        Some(ko) => {
                            let gv = ko.eval(&y, d, &mut grad);
                            self.write_out(p, si, None, gv, &grad, &y, &yeq);
                        }
                        None => {
                            // Vacant slot: 0·y − σ ≤ β. With the sign row σ ≥ 0 (ε = 1)
                            // β = 0. Without it (ε = 2, σ priced μσ²) β = 1: σ = 0 still,
                            // but the row is slack at the optimum instead of active with
                            // a zero multiplier, a degenerate pair that slows the
                            // interior point's last iterations.
                            let SlotRows::Out(rh) = &self.points[p].slots[si] else {
                                continue;
                            };
                            for &h in &rh.h_y {
                                self.qp.a.nzval[self.a_pos[h]] = 0.0;
                            }
                            self.qp.a.nzval[self.a_pos[rh.h_s]] = -1.0;
                            self.qp.b[rh.row] = if has_sign_row(self.eps2, self.sensed_mu) {
                                0.0
                            } else {
                                1.0
                            };
                        }
                    },
                }
            }
        }
        self.scratch_g = g;
        self.scratch_gr = gr;
    }

    /// Writes the row ∇gᵀy(z) − s ≤ ∇gᵀȳ − g(ȳ) (normalised).
    fn write_out(
        &mut self,
        p: usize,
        si: usize,
        sub: Option<usize>,
        gv: f64,
        grad: &[f64; 3],
        ybar: &[f64; 3],
        yeq: &[f64; 3],
    ) {
        let d = self.d();
        let pr = &self.points[p];
        let rh = match (&pr.slots[si], sub) {
            (SlotRows::Out(rh), None) => rh,
            (SlotRows::In { w, .. }, Some(e)) => &w[e],
            _ => return,
        };
        let mut f: f64 = 1.0;
        for l in &pr.lmap {
            let c: f64 = (0..d).map(|o| grad[o] * l[o]).sum();
            f = f.max(c.abs());
        }
        let mut rhs = -gv;
        for o in 0..d {
            rhs += grad[o] * (ybar[o] - yeq[o]);
        }
        for (h, l) in rh.h_y.iter().zip(&pr.lmap) {
            let c: f64 = (0..d).map(|o| grad[o] * l[o]).sum();
            self.qp.a.nzval[self.a_pos[*h]] = c / f;
        }
        self.qp.a.nzval[self.a_pos[rh.h_s]] = -1.0 / f;
        self.qp.b[rh.row] = rhs / f;
    }

    /// Whether every linearised avoidance row is *strictly* inactive at the QP
    /// point `z`: its value (without the slack) is below −`delta` (rows are
    /// normalised, |∂/∂y| ≤ 1). For a keep-in slot the σ row is evaluated at the
    /// smallest feasible w_i = max(0, ĝ_i), or holds when every ĝ_i with a
    /// nonzero weight is below −`delta` and b ≥ 0. Vacant sensed slots (0·y − σ ≤ 0)
    /// carry no penalty and are skipped. When this holds, the convexified
    /// penalty of the QP is identically zero in a neighbourhood of `z`.
    pub fn penalty_inactive(&self, z: &[f64], delta: f64) -> bool {
        let a = &self.qp.a.nzval;
        let b = &self.qp.b;
        let val = |pr: &PointRows, rh: &RowH| -> (f64, bool) {
            let mut v = -b[rh.row];
            let mut any = b[rh.row] != 0.0;
            for (h, &col) in rh.h_y.iter().zip(&pr.cols) {
                let c = a[self.a_pos[*h]];
                any |= c != 0.0;
                v += c * z.get(col).copied().unwrap_or(f64::NAN);
            }
            (v, any)
        };
        for pr in &self.points {
            for slot in &pr.slots {
                let v = match slot {
                    SlotRows::Out(rh) => match val(pr, rh) {
                        (_, false) => continue,
                        (v, true) => v,
                    },
                    SlotRows::In {
                        w, sig_row, h_w, ..
                    } => {
                        // φ(z) = Σ c_i max(0, ĝ_i(z)) − b with c_i ≥ 0: zero near z
                        // also when every weighted ĝ_i is strictly negative and b ≥ 0.
                        let mut v = -b[*sig_row];
                        let mut all_neg = true;
                        for (rh, h) in w.iter().zip(h_w) {
                            let c = a[self.a_pos[*h]];
                            let g = val(pr, rh).0;
                            if c != 0.0 {
                                all_neg &= g < -delta;
                            }
                            v += c * g.max(0.0);
                        }
                        if all_neg && b[*sig_row] >= 0.0 {
                            continue;
                        }
                        v
                    }
                };
                if v.is_nan() || v >= -delta {
                    return false;
                }
            }
        }
        true
    }

    /// Reads (u, θ) of a QP solution into `plan` (states are re-simulated by the caller).
    pub fn read_solution(&self, z: &[f64], plan: &mut Plan) {
        let lay = &self.qp.layout;
        let (nx, nu) = (lay.nx, lay.nu);
        for k in 0..lay.horizon {
            plan.u[k * nu..(k + 1) * nu].copy_from_slice(&z[lay.u(k)..lay.u(k) + nu]);
        }
        plan.theta
            .copy_from_slice(&z[lay.theta_off..lay.theta_off + lay.ntheta]);
        plan.x[..nx].copy_from_slice(&z[lay.x(0)..lay.x(0) + nx]);
    }
}

#[cfg(test)]
mod tests {
    use super::{Plan, diagonal_of, quad, quad_w};

    /// A scenario of `scenarios/` and its controller.
    fn scenario_controller(name: &str) -> (common::scenario::Scenario, crate::Controller) {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios")
            .join(name);
        let s = common::scenario::Scenario::load(path).expect("scenario");
        let ctl = crate::Controller::from_scenario(&s).expect("design");
        (s, ctl)
    }

    /// The exact-penalty term's dead zone: on the UAV design (terminal equality
    /// x(N) = x_a, state bounds), a plan at the steady state costs nothing; moving
    /// x(N) or a state past its bound by rounding-sized amounts costs nothing
    /// either, and by 1e-5 costs ρ·(1e-5 − τ(1 + m)), m the row's magnitude.
    #[test]
    fn soft_term_prices_violations_beyond_the_qp_tolerance() {
        let (s, ctl) = scenario_controller("uav_cluttered.toml");
        let pb = ctl.problem();
        let d = &pb.design;
        let (nx, n) = (d.nx, d.horizon);
        let (rho, tau) = (pb.soft_weight, pb.soft_tol);
        assert_eq!(tau, s.controller.solver.qp_tol);
        assert_eq!(d.terminal.kind, super::TerminalKind::Equality);
        let at_rest = Plan::zeros(d);
        assert_eq!(pb.cost(&at_rest, &[]).soft, 0.0);
        for (delta, priced) in [(1e-13, false), (1e-10, false), (1e-5, true)] {
            // x(N)_0 off x_a: the equality rows on x(N)_0 carry it (the row of
            // component 0 of x(N) − x_a, magnitude δ)
            let mut p = Plan::zeros(d);
            p.x[n * nx] = delta;
            let c = pb.cost(&p, &[]);
            let g = &d.terminal.g_x;
            let want: f64 = (0..g.nrows())
                .map(|i| {
                    let r = (g[(i, 0)] * delta).abs();
                    (r - tau * (1.0 + r)).max(0.0)
                })
                .sum::<f64>()
                * rho;
            assert!(
                (c.soft - want).abs() <= 1e-9 * want.max(1e-300),
                "{delta}: {} vs {want}",
                c.soft
            );
            assert_eq!(c.soft > 0.0, priced, "{delta}: {}", c.soft);
            // a state at stage 1 past its upper bound by δ
            let j = (0..nx)
                .find(|&j| d.x_hi[j].is_finite())
                .expect("a bounded state");
            let mut p = Plan::zeros(d);
            p.x[nx + j] = d.x_hi[j] + delta;
            let xv = p.x[nx + j];
            let want = rho * ((xv - d.x_hi[j]) - tau * (1.0 + xv.abs())).max(0.0);
            let c = pb.cost(&p, &[]);
            assert!(
                (c.soft - want).abs() <= 1e-6 * want.max(1e-300),
                "{delta}: {} vs {want}",
                c.soft
            );
            assert_eq!(c.soft > 0.0, priced, "{delta}: {}", c.soft);
        }
    }

    /// `point_output` over the nonzeros of C, D and M_y equals the dense rows'
    /// sums bit for bit, at every stage, the terminal point (u_N = M_u θ) and
    /// y_a, on the ball-on-plate and UAV designs with seeded random plans.
    #[test]
    fn point_output_equals_the_dense_rows() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(13);
        for name in ["ball_plate_t1.toml", "uav_cluttered.toml"] {
            let (_, ctl) = scenario_controller(name);
            let pb = ctl.problem();
            let d = &pb.design;
            let (nx, nu, n) = (d.nx, d.nu, d.horizon);
            for _ in 0..20 {
                let mut plan = Plan::zeros(d);
                for v in plan.x.iter_mut().chain(&mut plan.u).chain(&mut plan.theta) {
                    *v = rng.gen_range(-3.0..3.0);
                }
                for p in 0..n + 2 {
                    let mut y = [0.0; 3];
                    pb.point_output(&plan, p, &mut y);
                    for (oi, &o) in pb.outputs.iter().enumerate() {
                        let mut want = d.y_eq[o];
                        if p <= n {
                            for j in 0..nx {
                                want += d.c[(o, j)] * plan.x[p * nx + j];
                            }
                            for j in 0..nu {
                                let uj: f64 = if p < n {
                                    plan.u[p * nu + j]
                                } else {
                                    (0..d.ntheta).map(|t| d.m_u[(j, t)] * plan.theta[t]).sum()
                                };
                                want += d.d[(o, j)] * uj;
                            }
                        } else {
                            for t in 0..d.ntheta {
                                want += d.m_y[(o, t)] * plan.theta[t];
                            }
                        }
                        assert_eq!(
                            y[oi].to_bits(),
                            want.to_bits(),
                            "{name} point {p} output {oi}"
                        );
                    }
                }
            }
        }
    }

    /// The slice-wise vᵀ M v equals nalgebra's product, for non-symmetric M of
    /// sizes 0 to 12; a size mismatch gives NaN.
    #[test]
    fn quad_equals_nalgebra() {
        for n in 0..=12usize {
            let m =
                nalgebra::DMatrix::from_fn(n, n, |i, j| (i as f64 + 1.0) * 0.3 - j as f64 * 0.7);
            let v: Vec<f64> = (0..n).map(|i| (i as f64 * 1.3).sin()).collect();
            let dv = nalgebra::DVector::from_column_slice(&v);
            let want = (dv.transpose() * &m * &dv)[(0, 0)];
            assert!(
                (quad(&m, &v) - want).abs() <= 1e-12 * (1.0 + want.abs()),
                "n = {n}"
            );
        }
        assert!(quad(&nalgebra::DMatrix::zeros(3, 3), &[1.0, 2.0]).is_nan());
    }

    /// The diagonal shortcut of the cost's vᵀ Q v gives the dense sum's value bit
    /// for bit (seeded random diagonals and vectors, sizes 0 to 12), and a matrix
    /// with one off-diagonal entry has no diagonal form.
    #[test]
    fn diagonal_quad_equals_dense_bitwise() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for n in 0..=12usize {
            for _ in 0..20 {
                let dg: Vec<f64> = (0..n).map(|_| rng.gen_range(0.0..1e4)).collect();
                let m = nalgebra::DMatrix::from_fn(n, n, |i, j| if i == j { dg[i] } else { 0.0 });
                let v: Vec<f64> = (0..n).map(|_| rng.gen_range(-50.0..50.0)).collect();
                let diag = diagonal_of(&m).expect("diagonal");
                assert_eq!(diag, dg);
                let (a, b) = (quad_w(&m, Some(&diag), &v), quad(&m, &v));
                assert!(
                    a.to_bits() == b.to_bits() || (a == 0.0 && b == 0.0),
                    "n = {n}: {a} vs {b}"
                );
            }
        }
        let mut m = nalgebra::DMatrix::<f64>::identity(4, 4);
        m[(1, 2)] = 1e-300;
        assert!(diagonal_of(&m).is_none());
        assert!(quad_w(&m, None, &[1.0; 4]).to_bits() == quad(&m, &[1.0; 4]).to_bits());
    }
}
