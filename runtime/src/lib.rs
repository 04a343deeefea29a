//! The swarm runtime: typed zero-copy publish/subscribe between stage processes over iceoryx2
//! shared memory, with event-driven wake-up, and the harness every stage process runs in.
//!
//! - [`Runtime`]: one iceoryx2 node with its own resource **prefix**, so two runtime instances
//!   (two vehicles, two tests) on one host never see each other's services.
//! - [`Publisher`] / [`Subscriber`]: an iceoryx2 pub/sub service plus a [`Doorbell`] per topic.
//!   Publishing loans a sample, lets the caller write the message in place, sends it and rings;
//!   a subscriber's stage sleeps on its inputs' doorbells (futex) — no busy or sleep polling.
//! - [`Stage`]: the loop of a stage process: wait for input events or ticks, call the stage,
//!   count messages, time the processing, publish a heartbeat ([`StageStatus`]) for the
//!   supervisor, stop cleanly on SIGINT/SIGTERM.
//! - [`FleetClock`]: `now()` in fleet time with its error bound, from the clock service's state.
//! - [`Ipc`]: the iceoryx2 service variant all of this runs on — `ipc::Service`'s shared memory,
//!   with per-sample handles from a pool, so publishing allocates nothing.
#![deny(missing_docs)]

pub mod clock;
pub mod doorbell;
mod pairing;
pub mod service_variant;
mod stage;

pub use clock::{FleetClock, FleetTime};
pub use doorbell::Doorbell;
pub use iceoryx2;
pub use iceoryx2_bb_posix;
pub use pairing::{Pairing, ScanKey};
pub use service_variant::Ipc;
pub use stage::{set_allocation_counter, Event, Flow, Passage, Stage, StageCounters, StopReason, Tracer, HEARTBEAT};
pub use swarm_schemas::metrics::LatencyHistogram;

use core::fmt::Debug;

use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2_bb_container::semantic_string::SemanticString;
use iceoryx2_bb_system_types::file_name::FileName;

/// Environment variable through which the supervisor hands each stage its iceoryx2 prefix.
pub const PREFIX_ENV: &str = "SWARM_IOX2_PREFIX";

/// The prefix a runtime uses unless told otherwise.
pub const DEFAULT_PREFIX: &str = "swarm_";

/// What can go wrong in the runtime. iceoryx2's errors are kept as text with the operation.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// An iceoryx2 operation failed.
    #[error("{operation}: {detail}")]
    Ipc {
        /// What was attempted.
        operation: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// A name is not a valid iceoryx2 service, node or prefix name.
    #[error("invalid name {0:?}")]
    InvalidName(String),
}

/// The error of `operation` on `topic`, built only when it happens (the per-message path must
/// not allocate).
fn on_topic<E: Debug>(operation: &str, topic: &str, e: E) -> RuntimeError {
    RuntimeError::Ipc { operation: format!("{operation} on {topic}"), detail: format!("{e:?}") }
}

fn ipc<E: Debug>(operation: impl Into<String>) -> impl FnOnce(E) -> RuntimeError {
    let operation = operation.into();
    move |e| RuntimeError::Ipc { operation, detail: format!("{e:?}") }
}

/// Message types whose all-zero bit pattern is a valid value, so a loaned sample can be
/// zeroed in place instead of building a large value on the stack and copying it. Every type
/// that derives [`bytemuck::Zeroable`] (which checks each field) and can be sent zero-copy is one.
pub trait ZeroInit: ZeroCopySend + swarm_schemas::Zeroable + Debug + 'static {}

impl<T: ZeroCopySend + swarm_schemas::Zeroable + Debug + 'static> ZeroInit for T {}

/// iceoryx2 configuration of a runtime instance with resource prefix `prefix`.
pub fn ipc_config(prefix: &str) -> Result<Config, RuntimeError> {
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|_| RuntimeError::InvalidName(prefix.to_string()))?;
    Ok(config)
}

/// Queue sizes shared by every process opening a topic (on open they are minimum requirements,
/// so all processes must ask for the same).
mod qos {
    /// 1.7 s of an ego and two peers (75 scans/s): a stage descheduled up to its heartbeat limit
    /// catches up without a loss. The pools are sparse files; unused samples take no memory.
    pub const SUBSCRIBER_BUFFER: usize = 128;
    pub const BORROWED_SAMPLES: usize = 8;
    pub const MAX_PUBLISHERS: usize = 8;
    pub const MAX_SUBSCRIBERS: usize = 16;
    pub const MAX_NODES: usize = 64;
}

/// One iceoryx2 node of a runtime instance.
pub struct Runtime {
    node: Node<Ipc>,
    config: Config,
    prefix: String,
}

impl Runtime {
    /// A node named `name` in the runtime instance with prefix `prefix`.
    pub fn new(prefix: &str, name: &str) -> Result<Self, RuntimeError> {
        // Every waiter sleeps in futex_waitv: refuse to start where it would return at once.
        doorbell::ensure_supported()
            .map_err(|e| RuntimeError::Ipc { operation: "check the doorbell wait".into(), detail: e.to_string() })?;
        let config = ipc_config(prefix)?;
        let node_name = NodeName::new(name).map_err(|_| RuntimeError::InvalidName(name.to_string()))?;
        let node =
            NodeBuilder::new().name(&node_name).config(&config).create::<Ipc>().map_err(ipc(format!("create node {name}")))?;
        Ok(Self { node, config, prefix: prefix.to_string() })
    }

    /// A node in the instance named by [`PREFIX_ENV`] (default [`DEFAULT_PREFIX`]).
    pub fn from_env(name: &str) -> Result<Self, RuntimeError> {
        let prefix = std::env::var(PREFIX_ENV).unwrap_or_else(|_| DEFAULT_PREFIX.to_string());
        Self::new(&prefix, name)
    }

    /// The resource prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The iceoryx2 node.
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// The iceoryx2 configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    fn service_name(topic: &str) -> Result<ServiceName, RuntimeError> {
        ServiceName::new(&format!("swarm/{topic}")).map_err(|_| RuntimeError::InvalidName(topic.to_string()))
    }

    fn pubsub_service<T: ZeroCopySend + Debug + 'static>(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>, RuntimeError> {
        self.node
            .service_builder(&Self::service_name(topic)?)
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(qos::SUBSCRIBER_BUFFER)
            .subscriber_max_borrowed_samples(qos::BORROWED_SAMPLES)
            .history_size(0)
            .max_publishers(qos::MAX_PUBLISHERS)
            .max_subscribers(qos::MAX_SUBSCRIBERS)
            .max_nodes(qos::MAX_NODES)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(ipc(format!("open topic {topic}")))
    }

    /// The publish-subscribe topics of this instance, with the payload type each was created
    /// with (as iceoryx2 names it, e.g. `swarm::LaserScan`), sorted by topic.
    pub fn list_topics(&self) -> Result<Vec<(String, String)>, RuntimeError> {
        let mut topics = Vec::new();
        <Ipc as iceoryx2::service::Service>::list(&self.config, |details| {
            let config = &details.static_details;
            if let Some(topic) = config.name().as_str().strip_prefix("swarm/") {
                use iceoryx2::service::static_config::messaging_pattern::MessagingPattern;
                if let MessagingPattern::PublishSubscribe(pubsub) = config.messaging_pattern() {
                    topics.push((topic.to_string(), pubsub.message_type_details().payload.type_name().to_string()));
                }
            }
            CallbackProgression::Continue
        })
        .map_err(ipc("list topics"))?;
        topics.sort();
        Ok(topics)
    }

    /// Publishers and subscribers connected to `topic` now.
    pub fn port_counts<T: ZeroInit>(&self, topic: &str) -> Result<(usize, usize), RuntimeError> {
        use iceoryx2::service::port_factory::PortFactory;
        let service = self.pubsub_service::<T>(topic)?;
        let dynamic = service.dynamic_config();
        Ok((dynamic.number_of_publishers(), dynamic.number_of_subscribers()))
    }

    /// A publisher on `topic`.
    pub fn publisher<T: ZeroInit>(&self, topic: &str) -> Result<Publisher<T>, RuntimeError> {
        let publisher = self
            .pubsub_service::<T>(topic)?
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(ipc(format!("create publisher {topic}")))?;
        let bell = Doorbell::open(&self.prefix, topic)?;
        Ok(Publisher { publisher, bell, topic: topic.to_string() })
    }

    /// A subscriber on `topic`.
    pub fn subscriber<T: ZeroInit>(&self, topic: &str) -> Result<Subscriber<T>, RuntimeError> {
        let subscriber = self
            .pubsub_service::<T>(topic)?
            .subscriber_builder()
            .buffer_size(qos::SUBSCRIBER_BUFFER)
            .create()
            .map_err(ipc(format!("create subscriber {topic}")))?;
        let bell = Doorbell::open(&self.prefix, topic)?;
        Ok(Subscriber { subscriber, bell, topic: topic.to_string() })
    }
}

/// Publishing side of a topic.
pub struct Publisher<T: ZeroInit> {
    publisher: iceoryx2::port::publisher::Publisher<Ipc, T, ()>,
    bell: Doorbell,
    topic: String,
}

impl<T: ZeroInit> Publisher<T> {
    /// Loans a sample, zeroes it, lets `fill` write the message in place and, if `fill` returns
    /// true, sends it and rings the topic's doorbell. Returns whether it was sent.
    pub fn publish(&self, fill: impl FnOnce(&mut T) -> bool) -> Result<bool, RuntimeError> {
        self.publish_marking(None, fill, true)
    }

    /// As [`Publisher::publish`], without ringing the doorbell: nobody wakes until
    /// [`Publisher::ring`]. For a message that must be there when a subscriber wakes for another
    /// one sent after it (a scan's odometry, sent before the scan, rung after it), so that the
    /// subscriber is woken once, not twice, and does not preempt the sender in between.
    pub fn publish_unrung(&self, fill: impl FnOnce(&mut T) -> bool) -> Result<bool, RuntimeError> {
        self.publish_marking(None, fill, false)
    }

    /// Rings the doorbell: wakes the subscribers of what [`Publisher::publish_unrung`] sent.
    pub fn ring(&self) {
        self.bell.ring();
    }

    /// As [`Publisher::publish`], marking in `passage` when the message was written (`fill`
    /// returned) and when it was sent, before the doorbell rings: the instant a subscriber's
    /// wake-up is measured from (the ring may hand the CPU to the subscriber at once).
    pub fn publish_passing(&self, passage: &mut Passage, fill: impl FnOnce(&mut T) -> bool) -> Result<bool, RuntimeError> {
        self.publish_marking(Some(passage), fill, true)
    }

    fn publish_marking(
        &self,
        passage: Option<&mut Passage>,
        fill: impl FnOnce(&mut T) -> bool,
        ring: bool,
    ) -> Result<bool, RuntimeError> {
        let mut sample = self.publisher.loan_uninit().map_err(|e| on_topic("loan", &self.topic, e))?;
        // SAFETY: `T: Zeroable` (derived, checked per field) — all-zero bytes are a valid `T`.
        let mut sample = unsafe {
            core::ptr::write_bytes(sample.payload_mut().as_mut_ptr(), 0, 1);
            sample.assume_init()
        };
        let written = fill(sample.payload_mut());
        let mut passage = passage;
        if let Some(p) = passage.as_deref_mut() {
            p.computed();
        }
        if !written {
            return Ok(false); // dropping an unsent sample returns it to the pool
        }
        sample.send().map_err(|e| on_topic("send", &self.topic, e))?;
        if let Some(p) = passage {
            p.sent_ns = swarm_schemas::host_now_ns();
        }
        if ring {
            self.bell.ring();
        }
        Ok(true)
    }

    /// Topic name.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Connects subscribers that appeared since the last send.
    pub fn update_connections(&self) -> Result<(), RuntimeError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher.update_connections().map_err(ipc(format!("update connections of {}", self.topic)))
    }
}

/// Receiving side of a topic; its doorbell wakes a [`Stage`].
pub struct Subscriber<T: ZeroInit> {
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>,
    bell: Doorbell,
    topic: String,
}

/// A received message, borrowed from shared memory until dropped.
pub type Received<T> = Sample<Ipc, T, ()>;

impl<T: ZeroInit> Subscriber<T> {
    /// The doorbell its publishers ring after each send (to wait on, see [`doorbell::wait_any`]).
    pub fn doorbell(&self) -> &Doorbell {
        &self.bell
    }

    /// The next message, if any.
    pub fn receive(&self) -> Result<Option<Received<T>>, RuntimeError> {
        self.subscriber.receive().map_err(|e| on_topic("receive", &self.topic, e))
    }

    /// Topic name.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Blocks until a message arrives or `timeout` passes (for tools and tests, not stages).
    pub fn receive_timeout(&self, timeout: core::time::Duration) -> Result<Option<Received<T>>, RuntimeError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let seen = self.bell.rings(); // before receiving: a ring after this wakes the wait
            if let Some(s) = self.receive()? {
                return Ok(Some(s));
            }
            if std::time::Instant::now() >= deadline {
                return Ok(None);
            }
            doorbell::wait_any(&[(&self.bell, seen)], Some(deadline))
                .map_err(|e| RuntimeError::Ipc { operation: format!("wait on {}", self.topic), detail: e.to_string() })?;
        }
    }
}

/// Topic names (they live beside the schemas; re-exported for the stages).
pub use swarm_schemas::topics;

/// The stage configuration the supervisor hands a stage in this environment variable (TOML).
pub const STAGE_CONFIG_ENV: &str = "SWARM_STAGE_CONFIG";

/// Reads and parses the stage configuration from [`STAGE_CONFIG_ENV`] (empty when unset).
pub fn stage_config_text() -> String {
    std::env::var(STAGE_CONFIG_ENV).unwrap_or_default()
}

/// Key of a header: vehicle, sensor, sequence.
pub fn key_of(h: &swarm_schemas::Header) -> ScanKey {
    (h.vehicle_id, h.sensor_id, h.sequence)
}

/// Removes the iceoryx2 resources of dead nodes of the instance with prefix `prefix`; returns
/// how many dead nodes were cleaned.
pub fn remove_dead_nodes(prefix: &str) -> Result<usize, RuntimeError> {
    let config = ipc_config(prefix)?;
    let mut dead = Vec::new();
    Node::<Ipc>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    })
    .map_err(ipc("list nodes"))?;
    let n = dead.len();
    for view in dead {
        let _ = view.try_remove_stale_resources();
    }
    Ok(n)
}

/// Nodes of the instance with prefix `prefix` that are alive.
pub fn alive_nodes(prefix: &str) -> Result<usize, RuntimeError> {
    let config = ipc_config(prefix)?;
    let mut alive = 0;
    Node::<Ipc>::list(&config, |state| {
        if matches!(state, NodeState::Alive(_)) {
            alive += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(ipc("list nodes"))?;
    Ok(alive)
}

/// Leaves no trace of a stopped instance: removes dead nodes' resources and, once no node of the
/// instance is alive, iceoryx2's per-prefix management file in /dev/shm and the (then empty)
/// iceoryx2 directories under the temp dir.
pub fn cleanup_instance(prefix: &str) -> Result<(), RuntimeError> {
    remove_dead_nodes(prefix)?;
    if alive_nodes(prefix)? > 0 {
        return Ok(());
    }
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            let name = e.file_name();
            let name = name.to_string_lossy();
            if is_instance_file(prefix, &name) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    let root = std::env::temp_dir().join("iceoryx2");
    for sub in ["nodes", "services"] {
        let _ = std::fs::remove_dir(root.join(sub)); // only if empty: other instances may live there
    }
    let _ = std::fs::remove_dir(&root);
    Ok(())
}

/// Whether /dev/shm entry `name` is the management file or a doorbell of the instance `prefix`
/// exactly — not of another instance whose prefix merely starts with it (`swarm_` vs
/// `swarm_v1_`). iceoryx2 names its file `<prefix><40 hex digits>_node.<version>.global_mgmt`;
/// doorbells are `<prefix>bell.<topic>`.
fn is_instance_file(prefix: &str, name: &str) -> bool {
    let Some(rest) = name.strip_prefix(prefix) else { return false };
    if rest.starts_with("bell.") {
        return true;
    }
    let (hash, tail) = rest.split_at_checked(40).unwrap_or((rest, ""));
    hash.len() == 40
        && hash.bytes().all(|b| b.is_ascii_hexdigit())
        && tail.starts_with("_node.")
        && tail.ends_with(".global_mgmt")
}

/// Log targets of dependencies that warn once per message sent, not once per problem: RustDDS
/// (the ROS 2 bridge) warns of every datagram over 1500 bytes (a scan is 4.4 KB) and, on
/// loopback, of every discovery message to a participant not yet confirmed on this host. At
/// 25 Hz that is a line per scan and 6 % of the bridge's CPU; from these only errors are shown,
/// whatever `RUST_LOG` says.
const PER_MESSAGE_WARNINGS: [&str; 2] = ["rustdds::network::udp_sender=error", "rustdds::rtps::writer=error"];

/// Sets up `tracing` output on stderr with a `RUST_LOG`-style filter (default `info`, Zenoh's
/// own messages from `warn`; [`PER_MESSAGE_WARNINGS`] from `error`).
pub fn init_logging() {
    let mut filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    for quiet in PER_MESSAGE_WARNINGS {
        if let Ok(directive) = quiet.parse() {
            filter = filter.add_directive(directive);
        }
    }
    // Colour codes only on a terminal (not in files, pipes or the journal).
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(ansi)
        .try_init();
}

#[cfg(test)]
mod tests {
    #[test]
    fn cleanup_takes_only_the_files_of_its_own_prefix() {
        let hash = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";
        let own = format!("swarm_{hash}_node.0_10_0.global_mgmt");
        let longer = format!("swarm_v1_{hash}_node.0_10_0.global_mgmt");
        assert!(super::is_instance_file("swarm_", &own));
        assert!(super::is_instance_file("swarm_v1_", &longer));
        assert!(!super::is_instance_file("swarm_", &longer), "another instance's file");
        assert!(super::is_instance_file("swarm_", "swarm_bell.ego/s0/scan"));
        assert!(!super::is_instance_file("swarm_", "swarm_v1_bell.ego/s0/scan"));
        assert!(!super::is_instance_file("swarm_", &format!("swarm_{hash}_1234.data")), "data files go with their nodes");
        assert!(!super::is_instance_file("swarm_", "swarm_xyz.global_mgmt"));
    }
}
