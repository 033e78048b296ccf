//! [`StructuredQp::new`]: the structure-detection steps in order, and the
//! allocation of every buffer.

use super::active_set::ActiveSet;
use super::block_ldl::BlockLdl;
use super::data::{Given, ScaledData, finite_or_zero};
use super::dense::inf_norm;
use super::equilibration::Scaling;
use super::iterate::Point;
use super::kkt::{BlockShape, Kkt, KktAssembly};
use super::kkt_map::{
    KktMap, assembled_pattern, diag_last, kkt_map, pair_groups, partial_assembly_holds, positions,
    riccati_copies, row_redo, stable_slacks,
};
use super::newton::{Direction, Work};
use super::pace::Pace;
use super::residuals::Products;
use super::structure::{
    Geometry, block_members, elastic_slacks, find_leaves, kkt_entries, nonzero_columns,
    stage_blocks,
};
use super::update::UpdateMap;
use super::{Requests, Stats, StructuredOptions, StructuredQp, riccati};
use crate::qp::{QpData, QpError};

impl StructuredQp {
    /// Detects the block structure from the layout and the patterns of P and A,
    /// and allocates every buffer.
    pub fn new(data: &QpData, opt: StructuredOptions) -> Result<StructuredQp, QpError> {
        let lay = &data.layout;
        let n = lay.nvar;
        let m = data.b.len();
        let me = data.n_eq;
        let mi = m - me;
        if data.p.n != n || data.a.n != n || data.a.m != m || data.q.len() != n {
            return Err(QpError("structured: inconsistent dimensions".into()));
        }
        // (row indices are stored as u32)
        if n.max(m) >= u32::MAX as usize {
            return Err(QpError(format!(
                "structured: {} variables and {} rows exceed the u32 indices",
                n, m
            )));
        }
        let mut qp = allocate(data, opt, detect(data, &opt)?);
        qp.rescale();
        let single = (0..m)
            .filter(|&r| qp.data.ar_ptr[r + 1] - qp.data.ar_ptr[r] == 1)
            .count();
        tracing::debug!(
            n,
            n_eq = me,
            n_ineq = mi,
            nnz_p = data.p.nzval.len(),
            nnz_a = data.a.nzval.len(),
            single_entry_rows = single,
            kkt_storage = qp.kkt.ldl.m.len(),
            riccati = qp.kkt.ldl.ric.is_some(),
            "structured QP built"
        );
        Ok(qp)
    }
}

/// The detection steps: stage blocks, KKT order, leaves, the storage geometry,
/// the KKT map, the closed-form slacks and the Riccati plan, the assembly
/// lists. Returns the factorisation, the assembly, the column of each nonzero
/// of A and the rows' elastic slacks.
fn detect(
    data: &QpData,
    opt: &StructuredOptions,
) -> Result<(Kkt, KktAssembly, Vec<u32>, Vec<u32>), QpError> {
    let lay = &data.layout;
    let n = lay.nvar;
    let me = data.n_eq;
    let mi = data.b.len() - me;
    let nb = lay.horizon + 1;
    let blk_of = stage_blocks(data)?;
    let members = block_members(data, &blk_of, nb);
    let entries = kkt_entries(data);
    let lv = find_leaves(data, &members, &blk_of, &entries.vents, nb);
    let elastic = elastic_slacks(data, &lv.is_leaf);
    let a_col = nonzero_columns(data);
    let (geo, ents) = Geometry::new(&members, &lv, &entries.vents, n, me, nb)?;
    let map = kkt_map(data, &geo, &entries.pair_src, &a_col, &lv.lend)?;
    let slacks = if opt.formulation.riccati {
        stable_slacks(data, &geo, &lv.is_leaf, &entries)
    } else {
        Vec::new()
    };
    let row_redo = row_redo(data, &geo);
    let pat = assembled_pattern(&geo, &ents, &map);
    let ldl_shape = BlockShape {
        doff: geo.doff.clone(),
        bsz: (0..=nb).map(|k| geo.boff[k + 1] - geo.boff[k]).collect(),
        tail: geo.doff[nb] + (geo.boff[nb + 1] - geo.boff[nb]).pow(2),
    };
    let total = geo.total;
    let KktMap {
        p_dest,
        p_dest_unique,
        reg_dest,
        eq_dest,
        pairs,
        lown,
        lfree,
        lsp,
        lsch,
    } = map;
    let (kpos, mut ldl) = block_ldl(geo, lv.lend, (lown, lfree, lsp, lsch), n + me);
    if opt.formulation.riccati {
        ldl.ric = riccati::Plan::detect(&ldl, &pat, &slacks);
    }
    let copies = riccati_copies(&ldl);
    let nnz = data.a.nzval.len();
    let (pairs, pairs_def) = pair_groups(&ldl, pairs, &slacks, nnz, mi);
    let part_asm = partial_assembly_holds(&ldl);
    let kkt = Kkt {
        kpos,
        ldl,
        ric_off: false,
        ir_floor: false,
        ir_stalls: 0,
        kv: vec![0.0; n + me],
        kr: vec![0.0; n + me],
    };
    let asm = KktAssembly {
        base: vec![0.0; total],
        ldl_shape,
        base_fix: vec![0.0; p_dest.len()],
        p_dest,
        p_dest_unique,
        reg_dest,
        eq_dest,
        pairs,
        pairs_def,
        ric_copy: copies.copy,
        ric_single: copies.single,
        ric_copy_ptr: copies.copy_ptr,
        ric_single_ptr: copies.single_ptr,
        part_asm,
        row_redo,
    };
    Ok((kkt, asm, a_col, elastic))
}

/// The backend on the detected structure, with every buffer allocated (the
/// data not yet scaled).
fn allocate(
    data: &QpData,
    opt: StructuredOptions,
    (kkt, asm, a_col, elastic): (Kkt, KktAssembly, Vec<u32>, Vec<u32>),
) -> StructuredQp {
    let n = data.layout.nvar;
    let m = data.b.len();
    let me = data.n_eq;
    let mi = m - me;
    let nnz = data.a.nzval.len();
    let (ai_colptr, ai_rowval, ai_nz) = inequality_columns(data);
    let (ar_ptr, ar_col, ar_nz) = rows_of(data);
    let upd = UpdateMap {
        chg: Vec::with_capacity(nnz),
        chg_cols: Vec::with_capacity(n),
        chg_rows: Vec::with_capacity(m),
        resc_rows: Vec::with_capacity(m),
        mark_col: vec![false; n],
        mark_row: vec![false; m],
        ai_pos: positions(&ai_nz, nnz),
        ar_pos: positions(&ar_nz, nnz),
        moved_dual: 0.0,
    };
    StructuredQp {
        opt,
        n,
        me,
        mi,
        given: Given {
            p: data.p.nzval.clone(),
            a: data.a.nzval.clone(),
            q: data.q.clone(),
            b: data.b.clone(),
            c: finite_or_zero(data.obj_offset),
        },
        scale: Scaling::new(n, m),
        data: ScaledData {
            n,
            me,
            p_colptr: data.p.colptr.clone(),
            p_rowval: data.p.rowval.iter().map(|&r| r as u32).collect(),
            p_nzval: data.p.nzval.clone(),
            p_offend: diag_last(&data.p.colptr, &data.p.rowval),
            a_colptr: data.a.colptr.clone(),
            a_rowval: data.a.rowval.iter().map(|&r| r as u32).collect(),
            a_nzval: data.a.nzval.clone(),
            a_col,
            q: data.q.clone(),
            q_inf: inf_norm(&data.q),
            b: data.b.clone(),
            ai_colptr,
            ai_rowval,
            ai_val: vec![0.0; ai_nz.len()],
            ai_nz,
            ar_ptr,
            ar_col,
            ar_nz,
            ar_val: vec![0.0; nnz],
            elastic,
        },
        upd,
        asm,
        kkt,
        it: Point::zeros(n, me, mi),
        best: Point::zeros(n, me, mi),
        warm: Point::zeros(n, me, mi),
        has_point: false,
        sol: vec![0.0; n],
        res: Products::new(n, m),
        dir: Direction::zeros(n, me, mi),
        work: Work::zeros(n, me, mi),
        aset: ActiveSet::new(mi),
        cut_last: false,
        req: Requests::default(),
        ipm_pace: Pace::default(),
        as_pace: Pace::default(),
        stats: Stats::default(),
    }
}

/// The leaves' owners, free leaves and Schur lists (CSR pointers, entries).
type LeafLists = (Vec<u32>, Vec<usize>, Vec<usize>, Vec<(u32, u32, u32)>);

/// The block factorisation's storage and plan on the geometry `g` (`lend`: the
/// leaves of each block; `nk`: the KKT size), and the KKT positions.
fn block_ldl(
    g: Geometry,
    lend: Vec<usize>,
    leaves: LeafLists,
    nk: usize,
) -> (Vec<usize>, BlockLdl) {
    let (lown, lfree, lsp, lsch) = leaves;
    let nb = g.nb;
    let ng = g.boff[nb + 1] - g.boff[nb];
    let nleaf = lown.len();
    let (erow_len, gact_len) = (g.erow.len(), g.gact.len());
    let ldl = BlockLdl {
        nb,
        boff: g.boff,
        doff: g.doff,
        eoff: g.eoff,
        erow: g.erow,
        erp: g.erp,
        gact: g.gact,
        goff: g.goff,
        signs: g.primal.iter().map(|&p| if p { 1 } else { -1 }).collect(),
        m: vec![0.0; g.total],
        d: vec![0.0; nk],
        dinv: vec![0.0; nk],
        tmp: vec![0.0; ng.max(1)],
        est: vec![0; erow_len],
        gst: vec![0; nb * gact_len],
        n_dyn: 0,
        ncore: g.ncore,
        ld_off: g.ld_off,
        lo_off: g.lo_off,
        lptr: g.lptr,
        lnbr: g.lnbr,
        lsp,
        lsch,
        lend,
        lfree,
        lown,
        lzero: vec![false; nleaf],
        ldyn: vec![0; nb + 1],
        ric: None,
        ric_active: false,
    };
    (g.kpos, ldl)
}

/// A_I alone by columns: column pointers, rows (0..mi) and A's nonzero of each entry.
fn inequality_columns(data: &QpData) -> (Vec<usize>, Vec<u32>, Vec<u32>) {
    let me = data.n_eq;
    let mut ai_colptr = vec![0usize];
    let (mut ai_rowval, mut ai_nz) = (Vec::new(), Vec::new());
    for j in 0..data.layout.nvar {
        for t in data.a.colptr[j]..data.a.colptr[j + 1] {
            let r = data.a.rowval[t];
            if r >= me {
                ai_rowval.push((r - me) as u32);
                ai_nz.push(t as u32);
            }
        }
        ai_colptr.push(ai_rowval.len());
    }
    (ai_colptr, ai_rowval, ai_nz)
}

/// A by rows (columns ascending in each row): row pointers, columns and A's
/// nonzero of each entry.
fn rows_of(data: &QpData) -> (Vec<usize>, Vec<u32>, Vec<u32>) {
    let m = data.b.len();
    let mut ar_ptr = vec![0usize; m + 1];
    for &r in &data.a.rowval {
        ar_ptr[r + 1] += 1;
    }
    for r in 0..m {
        ar_ptr[r + 1] += ar_ptr[r];
    }
    let nnz = data.a.nzval.len();
    let (mut ar_col, mut ar_nz) = (vec![0u32; nnz], vec![0u32; nnz]);
    let mut next = ar_ptr.clone();
    for j in 0..data.layout.nvar {
        for t in data.a.colptr[j]..data.a.colptr[j + 1] {
            let r = data.a.rowval[t];
            ar_col[next[r]] = j as u32;
            ar_nz[next[r]] = t as u32;
            next[r] += 1;
        }
    }
    (ar_ptr, ar_col, ar_nz)
}
