//! The camless engine: configuration (geometry, valves, firing order, base timing, strategy),
//! the crank model, the crank-angle valve-event scheduler (early intake closing for load,
//! cylinder deactivation, feasibility at the current speed with a stated degradation), the
//! exhaust blowdown gas force on an opening valve, and the piston-valve clearance check.
//!
//! Pure computation: no I/O (configurations and speed tables are parsed from `&str`), no wall
//! clock (time is simulated), no middleware. Conventions are in [`config`] and docs/engine.md.

pub mod clearance;
pub mod config;
pub mod crank;
pub mod gas;
pub mod schedule;

pub use clearance::{check_event, piston_drop_mm, ClearanceCheck, ClosestApproach, EventLift};
pub use config::{
    BaseTiming, BeyondCatchRule, ConfigError, Deactivation, Degrade, EarlyIvc, EngineConfig,
    ExhaustGas, Geometry, Infeasible, Layout, SpeedRange, Strategy, ValveId, ValveKind,
    ValveTimingConfig, Valves, CYCLE_DEG, DEFAULT_CHECKING_LIFT_MM, DEFAULT_I4_TOML,
};
pub use crank::{deg_to_s, s_to_deg, Crank, CrankState, ProfileError, SpeedProfile};
pub use gas::Blowdown;
pub use schedule::{
    max_feasible_rpm, CyclePlan, Diagnostic, Diagnostics, EventAction, OperatingPoint, Resolution,
    ScheduleError, Scheduler, ValveCommand, ValveCounts, ValveTiming,
};
