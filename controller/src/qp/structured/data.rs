//! The problem data: as given, and scaled (what the iteration works on), with
//! the products the iteration forms with it.

/// The problem data as given, unscaled (P is constant).
#[derive(Debug, Clone)]
pub(super) struct Given {
    /// The nonzeros of P.
    pub(super) p: Vec<f64>,
    /// The nonzeros of A.
    pub(super) a: Vec<f64>,
    pub(super) q: Vec<f64>,
    pub(super) b: Vec<f64>,
    /// Constant of the cost ([`QpData::obj_offset`](crate::qp::QpData::obj_offset)).
    pub(super) c: f64,
}

/// The scaled problem data (c D P D, c D q, E A D, E b) and its copies by
/// rows: the iteration's products read only these.
#[derive(Debug, Clone)]
pub(super) struct ScaledData {
    /// Number of variables and of equality rows.
    pub(super) n: usize,
    pub(super) me: usize,
    pub(super) p_colptr: Vec<usize>,
    pub(super) p_rowval: Vec<u32>,
    pub(super) p_nzval: Vec<f64>,
    /// End of each column's off-diagonal entries (`p_colptr[j + 1] − 1` when the
    /// column ends with its diagonal, as a sorted upper triangle does), so that
    /// [`ScaledData::p_mul`] needs no per-entry branch; `None` when some
    /// column holds its diagonal elsewhere (then the general loop runs).
    pub(super) p_offend: Option<Vec<usize>>,
    pub(super) a_colptr: Vec<usize>,
    pub(super) a_rowval: Vec<u32>,
    pub(super) a_nzval: Vec<f64>,
    /// Column of each nonzero of A.
    pub(super) a_col: Vec<u32>,
    pub(super) q: Vec<f64>,
    /// ‖q‖∞ of the scaled q (set with it, when the data is rescaled).
    pub(super) q_inf: f64,
    pub(super) b: Vec<f64>,
    /// A_I alone (CSC, rows 0..mi), for the products that need only the
    /// inequality rows; `ai_nz` maps its entries to A's, `ai_val` holds the scaled
    /// values (refreshed with A's).
    pub(super) ai_colptr: Vec<usize>,
    pub(super) ai_rowval: Vec<u32>,
    pub(super) ai_nz: Vec<u32>,
    pub(super) ai_val: Vec<f64>,
    /// A by rows (CSR, columns ascending in each row; `ar_nz` maps its entries to
    /// A's, `ar_val` holds the scaled values, refreshed with A's): A z as row dot
    /// products, with the sum of each row in the same order as a CSC scatter but
    /// without the scatter's zero fill and read-modify-write of the output.
    pub(super) ar_ptr: Vec<usize>,
    pub(super) ar_col: Vec<u32>,
    pub(super) ar_nz: Vec<u32>,
    pub(super) ar_val: Vec<f64>,
    /// Elastic slack of each inequality row (nonzero index into A, `u32::MAX` if none).
    pub(super) elastic: Vec<u32>,
}

impl ScaledData {
    /// out = P z (P symmetric, upper triangle stored).
    pub(super) fn p_mul(&self, z: &[f64], out: &mut [f64]) {
        out.fill(0.0);
        let Some(offend) = &self.p_offend else {
            for j in 0..self.n {
                let zj = z[j];
                let mut acc = 0.0;
                for t in self.p_colptr[j]..self.p_colptr[j + 1] {
                    let i = self.p_rowval[t] as usize;
                    let v = self.p_nzval[t];
                    if i == j {
                        acc += v * zj;
                    } else {
                        out[i] += v * zj;
                        acc += v * z[i];
                    }
                }
                out[j] += acc;
            }
            return;
        };
        // the same sums in the same order: off-diagonals, then the diagonal (last)
        for (j, (w, &oe)) in self.p_colptr.windows(2).zip(offend).enumerate() {
            let zj = z[j];
            let mut acc = 0.0;
            for (&i, &v) in self.p_rowval[w[0]..oe].iter().zip(&self.p_nzval[w[0]..oe]) {
                let i = i as usize;
                out[i] += v * zj;
                acc += v * z[i];
            }
            if oe < w[1] {
                acc += self.p_nzval[oe] * zj;
            }
            out[j] += acc;
        }
    }

    /// out = A z (all rows).
    pub(super) fn a_mul(&self, z: &[f64], out: &mut [f64]) {
        self.rows_mul(0, z, out);
    }

    /// out = A_I z (the inequality rows only, `out` mi long).
    pub(super) fn ai_mul(&self, z: &[f64], out: &mut [f64]) {
        self.rows_mul(self.me, z, out);
    }

    /// out\[i\] = (A z)\[r0 + i\] for the rows r0.. of A, by the CSR copy.
    pub(super) fn rows_mul(&self, r0: usize, z: &[f64], out: &mut [f64]) {
        let ptr = &self.ar_ptr[r0..];
        for (o, w) in out.iter_mut().zip(ptr.windows(2)) {
            let (lo, hi) = (w[0], w[1]);
            let mut s = 0.0;
            for (&c, &v) in self.ar_col[lo..hi].iter().zip(&self.ar_val[lo..hi]) {
                s += v * z[c as usize];
            }
            *o = s;
        }
    }

    /// out = A_Iᵀ v (v over the inequality rows).
    pub(super) fn ait_mul(&self, v: &[f64], out: &mut [f64]) {
        for (j, o) in out.iter_mut().enumerate().take(self.n) {
            let (lo, hi) = (self.ai_colptr[j], self.ai_colptr[j + 1]);
            let mut s = 0.0;
            for (&r, &a) in self.ai_rowval[lo..hi].iter().zip(&self.ai_val[lo..hi]) {
                s += a * v[r as usize];
            }
            *o = s;
        }
    }

    /// out = Aᵀ v (v over all rows).
    pub(super) fn at_mul(&self, v: &[f64], out: &mut [f64]) {
        for (o, w) in out[..self.n].iter_mut().zip(self.a_colptr.windows(2)) {
            let (lo, hi) = (w[0], w[1]);
            let mut s = 0.0;
            for (&a, &r) in self.a_nzval[lo..hi].iter().zip(&self.a_rowval[lo..hi]) {
                s += a * v[r as usize];
            }
            *o = s;
        }
    }

    /// out += c · (row r of A) over that row's entries (the scaled A, by rows).
    pub(super) fn add_row(&self, r: usize, c: f64, out: &mut [f64]) {
        for e in self.ar_ptr[r]..self.ar_ptr[r + 1] {
            out[self.ar_col[e] as usize] += self.ar_val[e] * c;
        }
    }
}

/// `v`, or 0 if it is not finite (an unusable cost constant only loses its scaling role).
pub(super) fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() { v } else { 0.0 }
}
