//! The multi-process camless service (issue 5): the crank-angle scheduler and one controller
//! loop per valve, talking over the camless bus (iceoryx2 between processes, or its in-process
//! twin), in virtual or real time.
//!
//! - [`run_scheduler`]: plans every cycle, sends the commands and the crank, collects the
//!   transitions, counts what is missing.
//! - [`run_valve`]: one valve's controller over the simulated actuator, flying exactly what the
//!   in-process simulation (`camless-enginesim`) flies for that valve: the same
//!   [`camless_enginesim::ValveRunner`], world and controller design, from the same inputs
//!   ([`RunSpec`]) and commands that cross the bus bit for bit ([`convert`]).
//!
//! The loops only know the [`camless_bus::Transport`] trait; the processes, signals and
//! supervision are the `camless` binary's (`camless scheduler`, `camless valve-controller`,
//! `camless up`).

pub mod convert;
mod error;
mod scheduler;
mod spec;
mod valve;

pub use error::ServiceError;
pub use scheduler::{run_scheduler, SchedulerOptions, ServiceReport, ValveStatus};
pub use spec::{Clock, RunSpec};
pub use valve::{
    load_memory, run_valve, ValveActuator, ValveOptions, ValveSummary, MEMORY_SAVE_EVENTS,
};
