//! The in-process simulation of a whole camless engine (issue 4): the crank-angle scheduler
//! plans every cycle at one operating point, and every valve is one closed-loop testbench
//! [`Session`] whose valve side turns the planned target angles into transition commands from
//! the crank and its own running estimates of release delay and transition time.
//!
//! - One session per valve, run index = valve index, so each valve has its own plant (the
//!   scenario's spread) and sensor noise, seeded by [`SimOptions::seed`].
//! - Valves run in parallel over rayon (`par_iter` over valve indices, results collected in
//!   valve order): the report is identical for any number of threads.
//! - Edges follow docs/engine.md: the open angle is where the valve *leaves* the closed seat,
//!   the close angle where it *lands* on it again. The opening is commanded the learned release
//!   delay before the open angle; the closing the learned release delay plus transition time
//!   before the close angle. The timing error of an edge is the actual crank angle of the seat
//!   event (departure for an opening, touch for a closing) minus its target.
//! - Exhaust valves open against the scheduler's blowdown, handed to the plant as the
//!   testbench's lift-profile gas force (the scenario's `[gas]` is replaced: exhaust valves get
//!   the blowdown, intake valves none).
//!
//! Pure computation: no I/O, no clock. Progress, if wanted, goes through a callback.

use camless_engine::{
    Blowdown, Crank, CyclePlan, Diagnostics, EngineConfig, OperatingPoint, ProfileError,
    ScheduleError, Scheduler, SpeedProfile, ValveCommand, ValveCounts, ValveKind, CYCLE_DEG,
};
use camless_physics::Seat;
use camless_testbench::{
    ControllerChoice, DesignCache, Failures, RunError, Scenario, Session, Stat, Testbench,
};
use rayon::prelude::*;
use serde::Serialize;

mod valve;
pub use valve::{
    engine_controller_config, first_planned_gas, plain_world, valve_bench, valve_world,
    EstimatesAgainstPlan, EventTargets, MemoryError, ValveMemory, ValveRunner,
    BLOWDOWN_PLAN_MARGIN, ENGINE_OPENING_PLAN_CONTACT_MPS, ESTIMATE_GAIN,
    MAX_ESTIMATE_AGAINST_PLAN_MS, MIN_WINDOW_S, VALVE_MEMORY_VERSION,
};

/// Most cycles one simulation runs.
pub const MAX_CYCLES: u64 = 1_000_000;

/// The operating point and length of a simulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Constant engine speed [rpm], within the engine's speed range.
    pub rpm: f64,
    /// Engine load, 0..=1.
    pub load: f64,
    /// Cycles (720 crank degrees each) to simulate, 1..=[`MAX_CYCLES`].
    pub cycles: u64,
    /// Root of every valve's plant spread and sensor noise (replaces the scenario's seed).
    pub seed: u64,
}

/// What a simulation records besides its report ([`simulate_traced`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceOptions {
    /// Record every valve's lift over its cylinder's last planned cycle ([`LiftTrace`]).
    pub last_cycle_lift: bool,
    /// Sampling step of the lift trace [s].
    pub lift_step_s: f64,
}

impl Default for TraceOptions {
    /// No trace; a step of 0.1 ms when one is asked for.
    fn default() -> Self {
        Self {
            last_cycle_lift: false,
            lift_step_s: DEFAULT_LIFT_STEP_S,
        }
    }
}

/// Default sampling step of a lift trace [s].
pub const DEFAULT_LIFT_STEP_S: f64 = 0.1e-3;
/// Most samples of one valve's lift trace.
pub const MAX_LIFT_SAMPLES: f64 = 1e6;

/// One valve's lift over its cylinder's last planned cycle (cycle `cycles - 1`), from the
/// plant's true armature position: lift = half travel - z (0 on the closed, upper seat).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiftTrace {
    pub valve_index: usize,
    pub valve: String,
    pub cylinder: u32,
    pub kind: ValveKind,
    /// The cylinder's firing TDC that starts the traced cycle [engine crank deg].
    pub tdc_deg: f64,
    /// `(crank angle of the cylinder's own cycle [deg], 0..=720, lift [m])`, every
    /// [`TraceOptions::lift_step_s`] of simulated time.
    pub samples: Vec<(f64, f64)>,
    /// The cycle's target `(open, close)` angles of the cylinder's own cycle [deg] (none for a
    /// deactivated or skipped valve).
    pub targets: Vec<(f64, f64)>,
}

/// Why a simulation could not be made (a failed transition is a result, not an error).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// An option outside its range.
    #[error("{field} must be {expected}, got {value}")]
    OutOfRange {
        field: &'static str,
        value: String,
        expected: String,
    },
    /// The scheduler refused the engine or the operating point.
    #[error(transparent)]
    Schedule(#[from] ScheduleError),
    /// The crank could not be made for the speed.
    #[error(transparent)]
    Crank(#[from] ProfileError),
    /// The scenario or the controller design failed.
    #[error(transparent)]
    Run(#[from] RunError),
}

/// Which edge of a valve event a transition makes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum EventKind {
    /// Closed seat to open seat; the edge is the departure from the closed seat.
    Open,
    /// Open seat back to the closed seat; the edge is the touch of the closed seat.
    Close,
}

impl EventKind {
    pub fn name(self) -> &'static str {
        match self {
            EventKind::Open => "open",
            EventKind::Close => "close",
        }
    }
}

/// One transition of one valve.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EventRecord {
    /// Index in [`EngineConfig::valve_ids`].
    pub valve_index: usize,
    /// `c1.in1`, `c3.ex2`.
    pub valve: String,
    pub cycle: u64,
    pub kind: EventKind,
    /// Target engine crank angle of the edge [deg].
    pub target_deg: f64,
    /// Simulated time of the command, at the controller sample [s].
    pub command_s: f64,
    /// Engine crank angle of the command [deg].
    pub command_deg: f64,
    /// Engine crank angle where the valve left its start seat [deg].
    pub depart_deg: Option<f64>,
    /// Engine crank angle where the valve first touched its target seat [deg].
    pub touch_deg: Option<f64>,
    /// The edge: `depart_deg` for an opening, `touch_deg` for a closing [deg].
    pub actual_deg: Option<f64>,
    /// `actual_deg - target_deg` [crank deg].
    pub timing_error_deg: Option<f64>,
    pub release_delay_ms: Option<f64>,
    pub transition_ms: Option<f64>,
    pub contact_velocity_mps: Option<f64>,
    /// Supply energy into both coils over the transition's window [J].
    pub energy_j: f64,
    /// The gas force against the opening at its start [N] (exhaust openings; 0 otherwise).
    pub gas_force_n: f64,
    /// The scheduler degraded this event (infeasible as requested).
    pub degraded: bool,
    /// The scheduler's clearance check flagged this event (on the opening only).
    pub clearance_flag: bool,
    pub failures: Failures,
}

impl EventRecord {
    /// The transition failed in some way.
    pub fn failed(&self) -> bool {
        self.failures.any()
    }
}

/// Figures of a set of transitions (one valve, or the whole engine pooled).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Figures {
    /// Valve events flown (an opening and a closing each).
    pub events: u64,
    /// Transitions flown (two per event).
    pub transitions: u64,
    /// Transitions that touched their target seat with no failure.
    pub landed: u64,
    /// Contact velocity over the transitions that touched [m/s].
    pub contact_velocity_mean_mps: Option<f64>,
    pub contact_velocity_max_mps: Option<f64>,
    /// Nearest-rank 99th percentile of |timing error| over the edges measured [crank deg].
    pub timing_error_p99_deg: Option<f64>,
    /// Largest |timing error| [crank deg].
    pub timing_error_max_deg: Option<f64>,
    /// Mean signed timing error [crank deg].
    pub timing_error_mean_deg: Option<f64>,
    /// Supply energy of an event (its opening and closing windows) [J].
    pub energy_per_event_j: Option<f64>,
    /// Transitions with any failure (not held, no catch, bounce, late).
    pub failures: u64,
    /// Events the scheduler found infeasible as requested.
    pub infeasible: u64,
    /// Infeasible events flown degraded.
    pub degraded: u64,
    /// Events not flown because the scheduler closed their cylinder for the cycle.
    pub skipped: u64,
    /// Events flown with their cylinder's load limited by the scheduler (its exhaust event
    /// could not be placed against the blowdown of the load asked).
    pub load_limited: u64,
    /// Events flagged by the piston-valve clearance check.
    pub clearance_flags: u64,
}

impl Figures {
    /// The figures of `records` (one valve's, or all pooled) with the scheduler's `counts`.
    pub fn of(records: &[&EventRecord], counts: &ValveCounts) -> Self {
        let velocities: Vec<f64> = records
            .iter()
            .filter_map(|r| r.contact_velocity_mps)
            .collect();
        let errors: Vec<f64> = records.iter().filter_map(|r| r.timing_error_deg).collect();
        let abs_err = Stat::of(errors.iter().map(|e| e.abs()));
        let signed = Stat::of(errors.iter().copied());
        let velocity = Stat::of(velocities.iter().copied());
        let events = records.iter().filter(|r| r.kind == EventKind::Open).count() as u64;
        let energy: f64 = records.iter().map(|r| r.energy_j).sum();
        Self {
            events,
            transitions: records.len() as u64,
            landed: records
                .iter()
                .filter(|r| r.touch_deg.is_some() && !r.failed())
                .count() as u64,
            contact_velocity_mean_mps: velocity.mean,
            contact_velocity_max_mps: velocity.max,
            timing_error_p99_deg: abs_err.p99,
            timing_error_max_deg: abs_err.max,
            timing_error_mean_deg: signed.mean,
            energy_per_event_j: (events > 0).then(|| energy / events as f64),
            failures: records.iter().filter(|r| r.failed()).count() as u64,
            infeasible: counts.infeasible,
            degraded: counts.degraded,
            skipped: counts.skipped,
            load_limited: counts.load_limited,
            clearance_flags: counts.clearance,
        }
    }
}

fn describe_speed(speed: &SpeedProfile) -> String {
    match speed {
        SpeedProfile::Constant { .. } => "constant".to_string(),
        SpeedProfile::Ramp {
            from_rpm, to_rpm, ..
        } => format!("ramp {from_rpm} to {to_rpm} rpm"),
        SpeedProfile::Table { points } => {
            let (lo, hi) = points
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
                    (a.0.min(p[1]), a.1.max(p[1]))
                });
            format!("table of {} points, {lo} to {hi} rpm", points.len())
        }
    }
}

/// The running timing estimates of one valve at the end [ms].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LearnedTiming {
    /// Release delay of an opening (command to leaving the closed seat) [ms].
    pub open_release_delay_ms: f64,
    /// Transition of an opening [ms] (reported; the opening edge is the departure).
    pub open_transition_ms: f64,
    /// Release delay of a closing [ms].
    pub close_release_delay_ms: f64,
    /// Transition of a closing [ms].
    pub close_transition_ms: f64,
    /// Command to an opening's edge (the lift rising through the checking lift) [ms]: what the
    /// opening's command is timed by.
    pub open_edge_ms: f64,
    /// Command to a closing's edge (the lift falling through the checking lift) [ms].
    pub close_edge_ms: f64,
}

/// One valve's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValveReport {
    pub index: usize,
    pub valve: String,
    pub kind: ValveKind,
    /// Its cylinder is deactivated at this load: no events.
    pub deactivated: bool,
    /// The armature rests on the closed (upper) seat at the end of the simulation.
    pub closed_at_end: bool,
    /// Gas force against its first opening at its start [N] (exhaust; 0 for intake); every
    /// event's is in its [`EventRecord`].
    pub gas_force_at_open_n: f64,
    /// The controller planned its catch for every blowdown it opened against (false for intake
    /// valves, and for an exhaust valve with a blowdown no catching plan can make up: it flies
    /// the ordinary plan there).
    pub gas_planned: bool,
    /// How long its openings drive the catching coil before the reverse pulse [ms], the
    /// longest over its events: 0 unless the plan needs it (the full-load blowdown;
    /// docs/control.md, "Pre-charge").
    pub opening_precharge_ms: f64,
    pub learned: LearnedTiming,
    #[serde(flatten)]
    pub figures: Figures,
}

/// What a simulation measured. Serialises deterministically (no maps, no clock).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimReport {
    pub engine: String,
    pub cylinders: u32,
    pub valve_count: usize,
    /// Engine speed [rpm]: the constant speed, or the mean over the run of a profile.
    pub rpm: f64,
    /// `constant`, or the profile (`table of N points, A to B rpm`, `ramp A to B rpm`).
    pub speed: String,
    pub load: f64,
    pub cycles: u64,
    pub seed: u64,
    pub controller: String,
    pub scenario: String,
    /// Simulated engine time [s]: `cycles` x 720 deg at `rpm`.
    pub duration_s: f64,
    /// Cylinders deactivated at this load (1-based).
    pub deactivated_cylinders: Vec<u32>,
    /// The scheduler's summary line (`Diagnostics` as displayed).
    pub scheduler: String,
    /// The lowest load the scheduler planned a firing cylinder at over the run (`load` times
    /// n / active where nothing was limited; less where `strategy.beyond_catch` limited it;
    /// `None` where no cylinder fired: all deactivated or skipped).
    pub lowest_cylinder_load: Option<f64>,
    pub valves: Vec<ValveReport>,
    /// Every valve pooled.
    pub total: Figures,
    /// Every transition, in valve order then time (not serialised with the report).
    #[serde(skip)]
    pub events: Vec<EventRecord>,
    /// Every valve's lift over the last cycle, in valve order, if [`simulate_traced`] was asked
    /// for it (empty otherwise; not serialised with the report).
    #[serde(skip)]
    pub lift: Vec<LiftTrace>,
}

/// What one valve's session produced.
struct ValveRun {
    records: Vec<EventRecord>,
    learned: LearnedTiming,
    closed_at_end: bool,
    lift: Option<LiftTrace>,
}

/// Simulates the engine (see the crate docs). [`simulate_with_progress`] without a callback.
pub fn simulate(
    config: &EngineConfig,
    scenario: &Scenario,
    controller: ControllerChoice,
    op: SimOptions,
) -> Result<SimReport, SimError> {
    simulate_with_progress(config, scenario, controller, op, &|_, _| {})
}

/// [`simulate`], calling `progress(k, total)` from the worker threads, in no particular order,
/// after an event's two transitions (k = 2) and for every valve with no events (k = 1); the
/// `k` add up to `total`.
pub fn simulate_with_progress(
    config: &EngineConfig,
    scenario: &Scenario,
    controller: ControllerChoice,
    op: SimOptions,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<SimReport, SimError> {
    simulate_traced(
        config,
        scenario,
        controller,
        op,
        TraceOptions::default(),
        progress,
    )
}

/// [`simulate_with_progress`], also recording what `trace` asks for. The figures and events
/// are the same as without a trace: the lift is sampled on copies of the valve's session.
pub fn simulate_traced(
    config: &EngineConfig,
    scenario: &Scenario,
    controller: ControllerChoice,
    op: SimOptions,
    trace: TraceOptions,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<SimReport, SimError> {
    let speed = SpeedProfile::Constant { rpm: op.rpm };
    let cache = DesignCache::new();
    simulate_speed(
        config, scenario, controller, op, &speed, trace, progress, &cache,
    )
}

/// [`simulate_traced`] with the crank following `speed` (`op.rpm` is not used): the scheduler
/// plans each cycle at the speed the crank has when the cycle starts, and every valve turns its
/// targets into instants on that crank. The report's `rpm` is the mean speed over the run.
/// The controller designs come from `cache` where they were made before (an rpm sweep at one
/// load designs its valves once; the report is the same as with fresh designs).
#[allow(clippy::too_many_arguments)]
pub fn simulate_speed(
    config: &EngineConfig,
    scenario: &Scenario,
    controller: ControllerChoice,
    op: SimOptions,
    speed: &SpeedProfile,
    trace: TraceOptions,
    progress: &(dyn Fn(u64, u64) + Sync),
    cache: &DesignCache,
) -> Result<SimReport, SimError> {
    if !(1..=MAX_CYCLES).contains(&op.cycles) {
        return Err(SimError::OutOfRange {
            field: "cycles",
            value: op.cycles.to_string(),
            expected: format!("in 1..={MAX_CYCLES}"),
        });
    }
    let mut scheduler = Scheduler::new(config.clone(), config.valve_timing())?;
    let crank = Crank::new(speed)?;
    crank.check_range(&config.speed)?;
    let plans: Vec<CyclePlan> = (0..op.cycles)
        .map(|c| {
            let start_s = crank.time_at(CYCLE_DEG * c as f64);
            let point = OperatingPoint {
                rpm: crank.rpm_at(start_s),
                load: op.load,
            };
            scheduler.plan_cycle(c, point)
        })
        .collect::<Result<_, _>>()?;
    let diagnostics: &Diagnostics = scheduler.diagnostics();
    let lowest_cylinder_load = plans
        .iter()
        .flat_map(|p| {
            (0..p.cylinder_load.len())
                .filter(|&c| !p.deactivated[c] && !p.skipped[c])
                .map(|c| p.cylinder_load[c])
        })
        .reduce(f64::min);
    let ids = config.valve_ids();
    let n = ids.len();

    // Each valve's commands in cycle order.
    let mut commands: Vec<Vec<&ValveCommand>> = vec![Vec::new(); n];
    for plan in &plans {
        for cmd in &plan.commands {
            if let Some(list) = commands.get_mut(cmd.valve_index) {
                list.push(cmd);
            }
        }
    }

    // Each event's world: the scenario with the seed and the event's gas force (the same for
    // every event of a valve at a constant operating point; along a speed ramp the scheduler's
    // degraded EVO and limited load change it). The distinct worlds, each designed once, in
    // parallel (the exhaust valves' plan for the blowdown takes longest); each valve process
    // of the multi-process service makes the same design from the same inputs.
    let base = plain_world(scenario, op.seed);
    let timing = config.valve_timing();
    // A world is a function of the valve's kind and its event's gas: each built once, when it
    // first comes (a run of many cycles repeats a few), and an equal world built from other
    // inputs shared too.
    let mut worlds: Vec<Scenario> = Vec::new();
    let mut built: Vec<((ValveKind, Option<Blowdown>), usize)> = Vec::new();
    let mut world_index = |kind: ValveKind, gas: Option<Blowdown>| {
        if let Some(&(_, w)) = built.iter().find(|(k, _)| *k == (kind, gas)) {
            return w;
        }
        let world = valve_world(&base, kind, gas.as_ref(), &timing);
        let w = worlds.iter().position(|x| *x == world).unwrap_or_else(|| {
            worlds.push(world);
            worlds.len() - 1
        });
        built.push(((kind, gas), w));
        w
    };
    // Per valve: the world it starts in (its first event's), and each event's world and gas
    // force at EVO [N].
    let mut start_world = vec![0; n];
    let mut event_worlds: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    for (k, id) in ids.iter().enumerate() {
        let gas = |c: &ValveCommand| c.gas.filter(|_| id.kind == ValveKind::Exhaust);
        for c in &commands[k] {
            let g = gas(c);
            let w = world_index(id.kind, g);
            event_worlds[k].push((w, g.map_or(0.0, |g| g.force_at_evo_n())));
        }
        start_world[k] = match event_worlds[k].first() {
            Some(&(w, _)) => w,
            None => world_index(id.kind, None),
        };
    }
    let designed: Vec<_> = worlds
        .par_iter()
        .map(|w| valve_bench(w, &base, controller, cache))
        .collect();
    // The first failure in world order, whichever thread met it first.
    let designs: Vec<(Testbench, bool)> = designed.into_iter().collect::<Result<_, _>>()?;
    // Per valve: its first opening's gas force, whether every design it flies planned for its
    // gas, and the longest pre-charge of its openings.
    let precharge_ms = |w: usize| {
        designs[w].0.lq_design().map_or(0.0, |d| {
            d.direction(camless_physics::Seat::Lower)
                .reference
                .precharge_s
                * 1e3
        })
    };
    let gas_at_open: Vec<f64> = (0..n)
        .map(|k| event_worlds[k].first().map_or(0.0, |&(_, f)| f))
        .collect();
    // A valve with no event flies no design (its plain world plans for no gas).
    let gas_planned: Vec<bool> = (0..n)
        .map(|k| {
            let used = &event_worlds[k];
            !used.is_empty() && used.iter().all(|&(w, _)| designs[w].1)
        })
        .collect();
    let opening_precharge_ms: Vec<f64> = (0..n)
        .map(|k| {
            event_worlds[k]
                .iter()
                .map(|&(w, _)| precharge_ms(w))
                .fold(0.0, f64::max)
        })
        .collect();

    let window_s = scenario.transition.window_ms * 1e-3;
    let end_s = crank.time_at(CYCLE_DEG * op.cycles as f64);
    let total_steps: u64 = commands
        .iter()
        .map(|c| if c.is_empty() { 1 } else { 2 * c.len() as u64 })
        .sum();

    if trace.last_cycle_lift {
        let step = trace.lift_step_s;
        let cycle_s = crank.time_at(CYCLE_DEG);
        if !(step.is_finite() && step > 0.0 && cycle_s / step <= MAX_LIFT_SAMPLES) {
            return Err(SimError::OutOfRange {
                field: "lift_step_s",
                value: step.to_string(),
                expected: format!("positive, at most {MAX_LIFT_SAMPLES} samples a cycle"),
            });
        }
    }
    let last_cycle = op.cycles - 1;

    let deactivated = &plans[0].deactivated;
    let results: Vec<Result<ValveRun, SimError>> = (0..n)
        .into_par_iter()
        .map(|k| {
            let id = ids[k];
            let name = id.to_string();
            let mut world = start_world[k];
            let mut runner = ValveRunner::new(
                &designs[world].0,
                k,
                &name,
                crank.clone(),
                gas_at_open[k],
                window_s,
                config.timing.checking_lift_mm * 1e-3,
            )?;
            let tdc_deg =
                CYCLE_DEG * last_cycle as f64 + config.phase_deg(id.cylinder).unwrap_or(0.0);
            let span = trace
                .last_cycle_lift
                .then(|| (crank.time_at(tdc_deg), crank.time_at(tdc_deg + CYCLE_DEG)));
            let mut snapshots = Vec::new();
            let mut records = Vec::with_capacity(2 * commands[k].len());
            let targets: Vec<EventTargets> = commands[k].iter().map(|c| (*c).into()).collect();
            for (j, t) in targets.iter().enumerate() {
                let (w, gas_n) = event_worlds[k][j];
                if w != world {
                    runner.enter(&designs[w].0, gas_n)?;
                    world = w;
                }
                let traced = span.map(|s| (s.0, &mut snapshots));
                records.extend(runner.fly_traced(t, targets.get(j + 1), traced));
                progress(2, total_steps);
            }
            let lift = span.map(|(from_s, to_s)| {
                snapshots.push(Snapshot {
                    session: runner.session().clone(),
                    command: None,
                });
                let samples = sample_lift(&snapshots, from_s, to_s, trace.lift_step_s)
                    .into_iter()
                    .map(|(t, lift)| ((crank.angle_at(t) - tdc_deg).clamp(0.0, CYCLE_DEG), lift))
                    .collect();
                LiftTrace {
                    valve_index: k,
                    valve: id.to_string(),
                    cylinder: id.cylinder,
                    kind: id.kind,
                    tdc_deg,
                    samples,
                    targets: commands[k]
                        .iter()
                        .filter(|c| c.cycle == last_cycle)
                        .map(|c| (c.open_deg - tdc_deg, c.close_deg - tdc_deg))
                        .collect(),
                }
            });
            runner.hold_until(end_s);
            if commands[k].is_empty() {
                progress(1, total_steps);
            }
            Ok(ValveRun {
                records,
                learned: runner.learned(),
                closed_at_end: runner.closed(),
                lift,
            })
        })
        .collect();

    let mut valves = Vec::with_capacity(n);
    let mut events = Vec::new();
    let mut lift = Vec::new();
    for (k, result) in results.into_iter().enumerate() {
        let ValveRun {
            records,
            learned,
            closed_at_end,
            lift: valve_lift,
        } = result?;
        lift.extend(valve_lift);
        let counts = diagnostics.per_valve.get(k).copied().unwrap_or_default();
        let refs: Vec<&EventRecord> = records.iter().collect();
        let id = ids[k];
        valves.push(ValveReport {
            index: k,
            valve: id.to_string(),
            kind: id.kind,
            deactivated: deactivated
                .get(id.cylinder as usize - 1)
                .copied()
                .unwrap_or(false),
            closed_at_end,
            gas_force_at_open_n: gas_at_open[k],
            gas_planned: gas_planned[k],
            opening_precharge_ms: opening_precharge_ms[k],
            learned,
            figures: Figures::of(&refs, &counts),
        });
        events.extend(records);
    }
    let all: Vec<&EventRecord> = events.iter().collect();
    let total = Figures::of(&all, &diagnostics.total);
    Ok(SimReport {
        engine: config.name.clone(),
        cylinders: config.cylinders,
        valve_count: n,
        // Mean speed: two revolutions a cycle.
        rpm: if end_s > 0.0 {
            2.0 * op.cycles as f64 * 60.0 / end_s
        } else {
            op.rpm
        },
        speed: describe_speed(speed),
        load: op.load,
        cycles: op.cycles,
        seed: op.seed,
        controller: controller.name().to_string(),
        scenario: scenario.name.clone(),
        duration_s: end_s,
        deactivated_cylinders: deactivated
            .iter()
            .enumerate()
            .filter(|(_, d)| **d)
            .map(|(c, _)| c as u32 + 1)
            .collect(),
        scheduler: diagnostics.to_string(),
        lowest_cylinder_load,
        valves,
        total,
        events,
        lift,
    })
}

/// Lead of the testbench's transition before its command [s]: a transition first runs the
/// loop to this long before the command, then to the command (`TRACE_BEFORE_S` of
/// `camless_testbench::runner`); the lift sampler repeats those steps exactly.
const TRANSITION_LEAD_S: f64 = 0.5e-3;

/// A copy of a valve's session taken just before a transition was commanded (or, with no
/// command, after its last one), to sample the lift on without touching the real run.
struct Snapshot<'a> {
    session: Session<'a>,
    /// `(target seat, requested command time, actual command time, window)` [s] of the
    /// transition flown from here; `None` for the last snapshot (the valve only holds after it).
    command: Option<(Seat, f64, f64, f64)>,
}

/// Lift of the valve [m]: half travel minus the armature position (0 on the upper seat).
fn lift_of(session: &Session<'_>) -> f64 {
    session.plant_params().mechanical.half_travel_m - session.plant_state().position_m
}

/// The valve's lift `(time [s], lift [m])` every `step_s` from `from_s` to `to_s`, sampled on
/// copies of the snapshots (in time order). Between commands a copy holds on to each sample
/// time; within a transition every sample is a fresh copy flying the same transition with its
/// window ending at the sample, which retraces the real run's steps exactly up to there.
fn sample_lift(snapshots: &[Snapshot<'_>], from_s: f64, to_s: f64, step_s: f64) -> Vec<(f64, f64)> {
    let n = ((to_s - from_s) / step_s + 1e-9).floor() as u64;
    let mut out = Vec::with_capacity(n as usize + 1);
    let mut seg = 0;
    let mut hold: Option<Session<'_>> = None;
    let mut lead: Option<Session<'_>> = None;
    for i in 0..=n {
        let t = from_s + i as f64 * step_s;
        // The segment holding t: the first whose transition window ends at or after t.
        while let Some((_, _, cmd, w)) = snapshots.get(seg).and_then(|s| s.command) {
            if t <= cmd + w || seg + 1 == snapshots.len() {
                break;
            }
            seg += 1;
            hold = None;
            lead = None;
        }
        let Some(snap) = snapshots.get(seg) else {
            break;
        };
        match snap.command {
            Some((target, requested, cmd, _)) if t > cmd => {
                let lead = lead.get_or_insert_with(|| {
                    let mut s = snap.session.clone();
                    s.hold_until(cmd - TRANSITION_LEAD_S);
                    s
                });
                let mut s = lead.clone();
                let _ = s.transition_to(target, requested, t - cmd, None);
                out.push((t, lift_of(&s)));
            }
            _ => {
                let s = hold.get_or_insert_with(|| snap.session.clone());
                s.hold_until(t);
                out.push((t, lift_of(s)));
            }
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn op(load: f64, cycles: u64) -> SimOptions {
        SimOptions {
            rpm: 1500.0,
            load,
            cycles,
            seed: 3,
        }
    }

    fn traced(load: f64, cycles: u64) -> SimReport {
        let trace = TraceOptions {
            last_cycle_lift: true,
            ..TraceOptions::default()
        };
        simulate_traced(
            &EngineConfig::default(),
            &Scenario::paper(),
            ControllerChoice::Lq,
            op(load, cycles),
            trace,
            &|_, _| {},
        )
        .expect("traced simulation")
    }

    #[test]
    fn the_lift_trace_changes_nothing_and_follows_the_seat_events() {
        let config = EngineConfig::default();
        let scenario = Scenario::paper();
        let plain = simulate(&config, &scenario, ControllerChoice::Lq, op(0.6, 2)).unwrap();
        assert!(plain.lift.is_empty());
        let mut report = traced(0.6, 2);
        assert_eq!(report.lift.len(), 16);
        let cycle_s = Crank::constant(1500.0).unwrap().time_at(CYCLE_DEG);
        let n = (cycle_s / DEFAULT_LIFT_STEP_S + 1e-9).floor() as usize + 1;
        let half_travel_mm = scenario.model.mechanical.half_travel_m * 1e3;
        for (k, t) in report.lift.iter().enumerate() {
            assert_eq!(t.valve_index, k);
            assert_eq!(t.samples.len(), n, "{}", t.valve);
            assert_eq!(t.targets.len(), 1, "{}", t.valve);
            assert!(t.samples.windows(2).all(|w| w[1].0 > w[0].0));
            assert!(t.samples[0].0.abs() < 1e-9 && t.samples[n - 1].0 <= CYCLE_DEG);
            for &(_, lift) in &t.samples {
                let mm = lift * 1e3;
                assert!((-0.05..=2.0 * half_travel_mm + 0.05).contains(&mm), "{mm}");
            }
        }
        // Each intake valve: closed before its departure, lifting after it, fully open in the
        // middle of the event, closed again after its landing (the event records' angles;
        // samples every 0.9 crank deg at 1500 rpm).
        let lift_at = |t: &LiftTrace, deg: f64| {
            let j = t
                .samples
                .iter()
                .position(|s| s.0 >= deg)
                .unwrap_or(t.samples.len() - 1);
            t.samples[j].1 * 1e3
        };
        for t in report.lift.iter().filter(|t| t.kind == ValveKind::Intake) {
            let ev = |kind| {
                report
                    .events
                    .iter()
                    .find(|e| e.valve_index == t.valve_index && e.cycle == 1 && e.kind == kind)
                    .unwrap()
            };
            let (open, close) = (ev(EventKind::Open), ev(EventKind::Close));
            assert!(!close.failed(), "{}", t.valve);
            let depart = open.depart_deg.unwrap() - t.tdc_deg;
            let touch = close.touch_deg.unwrap() - t.tdc_deg;
            assert!(lift_at(t, depart - 1.0) < 0.01, "{}", t.valve);
            assert!(lift_at(t, depart + 6.0) > 0.1, "{}", t.valve);
            let mid = lift_at(t, 0.5 * (depart + touch));
            assert!(mid > 2.0 * half_travel_mm - 0.1, "{}: {mid}", t.valve);
            assert!(lift_at(t, touch - 6.0) > 0.1, "{}", t.valve);
            assert!(lift_at(t, touch + 10.0) < 0.05, "{}", t.valve);
        }
        report.lift.clear();
        assert_eq!(report, plain);
    }

    #[test]
    fn deactivated_valves_trace_a_closed_valve_and_a_bad_step_is_refused() {
        let report = traced(0.2, 1);
        for t in report.lift.iter().filter(|t| [2, 3].contains(&t.cylinder)) {
            assert!(t.targets.is_empty(), "{}", t.valve);
            assert!(t.samples.iter().all(|s| s.1.abs() < 1e-5), "{}", t.valve);
        }
        let err = simulate_traced(
            &EngineConfig::default(),
            &Scenario::paper(),
            ControllerChoice::Lq,
            op(0.6, 1),
            TraceOptions {
                last_cycle_lift: true,
                lift_step_s: 0.0,
            },
            &|_, _| {},
        )
        .unwrap_err();
        assert!(matches!(
            err,
            SimError::OutOfRange {
                field: "lift_step_s",
                ..
            }
        ));
    }
}
