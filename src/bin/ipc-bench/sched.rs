//! Placement and priority of the ping and pong processes.

use common::rt;
use serde_json::{Value, json};

/// The placement and priority this process actually runs with, for the report.
pub fn apply_sched(cpu: Option<usize>, prio: Option<i32>, who: &str) -> Value {
    let mut v = json!({});
    if let Some(c) = cpu {
        v["cpu"] = match rt::pin_to_cpu(c) {
            Ok(()) => json!(c),
            Err(e) => {
                eprintln!("ipc-bench ({who}): {e}; not pinned");
                json!(format!("refused: {e}"))
            }
        };
    }
    if let Some(p) = prio {
        v["fifo"] = match rt::set_fifo(p) {
            Ok(()) => json!(p),
            Err(e) => {
                eprintln!("ipc-bench ({who}): {e}; running SCHED_OTHER");
                json!(format!("refused: {e}"))
            }
        };
    }
    v
}
