//! A periodic `CLOCK_MONOTONIC` timerfd that an iceoryx2 `WaitSet` can wait on.
//!
//! The descriptor is non-blocking: [`TimerFd::read`] returns the expirations since
//! the last read, 0 when there were none, and never blocks the loop that polls it.

use std::io;

use iceoryx2::prelude::{FileDescriptor, FileDescriptorBased, SynchronousMultiplexing};

use super::RtError;

/// A periodic `CLOCK_MONOTONIC` timerfd, attachable to a `WaitSet`.
#[derive(Debug)]
pub struct TimerFd(FileDescriptor);

fn timespec_ns(ns: u64) -> libc::timespec {
    libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    }
}

impl TimerFd {
    /// A timer on an absolute grid: first expiring at `first_ns` (CLOCK_MONOTONIC),
    /// then every `period_ns`.
    pub fn absolute(first_ns: u64, period_ns: u64) -> Result<Self, RtError> {
        Self::create(first_ns, period_ns, libc::TFD_TIMER_ABSTIME)
    }

    /// A timer expiring every `period_ns`, the first time `period_ns` from now.
    pub fn periodic(period_ns: u64) -> Result<Self, RtError> {
        Self::create(period_ns, period_ns, 0)
    }

    fn create(first_ns: u64, period_ns: u64, flags: libc::c_int) -> Result<Self, RtError> {
        // A zero interval or first expiry would disarm the timer instead of arming it.
        if period_ns == 0 || first_ns == 0 {
            return Err(RtError::TimerPeriod);
        }
        // SAFETY: plain syscall with constant flags; the result is checked.
        let fd = unsafe {
            libc::timerfd_create(
                libc::CLOCK_MONOTONIC,
                libc::TFD_NONBLOCK | libc::TFD_CLOEXEC,
            )
        };
        let fd = FileDescriptor::new(fd).ok_or_else(|| RtError::Timer {
            call: "timerfd_create",
            source: io::Error::last_os_error(),
        })?;
        let spec = libc::itimerspec {
            it_interval: timespec_ns(period_ns),
            it_value: timespec_ns(first_ns),
        };
        // SAFETY: `fd` is a valid timerfd we own; `spec` is a valid itimerspec; the
        // old value is not requested.
        let rc = unsafe {
            libc::timerfd_settime(fd.native_handle(), flags, &spec, core::ptr::null_mut())
        };
        if rc != 0 {
            return Err(RtError::Timer {
                call: "timerfd_settime",
                source: io::Error::last_os_error(),
            });
        }
        Ok(TimerFd(fd))
    }

    /// Number of expirations since the last read (0 if none); consumes the readiness.
    pub fn read(&self) -> u64 {
        let mut n = 0u64;
        // SAFETY: reading 8 bytes into a u64 from a non-blocking timerfd we own.
        let r = unsafe {
            libc::read(
                self.0.native_handle(),
                (&mut n as *mut u64).cast::<libc::c_void>(),
                8,
            )
        };
        if r == 8 { n } else { 0 }
    }
}

impl FileDescriptorBased for TimerFd {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.0
    }
}

impl SynchronousMultiplexing for TimerFd {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_period_is_an_error() {
        let e = TimerFd::periodic(0).unwrap_err();
        assert!(matches!(e, RtError::TimerPeriod), "{e}");
    }

    #[test]
    fn a_short_timer_expires_and_a_future_one_does_not() {
        let far = crate::msg::monotonic_ns() + 3_600_000_000_000;
        let idle = TimerFd::absolute(far, 1_000_000).expect("timerfd");
        let t = TimerFd::periodic(1_000_000).expect("timerfd");
        std::thread::sleep(std::time::Duration::from_millis(5));
        assert!(t.read() >= 1);
        assert_eq!(idle.read(), 0, "first expiry is an hour away");
    }
}
