//! Service names and QoS of the frame and decision channels, in one place: every process (publisher,
//! daemon, monitors, the Python bridge) must open the services with the same settings, because iceoryx2
//! lets the creator's QoS win and rejects an opener that asks for more.
//!
//! Each channel is a publish-subscribe service plus an event service of the same name: pub-sub has no
//! blocking wake-up of its own, so the sender notifies after every `send` and the receiver sleeps in a
//! WaitSet on the listener (no busy polling).

use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use super::decision::Decision;
use super::frame::SensorFrame;

/// The service prefix used when none is given; tests pass unique prefixes to run in parallel.
pub const DEFAULT_PREFIX: &str = "spikedrive";
/// Subscriber queue depth for frames. Two with safe overflow means "latest frame wins": a slow reader
/// finds at most the two newest frames and the daemon keeps only the newest of them.
pub const FRAME_BUFFER: usize = 2;
/// Subscriber queue depth for decisions: a publisher that drains once per frame never loses one.
pub const DECISION_BUFFER: usize = 8;
/// Concurrent publishers per channel: one live sender plus one restarted sender whose dead predecessor
/// has not been cleaned up yet.
pub const MAX_PUBLISHERS: usize = 2;
/// Concurrent subscribers per channel (daemon or publisher, a monitor, a recorder, a restart overlap).
/// Each one costs `FRAME_BUFFER + 2` frame chunks of shared memory (~110 KB each).
pub const MAX_SUBSCRIBERS: usize = 4;

/// The iceoryx2 error behind a [`ServiceError`].
pub type IceoryxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Everything that can fail while opening the channels; the iceoryx2 error is kept as the source.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The prefix cannot name services.
    #[error("invalid service prefix {prefix:?}: {reason}")]
    InvalidName {
        /// The prefix given.
        prefix: String,
        /// Why it is refused.
        reason: String,
    },
    /// iceoryx2 refused an operation.
    #[error("cannot {what} for {service:?}")]
    Iceoryx {
        /// The operation.
        what: &'static str,
        /// The node or service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: IceoryxError,
    },
    /// iceoryx2 refused an operation and its shared files belong to another OS user: every process
    /// of one drive (publisher, daemon, bridge) must run as the same user.
    #[error(
        "cannot {what} for {service:?}: {} belongs to user {owner} but this process runs as user \
         {user}; run the publisher, the daemon and the bridge as the same user (or, if that user's \
         drive has ended, remove its files)",
        path.display()
    )]
    OtherUser {
        /// The operation.
        what: &'static str,
        /// The node or service name.
        service: String,
        /// The first file or folder of iceoryx2's that this process may not use.
        path: std::path::PathBuf,
        /// Its owner's user id.
        owner: u32,
        /// This process's effective user id.
        user: u32,
        /// iceoryx2's error.
        #[source]
        source: IceoryxError,
    },
}

/// The two channel names derived from one prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// `<prefix>/frames`
    pub frames: String,
    /// `<prefix>/decisions`
    pub decisions: String,
}

impl ServiceNames {
    /// Names under `prefix`. The prefix must be non-empty and must not contain whitespace (it ends up in
    /// file names).
    pub fn new(prefix: &str) -> Result<ServiceNames, ServiceError> {
        if prefix.is_empty() || prefix.chars().any(char::is_whitespace) || prefix.len() > 200 {
            return Err(ServiceError::InvalidName {
                prefix: prefix.to_string(),
                reason: "must be 1..=200 characters without whitespace".into(),
            });
        }
        Ok(ServiceNames {
            frames: format!("{prefix}/frames"),
            decisions: format!("{prefix}/decisions"),
        })
    }
}

fn iox<T, E: std::error::Error + Send + Sync + 'static>(
    what: &'static str,
    service: &str,
    r: Result<T, E>,
) -> Result<T, ServiceError> {
    r.map_err(|e| {
        let source = Box::new(e);
        let service = service.to_string();
        match foreign_entry(&iceoryx_root()) {
            Some((path, owner)) => ServiceError::OtherUser {
                what,
                service,
                path,
                owner,
                user: effective_uid(),
                source,
            },
            None => ServiceError::Iceoryx {
                what,
                service,
                source,
            },
        }
    })
}

/// The folder iceoryx2 keeps its nodes' and services' files in (its global configuration).
fn iceoryx_root() -> std::path::PathBuf {
    iceoryx2::config::Config::global_config()
        .global
        .root_path()
        .as_str()
        .into()
}

fn effective_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The first entry under `root` (itself and two levels below) that belongs to another user and that
/// this process may not both read and write, with its owner; `None` when there is none.
fn foreign_entry(root: &std::path::Path) -> Option<(std::path::PathBuf, u32)> {
    use std::os::unix::ffi::OsStrExt;
    use std::os::unix::fs::MetadataExt;
    let user = effective_uid();
    let foreign = |path: &std::path::Path| -> Option<u32> {
        let owner = std::fs::symlink_metadata(path).ok()?.uid();
        let c_path = std::ffi::CString::new(path.as_os_str().as_bytes()).ok()?;
        // SAFETY: `c_path` is a valid NUL-terminated path; access only reads it.
        let usable = unsafe { libc::access(c_path.as_ptr(), libc::R_OK | libc::W_OK) } == 0;
        (owner != user && !usable).then_some(owner)
    };
    let mut level = vec![root.to_path_buf()];
    for _ in 0..3 {
        let mut next = vec![];
        for path in level {
            if let Some(owner) = foreign(&path) {
                return Some((path, owner));
            }
            if let Ok(entries) = std::fs::read_dir(&path) {
                next.extend(entries.flatten().map(|e| e.path()));
            }
        }
        level = next;
    }
    None
}

fn service_name(name: &str) -> Result<ServiceName, ServiceError> {
    iox("form the service name", name, ServiceName::new(name))
}

/// Creates an inter-process node named `name`. The node installs iceoryx2's SIGINT/SIGTERM handling,
/// which a WaitSet reports as a termination request.
pub fn create_node(name: &str) -> Result<Node<ipc::Service>, ServiceError> {
    let node_name = iox("form the node name", name, NodeName::new(name))?;
    iox(
        "create the node",
        name,
        NodeBuilder::new().name(&node_name).create::<ipc::Service>(),
    )
}

type PubSubFactory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// The sending end of a channel: the pub-sub publisher and the notifier that wakes receivers.
pub struct Sender<T: core::fmt::Debug + ZeroCopySend + 'static> {
    /// Loans samples in shared memory and sends them to every subscriber of the channel.
    pub publisher: Publisher<ipc::Service, T, ()>,
    /// Signals the channel's event service after a send, waking a receiver blocked in its WaitSet.
    pub notifier: Notifier<ipc::Service>,
    service: PubSubFactory<T>,
}

/// The receiving end of a channel: the subscriber and the listener a WaitSet sleeps on.
pub struct Receiver<T: core::fmt::Debug + ZeroCopySend + 'static> {
    /// Takes the samples sent on the channel, in place in shared memory.
    pub subscriber: Subscriber<ipc::Service, T, ()>,
    /// The channel's event listener; attach it to a WaitSet to sleep until a sender notifies.
    pub listener: Listener<ipc::Service>,
}

impl<T: core::fmt::Debug + ZeroCopySend + 'static> Sender<T> {
    /// Wakes every listener of the channel; call after each `send`.
    pub fn notify(&self) -> Result<(), ServiceError> {
        iox("notify", "channel", self.notifier.notify()).map(|_| ())
    }

    /// Number of subscribers connected to the channel right now (a sample sent while this is 0 is lost:
    /// the services keep no history).
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }
}

impl<T: core::fmt::Debug + ZeroCopySend + 'static> Receiver<T> {
    /// Consumes pending wake-ups without blocking, so a WaitSet does not fire again for them.
    pub fn drain_wakeups(&self) -> Result<(), ServiceError> {
        iox(
            "drain the listener",
            "channel",
            self.listener.try_wait(|_| {}),
        )
        .map(|_| ())
    }

    /// Sleeps until a wake-up arrives or `timeout` passes, consuming the wake-ups (then call
    /// `subscriber.receive()` until it returns `None`).
    pub fn wait(&self, timeout: core::time::Duration) -> Result<(), ServiceError> {
        iox(
            "wait on the listener",
            "channel",
            self.listener.timed_wait(|_| {}, timeout),
        )
        .map(|_| ())
    }
}

/// The publish-subscribe service of one channel with this project's QoS.
fn pubsub<T: core::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    buffer: usize,
) -> Result<PubSubFactory<T>, ServiceError> {
    let builder = node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .history_size(0)
        .subscriber_max_buffer_size(buffer)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS);
    iox(
        "open or create the publish-subscribe service",
        name,
        builder.open_or_create(),
    )
}

fn event(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, ServiceError> {
    let builder = node.service_builder(&service_name(name)?).event();
    iox(
        "open or create the event service",
        name,
        builder.open_or_create(),
    )
}

fn sender<T: core::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    buffer: usize,
) -> Result<Sender<T>, ServiceError> {
    let service = pubsub::<T>(node, name, buffer)?;
    let publisher = iox(
        "create a publisher",
        name,
        service.publisher_builder().create(),
    )?;
    let notifier = iox(
        "create a notifier",
        name,
        event(node, name)?.notifier_builder().create(),
    )?;
    Ok(Sender {
        publisher,
        notifier,
        service,
    })
}

/// The listener comes first: senders start once they see a subscriber ([`Sender::subscribers`]), and a
/// notification sent before any listener exists is lost, which left a first frame unanswered until the
/// next one arrived.
fn receiver<T: core::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    buffer: usize,
) -> Result<Receiver<T>, ServiceError> {
    let listener = iox(
        "create a listener",
        name,
        event(node, name)?.listener_builder().create(),
    )?;
    let subscriber = iox(
        "create a subscriber",
        name,
        pubsub::<T>(node, name, buffer)?
            .subscriber_builder()
            .create(),
    )?;
    Ok(Receiver {
        subscriber,
        listener,
    })
}

/// The publisher side of the frame channel.
pub fn frame_sender(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<Sender<SensorFrame>, ServiceError> {
    sender(node, &names.frames, FRAME_BUFFER)
}

/// The daemon side of the frame channel.
pub fn frame_receiver(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<Receiver<SensorFrame>, ServiceError> {
    receiver(node, &names.frames, FRAME_BUFFER)
}

/// A notifier on the frame channel's event service without a publisher: wakes a daemon (e.g. to make it
/// see an in-process shutdown request at once).
pub fn frame_waker(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<Notifier<ipc::Service>, ServiceError> {
    iox(
        "create a notifier",
        &names.frames,
        event(node, &names.frames)?.notifier_builder().create(),
    )
}

/// The daemon side of the decision channel.
pub fn decision_sender(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<Sender<Decision>, ServiceError> {
    sender(node, &names.decisions, DECISION_BUFFER)
}

/// The publisher (or monitor) side of the decision channel.
pub fn decision_receiver(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<Receiver<Decision>, ServiceError> {
    receiver(node, &names.decisions, DECISION_BUFFER)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_or_spaced_prefix_is_rejected() {
        assert!(matches!(
            ServiceNames::new(""),
            Err(ServiceError::InvalidName { .. })
        ));
        assert!(matches!(
            ServiceNames::new("a b"),
            Err(ServiceError::InvalidName { .. })
        ));
        assert!(matches!(
            ServiceNames::new(&"x".repeat(201)),
            Err(ServiceError::InvalidName { .. })
        ));
    }

    #[test]
    fn names_hang_off_the_prefix() {
        let names = ServiceNames::new("test/42").unwrap();
        assert_eq!(names.frames, "test/42/frames");
        assert_eq!(names.decisions, "test/42/decisions");
    }
}
