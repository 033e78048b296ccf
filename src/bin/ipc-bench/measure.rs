//! One case's measurement: the pacing grid and the timed round trips.

use std::time::{Duration, Instant};

use anyhow::Result;
use common::msg::monotonic_ns;

use crate::REPLY_TIMEOUT;
use crate::ping::PingLink;

/// Sleeps until `t_ns` on `CLOCK_MONOTONIC` (absolute; restarts after EINTR).
fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// How the round trips of a case are spaced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pacing {
    /// The next ping leaves as soon as the echo is in.
    BackToBack,
    /// On an absolute grid at this rate.
    Hz(u32),
}

impl Pacing {
    /// The pacing's label in the report (`b2b`, `1kHz`, `100Hz`).
    pub fn label(self) -> String {
        match self {
            Pacing::BackToBack => "b2b".to_string(),
            Pacing::Hz(r) if r % 1000 == 0 => format!("{}kHz", r / 1000),
            Pacing::Hz(r) => format!("{r}Hz"),
        }
    }
}

/// Round-trip samples of one case.
#[derive(Default)]
pub struct Samples {
    /// Round trips requested.
    pub requested: usize,
    /// The round-trip times of the replies that arrived, ns.
    pub rtt_ns: Vec<u64>,
    /// Replies that did not arrive within the reply timeout.
    pub lost: usize,
    /// The case hit its wall-clock cap before `requested` round trips.
    pub truncated: bool,
}

impl Samples {
    /// Appends another round of the same case.
    pub fn merge(&mut self, o: Samples) {
        self.requested += o.requested;
        self.rtt_ns.extend(o.rtt_ns);
        self.lost += o.lost;
        self.truncated |= o.truncated;
    }
}

/// Runs `warmup` unrecorded then `n` timed round trips of `pacing` on `link`,
/// within the wall-clock `cap`; `seq` numbers the requests across the link's cases.
pub fn measure(
    link: &mut dyn PingLink,
    pacing: Pacing,
    n: usize,
    warmup: usize,
    cap: Duration,
    seq: &mut u64,
) -> Result<Samples> {
    // Warm-up gets at most a quarter of the cap, so a stalling transport still measures.
    let warm_until = Instant::now() + cap / 4;
    for _ in 0..warmup {
        if Instant::now() >= warm_until {
            break;
        }
        *seq += 1;
        link.send(*seq)?;
        link.wait_reply(*seq, REPLY_TIMEOUT)?;
    }
    let until = Instant::now() + cap;
    let mut rtt_ns = Vec::with_capacity(n);
    let mut lost = 0;
    let period = match pacing {
        Pacing::BackToBack => 0,
        Pacing::Hz(r) => 1_000_000_000 / u64::from(r.max(1)),
    };
    let mut next = monotonic_ns() + period;
    let mut truncated = false;
    for i in 0..n {
        if i > 0 && Instant::now() >= until {
            truncated = true;
            break;
        }
        if period > 0 {
            sleep_until_ns(next);
            next += period;
            let now = monotonic_ns();
            if next <= now {
                next = now + period;
            }
        }
        *seq += 1;
        let t0 = monotonic_ns();
        link.send(*seq)?;
        let ok = link.wait_reply(*seq, REPLY_TIMEOUT)?;
        let t1 = monotonic_ns();
        if ok {
            rtt_ns.push(t1 - t0);
        } else {
            lost += 1;
        }
    }
    Ok(Samples {
        requested: n,
        rtt_ns,
        lost,
        truncated,
    })
}
