//! What every process of one run is given: the same engine, scenario, controller, operating
//! point and clock, so each valve process builds the world and controller design the
//! in-process simulation builds for that valve.

use camless_bus::{EngineId, IdError, ValveId};
use camless_engine::{Crank, EngineConfig, ProfileError};
use camless_enginesim::SimOptions;
use camless_testbench::{ControllerChoice, Scenario};

/// Which clock the run follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// The wall clock: the engine turns at its real speed; each valve computes a transition
    /// when its command instant arrives.
    Real,
    /// Virtual time: the scheduler grants one engine cycle at a time and waits until every
    /// valve has acknowledged it; deterministic, as fast as the machine allows.
    Virtual,
}

impl Clock {
    pub fn name(self) -> &'static str {
        match self {
            Clock::Real => "real",
            Clock::Virtual => "virtual",
        }
    }
}

/// One run of the service.
#[derive(Debug, Clone)]
pub struct RunSpec {
    pub engine: EngineConfig,
    pub scenario: Scenario,
    pub controller: ControllerChoice,
    /// Speed, load, seed, and the cycles to run (in real time an upper bound).
    pub op: SimOptions,
    pub clock: Clock,
    /// Names the run's services (`camless/<engine_id>/...`).
    pub engine_id: EngineId,
}

impl RunSpec {
    /// The engine's valves as bus ids (`c1.in1`), in valve index order.
    pub fn valve_ids(&self) -> Result<Vec<ValveId>, IdError> {
        self.engine
            .valve_ids()
            .iter()
            .map(|v| ValveId::new(&v.to_string()))
            .collect()
    }

    /// The crank at the run's constant speed.
    pub fn crank(&self) -> Result<Crank, ProfileError> {
        Crank::constant(self.op.rpm)
    }

    /// Longest measuring window of a transition [s] (the scenario's).
    pub fn window_s(&self) -> f64 {
        self.scenario.transition.window_ms * 1e-3
    }
}
