//! The pong side: the echo peer of one transport × payload pair. It prints
//! `ready` (with its own address for UDP) once it can receive, echoes every
//! request, and exits on the stop sequence number or after a long idle time.

use std::io::{Read, Write};
use std::net::UdpSocket;
use std::os::unix::net::UnixStream;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use common::msg::{ObstacleSet, State};
use common::topics::{Receiver, Sender, create_node};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;

use crate::cli::{Args, PayloadKind, Transport};
use crate::iox::{Payload, PingTopic, PongTopic, busy_ports, ioxe};
use crate::{PONG_IDLE_EXIT, STOP, frame_seq};

/// Runs the pong the flags `--transport`, `--payload` and `--peer` describe.
pub fn pong(args: &Args) -> Result<()> {
    let transport = args.transport.context("--role pong needs --transport")?;
    let payload = args.payload.context("--role pong needs --payload")?;
    let peer = args.peer.clone().context("--role pong needs --peer")?;
    match (transport, payload) {
        (Transport::IoxEvent, PayloadKind::State) => pong_iox_event::<State>(&peer),
        (Transport::IoxEvent, PayloadKind::Obstacles) => pong_iox_event::<ObstacleSet>(&peer),
        (Transport::IoxBusy, PayloadKind::State) => pong_iox_busy::<State>(&peer),
        (Transport::IoxBusy, PayloadKind::Obstacles) => pong_iox_busy::<ObstacleSet>(&peer),
        (Transport::Uds, p) => pong_uds(&peer, p.bytes()),
        (Transport::Udp, p) => pong_udp(&peer, p.bytes()),
    }
}

/// Tells the ping that this pong is ready (`ready <extra>` on stdout).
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
