//! The transition sequence of one valve as an explicit state machine:
//! holding -> release (reverse pulse) -> flight (catch law) -> landing -> holding on the other seat.

use crate::holding::CurrentLoop;
use crate::lq::{self, LqError, LqGains, LqWeights, OperatingPoint};
use crate::observer::{Observer, ObserverGains};
use crate::reference::{Reference, ReferenceError, ReferencePlan};
use crate::{CoilCommand, Measurement, Seat};
use camless_physics::ActuatorParams;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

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
    /// The setting that catches every run of the paper scenario (hard, at about 0.9 m/s): a
    /// later catching voltage lands softer but starts to miss (the trade-off of P9, measured by
    /// `camless valve sweep`).
    fn default() -> Self {
        Self {
            tau1_s: 1.0e-3,
            tau2_s: 3.5e-3,
            duty: 1.0,
        }
    }
}

/// Settings of the two-stage LQ feedback.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LqSettings {
    pub plan: ReferencePlan,
    /// Far-region weights: the current error dominates (the magnet is weak far from the seat,
    /// so the flux must simply be on schedule when the armature arrives).
    pub far: LqWeights,
    /// Near-region weights: position and velocity errors dominate (where the force acts).
    pub near: LqWeights,
    /// Catching-coil gap below which the near gains apply [m].
    pub switch_gap_m: f64,
    /// Travel from the released seat after which the reference is looked up by position [m].
    pub position_indexed_after_m: f64,
    /// Near the seat, an estimated approach speed below this gets the full supply [m/s].
    pub capture_velocity_mps: f64,
    pub observer: ObserverGains,
    /// Learn the feedforward from cycle to cycle.
    pub learning: bool,
}

impl Default for LqSettings {
    fn default() -> Self {
        Self {
            plan: ReferencePlan::default(),
            far: LqWeights {
                position_m: 1e-3,
                velocity_mps: 1.0,
                current_a: 0.05,
                voltage_v: 100.0,
            },
            near: LqWeights {
                position_m: 20e-6,
                velocity_mps: 0.05,
                current_a: 1.0,
                voltage_v: 100.0,
            },
            switch_gap_m: 0.5e-3,
            position_indexed_after_m: 1.0e-3,
            capture_velocity_mps: 0.05,
            observer: ObserverGains::default(),
            learning: false,
        }
    }
}

/// Which law drives the catching coil during the flight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ControllerKind {
    /// The paper's one-step catching voltage.
    OpenLoop(OpenLoopCatch),
    /// Model-planned reference, two-stage LQ state feedback on observer estimates.
    Lq(LqSettings),
}

impl ControllerKind {
    /// The two-stage LQ controller with its documented default weights.
    pub fn lq() -> Self {
        ControllerKind::Lq(LqSettings::default())
    }

    /// The same with cycle-to-cycle learning of the feedforward.
    pub fn lq_learn() -> Self {
        ControllerKind::Lq(LqSettings {
            learning: true,
            ..LqSettings::default()
        })
    }
}

/// Why a controller could not be designed for a model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    #[error("planning the {to:?} transition")]
    Reference {
        to: Seat,
        #[source]
        source: ReferenceError,
    },
    #[error("LQ design of the {stage} stage towards {to:?}")]
    Lq {
        to: Seat,
        stage: &'static str,
        #[source]
        source: LqError,
    },
}

/// What is designed once per model and direction: the reference and the two gain sets.
#[derive(Debug, Clone)]
pub struct DirectionDesign {
    pub reference: Reference,
    pub far: LqGains,
    pub near: LqGains,
}

/// The design of an LQ controller for one model: both directions. Shared between controllers
/// (an `Arc`), since planning takes tens of milliseconds and depends only on the model.
#[derive(Debug, Clone)]
pub struct LqDesign {
    pub settings: LqSettings,
    /// Index 0: towards the upper seat; 1: towards the lower seat.
    pub directions: [DirectionDesign; 2],
}

fn direction_index(to: Seat) -> usize {
    match to {
        Seat::Upper => 0,
        Seat::Lower => 1,
    }
}

impl LqDesign {
    /// Plans both references and solves the Riccati equations of both stages.
    pub fn new(
        model: &ActuatorParams,
        settings: LqSettings,
        sample_hz: f64,
    ) -> Result<Self, DesignError> {
        let dt = 1.0 / sample_hz;
        let one = |to: Seat| -> Result<DirectionDesign, DesignError> {
            let reference = Reference::plan(model, to, &settings.plan, dt)
                .map_err(|source| DesignError::Reference { to, source })?;
            let z0 = model.mechanical.half_travel_m;
            // Operating points: the reference where it crosses 2 mm (far) and the switch gap (near).
            let at_gap = |gap: f64| {
                let s = reference
                    .samples()
                    .iter()
                    .find(|r| z0 - r.position_m <= gap)
                    .copied()
                    .unwrap_or_default();
                OperatingPoint {
                    gap_m: gap,
                    current_a: s.current_a.max(0.1),
                    velocity_mps: s.velocity_mps,
                }
            };
            let far =
                lq::design(model, to, &at_gap(2e-3), &settings.far, dt).map_err(|source| {
                    DesignError::Lq {
                        to,
                        stage: "far",
                        source,
                    }
                })?;
            let near = lq::design(
                model,
                to,
                &at_gap(0.5 * settings.switch_gap_m),
                &settings.near,
                dt,
            )
            .map_err(|source| DesignError::Lq {
                to,
                stage: "near",
                source,
            })?;
            Ok(DirectionDesign {
                reference,
                far,
                near,
            })
        };
        Ok(Self {
            settings,
            directions: [one(Seat::Upper)?, one(Seat::Lower)?],
        })
    }

    pub fn direction(&self, to: Seat) -> &DirectionDesign {
        &self.directions[direction_index(to)]
    }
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
    /// While holding, an armature measured this far off its seat for `landing_samples`
    /// consecutive samples has been lost: the controller goes to recovery [m].
    pub lost_distance_m: f64,
    /// Current of the catching coil right after the landing [A]: a just-landed armature may
    /// rebound a few micrometres, where the holding current no longer out-pulls the springs.
    pub landing_current_a: f64,
    /// How long the landing current is kept before dropping to the holding current [s].
    pub landing_s: f64,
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
            lost_distance_m: 0.2e-3,
            landing_current_a: 1.0,
            landing_s: 1.5e-3,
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
    /// In flight towards `to`. `motion_start_s` is the time origin of the catching law: the
    /// estimated instant the armature left (open loop) or the release command (LQ, whose
    /// reference starts at the command).
    Flight { to: Seat, motion_start_s: f64 },
    /// Touched down on `seat`: the catching coil at the landing current until the armature
    /// has settled, then holding.
    Landing { seat: Seat, since_s: f64 },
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
    /// The LQ design (references and gains), shared between controllers of one model.
    design: Option<Arc<LqDesign>>,
    observer: Observer,
    /// The command of the last sample: what the drivers apply until the next one.
    last_command: CoilCommand,
    estimate: Option<StateEstimate>,
    reference: Option<StateEstimate>,
    phase: Phase,
    current_loop: CurrentLoop,
    pulse_active: bool,
    /// Whether the position sensor has shown the armature leaving (LQ flights start at the
    /// command, before that).
    motion_seen: bool,
    pending_release_s: Option<f64>,
    landing_count: u32,
    lost_count: u32,
    log: TransitionLog,
    finished: Option<TransitionLog>,
}

impl ValveController {
    /// A controller holding the armature on `seat`; designs the LQ stages if the kind needs them
    /// (tens of milliseconds: share a design with [`Self::with_design`] when making many).
    pub fn new(
        config: ControllerConfig,
        model: ActuatorParams,
        seat: Seat,
    ) -> Result<Self, DesignError> {
        let design = match config.kind {
            ControllerKind::Lq(settings) => {
                Some(Arc::new(LqDesign::new(&model, settings, config.sample_hz)?))
            }
            ControllerKind::OpenLoop(_) => None,
        };
        Ok(Self::build(config, model, seat, design))
    }

    /// A controller that uses an existing design (which must be for `model` and `config`).
    pub fn with_design(
        config: ControllerConfig,
        model: ActuatorParams,
        seat: Seat,
        design: Arc<LqDesign>,
    ) -> Self {
        Self::build(config, model, seat, Some(design))
    }

    fn build(
        config: ControllerConfig,
        model: ActuatorParams,
        seat: Seat,
        design: Option<Arc<LqDesign>>,
    ) -> Self {
        let gains = match config.kind {
            ControllerKind::Lq(s) => s.observer,
            ControllerKind::OpenLoop(_) => ObserverGains::default(),
        };
        Self {
            config,
            model,
            design,
            observer: Observer::new(model, gains, seat),
            last_command: CoilCommand::default(),
            estimate: None,
            reference: None,
            phase: Phase::Holding { seat },
            current_loop: CurrentLoop::new(model.magnet.resistance_ohm, model.driver.supply_v),
            pulse_active: false,
            motion_seen: false,
            pending_release_s: None,
            landing_count: 0,
            lost_count: 0,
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
        let dt = self.dt();
        if self.design.is_some() && !matches!(self.phase, Phase::Holding { .. }) {
            let (vu, vl) = (
                self.last_command.voltage_upper_v,
                self.last_command.voltage_lower_v,
            );
            self.observer.update(vu, vl, m.position_m, dt);
        }
        let cmd = self.control(m);
        self.last_command = cmd;
        cmd
    }

    fn control(&mut self, m: &Measurement) -> CoilCommand {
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
                        self.observer
                            .reset(seat, m.current_upper_a, m.current_lower_a);
                        self.log = TransitionLog {
                            command_s: m.time_s,
                            ..TransitionLog::default()
                        };
                        if self.design.is_some() {
                            // The LQ reference starts at the command: the catching coil builds
                            // flux before the sensor can see the motion.
                            self.phase = Phase::Flight {
                                to: seat.opposite(),
                                motion_start_s: m.time_s,
                            };
                            self.motion_seen = false;
                            self.landing_count = 0;
                        }
                        return self.control(m);
                    }
                }
                if self.armature_lost(seat, m.position_m) {
                    // The seat did not hold: catch the armature again with a strong magnet.
                    if let Some(log) = self.finished.as_mut() {
                        log.failed = true;
                    }
                    self.phase = Phase::Recovering {
                        to: seat,
                        since_s: m.time_s,
                    };
                    self.current_loop.reset();
                    return self.control(m);
                }
                let v = self
                    .current_loop
                    .step(self.config.holding_current_a, m.current(seat), dt);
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
                    let t0 = m.time_s
                        - self.time_to_travel(from.opposite(), self.config.motion_threshold_m);
                    self.log.motion_start_s = t0;
                    self.phase = Phase::Flight {
                        to: from.opposite(),
                        motion_start_s: t0,
                    };
                    self.landing_count = 0;
                    return self.control(m);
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
                if !self.motion_seen
                    && z0 + to.direction() * m.position_m > self.config.motion_threshold_m
                {
                    self.motion_seen = true;
                    self.log.motion_start_s =
                        m.time_s - self.time_to_travel(to, self.config.motion_threshold_m);
                }
                // Landed: for an observer-based flight, the estimate rests on the seat (its model
                // touched and the sensor agrees); otherwise the measured position is at the seat.
                let gap = if self.design.is_some() {
                    z0 - to.direction() * self.observer.state().position_m
                } else {
                    z0 - to.direction() * m.position_m
                };
                let window = if self.design.is_some() {
                    self.config.landing_window_m * 0.25
                } else {
                    self.config.landing_window_m
                };
                if gap < window {
                    self.landing_count += 1;
                } else {
                    self.landing_count = 0;
                }
                if self.landing_count >= self.config.landing_samples {
                    self.log.landed_s = Some(m.time_s);
                    self.finish(to, m.time_s);
                    return self.control(m);
                }
                if tau > self.config.flight_timeout_s {
                    self.log.failed = true;
                    self.phase = Phase::Recovering {
                        to,
                        since_s: m.time_s,
                    };
                    return self.control(m);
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
                    ControllerKind::Lq(settings) => self.lq_voltage(to, tau, &settings),
                };
                CoilCommand::default()
                    .with(from, release_v)
                    .with(to, catch_v)
            }
            Phase::Landing { seat, since_s } => {
                if self.armature_lost(seat, m.position_m) {
                    self.log.failed = true;
                    self.phase = Phase::Recovering {
                        to: seat,
                        since_s: m.time_s,
                    };
                    return self.control(m);
                }
                if m.time_s - since_s >= self.config.landing_s {
                    self.phase = Phase::Holding { seat };
                    self.finished = Some(self.log);
                    return self.control(m);
                }
                let v = self
                    .current_loop
                    .step(self.config.landing_current_a, m.current(seat), dt);
                CoilCommand::default().with(seat, v)
            }
            Phase::Recovering { to, since_s } => {
                let gap = z0 - to.direction() * m.position_m;
                if gap < self.config.landing_window_m && m.time_s - since_s > 2e-3 {
                    self.finish(to, m.time_s);
                    return self.control(m);
                }
                // Full voltage until the current is well above holding, then hold there: a
                // strong magnet pulls the armature in from wherever it swings.
                let target = 4.0 * self.config.holding_current_a;
                let v = self.current_loop.step(target, m.current(to), dt);
                CoilCommand::default().with(to, v)
            }
        }
    }

    /// Two-stage LQ: feedforward of the planned voltage plus state feedback on the error of
    /// the observer's estimate from the reference, far or near gains by the estimated gap.
    fn lq_voltage(&mut self, to: Seat, tau: f64, settings: &LqSettings) -> f64 {
        let Some(design) = self.design.as_ref() else {
            return 0.0;
        };
        let dir = design.direction(to);
        let d = to.direction();
        let z0 = self.model.mechanical.half_travel_m;
        let est = self.observer.state();
        let s_hat = d * est.position_m;
        // Far from the seat the plan runs on time from the command (the flux must be built on
        // schedule whatever the armature does); near the seat the reference is looked up where
        // the armature is, not where the clock says, so a plant a little faster or slower than
        // the model lands on the same flux-versus-gap curve.
        let v_hat = d * est.velocity_mps;
        let i_hat = est.current(to);
        let gap_hat = z0 - s_hat;
        let near = gap_hat < settings.switch_gap_m;
        let travelled = s_hat + z0;
        let gains = if near { &dir.near } else { &dir.far };
        let u = if self.motion_seen && travelled > settings.position_indexed_after_m {
            // Position-indexed: the reference is where the armature is, not where the clock
            // says, so a plant faster or slower than the model meets the same flux-versus-gap
            // curve. The flux schedule then runs at the armature's pace: dlambda/dt =
            // (dlambda_ref/ds) v, and the position error is zero by construction.
            let r = dir.reference.at_position(s_hat);
            let ds = 20e-6;
            let dl_ds = (dir.reference.at_position(s_hat + ds).flux_wb
                - dir.reference.at_position(s_hat - ds).flux_wb)
                / (2.0 * ds);
            let ff = self.model.magnet.resistance_ohm * i_hat + dl_ds * v_hat.max(0.0);
            let e_v = v_hat - r.velocity_mps;
            let e_l = est.flux(to) - r.flux_wb;
            self.reference = Some(StateEstimate {
                position_m: d * r.position_m,
                velocity_mps: d * r.velocity_mps,
                current_a: r.current_a,
            });
            let u = ff - (gains.k[1] * e_v + gains.k[2] * e_l);
            if near && v_hat < settings.capture_velocity_mps {
                // Stalling short of the seat: the magnet out-pulls the springs this close, so
                // the full supply brings the armature in at a low speed instead of losing it.
                self.model.driver.supply_v
            } else {
                u
            }
        } else {
            let r = *dir.reference.at(tau);
            let e = [
                s_hat - r.position_m,
                v_hat - r.velocity_mps,
                est.flux(to) - r.flux_wb,
            ];
            self.reference = Some(StateEstimate {
                position_m: d * r.position_m,
                velocity_mps: d * r.velocity_mps,
                current_a: r.current_a,
            });
            r.voltage_v - (gains.k[0] * e[0] + gains.k[1] * e[1] + gains.k[2] * e[2])
        };
        self.estimate = Some(StateEstimate {
            position_m: est.position_m,
            velocity_mps: est.velocity_mps,
            current_a: i_hat,
        });
        u.clamp(-self.model.driver.supply_v, self.model.driver.supply_v)
    }

    /// The observer's full state (fluxes included), for diagnostics and plots.
    pub fn observed(&self) -> &crate::observer::ObservedState {
        self.observer.state()
    }

    /// The planned reference towards `to`, if this controller has one.
    pub fn planned_reference(&self, to: Seat) -> Option<&Reference> {
        self.design.as_ref().map(|d| &d.direction(to).reference)
    }

    /// The observer's estimate of the state during the last flight sample, if this controller
    /// runs an observer (lab frame: z, dz/dt, catching-coil current).
    pub fn estimate(&self) -> Option<StateEstimate> {
        self.estimate
    }

    /// The reference state at the last flight sample (lab frame), if this controller tracks one.
    pub fn reference(&self) -> Option<StateEstimate> {
        self.reference
    }

    /// Learning progress, if this controller learns.
    pub fn learning(&self) -> Option<LearningStatus> {
        None
    }

    /// Counts the samples the armature is measured off `seat` by more than the lost distance;
    /// true (and the count restarts) once they reach `landing_samples` in a row.
    fn armature_lost(&mut self, seat: Seat, position_m: f64) -> bool {
        let off_seat = self.model.mechanical.half_travel_m - seat.direction() * position_m;
        if off_seat > self.config.lost_distance_m {
            self.lost_count += 1;
        } else {
            self.lost_count = 0;
        }
        let lost = self.lost_count >= self.config.landing_samples;
        if lost {
            self.lost_count = 0;
        }
        lost
    }

    /// Touchdown on `seat` at `now_s`: on to the landing phase (the log is finished when the
    /// landing has settled into holding).
    fn finish(&mut self, seat: Seat, now_s: f64) {
        self.phase = Phase::Landing {
            seat,
            since_s: now_s,
        };
        self.estimate = None;
        self.reference = None;
        self.current_loop.reset();
        self.pulse_active = false;
        self.lost_count = 0;
    }

    /// Time for the armature, from leaving its seat, to travel `d` towards `to`: from the
    /// planned reference when there is one (the releasing coil still pulls at first), else under
    /// the spring force alone, t = sqrt(2 d m / (2 k_s z0)).
    fn time_to_travel(&self, to: Seat, d: f64) -> f64 {
        let z0 = self.model.mechanical.half_travel_m;
        if let Some(design) = &self.design {
            let reference = &design.direction(to).reference;
            if let Some(k) = reference
                .samples()
                .iter()
                .position(|r| r.position_m + z0 >= d)
            {
                // Interpolate between the samples around the crossing.
                let dt = reference.dt_s;
                if k == 0 {
                    return 0.0;
                }
                let (a, b) = (
                    reference.samples()[k - 1].position_m + z0,
                    reference.samples()[k].position_m + z0,
                );
                let from_command = (k as f64 - 1.0 + (d - a) / (b - a).max(1e-12)) * dt;
                return (from_command - reference.release_delay_s).max(0.0);
            }
        }
        let mech = &self.model.mechanical;
        let a0 = 2.0 * mech.spring_n_per_m * mech.half_travel_m / mech.mass_kg;
        (2.0 * d / a0).sqrt()
    }
}
