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
//! `ipc-bench` (full sweep, ≈ 2 min), `ipc-bench --quick` (≈ 10 s smoke run),
//! `ipc-bench --ping-cpu 0 --pong-cpu 0 --fifo 20` (placement and priority).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::UdpSocket;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::{Parser, ValueEnum};
use common::msg::{ObstacleSet, State, monotonic_ns};
use common::topics::{MAX_PUBLISHERS, MAX_SUBSCRIBERS, Receiver, Sender, Topic, create_node};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use serde_json::{Value, json};

/// Sequence number that tells the pong to exit.
const STOP: u64 = u64::MAX;
/// A reply later than this is counted as lost.
const REPLY_TIMEOUT: Duration = Duration::from_secs(1);
/// The pong exits after this long without a request (guards against orphans).
const PONG_IDLE_EXIT: Duration = Duration::from_secs(15);

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Role {
    Ping,
    Pong,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Transport {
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
    fn name(self) -> &'static str {
        match self {
            Transport::IoxEvent => "iox-event",
            Transport::IoxBusy => "iox-busy",
            Transport::Uds => "uds",
            Transport::Udp => "udp",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum PayloadKind {
    /// `common::msg::State`.
    State,
    /// `common::msg::ObstacleSet`.
    Obstacles,
}

impl PayloadKind {
    fn name(self) -> &'static str {
        match self {
            PayloadKind::State => "state",
            PayloadKind::Obstacles => "obstacles",
        }
    }
    fn bytes(self) -> usize {
        match self {
            PayloadKind::State => size_of::<State>(),
            PayloadKind::Obstacles => size_of::<ObstacleSet>(),
        }
    }
}

#[derive(Parser, Debug)]
#[command(
    name = "ipc-bench",
    about = "Two-process IPC round-trip latency: iceoryx2 event wake-up against UDS, UDP and iceoryx2 busy-polling"
)]
struct Args {
    /// Internal: `pong` is the echo peer the tool spawns.
    #[arg(long, value_enum, default_value = "ping", hide = true)]
    role: Role,
    /// Transports to measure (comma-separated).
    #[arg(long, value_enum, value_delimiter = ',',
          default_values_t = [Transport::IoxEvent, Transport::IoxBusy, Transport::Uds, Transport::Udp])]
    transports: Vec<Transport>,
    /// Payloads to measure (comma-separated).
    #[arg(long, value_enum, value_delimiter = ',',
          default_values_t = [PayloadKind::State, PayloadKind::Obstacles])]
    payloads: Vec<PayloadKind>,
    /// Paced rates in Hz (comma-separated); back-to-back is always measured unless --no-b2b.
    #[arg(long, value_delimiter = ',', default_values_t = [1000u32, 100])]
    rates: Vec<u32>,
    /// Skip the back-to-back cases.
    #[arg(long)]
    no_b2b: bool,
    /// Round trips per back-to-back case.
    #[arg(long, default_value_t = 20_000)]
    n_b2b: usize,
    /// Duration of each paced case in seconds (n = rate × seconds, at least 50).
    #[arg(long, default_value_t = 6.0)]
    paced_secs: f64,
    /// Cap on round trips per paced case (keeps 1 kHz cases short).
    #[arg(long, default_value_t = 5_000)]
    n_paced_max: usize,
    /// Wall-clock cap per case in seconds (over all rounds); a case that hits it reports the samples it has.
    #[arg(long, default_value_t = 10.0)]
    case_secs: f64,
    /// Split every case into this many rounds, rotating the transport order per round.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Unrecorded back-to-back round trips before each case.
    #[arg(long, default_value_t = 500)]
    warmup: usize,
    /// Smoke run: 2000 back-to-back, 0.4 s per paced case, ≤ 0.8 s per case (≈ 10 s in total).
    #[arg(long)]
    quick: bool,
    /// Pin the ping process to this CPU.
    #[arg(long)]
    ping_cpu: Option<usize>,
    /// Pin the pong process to this CPU.
    #[arg(long)]
    pong_cpu: Option<usize>,
    /// Run both processes SCHED_FIFO at this priority (needs CAP_SYS_NICE; a refusal is reported).
    #[arg(long)]
    fifo: Option<i32>,
    /// Also write the results as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Internal (pong): transport.
    #[arg(long, value_enum, hide = true)]
    transport: Option<Transport>,
    /// Internal (pong): payload.
    #[arg(long, value_enum, hide = true)]
    payload: Option<PayloadKind>,
    /// Internal (pong): service prefix, socket path or UDP address of the ping.
    #[arg(long, hide = true)]
    peer: Option<String>,
}

// ---------------------------------------------------------------------------------------
// Payloads on iceoryx2

/// A wire type whose sequence number the benchmark can set and read.
trait Payload: core::fmt::Debug + Copy + ZeroCopySend + 'static {
    fn zero() -> Self;
    fn seq(&self) -> u64;
    fn set_seq(&mut self, seq: u64);
}

impl Payload for State {
    fn zero() -> Self {
        State::new(0, 0, &[])
    }
    fn seq(&self) -> u64 {
        self.seq
    }
    fn set_seq(&mut self, seq: u64) {
        self.seq = seq;
    }
}

impl Payload for ObstacleSet {
    fn zero() -> Self {
        ObstacleSet::default()
    }
    fn seq(&self) -> u64 {
        self.seq
    }
    fn set_seq(&mut self, seq: u64) {
        self.seq = seq;
    }
}

/// Ping → pong topic carrying `P`, with the production QoS of `common::topics`.
struct PingTopic<P>(core::marker::PhantomData<P>);
impl<P: Payload> Topic for PingTopic<P> {
    type Payload = P;
    const SUFFIX: &'static str = "ping";
}

/// Pong → ping topic carrying `P`.
struct PongTopic<P>(core::marker::PhantomData<P>);
impl<P: Payload> Topic for PongTopic<P> {
    type Payload = P;
    const SUFFIX: &'static str = "pong";
}

fn ioxe(op: &str, e: impl core::fmt::Debug) -> anyhow::Error {
    anyhow!("{op}: {e:?}")
}

/// Raw publisher + subscriber with the QoS of `common::topics`, no event service.
struct BusyPorts<P: Payload> {
    publisher: Publisher<ipc::Service, P, ()>,
    subscriber: Subscriber<ipc::Service, P, ()>,
}

fn busy_ports<P: Payload>(
    node: &Node<ipc::Service>,
    prefix: &str,
    send: &str,
    recv: &str,
) -> Result<BusyPorts<P>> {
    let open = |suffix: &str| {
        let name = format!("{prefix}/{suffix}");
        let sname: ServiceName = name
            .as_str()
            .try_into()
            .map_err(|e| ioxe("service name", e))?;
        node.service_builder(&sname)
            .publish_subscribe::<P>()
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .open_or_create()
            .map_err(|e| ioxe("open pub/sub service", e))
    };
    let publisher = open(send)?
        .publisher_builder()
        .create()
        .map_err(|e| ioxe("create publisher", e))?;
    let subscriber = open(recv)?
        .subscriber_builder()
        .create()
        .map_err(|e| ioxe("create subscriber", e))?;
    Ok(BusyPorts {
        publisher,
        subscriber,
    })
}

impl<P: Payload> BusyPorts<P> {
    fn send(&self, msg: &P) -> Result<()> {
        let s = self.publisher.loan_uninit().map_err(|e| ioxe("loan", e))?;
        s.write_payload(*msg).send().map_err(|e| ioxe("send", e))?;
        Ok(())
    }
    fn try_recv(&self) -> Result<Option<P>> {
        Ok(self
            .subscriber
            .receive()
            .map_err(|e| ioxe("receive", e))?
            .map(|s| *s.payload()))
    }
}

// ---------------------------------------------------------------------------------------
// Ping side

/// The ping side of one transport.
trait PingLink {
    /// Sends request `seq`.
    fn send(&mut self, seq: u64) -> Result<()>;
    /// Waits until the echo of `seq` is in; `Ok(false)` after `timeout`.
    fn wait_reply(&mut self, seq: u64, timeout: Duration) -> Result<bool>;
}

/// Ours: the ports and WaitSet live on the caller's stack (the WaitSet guard borrows them),
/// so the listener stays attached for the whole case and nothing is set up per round trip.
struct IoxEventPing<'a, P: Payload> {
    tx: &'a Sender<PingTopic<P>>,
    rx: &'a Receiver<PongTopic<P>>,
    ws: &'a WaitSet<ipc::Service>,
    msg: P,
}

impl<P: Payload> PingLink for IoxEventPing<'_, P> {
    fn send(&mut self, seq: u64) -> Result<()> {
        self.msg.set_seq(seq);
        Ok(self.tx.send(&self.msg)?)
    }
    fn wait_reply(&mut self, seq: u64, timeout: Duration) -> Result<bool> {
        // The production pattern: sleep in the WaitSet, drain the listener, take the latest.
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let r = self
                .ws
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, left)
                .map_err(|e| ioxe("waitset", e))?;
            if matches!(r, WaitSetRunResult::TerminationRequest) {
                bail!("termination requested");
            }
            self.rx.drain_events();
            if let Some(m) = self.rx.latest()?
                && m.seq() == seq
            {
                return Ok(true);
            }
            if Instant::now() >= deadline {
                return Ok(false);
            }
        }
    }
}

/// Runs one transport × payload pair of `iox-event`.
fn iox_event_pair<P: Payload>(
    args: &Args,
    payload: PayloadKind,
    prefix: &str,
    pacings: &[(Pacing, usize)],
) -> Result<Vec<(Pacing, Samples)>> {
    let node = create_node("ipcbench-ping")?;
    let tx = Sender::<PingTopic<P>>::open(&node, prefix)?;
    let rx = Receiver::<PongTopic<P>>::open(&node, prefix)?;
    let ws = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| ioxe("create waitset", e))?;
    let _guard = ws
        .attach_notification(rx.listener())
        .map_err(|e| ioxe("attach listener", e))?;
    let mut peer = Peer::spawn(args, Transport::IoxEvent, payload, prefix)?;
    peer.ready()?;
    let mut link = IoxEventPing {
        tx: &tx,
        rx: &rx,
        ws: &ws,
        msg: P::zero(),
    };
    session(args, &mut link, peer, Transport::IoxEvent, payload, pacings)
}

struct IoxBusyPing<P: Payload> {
    _node: Node<ipc::Service>,
    ports: BusyPorts<P>,
    msg: P,
}

impl<P: Payload> PingLink for IoxBusyPing<P> {
    fn send(&mut self, seq: u64) -> Result<()> {
        self.msg.set_seq(seq);
        self.ports.send(&self.msg)
    }
    fn wait_reply(&mut self, seq: u64, timeout: Duration) -> Result<bool> {
        let deadline = Instant::now() + timeout;
        let mut spins = 0u32;
        loop {
            if let Some(m) = self.ports.try_recv()?
                && m.seq() == seq
            {
                return Ok(true);
            }
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(1024) && Instant::now() >= deadline {
                return Ok(false);
            }
            std::hint::spin_loop();
        }
    }
}

struct UdsPing {
    stream: UnixStream,
    buf: Vec<u8>,
}

impl PingLink for UdsPing {
    fn send(&mut self, seq: u64) -> Result<()> {
        self.buf[..8].copy_from_slice(&seq.to_le_bytes());
        self.stream.write_all(&self.buf).context("uds write")
    }
    fn wait_reply(&mut self, seq: u64, timeout: Duration) -> Result<bool> {
        self.stream.set_read_timeout(Some(timeout))?;
        // A stream cannot resynchronise after a partial frame, so a timeout is fatal here.
        self.stream
            .read_exact(&mut self.buf)
            .context("uds read (timeout or peer gone)")?;
        Ok(frame_seq(&self.buf) == seq)
    }
}

struct UdpPing {
    sock: UdpSocket,
    buf: Vec<u8>,
    rbuf: Vec<u8>,
}

impl PingLink for UdpPing {
    fn send(&mut self, seq: u64) -> Result<()> {
        self.buf[..8].copy_from_slice(&seq.to_le_bytes());
        self.sock.send(&self.buf).context("udp send")?;
        Ok(())
    }
    fn wait_reply(&mut self, seq: u64, timeout: Duration) -> Result<bool> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            self.sock.set_read_timeout(Some(left))?;
            match self.sock.recv(&mut self.rbuf) {
                Ok(n) if n >= 8 && frame_seq(&self.rbuf) == seq => return Ok(true),
                Ok(_) => continue, // a stale echo
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(false);
                }
                Err(e) => return Err(e).context("udp recv"),
            }
        }
    }
}

fn frame_seq(buf: &[u8]) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&buf[..8]);
    u64::from_le_bytes(b)
}

/// The spawned pong; killed and reaped on drop if it has not exited by itself.
struct Peer {
    child: Child,
    stdout: BufReader<std::process::ChildStdout>,
}

impl Peer {
    fn spawn(args: &Args, transport: Transport, payload: PayloadKind, peer: &str) -> Result<Self> {
        let exe = std::env::current_exe().context("current_exe")?;
        // The shared target dir may have been relinked under us (the path then reads
        // "… (deleted)"); /proc/self/exe still names the very binary that is running.
        let exe = if exe.is_file() {
            exe
        } else {
            PathBuf::from("/proc/self/exe")
        };
        let mut cmd = Command::new(exe);
        cmd.args(["--role", "pong", "--transport"])
            .arg(transport.name())
            .arg("--payload")
            .arg(payload.name())
            .arg("--peer")
            .arg(peer)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        if let Some(c) = args.pong_cpu {
            cmd.arg("--pong-cpu").arg(c.to_string());
        }
        if let Some(p) = args.fifo {
            cmd.arg("--fifo").arg(p.to_string());
        }
        let mut child = cmd.spawn().context("spawn pong")?;
        let stdout = BufReader::new(child.stdout.take().context("pong stdout")?);
        Ok(Peer { child, stdout })
    }

    /// Blocks until the pong has printed its `ready` line; returns the rest of that line.
    fn ready(&mut self) -> Result<String> {
        let mut line = String::new();
        let n = self.stdout.read_line(&mut line).context("read pong")?;
        if n == 0 {
            let st = self.child.wait()?;
            bail!("pong exited before it was ready ({st})");
        }
        let rest = line
            .trim()
            .strip_prefix("ready")
            .ok_or_else(|| anyhow!("unexpected pong line {line:?}"))?;
        Ok(rest.trim().to_string())
    }

    /// Waits up to 2 s for a clean exit, then kills.
    fn finish(mut self) {
        let until = Instant::now() + Duration::from_secs(2);
        while Instant::now() < until {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Removes a socket file when dropped, on the error paths too.
struct Unlink(PathBuf);

impl Drop for Unlink {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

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

#[derive(Clone, Copy, Debug, PartialEq)]
enum Pacing {
    BackToBack,
    Hz(u32),
}

impl Pacing {
    fn label(self) -> String {
        match self {
            Pacing::BackToBack => "b2b".to_string(),
            Pacing::Hz(r) if r % 1000 == 0 => format!("{}kHz", r / 1000),
            Pacing::Hz(r) => format!("{r}Hz"),
        }
    }
}

/// Round-trip samples of one case.
#[derive(Default)]
struct Samples {
    /// Round trips requested.
    requested: usize,
    rtt_ns: Vec<u64>,
    lost: usize,
    /// The case hit its wall-clock cap before `requested` round trips.
    truncated: bool,
}

impl Samples {
    /// Appends another round of the same case.
    fn merge(&mut self, o: Samples) {
        self.requested += o.requested;
        self.rtt_ns.extend(o.rtt_ns);
        self.lost += o.lost;
        self.truncated |= o.truncated;
    }
}

fn measure(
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

/// Sets up one transport × payload pair, spawns the pong and runs all pacings on it.
fn run_pair(
    args: &Args,
    transport: Transport,
    payload: PayloadKind,
    pacings: &[(Pacing, usize)],
) -> Result<Vec<(Pacing, Samples)>> {
    let pid = std::process::id();
    let tag = format!("{}_{}", transport.name(), payload.name());
    let prefix = format!("ipcbench_{pid}/{tag}");
    let bytes = payload.bytes();
    let mut peer;
    let mut link: Box<dyn PingLink> = match transport {
        Transport::IoxEvent => {
            return match payload {
                PayloadKind::State => iox_event_pair::<State>(args, payload, &prefix, pacings),
                PayloadKind::Obstacles => {
                    iox_event_pair::<ObstacleSet>(args, payload, &prefix, pacings)
                }
            };
        }
        Transport::IoxBusy => {
            let node = create_node("ipcbench-ping")?;
            let l: Box<dyn PingLink> = match payload {
                PayloadKind::State => Box::new(IoxBusyPing::<State> {
                    ports: busy_ports(&node, &prefix, "ping", "pong")?,
                    _node: node,
                    msg: State::zero(),
                }),
                PayloadKind::Obstacles => Box::new(IoxBusyPing::<ObstacleSet> {
                    ports: busy_ports(&node, &prefix, "ping", "pong")?,
                    _node: node,
                    msg: ObstacleSet::zero(),
                }),
            };
            peer = Peer::spawn(args, transport, payload, &prefix)?;
            peer.ready()?;
            l
        }
        Transport::Uds => {
            let path = std::env::temp_dir().join(format!("ipcbench_{pid}_{tag}.sock"));
            let _ = std::fs::remove_file(&path);
            let listener =
                UnixListener::bind(&path).with_context(|| format!("bind {}", path.display()))?;
            let _unlink = Unlink(path.clone());
            peer = Peer::spawn(args, transport, payload, &path.to_string_lossy())?;
            peer.ready()?;
            let (stream, _) = listener.accept().context("uds accept")?;
            Box::new(UdsPing {
                stream,
                buf: vec![0u8; bytes],
            })
        }
        Transport::Udp => {
            let sock = UdpSocket::bind("127.0.0.1:0").context("udp bind")?;
            let me = sock.local_addr()?.to_string();
            peer = Peer::spawn(args, transport, payload, &me)?;
            let pong_addr = peer.ready()?;
            sock.connect(&pong_addr)
                .with_context(|| format!("udp connect {pong_addr}"))?;
            Box::new(UdpPing {
                sock,
                buf: vec![0u8; bytes],
                rbuf: vec![0u8; bytes + 64],
            })
        }
    };
    session(args, link.as_mut(), peer, transport, payload, pacings)
}

/// Runs every pacing over a connected link, then stops the pong.
fn session(
    args: &Args,
    link: &mut dyn PingLink,
    peer: Peer,
    transport: Transport,
    payload: PayloadKind,
    pacings: &[(Pacing, usize)],
) -> Result<Vec<(Pacing, Samples)>> {
    let mut seq = 0u64;
    let mut out = Vec::new();
    for &(pacing, n) in pacings {
        eprintln!(
            "ipc-bench: {:<9} {:<9} {:>5} × {n}",
            transport.name(),
            payload.name(),
            pacing.label()
        );
        let cap = Duration::from_secs_f64((args.case_secs / args.rounds.max(1) as f64).max(0.1));
        let s = measure(link, pacing, n, args.warmup, cap, &mut seq)?;
        out.push((pacing, s));
    }
    link.send(STOP)?;
    peer.finish();
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// Pong side

fn pong(args: &Args) -> Result<()> {
    let transport = args.transport.context("--transport")?;
    let payload = args.payload.context("--payload")?;
    let peer = args.peer.clone().context("--peer")?;
    match (transport, payload) {
        (Transport::IoxEvent, PayloadKind::State) => pong_iox_event::<State>(&peer),
        (Transport::IoxEvent, PayloadKind::Obstacles) => pong_iox_event::<ObstacleSet>(&peer),
        (Transport::IoxBusy, PayloadKind::State) => pong_iox_busy::<State>(&peer),
        (Transport::IoxBusy, PayloadKind::Obstacles) => pong_iox_busy::<ObstacleSet>(&peer),
        (Transport::Uds, p) => pong_uds(&peer, p.bytes()),
        (Transport::Udp, p) => pong_udp(&peer, p.bytes()),
    }
}

fn ready(extra: &str) -> Result<()> {
    let mut o = std::io::stdout().lock();
    writeln!(o, "ready {extra}")?;
    o.flush()?;
    Ok(())
}

fn pong_iox_event<P: Payload>(prefix: &str) -> Result<()> {
    let node = create_node("ipcbench-pong")?;
    let rx = Receiver::<PingTopic<P>>::open(&node, prefix)?;
    let tx = Sender::<PongTopic<P>>::open(&node, prefix)?;
    let ws = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| ioxe("create waitset", e))?;
    let _g = ws
        .attach_notification(rx.listener())
        .map_err(|e| ioxe("attach listener", e))?;
    ready("")?;
    let mut last = Instant::now();
    loop {
        let r = ws
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_secs(1),
            )
            .map_err(|e| ioxe("waitset", e))?;
        if matches!(r, WaitSetRunResult::TerminationRequest) {
            return Ok(());
        }
        rx.drain_events();
        if let Some(m) = rx.latest()? {
            if m.seq() == STOP {
                return Ok(());
            }
            tx.send(&m)?;
            last = Instant::now();
        } else if last.elapsed() > PONG_IDLE_EXIT {
            bail!("no request for {PONG_IDLE_EXIT:?}");
        }
    }
}

fn pong_iox_busy<P: Payload>(prefix: &str) -> Result<()> {
    let node = create_node("ipcbench-pong")?;
    let ports = busy_ports::<P>(&node, prefix, "pong", "ping")?;
    ready("")?;
    let mut last = Instant::now();
    let mut spins = 0u32;
    loop {
        if let Some(m) = ports.try_recv()? {
            if m.seq() == STOP {
                return Ok(());
            }
            ports.send(&m)?;
            last = Instant::now();
            continue;
        }
        spins = spins.wrapping_add(1);
        if spins.is_multiple_of(4096) && last.elapsed() > PONG_IDLE_EXIT {
            bail!("no request for {PONG_IDLE_EXIT:?}");
        }
        std::hint::spin_loop();
    }
}

fn pong_uds(path: &str, bytes: usize) -> Result<()> {
    let mut s = UnixStream::connect(path).with_context(|| format!("connect {path}"))?;
    s.set_read_timeout(Some(PONG_IDLE_EXIT))?;
    ready("")?;
    let mut buf = vec![0u8; bytes];
    loop {
        match s.read_exact(&mut buf) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(()),
            Err(e) => return Err(e).context("uds read"),
        }
        if frame_seq(&buf) == STOP {
            return Ok(());
        }
        s.write_all(&buf).context("uds write")?;
    }
}

fn pong_udp(ping_addr: &str, bytes: usize) -> Result<()> {
    let sock = UdpSocket::bind("127.0.0.1:0").context("udp bind")?;
    sock.connect(ping_addr)
        .with_context(|| format!("udp connect {ping_addr}"))?;
    sock.set_read_timeout(Some(PONG_IDLE_EXIT))?;
    ready(&sock.local_addr()?.to_string())?;
    let mut buf = vec![0u8; bytes + 64];
    loop {
        let n = sock.recv(&mut buf).context("udp recv")?;
        if n >= 8 && frame_seq(&buf) == STOP {
            return Ok(());
        }
        sock.send(&buf[..n]).context("udp send")?;
    }
}

// ---------------------------------------------------------------------------------------
// Placement and priority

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
fn apply_sched(cpu: Option<usize>, prio: Option<i32>, who: &str) -> Value {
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

// ---------------------------------------------------------------------------------------
// Statistics and report

/// The reported percentiles (nearest rank, `common::stats`), p in percent.
const QS: [(&str, f64); 5] = [
    ("p50", 50.0),
    ("p90", 90.0),
    ("p99", 99.0),
    ("p999", 99.9),
    ("max", 100.0),
];

fn stats_json(s: &Samples) -> Value {
    let mut v = s.rtt_ns.clone();
    v.sort_unstable();
    let us = |ns: u64| ns as f64 / 1e3;
    let mut o = json!({
        "n": v.len(),
        "n_requested": s.requested,
        "truncated": s.truncated,
        "lost": s.lost,
        "min_us": us(v.first().copied().unwrap_or(0)),
        "mean_us": if v.is_empty() { 0.0 } else { us(v.iter().sum::<u64>() / v.len() as u64) },
    });
    for (k, p) in QS {
        o[format!("{k}_us")] = match common::stats::percentile(&v, p) {
            Some(ns) => json!(us(ns)),
            None => Value::Null,
        };
    }
    if v.is_empty() {
        o["min_us"] = Value::Null;
        o["mean_us"] = Value::Null;
    }
    o
}

fn machine() -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let read = |p: &str| {
        std::fs::read_to_string(p)
            .map(|s| s.trim().to_string())
            .unwrap_or_default()
    };
    json!({
        "cpu": cpu,
        "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "kernel": read("/proc/sys/kernel/osrelease"),
        "loadavg_start": read("/proc/loadavg"),
    })
}

fn fmt_us(v: &Value) -> String {
    match v.as_f64() {
        Some(x) if x >= 10_000.0 => format!("{:.0}", x),
        Some(x) if x >= 100.0 => format!("{:.1}", x),
        Some(x) => format!("{:.2}", x),
        None => "-".into(),
    }
}

fn print_table(results: &[Value]) {
    println!(
        "{:<10} {:>7} {:<6} {:<10} {:>6} {:>5} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7} {:>7}",
        "payload",
        "bytes",
        "pacing",
        "transport",
        "n",
        "lost",
        "p50 µs",
        "p90 µs",
        "p99 µs",
        "p99.9 µs",
        "max µs",
        "×p50",
        "×p99"
    );
    for r in results {
        let s = |k: &str| match &r[k] {
            Value::String(x) => x.clone(),
            Value::Null => "-".to_string(),
            v => v.to_string(),
        };
        if let Some(e) = r.get("error").and_then(Value::as_str) {
            println!(
                "{:<10} {:>7} {:<6} {:<10} FAILED: {e}",
                s("payload"),
                s("bytes"),
                s("pacing"),
                s("transport")
            );
            continue;
        }
        let ratio = |k: &str| match r["ratio_to_ours"][k].as_f64() {
            Some(x) => format!("{x:.2}"),
            None => "-".into(),
        };
        println!(
            "{:<10} {:>7} {:<6} {:<10} {:>6} {:>5} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7} {:>7}",
            s("payload"),
            s("bytes"),
            s("pacing"),
            s("transport"),
            if r["truncated"] == json!(true) {
                format!("{}*", s("n"))
            } else {
                s("n")
            },
            s("lost"),
            fmt_us(&r["p50_us"]),
            fmt_us(&r["p90_us"]),
            fmt_us(&r["p99_us"]),
            fmt_us(&r["p999_us"]),
            fmt_us(&r["max_us"]),
            ratio("p50"),
            ratio("p99"),
        );
    }
    if results.iter().any(|r| r["truncated"] == json!(true)) {
        println!(
            "* the case hit its wall-clock cap (--case-secs) before all round trips were done."
        );
    }
    println!(
        "RTT = two process hops (one-way ≈ RTT/2); ×p50/×p99 = baseline ÷ iox-event (ours) at the same payload and pacing (> 1: ours is faster)."
    );
}

fn ping(mut args: Args) -> Result<()> {
    if args.quick {
        args.n_b2b = 2_000;
        args.paced_secs = 0.4;
        args.n_paced_max = 500;
        args.warmup = 200;
        args.case_secs = args.case_secs.min(0.8);
        args.rounds = 1;
    }
    let sched = apply_sched(args.ping_cpu, args.fifo, "ping");
    let mut pacings: Vec<(Pacing, usize)> = Vec::new();
    if !args.no_b2b {
        pacings.push((Pacing::BackToBack, args.n_b2b));
    }
    for &r in &args.rates {
        if r == 0 {
            bail!("--rates: 0 Hz");
        }
        let n = ((f64::from(r) * args.paced_secs) as usize).clamp(50, args.n_paced_max.max(50));
        pacings.push((Pacing::Hz(r), n));
    }
    let started = Instant::now();
    let machine = machine();
    let mut results = Vec::new();
    for &payload in &args.payloads {
        let mut block: Vec<Value> = Vec::new();
        // Rounds, with the transport order rotated each round, spread slow drifts of the
        // background load over all transports instead of biasing whichever ran last.
        let rounds = args.rounds.max(1);
        let per_round: Vec<(Pacing, usize)> = pacings
            .iter()
            .map(|&(p, n)| (p, n.div_ceil(rounds)))
            .collect();
        let nt = args.transports.len();
        let mut acc: Vec<Result<Vec<(Pacing, Samples)>, String>> = (0..nt)
            .map(|_| {
                Ok(pacings
                    .iter()
                    .map(|&(p, _)| (p, Samples::default()))
                    .collect())
            })
            .collect();
        for round in 0..rounds {
            for j in 0..nt {
                let i = (j + round) % nt;
                let transport = args.transports[i];
                let Ok(sofar) = &mut acc[i] else { continue };
                match run_pair(&args, transport, payload, &per_round) {
                    Ok(v) => {
                        for ((_, a), (_, b)) in sofar.iter_mut().zip(v) {
                            a.merge(b);
                        }
                    }
                    Err(e) => {
                        eprintln!("ipc-bench: {} {}: {e:#}", transport.name(), payload.name());
                        acc[i] = Err(format!("{e:#}"));
                    }
                }
            }
        }
        for (&transport, res) in args.transports.iter().zip(acc) {
            let row = |pacing: Pacing| {
                json!({
                    "transport": transport.name(),
                    "ours": transport == Transport::IoxEvent,
                    "payload": payload.name(),
                    "bytes": payload.bytes(),
                    "pacing": pacing.label(),
                    "rate_hz": match pacing { Pacing::BackToBack => Value::Null, Pacing::Hz(r) => json!(r) },
                })
            };
            match res {
                Ok(v) => {
                    for (pacing, s) in v {
                        let mut r = row(pacing);
                        if let (Value::Object(m), Value::Object(st)) = (&mut r, stats_json(&s)) {
                            m.extend(st);
                        }
                        block.push(r);
                    }
                }
                Err(e) => {
                    for &(pacing, _) in &pacings {
                        let mut r = row(pacing);
                        r["error"] = json!(e);
                        block.push(r);
                    }
                }
            }
        }
        // Ratios to ours at the same payload and pacing; rows ordered by pacing.
        let ours: Vec<Value> = block
            .iter()
            .filter(|r| r["ours"] == json!(true) && r.get("error").is_none())
            .cloned()
            .collect();
        for r in block.iter_mut() {
            if r.get("error").is_some() {
                continue;
            }
            if let Some(o) = ours.iter().find(|o| o["pacing"] == r["pacing"]) {
                let mut rat = json!({});
                for (k, _) in QS {
                    let key = format!("{k}_us");
                    if let (Some(a), Some(b)) = (r[&key].as_f64(), o[&key].as_f64())
                        && b > 0.0
                    {
                        rat[k] = json!(a / b);
                    }
                }
                r["ratio_to_ours"] = rat;
            }
        }
        block.sort_by_key(|r| {
            let p = pacings
                .iter()
                .position(|(pc, _)| pc.label() == r["pacing"].as_str().unwrap_or(""))
                .unwrap_or(usize::MAX);
            let t = args
                .transports
                .iter()
                .position(|t| t.name() == r["transport"].as_str().unwrap_or(""))
                .unwrap_or(usize::MAX);
            (p, t)
        });
        results.extend(block);
    }
    let elapsed = started.elapsed().as_secs_f64();
    println!(
        "ipc-bench: {} | {} cores | kernel {} | load {} | {:.0} s{}",
        machine["cpu"].as_str().unwrap_or(""),
        machine["cores"],
        machine["kernel"].as_str().unwrap_or(""),
        machine["loadavg_start"].as_str().unwrap_or(""),
        elapsed,
        if sched.as_object().is_some_and(|m| !m.is_empty()) {
            format!(" | sched {sched} (pong cpu {:?})", args.pong_cpu)
        } else {
            String::new()
        }
    );
    print_table(&results);
    if let Some(path) = &args.json {
        let doc = json!({
            "tool": "ipc-bench",
            "machine": machine,
            "settings": {
                "quick": args.quick,
                "n_b2b": args.n_b2b,
                "paced_secs": args.paced_secs,
                "n_paced_max": args.n_paced_max,
                "warmup": args.warmup,
                "case_secs": args.case_secs,
                "rounds": args.rounds,
                "reply_timeout_s": REPLY_TIMEOUT.as_secs_f64(),
                "ping_cpu": args.ping_cpu,
                "pong_cpu": args.pong_cpu,
                "fifo": args.fifo,
                "ping_sched": sched,
            },
            "elapsed_s": elapsed,
            "results": results,
        });
        std::fs::write(path, serde_json::to_string_pretty(&doc)?)
            .with_context(|| format!("write {}", path.display()))?;
    }
    let failed = results.iter().filter(|r| r.get("error").is_some()).count();
    if failed > 0 {
        bail!("{failed} case(s) failed");
    }
    Ok(())
}

fn main() {
    set_log_level_from_env_or(LogLevel::Error);
    let args = Args::parse();
    let r = match args.role {
        Role::Ping => ping(args),
        Role::Pong => {
            apply_sched(args.pong_cpu, args.fifo, "pong");
            pong(&args)
        }
    };
    if let Err(e) = r {
        eprintln!("ipc-bench: {e:#}");
        std::process::exit(1);
    }
}
