//! The header every message starts with, and its check on receipt.

use core::fmt::Debug;

use iceoryx2::prelude::ZeroCopySend;
use thiserror::Error;

/// Version of the wire format of every message in this crate.
///
/// Bump it with every change of a message's meaning or layout (the layout tests pin the
/// layout, so a layout change fails a test until the golden values and this constant move
/// together). A receiver refuses a message of another version with
/// [`HeaderError::VersionMismatch`] instead of reading fields that mean something else.
pub const WIRE_VERSION: u32 = 3;

/// First word of every message: `"CMLB"` in memory (little-endian), so a zeroed or foreign
/// buffer is told apart from a message of another version.
pub const MAGIC: u32 = u32::from_le_bytes(*b"CMLB");

/// The type tag of a message: which struct the bytes after the header are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum MessageKind {
    CrankState = 1,
    ValveCommand = 2,
    ValveEvent = 3,
    EpochAck = 4,
    TraceBatch = 5,
    Health = 6,
    Ping = 7,
}

impl MessageKind {
    /// The tag as it is on the wire.
    pub const fn tag(self) -> u32 {
        self as u32
    }

    /// The kind of a wire tag, `None` for a tag this version does not know.
    pub const fn from_tag(tag: u32) -> Option<Self> {
        Some(match tag {
            1 => MessageKind::CrankState,
            2 => MessageKind::ValveCommand,
            3 => MessageKind::ValveEvent,
            4 => MessageKind::EpochAck,
            5 => MessageKind::TraceBatch,
            6 => MessageKind::Health,
            7 => MessageKind::Ping,
            _ => return None,
        })
    }

    /// The Rust name of the message struct.
    pub const fn name(self) -> &'static str {
        match self {
            MessageKind::CrankState => "CrankState",
            MessageKind::ValveCommand => "ValveCommand",
            MessageKind::ValveEvent => "ValveEvent",
            MessageKind::EpochAck => "EpochAck",
            MessageKind::TraceBatch => "TraceBatch",
            MessageKind::Health => "Health",
            MessageKind::Ping => "Ping",
        }
    }
}

/// The first 24 bytes of every message.
///
/// The sender fills it (see [`crate::Sender::send`]): whatever the caller put there is
/// overwritten, so a message is built with `..Default::default()` and never carries a stale
/// sequence number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("camless.Header")]
pub struct Header {
    /// [`MAGIC`].
    pub magic: u32,
    /// [`WIRE_VERSION`] of the sender.
    pub version: u32,
    /// [`MessageKind::tag`] of the message.
    pub kind: u32,
    /// Zero; keeps `seq` 8-byte aligned without implicit padding.
    pub reserved: u32,
    /// Per-stream sequence number, 1 for the first message a sender sends, +1 for each next.
    pub seq: u64,
}

impl Header {
    /// The header of a message of `kind` from this build, sequence 0 (not yet sent).
    pub const fn new(kind: MessageKind) -> Self {
        Self {
            magic: MAGIC,
            version: WIRE_VERSION,
            kind: kind.tag(),
            reserved: 0,
            seq: 0,
        }
    }
}

/// Why a received message was refused. The message is dropped; the stream goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum HeaderError {
    /// The first word is not [`MAGIC`]: not a camless message at all (or garbage).
    #[error("{message}: magic must be {expected:#010x} (\"CMLB\"), got {got:#010x}")]
    BadMagic {
        expected: u32,
        got: u32,
        message: &'static str,
    },
    /// The sender was built with another [`WIRE_VERSION`].
    #[error(
        "{message}: wire version must be {expected} (this build), got {got}: rebuild the sender and the receiver from the same camless-bus"
    )]
    VersionMismatch {
        expected: u32,
        got: u32,
        message: &'static str,
    },
    /// The message carries another type tag than the stream's type.
    #[error("{message}: type tag must be {expected}, got {got}")]
    WrongKind {
        expected: u32,
        got: u32,
        message: &'static str,
    },
}

/// Unnameable outside this crate: seals [`Message`].
pub(crate) mod sealed {
    pub trait Sealed {}
}

/// A message of the camless wire format.
///
/// Sealed: only the structs of [`crate::msg`] are messages, so every process that links this
/// crate agrees on the set of types (iceoryx2 matches a service's type by name, size and
/// alignment).
pub trait Message: sealed::Sealed + Copy + Debug + Send + ZeroCopySend + 'static {
    /// The type tag in the header.
    const KIND: MessageKind;
    /// The header.
    fn header(&self) -> &Header;
    /// The header, to stamp it.
    fn header_mut(&mut self) -> &mut Header;
}

macro_rules! message {
    ($ty:ident) => {
        impl crate::wire::sealed::Sealed for $ty {}
        impl crate::wire::Message for $ty {
            const KIND: crate::wire::MessageKind = crate::wire::MessageKind::$ty;
            fn header(&self) -> &crate::wire::Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut crate::wire::Header {
                &mut self.header
            }
        }
    };
}
pub(crate) use message;

/// Checks the header of a received message of type `T`: magic, version and type tag.
///
/// This is the second of two layers: iceoryx2 refuses to connect ports whose payload type
/// differs in name, size or alignment (so a changed layout fails at `open`, before any byte
/// is read); this check catches what has the same shape but another meaning (another
/// [`WIRE_VERSION`]) and bytes that were never a message.
pub fn check_header<T: Message>(msg: &T) -> Result<(), HeaderError> {
    let h = msg.header();
    let message = T::KIND.name();
    if h.magic != MAGIC {
        return Err(HeaderError::BadMagic {
            expected: MAGIC,
            got: h.magic,
            message,
        });
    }
    if h.version != WIRE_VERSION {
        return Err(HeaderError::VersionMismatch {
            expected: WIRE_VERSION,
            got: h.version,
            message,
        });
    }
    if h.kind != T::KIND.tag() {
        return Err(HeaderError::WrongKind {
            expected: T::KIND.tag(),
            got: h.kind,
            message,
        });
    }
    Ok(())
}

/// Fills the header of `msg` for sending as sequence `seq`.
pub(crate) fn stamp<T: Message>(msg: &mut T, seq: u64) {
    *msg.header_mut() = Header {
        seq,
        ..Header::new(T::KIND)
    };
}
