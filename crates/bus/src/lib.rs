//! The camless message bus: the wire messages between the crank-angle scheduler and the valve
//! controller processes, their service names, and the transport that carries them, iceoryx2
//! zero-copy shared memory ([`Iox2Transport`]) or an in-process twin ([`InProcHub`]) behind one
//! small trait ([`Transport`], [`Sender`], [`Receiver`]).
//!
//! This is the only crate that knows iceoryx2.
//!
//! # Data flow
//!
//! ```text
//!  scheduler --CrankState------------------> every valve      (camless/<engine>/crank)
//!  scheduler --ValveCommand----------------> one valve        (.../valve/<valve>/command)
//!  valve ------ValveEvent, EpochAck--------> scheduler, bridge (.../event, .../ack)
//!  valve ------TraceBatch, Health----------> bridge           (.../trace, .../health)
//! ```
//!
//! # Service names
//!
//! ```text
//! camless/<engine>/crank                     CrankState     reliable, all valves
//! camless/<engine>/valve/<valve>/command     ValveCommand   reliable
//! camless/<engine>/valve/<valve>/event       ValveEvent     reliable
//! camless/<engine>/valve/<valve>/ack         EpochAck       reliable
//! camless/<engine>/valve/<valve>/trace       TraceBatch     telemetry
//! camless/<engine>/valve/<valve>/health      Health         telemetry
//! camless/<engine>/scheduler/health          Health         telemetry
//! camless/<engine>/bench/<name>/ping|pong    Ping           latency runs
//! ```
//!
//! `<engine>` and `<valve>` are [`EngineId`] and [`ValveId`]: 1 to 32 characters of `a-z`,
//! `0-9`, `.`, `_`, `-`, starting with a letter or digit (`c1.in1`). Every name is one
//! publish-subscribe service (one per valve and stream, so each valve's buffers and limits are
//! its own) and one event service of the same name that wakes the receivers; `iox2 service
//! list` shows both. [`Stream`] builds the names, typed by their message, so a name and a type
//! cannot be mixed up.
//!
//! # Versions: two layers
//!
//! 1. iceoryx2 records each service's payload type name (`camless.ValveCommand`, set with
//!    `#[type_name]`, independent of module paths), size and alignment, and refuses to open a
//!    service with another: a changed layout fails at [`Transport::sender`] /
//!    [`Transport::receiver`] with [`OpenError::Incompatible`].
//! 2. Every message starts with a [`Header`] (magic, [`WIRE_VERSION`], type tag, sequence).
//!    Receivers check it ([`check_header`]) and refuse a message of another version with
//!    [`HeaderError::VersionMismatch`], which catches what has the same shape but another
//!    meaning. Bump [`WIRE_VERSION`] with every change of meaning; `tests/layout.rs` pins the
//!    layout so a change of shape fails a test.
//!
//! # Buffers and overflow
//!
//! No stream ever overwrites an unread message (`enable_safe_overflow(false)`); what a sender
//! does with a full receiver is its stream's [`Delivery`]:
//! - [`Delivery::Reliable`] (crank, command, event, ack): retry for up to
//!   [`BusConfig::send_timeout`] (100 ms), then fail with [`SendError::Full`]. Receive buffers
//!   hold [`BusConfig::buffer`] = 256 messages, over a hundred cycles of one valve's traffic.
//! - [`Delivery::Telemetry`] (trace, health): drop the message for that receiver at once and
//!   count it ([`Sender::dropped`]); buffers of 16. A slow dashboard never stalls a valve.
//!
//! Either way the receiver sees a loss as a sequence gap ([`GapCounter`]). No history: a
//! receiver gets what is sent after it exists. Limits: [`BusConfig::max_receivers`] = 4 per
//! valve stream, [`BusConfig::crank_receivers`] = 40 on the crank stream,
//! [`BusConfig::max_senders`] = 2 (one, plus a restarted process before the dead one is
//! cleaned up).
//!
//! # Start-up: receivers connect lazily
//!
//! iceoryx2 has no background thread: a receiver connects to a new sender only when it next
//! looks at its queue (`try_recv`, `recv_timeout`, [`Transport::wait`]). Until then the
//! sender's messages wait in the receiver's buffer, but once that is full iceoryx2 discards
//! for the unconnected receiver without waiting, and a sender that exits before the receiver
//! connected takes its messages with it. So:
//! - a new sender notifies at once, which wakes waiting receivers so they connect;
//! - a reliable send that reaches fewer receivers than the stream has fails with
//!   [`SendError::Undelivered`] instead of losing the message silently;
//! - the start-up contract: open receivers first, and send no more than
//!   [`BusConfig::buffer`] messages on a stream before its receivers have answered once (the
//!   valve answers the first command, the scheduler the valve's first health report); keep
//!   a sender alive until its last messages have been received.
//!
//! # Waiting
//!
//! [`WaitMode::WaitSet`] (default): receivers sleep on iceoryx2 events, alone
//! ([`Receiver::recv_timeout`]) or together in a WaitSet ([`Transport::wait`]), with a
//! timeout; no CPU while idle. [`WaitMode::Spin`]: busy polling, for latency runs.
//!
//! # Isolation and cleanup
//!
//! [`BusConfig::prefix`] becomes iceoryx2's `global.prefix`, the start of every file name in
//! /dev/shm and /tmp/iceoryx2: buses with different prefixes never meet ([`BusConfig::unique`]
//! for tests). [`cleanup_stale`] removes what killed processes left; [`leftover_files`] lists
//! what remains of a prefix.

mod cleanup;
mod inproc;
mod iox;
pub mod latency;
pub mod msg;
mod names;
mod seq;
mod transport;
mod wire;

pub use cleanup::{
    cleanup_stale, leftover_files, remove_domain, Cleanup, CleanupError, ICEORYX2_DIR, SHM_DIR,
};
pub use inproc::{InProcHub, InProcReceiver, InProcSender, InProcTransport};
pub use iox::{iceoryx2_config, Iox2Receiver, Iox2Sender, Iox2Transport};
pub use msg::{
    CrankState, EpochAck, FieldError, Health, HealthState, Ping, TraceBatch, TraceSample,
    TransitionKind, ValveCommand, ValveEvent,
};
pub use names::{Delivery, EngineId, Fanout, IdError, Stream, ValveId, MAX_ID_LEN, ROOT};
pub use seq::{GapCounter, SenderGaps, SeqCheck};
pub use transport::{
    BusConfig, ConfigError, CreateError, OpenError, Receiver, RecvError, SendError, Sender, Sent,
    Transport, WaitError, WaitMode, Wake, MAX_PREFIX_LEN,
};
pub use wire::{check_header, Header, HeaderError, Message, MessageKind, MAGIC, WIRE_VERSION};

/// Sets iceoryx2's own log level to errors only, unless `IOX2_LOG_LEVEL` says otherwise: its
/// warnings (no config file loaded, the defaults used) are expected here and would clutter every
/// process's output.
pub fn quiet_iceoryx2_logs() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}
