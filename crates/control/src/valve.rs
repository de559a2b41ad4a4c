//! The transition sequence of one valve as an explicit state machine:
//! holding -> release (reverse pulse) -> flight (catch law) -> landing -> holding on the other seat.

use crate::holding::CurrentLoop;
use crate::{CoilCommand, Measurement, Seat};
use camless_physics::ActuatorParams;
use serde::{Deserialize, Serialize};

/// The paper's one-step catching voltage (Fig. 2): `duty` x supply on the catching coil from
/// `tau1` after motion start, holding from `tau2`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpenLoopCatch {
    pub tau1_s: f64,
    pub tau2_s: f64,
    pub duty: f64,
}

impl Default for OpenLoopCatch {
    fn default() -> Self {
        Self {
            tau1_s: 1.5e-3,
            tau2_s: 3.5e-3,
            duty: 1.0,
        }
    }
}

/// Which law drives the catching coil during the flight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ControllerKind {
    OpenLoop(OpenLoopCatch),
}

/// Settings of a valve controller that are not the plant model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    pub kind: ControllerKind,
    /// Current that holds the armature on a seat [A] (paper: about 0.4 A).
    pub holding_current_a: f64,
    /// Sample rate of `step` [Hz].
    pub sample_hz: f64,
    /// The release is detected when the measured position is this far off the seat [m]
    /// (several times the position noise).
    pub motion_threshold_m: f64,
    /// Landing is declared when the position is within this distance of the target seat [m]
    /// for `landing_samples` consecutive samples.
    pub landing_window_m: f64,
    pub landing_samples: u32,
    /// A flight that has not landed this long after motion start has failed [s].
    pub flight_timeout_s: f64,
}

impl ControllerConfig {
    pub fn new(kind: ControllerKind) -> Self {
        Self {
            kind,
            holding_current_a: 0.4,
            sample_hz: 20_000.0,
            motion_threshold_m: 60e-6,
            landing_window_m: 40e-6,
            landing_samples: 4,
            flight_timeout_s: 10e-3,
        }
    }
}

/// Where the valve is in its transition sequence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase {
    /// Resting on `seat`, the current loop at the holding level.
    Holding { seat: Seat },
    /// Reverse pulse on the holding coil of `from`, waiting for the armature to move.
    Releasing { from: Seat, command_s: f64 },
    /// In flight towards `to`; `motion_start_s` is the estimated instant the armature left.
    Flight { to: Seat, motion_start_s: f64 },
    /// The flight did not land: holding the coil of `to` at full current to recapture.
    Recovering { to: Seat, since_s: f64 },
}

/// What the controller saw of one transition (its own estimates; the true contact velocity is
/// the plant's or the bench's to measure).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct TransitionLog {
    pub command_s: f64,
    pub motion_start_s: f64,
    pub landed_s: Option<f64>,
    pub pulse_s: f64,
    pub failed: bool,
}

/// The controller's view of the armature state (observer estimate or reference).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct StateEstimate {
    pub position_m: f64,
    pub velocity_mps: f64,
    /// Current of the catching coil [A].
    pub current_a: f64,
}

/// Progress of the cycle-to-cycle learning.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct LearningStatus {
    /// Transitions learned from, per direction: [towards upper, towards lower].
    pub cycles: [u32; 2],
    /// Weighted position error of the last transition, sampled over the last 1 mm [m].
    pub last_error_norm_m: f64,
}

/// One valve's controller: holds, releases and catches, in both directions.
#[derive(Debug, Clone)]
pub struct ValveController {
    pub config: ControllerConfig,
    /// What the controller believes the actuator to be.
    pub model: ActuatorParams,
    phase: Phase,
    current_loop: CurrentLoop,
    pulse_active: bool,
    pending_release_s: Option<f64>,
    landing_count: u32,
    log: TransitionLog,
    finished: Option<TransitionLog>,
}

impl ValveController {
    /// A controller holding the armature on `seat`.
    pub fn new(config: ControllerConfig, model: ActuatorParams, seat: Seat) -> Self {
        Self {
            config,
            model,
            phase: Phase::Holding { seat },
            current_loop: CurrentLoop::new(model.magnet.resistance_ohm, model.driver.supply_v),
            pulse_active: false,
            pending_release_s: None,
            landing_count: 0,
            log: TransitionLog::default(),
            finished: None,
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Asks for a transition to the other seat, released at the first sample at or after
    /// `at_s`. Ignored unless the valve is holding.
    pub fn request_transition(&mut self, at_s: f64) {
        if matches!(self.phase, Phase::Holding { .. }) {
            self.pending_release_s = Some(at_s);
        }
    }

    /// The log of the last finished transition, once.
    pub fn take_transition_log(&mut self) -> Option<TransitionLog> {
        self.finished.take()
    }

    fn dt(&self) -> f64 {
        1.0 / self.config.sample_hz
    }

    /// One control sample.
    pub fn step(&mut self, m: &Measurement) -> CoilCommand {
        let z0 = self.model.mechanical.half_travel_m;
        let vs = self.model.driver.supply_v;
        let dt = self.dt();
        match self.phase {
            Phase::Holding { seat } => {
                if let Some(at) = self.pending_release_s {
                    if m.time_s + 1e-12 >= at {
                        self.pending_release_s = None;
                        self.phase = Phase::Releasing {
                            from: seat,
                            command_s: m.time_s,
                        };
                        self.pulse_active = true;
                        self.log = TransitionLog {
                            command_s: m.time_s,
                            ..TransitionLog::default()
                        };
                        return self.step(m);
                    }
                }
                let v = self.current_loop.step(
                    self.config.holding_current_a,
                    m.current(seat),
                    dt,
                );
                CoilCommand::default().with(seat, v)
            }
            Phase::Releasing { from, command_s } => {
                // Reverse pulse until the holding current is gone: the flux that holds the
                // armature falls at the full supply voltage instead of through the resistance.
                if self.pulse_active && m.current(from) <= 0.0 {
                    self.pulse_active = false;
                    self.log.pulse_s = m.time_s - command_s;
                }
                let off_seat = z0 - from.direction() * m.position_m;
                if off_seat > self.config.motion_threshold_m {
                    let t0 = m.time_s - self.time_to_travel(self.config.motion_threshold_m);
                    self.log.motion_start_s = t0;
                    self.phase = Phase::Flight {
                        to: from.opposite(),
                        motion_start_s: t0,
                    };
                    self.landing_count = 0;
                    return self.step(m);
                }
                let release_v = if self.pulse_active { -vs } else { 0.0 };
                CoilCommand::default().with(from, release_v)
            }
            Phase::Flight { to, motion_start_s } => {
                let from = to.opposite();
                if self.pulse_active && m.current(from) <= 0.0 {
                    self.pulse_active = false;
                    self.log.pulse_s = m.time_s - self.log.command_s;
                }
                let release_v = if self.pulse_active { -vs } else { 0.0 };
                let tau = m.time_s - motion_start_s;
                let gap = z0 - to.direction() * m.position_m;
                if gap < self.config.landing_window_m {
                    self.landing_count += 1;
                } else {
                    self.landing_count = 0;
                }
                if self.landing_count >= self.config.landing_samples {
                    self.log.landed_s = Some(m.time_s);
                    self.finish(to);
                    return self.step(m);
                }
                if tau > self.config.flight_timeout_s {
                    self.log.failed = true;
                    self.phase = Phase::Recovering {
                        to,
                        since_s: m.time_s,
                    };
                    return self.step(m);
                }
                let catch_v = match self.config.kind {
                    ControllerKind::OpenLoop(ol) => {
                        if tau >= ol.tau2_s {
                            self.config.holding_current_a * self.model.magnet.resistance_ohm
                        } else if tau >= ol.tau1_s {
                            ol.duty * vs
                        } else {
                            0.0
                        }
                    }
                };
                CoilCommand::default()
                    .with(from, release_v)
                    .with(to, catch_v)
            }
            Phase::Recovering { to, since_s } => {
                let gap = z0 - to.direction() * m.position_m;
                if gap < self.config.landing_window_m && m.time_s - since_s > 2e-3 {
                    self.finish(to);
                    return self.step(m);
                }
                // Full voltage until the current is well above holding, then hold there: a
                // strong magnet pulls the armature in from wherever it swings.
                let target = 4.0 * self.config.holding_current_a;
                let v = self.current_loop.step(target, m.current(to), dt);
                CoilCommand::default().with(to, v)
            }
        }
    }

    /// The observer's estimate of the state, if this controller runs an observer.
    pub fn estimate(&self) -> Option<StateEstimate> {
        None
    }

    /// The desired state at the last sample, if this controller tracks a reference.
    pub fn reference(&self) -> Option<StateEstimate> {
        None
    }

    /// Learning progress, if this controller learns.
    pub fn learning(&self) -> Option<LearningStatus> {
        None
    }

    fn finish(&mut self, seat: Seat) {
        self.phase = Phase::Holding { seat };
        self.current_loop.reset();
        self.pulse_active = false;
        self.finished = Some(self.log);
    }

    /// Time for the armature, released from rest on a seat, to travel `d` under the spring
    /// force alone: t = sqrt(2 d m / (2 k_s z0)).
    fn time_to_travel(&self, d: f64) -> f64 {
        let mech = &self.model.mechanical;
        let a0 = 2.0 * mech.spring_n_per_m * mech.half_travel_m / mech.mass_kg;
        (2.0 * d / a0).sqrt()
    }
}
