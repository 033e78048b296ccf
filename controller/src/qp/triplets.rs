//! Triplet lists for building the QP's CSC matrices with known value slots.

use clarabel::algebra::CscMatrix;

/// Triplet list that remembers where every entry lands in the CSC value array.
#[derive(Debug, Default, Clone)]
pub struct Triplets {
    rows: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
}

impl Triplets {
    /// Adds an entry and returns its handle (duplicates are summed).
    pub fn push(&mut self, r: usize, c: usize, v: f64) -> usize {
        self.rows.push(r);
        self.cols.push(c);
        self.vals.push(v);
        self.rows.len() - 1
    }
    /// Number of entries pushed.
    pub fn len(&self) -> usize {
        self.rows.len()
    }
    /// Whether no entry was pushed.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
    /// Builds the m×n CSC matrix (explicit zeros kept) and the map handle → nz index.
    pub fn to_csc(&self, m: usize, n: usize) -> (CscMatrix<f64>, Vec<usize>) {
        let mut order: Vec<usize> = (0..self.len()).collect();
        order.sort_by_key(|&t| (self.cols[t], self.rows[t]));
        let mut colptr = vec![0usize; n + 1];
        let mut rowval = Vec::with_capacity(self.len());
        let mut nzval: Vec<f64> = Vec::with_capacity(self.len());
        let mut pos = vec![0usize; self.len()];
        let mut last: Option<(usize, usize)> = None;
        for &t in &order {
            let key = (self.cols[t], self.rows[t]);
            if last == Some(key) {
                let k = nzval.len() - 1;
                nzval[k] += self.vals[t];
                pos[t] = k;
                continue;
            }
            last = Some(key);
            rowval.push(self.rows[t]);
            nzval.push(self.vals[t]);
            pos[t] = nzval.len() - 1;
            colptr[self.cols[t] + 1] += 1;
        }
        for j in 0..n {
            colptr[j + 1] += colptr[j];
        }
        (CscMatrix::new(m, n, colptr, rowval, nzval), pos)
    }
}
