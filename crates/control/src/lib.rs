//! Soft-landing control of an electromechanical valve actuator (Wang et al., SAE 2002-01-1106):
//! the transition sequence as a state machine, fast release by a reverse pulse, open-loop
//! catching, a nonlinear observer, two-stage LQ state feedback and cycle-to-cycle learning.
//!
//! Controllers are plain structs: `step(&mut self, &Measurement) -> CoilCommand` at their own
//! sample rate. They know the plant only through their model parameters and the measurements;
//! whether a simulated plant or hardware answers is not theirs to know. No I/O, no clock, no
//! allocation per tick.

pub mod holding;
pub mod learning;
pub mod lq;
pub mod observer;
pub mod reference;
pub mod valve;

pub use camless_physics::Seat;
pub use learning::{LearnedDirection, LearnedTable, LearnedTableError};
pub use valve::{
    ControllerConfig, ControllerKind, DesignError, LearningStatus, LqDesign, LqSettings,
    OpenLoopCatch, Phase, RetargetError, StateEstimate, TransitionLog, ValveController,
};

/// What the controller reads at each sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// Sample time [s].
    pub time_s: f64,
    /// Armature position from the position sensor [m] (z = +z0 upper seat, valve closed).
    pub position_m: f64,
    /// Upper coil current from the driver's current sensor [A].
    pub current_upper_a: f64,
    /// Lower coil current [A].
    pub current_lower_a: f64,
}

impl Measurement {
    /// The measured current of the coil of `seat`.
    pub fn current(&self, seat: Seat) -> f64 {
        match seat {
            Seat::Upper => self.current_upper_a,
            Seat::Lower => self.current_lower_a,
        }
    }
}

/// The coil voltages the controller asks the drivers for (averaged; the driver clips them).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CoilCommand {
    pub voltage_upper_v: f64,
    pub voltage_lower_v: f64,
}

impl CoilCommand {
    /// Sets the voltage of the coil of `seat`.
    pub fn with(mut self, seat: Seat, volts: f64) -> Self {
        match seat {
            Seat::Upper => self.voltage_upper_v = volts,
            Seat::Lower => self.voltage_lower_v = volts,
        }
        self
    }

    /// The voltage of the coil of `seat`.
    pub fn voltage(&self, seat: Seat) -> f64 {
        match seat {
            Seat::Upper => self.voltage_upper_v,
            Seat::Lower => self.voltage_lower_v,
        }
    }
}
