//! Identifiers and the service naming scheme (see the crate documentation).

use core::fmt;
use core::marker::PhantomData;

use thiserror::Error;

use crate::msg::{CrankState, EpochAck, Health, Ping, TraceBatch, ValveCommand, ValveEvent};
use crate::wire::Message;

/// Longest engine or valve id [characters].
pub const MAX_ID_LEN: usize = 32;

/// First segment of every service name.
pub const ROOT: &str = "camless";

const ID_EXPECTED: &str =
    "1 to 32 characters of a-z, 0-9, '.', '_' or '-', starting with a letter or digit";

/// An id that cannot be part of a service name.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{field} must be {expected}, got {value:?}: {problem}")]
pub struct IdError {
    /// Which id: `engine_id`, `valve_id`, `name`.
    pub field: &'static str,
    pub value: String,
    /// What exactly is wrong.
    pub problem: String,
    pub expected: &'static str,
}

fn validate(field: &'static str, value: &str) -> Result<(), IdError> {
    let err = |problem: String| IdError {
        field,
        value: value.to_owned(),
        problem,
        expected: ID_EXPECTED,
    };
    if value.is_empty() {
        return Err(err("it is empty".into()));
    }
    let len = value.chars().count();
    if len > MAX_ID_LEN {
        return Err(err(format!("it has {len} characters")));
    }
    for (i, c) in value.chars().enumerate() {
        let ok =
            c.is_ascii_lowercase() || c.is_ascii_digit() || (i > 0 && matches!(c, '.' | '_' | '-'));
        if !ok {
            return Err(err(format!(
                "character {c:?} at position {i} is not allowed"
            )));
        }
    }
    Ok(())
}

macro_rules! id_type {
    ($(#[$doc:meta])* $name:ident, $field:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub struct $name(String);

        impl $name {
            /// Validates `value` (see [`MAX_ID_LEN`] and the crate docs for the alphabet).
            pub fn new(value: &str) -> Result<Self, IdError> {
                validate($field, value)?;
                Ok(Self(value.to_owned()))
            }

            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl core::str::FromStr for $name {
            type Err = IdError;
            fn from_str(s: &str) -> Result<Self, IdError> {
                Self::new(s)
            }
        }
    };
}

id_type!(
    /// The id of one engine instance (one scheduler and its valves), e.g. `bench1`.
    EngineId,
    "engine_id"
);
id_type!(
    /// The id of one valve, as in the engine configuration, e.g. `c1.in1`, `c3.ex2`.
    ValveId,
    "valve_id"
);

/// How a sender treats a receiver whose buffer is full. Sender-local: the two sides of a
/// stream need not agree, and no stream ever overwrites unread messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Wait up to `BusConfig::send_timeout` for room, then fail the send with
    /// `SendError::Full`. For the control streams, where one lost message breaks a run.
    Reliable,
    /// Drop the message for the full receiver at once, count it in `Sender::dropped`, and
    /// deliver it to the others: a slow dashboard must never stall a valve's control loop. The
    /// receiver sees the loss as a sequence gap.
    Telemetry,
}

/// How many receivers a stream's service is sized for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fanout {
    /// A few: `BusConfig::max_receivers` (one valve's streams).
    Few,
    /// Every valve: `BusConfig::crank_receivers` (the crank stream).
    AllValves,
}

/// A typed stream: the service name of one message type. Its name is also the name of the
/// event service that wakes its receivers (iceoryx2 keeps services of different messaging
/// patterns apart, so they share the name).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stream<T> {
    name: String,
    delivery: Delivery,
    fanout: Fanout,
    _type: PhantomData<fn() -> T>,
}

impl<T: Message> Stream<T> {
    fn new(name: String, delivery: Delivery) -> Self {
        Self {
            name,
            delivery,
            fanout: Fanout::Few,
            _type: PhantomData,
        }
    }

    /// The service name, e.g. `camless/bench1/valve/c1.in1/command`.
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn delivery(&self) -> Delivery {
        self.delivery
    }

    pub fn fanout(&self) -> Fanout {
        self.fanout
    }

    /// The same stream with another sender-side [`Delivery`].
    pub fn with_delivery(mut self, delivery: Delivery) -> Self {
        self.delivery = delivery;
        self
    }
}

fn valve_name(engine: &EngineId, valve: &ValveId, leaf: &str) -> String {
    format!("{ROOT}/{engine}/valve/{valve}/{leaf}")
}

impl Stream<CrankState> {
    /// `camless/<engine>/crank`: scheduler to every valve (one service, N subscribers).
    pub fn crank(engine: &EngineId) -> Self {
        Self {
            fanout: Fanout::AllValves,
            ..Self::new(format!("{ROOT}/{engine}/crank"), Delivery::Reliable)
        }
    }
}

impl Stream<ValveCommand> {
    /// `camless/<engine>/valve/<valve>/command`: scheduler to one valve.
    pub fn command(engine: &EngineId, valve: &ValveId) -> Self {
        Self::new(valve_name(engine, valve, "command"), Delivery::Reliable)
    }
}

impl Stream<ValveEvent> {
    /// `camless/<engine>/valve/<valve>/event`: one valve to the scheduler and the bridge.
    pub fn event(engine: &EngineId, valve: &ValveId) -> Self {
        Self::new(valve_name(engine, valve, "event"), Delivery::Reliable)
    }
}

impl Stream<EpochAck> {
    /// `camless/<engine>/valve/<valve>/ack`: one valve's virtual-time acks to the scheduler.
    pub fn ack(engine: &EngineId, valve: &ValveId) -> Self {
        Self::new(valve_name(engine, valve, "ack"), Delivery::Reliable)
    }
}

impl Stream<TraceBatch> {
    /// `camless/<engine>/valve/<valve>/trace`: one valve's trace batches (telemetry).
    pub fn trace(engine: &EngineId, valve: &ValveId) -> Self {
        Self::new(valve_name(engine, valve, "trace"), Delivery::Telemetry)
    }
}

impl Stream<Health> {
    /// `camless/<engine>/valve/<valve>/health`: one valve's heartbeats (telemetry).
    pub fn health(engine: &EngineId, valve: &ValveId) -> Self {
        Self::new(valve_name(engine, valve, "health"), Delivery::Telemetry)
    }

    /// `camless/<engine>/scheduler/health`: the scheduler's heartbeats (telemetry).
    pub fn scheduler_health(engine: &EngineId) -> Self {
        Self::new(
            format!("{ROOT}/{engine}/scheduler/health"),
            Delivery::Telemetry,
        )
    }
}

impl Stream<Ping> {
    /// `camless/<engine>/bench/<name>/ping` and `.../pong`: the two directions of a latency
    /// measurement. `name` follows the id rules.
    pub fn ping_pair(engine: &EngineId, name: &str) -> Result<(Self, Self), IdError> {
        validate("name", name)?;
        let base = format!("{ROOT}/{engine}/bench/{name}");
        Ok((
            Self::new(format!("{base}/ping"), Delivery::Reliable),
            Self::new(format!("{base}/pong"), Delivery::Reliable),
        ))
    }
}
