//! Standard output of the command-line tools, safe on a closed pipe.
//!
//! Rust ignores SIGPIPE, so writing to a pipe whose reader has gone (`tool | head -1`)
//! returns `BrokenPipe`, on which `println!` panics. [`print()`] treats it as the reader's
//! choice: the text is dropped and the tool goes on to exit with its usual status. Any
//! other write error is returned.

use std::io::{self, Write};

/// Writes `text` to stdout and flushes it; a closed pipe is not an error.
pub fn print(text: &str) -> io::Result<()> {
    let mut out = io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Ok(()),
        r => r,
    }
}

/// [`print()`] with a newline appended.
pub fn println(text: &str) -> io::Result<()> {
    print(&format!("{text}\n"))
}
