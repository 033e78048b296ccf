//! Service names bound to their payload types, in one place.
//!
//! Every data service `<prefix>/<suffix>` (publish–subscribe) is paired with an
//! event service of the same name: publishing alone never wakes a process in
//! iceoryx2, so a sender always calls `notify()` after `send()` and a receiver
//! sleeps in a `WaitSet` on the paired listener. All services live under a
//! configurable prefix, so parallel runs and parallel tests never collide.
//!
//! | topic | suffix | payload | publisher | subscribers |
//! |---|---|---|---|---|
//! | [`StateTopic`] | `state` | [`State`] | plant | controller, lidar |
//! | [`InputTopic`] | `input` | [`Input`] | controller | plant |
//! | [`ObstacleTopic`] | `obstacles` | [`ObstacleSet`] | lidar | controller |
//! | [`SetPointTopic`] | `setpoint` | [`SetPoint`] | any tool | controller |
//! | [`TelemetryTopic`] | `telemetry` | [`Telemetry`] | controller | monitors |

use core::fmt::Debug;

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::msg::{Input, ObstacleSet, SetPoint, State, Telemetry};

/// A typed topic: its service-name suffix, its payload and its QoS.
pub trait Topic {
    /// The message type carried.
    type Payload: Debug + ZeroCopySend + Copy + 'static;
    /// Service-name suffix under the prefix.
    const SUFFIX: &'static str;
    /// Per-subscriber buffer (1 = latest-value semantics).
    const BUFFER: usize = 1;
}

/// Plant state, one per sample.
pub struct StateTopic;
impl Topic for StateTopic {
    type Payload = State;
    const SUFFIX: &'static str = "state";
}

/// Controller input, answering a state.
pub struct InputTopic;
impl Topic for InputTopic {
    type Payload = Input;
    const SUFFIX: &'static str = "input";
}

/// Sensed obstacle sets.
pub struct ObstacleTopic;
impl Topic for ObstacleTopic {
    type Payload = ObstacleSet;
    const SUFFIX: &'static str = "obstacles";
}

/// New targets for a running controller.
pub struct SetPointTopic;
impl Topic for SetPointTopic {
    type Payload = SetPoint;
    const SUFFIX: &'static str = "setpoint";
    const BUFFER: usize = 4;
}

/// Per-step controller telemetry.
pub struct TelemetryTopic;
impl Topic for TelemetryTopic {
    type Payload = Telemetry;
    const SUFFIX: &'static str = "telemetry";
    const BUFFER: usize = 4;
}

/// Maximum publishers per data service: allows a plant swap with overlap plus tools.
pub const MAX_PUBLISHERS: usize = 4;
/// Maximum subscribers per data service.
pub const MAX_SUBSCRIBERS: usize = 8;

/// Full service name of topic `T` under `prefix`.
pub fn service_name<T: Topic>(prefix: &str) -> String {
    format!("{}/{}", prefix.trim_end_matches('/'), T::SUFFIX)
}

/// Failure to open a channel; names the operation and the service.
#[derive(Debug, thiserror::Error)]
#[error("{op} for service `{service}`: {detail}")]
pub struct ChannelError {
    /// What was attempted (e.g. "open publish-subscribe service").
    pub op: &'static str,
    /// Full service name.
    pub service: String,
    /// The iceoryx2 error, formatted.
    pub detail: String,
}

fn err(op: &'static str, service: &str, e: impl Debug) -> ChannelError {
    ChannelError {
        op,
        service: service.to_string(),
        detail: format!("{e:?}"),
    }
}

type PubSubFactory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

fn open_services<T: Topic>(
    node: &Node<ipc::Service>,
    prefix: &str,
) -> Result<(PubSubFactory<T::Payload>, EventFactory, String), ChannelError> {
    let name = service_name::<T>(prefix);
    let sname: ServiceName = name
        .as_str()
        .try_into()
        .map_err(|e| err("parse service name", &name, e))?;
    let ps = node
        .service_builder(&sname)
        .publish_subscribe::<T::Payload>()
        .history_size(1)
        .subscriber_max_buffer_size(T::BUFFER.max(1))
        .enable_safe_overflow(true)
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .open_or_create()
        .map_err(|e| err("open publish-subscribe service", &name, e))?;
    let ev = node
        .service_builder(&sname)
        .event()
        .open_or_create()
        .map_err(|e| err("open event service", &name, e))?;
    Ok((ps, ev, name))
}

/// Sending end of a topic: a publisher plus the paired notifier.
pub struct Sender<T: Topic> {
    publisher: Publisher<ipc::Service, T::Payload, ()>,
    notifier: Notifier<ipc::Service>,
    name: String,
}

impl<T: Topic> Sender<T> {
    /// Opens (or creates) the services of `T` under `prefix` and a publisher on them.
    pub fn open(node: &Node<ipc::Service>, prefix: &str) -> Result<Self, ChannelError> {
        let (ps, ev, name) = open_services::<T>(node, prefix)?;
        let publisher = ps
            .publisher_builder()
            .create()
            .map_err(|e| err("create publisher", &name, e))?;
        let notifier = ev
            .notifier_builder()
            .create()
            .map_err(|e| err("create notifier", &name, e))?;
        Ok(Sender {
            publisher,
            notifier,
            name,
        })
    }

    /// Copies `msg` into shared memory, sends it and wakes the listeners.
    pub fn send(&self, msg: &T::Payload) -> Result<(), ChannelError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| err("loan sample", &self.name, e))?;
        let sample = sample.write_payload(*msg);
        sample
            .send()
            .map_err(|e| err("send sample", &self.name, e))?;
        // A missed event-service deadline is reported after delivery; it is not a failure here.
        let _ = self.notifier.notify();
        Ok(())
    }

    /// Full service name.
    pub fn name(&self) -> &str {
        &self.name
    }
}

/// Receiving end of a topic: a subscriber plus the paired listener.
pub struct Receiver<T: Topic> {
    subscriber: Subscriber<ipc::Service, T::Payload, ()>,
    listener: Listener<ipc::Service>,
    name: String,
}

impl<T: Topic> Receiver<T> {
    /// Opens (or creates) the services of `T` under `prefix` and a subscriber on them.
    pub fn open(node: &Node<ipc::Service>, prefix: &str) -> Result<Self, ChannelError> {
        let (ps, ev, name) = open_services::<T>(node, prefix)?;
        let subscriber = ps
            .subscriber_builder()
            .create()
            .map_err(|e| err("create subscriber", &name, e))?;
        let listener = ev
            .listener_builder()
            .create()
            .map_err(|e| err("create listener", &name, e))?;
        Ok(Receiver {
            subscriber,
            listener,
            name,
        })
    }

    /// The listener, to attach to a `WaitSet`.
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    /// Consumes pending wake-up events (must be called after a WaitSet wake-up).
    pub fn drain_events(&self) {
        let _ = self.listener.try_wait(|_| {});
    }

    /// Returns the newest message, if any arrived, dropping older ones.
    pub fn latest(&self) -> Result<Option<T::Payload>, ChannelError> {
        let mut last = None;
        loop {
            match self.subscriber.receive() {
                Ok(Some(s)) => last = Some(*s.payload()),
                Ok(None) => return Ok(last),
                Err(e) => return Err(err("receive", &self.name, e)),
            }
        }
    }

    /// Calls `f` on every pending message, oldest first.
    pub fn for_each(&self, mut f: impl FnMut(&T::Payload)) -> Result<usize, ChannelError> {
        let mut n = 0;
        loop {
            match self.subscriber.receive() {
                Ok(Some(s)) => {
                    f(s.payload());
                    n += 1;
                }
                Ok(None) => return Ok(n),
                Err(e) => return Err(err("receive", &self.name, e)),
            }
        }
    }

    /// Full service name.
    pub fn name(&self) -> &str {
        &self.name
    }
}

/// Creates an iceoryx2 node named `name` (visible in `iox2 node list`).
pub fn create_node(name: &str) -> Result<Node<ipc::Service>, ChannelError> {
    let node_name: NodeName = name
        .try_into()
        .map_err(|e| err("parse node name", name, e))?;
    NodeBuilder::new()
        .name(&node_name)
        .create::<ipc::Service>()
        .map_err(|e| err("create node", name, e))
}

/// Node name of a process `role` (`controller`, `plant`, `lidar`) in the run under `prefix`:
/// `role@prefix`, cut to iceoryx2's 128-character limit. Peers use it to tell
/// whether *their* controller/sensor is alive when several runs share a host.
pub fn node_name(role: &str, prefix: &str) -> String {
    let mut n = format!("{role}@{prefix}");
    while n.len() > 128 {
        n.pop();
    }
    n
}

/// Whether an alive iceoryx2 node named `name` exists (liveness is a file lock
/// held by the node, so a `kill -9`ed process shows as dead at once).
/// Errors while listing count as "alive" (no false alarm).
pub fn node_alive(name: &str) -> bool {
    let mut alive = false;
    let res = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Alive(view) = &state
            && let Some(d) = view.details()
            && d.name().as_str() == name
        {
            alive = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    alive || res.is_err()
}
