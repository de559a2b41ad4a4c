//! The iceoryx2 transport: zero-copy shared memory between processes.
//!
//! A stream is a publish-subscribe service plus an event service of the same name. The sender
//! publishes, then notifies; a receiver in [`WaitMode::WaitSet`] mode owns a listener and
//! sleeps on it (alone in `recv_timeout`, or with the endpoint's other receivers in a WaitSet in
//! [`Transport::wait`]). A notification to a listener that has not consumed the previous one
//! costs the sender no system call, and a notifier without listeners (spin-mode receivers)
//! costs nothing, so the two modes mix freely.
//!
//! iceoryx2 `ipc::Service` ports are not `Send`: create an endpoint on the thread that uses
//! it.

use std::cell::RefCell;
use std::rc::{Rc, Weak};
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::waitset::WaitSetRunResult;

use crate::inproc::sizes;
use crate::names::{Delivery, Stream};
use crate::seq::GapCounter;
use crate::transport::{
    accept, deadline, BusConfig, ConfigError, CreateError, OpenError, Receiver, RecvError,
    SendError, Sender, Sent, Transport, WaitError, WaitMode, Wake,
};
use crate::wire::{stamp, Message};

type Ipc = ipc::Service;

/// The iceoryx2 configuration of a bus: defaults, with `global.prefix` from `config`.
///
/// The bus's own settings are explicit in [`BusConfig`]; an iceoryx2 config file is not
/// read, so every process of an engine builds the same configuration.
pub fn iceoryx2_config(config: &BusConfig) -> Result<Config, ConfigError> {
    config.validate()?;
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(config.prefix.as_bytes()).map_err(|e| ConfigError {
        field: "prefix",
        value: format!("{:?} ({e:?})", config.prefix),
        expected: "a valid file name",
    })?;
    Ok(cfg)
}

/// What [`Transport::wait`] needs from a receiver of any message type.
trait Watch {
    fn has_samples(&self) -> Result<bool, String>;
    fn listener(&self) -> Option<&Listener<Ipc>>;
}

struct RxPorts<T: Message> {
    subscriber: Subscriber<Ipc, T, ()>,
    listener: Option<Listener<Ipc>>,
    // The ports keep their services alive; the factories are held for the static config.
    _pubsub: PubSubFactory<Ipc, T, ()>,
    _event: EventFactory<Ipc>,
}

impl<T: Message> Watch for RxPorts<T> {
    fn has_samples(&self) -> Result<bool, String> {
        self.subscriber.has_samples().map_err(|e| format!("{e:?}"))
    }

    fn listener(&self) -> Option<&Listener<Ipc>> {
        self.listener.as_ref()
    }
}

/// An iceoryx2 node: one process's (or thread's) attachment to the bus.
pub struct Iox2Transport {
    config: BusConfig,
    node: Node<Ipc>,
    waitset: WaitSet<Ipc>,
    watched: RefCell<Vec<Weak<dyn Watch>>>,
}

impl core::fmt::Debug for Iox2Transport {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Iox2Transport")
            .field("prefix", &self.config.prefix)
            .field("node", &self.node.name().as_str())
            .field("wait_mode", &self.config.wait_mode)
            .finish_non_exhaustive()
    }
}

impl Iox2Transport {
    /// Creates the node `node_name` (shown by `iox2 node list`, e.g. `scheduler`,
    /// `valve c1.in1`) under `config.prefix`.
    pub fn new(config: &BusConfig, node_name: &str) -> Result<Self, CreateError> {
        let cfg = iceoryx2_config(config)?;
        let name = NodeName::new(node_name).map_err(|e| CreateError::NodeName {
            name: node_name.to_owned(),
            detail: format!("{e:?}"),
        })?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&cfg)
            .create::<Ipc>()
            .map_err(|e| CreateError::Node {
                name: node_name.to_owned(),
                prefix: config.prefix.clone(),
                detail: format!("{e:?}"),
            })?;
        let waitset = WaitSetBuilder::new()
            .create::<Ipc>()
            .map_err(|e| CreateError::WaitSet {
                detail: format!("{e:?}"),
            })?;
        Ok(Self {
            config: config.clone(),
            node,
            waitset,
            watched: RefCell::default(),
        })
    }

    pub fn config(&self) -> &BusConfig {
        &self.config
    }

    fn service_name<T: Message>(stream: &Stream<T>) -> Result<ServiceName, OpenError> {
        ServiceName::new(stream.name()).map_err(|e| OpenError::Service {
            stream: stream.name().to_owned(),
            detail: format!("invalid service name ({e:?})"),
        })
    }

    fn nodes(&self, receivers: usize) -> usize {
        receivers + self.config.max_senders + 2
    }

    fn pubsub<T: Message>(
        &self,
        stream: &Stream<T>,
    ) -> Result<PubSubFactory<Ipc, T, ()>, OpenError> {
        let (buffer, receivers) = sizes(&self.config, stream);
        self.node
            .service_builder(&Self::service_name(stream)?)
            .publish_subscribe::<T>()
            // No overwrite: a full receiver is handled by the sender's `Delivery`.
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(buffer)
            .history_size(0)
            .max_subscribers(receivers)
            .max_publishers(self.config.max_senders)
            .max_nodes(self.nodes(receivers))
            .open_or_create()
            .map_err(|e| pubsub_error(stream.name(), e))
    }

    fn event<T: Message>(&self, stream: &Stream<T>) -> Result<EventFactory<Ipc>, OpenError> {
        let (_, receivers) = sizes(&self.config, stream);
        self.node
            .service_builder(&Self::service_name(stream)?)
            .event()
            .max_listeners(receivers)
            .max_notifiers(self.config.max_senders)
            .max_nodes(self.nodes(receivers))
            .open_or_create()
            .map_err(|e| event_error(stream.name(), e))
    }

    fn live(&self) -> Vec<Rc<dyn Watch>> {
        let mut watched = self.watched.borrow_mut();
        watched.retain(|w| w.strong_count() > 0);
        watched.iter().filter_map(Weak::upgrade).collect()
    }
}

fn pubsub_error(stream: &str, e: PublishSubscribeOpenOrCreateError) -> OpenError {
    use PublishSubscribeOpenError as E;
    let incompatible = matches!(
        e,
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            E::IncompatibleTypes
                | E::IncompatibleMessagingPattern
                | E::IncompatibleAttributes
                | E::IncompatibleOverflowBehavior
                | E::DoesNotSupportRequestedMinBufferSize
                | E::DoesNotSupportRequestedMinHistorySize
                | E::DoesNotSupportRequestedMinSubscriberBorrowedSamples
                | E::DoesNotSupportRequestedAmountOfPublishers
                | E::DoesNotSupportRequestedAmountOfSubscribers
                | E::DoesNotSupportRequestedAmountOfNodes
                | E::VersionMismatch
        )
    );
    let (stream, detail) = (stream.to_owned(), format!("{e:?}"));
    if incompatible {
        OpenError::Incompatible { stream, detail }
    } else {
        OpenError::Service { stream, detail }
    }
}

fn event_error(stream: &str, e: EventOpenOrCreateError) -> OpenError {
    use EventOpenError as E;
    let incompatible = matches!(
        e,
        EventOpenOrCreateError::EventOpenError(
            E::IncompatibleMessagingPattern
                | E::IncompatibleAttributes
                | E::IncompatibleDeadline
                | E::IncompatibleNotifierCreatedEvent
                | E::IncompatibleNotifierDroppedEvent
                | E::IncompatibleNotifierDeadEvent
                | E::DoesNotSupportRequestedAmountOfNotifiers
                | E::DoesNotSupportRequestedAmountOfListeners
                | E::DoesNotSupportRequestedMaxEventId
                | E::DoesNotSupportRequestedAmountOfNodes
        )
    );
    let (stream, detail) = (stream.to_owned(), format!("event service: {e:?}"));
    if incompatible {
        OpenError::Incompatible { stream, detail }
    } else {
        OpenError::Service { stream, detail }
    }
}

fn port_error(stream: &str, what: &str, e: impl core::fmt::Debug) -> OpenError {
    OpenError::Port {
        stream: stream.to_owned(),
        detail: format!("{what}: {e:?}"),
    }
}

impl Transport for Iox2Transport {
    type Tx<T: Message> = Iox2Sender<T>;
    type Rx<T: Message> = Iox2Receiver<T>;

    fn sender<T: Message>(&self, stream: &Stream<T>) -> Result<Iox2Sender<T>, OpenError> {
        let pubsub = self.pubsub(stream)?;
        let event = self.event(stream)?;
        let builder = pubsub
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData);
        let builder = match stream.delivery() {
            Delivery::Reliable => {
                // Retry (iceoryx2 spins, yields, then sleeps between tries) until the
                // receiver makes room or the timeout passes; then fail the send.
                let timeout = self.config.send_timeout;
                builder.set_backpressure_handler(move |info: &BackpressureInfo| {
                    if info.elapsed_time < timeout {
                        BackpressureAction::Retry
                    } else {
                        BackpressureAction::DiscardDataAndFail
                    }
                })
            }
            // Discarded at once; counted in `send` from the delivery count, which also
            // covers receivers that have not connected yet (iceoryx2 calls no handler for
            // those).
            Delivery::Telemetry => builder,
        };
        let publisher = builder
            .create()
            .map_err(|e| port_error(stream.name(), "publisher", e))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|e| port_error(stream.name(), "notifier", e))?;
        // Wake the waiting receivers so they connect to this sender now (iceoryx2 connects
        // a receiver to a new sender only when the receiver next looks at its queue).
        notifier
            .notify()
            .map_err(|e| port_error(stream.name(), "notify", e))?;
        Ok(Iox2Sender {
            publisher,
            notifier,
            pubsub,
            _event: event,
            stream: stream.name().to_owned(),
            delivery: stream.delivery(),
            send_timeout: self.config.send_timeout,
            seq: 0,
            dropped: 0,
        })
    }

    fn receiver<T: Message>(&self, stream: &Stream<T>) -> Result<Iox2Receiver<T>, OpenError> {
        let pubsub = self.pubsub(stream)?;
        let event = self.event(stream)?;
        let subscriber = pubsub
            .subscriber_builder()
            .create()
            .map_err(|e| port_error(stream.name(), "subscriber", e))?;
        let listener = match self.config.wait_mode {
            WaitMode::WaitSet => Some(
                event
                    .listener_builder()
                    .create()
                    .map_err(|e| port_error(stream.name(), "listener", e))?,
            ),
            WaitMode::Spin => None,
        };
        let ports = Rc::new(RxPorts {
            subscriber,
            listener,
            _pubsub: pubsub,
            _event: event,
        });
        let watch: Rc<dyn Watch> = ports.clone();
        self.watched.borrow_mut().push(Rc::downgrade(&watch));
        Ok(Iox2Receiver {
            ports,
            stream: stream.name().to_owned(),
            gaps: GapCounter::new(),
        })
    }

    fn wait(&self, timeout: Duration) -> Result<Wake, WaitError> {
        let err = |detail: String| WaitError { detail };
        let live = self.live();
        let any_samples = |live: &[Rc<dyn Watch>]| -> Result<bool, WaitError> {
            for w in live {
                if w.has_samples().map_err(err)? {
                    return Ok(true);
                }
            }
            Ok(false)
        };
        if any_samples(&live)? {
            return Ok(Wake::Ready);
        }
        if live.is_empty() {
            std::thread::sleep(timeout);
            return Ok(Wake::Timeout);
        }
        match self.config.wait_mode {
            WaitMode::Spin => {
                let until = deadline(timeout);
                loop {
                    if any_samples(&live)? {
                        return Ok(Wake::Ready);
                    }
                    if Instant::now() >= until {
                        return Ok(Wake::Timeout);
                    }
                    std::hint::spin_loop();
                }
            }
            WaitMode::WaitSet => {
                // Consume the pending notifications, then look again: a message sent after
                // this look notifies anew, so the wait below cannot miss it.
                for l in live.iter().filter_map(|w| w.listener()) {
                    l.try_wait(|_| {})
                        .map_err(|e| err(format!("listener: {e:?}")))?;
                }
                if any_samples(&live)? {
                    return Ok(Wake::Ready);
                }
                // Attached per call: a guard borrows its listener, which the receivers own.
                let guards = live
                    .iter()
                    .filter_map(|w| w.listener())
                    .map(|l| self.waitset.attach_notification(l))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| err(format!("WaitSet attach: {e:?}")))?;
                let mut fired = false;
                let result = self
                    .waitset
                    .wait_and_process_once_with_timeout(
                        |_| {
                            fired = true;
                            CallbackProgression::Stop
                        },
                        timeout,
                    )
                    .map_err(|e| err(format!("WaitSet: {e:?}")))?;
                drop(guards);
                Ok(match result {
                    WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => {
                        Wake::Terminate
                    }
                    _ if fired => Wake::Ready,
                    _ => Wake::Timeout,
                })
            }
        }
    }
}

/// Sender of an iceoryx2 stream.
pub struct Iox2Sender<T: Message> {
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    pubsub: PubSubFactory<Ipc, T, ()>,
    _event: EventFactory<Ipc>,
    stream: String,
    delivery: Delivery,
    send_timeout: Duration,
    seq: u64,
    dropped: u64,
}

impl<T: Message> core::fmt::Debug for Iox2Sender<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Iox2Sender")
            .field("stream", &self.stream)
            .field("seq", &self.seq)
            .finish_non_exhaustive()
    }
}

impl<T: Message> Iox2Sender<T> {
    fn subscribers(&self) -> usize {
        self.pubsub.dynamic_config().number_of_subscribers()
    }
}

impl<T: Message> Sender<T> for Iox2Sender<T> {
    fn send(&mut self, mut msg: T) -> Result<Sent, SendError> {
        self.seq += 1;
        stamp(&mut msg, self.seq);
        // Receivers before and after the send: the smaller count is immune to one joining
        // (not yet connected) or leaving (already gone) during the send.
        let before = self.subscribers();
        let sent = self.publisher.send_copy(msg);
        let expected = before.min(self.subscribers());
        // Notify even after a partial failure: the receivers that got it should wake.
        let notified = self.notifier.notify();
        let delivered = match sent {
            Ok(n) => n,
            Err(iceoryx2::port::SendError::UnableToDeliver) => {
                return Err(SendError::Full {
                    stream: self.stream.clone(),
                    seq: self.seq,
                    waited: self.send_timeout,
                })
            }
            Err(e) => {
                return Err(SendError::Transport {
                    stream: self.stream.clone(),
                    detail: format!("{e:?}"),
                })
            }
        };
        notified.map_err(|e| SendError::Transport {
            stream: self.stream.clone(),
            detail: format!("notify: {e:?}"),
        })?;
        if delivered < expected {
            // A full receiver that had not connected yet: iceoryx2 discards for it without
            // waiting (it cannot tell a slow receiver from one that is not there).
            match self.delivery {
                Delivery::Telemetry => self.dropped += (expected - delivered) as u64,
                Delivery::Reliable => {
                    return Err(SendError::Undelivered {
                        stream: self.stream.clone(),
                        seq: self.seq,
                        delivered,
                        receivers: expected,
                    })
                }
            }
        }
        Ok(Sent {
            seq: self.seq,
            receivers: delivered,
        })
    }

    fn last_seq(&self) -> u64 {
        self.seq
    }

    fn dropped(&self) -> u64 {
        self.dropped
    }

    fn receivers(&self) -> usize {
        self.subscribers()
    }

    fn stream(&self) -> &str {
        &self.stream
    }
}

/// Receiver of an iceoryx2 stream.
pub struct Iox2Receiver<T: Message> {
    ports: Rc<RxPorts<T>>,
    stream: String,
    gaps: GapCounter,
}

impl<T: Message> core::fmt::Debug for Iox2Receiver<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Iox2Receiver")
            .field("stream", &self.stream)
            .field("gaps", &self.gaps)
            .finish_non_exhaustive()
    }
}

impl<T: Message> Iox2Receiver<T> {
    fn transport_error(&self, detail: String) -> RecvError {
        RecvError::Transport {
            stream: self.stream.clone(),
            detail,
        }
    }
}

impl<T: Message> Receiver<T> for Iox2Receiver<T> {
    fn try_recv(&mut self) -> Result<Option<T>, RecvError> {
        let sample = self
            .ports
            .subscriber
            .receive()
            .map_err(|e| self.transport_error(format!("{e:?}")))?;
        match sample {
            // Copied out at once: the chunk goes back to the sender's pool.
            Some(sample) => accept(&self.stream, &mut self.gaps, *sample.payload()).map(Some),
            None => Ok(None),
        }
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<T>, RecvError> {
        let until = deadline(timeout);
        loop {
            if let Some(msg) = self.try_recv()? {
                return Ok(Some(msg));
            }
            let now = Instant::now();
            let ports = Rc::clone(&self.ports);
            match ports.listener.as_ref() {
                None => {
                    if now >= until {
                        return Ok(None);
                    }
                    std::hint::spin_loop();
                }
                Some(listener) => {
                    // Consume stale notifications, look again, then sleep (see `wait`).
                    listener
                        .try_wait(|_| {})
                        .map_err(|e| self.transport_error(format!("listener: {e:?}")))?;
                    if let Some(msg) = self.try_recv()? {
                        return Ok(Some(msg));
                    }
                    if now >= until {
                        return Ok(None);
                    }
                    listener
                        .timed_wait(|_| {}, until - now)
                        .map_err(|e| self.transport_error(format!("listener: {e:?}")))?;
                }
            }
        }
    }

    fn gaps(&self) -> &GapCounter {
        &self.gaps
    }

    fn stream(&self) -> &str {
        &self.stream
    }
}
