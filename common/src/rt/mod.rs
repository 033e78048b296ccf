//! Realtime settings of a process: CPU affinity, `SCHED_FIFO`, locked memory and a
//! PM QoS CPU-latency request; and the periodic timer of the realtime loops
//! ([`timer`]).
//!
//! Each setting is one call returning a [`RtError`] that says what was refused and
//! why; none panics. Most need privileges (`CAP_SYS_NICE`, `CAP_IPC_LOCK`, write
//! access to `/dev/cpu_dma_latency`), so a caller usually logs the error and
//! continues with the default.

pub mod timer;

pub use timer::TimerFd;

use std::fs::File;
use std::io::{self, Write};

/// The PM QoS device: while a process holds it open with a value written, the
/// kernel keeps the CPUs out of idle states whose exit latency exceeds that value.
pub const PM_QOS_DEVICE: &str = "/dev/cpu_dma_latency";

/// Why a realtime setting could not be applied.
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    /// The CPU index does not fit the kernel's affinity mask.
    #[error("CPU {cpu} is outside the affinity mask (CPUs 0..{limit})")]
    CpuOutOfRange {
        /// Requested CPU.
        cpu: usize,
        /// Number of CPUs the mask can name.
        limit: usize,
    },
    /// `sched_setaffinity` refused.
    #[error("pinning to CPU {cpu} (sched_setaffinity): {source}")]
    Affinity {
        /// Requested CPU.
        cpu: usize,
        /// The OS error.
        source: io::Error,
    },
    /// `sched_setscheduler(SCHED_FIFO)` refused (no `CAP_SYS_NICE`, or a priority outside 1–99).
    #[error("SCHED_FIFO at priority {prio} (sched_setscheduler): {source}")]
    Fifo {
        /// Requested priority.
        prio: i32,
        /// The OS error.
        source: io::Error,
    },
    /// `mlockall` refused (no `CAP_IPC_LOCK`, or `RLIMIT_MEMLOCK` too low).
    #[error("locking memory (mlockall): {source}")]
    LockMemory {
        /// The OS error.
        source: io::Error,
    },
    /// The PM QoS device could not be opened or written.
    #[error("PM QoS request ({PM_QOS_DEVICE}): {source}")]
    PmQos {
        /// The OS error.
        source: io::Error,
    },
    /// A timer period or first expiry of 0 (which would disarm the timer).
    #[error("timer period and first expiry must be > 0 ns")]
    TimerPeriod,
    /// Creating or arming the timerfd failed.
    #[error("{call} failed: {source}")]
    Timer {
        /// The refused call (`timerfd_create`, `timerfd_settime`).
        call: &'static str,
        /// The OS error.
        source: io::Error,
    },
}

/// Pins the calling process (its current thread and the threads it creates later) to `cpu`.
pub fn pin_to_cpu(cpu: usize) -> Result<(), RtError> {
    let limit = libc::CPU_SETSIZE as usize;
    if cpu >= limit {
        return Err(RtError::CpuOutOfRange { cpu, limit });
    }
    // SAFETY: a zero-initialised cpu_set_t owned by this frame; `cpu` is in range, and
    // sched_setaffinity reads exactly `size_of::<cpu_set_t>()` bytes from it.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(RtError::Affinity {
            cpu,
            source: io::Error::last_os_error(),
        })
    }
}

/// Switches the calling process to `SCHED_FIFO` at priority `prio` (1–99).
pub fn set_fifo(prio: i32) -> Result<(), RtError> {
    let p = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: a valid sched_param for the calling process; the kernel validates `prio`.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } == 0 {
        Ok(())
    } else {
        Err(RtError::Fifo {
            prio,
            source: io::Error::last_os_error(),
        })
    }
}

/// Locks all current and future pages of the process in memory (no page faults on the hot path).
pub fn lock_memory() -> Result<(), RtError> {
    // SAFETY: mlockall has no memory-safety preconditions.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        Ok(())
    } else {
        Err(RtError::LockMemory {
            source: io::Error::last_os_error(),
        })
    }
}

/// A held PM QoS CPU-latency request; the kernel drops it when this is dropped (the file closed).
#[derive(Debug)]
pub struct PmQosRequest {
    _file: File,
}

/// Requests a CPU wake-up latency of 0 µs for as long as the returned guard lives.
pub fn request_zero_cpu_latency() -> Result<PmQosRequest, RtError> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open(PM_QOS_DEVICE)
        .map_err(|source| RtError::PmQos { source })?;
    f.write_all(&0i32.to_ne_bytes())
        .map_err(|source| RtError::PmQos { source })?;
    Ok(PmQosRequest { _file: f })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_cpu_is_an_error_not_a_panic() {
        let e = pin_to_cpu(usize::MAX).unwrap_err();
        assert!(matches!(e, RtError::CpuOutOfRange { .. }), "{e}");
        assert!(e.to_string().contains("outside the affinity mask"), "{e}");
    }

    #[test]
    fn invalid_fifo_priority_is_reported() {
        // Priority 0 is never valid for SCHED_FIFO, privileged or not.
        let e = set_fifo(0).unwrap_err();
        assert!(e.to_string().starts_with("SCHED_FIFO at priority 0"), "{e}");
    }
}
