//! The valve side of the engine, one valve at a time: the world a valve lives in (its plant, its
//! gas force, what its controller is told), its controller design, and [`ValveRunner`], which
//! turns each planned event into an opening and a closing commanded from the crank and the
//! valve's own running estimates of release delay and transition time.
//!
//! The in-process simulation runs one runner per valve over rayon; a valve process of the
//! multi-process service runs one runner on the commands it receives. Same inputs, same code:
//! the two give the same transitions.

use camless_control::{ControllerConfig, ControllerKind};
use camless_engine::{
    Blowdown, Crank, EngineConfig, EventAction, OperatingPoint, ScheduleError, Scheduler,
    ValveCommand, ValveKind, ValveTiming,
};
use camless_physics::{Contact, Seat};
use camless_testbench::{
    BlowdownGas, ControllerChoice, DesignCache, GasForce, RunError, Scenario, Session, Testbench,
    TransitionOutcome, TransitionTrace, DEFAULT_METHOD,
};

use crate::{EventKind, EventRecord, LearnedTiming, Snapshot};

/// Points of the same profile handed to an exhaust valve's controller (its belief holds 8).
const BELIEF_PROFILE_POINTS: usize = 8;
/// The controller plans for this multiple of the blowdown the scheduler's profile gives. Too
/// little, and a flight short of energy stalls off the seat; too much, and it arrives too fast
/// and bounces. Chosen on the I4 at 1500 rpm, load 0.6, 200 cycles (`camless sim`, the plant
/// blowing down along its actual lift), failed transitions of 6400, seed 1 / seed 2, with this
/// constant changed (at 9f4b3d9, the openings still planned like the closings): 0.95: 159 / 0,
/// 1.0: 0 / 0, 1.05: 83 / 80, 1.1: 700 / 862 (bounces). With the observer of commit c3c8198:
/// 282 / 2, 0 / 0, 168 / 61 and 1295 / 1488; 0.95 gave 609 / 2 before the capture reached
/// 1 mm off the seat. The law flies its plan closely
/// (docs/control.md): it needs no more than the profile. The law of commit 9d8eb18, which
/// built the catching flux 0.25 ms late, needed 1.1.
pub const BLOWDOWN_PLAN_MARGIN: f64 = 1.0;
/// Weight of a new measurement in a valve's running timing estimates. A transition's time
/// varies from one event to the next (an exhaust closing after a late opening is released from
/// the landing current): a lighter weight averages that out. Timing error p99 on the I4 at
/// 1500 rpm, load 0.6, 200 cycles (`camless sim`), seed 1 / seed 2: gain 0.5 1.032 / 0.897 deg,
/// 0.3 0.984 / 0.841, 0.2 0.983 / 0.803; 0.3 still follows a change within a few events.
pub const ESTIMATE_GAIN: f64 = 0.3;
/// Shortest measuring window of a transition [s] (when commands crowd each other).
pub const MIN_WINDOW_S: f64 = 0.1e-3;

/// What a valve needs of one planned event: the scheduler's command reduced to the fields the
/// valve side uses (what a valve process receives over the bus).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EventTargets {
    /// Index in `EngineConfig::valve_ids`.
    pub valve_index: usize,
    pub cycle: u64,
    /// Engine crank angle at which the valve is to leave the closed seat [deg].
    pub open_deg: f64,
    /// Engine crank angle at which the valve is to land on the closed seat again [deg].
    pub close_deg: f64,
    /// The scheduler degraded the event (infeasible as requested).
    pub degraded: bool,
    /// The scheduler's piston-valve clearance check flagged the event.
    pub clearance_flag: bool,
}

impl From<&ValveCommand> for EventTargets {
    fn from(c: &ValveCommand) -> Self {
        Self {
            valve_index: c.valve_index,
            cycle: c.cycle,
            open_deg: c.open_deg,
            close_deg: c.close_deg,
            degraded: c.action == EventAction::Degraded,
            clearance_flag: c.clearance.interferes,
        }
    }
}

/// An engine valve's transition is late when it touches the target seat more than this after
/// its running estimates (release delay plus transition) say it would [s].
pub const LATE_MARGIN_S: f64 = 1.0e-3;

/// The scenario every valve starts from: seeded for the simulation, no gas force (intake
/// valves keep it so).
pub fn plain_world(scenario: &Scenario, seed: u64) -> Scenario {
    let mut base = scenario.clone();
    base.seed = seed;
    base.gas = GasForce::none();
    base.model_gas = GasForce::none();
    base
}

/// The blowdown valve `index` opens against at the first of the first `cycles` cycles that
/// commands it (the scheduler's plan, made here as the scheduler makes it), `None` for an
/// intake valve or a valve not commanded: the gas force a valve's world is built for.
pub fn first_planned_gas(
    config: &EngineConfig,
    point: OperatingPoint,
    cycles: u64,
    index: usize,
) -> Result<Option<Blowdown>, ScheduleError> {
    let mut scheduler = Scheduler::new(config.clone(), config.valve_timing())?;
    for c in 0..cycles {
        let plan = scheduler.plan_cycle(c, point)?;
        if let Some(cmd) = plan.commands.iter().find(|c| c.valve_index == index) {
            return Ok(cmd.gas);
        }
    }
    Ok(None)
}

/// The world of one valve: `plain` (from [`plain_world`]), and for an exhaust valve the
/// blowdown it opens against, handed both to the plant (as a lift profile) and to the
/// controller, which plans its catching flux for it (with fewer points and
/// [`BLOWDOWN_PLAN_MARGIN`]) over the lift the scheduler's `timing` assumes.
pub fn valve_world(
    plain: &Scenario,
    kind: ValveKind,
    gas: Option<&Blowdown>,
    timing: &ValveTiming,
) -> Scenario {
    let mut world = plain.clone();
    if let (ValveKind::Exhaust, Some(blowdown)) = (kind, gas) {
        let full_lift_m = 2.0 * plain.model.mechanical.half_travel_m;
        let transition_s = timing.transition_s;
        let profile = |points, scale: f64| GasForce {
            blowdown: None,
            force_n: None,
            profile: Some(
                blowdown
                    .lift_profile(full_lift_m, transition_s, points)
                    .into_iter()
                    .map(|(lift_mm, force_n)| (lift_mm, scale * force_n))
                    .collect(),
            ),
        };
        // The plant's cylinder blows down through the valve as it actually opens (a slow
        // opening meets less force at a given lift than the scheduler's 3.6 ms lift assumes);
        // the controller is told the scheduler's profile over the lift.
        world.gas = GasForce {
            blowdown: Some(BlowdownGas {
                force_n: blowdown.force_at_evo_n(),
                tau_ms: blowdown.tau_s * 1e3,
            }),
            force_n: None,
            profile: None,
        };
        world.model_gas = profile(BELIEF_PROFILE_POINTS, BLOWDOWN_PLAN_MARGIN);
    }
    world
}

/// The contact velocity an engine valve's opening plan asks for [m/s], softer than the valve's
/// default (`ReferencePlan`, 0.2 m/s, which its closings keep): nothing times the landing on
/// the open seat. Measured on the I4 at 1500 rpm, load 0.6, 200 cycles (`camless sim`), when
/// the events were timed by the departure and the touch (seeds 1-5): the intake openings
/// land at 0.201 m/s (seed 1) instead of 0.332 with the closings' 0.3 of then, the timing error
/// p99 the same to 0.01 deg, no transition failed. With this constant at 0.1: 0.172 m/s, but at
/// 3000 rpm (seed 1, 100 cycles) one intake opening took 4.7 ms and was not resting on its
/// seat at the end of its window (3 failures with the events after it; none at 0.15 or 0.3).
/// The exhaust openings do not change: against the blowdown their plan asks for a harder
/// landing until it flies instead of creeping (0.45 m/s, docs/control.md).
pub const ENGINE_OPENING_PLAN_CONTACT_MPS: f64 = 0.15;

/// The contact velocity an engine valve's closing plan asks for [m/s], with `lq` (whose own
/// plan asks 0.2 m/s) and `lq-learn` (0.1) alike. At 0.1 m/s one exhaust closing of seed 3
/// (`lq-learn`, cycle 0) stalled and came 1 ms late at 1500 rpm and load 0.6. `lq` kept its 0.2
/// while a 160 V rail, with the controller believing 180 V, failed one valve's exhaust closings
/// 80 times in 100 cycles at 0.15 (7 at 0.2); since the controller reads the rail
/// (`sensors.supply` of the scenario) none fails at either. At 0.15 the I4 at 1500 rpm and load
/// 0.6 lands at 0.219 m/s with `lq` instead of 0.242 over 200 cycles of seed 1 (seeds 2-5:
/// 0.202-0.235 instead of 0.223-0.256), no transition failing there, at full load, in the rpm
/// sweeps at loads 0.6 and 1, at 160 and 200 V, with 10 um of noise or the PWM drive
/// (docs/sim.md).
pub const ENGINE_CLOSING_PLAN_CONTACT_MPS: f64 = 0.15;

/// An engine valve's capture speed without gas [m/s]: a stall inside 1 mm of the seat is
/// caught at 0.1 m/s instead of the bench's 0.2, which pulled soft landings in hard; openings
/// against the blowdown keep 0.2 (`LqSettings::gas_capture_velocity_mps`: at 0.1 the
/// full-load exhaust openings fail, 53 of 1920 transitions in 60 cycles of seed 1).
pub const ENGINE_CAPTURE_VELOCITY_MPS: f64 = 0.1;

/// An engine valve's flux-floor gap without gas [m]: the floor holds the magnet above the
/// springs only over the last 20 um instead of the bench's 45 um, which braked soft landings
/// into the seat; without it (0) some plants' intake valves bounced (seed 4: 7 of 6400).
pub const ENGINE_FLOOR_GAP_M: f64 = 20e-6;

/// The learning gain of an engine valve (`lq-learn`; the bench's is 0.6,
/// `LqSettings::learning_gain`). An engine valve learns over hundreds of cycles, and each
/// change the learning makes to a flight moves its closing edge, which the valve's running
/// estimates follow a cycle late: at 3000 rpm and load 0.6 (100 cycles, seeds 1-3) the timing
/// error p99 is 1.84 degrees on average at 0.3 against 2.17 at 0.6 (seed 1 before the edge
/// estimates followed the learning's changes: 1.49 against 2.08, and 1.22 at 0.15 but landing
/// harder, 0.149 m/s against 0.146). At 1500 rpm and load 0.6, 200 cycles, 0.143 m/s instead
/// of 0.146, no transition failing.
pub const ENGINE_LEARNING_GAIN: f64 = 0.3;

/// Inside this gap an engine valve's observer reads the gap from the coil current too
/// (`observer::SelfSensing`, docs/control.md "Noise near the seat"): the velocity estimate's
/// noise drives the catching flux there.
pub const ENGINE_SELF_SENSING_GAP_M: f64 = 0.5e-3;

/// The controller configuration of an engine valve: `controller`'s, its openings planned at
/// [`ENGINE_OPENING_PLAN_CONTACT_MPS`] and its closings at [`ENGINE_CLOSING_PLAN_CONTACT_MPS`],
/// the softer capture and floor of transitions without gas, self-sensing near the seat, and
/// the learning gain [`ENGINE_LEARNING_GAIN`] (an LQ controller; open loop unchanged). What
/// these bought (docs/sim.md, 2026-12-24): the I4 at 1500 rpm, load 0.6, 200 cycles, seeds
/// 1-5, from 0.241-0.278 to 0.202-0.235 m/s with `lq` and to 0.137-0.153 with `lq-learn`
/// (0.177 on seed 1 before), no transition failing.
pub fn engine_controller_config(controller: ControllerChoice) -> ControllerConfig {
    let mut config = controller.config();
    if let ControllerKind::Lq(settings) = &mut config.kind {
        settings.plan.opening_contact_velocity_mps = Some(ENGINE_OPENING_PLAN_CONTACT_MPS);
        settings.plan.contact_velocity_mps = ENGINE_CLOSING_PLAN_CONTACT_MPS;
        settings.learning_gain = ENGINE_LEARNING_GAIN;
        settings.capture_velocity_mps = ENGINE_CAPTURE_VELOCITY_MPS;
        settings.floor_gap_m = ENGINE_FLOOR_GAP_M;
        settings.observer.self_sensing = Some(camless_control::observer::SelfSensing {
            gap_m: ENGINE_SELF_SENSING_GAP_M,
            ..Default::default()
        });
    }
    config
}

/// The controller design of a valve in `world`, and whether it is planned for the world's gas
/// force. Where no catching plan exists for that force (the magnet cannot make up its work),
/// the controller is designed for `plain` (told nothing) and flies in `world` all the same.
/// Designs come from `designs` where they were made before.
pub fn valve_bench<'a>(
    world: &'a Scenario,
    plain: &'a Scenario,
    controller: ControllerChoice,
    designs: &DesignCache,
) -> Result<(Testbench<'a>, bool), RunError> {
    let told = world.model_gas != GasForce::none();
    let config = engine_controller_config(controller);
    match Testbench::with_config_in(world, controller, config, designs) {
        Ok(bench) => Ok((bench, told)),
        Err(RunError::Design(_)) if told => {
            let mut bench = Testbench::with_config_in(plain, controller, config, designs)?;
            bench.scenario = world;
            Ok((bench, false))
        }
        Err(e) => Err(e),
    }
}

/// The timing estimates a valve starts from, [opening, closing]: its controller's plans (an
/// exhaust opening against the blowdown takes longer than a closing), or the scheduler's
/// default timing for a controller without plans. Both edges are the checking lift off the
/// closed (upper) seat: in a plan's travel frame (from -z0 to the target at +z0) the opening's
/// leaves its start, the closing's reaches its target.
fn planned_estimates(session: &Session<'_>, checking_lift_m: f64) -> [Estimates; 2] {
    let z0 = session.plant_params().mechanical.half_travel_m;
    let d = ValveTiming::default();
    let planned = |to: Seat, edge_m: f64, default_edge_s: f64| {
        let r = session.controller().planned_reference(to);
        r.map_or(
            Estimates {
                release_s: d.release_delay_s,
                transition_s: d.transition_s,
                edge_s: default_edge_s,
            },
            |r| Estimates {
                release_s: r.release_delay_s,
                transition_s: r.transition_s,
                edge_s: r.time_at_position(edge_m),
            },
        )
    };
    [
        planned(Seat::Lower, -z0 + checking_lift_m, d.release_delay_s),
        planned(
            Seat::Upper,
            z0 - checking_lift_m,
            d.release_delay_s + d.transition_s,
        ),
    ]
}

/// One valve of the engine: its closed-loop session and its running timing estimates.
#[derive(Debug, Clone)]
pub struct ValveRunner<'a> {
    /// The controller's name (`ControllerChoice::name`) and the seed of the simulated plant
    /// (its spread and sensor noise), which its memory records.
    controller: &'static str,
    plant_seed: u64,
    session: Session<'a>,
    crank: Crank,
    index: usize,
    name: String,
    gas_at_open_n: f64,
    window_s: f64,
    checking_lift_m: f64,
    opening: Estimates,
    closing: Estimates,
    /// The loop of the last transition, recorded when tracing is on.
    trace: Option<TransitionTrace>,
    /// How much later the edge of an opening and of a closing comes per weber of learned flux
    /// offset [s/Wb] (`ValveController::offset_time_shift`).
    offset_shifts: [f64; 2],
}

impl<'a> ValveRunner<'a> {
    /// Valve `index` (its run index: plant spread and sensor noise follow from it and the
    /// world's seed) held on the closed seat at time 0. Its timing estimates start from its
    /// controller's plans (an exhaust opening against the blowdown takes a millisecond longer
    /// than a closing), or from the scheduler's default timing for a controller without plans.
    /// `gas_at_open_n` is only reported; `window_s` is the longest measuring window of a
    /// transition. Its events are timed where the lift crosses `checking_lift_m` (the edges of
    /// docs/sim.md); the edge estimates start where the plans cross it, or at the departure
    /// and the touch of the default timing.
    pub fn new(
        bench: &Testbench<'a>,
        index: usize,
        name: &str,
        crank: Crank,
        gas_at_open_n: f64,
        window_s: f64,
        checking_lift_m: f64,
    ) -> Result<Self, RunError> {
        let mut session = bench.session(index as u64, DEFAULT_METHOD, Seat::Upper)?;
        session.set_timing_gap(Some(checking_lift_m));
        let [opening, closing] = planned_estimates(&session, checking_lift_m);
        let offset_shifts = offset_shifts(&session, checking_lift_m);
        Ok(Self {
            offset_shifts,
            controller: bench.controller.name(),
            plant_seed: bench.scenario.seed,
            session,
            crank,
            index,
            name: name.to_string(),
            gas_at_open_n,
            window_s,
            checking_lift_m,
            opening,
            closing,
            trace: None,
        })
    }

    /// Moves the valve into `bench`'s world, which differs from its own only in the gas force
    /// (`gas_at_open_n` at EVO, reported): the plant, the controller's state and what it has
    /// learned carry over, and the running estimates move by as much as the plans differ
    /// (they keep what this valve has learned about itself against its plan).
    pub fn enter(&mut self, bench: &Testbench<'a>, gas_at_open_n: f64) -> Result<(), RunError> {
        let before = planned_estimates(&self.session, self.checking_lift_m);
        self.session.enter(bench)?;
        let after = planned_estimates(&self.session, self.checking_lift_m);
        self.offset_shifts = offset_shifts(&self.session, self.checking_lift_m);
        for (estimate, (b, a)) in [&mut self.opening, &mut self.closing]
            .into_iter()
            .zip(before.into_iter().zip(after))
        {
            estimate.release_s += a.release_s - b.release_s;
            estimate.transition_s += a.transition_s - b.transition_s;
            estimate.edge_s += a.edge_s - b.edge_s;
        }
        self.gas_at_open_n = gas_at_open_n;
        Ok(())
    }

    /// Records every transition's loop from now on (or stops): [`ValveRunner::last_trace`].
    /// Tracing changes no result.
    pub fn set_tracing(&mut self, on: bool) {
        self.trace = on.then(TransitionTrace::default);
    }

    /// The loop of the last transition flown, if tracing is on.
    pub fn last_trace(&self) -> Option<&TransitionTrace> {
        self.trace.as_ref()
    }

    /// The valve's session (plant, controller, clock).
    pub fn session(&self) -> &Session<'a> {
        &self.session
    }

    /// What this valve has learned of itself, to be saved: its running estimates against its
    /// controller's plans, and the controller's learned table.
    pub fn memory(&self) -> ValveMemory {
        let planned = planned_estimates(&self.session, self.checking_lift_m);
        let against_plan = |e: &Estimates, p: &Estimates| EstimatesAgainstPlan {
            release_ms: (e.release_s - p.release_s) * 1e3,
            transition_ms: (e.transition_s - p.transition_s) * 1e3,
            edge_ms: (e.edge_s - p.edge_s) * 1e3,
        };
        ValveMemory {
            version: VALVE_MEMORY_VERSION,
            valve: self.name.clone(),
            plant_seed: self.plant_seed,
            controller: self.controller.to_string(),
            opening: against_plan(&self.opening, &planned[0]),
            closing: against_plan(&self.closing, &planned[1]),
            learned: *self.session.controller().learned_table(),
        }
    }

    /// Goes on from `memory` (saved by [`ValveRunner::memory`] of this valve under the same
    /// controller): the running estimates are this valve's plans plus what it had learned
    /// against them, so a memory from another operating point (another blowdown) still
    /// applies; the learned table is the controller's again.
    pub fn restore(&mut self, memory: &ValveMemory) -> Result<(), MemoryError> {
        memory.check(&self.name, self.plant_seed, self.controller)?;
        self.session
            .controller_mut()
            .set_learned_table(memory.learned)
            .map_err(MemoryError::Learned)?;
        let planned = planned_estimates(&self.session, self.checking_lift_m);
        for (estimate, (p, m)) in [&mut self.opening, &mut self.closing]
            .into_iter()
            .zip(planned.iter().zip([&memory.opening, &memory.closing]))
        {
            *estimate = Estimates {
                release_s: p.release_s + m.release_ms * 1e-3,
                transition_s: p.transition_s + m.transition_ms * 1e-3,
                edge_s: p.edge_s + m.edge_ms * 1e-3,
            };
        }
        Ok(())
    }

    /// Index of the valve in the engine.
    pub fn index(&self) -> usize {
        self.index
    }

    /// Holds the valve where it is until `t_s` (nothing if that is past).
    pub fn hold_until(&mut self, t_s: f64) {
        self.session.hold_until(t_s);
    }

    /// The armature rests on the closed (upper) seat.
    pub fn closed(&self) -> bool {
        self.session.plant_state().contact == Contact::Seated(Seat::Upper)
    }

    /// The running estimates now [ms].
    pub fn learned(&self) -> LearnedTiming {
        LearnedTiming {
            open_release_delay_ms: self.opening.release_s * 1e3,
            open_transition_ms: self.opening.transition_s * 1e3,
            close_release_delay_ms: self.closing.release_s * 1e3,
            close_transition_ms: self.closing.transition_s * 1e3,
            open_edge_ms: self.opening.edge_s * 1e3,
            close_edge_ms: self.closing.edge_s * 1e3,
        }
    }

    /// Flies one event: the opening (the lift rises through the checking lift at the open
    /// angle) and the closing (it falls through it at the close angle), each commanded from the
    /// crank and the estimates, which each measured transition updates. `next` is the valve's
    /// following event, if there is one: its opening bounds the closing's measuring window.
    pub fn fly(&mut self, event: &EventTargets, next: Option<&EventTargets>) -> [EventRecord; 2] {
        self.fly_traced(event, next, None)
    }

    /// [`ValveRunner::fly`], keeping a copy of the session before each transition whose window
    /// may reach the traced span (which starts at `trace.0`).
    pub(crate) fn fly_traced(
        &mut self,
        event: &EventTargets,
        next: Option<&EventTargets>,
        mut trace: Option<(f64, &mut Vec<Snapshot<'a>>)>,
    ) -> [EventRecord; 2] {
        let opening = self.open_traced(event, &mut trace);
        let closing = self.close_traced(event, next, &mut trace);
        [opening, closing]
    }

    /// Half a controller sample [s]. A command takes effect at the first controller sample at
    /// or after the time it is given for; asking half a sample early makes that the sample
    /// nearest the ideal instant, so the sampling adds no bias to the timing error.
    fn half_sample_s(&self) -> f64 {
        0.5 * self.session.sample_period_s()
    }

    /// When the opening of `event` is commanded, from the estimates now [s].
    pub fn open_command_s(&self, event: &EventTargets) -> f64 {
        self.crank.time_at(event.open_deg) - self.opening.edge_s - self.half_sample_s()
    }

    /// When the closing of `event` is commanded, from the estimates now [s].
    pub fn close_command_s(&self, event: &EventTargets) -> f64 {
        self.crank.time_at(event.close_deg) - self.closing.edge_s - self.half_sample_s()
    }

    /// The opening of `event` alone (the first half of [`ValveRunner::fly`]).
    pub fn open(&mut self, event: &EventTargets) -> EventRecord {
        self.open_traced(event, &mut None)
    }

    /// The closing of `event` alone (the second half of [`ValveRunner::fly`]), after its
    /// opening.
    pub fn close(&mut self, event: &EventTargets, next: Option<&EventTargets>) -> EventRecord {
        self.close_traced(event, next, &mut None)
    }

    fn open_traced(
        &mut self,
        event: &EventTargets,
        trace: &mut Option<(f64, &mut Vec<Snapshot<'a>>)>,
    ) -> EventRecord {
        let t_open = self.open_command_s(event);
        let t_close = self.close_command_s(event);
        let w = (t_close - t_open).min(self.window_s).max(MIN_WINDOW_S);
        let before = self.learned_offset_wb(Seat::Lower);
        let o = self.transition(Seat::Lower, t_open, w, trace);
        self.opening.learn(&o, o.leave_mark_ms);
        let change = self.learned_offset_wb(Seat::Lower) - before;
        self.opening.follow_offset(change, self.offset_shifts[0]);
        self.record(event, EventKind::Open, &o, self.gas_at_open_n)
    }

    fn close_traced(
        &mut self,
        event: &EventTargets,
        next: Option<&EventTargets>,
        trace: &mut Option<(f64, &mut Vec<Snapshot<'a>>)>,
    ) -> EventRecord {
        let t_close = self.close_command_s(event);
        let w = next.map_or(self.window_s, |e| {
            (self.open_command_s(e) - t_close)
                .min(self.window_s)
                .max(MIN_WINDOW_S)
        });
        let before = self.learned_offset_wb(Seat::Upper);
        let o = self.transition(Seat::Upper, t_close, w, trace);
        self.closing.learn(&o, o.arrive_mark_ms);
        let change = self.learned_offset_wb(Seat::Upper) - before;
        self.closing.follow_offset(change, self.offset_shifts[1]);
        self.record(event, EventKind::Close, &o, 0.0)
    }

    /// The learned flux offset of the flights towards `to` [Wb].
    fn learned_offset_wb(&self, to: Seat) -> f64 {
        self.session
            .controller()
            .learned_table()
            .direction(to)
            .flux_offset_wb
    }

    /// A restart: holds on to `t_s`, then puts the armature at rest in the neutral position
    /// with both coils off (what a restarted valve process finds) and starts up onto the closed
    /// seat. Returns the start-up time [s], `None` if it did not hold within `limit_s`.
    pub fn restart_from_neutral(&mut self, t_s: f64, limit_s: f64) -> Option<f64> {
        self.session.hold_until(t_s);
        self.session.start_up_from_neutral(limit_s)
    }

    fn transition(
        &mut self,
        target: Seat,
        requested_s: f64,
        window_s: f64,
        trace: &mut Option<(f64, &mut Vec<Snapshot<'a>>)>,
    ) -> TransitionOutcome {
        // The command lands on the next controller sample: allow a millisecond for it.
        let snap = trace
            .as_ref()
            .filter(|(from_s, _)| requested_s + window_s + 1e-3 >= *from_s)
            .map(|_| self.session.clone());
        // Late is against what this valve expects of itself (the estimates its commands are
        // timed by), not the bench's fixed deadline: an exhaust opening against the blowdown
        // takes longer, and is on time all the same.
        self.session.set_deadlines(
            self.opening.release_s + self.opening.transition_s + LATE_MARGIN_S,
            self.closing.release_s + self.closing.transition_s + LATE_MARGIN_S,
        );
        let o = self
            .session
            .transition_to(target, requested_s, window_s, self.trace.as_mut());
        if let (Some((_, list)), Some(session)) = (trace.as_mut(), snap) {
            list.push(Snapshot {
                session,
                command: Some((target, requested_s, o.command_s, window_s)),
            });
        }
        o
    }

    fn record(
        &self,
        e: &EventTargets,
        kind: EventKind,
        o: &TransitionOutcome,
        gas_force_n: f64,
    ) -> EventRecord {
        let crank = &self.crank;
        let depart_s = o.release_delay_ms.map(|r| o.command_s + r * 1e-3);
        let touch_s = match (depart_s, o.transition_ms) {
            (Some(d), Some(t)) => Some(d + t * 1e-3),
            _ => None,
        };
        let depart_deg = depart_s.map(|t| crank.angle_at(t));
        let touch_deg = touch_s.map(|t| crank.angle_at(t));
        let edge_deg =
            |mark_ms: Option<f64>| mark_ms.map(|m| crank.angle_at(o.command_s + m * 1e-3));
        let (target_deg, actual_deg) = match kind {
            EventKind::Open => (e.open_deg, edge_deg(o.leave_mark_ms)),
            EventKind::Close => (e.close_deg, edge_deg(o.arrive_mark_ms)),
        };
        EventRecord {
            valve_index: e.valve_index,
            valve: self.name.clone(),
            cycle: e.cycle,
            kind,
            target_deg,
            command_s: o.command_s,
            command_deg: crank.angle_at(o.command_s),
            depart_deg,
            touch_deg,
            actual_deg,
            timing_error_deg: actual_deg.map(|a| a - target_deg),
            release_delay_ms: o.release_delay_ms,
            transition_ms: o.transition_ms,
            contact_velocity_mps: o.contact_velocity_mps,
            energy_j: o.energy_j,
            gas_force_n,
            degraded: e.degraded,
            clearance_flag: kind == EventKind::Open && e.clearance_flag,
            failures: o.failures,
        }
    }
}

/// Running estimate: `old + gain (new - old)`.
fn update(old: &mut f64, new: Option<f64>) {
    if let Some(x) = new {
        *old += ESTIMATE_GAIN * (x - *old);
    }
}

/// Version of the [`ValveMemory`] layout; a memory of another version is refused.
pub const VALVE_MEMORY_VERSION: u32 = 1;

/// The largest difference from its plan a saved estimate may have [ms]: a valve whose flights
/// differ from their plans by more has failed, and its memory is not to be trusted.
pub const MAX_ESTIMATE_AGAINST_PLAN_MS: f64 = 10.0;

/// What one engine valve has learned of itself, saved by its process (as TOML) so that a
/// restart, after a crash or between runs, goes on from it instead of from its plans.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatesAgainstPlan {
    /// Running estimate minus the plan's: release delay, transition time, time to the edge
    /// (the checking lift) from the command [ms].
    pub release_ms: f64,
    pub transition_ms: f64,
    pub edge_ms: f64,
}

/// See [`EstimatesAgainstPlan`]: the memory of one valve.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValveMemory {
    pub version: u32,
    /// The valve's name (`c1.in1`), the seed its simulated plant was drawn with (a memory is
    /// of one plant) and the controller that learned it (`lq-learn`).
    pub valve: String,
    pub plant_seed: u64,
    pub controller: String,
    pub opening: EstimatesAgainstPlan,
    pub closing: EstimatesAgainstPlan,
    /// The controller's learned feedforward (zero for a controller that does not learn).
    pub learned: camless_control::LearnedTable,
}

/// Why a valve memory was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MemoryError {
    #[error("valve memory version {found}, expected {expected}: delete it to start afresh")]
    Version { found: u32, expected: u32 },
    #[error("valve memory of valve {found}, this is valve {expected}")]
    Valve { found: String, expected: String },
    #[error(
        "valve memory of the plant of seed {found}, this run's plants are of seed {expected}: \
         give this run its own state directory"
    )]
    Plant { found: u64, expected: u64 },
    #[error(
        "valve memory learned by controller {found}, this valve flies {expected}: delete it or \
         give this run its own state directory"
    )]
    Controller { found: String, expected: String },
    #[error(
        "valve memory field {field} = {value} ms: expected a finite value within \
         +-{MAX_ESTIMATE_AGAINST_PLAN_MS} ms of the plan"
    )]
    Estimate { field: &'static str, value: f64 },
    #[error("valve memory: {0}")]
    Learned(camless_control::LearnedTableError),
}

impl ValveMemory {
    /// Checks a loaded memory against the valve and controller it is for.
    pub fn check(&self, valve: &str, plant_seed: u64, controller: &str) -> Result<(), MemoryError> {
        if self.version != VALVE_MEMORY_VERSION {
            return Err(MemoryError::Version {
                found: self.version,
                expected: VALVE_MEMORY_VERSION,
            });
        }
        if self.valve != valve {
            return Err(MemoryError::Valve {
                found: self.valve.clone(),
                expected: valve.to_string(),
            });
        }
        if self.plant_seed != plant_seed {
            return Err(MemoryError::Plant {
                found: self.plant_seed,
                expected: plant_seed,
            });
        }
        if self.controller != controller {
            return Err(MemoryError::Controller {
                found: self.controller.clone(),
                expected: controller.to_string(),
            });
        }
        for (field, value) in [
            ("opening.release_ms", self.opening.release_ms),
            ("opening.transition_ms", self.opening.transition_ms),
            ("opening.edge_ms", self.opening.edge_ms),
            ("closing.release_ms", self.closing.release_ms),
            ("closing.transition_ms", self.closing.transition_ms),
            ("closing.edge_ms", self.closing.edge_ms),
        ] {
            if !(value.is_finite() && value.abs() <= MAX_ESTIMATE_AGAINST_PLAN_MS) {
                return Err(MemoryError::Estimate { field, value });
            }
        }
        self.learned.validate().map_err(MemoryError::Learned)
    }
}

/// One direction's running estimates, from the command [s].
#[derive(Debug, Clone, Copy)]
struct Estimates {
    release_s: f64,
    transition_s: f64,
    /// To the edge (the lift through the checking lift), what the command is timed by.
    edge_s: f64,
}

/// How much later the edge of an opening and of a closing comes per weber of learned flux
/// offset, [opening, closing] [s/Wb]: the edges as in [`planned_estimates`] (the opening's
/// leaves the closed seat, the closing's reaches it).
fn offset_shifts(session: &Session<'_>, checking_lift_m: f64) -> [f64; 2] {
    let z0 = session.plant_params().mechanical.half_travel_m;
    let c = session.controller();
    [
        c.offset_time_shift(Seat::Lower, -z0 + checking_lift_m),
        c.offset_time_shift(Seat::Upper, z0 - checking_lift_m),
    ]
}

impl Estimates {
    /// Moves the edge estimate by what a change of the learned flux offset does to the next
    /// flight (`edge_s_per_wb`): the learning changes the flight the valve times its next
    /// command by, which the estimate would otherwise learn a flight late. The transition
    /// estimate, which lateness is judged by, is left to the measurements: against the
    /// blowdown every opening is captured and the learning's offset grows without making the
    /// flight as much faster as the model says (moved too, the estimate fell behind the
    /// flights: 4 of the 800 exhaust openings of 100 cycles at 1500 rpm and full load were late).
    fn follow_offset(&mut self, change_wb: f64, edge_s_per_wb: f64) {
        self.edge_s += edge_s_per_wb * change_wb;
    }

    /// Updates them from one transition whose edge came `edge_ms` after its command: the
    /// release delay and the edge whenever the valve was held when commanded (a departure, and
    /// the lift through the checking lift, are measured whether the catch works or not), the
    /// transition time from a transition that landed and held (late or not).
    fn learn(&mut self, o: &TransitionOutcome, edge_ms: Option<f64>) {
        let f = &o.failures;
        if !f.not_held {
            update(&mut self.release_s, o.release_delay_ms.map(|x| x * 1e-3));
            update(&mut self.edge_s, edge_ms.map(|x| x * 1e-3));
        }
        // A late flight still landed and held: its time is what the valve does now (lateness
        // is judged against this estimate, so leaving it out would freeze a wrong one).
        if !(f.not_held || f.no_catch || f.bounce) {
            update(&mut self.transition_s, o.transition_ms.map(|x| x * 1e-3));
        }
    }
}
