//! The messages between the crank-angle scheduler and the valve controllers.
//!
//! Every struct is `#[repr(C)]`, `Copy`, made of fixed-size numbers only (no pointers, no
//! `bool`, no Rust enums: a byte another build wrote must never be an invalid value), and
//! laid out without implicit padding (explicit `reserved` fields, always zero), so the bytes
//! on the wire are fully determined by the fields. `tests/layout.rs` pins every size, alignment
//! and offset.
//!
//! Conventions: angles are engine crank degrees, unwrapped (720 per cycle, counted from the
//! firing TDC of cylinder 1 at t = 0, as `camless-engine`); times are engine time in seconds as
//! `f64`, the type the engine and the controllers compute in, so a value crosses the bus bit for
//! bit (a conversion to integer nanoseconds would round, and the in-process and multi-process
//! runs would no longer give identical results). Optional values are a field plus a validity bit,
//! never NaN; absent values are written as 0.0.

use iceoryx2::prelude::ZeroCopySend;
use thiserror::Error;

use crate::wire::{message, Header, MessageKind};

/// A field of a received message holds a value this version does not define.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error("{message}.{field} must be {expected}, got {got}")]
pub struct FieldError {
    pub message: &'static str,
    pub field: &'static str,
    pub got: u64,
    pub expected: &'static str,
}

/// Where the crank is, published by the scheduler; in virtual time also the grant of the next
/// epoch.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("camless.CrankState")]
pub struct CrankState {
    pub header: Header,
    /// Engine time [s].
    pub time_s: f64,
    /// Engine crank angle, unwrapped [deg].
    pub angle_deg: f64,
    /// Engine speed [rpm].
    pub rpm: f64,
    /// Virtual time only ([`CrankState::VIRTUAL`] set): every valve may advance its simulation
    /// up to this engine time [s] and then acknowledges it with an [`EpochAck`]; the scheduler
    /// grants the next epoch only when every valve has acknowledged this one.
    pub granted_until_s: f64,
    /// Cycle counter, `floor(angle_deg / 720)`.
    pub cycle: i64,
    /// [`CrankState::VIRTUAL`], [`CrankState::STOP`].
    pub flags: u32,
    pub reserved: u32,
}

impl CrankState {
    /// The run is in virtual time: `granted_until_s` is an epoch grant to acknowledge. Without
    /// it the valves follow the wall clock and `granted_until_s` is unused.
    pub const VIRTUAL: u32 = 1 << 0;
    /// The scheduler is shutting down: finish the current transition and stop.
    pub const STOP: u32 = 1 << 1;

    /// The grant of a virtual-time epoch, `None` in real time.
    pub fn grant_s(&self) -> Option<f64> {
        (self.flags & Self::VIRTUAL != 0).then_some(self.granted_until_s)
    }

    pub fn is_stop(&self) -> bool {
        self.flags & Self::STOP != 0
    }
}

impl Default for CrankState {
    fn default() -> Self {
        Self {
            header: Header::new(MessageKind::CrankState),
            time_s: 0.0,
            angle_deg: 0.0,
            rpm: 0.0,
            granted_until_s: 0.0,
            cycle: 0,
            flags: 0,
            reserved: 0,
        }
    }
}
message!(CrankState);

/// One valve's targets for one cycle, issued by the scheduler a lookahead ahead.
///
/// The exhaust blowdown is described by two numbers so the valve side needs no engine model:
/// the gas force against the opening when the valve leaves its seat, `gas_force_n`, and the
/// time constant `gas_tau_s` of its exponential decay at full lift (the decay rate scales with
/// the lift fraction, as in `camless-engine`'s `Blowdown`; that model only ever uses the
/// product pressure x area, so `Blowdown { delta_p_pa: gas_force_n, head_area_m2: 1.0, tau_s:
/// gas_tau_s }` rebuilds it bit for bit).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("camless.ValveCommand")]
pub struct ValveCommand {
    pub header: Header,
    pub cycle: u64,
    /// Engine crank angle at which the scheduler issued the command [deg].
    pub issue_deg: f64,
    /// Engine crank angle at which the valve is to leave the closed seat [deg].
    pub open_deg: f64,
    /// Engine crank angle at which the valve is to land on the closed seat [deg].
    pub close_deg: f64,
    /// Firing TDC of the valve's cylinder in this cycle [engine crank deg].
    pub tdc_deg: f64,
    /// Gas force against the opening at its start [N]; valid with [`ValveCommand::GAS`].
    pub gas_force_n: f64,
    /// Blowdown time constant at full lift [s]; valid with [`ValveCommand::GAS`].
    pub gas_tau_s: f64,
    /// Index of the valve in the engine configuration's valve list.
    pub valve_index: u32,
    /// [`ValveCommand::SKIPPED`], [`ValveCommand::DEACTIVATED`], [`ValveCommand::DEGRADED`],
    /// [`ValveCommand::CLEARANCE`], [`ValveCommand::GAS`].
    pub flags: u32,
}

impl ValveCommand {
    /// Not flown this cycle (infeasible and skipped, or no room): stay closed.
    pub const SKIPPED: u32 = 1 << 0;
    /// The cylinder is deactivated this cycle: stay closed.
    pub const DEACTIVATED: u32 = 1 << 1;
    /// Infeasible as requested; these angles are the degraded event.
    pub const DEGRADED: u32 = 1 << 2;
    /// The clearance check flagged the event (valve open into the piston's path).
    pub const CLEARANCE: u32 = 1 << 3;
    /// An exhaust event against blowdown: `gas_force_n` and `gas_tau_s` are valid.
    pub const GAS: u32 = 1 << 4;

    /// The valve flies this event (neither skipped nor deactivated).
    pub fn flies(&self) -> bool {
        self.flags & (Self::SKIPPED | Self::DEACTIVATED) == 0
    }

    /// `(gas_force_n, gas_tau_s)` of an exhaust event, `None` without gas.
    pub fn gas(&self) -> Option<(f64, f64)> {
        (self.flags & Self::GAS != 0).then_some((self.gas_force_n, self.gas_tau_s))
    }
}

impl Default for ValveCommand {
    fn default() -> Self {
        Self {
            header: Header::new(MessageKind::ValveCommand),
            cycle: 0,
            issue_deg: 0.0,
            open_deg: 0.0,
            close_deg: 0.0,
            tdc_deg: 0.0,
            gas_force_n: 0.0,
            gas_tau_s: 0.0,
            valve_index: 0,
            flags: 0,
        }
    }
}
message!(ValveCommand);

/// Direction of a transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum TransitionKind {
    /// Leaving the closed seat for the open one.
    Open = 1,
    /// Landing on the closed seat.
    Close = 2,
}

/// One transition of one valve, reported by the valve controller when it is measured.
///
/// Optional figures are valid only with their bit in `valid`; use the getters, which return
/// `Option`, and the setters, which keep value and bit together.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("camless.ValveEvent")]
pub struct ValveEvent {
    pub header: Header,
    pub cycle: u64,
    /// Target engine crank angle of the edge [deg].
    pub target_deg: f64,
    /// Engine time of the command, at the controller sample [s].
    pub command_s: f64,
    /// Engine crank angle of the command [deg].
    pub command_deg: f64,
    /// Where the valve left its start seat [deg]; [`ValveEvent::HAS_DEPART`].
    pub depart_deg: f64,
    /// Where the valve first touched its target seat [deg]; [`ValveEvent::HAS_TOUCH`].
    pub touch_deg: f64,
    /// The edge: where the lift rose (opening) or fell (closing) through the engine's checking
    /// lift [deg] (wire version 3; the departure or the touch before); [`ValveEvent::HAS_ACTUAL`].
    pub actual_deg: f64,
    /// `actual_deg - target_deg` [crank deg]; [`ValveEvent::HAS_TIMING_ERROR`].
    pub timing_error_deg: f64,
    /// Command to departure [ms]; [`ValveEvent::HAS_RELEASE_DELAY`].
    pub release_delay_ms: f64,
    /// Departure to first touch [ms]; [`ValveEvent::HAS_TRANSITION`].
    pub transition_ms: f64,
    /// Armature speed at the first touch [m/s]; [`ValveEvent::HAS_CONTACT_VELOCITY`].
    pub contact_velocity_mps: f64,
    /// Supply energy into both coils over the transition's window [J].
    pub energy_j: f64,
    /// Gas force against the opening at its start [N] (0 unless an exhaust opening).
    pub gas_force_n: f64,
    pub valve_index: u32,
    /// [`TransitionKind`] as `u8`; read it with [`ValveEvent::kind`].
    pub kind: u8,
    pub reserved: [u8; 3],
    /// Validity bits of the optional figures (`HAS_*`).
    pub valid: u32,
    /// [`ValveEvent::NOT_HELD`], [`ValveEvent::NO_CATCH`], [`ValveEvent::BOUNCE`],
    /// [`ValveEvent::LATE`].
    pub failures: u32,
    /// [`ValveEvent::DEGRADED`], [`ValveEvent::CLEARANCE`] (copied from the command).
    pub flags: u32,
    pub reserved2: u32,
}

macro_rules! optional {
    ($get:ident, $set:ident, $field:ident, $bit:ident) => {
        #[doc = concat!("`", stringify!($field), "` if valid.")]
        pub fn $get(&self) -> Option<f64> {
            (self.valid & Self::$bit != 0).then_some(self.$field)
        }
        #[doc = concat!("Sets `", stringify!($field), "` and its validity bit (0.0 and clear for `None`).")]
        pub fn $set(&mut self, value: Option<f64>) {
            match value {
                Some(v) => {
                    self.$field = v;
                    self.valid |= Self::$bit;
                }
                None => {
                    self.$field = 0.0;
                    self.valid &= !Self::$bit;
                }
            }
        }
    };
}

impl ValveEvent {
    pub const HAS_DEPART: u32 = 1 << 0;
    pub const HAS_TOUCH: u32 = 1 << 1;
    pub const HAS_ACTUAL: u32 = 1 << 2;
    pub const HAS_TIMING_ERROR: u32 = 1 << 3;
    pub const HAS_RELEASE_DELAY: u32 = 1 << 4;
    pub const HAS_TRANSITION: u32 = 1 << 5;
    pub const HAS_CONTACT_VELOCITY: u32 = 1 << 6;

    /// The armature was not resting on the start seat at the command.
    pub const NOT_HELD: u32 = 1 << 0;
    /// The target seat was not reached, or the armature does not rest on it.
    pub const NO_CATCH: u32 = 1 << 1;
    /// After the first touch the armature got farther from the seat than allowed.
    pub const BOUNCE: u32 = 1 << 2;
    /// The first touch came after the deadline.
    pub const LATE: u32 = 1 << 3;

    /// The scheduler degraded this event.
    pub const DEGRADED: u32 = 1 << 0;
    /// The scheduler's clearance check flagged this event.
    pub const CLEARANCE: u32 = 1 << 1;

    /// The direction, or an error for a byte that is no [`TransitionKind`].
    pub fn kind(&self) -> Result<TransitionKind, FieldError> {
        match self.kind {
            1 => Ok(TransitionKind::Open),
            2 => Ok(TransitionKind::Close),
            got => Err(FieldError {
                message: "ValveEvent",
                field: "kind",
                got: u64::from(got),
                expected: "1 (open) or 2 (close)",
            }),
        }
    }

    pub fn set_kind(&mut self, kind: TransitionKind) {
        self.kind = kind as u8;
    }

    /// The transition failed in some way.
    pub fn failed(&self) -> bool {
        self.failures != 0
    }

    optional!(depart_deg, set_depart_deg, depart_deg, HAS_DEPART);
    optional!(touch_deg, set_touch_deg, touch_deg, HAS_TOUCH);
    optional!(actual_deg, set_actual_deg, actual_deg, HAS_ACTUAL);
    optional!(
        timing_error_deg,
        set_timing_error_deg,
        timing_error_deg,
        HAS_TIMING_ERROR
    );
    optional!(
        release_delay_ms,
        set_release_delay_ms,
        release_delay_ms,
        HAS_RELEASE_DELAY
    );
    optional!(
        transition_ms,
        set_transition_ms,
        transition_ms,
        HAS_TRANSITION
    );
    optional!(
        contact_velocity_mps,
        set_contact_velocity_mps,
        contact_velocity_mps,
        HAS_CONTACT_VELOCITY
    );
}

impl Default for ValveEvent {
    fn default() -> Self {
        Self {
            header: Header::new(MessageKind::ValveEvent),
            cycle: 0,
            target_deg: 0.0,
            command_s: 0.0,
            command_deg: 0.0,
            depart_deg: 0.0,
            touch_deg: 0.0,
            actual_deg: 0.0,
            timing_error_deg: 0.0,
            release_delay_ms: 0.0,
            transition_ms: 0.0,
            contact_velocity_mps: 0.0,
            energy_j: 0.0,
            gas_force_n: 0.0,
            valve_index: 0,
            kind: 0,
            reserved: [0; 3],
            valid: 0,
            failures: 0,
            flags: 0,
            reserved2: 0,
        }
    }
}
message!(ValveEvent);

/// A valve's acknowledgement of a virtual-time epoch.
///
/// A message of its own rather than a field of [`ValveEvent`]: epochs and transitions do not
/// come one for one (most epochs have no transition), and the scheduler needs the ack even
/// when nothing happened. Events and acks travel on different services, whose relative order
/// is not guaranteed, so the ack says how far the event and trace streams had got: the
/// scheduler closes the epoch once it has also received event `last_event_seq`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("camless.EpochAck")]
pub struct EpochAck {
    pub header: Header,
    /// The valve has simulated up to this engine time, the grant it acknowledges [s].
    pub ack_until_s: f64,
    /// Sequence number of the last [`ValveEvent`] the valve sent before this ack (0: none).
    pub last_event_seq: u64,
    /// Sequence number of the last [`TraceBatch`] the valve sent before this ack (0: none).
    pub last_trace_seq: u64,
    pub valve_index: u32,
    pub reserved: u32,
}

impl Default for EpochAck {
    fn default() -> Self {
        Self {
            header: Header::new(MessageKind::EpochAck),
            ack_until_s: 0.0,
            last_event_seq: 0,
            last_trace_seq: 0,
            valve_index: 0,
            reserved: 0,
        }
    }
}
message!(EpochAck);

/// One sample of a valve's trace.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("camless.TraceSample")]
pub struct TraceSample {
    /// Engine time [s].
    pub t_s: f64,
    /// Measured armature position, z (+4 mm closed seat) [m].
    pub position_m: f64,
    /// The observer's velocity estimate [m/s].
    pub est_velocity_mps: f64,
    /// Measured current of the coil being driven [A].
    pub current_a: f64,
    /// Voltage applied to that coil [V].
    pub voltage_v: f64,
}

impl TraceSample {
    pub const ZERO: Self = Self {
        t_s: 0.0,
        position_m: 0.0,
        est_velocity_mps: 0.0,
        current_a: 0.0,
        voltage_v: 0.0,
    };
}

/// A batch of trace samples: fixed capacity so it fits one shared-memory chunk of known size.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("camless.TraceBatch")]
pub struct TraceBatch {
    pub header: Header,
    pub cycle: u64,
    pub valve_index: u32,
    /// Number of valid samples at the front of `samples`, at most [`TraceBatch::CAPACITY`].
    pub count: u32,
    pub samples: [TraceSample; TraceBatch::CAPACITY],
}

impl TraceBatch {
    /// Samples per batch: 64 x 40 B, a 2.6 kB message, about 1 ms of a 50 kHz loop.
    pub const CAPACITY: usize = 64;

    /// Appends a sample; `false` (and nothing changed) when the batch is full.
    pub fn push(&mut self, sample: TraceSample) -> bool {
        let n = self.len();
        match self.samples.get_mut(n) {
            Some(slot) => {
                *slot = sample;
                self.count += 1;
                true
            }
            None => false,
        }
    }

    /// The valid samples. A `count` beyond the capacity (a corrupt sender) is cut to it.
    pub fn samples(&self) -> &[TraceSample] {
        &self.samples[..self.len()]
    }

    pub fn len(&self) -> usize {
        (self.count as usize).min(Self::CAPACITY)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn is_full(&self) -> bool {
        self.len() == Self::CAPACITY
    }

    /// Empties the batch (the samples are zeroed, so the bytes sent next are deterministic).
    pub fn clear(&mut self) {
        self.count = 0;
        self.samples = [TraceSample::ZERO; Self::CAPACITY];
    }
}

impl Default for TraceBatch {
    fn default() -> Self {
        Self {
            header: Header::new(MessageKind::TraceBatch),
            cycle: 0,
            valve_index: 0,
            count: 0,
            samples: [TraceSample::ZERO; Self::CAPACITY],
        }
    }
}
message!(TraceBatch);

/// Life-cycle state of a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum HealthState {
    Starting = 1,
    /// Holding the valve closed, waiting for commands.
    Holding = 2,
    Running = 3,
    Faulted = 4,
    Stopping = 5,
}

/// A heartbeat of a valve controller (or of the scheduler, `valve_index` =
/// [`Health::SCHEDULER`]).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("camless.Health")]
pub struct Health {
    pub header: Header,
    /// Time of the heartbeat on the sender's clock: engine time in virtual-time runs, seconds
    /// since the process started in real time [s].
    pub heartbeat_s: f64,
    /// Control periods that ended after their deadline, since start.
    pub missed_deadlines: u64,
    /// Messages lost or reordered on the streams this process receives, since start.
    pub gaps_seen: u64,
    /// Sequence number of the last command (valve) or event (scheduler) received.
    pub last_seq_seen: u64,
    /// The last engine cycle the valve has a command for, -1 for none (a resumed scheduler
    /// sends each valve only the cycles after it).
    pub last_cycle: i64,
    /// Operating-system process id of the sender.
    pub process_id: u32,
    pub valve_index: u32,
    /// [`HealthState`] as `u8`; read it with [`Health::state`].
    pub state: u8,
    pub reserved: [u8; 7],
}

impl Health {
    /// `valve_index` of the scheduler's own heartbeat.
    pub const SCHEDULER: u32 = u32::MAX;

    /// The state, or an error for a byte that is no [`HealthState`].
    pub fn state(&self) -> Result<HealthState, FieldError> {
        Ok(match self.state {
            1 => HealthState::Starting,
            2 => HealthState::Holding,
            3 => HealthState::Running,
            4 => HealthState::Faulted,
            5 => HealthState::Stopping,
            got => {
                return Err(FieldError {
                    message: "Health",
                    field: "state",
                    got: u64::from(got),
                    expected: "1 (starting) to 5 (stopping)",
                })
            }
        })
    }

    pub fn set_state(&mut self, state: HealthState) {
        self.state = state as u8;
    }
}

impl Default for Health {
    fn default() -> Self {
        Self {
            header: Header::new(MessageKind::Health),
            heartbeat_s: 0.0,
            missed_deadlines: 0,
            gaps_seen: 0,
            last_seq_seen: 0,
            last_cycle: -1,
            process_id: 0,
            valve_index: 0,
            state: 0,
            reserved: [0; 7],
        }
    }
}
message!(Health);

/// A small message for latency measurements ([`crate::latency`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("camless.Ping")]
pub struct Ping {
    pub header: Header,
    /// Echoed back unchanged by the responder.
    pub value: u64,
}

impl Default for Ping {
    fn default() -> Self {
        Self {
            header: Header::new(MessageKind::Ping),
            value: 0,
        }
    }
}
message!(Ping);
