//! The command line: every setting is a flag (no environment variable is read
//! for them), and a bad value is rejected by the parser with an error naming the
//! flag and the value.

use std::path::PathBuf;

use clap::builder::RangedU64ValueParser;
use clap::{Parser, ValueEnum};
use common::msg::{ObstacleSet, State};

/// Which side of the round trip this process is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Role {
    /// The measuring side (the default).
    Ping,
    /// The echo peer the ping spawns.
    Pong,
}

/// A transport under test.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Transport {
    /// iceoryx2 pub/sub + event, WaitSet wake-up (ours).
    IoxEvent,
    /// iceoryx2 pub/sub, both sides busy-polling.
    IoxBusy,
    /// Unix domain stream socket.
    Uds,
    /// UDP on loopback.
    Udp,
}

impl Transport {
    /// The transport's name in the flags and the report.
    pub fn name(self) -> &'static str {
        match self {
            Transport::IoxEvent => "iox-event",
            Transport::IoxBusy => "iox-busy",
            Transport::Uds => "uds",
            Transport::Udp => "udp",
        }
    }
}

/// A payload under test.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PayloadKind {
    /// `common::msg::State`.
    State,
    /// `common::msg::ObstacleSet`.
    Obstacles,
}

impl PayloadKind {
    /// The payload's name in the flags and the report.
    pub fn name(self) -> &'static str {
        match self {
            PayloadKind::State => "state",
            PayloadKind::Obstacles => "obstacles",
        }
    }
    /// Its size on the wire, bytes.
    pub fn bytes(self) -> usize {
        match self {
            PayloadKind::State => size_of::<State>(),
            PayloadKind::Obstacles => size_of::<ObstacleSet>(),
        }
    }
}

/// A count of at least 1.
fn count() -> RangedU64ValueParser<usize> {
    RangedU64ValueParser::<usize>::new().range(1..)
}

/// A finite duration in seconds, > 0.
fn seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|e| format!("not a number of seconds ({e})"))?;
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err("must be a finite number of seconds > 0".into())
    }
}

/// The flags.
#[derive(Parser, Debug)]
#[command(
    name = "ipc-bench",
    about = "Two-process IPC round-trip latency: iceoryx2 event wake-up against UDS, UDP and iceoryx2 busy-polling",
    after_help = "Every setting is a flag; no environment variable is read for them \
                  (iceoryx2's own log level, IOX2_LOG_LEVEL, defaults to Error). \
                  A bad value is an error naming the flag and the value."
)]
pub struct Args {
    /// Internal: `pong` is the echo peer the tool spawns.
    #[arg(long, value_enum, default_value = "ping", hide = true)]
    pub role: Role,
    /// Transports to measure (comma-separated).
    #[arg(long, value_enum, value_delimiter = ',',
          default_values_t = [Transport::IoxEvent, Transport::IoxBusy, Transport::Uds, Transport::Udp])]
    pub transports: Vec<Transport>,
    /// Payloads to measure (comma-separated).
    #[arg(long, value_enum, value_delimiter = ',',
          default_values_t = [PayloadKind::State, PayloadKind::Obstacles])]
    pub payloads: Vec<PayloadKind>,
    /// Paced rates in Hz, each ≥ 1 (comma-separated); back-to-back is always measured unless --no-b2b.
    #[arg(long, value_delimiter = ',', default_values_t = [1000u32, 100],
          value_parser = clap::value_parser!(u32).range(1..))]
    pub rates: Vec<u32>,
    /// Skip the back-to-back cases.
    #[arg(long)]
    pub no_b2b: bool,
    /// Round trips per back-to-back case (≥ 1).
    #[arg(long, default_value_t = 20_000, value_parser = count())]
    pub n_b2b: usize,
    /// Duration of each paced case in seconds (n = rate × seconds, at least 50).
    #[arg(long, default_value_t = 6.0, value_parser = seconds, allow_negative_numbers = true)]
    pub paced_secs: f64,
    /// Cap on round trips per paced case (≥ 1; keeps 1 kHz cases short).
    #[arg(long, default_value_t = 5_000, value_parser = count())]
    pub n_paced_max: usize,
    /// Wall-clock cap per case in seconds (over all rounds); a case that hits it reports the samples it has.
    #[arg(long, default_value_t = 10.0, value_parser = seconds, allow_negative_numbers = true)]
    pub case_secs: f64,
    /// Split every case into this many rounds (≥ 1), rotating the transport order per round.
    #[arg(long, default_value_t = 3, value_parser = count())]
    pub rounds: usize,
    /// Unrecorded back-to-back round trips before each case.
    #[arg(long, default_value_t = 500)]
    pub warmup: usize,
    /// Smoke run: 2000 back-to-back, 0.4 s per paced case, ≤ 0.8 s per case.
    #[arg(long)]
    pub quick: bool,
    /// Pin the ping process to this CPU.
    #[arg(long)]
    pub ping_cpu: Option<usize>,
    /// Pin the pong process to this CPU.
    #[arg(long)]
    pub pong_cpu: Option<usize>,
    /// Run both processes SCHED_FIFO at this priority, 1 to 99 (needs CAP_SYS_NICE; a refusal is reported).
    #[arg(long, value_parser = clap::value_parser!(i32).range(1..=99))]
    pub fifo: Option<i32>,
    /// Also write the results as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Internal (pong): transport.
    #[arg(long, value_enum, hide = true)]
    pub transport: Option<Transport>,
    /// Internal (pong): payload.
    #[arg(long, value_enum, hide = true)]
    pub payload: Option<PayloadKind>,
    /// Internal (pong): service prefix, socket path or UDP address of the ping.
    #[arg(long, hide = true)]
    pub peer: Option<String>,
}

impl Args {
    /// Applies `--quick`: short cases, one round.
    pub fn apply_quick(&mut self) {
        if self.quick {
            self.n_b2b = 2_000;
            self.paced_secs = 0.4;
            self.n_paced_max = 500;
            self.warmup = 200;
            self.case_secs = self.case_secs.min(0.8);
            self.rounds = 1;
        }
    }
}
