//! The supervisor's messages: to stderr (best-effort: a closed pipe or a dropped
//! terminal never stops the run) and to `OUT/supervisor.log` (so they survive a
//! closed stderr).

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::Path;

/// Where messages go.
#[derive(Debug)]
pub struct Console {
    quiet: bool,
    log: Option<File>,
    /// A progress line is on screen without its newline.
    mid_line: bool,
    last_progress: String,
}

impl Console {
    /// Messages to stderr only (until [`Console::log_to`]); `quiet` keeps informational
    /// messages and the progress line off stderr.
    pub fn new(quiet: bool) -> Console {
        Console {
            quiet,
            log: None,
            mid_line: false,
            last_progress: String::new(),
        }
    }

    /// Also append every message to `path`.
    pub fn log_to(&mut self, path: &Path) {
        self.log = OpenOptions::new().create(true).append(true).open(path).ok();
    }

    fn emit(&mut self, line: &str, to_stderr: bool) {
        if let Some(f) = &mut self.log {
            let _ = writeln!(f, "supervise: {line}");
        }
        if to_stderr {
            let mut e = std::io::stderr().lock();
            if self.mid_line {
                let _ = writeln!(e);
                self.mid_line = false;
            }
            let _ = writeln!(e, "supervise: {line}");
        }
    }

    /// An informational message (not with `--quiet`).
    pub fn info(&mut self, line: &str) {
        let q = self.quiet;
        self.emit(line, !q);
    }

    /// An error or failure: always shown.
    pub fn error(&mut self, line: &str) {
        self.emit(line, true);
    }

    /// Raw text to stderr (the rejected scenario's check output, the summary lines).
    pub fn raw(&mut self, text: &str, always: bool) {
        if self.quiet && !always {
            return;
        }
        let mut e = std::io::stderr().lock();
        if self.mid_line {
            let _ = writeln!(e);
            self.mid_line = false;
        }
        let _ = write!(e, "{text}");
        if !text.is_empty() && !text.ends_with('\n') {
            let _ = writeln!(e);
        }
    }

    /// Shows the progress line (rewritten in place) when it changed.
    pub fn progress(&mut self, line: &str) {
        let line = line.trim_end();
        if self.quiet || line.is_empty() || line == self.last_progress {
            return;
        }
        let _ = write!(std::io::stderr().lock(), "\r{line:<110}");
        self.last_progress = line.to_string();
        self.mid_line = true;
    }

    /// Ends a progress line.
    pub fn end_progress(&mut self) {
        if self.mid_line {
            let _ = writeln!(std::io::stderr().lock());
            self.mid_line = false;
        }
    }
}
