//! The ping side: one link per transport, the spawned pong peer, and the
//! run that measures every pacing of a transport × payload pair over one link.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::UdpSocket;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use common::msg::{ObstacleSet, State};
use common::topics::{Receiver, Sender, create_node};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;

use crate::cli::{Args, PayloadKind, Transport};
use crate::iox::{BusyPorts, Payload, PingTopic, PongTopic, busy_ports, ioxe};
use crate::measure::{Pacing, Samples, measure};
use crate::{STOP, frame_seq};

/// The ping side of one transport.
pub trait PingLink {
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
    measure_pacings(args, &mut link, peer, Transport::IoxEvent, payload, pacings)
}

/// The busy-polling iceoryx2 baseline.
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

/// The Unix-domain-socket baseline: fixed-size frames on a stream.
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

/// The UDP baseline: one datagram per message.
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

/// The spawned pong; killed and reaped on drop if it has not exited by itself.
struct Peer {
    child: Child,
    stdout: BufReader<std::process::ChildStdout>,
}

impl Peer {
    /// Spawns this binary as the pong of `transport` × `payload`, reaching the ping at `peer`.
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

/// Sets up one transport × payload pair, spawns the pong and runs all pacings on it.
pub fn run_pair(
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
    measure_pacings(args, link.as_mut(), peer, transport, payload, pacings)
}

/// Runs every pacing over a connected link, then stops the pong.
fn measure_pacings(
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
