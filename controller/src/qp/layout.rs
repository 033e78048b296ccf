//! Variable layout of the MPC QP: stage by stage, globals last.

/// Variable layout of the MPC QP.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    /// Horizon N.
    pub horizon: usize,
    /// State dimension.
    pub nx: usize,
    /// Input dimension.
    pub nu: usize,
    /// Dimension of θ.
    pub ntheta: usize,
    /// Avoidance slack variables per output point.
    pub n_av: usize,
    /// State-bound slacks per stage (0 or 1).
    pub n_sb: usize,
    /// General-row slacks per stage k < N (0 or 1).
    pub n_g: usize,
    /// Terminal slacks (stage N).
    pub n_term: usize,
    /// Offset of x_k, k = 0..=N.
    pub stage_off: Vec<usize>,
    /// Offset of θ.
    pub theta_off: usize,
    /// Offset of the avoidance slacks of y_a.
    pub ya_off: usize,
    /// Total number of variables.
    pub nvar: usize,
}

impl Layout {
    /// Builds the layout.
    pub fn new(
        horizon: usize,
        nx: usize,
        nu: usize,
        ntheta: usize,
        n_av: usize,
        n_sb: usize,
        n_g: usize,
        n_term: usize,
    ) -> Layout {
        let mut stage_off = Vec::with_capacity(horizon + 1);
        let mut off = 0;
        for _ in 0..horizon {
            stage_off.push(off);
            off += nx + nu + n_av + n_sb + n_g;
        }
        stage_off.push(off);
        off += nx + n_av + n_sb + n_term;
        let theta_off = off;
        off += ntheta;
        let ya_off = off;
        off += n_av;
        Layout {
            horizon,
            nx,
            nu,
            ntheta,
            n_av,
            n_sb,
            n_g,
            n_term,
            stage_off,
            theta_off,
            ya_off,
            nvar: off,
        }
    }
    /// Index of x_k\[0\].
    pub fn x(&self, k: usize) -> usize {
        self.stage_off[k]
    }
    /// Index of u_k\[0\] (k < N).
    pub fn u(&self, k: usize) -> usize {
        self.stage_off[k] + self.nx
    }
    /// Index of the first avoidance slack of output point k (k ≤ N), or of y_a for k = N + 1.
    pub fn av(&self, k: usize) -> usize {
        if k > self.horizon {
            self.ya_off
        } else if k == self.horizon {
            self.stage_off[k] + self.nx
        } else {
            self.stage_off[k] + self.nx + self.nu
        }
    }
    /// Index of the state-bound slack of stage k (if `n_sb == 1`).
    pub fn sb(&self, k: usize) -> usize {
        self.av(k) + self.n_av
    }
    /// Index of the general-row slack of stage k < N (if `n_g == 1`).
    pub fn g(&self, k: usize) -> usize {
        self.sb(k) + self.n_sb
    }
    /// Index of the first terminal slack.
    pub fn term(&self) -> usize {
        self.sb(self.horizon) + self.n_sb
    }
}
