//! `controller.csv`: one row per fresh step, written and flushed as the step is answered.
//!
//! The process writes it through a [`common::record::RowFile`]: every flush commits whole
//! rows, and a write error (full disk, read-only file system) is returned with the file
//! named, which ends the controller with a non-zero exit.
//!
//! Header `seq,t,status,sqp_iters,qp_iters,solve_us,n_obstacles,flags,stale,cost,cost_stage,
//! cost_offset,cost_avoid`, then `y_a0..`, `target0..` (ny each) and `u0..` (nu); with the
//! estimator on, then `xhat0..` (nx, absolute) and `dhat0..` (n_d), empty before the
//! filter's first measurement.

use common::msg::{Input, InputStatus, Telemetry};

/// Writes `controller.csv`: one row per fresh step.
pub struct Recorder<W: std::io::Write> {
    w: W,
    ny: usize,
    nu: usize,
    rows: u64,
    /// (nx, n_d) of the estimate columns, when the estimator is on.
    est_dims: Option<(usize, usize)>,
    /// [x̂; d̂] of the next row (empty: not yet estimated).
    est: Vec<f64>,
}

impl<W: std::io::Write> Recorder<W> {
    /// Writes the header and flushes it (an unwritable file fails here, before the run).
    pub fn new(w: W, ny: usize, nu: usize) -> std::io::Result<Self> {
        Self::with_estimate(w, ny, nu, None)
    }

    /// Like [`Recorder::new`], with the estimate columns `xhat0..` (nx) and `dhat0..`
    /// (n_d) when `est_dims` = Some((nx, n_d)).
    pub fn with_estimate(
        mut w: W,
        ny: usize,
        nu: usize,
        est_dims: Option<(usize, usize)>,
    ) -> std::io::Result<Self> {
        write!(
            w,
            "seq,t,status,sqp_iters,qp_iters,solve_us,n_obstacles,flags,stale,cost,cost_stage,cost_offset,cost_avoid"
        )?;
        for i in 0..ny {
            write!(w, ",y_a{i}")?;
        }
        for i in 0..ny {
            write!(w, ",target{i}")?;
        }
        for i in 0..nu {
            write!(w, ",u{i}")?;
        }
        if let Some((nx, nd)) = est_dims {
            for i in 0..nx {
                write!(w, ",xhat{i}")?;
            }
            for i in 0..nd {
                write!(w, ",dhat{i}")?;
            }
        }
        writeln!(w)?;
        w.flush()?;
        let cap = est_dims.map_or(0, |(nx, nd)| nx + nd);
        Ok(Recorder {
            w,
            ny,
            nu,
            rows: 0,
            est_dims,
            est: Vec::with_capacity(cap),
        })
    }

    /// Sets the estimate [x̂; d̂] written with the next row (ignored without estimate columns).
    pub fn set_estimate(&mut self, est: Option<&[f64]>) {
        self.est.clear();
        if let (Some((nx, nd)), Some(e)) = (self.est_dims, est)
            && e.len() == nx + nd
        {
            self.est.extend_from_slice(e);
        }
    }

    /// Appends one step and flushes it.
    pub fn record(
        &mut self,
        t: f64,
        stale: u64,
        input: &Input,
        tel: &Telemetry,
    ) -> std::io::Result<()> {
        let status = InputStatus::from_u32(tel.status).map_or("unknown", InputStatus::name);
        write!(
            self.w,
            "{},{:.6},{},{},{},{:.1},{},{},{},{:.9e},{:.9e},{:.9e},{:.9e}",
            tel.seq,
            t,
            status,
            tel.sqp_iters,
            tel.qp_iters,
            tel.solve_ns as f64 * 1e-3,
            tel.n_obstacles,
            tel.flags,
            stale,
            tel.cost,
            tel.cost_stage,
            tel.cost_offset,
            tel.cost_avoid
        )?;
        for i in 0..self.ny {
            write!(self.w, ",{:.9}", tel.y_a[i])?;
        }
        for i in 0..self.ny {
            write!(self.w, ",{:.9}", tel.target[i])?;
        }
        for i in 0..self.nu {
            write!(self.w, ",{:.9}", input.u[i])?;
        }
        if let Some((nx, nd)) = self.est_dims {
            if self.est.is_empty() {
                for _ in 0..nx + nd {
                    write!(self.w, ",")?;
                }
            } else {
                for v in &self.est {
                    write!(self.w, ",{v:.9e}")?;
                }
            }
        }
        writeln!(self.w)?;
        self.rows += 1;
        // One write per row: after a crash the records up to the fault are complete.
        self.w.flush()?;
        Ok(())
    }

    /// Flushes the writer.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.w.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recorder_writes_header_and_rows() {
        let mut buf = Vec::new();
        {
            let mut r = Recorder::new(&mut buf, 2, 2).unwrap();
            let tel = Telemetry {
                seq: 3,
                ny: 2,
                ..Default::default()
            };
            let i = Input::new(3, &[0.1, -0.2], InputStatus::Optimal);
            r.record(0.75, 0, &i, &tel).unwrap();
            r.flush().unwrap();
        }
        let text = String::from_utf8(buf).unwrap();
        let mut lines = text.lines();
        let h = lines.next().unwrap();
        assert!(
            h.starts_with("seq,t,status") && h.ends_with("y_a0,y_a1,target0,target1,u0,u1"),
            "{h}"
        );
        let row = lines.next().unwrap();
        assert!(row.starts_with("3,0.750000,optimal,"), "{row}");
        assert_eq!(row.split(',').count(), h.split(',').count());
    }

    /// With the estimator on, `xhat*` and `dhat*` follow the inputs; empty cells before
    /// the first estimate.
    #[test]
    fn recorder_writes_estimate_columns() {
        let mut buf = Vec::new();
        {
            let mut r = Recorder::with_estimate(&mut buf, 1, 1, Some((2, 1))).unwrap();
            let tel = Telemetry {
                ny: 1,
                ..Default::default()
            };
            let i = Input::new(0, &[0.1], InputStatus::Optimal);
            r.set_estimate(None);
            r.record(0.0, 0, &i, &tel).unwrap();
            r.set_estimate(Some(&[1.0, 2.0, 0.5]));
            r.record(0.1, 0, &i, &tel).unwrap();
        }
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert!(lines[0].ends_with(",u0,xhat0,xhat1,dhat0"), "{}", lines[0]);
        assert!(lines[1].ends_with(",,,"), "{}", lines[1]);
        assert!(lines[2].ends_with(",5.000000000e-1"), "{}", lines[2]);
        for l in &lines {
            assert_eq!(l.split(',').count(), lines[0].split(',').count());
        }
    }

    /// A full disk (the record a symlink to /dev/full): the error names the file.
    #[cfg(target_os = "linux")]
    #[test]
    fn write_error_names_the_file() {
        let dir = std::env::temp_dir().join(format!("ctrl-record-full-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("controller.csv");
        std::os::unix::fs::symlink("/dev/full", &path).unwrap();
        let file = common::record::RowFile::create(&path).unwrap();
        let e = Recorder::new(file, 2, 2)
            .err()
            .expect("the header cannot be written");
        assert_eq!(e.kind(), std::io::ErrorKind::StorageFull);
        assert!(e.to_string().contains("controller.csv"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
