//! The transport abstraction: what a scheduler or a valve controller needs from the bus.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use thiserror::Error;

use crate::names::Stream;
use crate::seq::GapCounter;
use crate::wire::{check_header, HeaderError, Message};

/// How a receiving endpoint waits for messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitMode {
    /// Sleep in the kernel until a sender's notification (iceoryx2 event + WaitSet), or the
    /// timeout: no CPU while idle, a few microseconds of wake-up latency. The default; 16
    /// processes share 2 cores.
    WaitSet,
    /// Poll the receive queues in a busy loop: lowest latency, one core burnt per waiting
    /// endpoint. Opt-in, for latency runs on pinned cores.
    Spin,
}

/// Settings shared by every process of one engine (the launcher hands the same one to all):
/// services are created by whoever comes first, and the others open them with the same
/// requirements.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusConfig {
    /// iceoryx2 `global.prefix`: the start of the name of every file the bus creates in
    /// /dev/shm and /tmp/iceoryx2. Endpoints with different prefixes never see each other
    /// (tests use [`BusConfig::unique`]). The default `iox2_` is iceoryx2's own, so the stock
    /// `iox2 service list` and `iox2 node list` show the bus.
    pub prefix: String,
    pub wait_mode: WaitMode,
    /// Receive buffer of each receiver of a reliable stream [messages]. 256 holds more than a
    /// hundred cycles of one valve's events, so a scheduler or bridge that falls behind for a
    /// while loses nothing.
    pub buffer: usize,
    /// Receive buffer of each receiver of a telemetry stream [messages]: a dashboard that
    /// falls further behind loses batches (counted), it does not hold the valve up.
    pub telemetry_buffer: usize,
    /// Receivers of one valve's streams (scheduler, bridge, recorder, a spare).
    pub max_receivers: usize,
    /// Receivers of the crank stream: every valve plus bridge and spares (a V8 with four
    /// valves per cylinder has 32 valves).
    pub crank_receivers: usize,
    /// Senders of one stream: one, plus one for a restarted process while the dead one is not
    /// yet cleaned up.
    pub max_senders: usize,
    /// How long a reliable send waits for a full receiver before it fails.
    pub send_timeout: Duration,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            prefix: "iox2_".to_owned(),
            wait_mode: WaitMode::WaitSet,
            buffer: 256,
            telemetry_buffer: 16,
            max_receivers: 4,
            crank_receivers: 40,
            max_senders: 2,
            send_timeout: Duration::from_millis(100),
        }
    }
}

/// Longest [`BusConfig::prefix`] [characters].
pub const MAX_PREFIX_LEN: usize = 64;

/// A [`BusConfig`] value out of range.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{field} must be {expected}, got {value}")]
pub struct ConfigError {
    pub field: &'static str,
    pub value: String,
    pub expected: &'static str,
}

impl BusConfig {
    /// The default configuration with a prefix no other process uses (process id, a counter
    /// and the clock), for tests that must never meet each other.
    pub fn unique(tag: &str) -> Self {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let tag: String = tag
            .chars()
            .filter(|c| c.is_ascii_alphanumeric())
            .take(16)
            .collect();
        Self {
            prefix: format!("cmlb{}x{n}x{nanos}{tag}_", std::process::id()),
            ..Self::default()
        }
    }

    /// The same configuration in another wait mode.
    pub fn with_wait_mode(mut self, mode: WaitMode) -> Self {
        self.wait_mode = mode;
        self
    }

    /// Checks every field; the error names the field, the value and what is expected.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let p = &self.prefix;
        let prefix_ok = !p.is_empty()
            && p.chars().count() <= MAX_PREFIX_LEN
            && p.chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
            && !p.starts_with('.');
        if !prefix_ok {
            return Err(ConfigError {
                field: "prefix",
                value: format!("{p:?}"),
                expected:
                    "1 to 64 characters of A-Z, a-z, 0-9, '_', '-', '.', not starting with '.'",
            });
        }
        let counts = [
            ("buffer", self.buffer),
            ("telemetry_buffer", self.telemetry_buffer),
            ("max_receivers", self.max_receivers),
            ("crank_receivers", self.crank_receivers),
            ("max_senders", self.max_senders),
        ];
        for (field, value) in counts {
            if !(1..=4096).contains(&value) {
                return Err(ConfigError {
                    field,
                    value: value.to_string(),
                    expected: "1 to 4096",
                });
            }
        }
        if self.send_timeout > Duration::from_secs(60) {
            return Err(ConfigError {
                field: "send_timeout",
                value: format!("{:?}", self.send_timeout),
                expected: "at most 60 s",
            });
        }
        Ok(())
    }
}

/// Why [`Transport::wait`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// A receiver of this endpoint may have messages: drain them with `try_recv`.
    Ready,
    /// The timeout passed without a message.
    Timeout,
    /// SIGTERM or SIGINT arrived while waiting: shut down.
    Terminate,
}

/// A successful send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sent {
    /// The sequence number the message was stamped with.
    pub seq: u64,
    /// Receivers it was delivered to (0 when nobody listens yet: no error, but a reliable
    /// stream's caller usually waits for its receivers before it starts).
    pub receivers: usize,
}

/// Failure to create an endpoint.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CreateError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("node name must be 1 to 128 characters, got {name:?}: {detail}")]
    NodeName { name: String, detail: String },
    #[error("cannot create the iceoryx2 node {name:?} with prefix {prefix:?}: {detail}")]
    Node {
        name: String,
        prefix: String,
        detail: String,
    },
    #[error("cannot create the WaitSet: {detail}")]
    WaitSet { detail: String },
}

/// Failure to open a stream's sender or receiver.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum OpenError {
    /// The service exists with another message type (name, size or alignment) or with
    /// settings this endpoint cannot use: a build of another camless-bus, or another
    /// `BusConfig`.
    #[error("stream {stream}: the existing service is incompatible with this build or configuration: {detail}")]
    Incompatible { stream: String, detail: String },
    #[error("stream {stream}: cannot open or create the service: {detail}")]
    Service { stream: String, detail: String },
    #[error("stream {stream}: cannot create the port: {detail}")]
    Port { stream: String, detail: String },
}

/// Failure to send.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SendError {
    /// A receiver of a reliable stream had no room for `waited`; the others got the message.
    #[error("stream {stream}: a receiver's buffer stayed full for {waited:?}; message {seq} not delivered to it")]
    Full {
        stream: String,
        seq: u64,
        waited: Duration,
    },
    /// Delivered to fewer receivers than the stream has: one had a full buffer and had not
    /// yet connected to this sender (iceoryx2 connects a receiver lazily, when it next looks at
    /// its queue, and does not wait for one that has not). Reliable streams only; see the
    /// start-up contract in the crate documentation.
    #[error("stream {stream}: message {seq} reached {delivered} of {receivers} receivers (a receiver had not connected and its buffer was full)")]
    Undelivered {
        stream: String,
        seq: u64,
        delivered: usize,
        receivers: usize,
    },
    #[error("stream {stream}: send failed: {detail}")]
    Transport { stream: String, detail: String },
}

/// Failure to receive. A refused message is consumed; the next call goes on with the stream.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum RecvError {
    #[error("stream {stream}: message refused: {error}")]
    Header {
        stream: String,
        #[source]
        error: HeaderError,
    },
    #[error("stream {stream}: receive failed: {detail}")]
    Transport { stream: String, detail: String },
}

/// Failure to wait.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("wait failed: {detail}")]
pub struct WaitError {
    pub detail: String,
}

/// The sending half of one stream. One sender per stream: it owns the sequence.
pub trait Sender<T: Message> {
    /// Stamps the header (magic, [`crate::WIRE_VERSION`], type tag, the next sequence number)
    /// and delivers a copy to every connected receiver, then wakes them.
    fn send(&mut self, msg: T) -> Result<Sent, SendError>;
    /// Sequence number of the last message sent (0 before the first).
    fn last_seq(&self) -> u64;
    /// Messages dropped for a full receiver ([`crate::Delivery::Telemetry`] streams).
    fn dropped(&self) -> u64;
    /// Receivers the stream has now (connected or not yet).
    fn receivers(&self) -> usize;
    /// The stream's service name.
    fn stream(&self) -> &str;
}

/// The receiving half of one stream, with its [`GapCounter`].
pub trait Receiver<T: Message> {
    /// The oldest unread message, `None` if there is none. Checks the header (a refused
    /// message is an error and is gone) and counts the sequence.
    fn try_recv(&mut self) -> Result<Option<T>, RecvError>;
    /// As `try_recv`, waiting up to `timeout` for a message (in the configured
    /// [`WaitMode`]).
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<T>, RecvError>;
    /// Losses and reorderings seen so far.
    fn gaps(&self) -> &GapCounter;
    /// The stream's service name.
    fn stream(&self) -> &str;
}

/// One process's (or thread's) attachment to the bus: it opens streams and waits for any of
/// its receivers.
pub trait Transport {
    type Tx<T: Message>: Sender<T>;
    type Rx<T: Message>: Receiver<T>;

    /// Opens (or creates) the stream's service and a sender on it.
    fn sender<T: Message>(&self, stream: &Stream<T>) -> Result<Self::Tx<T>, OpenError>;

    /// Opens (or creates) the stream's service and a receiver on it. A receiver gets only
    /// what is sent after it exists (no history): open receivers before senders start.
    fn receiver<T: Message>(&self, stream: &Stream<T>) -> Result<Self::Rx<T>, OpenError>;

    /// Blocks until any receiver opened from this endpoint may have a message, `timeout`
    /// passes, or a termination is requested. Returns at once if one already has one.
    fn wait(&self, timeout: Duration) -> Result<Wake, WaitError>;
}

/// The receive-side check common to all transports: header, then sequence.
pub(crate) fn accept<T: Message>(
    stream: &str,
    gaps: &mut GapCounter,
    msg: T,
) -> Result<T, RecvError> {
    check_header(&msg).map_err(|error| RecvError::Header {
        stream: stream.to_owned(),
        error,
    })?;
    gaps.observe(msg.header().seq);
    Ok(msg)
}

/// `now + timeout`, saturating far in the future.
pub(crate) fn deadline(timeout: Duration) -> std::time::Instant {
    let now = std::time::Instant::now();
    now.checked_add(timeout)
        .unwrap_or_else(|| now + Duration::from_secs(86_400 * 365))
}
