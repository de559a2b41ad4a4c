//! The closed loop of one valve: a spread plant, its driver and sensors, and a
//! [`ValveController`], stepped at the controller's sample rate with the computation delay;
//! each transition measured from the plant's true seat events.

use crate::scenario::{Scenario, ScenarioError};
use crate::seeds::{self, Stream};
use camless_control::valve::{DesignError, LqDesign};
use camless_control::{
    CoilCommand, ControllerConfig, ControllerKind, LqSettings, Measurement, OpenLoopCatch, Phase,
    StateEstimate, ValveController,
};
use camless_physics::{
    ActuatorParams, ActuatorState, CoilDriver, Contact, Method, PlantInput, Seat, SeatEvent, Sensor,
};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::VecDeque;
use std::ops::Range;
use std::sync::Arc;

/// Actions closer in time than this are one instant [s] (periods are tens of microseconds; the
/// sums of step lengths drift by far less).
const SAME_INSTANT_S: f64 = 1e-10;
/// While a gas force profile acts on a free armature, the plant is advanced in pieces of at
/// most this length [s] and the profile re-evaluated at every piece (the plant input is held
/// constant over a piece). Otherwise pieces run from one controller or sensor instant to the
/// next, and bounce and peak current are read from every integrator step.
pub const GAS_PROFILE_STEP_S: f64 = 10e-6;
/// How long to wait after a transition window for the controller to hold on a seat again [s].
const SETTLE_LIMIT_S: f64 = 50e-3;
/// The recorded trace starts this long before the command [s].
const TRACE_BEFORE_S: f64 = 0.5e-3;

/// The integrator of the runner: Dormand-Prince at 1e-9 relative error, steps up to 50 us in
/// flight (one controller sample; unbounded while seated, and exact where the seated coils'
/// inductances are constant). Over 20 runs it is within 1e-5 m/s and 1e-5 ms of RK4 at 0.1 us,
/// closer than RK4 at 1 us, and about 7 times faster (docs/scenarios.md).
pub const DEFAULT_METHOD: Method = Method::DormandPrince {
    tolerance: 1e-9,
    max_step_s: 50e-6,
};

/// Which controller drives the valve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ControllerChoice {
    /// The paper's one-step catching voltage (tau1, tau2, duty).
    OpenLoop(OpenLoopCatch),
    /// Two-stage LQ feedback with the nonlinear observer.
    Lq,
    /// LQ with cycle-to-cycle learning feedforward.
    LqLearn,
}

impl ControllerChoice {
    /// The name on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            ControllerChoice::OpenLoop(_) => "open-loop",
            ControllerChoice::Lq => "lq",
            ControllerChoice::LqLearn => "lq-learn",
        }
    }

    /// Whether the controller learns from cycle to cycle (and so gets warm-up cycles).
    pub fn learns(&self) -> bool {
        matches!(self, ControllerChoice::LqLearn)
    }

    /// The controller's configuration.
    pub fn config(&self) -> ControllerConfig {
        ControllerConfig::new(match *self {
            ControllerChoice::OpenLoop(ol) => ControllerKind::OpenLoop(ol),
            ControllerChoice::Lq => ControllerKind::lq(),
            ControllerChoice::LqLearn => ControllerKind::lq_learn(),
        })
    }
}

/// LQ designs already made, by everything a design is made from (the controller's model, its
/// settings, sample rate and computation delay: [`LqDesign::new`] is a pure function of them).
/// A design takes a tenth of a second or more (an exhaust valve's plan for its blowdown is found
/// by bisection), and a robustness grid (one model for all its plants) or an rpm sweep (one
/// blowdown for all its speeds) asks for the same ones again and again. The key is the inputs'
/// `Debug` text, which writes every f64 exactly (it tells -0 from +0), so a design is reused only
/// for inputs equal bit for bit and the results are those of designing afresh. Failed designs
/// are not kept.
#[derive(Debug, Default)]
pub struct DesignCache {
    designs: std::sync::Mutex<Vec<(String, Arc<LqDesign>)>>,
}

impl DesignCache {
    pub fn new() -> Self {
        Self::default()
    }

    /// The design for these inputs: the one made before, or a new one (kept).
    pub fn design(
        &self,
        model: &ActuatorParams,
        settings: LqSettings,
        sample_hz: f64,
        command_delay_s: f64,
    ) -> Result<Arc<LqDesign>, DesignError> {
        let key = format!("{model:?}|{settings:?}|{sample_hz:?}|{command_delay_s:?}");
        let lock = || self.designs.lock().unwrap_or_else(|e| e.into_inner());
        let kept = |designs: &[(String, Arc<LqDesign>)]| {
            designs
                .iter()
                .find(|(k, _)| *k == key)
                .map(|(_, d)| d.clone())
        };
        if let Some(d) = kept(&lock()) {
            return Ok(d);
        }
        // Designed outside the lock: threads designing other worlds do not wait for this one.
        // Two threads that made the same design keep the first (the same bits either way).
        let design = Arc::new(LqDesign::new(model, settings, sample_hz, command_delay_s)?);
        let mut designs = lock();
        if let Some(d) = kept(&designs) {
            return Ok(d);
        }
        designs.push((key, design.clone()));
        Ok(design)
    }

    /// How many designs it holds.
    pub fn len(&self) -> usize {
        self.designs.lock().unwrap_or_else(|e| e.into_inner()).len()
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A controller prepared for a scenario: its configuration and, for LQ, the design (references
/// and gains) for the scenario's model, made once and shared by every run, since the
/// controller's belief does not change from run to run.
#[derive(Debug, Clone)]
pub struct Testbench<'a> {
    pub scenario: &'a Scenario,
    pub controller: ControllerChoice,
    pub config: ControllerConfig,
    design: Option<Arc<LqDesign>>,
}

impl<'a> Testbench<'a> {
    pub fn new(scenario: &'a Scenario, controller: ControllerChoice) -> Result<Self, RunError> {
        Self::with_config(scenario, controller, controller.config())
    }

    /// A controller of kind `controller` with settings of its own (weights, plan, learning):
    /// for studies of the design. The delay and the gas belief still come from the scenario.
    pub fn with_config(
        scenario: &'a Scenario,
        controller: ControllerChoice,
        config: ControllerConfig,
    ) -> Result<Self, RunError> {
        Self::with_config_in(scenario, controller, config, &DesignCache::new())
    }

    /// [`Testbench::with_config`], taking the design from `cache` where it was made before.
    pub fn with_config_in(
        scenario: &'a Scenario,
        controller: ControllerChoice,
        mut config: ControllerConfig,
        cache: &DesignCache,
    ) -> Result<Self, RunError> {
        // The controller knows its own computation delay (its hardware), not the plant.
        config.command_delay_s = scenario.control_delay_us * 1e-6;
        if let ControllerKind::Lq(settings) = &mut config.kind {
            // What the controller is told about the gas force against opening.
            settings.plan.opening_gas = scenario.model_gas.belief();
        }
        let design = match config.kind {
            ControllerKind::Lq(settings) => Some(cache.design(
                &scenario.controller_model(),
                settings,
                config.sample_hz,
                config.command_delay_s,
            )?),
            _ => None,
        };
        Ok(Self {
            scenario,
            controller,
            config,
            design,
        })
    }

    /// The LQ design the controllers share (None for open loop).
    pub fn lq_design(&self) -> Option<&LqDesign> {
        self.design.as_deref()
    }

    /// A controller of this kind holding on `seat`.
    fn controller_on(&self, seat: Seat) -> Result<ValveController, RunError> {
        Ok(match &self.design {
            Some(d) => ValveController::with_design(
                self.config,
                self.scenario.controller_model(),
                seat,
                d.clone(),
            ),
            None => ValveController::new(self.config, self.scenario.controller_model(), seat)?,
        })
    }

    /// Run `run`'s valve in closed loop, held on `start`.
    pub fn session(&self, run: u64, method: Method, start: Seat) -> Result<Session<'a>, RunError> {
        Session::new(self, run, method, start)
    }

    /// Warm-up cycles a run gets under `options`.
    pub fn warmup_cycles(&self, options: &RunOptions) -> u32 {
        warmup_cycles(self.scenario, &self.controller, options)
    }

    /// Run `run`: warm-up cycles, then the measured transition.
    pub fn run(&self, run: u64, options: &RunOptions) -> Result<RunResult, RunError> {
        run_inner(self, run, options, None)
    }

    /// [`Self::run`] with the trace of the measured transition.
    pub fn run_traced(
        &self,
        run: u64,
        options: &RunOptions,
    ) -> Result<(RunResult, TransitionTrace), RunError> {
        let mut trace = TransitionTrace::default();
        let result = run_inner(self, run, options, Some(&mut trace))?;
        Ok((result, trace))
    }

    /// The runs `runs` in parallel (rayon's current pool), results in run order: the same
    /// output for any number of threads. The first error in run order, if any.
    pub fn run_many(
        &self,
        runs: Range<u64>,
        options: &RunOptions,
    ) -> Result<Vec<RunResult>, RunError> {
        let results: Vec<Result<RunResult, RunError>> =
            runs.into_par_iter().map(|k| self.run(k, options)).collect();
        results.into_iter().collect()
    }
}

/// Which way the measured transition goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Upper (closed) seat to lower (open), against the gas force.
    Opening,
    /// Lower seat to upper.
    Closing,
}

impl Direction {
    /// The seat the transition leaves.
    pub fn from_seat(self) -> Seat {
        match self {
            Direction::Opening => Seat::Upper,
            Direction::Closing => Seat::Lower,
        }
    }

    /// The transition leaving `seat`.
    pub fn leaving(seat: Seat) -> Self {
        match seat {
            Seat::Upper => Direction::Opening,
            Seat::Lower => Direction::Closing,
        }
    }
}

/// Settings of a run that are not the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunOptions {
    pub direction: Direction,
    /// Warm-up cycles before the measured transition; `None`: the scenario's
    /// `learning_cycles` for a learning controller, 0 for the others.
    pub warmup_cycles: Option<u32>,
    pub method: Method,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            direction: Direction::Opening,
            warmup_cycles: None,
            method: DEFAULT_METHOD,
        }
    }
}

/// Why a run could not be made (a failed transition is a result, not an error).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The controller could not be designed for the scenario's model.
    #[error("designing the controller for the scenario's model")]
    Design(#[from] DesignError),
    /// A session cannot enter a world that differs from its own in more than the gas force.
    #[error(
        "a session can move only to a world that differs in its gas force, not to scenario {to:?}"
    )]
    OtherWorld { to: String },
    /// The controller could not take the other world's design.
    #[error(transparent)]
    Retarget(#[from] camless_control::RetargetError),
}

/// How a transition failed; several can hold at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Failures {
    /// The armature was not resting on the start seat at the command.
    pub not_held: bool,
    /// The target seat was not touched within the window, or the armature does not rest on it
    /// at the end of the window.
    pub no_catch: bool,
    /// After the first touch the armature got farther from the seat than `bounce_mm`.
    pub bounce: bool,
    /// The first touch came after `deadline_ms`.
    pub late: bool,
}

impl Failures {
    pub fn any(&self) -> bool {
        self.not_held || self.no_catch || self.bounce || self.late
    }

    /// The kinds that hold, joined by '+', or "none".
    pub fn describe(&self) -> String {
        let kinds: Vec<&str> = [
            (self.not_held, "not_held"),
            (self.no_catch, "no_catch"),
            (self.bounce, "bounce"),
            (self.late, "late"),
        ]
        .iter()
        .filter(|k| k.0)
        .map(|k| k.1)
        .collect();
        if kinds.is_empty() {
            "none".to_string()
        } else {
            kinds.join("+")
        }
    }
}

/// What one transition achieved, measured on the true plant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TransitionOutcome {
    pub direction: Direction,
    /// Simulated time of the command [s].
    pub command_s: f64,
    /// Command to the plant's departure from the start seat [ms].
    pub release_delay_ms: Option<f64>,
    /// Departure to the first touch of the target seat [ms].
    pub transition_ms: Option<f64>,
    /// Speed towards the target seat at its first touch [m/s].
    pub contact_velocity_mps: Option<f64>,
    /// Net electrical energy from the supply into both coils over the window [J].
    pub energy_j: f64,
    /// Highest coil current (either coil) over the window [A].
    pub peak_current_a: f64,
    /// Farthest from the target seat after the first touch [mm].
    pub max_rebound_mm: Option<f64>,
    pub failures: Failures,
    /// The controller's weighted learning error after this transition [m], if it learns.
    pub error_norm_m: Option<f64>,
    /// Command to where the armature first got [`Session::set_timing_gap`] away from the start
    /// seat [ms] (an engine's opening edge at its checking lift); `None` without a timing gap
    /// or where it never got that far.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub leave_mark_ms: Option<f64>,
    /// Command to where the armature first came within the timing gap of the target seat [ms]
    /// (an engine's closing edge at its checking lift).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arrive_mark_ms: Option<f64>,
}

/// One run: the measured transition after the warm-up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RunResult {
    pub run: u64,
    pub warmup_transitions: u32,
    pub warmup_failures: u32,
    #[serde(flatten)]
    pub outcome: TransitionOutcome,
    /// The true plant of this run (after the spread).
    #[serde(skip)]
    pub plant: ActuatorParams,
}

/// One recorded instant of the closed loop; voltages are what the coils get from this instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TraceSample {
    pub time_s: f64,
    pub position_m: f64,
    pub velocity_mps: f64,
    pub current_upper_a: f64,
    pub current_lower_a: f64,
    /// The position the controller last read [m].
    pub measured_position_m: f64,
    pub voltage_upper_v: f64,
    pub voltage_lower_v: f64,
    pub gas_force_n: f64,
    pub estimate: Option<StateEstimate>,
    pub reference: Option<StateEstimate>,
}

/// The trace of one transition, from shortly before the command to the end of its window.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TransitionTrace {
    pub command_s: f64,
    pub samples: Vec<TraceSample>,
}

/// What is watched during a transition window.
#[derive(Debug, Clone, Copy)]
struct Monitor {
    from: Seat,
    to: Seat,
    depart_s: Option<f64>,
    touch: Option<(f64, f64)>,
    max_rebound_m: f64,
    peak_current_a: f64,
    /// The timing gap [m] and where the path first crossed it leaving `from` and arriving at
    /// `to` [s].
    timing_gap_m: Option<f64>,
    leave_s: Option<f64>,
    arrive_s: Option<f64>,
}

/// A point of the armature's path: time [s], position [m], velocity [m/s].
#[derive(Debug, Clone, Copy)]
struct PathPoint {
    t: f64,
    z: f64,
    v: f64,
}

impl PathPoint {
    fn of(s: &ActuatorState) -> Self {
        Self {
            t: s.time_s,
            z: s.position_m,
            v: s.velocity_mps,
        }
    }

    /// The path at a seat event, arriving and leaving: a departure at rest both ways, a touch
    /// at its impact velocity, then at rest or rebounding at `restitution` times it.
    fn at_event(e: &SeatEvent, z0: f64, restitution: f64) -> (Self, Self) {
        let (t, seat, v_in, v_out) = match *e {
            SeatEvent::Depart { time_s, seat, .. } => (time_s, seat, 0.0, 0.0),
            SeatEvent::Touch {
                time_s,
                seat,
                impact_velocity_mps,
                rebound,
            } => {
                let d = seat.direction();
                let out = if rebound {
                    -d * restitution * impact_velocity_mps
                } else {
                    0.0
                };
                (time_s, seat, d * impact_velocity_mps, out)
            }
        };
        let z = seat.direction() * z0;
        (Self { t, z, v: v_in }, Self { t, z, v: v_out })
    }
}

/// Where `g` (of the position) first reaches 0 between `a` and `b` (g(a) < 0 <= g(b)), on
/// the cubic Hermite interpolant of the two points: the plant's path between two controller
/// instants is smooth (a seat event splits the interval), and over 50 us the cubic is
/// within a nanometre of it.
fn hermite_crossing(a: PathPoint, b: PathPoint, g: impl Fn(f64) -> f64) -> f64 {
    let h = b.t - a.t;
    let z = |s: f64| {
        let (s2, s3) = (s * s, s * s * s);
        (2.0 * s3 - 3.0 * s2 + 1.0) * a.z
            + (s3 - 2.0 * s2 + s) * h * a.v
            + (-2.0 * s3 + 3.0 * s2) * b.z
            + (s3 - s2) * h * b.v
    };
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if g(z(mid)) >= 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    a.t + hi * h
}

impl Monitor {
    /// Looks for the timing-gap crossings on the path segment `a` to `b` (free flight).
    fn cross(&mut self, z0: f64, a: PathPoint, b: PathPoint) {
        let Some(gap) = self.timing_gap_m else {
            return;
        };
        let gap_to = |seat: Seat, z: f64| z0 - seat.direction() * z;
        let (from, to) = (self.from, self.to);
        if self.leave_s.is_none() && gap_to(from, a.z) < gap && gap_to(from, b.z) >= gap {
            self.leave_s = Some(hermite_crossing(a, b, |z| gap_to(from, z) - gap));
        }
        if self.arrive_s.is_none() && gap_to(to, a.z) > gap && gap_to(to, b.z) <= gap {
            self.arrive_s = Some(hermite_crossing(a, b, |z| gap - gap_to(to, z)));
        }
    }
}

/// One valve in its world: plant, driver, sensors, controller, and the clock that ties them.
/// Transitions follow each other on the same plant and controller (learning carries over).
#[derive(Debug, Clone)]
pub struct Session<'a> {
    scenario: &'a Scenario,
    run: u64,
    plant: camless_physics::Actuator,
    driver: CoilDriver,
    ctrl: ValveController,
    position: Sensor,
    current_upper: Sensor,
    current_lower: Sensor,
    tick_s: f64,
    next_tick: u64,
    position_period_s: f64,
    next_position: u64,
    current_period_s: f64,
    next_current: u64,
    delay_s: f64,
    held: Measurement,
    pending: VecDeque<(f64, CoilCommand)>,
    active: CoilCommand,
    /// The scenario's gas force acts (an opening, until its touch).
    gas_on: bool,
    seat: Seat,
    /// Late-failure deadlines from the command [s], (opening, closing); `None`: the scenario's.
    deadlines_s: Option<(f64, f64)>,
    /// Distance from a seat whose crossing the outcomes time [m] (`None`: not timed).
    timing_gap_m: Option<f64>,
}

impl<'a> Session<'a> {
    /// Run `run` of `scenario`: its spread plant held on `start` at the controller's holding
    /// current, sensors seeded for the run, the controller holding too.
    pub fn new(
        bench: &Testbench<'a>,
        run: u64,
        method: Method,
        start: Seat,
    ) -> Result<Self, RunError> {
        let scenario = bench.scenario;
        let config = bench.config;
        let plant_params = scenario.plant_for_run(run)?;
        let state = ActuatorState::held(&plant_params, start, config.holding_current_a);
        let plant = camless_physics::Actuator::new(plant_params, state, method);
        let driver = CoilDriver::new(plant_params.driver, scenario.drive);
        let sensor = |p, stream| Sensor::new(p, seeds::seed(scenario.seed, run, stream));
        let tick_s = 1.0 / config.sample_hz;
        let delay_s = scenario.control_delay_us * 1e-6;
        // Commands in flight at once: one per tick within the delay.
        let capacity = (delay_s / tick_s).ceil() as usize + 2;
        Ok(Self {
            scenario,
            run,
            plant,
            driver,
            ctrl: bench.controller_on(start)?,
            position: sensor(scenario.sensors.position, Stream::Position),
            current_upper: sensor(scenario.sensors.current, Stream::CurrentUpper),
            current_lower: sensor(scenario.sensors.current, Stream::CurrentLower),
            tick_s,
            next_tick: 0,
            position_period_s: scenario.sensors.position.period_s(),
            next_position: 0,
            current_period_s: scenario.sensors.current.period_s(),
            next_current: 0,
            delay_s,
            held: Measurement::default(),
            pending: VecDeque::with_capacity(capacity),
            active: CoilCommand::default(),
            gas_on: false,
            seat: start,
            deadlines_s: None,
            timing_gap_m: None,
        })
    }

    /// Moves this valve into `bench`'s world: its gas force, and its controller's configuration
    /// and design (planned for that gas force), keeping the plant's state, the sensors, the
    /// clock and what the controller has learned. The world must differ from the session's
    /// only in its gas force (true and told): an engine's exhaust valve whose blowdown changes
    /// between events. Only between transitions.
    pub fn enter(&mut self, bench: &Testbench<'a>) -> Result<(), RunError> {
        let mut same = bench.scenario.clone();
        same.gas = self.scenario.gas.clone();
        same.model_gas = self.scenario.model_gas.clone();
        if same != *self.scenario {
            return Err(RunError::OtherWorld {
                to: bench.scenario.name.clone(),
            });
        }
        self.ctrl.retarget(bench.config, bench.design.clone())?;
        self.scenario = bench.scenario;
        Ok(())
    }

    /// Judges lateness by deadlines of its own, from the command [s], one for openings and one
    /// for closings, instead of the scenario's `transition.deadline_ms` (an engine valve is
    /// late against its own planned flight, which a gas force lengthens).
    pub fn set_deadlines(&mut self, opening_s: f64, closing_s: f64) {
        self.deadlines_s = Some((opening_s, closing_s));
    }

    /// Times every transition from now on also where the armature is `gap_m` from a seat
    /// ([`TransitionOutcome::leave_mark_ms`], [`TransitionOutcome::arrive_mark_ms`]): an
    /// engine times its valve events at a checking lift. Observing only: the integration is
    /// the same.
    pub fn set_timing_gap(&mut self, gap_m: Option<f64>) {
        self.timing_gap_m = gap_m;
    }

    /// The late-failure deadline of a transition in `direction`, from the command [s].
    pub fn deadline_s(&self, direction: Direction) -> f64 {
        match (self.deadlines_s, direction) {
            (Some((opening, _)), Direction::Opening) => opening,
            (Some((_, closing)), Direction::Closing) => closing,
            (None, _) => self.scenario.transition.deadline_ms * 1e-3,
        }
    }

    /// The controller's sample period [s]: commands take effect on its samples.
    pub fn sample_period_s(&self) -> f64 {
        self.tick_s
    }

    pub fn run_index(&self) -> u64 {
        self.run
    }

    /// The controller (for its learning status, estimates, phase).
    pub fn controller(&self) -> &ValveController {
        &self.ctrl
    }

    /// Puts the armature at rest in the neutral mid position with both coils off (a power-up,
    /// or a valve process restarted while its armature had fallen off the seat), asks the
    /// controller to start up onto the closed seat, and runs until it holds there. Returns the
    /// time that took [s], or `None` if it did not within `limit_s`.
    pub fn start_up_from_neutral(&mut self, limit_s: f64) -> Option<f64> {
        let t0 = self.plant.state.time_s;
        self.plant.state = ActuatorState {
            time_s: t0,
            ..ActuatorState::free(0.0, 0.0)
        };
        self.pending.clear();
        self.active = CoilCommand::default();
        self.ctrl.start_up(t0, 0.0);
        while self.plant.state.time_s < t0 + limit_s {
            if let Phase::Holding { seat: Seat::Upper } = self.ctrl.phase() {
                if self.plant.state.contact == Contact::Seated(Seat::Upper) {
                    self.seat = Seat::Upper;
                    return Some(self.plant.state.time_s - t0);
                }
            }
            let t = self.plant.state.time_s + 0.5e-3;
            self.advance_until(t, None, None);
        }
        None
    }

    /// Runs the closed loop on to `t_s` with nothing commanded: the valve holds where it is
    /// (an engine valve between its events, or a deactivated one). Nothing if `t_s` is past.
    pub fn hold_until(&mut self, t_s: f64) {
        self.advance_until(t_s, None, None);
    }

    /// The controller, to load a learned table into it.
    pub fn controller_mut(&mut self) -> &mut ValveController {
        &mut self.ctrl
    }

    /// The true plant parameters of this run.
    pub fn plant_params(&self) -> &ActuatorParams {
        &self.plant.params
    }

    /// The plant state now.
    pub fn plant_state(&self) -> &ActuatorState {
        &self.plant.state
    }

    /// The seat the valve rests on (or was last sent to).
    pub fn seat(&self) -> Seat {
        self.seat
    }

    /// Holds on the current seat for the scenario's hold time, commands a transition to the
    /// other seat and measures it over the window. A transition that follows a failed one first
    /// waits (up to 50 ms) for the controller to hold on a seat again, and starts from there.
    /// With `trace`, records from 0.5 ms before the command to the window end.
    pub fn transition(&mut self, trace: Option<&mut TransitionTrace>) -> TransitionOutcome {
        self.settle();
        let setup = self.scenario.transition;
        let hold_end = self.plant.state.time_s + setup.hold_before_ms * 1e-3;
        self.transition_commanded(hold_end, setup.window_ms * 1e-3, trace, None)
    }

    /// A transition onto `target`, commanded at the first controller sample at or after
    /// `command_s` and measured over `window_s` (an engine's valve side: open means the lower
    /// seat, closed the upper). If at that sample the valve already rests on `target` (an
    /// earlier transition failed and the valve got there after all), nothing is commanded: the
    /// outcome is a `not_held` failure with no flight, and the valve stays where it is, so the
    /// transitions after it keep their direction.
    pub fn transition_to(
        &mut self,
        target: Seat,
        command_s: f64,
        window_s: f64,
        trace: Option<&mut TransitionTrace>,
    ) -> TransitionOutcome {
        self.transition_commanded(command_s, window_s, trace, Some(target))
    }

    fn transition_commanded(
        &mut self,
        not_before_s: f64,
        window_s: f64,
        trace: Option<&mut TransitionTrace>,
        target: Option<Seat>,
    ) -> TransitionOutcome {
        let setup = self.scenario.transition;
        let k_cmd = (not_before_s / self.tick_s - 1e-9)
            .ceil()
            .max(self.next_tick as f64) as u64;
        let command_s = k_cmd as f64 * self.tick_s;
        let mut trace = trace;
        if let Some(t) = trace.as_deref_mut() {
            t.command_s = command_s;
            t.samples.clear();
            let n = (TRACE_BEFORE_S + window_s) / GAS_PROFILE_STEP_S; // enough for any pieces
            t.samples.reserve(n as usize + 16);
        }
        let trace_from = command_s - TRACE_BEFORE_S;
        if trace_from > self.plant.state.time_s {
            self.advance_until(trace_from, None, None);
        }
        self.advance_until(command_s, None, trace.as_deref_mut());
        if let Some(target) = target {
            let resting = self.plant.state.contact == Contact::Seated(target)
                && self.ctrl.phase() == Phase::Holding { seat: target };
            if resting {
                self.seat = target;
                return TransitionOutcome {
                    direction: Direction::leaving(target.opposite()),
                    command_s,
                    release_delay_ms: None,
                    transition_ms: None,
                    contact_velocity_mps: None,
                    energy_j: 0.0,
                    peak_current_a: 0.0,
                    max_rebound_mm: None,
                    failures: Failures {
                        not_held: true,
                        ..Failures::default()
                    },
                    error_norm_m: self.ctrl.learning().map(|l| l.last_error_norm_m),
                    leave_mark_ms: None,
                    arrive_mark_ms: None,
                };
            }
            self.seat = target.opposite();
        }
        let from = self.seat;
        let to = from.opposite();
        let direction = Direction::leaving(from);
        let not_held = self.plant.state.contact != Contact::Seated(from);
        self.ctrl.request_transition(command_s);
        let energy0 = self.plant.state.energy_j;
        self.gas_on = direction == Direction::Opening;
        self.plant.state.blowdown_exposure_s = 0.0;
        self.plant.take_excursion();
        let mut monitor = Monitor {
            from,
            to,
            depart_s: None,
            touch: None,
            max_rebound_m: 0.0,
            peak_current_a: 0.0,
            timing_gap_m: self.timing_gap_m,
            leave_s: None,
            arrive_s: None,
        };
        let window_end = command_s + window_s;
        self.advance_until(window_end, Some(&mut monitor), trace.as_deref_mut());
        if let Some(t) = trace {
            t.samples.push(self.sample());
        }
        self.gas_on = false;
        let resting = self.plant.state.contact == Contact::Seated(to);
        let energy_j = self.plant.state.energy_j - energy0;
        let touched = monitor.touch;
        let failures = Failures {
            not_held,
            no_catch: touched.is_none() || !resting,
            bounce: touched.is_some() && monitor.max_rebound_m > setup.bounce_mm * 1e-3,
            late: touched.is_some_and(|(t, _)| t - command_s > self.deadline_s(direction)),
        };
        self.seat = to;
        let _ = self.ctrl.take_transition_log();
        TransitionOutcome {
            direction,
            command_s,
            release_delay_ms: monitor.depart_s.map(|t| (t - command_s) * 1e3),
            transition_ms: match (monitor.depart_s, touched) {
                (Some(d), Some((t, _))) => Some((t - d) * 1e3),
                _ => None,
            },
            contact_velocity_mps: touched.map(|(_, v)| v),
            energy_j,
            peak_current_a: monitor.peak_current_a,
            max_rebound_mm: touched.map(|_| monitor.max_rebound_m * 1e3),
            failures,
            error_norm_m: self.ctrl.learning().map(|l| l.last_error_norm_m),
            leave_mark_ms: monitor.leave_s.map(|t| (t - command_s) * 1e3),
            arrive_mark_ms: monitor.arrive_s.map(|t| (t - command_s) * 1e3),
        }
    }

    /// Runs on until the controller holds on a seat with the armature resting on it (or the
    /// limit passes), and takes that seat as the valve's. Nothing to do after a good landing.
    fn settle(&mut self) {
        let target = self.seat;
        let limit = self.plant.state.time_s + SETTLE_LIMIT_S;
        loop {
            if let Phase::Holding { seat } = self.ctrl.phase() {
                if self.plant.state.contact == Contact::Seated(seat) {
                    self.seat = seat;
                    return;
                }
            }
            if self.plant.state.time_s >= limit {
                self.seat = match self.plant.state.contact {
                    Contact::Seated(s) => s,
                    Contact::Free => target,
                };
                return;
            }
            let t = self.plant.state.time_s + 1e-3;
            self.advance_until(t, None, None);
        }
    }

    /// The recorded instant now.
    fn sample(&self) -> TraceSample {
        let s = &self.plant.state;
        let u = self.input();
        TraceSample {
            time_s: s.time_s,
            position_m: s.position_m,
            velocity_mps: s.velocity_mps,
            current_upper_a: s.current_upper_a,
            current_lower_a: s.current_lower_a,
            measured_position_m: self.held.position_m,
            voltage_upper_v: self.driver.clip(u.voltage_upper_v),
            voltage_lower_v: self.driver.clip(u.voltage_lower_v),
            gas_force_n: u.gas_force_at(self.plant.state.blowdown_exposure_s),
            estimate: self.ctrl.estimate(),
            reference: self.ctrl.reference(),
        }
    }

    /// What acts on the plant from now: the applied command and the gas force here (a
    /// blowdown decays inside the plant's steps, with the exposure it integrates).
    fn input(&self) -> PlantInput {
        let z0 = self.plant.params.mechanical.half_travel_m;
        let gas = if self.gas_on {
            self.scenario
                .gas
                .plant_input(z0 - self.plant.state.position_m)
        } else {
            PlantInput::default()
        };
        PlantInput {
            voltage_upper_v: self.active.voltage_upper_v,
            voltage_lower_v: self.active.voltage_lower_v,
            ..gas
        }
    }

    /// Carries out every sensor sample, command application and controller tick due at the
    /// plant's time, in that order: a command with zero delay acts at its own sample.
    fn due_actions(&mut self) {
        let now = self.plant.state.time_s + SAME_INSTANT_S;
        let s = self.plant.state;
        while self.next_position as f64 * self.position_period_s <= now {
            self.held.position_m = self.position.measure(s.position_m);
            self.next_position += 1;
        }
        while self.next_current as f64 * self.current_period_s <= now {
            self.held.current_upper_a = self.current_upper.measure(s.current_upper_a);
            self.held.current_lower_a = self.current_lower.measure(s.current_lower_a);
            self.next_current += 1;
        }
        self.apply_due(now);
        while self.next_tick as f64 * self.tick_s <= now {
            let t = self.next_tick as f64 * self.tick_s;
            self.held.time_s = t;
            let cmd = self.ctrl.step(&self.held);
            self.pending.push_back((t + self.delay_s, cmd));
            self.next_tick += 1;
        }
        self.apply_due(now);
    }

    fn apply_due(&mut self, now: f64) {
        while let Some(&(at, cmd)) = self.pending.front() {
            if at > now {
                break;
            }
            self.active = cmd;
            self.pending.pop_front();
        }
    }

    /// The next instant something happens (a sample, a tick, a command reaching the coil), the
    /// monitoring step, or `t_end`.
    /// The next instant something happens: a controller sample, a sensor sample, a command
    /// taking effect, or `t_end`; with `fine`, at most [`GAS_PROFILE_STEP_S`] on (while a gas force
    /// profile acts).
    fn next_instant(&self, t_end: f64, fine: bool) -> f64 {
        let now = self.plant.state.time_s;
        let mut next = if fine {
            t_end.min(now + GAS_PROFILE_STEP_S)
        } else {
            t_end
        };
        next = next.min(self.next_tick as f64 * self.tick_s);
        next = next.min(self.next_position as f64 * self.position_period_s);
        next = next.min(self.next_current as f64 * self.current_period_s);
        if let Some(&(at, _)) = self.pending.front() {
            next = next.min(at);
        }
        next
    }

    /// Advances the closed loop to `t_end`; what is due at `t_end` itself is left to the next
    /// call. No allocation unless a trace is recorded.
    fn advance_until(
        &mut self,
        t_end: f64,
        mut monitor: Option<&mut Monitor>,
        mut trace: Option<&mut TransitionTrace>,
    ) {
        while t_end - self.plant.state.time_s > SAME_INSTANT_S {
            self.due_actions();
            if let Some(t) = trace.as_deref_mut() {
                t.samples.push(self.sample());
            }
            let now = self.plant.state.time_s;
            // The integration runs from one controller or sensor instant to the next (the
            // monitor reads the plant's extremes over every step, a trace samples at the
            // instants), except that a gas force profile over the lift is re-evaluated every
            // GAS_PROFILE_STEP_S of flight (a constant force and a blowdown act inside the
            // plant's steps). Nothing that only observes changes the integration.
            let fine = self.gas_on
                && self.scenario.gas.varies_with_lift()
                && self.plant.state.contact == Contact::Free;
            let next = self.next_instant(t_end, fine);
            let input = self.input();
            let before = PathPoint::of(&self.plant.state);
            let events = self.driver.drive(&mut self.plant, next - now, &input);
            let Some(m) = monitor.as_deref_mut() else {
                continue;
            };
            let z0 = self.plant.params.mechanical.half_travel_m;
            let restitution = self.plant.params.mechanical.restitution;
            // The path in pieces between the seat events, for the timing gap's crossings: each
            // event ends one piece and starts the next. Only after the departure from the start
            // seat, as the release delay and the transition time: an armature not resting
            // there when commanded has no edges.
            let mut a = before;
            for e in events.iter() {
                let (at_seat, after) = PathPoint::at_event(e, z0, restitution);
                if m.depart_s.is_some() {
                    m.cross(z0, a, at_seat);
                }
                a = after;
                match *e {
                    SeatEvent::Depart { time_s, seat, .. }
                        if seat == m.from && m.depart_s.is_none() =>
                    {
                        m.depart_s = Some(time_s);
                    }
                    SeatEvent::Touch {
                        time_s,
                        seat,
                        impact_velocity_mps,
                        ..
                    } if seat == m.to && m.touch.is_none() => {
                        m.touch = Some((time_s, impact_velocity_mps));
                        // The cylinder has blown down once the valve is open.
                        self.gas_on = false;
                    }
                    _ => {}
                }
            }
            if m.depart_s.is_some() {
                m.cross(z0, a, PathPoint::of(&self.plant.state));
            }
            // Over the interval's steps; the positions count from the last touch in it.
            let x = self.plant.take_excursion();
            if m.touch.is_some() {
                let gap = match m.to {
                    Seat::Upper => z0 - x.min_position_m,
                    Seat::Lower => z0 + x.max_position_m,
                };
                m.max_rebound_m = m.max_rebound_m.max(gap);
            }
            m.peak_current_a = m.peak_current_a.max(x.peak_current_a);
        }
    }
}

/// Warm-up cycles a run gets under `options`.
pub fn warmup_cycles(scenario: &Scenario, controller: &ControllerChoice, o: &RunOptions) -> u32 {
    o.warmup_cycles.unwrap_or(if controller.learns() {
        scenario.transition.learning_cycles
    } else {
        0
    })
}

fn run_inner(
    bench: &Testbench<'_>,
    run: u64,
    options: &RunOptions,
    trace: Option<&mut TransitionTrace>,
) -> Result<RunResult, RunError> {
    let start = options.direction.from_seat();
    let mut session = bench.session(run, options.method, start)?;
    let cycles = bench.warmup_cycles(options);
    let mut warmup_transitions = 0;
    let mut warmup_failures = 0;
    let mut warm = |session: &mut Session<'_>| {
        let o = session.transition(None);
        warmup_transitions += 1;
        warmup_failures += u32::from(o.failures.any());
    };
    for _ in 0..cycles {
        warm(&mut session);
        warm(&mut session);
    }
    // A failed warm-up can leave the valve on the other seat: one more transition brings it
    // back, so the measured one always goes the requested way.
    if session.seat() != start {
        warm(&mut session);
    }
    let outcome = session.transition(trace);
    Ok(RunResult {
        run,
        warmup_transitions,
        warmup_failures,
        outcome,
        plant: *session.plant_params(),
    })
}

/// Run `run` of `scenario` with `controller` (see [`Testbench::run`]).
pub fn run(
    scenario: &Scenario,
    controller: &ControllerChoice,
    run: u64,
    options: &RunOptions,
) -> Result<RunResult, RunError> {
    Testbench::new(scenario, *controller)?.run(run, options)
}

/// [`run`] with the trace of the measured transition.
pub fn run_traced(
    scenario: &Scenario,
    controller: &ControllerChoice,
    run: u64,
    options: &RunOptions,
) -> Result<(RunResult, TransitionTrace), RunError> {
    Testbench::new(scenario, *controller)?.run_traced(run, options)
}

/// The runs `runs` in parallel, results in run order (see [`Testbench::run_many`]); the
/// controller is designed once for all of them.
pub fn run_many(
    scenario: &Scenario,
    controller: &ControllerChoice,
    runs: Range<u64>,
    options: &RunOptions,
) -> Result<Vec<RunResult>, RunError> {
    Testbench::new(scenario, *controller)?.run_many(runs, options)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hermite_crossing_is_exact_on_a_cubic_path() {
        // z(t) = 1e-3 + 2 t - 3e3 t^2 + 4e6 t^3 over 50 us: a cubic is its own Hermite
        // interpolant, so the crossing of z = z(30 us) is found to the bisection's resolution.
        let z = |t: f64| 1e-3 + 2.0 * t - 3e3 * t * t + 4e6 * t * t * t;
        let v = |t: f64| 2.0 - 6e3 * t + 12e6 * t * t;
        let point = |t: f64| PathPoint {
            t,
            z: z(t),
            v: v(t),
        };
        let (a, b) = (point(0.0), point(50e-6));
        let level = z(30e-6);
        let t = hermite_crossing(a, b, |x| x - level);
        assert!((t - 30e-6).abs() < 1e-15, "{t}");
    }
}
