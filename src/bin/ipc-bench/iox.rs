//! The payloads on iceoryx2: the wire types with a settable sequence number, the
//! ping and pong topics (the production QoS of `common::topics`) and the raw
//! ports of the busy-polling baseline.

use anyhow::{Result, anyhow};
use common::msg::{ObstacleSet, State};
use common::topics::{MAX_PUBLISHERS, MAX_SUBSCRIBERS, Topic};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

/// A wire type whose sequence number the benchmark can set and read.
pub trait Payload: core::fmt::Debug + Copy + ZeroCopySend + 'static {
    /// A message with every field zero.
    fn zero() -> Self;
    /// Its sequence number.
    fn seq(&self) -> u64;
    /// Sets its sequence number.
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
pub struct PingTopic<P>(core::marker::PhantomData<P>);
impl<P: Payload> Topic for PingTopic<P> {
    type Payload = P;
    const SUFFIX: &'static str = "ping";
}

/// Pong → ping topic carrying `P`.
pub struct PongTopic<P>(core::marker::PhantomData<P>);
impl<P: Payload> Topic for PongTopic<P> {
    type Payload = P;
    const SUFFIX: &'static str = "pong";
}

/// An iceoryx2 error as an `anyhow` error naming the operation.
pub fn ioxe(op: &str, e: impl core::fmt::Debug) -> anyhow::Error {
    anyhow!("{op}: {e:?}")
}

/// Raw publisher + subscriber with the QoS of `common::topics`, no event service.
pub struct BusyPorts<P: Payload> {
    publisher: Publisher<ipc::Service, P, ()>,
    subscriber: Subscriber<ipc::Service, P, ()>,
}

/// Opens the busy-polling ports: publishing on `{prefix}/{send}`, subscribed to
/// `{prefix}/{recv}`.
pub fn busy_ports<P: Payload>(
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
    /// Publishes a copy of `msg`.
    pub fn send(&self, msg: &P) -> Result<()> {
        let s = self.publisher.loan_uninit().map_err(|e| ioxe("loan", e))?;
        s.write_payload(*msg).send().map_err(|e| ioxe("send", e))?;
        Ok(())
    }
    /// The next received sample, if any.
    pub fn try_recv(&self) -> Result<Option<P>> {
        Ok(self
            .subscriber
            .receive()
            .map_err(|e| ioxe("receive", e))?
            .map(|s| *s.payload()))
    }
}
