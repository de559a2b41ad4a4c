//! The transition sequence of one valve as an explicit state machine:
//! holding -> release (reverse pulse) -> flight (catch law) -> landing -> holding on the other seat.

use crate::holding::CurrentLoop;
use crate::learning::{ApproachFit, ErrorSampler, LearnedTable, LearningGrid, MAX_OFFSET_WB};
use crate::lq::{self, LqError, LqGains, LqWeights, OperatingPoint};
use crate::observer::{Observer, ObserverGains};
use crate::reference::{
    current_law_voltage, FluxLoop, Reference, ReferenceError, ReferencePlan, FLUX_LOOP_PIPELINE,
};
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
    /// The switch gap of an opening planned against a gas force [m]. Its plan reaches the seat
    /// on a knife edge: the magnet pulls nearly as hard as the springs and the gas push back
    /// over the last millimetre, so a few per cent of force error there (the plant's spread,
    /// the blowdown it meets) turns into a landing several times harder than planned, unless
    /// the speed is fed back from farther out.
    pub gas_switch_gap_m: f64,
    /// Mid-stroke marks at -/+ this position (travel frame) between which the flight's pace is
    /// timed [m].
    pub pace_mark_m: f64,
    /// How much of the measured pace (rho) the law takes for a spring error rather than a mass
    /// error, 0..=1. Both change the pace alike, so the speed asked is scaled by rho either
    /// way; springs rho^2 stiffer need rho^2 the force, a lighter armature the same force, so
    /// the forces asked are scaled by rho^(2 share). 1 (`lq`): all springs, whose error matters
    /// most on the seat; the learning controller, which puts a wrong energy right from cycle
    /// to cycle, takes half ([`LEARNING_PACE_SPRING_SHARE`]). The observer's model takes rho^2
    /// the springs either way.
    pub pace_spring_share: f64,
    /// Near the seat, an estimated approach speed below this gets the full supply [m/s].
    pub capture_velocity_mps: f64,
    /// The capture speed of an opening planned against a gas force [m/s]: the gas pushes a
    /// slow armature back, so a stall must be caught at a higher speed than without it (an
    /// engine's soft landings without gas capture lower, `capture_velocity_mps`).
    pub gas_capture_velocity_mps: f64,
    /// Closer to the seat than this, the capture rule applies [m]: beyond the near stage, so
    /// that an exhaust opening that meets more gas than it was told and stalls up to 1 mm off
    /// the seat is still pulled in (a flight on plan is far faster than the capture speed there).
    pub capture_gap_m: f64,
    /// Inside the capture gap, an estimated speed below this fraction of the plan's there (paced)
    /// is a stall too: an exhaust opening short of energy (told 5 % less blowdown than it
    /// meets) turns back at about 0.5 mm, where the magnet can no longer pull it in once the
    /// speed has fallen to the capture speed; caught while it still moves at half the plan's
    /// speed, it lands (hard and late, but on its seat).
    pub capture_fraction_of_plan: f64,
    /// Closer to the seat than this, the catching flux is not let fall below the flux at which
    /// the model's magnet pulls `floor_margin` times its springs [m]: a flight braked by taking
    /// the flux away (one faster than planned, an exhaust valve the blowdown pushed less than
    /// expected) would touch without the force to stay, and bounce.
    pub floor_gap_m: f64,
    /// The floor's gap for an opening planned against a gas force [m]: with the gas pushing
    /// back, a touch without the holding force bounces off.
    pub gas_floor_gap_m: f64,
    /// The floor's force as a multiple of the model's springs there: the plant's magnet may be
    /// a few percent weaker than the model's (the paper scenario spreads it by 5 %), and a
    /// floor at the bare balance let one engine valve of five seeds bounce on 3 of 200
    /// closings once the observer followed the speed closely enough to brake hard.
    pub floor_margin: f64,
    pub observer: ObserverGains,
    /// Learn the feedforward from cycle to cycle.
    pub learning: bool,
    /// The learning samples the last this much of the travel [m] (the paper: 1 mm).
    pub learning_window_m: f64,
    /// Fraction of the model-predicted correction applied per cycle.
    pub learning_gain: f64,
    /// Approach speed through the band the learning aims at [m/s].
    pub learning_target_mps: f64,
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
                position_m: 1.0,
                velocity_mps: 0.05,
                current_a: 1.0,
                voltage_v: 100.0,
            },
            switch_gap_m: 0.5e-3,
            gas_switch_gap_m: 1.0e-3,
            pace_mark_m: 2.0e-3,
            pace_spring_share: 1.0,
            capture_velocity_mps: 0.2,
            gas_capture_velocity_mps: 0.2,
            capture_gap_m: 1.0e-3,
            capture_fraction_of_plan: 0.5,
            floor_gap_m: 45e-6,
            gas_floor_gap_m: 45e-6,
            floor_margin: 1.05,
            observer: ObserverGains::default(),
            learning: false,
            learning_window_m: 1.0e-3,
            learning_gain: 0.6,
            learning_target_mps: 0.1,
        }
    }
}

/// The contact velocity the learning controller's plan lands with on the model [m/s] (the
/// plain LQ's: 0.2). Over 1000 runs of the paper scenario (`camless valve transition
/// --controller lq-learn --runs 1000 --seed S`, S = 1, 2, 3) this and
/// [`LEARNING_NEAR_VELOCITY_MPS`] land at 0.147-0.150 m/s (p99 0.232-0.238) in 3.83-3.84 ms
/// and fail none (p99 0.242-0.245 before [`LEARNING_PACE_SPRING_SHARE`]); with the plain
/// LQ's plan and weight (commit 8db1cdc) 0.179-0.182 m/s (p99 0.273-0.278) in the same time,
/// one run late on seed 1. An engine valve plans both directions with the engine's contact
/// velocities instead (`engine_controller_config` in camless-enginesim).
pub const LEARNING_PLAN_CONTACT_MPS: f64 = 0.1;

/// The learning controller's near-stage speed weight, the largest acceptable speed error [m/s]
/// (the plain LQ's: 0.05).
pub const LEARNING_NEAR_VELOCITY_MPS: f64 = 0.2;

/// The learning controller's [`LqSettings::pace_spring_share`] (the plain LQ's: 1). On the
/// robustness grid (`camless valve robustness --controller lq-learn --runs 20`, 20 runs per
/// point) it holds at mass +15 % (3 of 20 late with all of the pace taken for the springs) and
/// at 16 points instead of 15, closings at 18 instead of 17; over 1000 runs of the paper
/// scenario the same 0.147 m/s (p99 0.237 against 0.242) in 3.838 ms, none failing. For the
/// plain LQ half fails 14 runs at springs -15 % (bounce), which the learning does not get to
/// put right: it keeps 1.
pub const LEARNING_PACE_SPRING_SHARE: f64 = 0.5;

/// Which law drives the catching coil during the flight.
#[derive(Debug, Clone, Copy, PartialEq)]
// The LQ settings (with the gas table) are a few hundred bytes and copied only when a controller
// is built; keeping the kind `Copy` matters more than its size.
#[allow(clippy::large_enum_variant)]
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

    /// The same with cycle-to-cycle learning of the feedforward. The learning puts right, from
    /// cycle to cycle, the energy a plant off the model lands with, so the plan aims softer
    /// ([`LEARNING_PLAN_CONTACT_MPS`]) and the near stage leans less on the velocity estimate,
    /// which feeds the position sensor's noise into the catching flux
    /// ([`LEARNING_NEAR_VELOCITY_MPS`]).
    pub fn lq_learn() -> Self {
        let plain = LqSettings::default();
        ControllerKind::Lq(LqSettings {
            learning: true,
            plan: ReferencePlan {
                contact_velocity_mps: LEARNING_PLAN_CONTACT_MPS,
                ..plain.plan
            },
            near: LqWeights {
                velocity_mps: LEARNING_NEAR_VELOCITY_MPS,
                ..plain.near
            },
            pace_spring_share: LEARNING_PACE_SPRING_SHARE,
            ..plain
        })
    }
}

/// Why a controller could not take another design ([`ValveController::retarget`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RetargetError {
    #[error("a controller can take another design only between transitions, not in {phase}")]
    InFlight { phase: &'static str },
    #[error("the new configuration is of another kind than the controller's (LQ with a design, open loop without)")]
    OtherKind,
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
    /// When the reference crosses -pace_mark and +pace_mark (travel frame), from the command [s].
    pub pace_marks_s: [f64; 2],
    /// The learning instants in the last millimetre and the model's sensitivity.
    pub learning: LearningGrid,
    pub far: LqGains,
    pub near: LqGains,
    /// Catching-coil gap below which the near gains apply [m]: the settings' switch gap, or
    /// their gas switch gap for an opening planned against a gas force.
    pub switch_gap_m: f64,
    /// The capture speed [m/s] and the flux floor's gap [m] of this direction: the settings',
    /// or their gas ones for an opening planned against a gas force.
    pub capture_velocity_mps: f64,
    pub floor_gap_m: f64,
    /// The reference's [`Reference::offset_time_shift`] at one position, (position, shift),
    /// found once for all the valves that share this design.
    offset_shift: std::sync::OnceLock<(f64, f64)>,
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
        command_delay_s: f64,
    ) -> Result<Self, DesignError> {
        let dt = 1.0 / sample_hz;
        let one = |to: Seat| -> Result<DirectionDesign, DesignError> {
            let against_gas = to == Seat::Lower && settings.plan.opening_gas.expects_force();
            let (switch_gap_m, capture_velocity_mps, floor_gap_m) = if against_gas {
                (
                    settings.gas_switch_gap_m,
                    settings.gas_capture_velocity_mps,
                    settings.gas_floor_gap_m,
                )
            } else {
                (
                    settings.switch_gap_m,
                    settings.capture_velocity_mps,
                    settings.floor_gap_m,
                )
            };
            let first_loop = FluxLoop {
                dt_s: dt,
                delay_samples: ((command_delay_s * sample_hz).round() as usize)
                    .min(FLUX_LOOP_PIPELINE),
                far_gain_v_per_wb: 0.5 / dt,
                near_gain_v_per_wb: 0.5 / dt,
                switch_gap_m,
                boost_voltage_v: settings.plan.boost_voltage_v,
                supply_v: model.driver.supply_v,
            };
            // Two passes: a plan flown with a plain flux loop gives the operating points of the
            // Riccati designs; the final plan is flown with the designed flux gains, which the
            // controller then runs.
            let plan = settings.plan.towards(to);
            let first = Reference::plan(model, to, &plan, &first_loop)
                .map_err(|source| DesignError::Reference { to, source })?;
            let (far, near) = Self::gains(model, to, &settings, &first, switch_gap_m, dt)?;
            let flux_loop = FluxLoop {
                far_gain_v_per_wb: far.k[2],
                near_gain_v_per_wb: near.k[2],
                ..first_loop
            };
            let reference = Reference::plan(model, to, &plan, &flux_loop)
                .map_err(|source| DesignError::Reference { to, source })?;
            let pace_marks_s = [
                reference.time_at_position(-settings.pace_mark_m),
                reference.time_at_position(settings.pace_mark_m),
            ];
            let learning =
                reference.learning_grid(model, &settings.plan, settings.learning_window_m);
            Ok(DirectionDesign {
                learning,
                pace_marks_s,
                reference,
                far,
                near,
                switch_gap_m,
                capture_velocity_mps,
                floor_gap_m,
                offset_shift: std::sync::OnceLock::new(),
            })
        };
        Ok(Self {
            settings,
            directions: [one(Seat::Upper)?, one(Seat::Lower)?],
        })
    }

    /// The far and near gain sets, linearised where `reference` crosses 2 mm and half the
    /// switch gap.
    fn gains(
        model: &ActuatorParams,
        to: Seat,
        settings: &LqSettings,
        reference: &Reference,
        switch_gap_m: f64,
        dt: f64,
    ) -> Result<(LqGains, LqGains), DesignError> {
        let z0 = model.mechanical.half_travel_m;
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
        let far = lq::design(model, to, &at_gap(2e-3), &settings.far, dt).map_err(|source| {
            DesignError::Lq {
                to,
                stage: "far",
                source,
            }
        })?;
        let near = lq::design(model, to, &at_gap(0.5 * switch_gap_m), &settings.near, dt).map_err(
            |source| DesignError::Lq {
                to,
                stage: "near",
                source,
            },
        )?;
        Ok((far, near))
    }

    pub fn direction(&self, to: Seat) -> &DirectionDesign {
        &self.directions[direction_index(to)]
    }
}

/// Times the flight between two mid-stroke marks, where the springs alone move the armature,
/// against the reference: a plant lighter or stiffer than the model swings faster by the
/// ratio, and what its speed should be at each position scales with it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Pace {
    first_s: Option<f64>,
    ratio: Option<f64>,
    /// The ratio the forces asked are scaled by: rho^(2 share) for the flux's rho^share
    /// (`LqSettings::pace_spring_share`), found once with the ratio.
    flux_ratio: Option<f64>,
    /// The previous sample (time, position), to place a crossing between samples.
    last: Option<(f64, f64)>,
}

impl Pace {
    /// Feeds a measured position `s` (travel frame) at `time_s`; returns the ratio once, when
    /// the second mark is crossed (and keeps its power `spring_share` for the flux).
    fn observe(
        &mut self,
        time_s: f64,
        s: f64,
        mark: f64,
        model_s: [f64; 2],
        spring_share: f64,
    ) -> Option<f64> {
        let last = self.last.replace((time_s, s));
        if self.ratio.is_some() {
            return None;
        }
        let (t_prev, s_prev) = last?;
        // The instant between the samples at which the straight line crosses `level`.
        let crossing = |level: f64| {
            let w = ((level - s_prev) / (s - s_prev).max(1e-12)).clamp(0.0, 1.0);
            t_prev + w * (time_s - t_prev)
        };
        match self.first_s {
            None if s >= -mark => {
                self.first_s = Some(crossing(-mark));
                None
            }
            Some(t0) if s >= mark => {
                let measured = crossing(mark) - t0;
                let rho = ((model_s[1] - model_s[0]) / measured.max(1e-6)).clamp(0.8, 1.25);
                self.ratio = Some(rho);
                self.flux_ratio = Some(rho.powf(spring_share));
                self.ratio
            }
            _ => None,
        }
    }

    fn ratio(&self) -> f64 {
        self.ratio.unwrap_or(1.0)
    }

    fn flux_ratio(&self) -> f64 {
        self.flux_ratio.unwrap_or(1.0)
    }
}

/// What one flight has shown, for the learning.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct FlightMarks {
    /// The estimate has reached the seat.
    arrived: bool,
    /// The capture rule fired well off the seat (the flight stalled: short of energy).
    captured: bool,
    /// The approach speed through the band, from the position sensor.
    approach: ApproachFit,
    /// The capture rule has fired in this flight (it holds until the landing).
    capturing: bool,
}

/// The estimate counts as arrived on the seat this close to it [m].
const APPROACH_GAP_M: f64 = 5e-6;
/// A capture counts as a stall (for the learning) only this far off the seat [m].
const CAPTURE_COUNTS_GAP_M: f64 = 20e-6;
/// Below this model speed the plan's flux rate is scaled by the pace alone, not by the
/// measured speed over the model's (the start of the motion, the touch) [m/s].
const MIN_PACED_SPEED_MPS: f64 = 0.05;
/// Largest change of the learned flux offset in one cycle [Wb].
const MAX_STEP_WB: f64 = 0.004;

/// Start-up: current of the upper coil that pulls the armature in from neutral [A]: at 20 A
/// the magnet's force exceeds the springs' at every gap of the travel (497 N against 0 at
/// neutral, 889 N against 316 N at 3 mm, saturated F_max against 1264 N on the seat).
const START_UP_PULL_A: f64 = 20.0;
/// A start-up that has not landed this long after it began has failed [s].
const START_UP_TIMEOUT_S: f64 = 0.2;

/// Commands remembered for the observer's delay line.
const PAST_COMMANDS: usize = 4;

/// Settings of a valve controller that are not the plant model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    pub kind: ControllerKind,
    /// Current that holds the armature on a seat [A] (paper: about 0.4 A).
    pub holding_current_a: f64,
    /// Sample rate of `step` [Hz].
    pub sample_hz: f64,
    /// From the sample a command is computed on to the instant the driver applies it [s]
    /// (a property of the controller's own hardware; the observer applies the voltages late by
    /// as much). At most two samples.
    pub command_delay_s: f64,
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
            command_delay_s: 50e-6,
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
    /// Starting up from wherever the armature rests (the neutral mid position after a power-up
    /// or a restart): one strong pull of the upper coil onto the closed seat.
    StartingUp { since_s: f64 },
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
    /// The commands of the last samples, newest first: what the drivers apply, after the
    /// computation delay, over the sample that just ended.
    past_commands: [CoilCommand; PAST_COMMANDS],
    estimate: Option<StateEstimate>,
    reference: Option<StateEstimate>,
    phase: Phase,
    current_loop: CurrentLoop,
    pulse_active: bool,
    /// When the reverse pulse starts: at the command, or after the plan's pre-charge of the
    /// catching coil (the releasing coil holding until then).
    pulse_from_s: f64,
    /// Whether the position sensor has shown the armature leaving (LQ flights start at the
    /// command, before that).
    motion_seen: bool,
    /// Pace of this flight measured mid-stroke: the model's time between the two pace marks over
    /// the measured one (above 1: the plant swings faster than the model).
    pace: Pace,
    /// The learned feedforward (used when the settings learn).
    learned: LearnedTable,
    sampler: ErrorSampler,
    last_error_norm_m: f64,
    /// What this flight has shown so far, for the learning.
    flight: FlightMarks,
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
            ControllerKind::Lq(settings) => Some(Arc::new(LqDesign::new(
                &model,
                settings,
                config.sample_hz,
                config.command_delay_s,
            )?)),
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
            past_commands: [CoilCommand::default(); PAST_COMMANDS],
            estimate: None,
            reference: None,
            phase: Phase::Holding { seat },
            current_loop: CurrentLoop::new(model.magnet.resistance_ohm, model.driver.supply_v),
            pulse_active: false,
            pulse_from_s: 0.0,
            motion_seen: false,
            pace: Pace::default(),
            learned: LearnedTable::default(),
            sampler: ErrorSampler::default(),
            last_error_norm_m: 0.0,
            flight: FlightMarks::default(),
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

    /// Takes another configuration and design of the same kind, keeping everything it has
    /// measured and learned (observer, learned table, pace): the same valve planned for another
    /// gas force (an engine's exhaust valve whose blowdown changes between events, as the
    /// scheduler degrades them along a speed ramp). Only between transitions (holding, landing,
    /// recovering or starting up); the next flight flies the new plan.
    pub fn retarget(
        &mut self,
        config: ControllerConfig,
        design: Option<Arc<LqDesign>>,
    ) -> Result<(), RetargetError> {
        let phase = match self.phase {
            Phase::Releasing { .. } => Some("the release"),
            Phase::Flight { .. } => Some("a flight"),
            _ => None,
        };
        if let Some(phase) = phase {
            return Err(RetargetError::InFlight { phase });
        }
        let same_kind = matches!(
            (config.kind, &design),
            (ControllerKind::Lq(_), Some(_)) | (ControllerKind::OpenLoop(_), None)
        ) && std::mem::discriminant(&config.kind)
            == std::mem::discriminant(&self.config.kind);
        if !same_kind {
            return Err(RetargetError::OtherKind);
        }
        self.config = config;
        self.design = design;
        Ok(())
    }

    /// Starts up from an armature at rest at `position_m` (neutral: 0) with both coils off:
    /// swings it up onto the closed seat and holds it there. A pending transition is dropped.
    pub fn start_up(&mut self, now_s: f64, position_m: f64) {
        self.pending_release_s = None;
        self.observer.reset_at(position_m, 0.0);
        self.phase = Phase::StartingUp { since_s: now_s };
        self.current_loop.reset();
        self.landing_count = 0;
        self.log = TransitionLog {
            command_s: now_s,
            ..TransitionLog::default()
        };
    }

    /// Asks for a transition to the other seat, released at the first sample at or after
    /// `at_s`. Accepted while holding or landing (a release due during the landing phase ends
    /// it early: at high engine speed the next edge can follow a touch within the landing
    /// time), and while recovering onto the open (lower) seat, where it turns the recovery into
    /// a start-up pull onto the closed seat (an engine valve that failed to open is closed
    /// again at its closing, never left open); ignored in flight, release, start-up and
    /// recovery onto the closed seat.
    pub fn request_transition(&mut self, at_s: f64) {
        let accepted = matches!(
            self.phase,
            Phase::Holding { .. }
                | Phase::Landing { .. }
                | Phase::Recovering {
                    to: Seat::Lower,
                    ..
                }
        );
        if accepted {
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
        // The observer runs where its estimate is used: in flight (and the release before it)
        // and in the start-up. Holding, landing and recovery work from the measurements, and
        // the next release or start-up resets the observer.
        let starting = matches!(self.phase, Phase::StartingUp { .. });
        let flying = matches!(self.phase, Phase::Releasing { .. } | Phase::Flight { .. });
        if starting || (self.design.is_some() && flying) {
            let (vu, vl) = self.applied_voltages();
            let currents = Some((m.current_upper_a, m.current_lower_a));
            self.observer.update(vu, vl, m.position_m, currents, dt);
        }
        let cmd = self.control(m);
        self.past_commands.copy_within(0..PAST_COMMANDS - 1, 1);
        self.past_commands[0] = cmd;
        cmd
    }

    /// Mean coil voltages over the sample that just ended: the commands issued
    /// `command_delay_s` earlier (interpolated between samples for a fractional delay).
    fn applied_voltages(&self) -> (f64, f64) {
        let lag = (self.config.command_delay_s * self.config.sample_hz).max(0.0);
        let n = (lag.floor() as usize).min(PAST_COMMANDS - 2);
        let f = (lag - n as f64).clamp(0.0, 1.0);
        let (a, b) = (self.past_commands[n], self.past_commands[n + 1]);
        (
            (1.0 - f) * a.voltage_upper_v + f * b.voltage_upper_v,
            (1.0 - f) * a.voltage_lower_v + f * b.voltage_lower_v,
        )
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
                        // The LQ reference starts at the command: the catching coil builds
                        // flux before the sensor can see the motion, and before the pulse if
                        // the plan pre-charges it.
                        self.pulse_from_s = m.time_s
                            + self.design.as_ref().map_or(0.0, |d| {
                                d.direction(seat.opposite()).reference.precharge_s
                            });
                        self.observer
                            .reset(seat, m.current_upper_a, m.current_lower_a);
                        self.log = TransitionLog {
                            command_s: m.time_s,
                            ..TransitionLog::default()
                        };
                        if self.design.is_some() {
                            self.phase = Phase::Flight {
                                to: seat.opposite(),
                                motion_start_s: m.time_s,
                            };
                            self.motion_seen = false;
                            self.pace = Pace::default();
                            self.sampler = ErrorSampler::default();
                            self.flight = FlightMarks::default();
                            self.observer
                                .set_spring(self.model.mechanical.spring_n_per_m);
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
            Phase::Releasing { from, .. } => {
                // Reverse pulse until the holding current is gone: the flux that holds the
                // armature falls at the full supply voltage instead of through the resistance.
                if self.pulse_active && m.current(from) <= 0.0 {
                    self.pulse_active = false;
                    self.log.pulse_s = m.time_s - self.pulse_from_s;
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
                let release_v = self.release_voltage(m.time_s, m.current(from), vs);
                CoilCommand::default().with(from, release_v)
            }
            Phase::Flight { to, motion_start_s } => {
                let from = to.opposite();
                if self.pulse_active && !self.precharging(m.time_s) && m.current(from) <= 0.0 {
                    self.pulse_active = false;
                    self.log.pulse_s = m.time_s - self.pulse_from_s;
                }
                let release_v = self.release_voltage(m.time_s, m.current(from), vs);
                let tau = m.time_s - motion_start_s;
                if !self.motion_seen
                    && z0 + to.direction() * m.position_m > self.config.motion_threshold_m
                {
                    self.motion_seen = true;
                    self.log.motion_start_s =
                        m.time_s - self.time_to_travel(to, self.config.motion_threshold_m);
                }
                if let (ControllerKind::Lq(settings), Some(design)) =
                    (self.config.kind, self.design.as_ref())
                {
                    let s = to.direction() * m.position_m;
                    self.flight.approach.observe(z0, m.time_s, s);
                    let marks = design.direction(to).pace_marks_s;
                    if let Some(rho) = self.pace.observe(
                        m.time_s,
                        s,
                        settings.pace_mark_m,
                        marks,
                        settings.pace_spring_share,
                    ) {
                        // The springs and the mass set the mid-stroke pace; attribute the
                        // difference to the springs, whose error matters most at the seat
                        // (docs/control.md): the law then asks rho^2 the model's forces.
                        self.observer
                            .set_spring(self.model.mechanical.spring_n_per_m * rho * rho);
                    }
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
                    self.learn(to, false);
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
                    ControllerKind::Lq(settings) => {
                        self.lq_voltage(to, &settings, m.time_s - self.log.command_s)
                    }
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
                let release_due = self
                    .pending_release_s
                    .is_some_and(|at| m.time_s + 1e-12 >= at);
                if release_due || m.time_s - since_s >= self.config.landing_s {
                    self.phase = Phase::Holding { seat };
                    self.finished = Some(self.log);
                    return self.control(m);
                }
                let v = self
                    .current_loop
                    .step(self.config.landing_current_a, m.current(seat), dt);
                CoilCommand::default().with(seat, v)
            }
            Phase::StartingUp { since_s } => {
                let gap = z0 - m.position_m;
                if gap < self.config.landing_window_m {
                    self.landing_count += 1;
                } else {
                    self.landing_count = 0;
                }
                if self.landing_count >= self.config.landing_samples {
                    self.log.landed_s = Some(m.time_s);
                    self.finish(Seat::Upper, m.time_s);
                    return self.control(m);
                }
                if m.time_s - since_s > START_UP_TIMEOUT_S {
                    self.log.failed = true;
                    self.phase = Phase::Recovering {
                        to: Seat::Upper,
                        since_s: m.time_s,
                    };
                    return self.control(m);
                }
                // One pull: from the neutral position the upper magnet, at a strong current,
                // out-pulls the springs all the way (its force grows as the gap closes faster
                // than theirs), so no swing-up is needed with this actuator; the landing is
                // hard, once. The estimate is kept up to date for the holding that follows.
                CoilCommand {
                    voltage_upper_v: self.current_law(START_UP_PULL_A, m.current_upper_a),
                    voltage_lower_v: self.current_law(0.0, m.current_lower_a),
                }
            }
            Phase::Recovering { to, since_s } => {
                let redirect = to == Seat::Lower
                    && self
                        .pending_release_s
                        .is_some_and(|at| m.time_s + 1e-12 >= at);
                if redirect {
                    self.start_up(m.time_s, m.position_m);
                    return self.control(m);
                }
                let gap = z0 - to.direction() * m.position_m;
                if gap < self.config.landing_window_m && m.time_s - since_s > 2e-3 {
                    self.finish(to, m.time_s);
                    return self.control(m);
                }
                // The start-up pull: at that current the magnet out-pulls the springs from
                // anywhere in the travel, wherever the lost armature swings.
                CoilCommand::default().with(to, self.current_law(START_UP_PULL_A, m.current(to)))
            }
        }
    }

    /// Two-stage LQ: feedforward of the planned voltage plus state feedback on the error of
    /// the observer's estimate from the reference, far or near gains by the estimated gap.
    fn lq_voltage(&mut self, to: Seat, settings: &LqSettings, since_command_s: f64) -> f64 {
        let Some(design) = self.design.as_ref() else {
            return 0.0;
        };
        let dir = design.direction(to);
        let d = to.direction();
        let z0 = self.model.mechanical.half_travel_m;
        let vs = self.model.driver.supply_v;
        let r_coil = self.model.magnet.resistance_ohm;
        let est = self.observer.state();
        let s_hat = d * est.position_m;
        let v_hat = d * est.velocity_mps;
        let i_hat = est.current(to);
        let gap_hat = z0 - s_hat;
        let near = gap_hat < dir.switch_gap_m;
        let gains = if near { &dir.near } else { &dir.far };
        // Once the sensor has seen the motion, everything is looked up by position: a plant
        // that swings faster or slower than the model meets the same flux at the same place.
        // The pace measured mid-stroke (rho) scales what is asked there: the speed by rho and,
        // taking the pace for a spring error by the settings' share, the forces by
        // rho^(2 share), so the flux by rho^share.
        let pace = self.pace.ratio();
        let flux_pace = self.pace.flux_ratio();
        let r = dir.reference.at_position(s_hat);
        let v_ref = pace * r.velocity_mps;
        if gap_hat <= APPROACH_GAP_M {
            self.flight.arrived = true;
        }

        let dt = 1.0 / self.config.sample_hz;
        if self.motion_seen {
            self.sampler
                .observe(&dir.learning, z0, dt, s_hat, v_hat, v_ref);
        }
        let learned = if settings.learning {
            self.learned.direction(to).flux_offset_wb
        } else {
            0.0
        };
        // This command acts over the sample that begins one computation delay from now. The
        // flux then is the estimate plus what the commands still in the pipeline add; it is
        // held against the plan's flux at that instant, and the plan's own flux rate over that
        // sample is fed forward (the plan's voltage of a sample is recorded at its end).
        let delay = self.config.command_delay_s;
        let pipeline = ((delay * self.config.sample_hz).round() as usize).min(PAST_COMMANDS);
        let flux_then = est.flux(to)
            + self.past_commands[..pipeline]
                .iter()
                .map(|c| (c.voltage(to) - r_coil * i_hat) * dt)
                .sum::<f64>();
        let s_then = (s_hat + v_hat.max(0.0) * delay).min(z0);
        let (flux_ref, flux_rate) = if self.motion_seen {
            let then = dir.reference.at_position(s_then);
            let end = dir
                .reference
                .at_position((s_hat + v_hat * (delay + dt)).min(z0));
            // The plan's rate at the armature's own speed there: rho^2 on pace.
            let speed_ratio = if r.velocity_mps > MIN_PACED_SPEED_MPS {
                v_hat.max(0.0) / r.velocity_mps
            } else {
                pace
            };
            (
                flux_pace * then.flux_wb,
                flux_pace * speed_ratio * (end.voltage_v - r_coil * end.current_a),
            )
        } else {
            // Before the sensor sees the motion, position says nothing: the plan by the clock
            // from the command, as it builds the catching flux at the full supply.
            let then = dir.reference.at(since_command_s + delay);
            let end = dir.reference.at(since_command_s + delay + dt);
            (then.flux_wb, end.voltage_v - r_coil * end.current_a)
        };
        let e_flux = flux_then - (flux_ref + learned);
        let e_v = if self.motion_seen { v_hat - v_ref } else { 0.0 };
        let mut u = r_coil * i_hat + flux_rate - gains.k[2] * e_flux - gains.k[1] * e_v;
        // The floor holds where the armature is when this command begins to act, against the
        // flux then: a fast approach is inside the floor's gap a sample before the estimate is.
        let gap_then = z0 - s_then;
        if self.motion_seen && gap_then < dir.floor_gap_m {
            let springs = settings.floor_margin
                * 2.0
                * self.model.mechanical.spring_n_per_m
                * flux_pace
                * flux_pace
                * s_then;
            let floor_wb = crate::reference::flux_for_force(&self.model.magnet, gap_then, springs);
            let u_floor = r_coil * i_hat + gains.k[2] * (floor_wb - flux_then);
            u = u.max(u_floor);
        }
        // Once a capture has begun it lasts until the landing: an estimate that swings back
        // above the capture speed (the model's magnet is a little stronger than the plant's
        // near the seat) would otherwise take the flux away from a stalling armature.
        if self.flight.capturing
            || (gap_hat < settings.capture_gap_m
                && self.motion_seen
                && (v_hat < dir.capture_velocity_mps
                    || v_hat < settings.capture_fraction_of_plan * v_ref))
        {
            self.flight.capturing = true;
            if !self.flight.arrived && gap_hat > CAPTURE_COUNTS_GAP_M {
                self.flight.captured = true;
            }
            // Stalling short of the seat: the magnet out-pulls the springs this close, so the
            // full supply brings the armature in instead of losing it.
            u = vs;
        }
        self.reference = Some(StateEstimate {
            position_m: d * s_hat,
            velocity_mps: d * v_ref,
            current_a: r.current_a,
        });
        self.estimate = Some(StateEstimate {
            position_m: est.position_m,
            velocity_mps: est.velocity_mps,
            current_a: i_hat,
        });
        u.clamp(-vs, vs)
    }

    /// The observer's full state (fluxes included), for diagnostics and plots.
    pub fn observed(&self) -> &crate::observer::ObservedState {
        self.observer.state()
    }

    /// The planned reference towards `to`, if this controller has one.
    pub fn planned_reference(&self, to: Seat) -> Option<&Reference> {
        self.design.as_ref().map(|d| &d.direction(to).reference)
    }

    /// How much later a flight towards `to` crosses `position_m` (travel frame) per weber of
    /// learned flux offset [s/Wb] (`Reference::offset_time_shift` of its plan); zero for a
    /// controller that does not learn.
    pub fn offset_time_shift(&self, to: Seat, position_m: f64) -> f64 {
        let (ControllerKind::Lq(settings), Some(design)) = (self.config.kind, self.design.as_ref())
        else {
            return 0.0;
        };
        if !settings.learning {
            return 0.0;
        }
        let dir = design.direction(to);
        if let Some(&(at, shift)) = dir.offset_shift.get() {
            if at == position_m {
                return shift;
            }
        }
        let shift = dir
            .reference
            .offset_time_shift(&self.model, &settings.plan, position_m);
        // Another position (a second checking lift) is computed each time, not cached.
        let _ = dir.offset_shift.set((position_m, shift));
        shift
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
        match self.config.kind {
            ControllerKind::Lq(s) if s.learning => Some(LearningStatus {
                cycles: [
                    self.learned.towards_upper.cycles,
                    self.learned.towards_lower.cycles,
                ],
                last_error_norm_m: self.last_error_norm_m,
            }),
            _ => None,
        }
    }

    /// The learned feedforward, to save (it survives a restart when loaded back).
    pub fn learned_table(&self) -> &LearnedTable {
        &self.learned
    }

    /// Loads a learned feedforward (validated: version and range).
    pub fn set_learned_table(
        &mut self,
        table: LearnedTable,
    ) -> Result<(), crate::learning::LearnedTableError> {
        table.validate()?;
        self.learned = table;
        Ok(())
    }

    /// The end of a flight towards `to`: the weighted lag of the last millimetre (reported),
    /// and, when learning, the flux offset moved against the approach-speed error by the
    /// model's sensitivity. A flight that stalled and had to be captured, or never came near,
    /// was short of energy whatever its speed said.
    fn learn(&mut self, to: Seat, landed: bool) {
        let (ControllerKind::Lq(settings), Some(design)) = (self.config.kind, self.design.as_ref())
        else {
            return;
        };
        let grid = design.direction(to).learning;
        self.last_error_norm_m = self.sampler.finish(&grid, landed);
        let speed_error = match self.flight.approach.landed_speed() {
            Some(v) if landed && !self.flight.captured => v - settings.learning_target_mps,
            _ => -settings.learning_target_mps.max(0.1),
        };
        if !settings.learning || grid.approach_sensitivity_mps_per_wb <= 1e-9 {
            return;
        }
        let d = self.learned.direction_mut(to);
        let step = (settings.learning_gain * speed_error / grid.approach_sensitivity_mps_per_wb)
            .clamp(-MAX_STEP_WB, MAX_STEP_WB);
        d.flux_offset_wb = (d.flux_offset_wb - step).clamp(-MAX_OFFSET_WB, MAX_OFFSET_WB);
        d.cycles += 1;
        d.last_error_norm_m = self.last_error_norm_m;
    }

    /// The releasing coil's voltage: the reverse pulse while it lasts, then a current loop at
    /// zero: the pulse ends a computation delay late and leaves a small negative current, which
    /// would go on pulling the armature back (the force does not care about the sign) and decay
    /// only through the leakage inductance. Before the pulse starts (a pre-charge), the holding
    /// loop goes on.
    fn release_voltage(&mut self, now_s: f64, current: f64, vs: f64) -> f64 {
        if self.precharging(now_s) {
            let dt = self.dt();
            self.current_loop
                .step(self.config.holding_current_a, current, dt)
        } else if self.pulse_active {
            -vs
        } else {
            self.current_law(0.0, current)
        }
    }

    /// [`current_law_voltage`] with this controller's model.
    fn current_law(&self, target_a: f64, measured_a: f64) -> f64 {
        current_law_voltage(
            self.model.magnet.resistance_ohm,
            self.model.driver.supply_v,
            target_a,
            measured_a,
        )
    }

    /// Whether the plan's pre-charge is still on at `now_s` (the reverse pulse waits for it).
    fn precharging(&self, now_s: f64) -> bool {
        now_s + 1e-12 < self.pulse_from_s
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
        if matches!(self.phase, Phase::Flight { .. }) {
            self.learn(seat, true);
        }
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
