//! The world valve controllers are tested in, and the runner that measures what they achieve.
//!
//! - [`Scenario`]: the true plant and its per-run spread, what the controller believes (`model`),
//!   sensors, computation delay, supply, drive mode, gas force, and how a transition is judged.
//!   TOML merged into the paper-like default ([`PAPER_TOML`], `deploy/scenarios/paper.toml`).
//! - [`Session`]: one valve in closed loop: plant, driver, sensors, [`ValveController`], stepped
//!   at the controller's rate with the delay; [`Session::transition`] measures one transition
//!   from the plant's exact seat events.
//! - [`run`], [`run_many`]: one run (warm-up, then the measured transition) and many (rayon,
//!   results in run order, identical for any thread count); [`Summary`] of them.
//! - [`robustness`]: the grid of worlds at the acceptance bounds (one departure of the true
//!   plant or world per point, the base's spread on top), [`grid`] and [`run_grid`].
//!
//! Pure computation: no I/O, no clock; randomness from streams seeded by scenario seed and run
//! index ([`seeds`]), so run k is the same whatever the number of runs or threads.
//!
//! [`ValveController`]: camless_control::ValveController

pub mod learning_curve;
pub mod robustness;
pub mod runner;
pub mod scenario;
pub mod seeds;
pub mod stats;

pub use camless_control::{LearnedTable, OpenLoopCatch, StateEstimate};
pub use learning_curve::{learning_curve, learning_cycle, CycleFigures};
pub use robustness::{departures, grid, run_grid, Departure, GridOutcome, GridPoint, PlantParam};
pub use runner::{
    run, run_many, run_traced, warmup_cycles, ControllerChoice, DesignCache, Direction, Failures,
    RunError, RunOptions, RunResult, Session, Testbench, TraceSample, TransitionOutcome,
    TransitionTrace, DEFAULT_METHOD, GAS_PROFILE_STEP_S,
};
pub use scenario::{
    BlowdownGas, GasForce, Scenario, ScenarioError, Sensors, Spread, SpreadDistribution,
    TransitionSetup, PAPER_TOML,
};
pub use stats::{FailureCounts, Stat, Summary};

/// Threads of rayon's current pool: how many runs go at once.
pub fn threads() -> usize {
    rayon::current_num_threads()
}
