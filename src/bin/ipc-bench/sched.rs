//! Placement and priority of the ping and pong processes.

use anyhow::{Result, bail};
use serde_json::{Value, json};

/// Pins the calling process to `cpu`.
fn pin(cpu: usize) -> Result<()> {
    // SAFETY: cpu_set_t is plain data; CPU_ZERO/CPU_SET only write inside it, and
    // sched_setaffinity reads `size_of::<cpu_set_t>()` bytes from it.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        libc::CPU_ZERO(&mut set);
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set)
    };
    if rc != 0 {
        bail!(
            "sched_setaffinity(cpu {cpu}): {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

/// Switches the calling process to SCHED_FIFO at `prio`.
fn fifo(prio: i32) -> Result<()> {
    let p = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: `p` is a valid sched_param for the duration of the call.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) };
    if rc != 0 {
        bail!(
            "sched_setscheduler(SCHED_FIFO, {prio}): {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

/// The placement and priority this process actually runs with, for the report.
pub fn apply_sched(cpu: Option<usize>, prio: Option<i32>, who: &str) -> Value {
    let mut v = json!({});
    if let Some(c) = cpu {
        v["cpu"] = match pin(c) {
            Ok(()) => json!(c),
            Err(e) => {
                eprintln!("ipc-bench ({who}): {e:#}; not pinned");
                json!(format!("refused: {e}"))
            }
        };
    }
    if let Some(p) = prio {
        v["fifo"] = match fifo(p) {
            Ok(()) => json!(p),
            Err(e) => {
                eprintln!("ipc-bench ({who}): {e:#}; running SCHED_OTHER");
                json!(format!("refused: {e}"))
            }
        };
    }
    v
}
