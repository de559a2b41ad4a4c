//! Nonlinear model of the electromechanical valve actuator of Wang et al., "Modeling and Control
//! of Electromechanical Valve Actuator" (SAE 2002-01-1106): magnetic force and flux linkage with
//! saturation, both coil circuits, spring-mass armature, seat contact located exactly, RK4 and
//! Dormand-Prince integrators, PWM driver, sensors and the paper's parameter identification.
//!
//! Pure computation: no I/O, no wall clock, no middleware.

pub mod actuator;
pub mod driver;
pub mod experiments;
pub mod identify;
pub mod integrate;
pub mod magnetics;
pub mod params;
pub mod sensors;
pub mod validation;

pub use actuator::{
    Actuator, ActuatorState, Contact, Excursion, PlantInput, Seat, SeatEvent, SeatEvents,
};
pub use driver::{CoilDriver, DriveMode};
pub use integrate::Method;
pub use params::{ActuatorParams, DriverParams, MagnetParams, MechanicalParams, ParamError};
pub use sensors::{Sensor, SensorParams};
