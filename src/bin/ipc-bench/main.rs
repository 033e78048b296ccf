//! # ipc-bench — two-process round-trip latency of our IPC path against baselines
//!
//! The tool runs as the *ping* process and spawns itself (`--role pong`) as the echo
//! peer. For every case it measures the round-trip time (RTT) of one message:
//! `t0 = CLOCK_MONOTONIC` just before the ping sends, `t1` just after the ping holds
//! the echo with the same sequence number; RTT = `t1 − t0`. One-way latency is ≈ RTT/2.
//!
//! ## Transports
//! * `iox-event` — **ours** (the production path): iceoryx2 publish–subscribe plus the
//!   paired event service, through `common::topics::{Sender, Receiver}` (same QoS as the
//!   plant/controller topics: history 1, buffer 1, safe overflow), each side sleeping in a
//!   `WaitSet` on the listener, draining events and taking the latest sample.
//! * `iox-busy` — iceoryx2 publish–subscribe with the same QoS, no event: both sides spin
//!   on `Subscriber::receive`.
//! * `uds` — Unix domain stream socket, fixed-size frames (one `write`, one `read_exact`).
//! * `udp` — UDP datagrams on 127.0.0.1.
//!
//! ## Payloads
//! `state` = `size_of::<common::msg::State>()` (160 B) and `obstacles` =
//! `size_of::<common::msg::ObstacleSet>()` (4376 B). iceoryx2 carries the real types; the
//! sockets carry byte buffers of the same size.
//!
//! ## Pacing
//! `b2b` (back-to-back: the next ping leaves as soon as the echo is in) and paced at a
//! rate (default 1000 Hz and 100 Hz) on an absolute `CLOCK_MONOTONIC` grid with
//! `clock_nanosleep(TIMER_ABSTIME)`; if a round trip overruns its slot the grid restarts
//! from now, so no ping is ever sent back-to-back in a paced case.
//!
//! ## Rounds
//! Each case is split into `--rounds` (default 3) rounds; every round spawns a fresh pong
//! per transport and the transport order rotates between rounds, so a slow drift of
//! background load is spread over all transports instead of biasing one. The samples of
//! all rounds are pooled before the percentiles are taken.
//!
//! ## Output
//! One table (p50, p90, p99, p99.9, max in µs, and each baseline's p50/p99 divided by
//! ours at the same payload and pacing; > 1 means ours is faster), and with `--json FILE`
//! the same as JSON, with the machine (CPU, cores, kernel, load average) and settings.
//! A reply that does not arrive within 1 s counts as *lost* and is not in the
//! percentiles.
//!
//! ## Command line
//! Every setting is a flag (`ipc-bench --help`); none is read from the environment
//! (iceoryx2's own log level, `IOX2_LOG_LEVEL`, aside).
//! A bad value is an error that names the flag and the value.
//! `ipc-bench` (full sweep), `ipc-bench --quick` (smoke run),
//! `ipc-bench --ping-cpu 0 --pong-cpu 0 --fifo 20` (placement and priority).
//!
//! ## Modules
//! [`cli`] the flags; [`sweep`] the ping's sweep over the cases; [`ping`] its
//! links and the spawned peer; [`measure`] one case's timed round trips; [`pong`]
//! the echo peer; [`iox`] the iceoryx2 payloads and ports; [`sched`] placement
//! and priority; [`report`] the statistics and the table.

use std::time::Duration;

use clap::Parser;
use iceoryx2::prelude::{LogLevel, set_log_level_from_env_or};

mod cli;
mod iox;
mod measure;
mod ping;
mod pong;
mod report;
mod sched;
mod sweep;

use cli::{Args, Role};

/// Sequence number that tells the pong to exit.
const STOP: u64 = u64::MAX;
/// A reply later than this is counted as lost.
const REPLY_TIMEOUT: Duration = Duration::from_secs(1);
/// The pong exits after this long without a request (guards against orphans).
const PONG_IDLE_EXIT: Duration = Duration::from_secs(15);

/// The sequence number at the head of a socket frame (little-endian u64).
fn frame_seq(buf: &[u8]) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&buf[..8]);
    u64::from_le_bytes(b)
}

fn main() {
    set_log_level_from_env_or(LogLevel::Error);
    let args = Args::parse();
    let r = match args.role {
        Role::Ping => sweep::ping(args),
        Role::Pong => {
            sched::apply_sched(args.pong_cpu, args.fifo, "pong");
            pong::pong(&args)
        }
    };
    if let Err(e) = r {
        eprintln!("ipc-bench: {e:#}");
        std::process::exit(1);
    }
}
