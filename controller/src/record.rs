//! `controller.csv`: one row per fresh step, written and flushed as the step is answered.
//!
//! The process writes it through a [`common::record::RowFile`]: every flush commits whole
//! rows, and a write error (full disk, read-only file system) is returned with the file
//! named, which ends the controller with a non-zero exit.
//!
//! Header `seq,t,status,sqp_iters,qp_iters,solve_us,n_obstacles,flags,stale,cost,cost_stage,
//! cost_offset,cost_avoid`, then `y_a0..`, `target0..` (ny each) and `u0..` (nu); with the
//! hard clearance on, then `clear_deficit,clear_slack,clear_action` (the published plan's
//! largest deficit in m, whether the SQP's plan crossed the clearance, what the check did);
//! then the named numeric columns of the other features that are switched on
//! ([`Recorder::with_columns`], [`ExtraColumns`]: the escape layer's, then the estimator's
//! `xhat0..` (nx, absolute) and `dhat0..` (n_d), empty before the filter's first
//! measurement). With every feature off the header is the paper's alone.

use common::msg::{Input, InputStatus, Telemetry};

use crate::control::ClearanceStep;

/// Writes `controller.csv`: one row per fresh step.
pub struct Recorder<W: std::io::Write> {
    w: W,
    ny: usize,
    nu: usize,
    rows: u64,
    clearance: bool,
    extra: usize,
}

impl<W: std::io::Write> Recorder<W> {
    /// Writes the header and flushes it (an unwritable file fails here, before the run).
    pub fn new(w: W, ny: usize, nu: usize) -> std::io::Result<Self> {
        Self::with_columns(w, ny, nu, false, &[])
    }

    /// Like [`Recorder::new`], with the clearance columns when `clearance`, then the
    /// numeric columns named in `extra`, filled by [`Recorder::record_with`].
    pub fn with_columns(
        mut w: W,
        ny: usize,
        nu: usize,
        clearance: bool,
        extra: &[String],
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
        if clearance {
            write!(w, ",clear_deficit,clear_slack,clear_action")?;
        }
        for name in extra {
            write!(w, ",{name}")?;
        }
        writeln!(w)?;
        w.flush()?;
        Ok(Recorder {
            w,
            ny,
            nu,
            rows: 0,
            clearance,
            extra: extra.len(),
        })
    }

    /// Appends one step and flushes it.
    pub fn record(
        &mut self,
        t: f64,
        stale: u64,
        input: &Input,
        tel: &Telemetry,
    ) -> std::io::Result<()> {
        self.record_with(t, stale, input, tel, None, &[])
    }

    /// Appends one step with its clearance (written only if the recorder has the
    /// clearance columns; `None` there writes an unchecked step) and the values of the
    /// extra columns (a missing or NaN value: an empty cell, "not available"), and
    /// flushes it.
    pub fn record_with(
        &mut self,
        t: f64,
        stale: u64,
        input: &Input,
        tel: &Telemetry,
        clear: Option<ClearanceStep>,
        extra: &[f64],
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
        if self.clearance {
            let c = clear.unwrap_or_default();
            write!(
                self.w,
                ",{:.6},{},{}",
                c.deficit,
                u8::from(c.slack_active),
                c.action.name()
            )?;
        }
        for i in 0..self.extra {
            match extra.get(i) {
                Some(v) if !v.is_nan() => write!(self.w, ",{v}")?,
                _ => write!(self.w, ",")?,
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

/// The named numeric columns of the switched-on features: the escape layer's, then the
/// estimator's `xhat0..`, `dhat0..`. The row buffer is allocated once.
pub struct ExtraColumns {
    /// Column names, in row order.
    pub names: Vec<String>,
    n_escape: usize,
    n_est: usize,
    row: Vec<f64>,
}

impl ExtraColumns {
    /// The columns of the escape layer (`escape`) and of an estimator of dimensions
    /// `est_dims` = (nx, n_d), when it is on.
    pub fn new(escape: Vec<String>, est_dims: Option<(usize, usize)>) -> Self {
        let n_escape = escape.len();
        let mut names = escape;
        let (nx, nd) = est_dims.unwrap_or((0, 0));
        names.extend((0..nx).map(|i| format!("xhat{i}")));
        names.extend((0..nd).map(|i| format!("dhat{i}")));
        let row = Vec::with_capacity(names.len());
        ExtraColumns {
            names,
            n_escape,
            n_est: nx + nd,
            row,
        }
    }

    /// One row's values: each feature's own, NaN (an empty cell) where it has none yet.
    pub fn fill(&mut self, escape: &[f64], estimate: Option<&[f64]>) -> &[f64] {
        self.row.clear();
        for i in 0..self.n_escape {
            self.row.push(escape.get(i).copied().unwrap_or(f64::NAN));
        }
        match estimate {
            Some(e) if e.len() == self.n_est => self.row.extend_from_slice(e),
            _ => self.row.extend(std::iter::repeat_n(f64::NAN, self.n_est)),
        }
        &self.row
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

    /// The clearance columns come first, then the named columns; a missing or NaN value
    /// is an empty cell, and every row has the header's width.
    #[test]
    fn recorder_writes_clearance_then_extra_columns() {
        let mut buf = Vec::new();
        {
            let names = ["a".to_string(), "b".to_string(), "c".to_string()];
            let mut r = Recorder::with_columns(&mut buf, 1, 1, true, &names).unwrap();
            let tel = Telemetry {
                ny: 1,
                ..Default::default()
            };
            let i = Input::new(0, &[0.1], InputStatus::Optimal);
            r.record_with(0.0, 0, &i, &tel, None, &[1.5, f64::NAN])
                .unwrap();
        }
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert!(
            lines[0].ends_with(",u0,clear_deficit,clear_slack,clear_action,a,b,c"),
            "{}",
            lines[0]
        );
        assert!(lines[1].ends_with(",1.5,,"), "{}", lines[1]);
        assert_eq!(lines[1].split(',').count(), lines[0].split(',').count());
    }

    /// The estimator's columns follow the escape layer's; before the first estimate
    /// they are empty, and every row keeps the header's width.
    #[test]
    fn extra_columns_escape_then_estimate() {
        let mut x = ExtraColumns::new(vec!["stalled".into()], Some((2, 1)));
        assert_eq!(x.names, ["stalled", "xhat0", "xhat1", "dhat0"]);
        assert_eq!(
            x.fill(&[1.0], Some(&[1.0, 2.0, 0.5])),
            &[1.0, 1.0, 2.0, 0.5]
        );
        let row = x.fill(&[], None).to_vec();
        assert_eq!(row.len(), 4);
        assert!(row.iter().all(|v| v.is_nan()));
        let mut buf = Vec::new();
        {
            let mut r = Recorder::with_columns(&mut buf, 1, 1, false, &x.names).unwrap();
            let tel = Telemetry {
                ny: 1,
                ..Default::default()
            };
            let i = Input::new(0, &[0.1], InputStatus::Optimal);
            r.record_with(0.0, 0, &i, &tel, None, &row).unwrap();
            let vals = x.fill(&[0.0], Some(&[1.0, 2.0, 0.5]));
            r.record_with(0.1, 0, &i, &tel, None, vals).unwrap();
        }
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert!(
            lines[0].ends_with(",u0,stalled,xhat0,xhat1,dhat0"),
            "{}",
            lines[0]
        );
        assert!(lines[1].ends_with(",,,,"), "{}", lines[1]);
        assert!(lines[2].ends_with(",0,1,2,0.5"), "{}", lines[2]);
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
