//! How every process writes its records: whole rows, flushed as they are committed,
//! and a failure that names the file.
//!
//! * [`RowFile`] — a record file (`trajectory.csv`, `controller.csv`, `obstacles.csv`).
//!   Writes are collected in memory and reach the file only at [`Write::flush`], in one
//!   `write_all`: a `kill -9` between two flushes leaves complete rows only. If the write
//!   fails (ENOSPC, EROFS, EIO…) the file is cut back to its last complete row, and the
//!   error names the file and says whether the cut worked; every later write fails too.
//! * [`write_atomic`] — a summary document: written to a temporary file beside it, then
//!   renamed over it, so a reader sees the old document or the whole new one, never a
//!   truncated one.

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// A record file written in whole rows (see the module docs).
#[derive(Debug)]
pub struct RowFile {
    file: File,
    path: PathBuf,
    pending: Vec<u8>,
    committed: u64,
    failed: bool,
}

impl RowFile {
    /// Creates (truncates) `path`; the error names the file.
    pub fn create(path: impl Into<PathBuf>) -> io::Result<RowFile> {
        let path = path.into();
        let file = File::create(&path).map_err(|e| named(&path, "cannot create", e))?;
        Ok(RowFile {
            file,
            path,
            pending: Vec::with_capacity(4096),
            committed: 0,
            failed: false,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes committed to the file so far (complete rows only).
    pub fn committed(&self) -> u64 {
        self.committed
    }
}

/// `io::Error` of the same kind, its message naming `path`.
fn named(path: &Path, what: &str, e: io::Error) -> io::Error {
    io::Error::new(e.kind(), format!("{what} {}: {e}", path.display()))
}

impl Write for RowFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.pending.extend_from_slice(buf);
        Ok(buf.len())
    }

    /// Commits the pending rows in one write. On failure the file is cut back to the
    /// last committed row (`set_len`), and the error says so (or why it could not be).
    fn flush(&mut self) -> io::Result<()> {
        if self.failed {
            self.pending.clear();
            return Err(io::Error::other(format!(
                "{}: not written after an earlier write error",
                self.path.display()
            )));
        }
        if self.pending.is_empty() {
            return Ok(());
        }
        match self.file.write_all(&self.pending) {
            Ok(()) => {
                self.committed += self.pending.len() as u64;
                self.pending.clear();
                Ok(())
            }
            Err(e) => {
                self.failed = true;
                self.pending.clear();
                let tail = match self.file.set_len(self.committed) {
                    Ok(()) => format!(
                        "the file ends after its last complete row ({} bytes)",
                        self.committed
                    ),
                    Err(t) => format!(
                        "its last row may be incomplete after byte {} (cannot cut it back: {t})",
                        self.committed
                    ),
                };
                Err(io::Error::new(
                    e.kind(),
                    format!("cannot write {}: {e}; {tail}", self.path.display()),
                ))
            }
        }
    }
}

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, synced,
/// then renamed over `path`. On failure the temporary file is removed and the error
/// names `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp{}", std::process::id()));
    let res = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    res.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        named(path, "cannot write", e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("common-record-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("temp dir");
        d
    }

    #[test]
    fn rows_reach_the_file_at_flush_only() {
        let d = dir("flush");
        let p = d.join("r.csv");
        let mut f = RowFile::create(&p).expect("create");
        write!(f, "a,b\n1,").expect("buffered");
        assert_eq!(std::fs::read_to_string(&p).expect("read"), "");
        writeln!(f, "2").expect("buffered");
        f.flush().expect("flush");
        assert_eq!(std::fs::read_to_string(&p).expect("read"), "a,b\n1,2\n");
        assert_eq!(f.committed(), 8);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_full_disk_is_reported_with_the_file_named() {
        let d = dir("full");
        let p = d.join("r.csv");
        std::os::unix::fs::symlink("/dev/full", &p).expect("symlink to /dev/full");
        let mut f = RowFile::create(&p).expect("create");
        writeln!(f, "1,2").expect("buffered");
        let e = f.flush().expect_err("/dev/full refuses writes");
        assert_eq!(e.kind(), io::ErrorKind::StorageFull, "{e}");
        let msg = e.to_string();
        assert!(msg.contains(&p.display().to_string()), "{msg}");
        writeln!(f, "3,4").expect("buffered");
        assert!(f.flush().is_err(), "later rows fail too");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn atomic_write_replaces_or_keeps() {
        let d = dir("atomic");
        let p = d.join("s.json");
        write_atomic(&p, b"{}\n").expect("write");
        write_atomic(&p, b"{\"a\": 1}\n").expect("replace");
        assert_eq!(std::fs::read_to_string(&p).expect("read"), "{\"a\": 1}\n");
        let missing = d.join("no-such-dir").join("s.json");
        let e = write_atomic(&missing, b"{}").expect_err("no folder");
        assert!(e.to_string().contains("no-such-dir"), "{e}");
        let left: Vec<_> = std::fs::read_dir(&d).expect("list").collect();
        assert_eq!(left.len(), 1, "no temporary file left: {left:?}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
