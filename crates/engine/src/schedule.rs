//! The crank-angle scheduler: per cycle and valve, the target open and close crank angles, from
//! the base timing, the early-IVC load map and cylinder deactivation, checked for feasibility at
//! the current speed (degraded in the stated way when infeasible, counted and reported) and for
//! piston-valve clearance.
//!
//! Targets are engine crank angles (unwrapped, from the firing TDC of cylinder 1; see
//! [`crate::crank`]). The open angle is where the valve's lift rises through the checking lift,
//! the close angle where it falls through it again. Between them the valve flies open (its
//! opening: one transition T for an intake, the slower `T_ex` of an exhaust against the
//! blowdown), rests on the open seat (at least the minimum dwell), is released (release delay
//! r) and flies back (T): an event shorter than `opening + T + r + dwell` at the current speed
//! cannot happen. (Timed at the checking lift, the flights from the seat to it and from it to
//! the seat lie outside the event, so the bound is conservative by those two fractions of a
//! millisecond.)

use std::fmt;

use crate::clearance::{check_event, ClearanceCheck};
use crate::config::{ConfigError, Degrade, EngineConfig, ValveId, ValveKind, CYCLE_DEG};
use crate::crank::{deg_to_s, s_to_deg, CrankState};
use crate::gas::Blowdown;

/// What the valve side has learned about its actuator: the scheduler plans with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValveTiming {
    /// One transition, seat to seat [s]: every closing, and an intake opening.
    pub transition_s: f64,
    /// From the release command to the valve leaving its seat [s].
    pub release_delay_s: f64,
    /// An exhaust opening against the blowdown, from leaving the closed seat until it rests on
    /// the open one [s]. The gas takes energy from the first half of the flight, so the
    /// armature arrives late and hard, and bounces before it rests: longer than
    /// `transition_s` (docs/engine.md, "Feasibility").
    pub exhaust_opening_s: f64,
}

impl Default for ValveTiming {
    /// 3.6 ms transitions, 0.2 ms release delay, 5.5 ms exhaust openings.
    fn default() -> Self {
        Self {
            transition_s: 3.6e-3,
            release_delay_s: 0.2e-3,
            exhaust_opening_s: 5.5e-3,
        }
    }
}

impl ValveTiming {
    /// Transitions and exhaust openings in 0.5..=20 ms, release delay in 0..=5 ms.
    pub fn validate(&self) -> Result<(), ScheduleError> {
        check(
            "valve_timing.transition_s",
            self.transition_s,
            0.5e-3,
            20e-3,
            "in 0.0005..=0.02 s",
        )?;
        check(
            "valve_timing.exhaust_opening_s",
            self.exhaust_opening_s,
            0.5e-3,
            20e-3,
            "in 0.0005..=0.02 s",
        )?;
        check(
            "valve_timing.release_delay_s",
            self.release_delay_s,
            0.0,
            5e-3,
            "in 0..=0.005 s",
        )
    }

    /// The opening of a `kind` valve, from leaving the closed seat to resting on the open one [s].
    pub fn opening_s(&self, kind: ValveKind) -> f64 {
        match kind {
            ValveKind::Intake => self.transition_s,
            ValveKind::Exhaust => self.exhaust_opening_s,
        }
    }

    /// The shortest event a `kind` valve can fly: its opening, one closing, one release delay
    /// and the dwell [s].
    pub fn min_event_s(&self, kind: ValveKind, min_dwell_s: f64) -> f64 {
        self.opening_s(kind) + self.transition_s + self.release_delay_s + min_dwell_s
    }
}

/// A request's kind and open and close angles (bits), the key of a plan's placements.
type BdcRequest = (ValveKind, u64, u64);

/// Bisection steps of [`bdc_edge_placement`]: the shift is found to 2^-24 of its range.
const BDC_EDGE_BISECTIONS: usize = 24;

/// The `hold_bdc_edge` placement of an infeasible event of `needed` crank degrees requested as
/// `open..close` (cylinder degrees): the BDC edge kept (EVO of an exhaust, IVC of an intake) and
/// the event extended across the gas-exchange TDC, unless the valve would then meet the piston;
/// then moved towards the TDC-edge placement by the least angle that clears it. At the far
/// end the TDC edge is the requested one, which the base timing's clearance check passed.
fn bdc_edge_placement(
    cfg: &EngineConfig,
    kind: ValveKind,
    open: f64,
    close: f64,
    needed: f64,
    rpm: f64,
    timing: &ValveTiming,
) -> (f64, f64) {
    let extension = (needed - (close - open)).max(0.0);
    // Shift 0: the BDC edge kept; shift = extension: the TDC edge kept.
    let place = |shift: f64| match kind {
        ValveKind::Exhaust => (open - shift, open - shift + needed),
        ValveKind::Intake => (close + shift - needed, close + shift),
    };
    let clear = |shift: f64| {
        let (o, c) = place(shift);
        !check_event(cfg, o, c, rpm, timing.transition_s).interferes
    };
    if clear(0.0) {
        return place(0.0);
    }
    let (mut lo, mut hi) = (0.0, extension);
    for _ in 0..BDC_EDGE_BISECTIONS {
        let mid = 0.5 * (lo + hi);
        if clear(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    place(hi)
}

/// Speed above which an event of `duration_deg` crank degrees is shorter than `min_event_s` [rpm].
pub fn max_feasible_rpm(duration_deg: f64, min_event_s: f64) -> f64 {
    duration_deg / (6.0 * min_event_s)
}

/// Engine speed and load the scheduler plans a cycle for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatingPoint {
    /// Current engine speed [rpm], within the engine's speed range.
    pub rpm: f64,
    /// Engine load, 0..=1.
    pub load: f64,
}

/// Bad input to the scheduler.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    /// An operating point or valve timing outside its range.
    #[error("{field} must be {expected}, got {value}")]
    OutOfRange {
        field: String,
        value: f64,
        expected: String,
    },
    /// The engine configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
}

fn check(field: &str, value: f64, lo: f64, hi: f64, expected: &str) -> Result<(), ScheduleError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ScheduleError::OutOfRange {
            field: field.to_string(),
            value,
            expected: expected.to_string(),
        })
    }
}

/// How a valve event of the plan came about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventAction {
    /// Flown as requested.
    AsRequested,
    /// Infeasible as requested: the shortest feasible event, placed by `strategy.infeasible`.
    Degraded,
}

/// One valve's targets for one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValveCommand {
    pub valve: ValveId,
    /// Index in [`EngineConfig::valve_ids`].
    pub valve_index: usize,
    pub cycle: u64,
    /// Engine crank angle at which the command is issued [deg].
    pub issue_deg: f64,
    /// Engine crank angle at which the valve is to leave the closed seat [deg].
    pub open_deg: f64,
    /// Engine crank angle at which the valve is to land on the closed seat [deg].
    pub close_deg: f64,
    /// The requested (strategy) open angle [deg].
    pub requested_open_deg: f64,
    /// The requested (strategy) close angle [deg].
    pub requested_close_deg: f64,
    pub action: EventAction,
    /// Firing TDC of the valve's cylinder in this cycle [engine crank deg]: `open_deg - tdc_deg`
    /// is the open angle in the cylinder's own cycle.
    pub tdc_deg: f64,
    /// Piston-valve clearance of the event at the planning speed.
    pub clearance: ClearanceCheck,
    /// The blowdown against the opening of an exhaust valve (`None` for intake).
    pub gas: Option<Blowdown>,
}

impl ValveCommand {
    /// Event length [crank deg].
    pub fn duration_deg(&self) -> f64 {
        self.close_deg - self.open_deg
    }
}

/// What the scheduler did with an infeasible event.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Resolution {
    /// Flown as the shortest feasible event placed by the kind's rule in `strategy.infeasible`
    /// (`"hold_tdc_edge"` or `"centred"`), between these engine crank angles.
    Degraded { open_deg: f64, close_deg: f64 },
    /// Not flown: the cylinder keeps its valves closed this cycle (rule `"skip"`, or another
    /// event of the cylinder could not be flown).
    Skipped,
    /// Not flown: even the shortest feasible event does not fit in the cycle with the closed
    /// rest and release before the next event, or starts before the plan is issued.
    NoRoom,
}

/// A counted, reported finding of the scheduler.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Diagnostic {
    /// An event shorter than the shortest feasible one at the planning speed.
    Infeasible {
        cycle: u64,
        valve: ValveId,
        rpm: f64,
        /// Requested length [ms].
        requested_ms: f64,
        /// Shortest feasible length, 2 T + r + dwell [ms].
        min_ms: f64,
        resolution: Resolution,
    },
    /// A planned event whose open valve comes closer to the piston than allowed.
    Clearance {
        cycle: u64,
        valve: ValveId,
        rpm: f64,
        gap_mm: f64,
        /// Where, in the cylinder's own cycle [deg].
        at_deg: f64,
    },
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Diagnostic::Infeasible {
                cycle,
                valve,
                rpm,
                requested_ms,
                min_ms,
                resolution,
            } => {
                write!(
                    f,
                    "cycle {cycle} {valve}: infeasible at {rpm} rpm ({requested_ms:.2} ms requested, {min_ms:.2} ms needed): "
                )?;
                match resolution {
                    Resolution::Degraded {
                        open_deg,
                        close_deg,
                    } => write!(f, "degraded to {open_deg:.1}..{close_deg:.1} deg"),
                    Resolution::Skipped => write!(f, "skipped, cylinder closed this cycle"),
                    Resolution::NoRoom => write!(f, "no room in the cycle, cylinder closed"),
                }
            }
            Diagnostic::Clearance {
                cycle,
                valve,
                rpm,
                gap_mm,
                at_deg,
            } => write!(
                f,
                "cycle {cycle} {valve}: valve-piston gap {gap_mm:.2} mm at {at_deg:.1} deg at {rpm} rpm"
            ),
        }
    }
}

/// The plan of one cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct CyclePlan {
    pub cycle: u64,
    /// Engine crank angle at which the plan is issued, `720 cycle - lookahead_deg`.
    pub issue_deg: f64,
    pub op: OperatingPoint,
    pub timing: ValveTiming,
    /// Load of each cylinder (index = cylinder - 1): the engine load times n / active cylinders,
    /// at most 1; 0 for a deactivated cylinder.
    pub cylinder_load: Vec<f64>,
    /// Cylinders deactivated by the strategy (list or load threshold).
    pub deactivated: Vec<bool>,
    /// Cylinders kept closed this cycle because an event was infeasible (skip rule or no room).
    pub skipped: Vec<bool>,
    /// Commands in valve index order; none for deactivated or skipped cylinders.
    pub commands: Vec<ValveCommand>,
    pub diagnostics: Vec<Diagnostic>,
}

/// Counters of one valve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ValveCounts {
    /// Events requested (not counting deactivated cylinders).
    pub events: u64,
    /// Events infeasible as requested.
    pub infeasible: u64,
    /// Infeasible events flown degraded.
    pub degraded: u64,
    /// Events not flown because their cylinder was skipped (feasible ones included).
    pub skipped: u64,
    /// Events flagged by the clearance check.
    pub clearance: u64,
}

/// Running totals of the scheduler's findings.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Diagnostics {
    /// Cycles planned.
    pub cycles: u64,
    /// Engine totals.
    pub total: ValveCounts,
    /// Per valve, in valve index order.
    pub per_valve: Vec<ValveCounts>,
}

impl Diagnostics {
    /// Zero counters for `valves` valves.
    pub fn new(valves: usize) -> Self {
        Self {
            cycles: 0,
            total: ValveCounts::default(),
            per_valve: vec![ValveCounts::default(); valves],
        }
    }

    /// Adds the findings of one plan of the engine `config` (valves the counters do not know
    /// are ignored).
    pub fn record(&mut self, config: &EngineConfig, plan: &CyclePlan) {
        self.cycles += 1;
        let ids = config.valve_ids();
        if self.per_valve.len() < ids.len() {
            self.per_valve.resize(ids.len(), ValveCounts::default());
        }
        for (k, id) in ids.iter().enumerate() {
            let c = id.cylinder as usize - 1;
            if plan.deactivated.get(c).copied().unwrap_or(true) {
                continue;
            }
            self.per_valve[k].events += 1;
            if plan.skipped.get(c).copied().unwrap_or(false) {
                self.per_valve[k].skipped += 1;
            }
        }
        for cmd in &plan.commands {
            if let (EventAction::Degraded, Some(counts)) =
                (cmd.action, self.per_valve.get_mut(cmd.valve_index))
            {
                counts.degraded += 1;
            }
        }
        for d in &plan.diagnostics {
            let (valve, field): (ValveId, fn(&mut ValveCounts) -> &mut u64) = match *d {
                Diagnostic::Infeasible { valve, .. } => (valve, |c| &mut c.infeasible),
                Diagnostic::Clearance { valve, .. } => (valve, |c| &mut c.clearance),
            };
            if let Some(counts) = config
                .valve_index(valve)
                .and_then(|k| self.per_valve.get_mut(k))
            {
                *field(counts) += 1;
            }
        }
        let mut total = ValveCounts::default();
        for c in &self.per_valve {
            total.events += c.events;
            total.infeasible += c.infeasible;
            total.degraded += c.degraded;
            total.skipped += c.skipped;
            total.clearance += c.clearance;
        }
        self.total = total;
    }
}

impl fmt::Display for Diagnostics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let t = &self.total;
        write!(
            f,
            "{} cycles, {} valve events: {} infeasible ({} degraded, {} skipped), {} clearance flags",
            self.cycles, t.events, t.infeasible, t.degraded, t.skipped, t.clearance
        )
    }
}

/// The scheduler of one engine.
#[derive(Debug, Clone)]
pub struct Scheduler {
    config: EngineConfig,
    timing: ValveTiming,
    diagnostics: Diagnostics,
    next_cycle: u64,
}

/// One requested event of a cylinder in its own cycle, before feasibility.
#[derive(Debug, Clone, Copy)]
struct Request {
    kind: ValveKind,
    open: f64,
    close: f64,
}

impl Scheduler {
    /// A scheduler for a validated engine and the valve side's current timing.
    pub fn new(config: EngineConfig, timing: ValveTiming) -> Result<Self, ScheduleError> {
        config.validate()?;
        timing.validate()?;
        let valves = config.valve_count();
        Ok(Self {
            config,
            timing,
            diagnostics: Diagnostics::new(valves),
            next_cycle: 0,
        })
    }

    pub fn config(&self) -> &EngineConfig {
        &self.config
    }

    pub fn valve_timing(&self) -> ValveTiming {
        self.timing
    }

    /// Takes the transition time and release delay the valve side has learned; used from the
    /// next plan on.
    pub fn set_valve_timing(&mut self, timing: ValveTiming) -> Result<(), ScheduleError> {
        timing.validate()?;
        self.timing = timing;
        Ok(())
    }

    /// Counters since the scheduler was made (of [`Self::plan_cycle`] and [`Self::poll`]).
    pub fn diagnostics(&self) -> &Diagnostics {
        &self.diagnostics
    }

    /// The next cycle [`Self::poll`] will plan.
    pub fn next_cycle(&self) -> u64 {
        self.next_cycle
    }

    /// Engine crank angle at which the plan of `cycle` is issued [deg].
    pub fn issue_deg(&self, cycle: u64) -> f64 {
        CYCLE_DEG * cycle as f64 - self.config.strategy.lookahead_deg
    }

    /// Plans `cycle` at `op` and counts its findings.
    pub fn plan_cycle(
        &mut self,
        cycle: u64,
        op: OperatingPoint,
    ) -> Result<CyclePlan, ScheduleError> {
        let plan = self.plan(cycle, op)?;
        self.diagnostics.record(&self.config, &plan);
        Ok(plan)
    }

    /// The plan of the next cycle once the crank has reached its issue angle, at the crank's
    /// current speed and `load`; `None` before. Call it again while it returns a plan.
    pub fn poll(
        &mut self,
        state: &CrankState,
        load: f64,
    ) -> Result<Option<CyclePlan>, ScheduleError> {
        let cycle = self.next_cycle;
        if state.angle_deg < self.issue_deg(cycle) {
            return Ok(None);
        }
        let plan = self.plan_cycle(
            cycle,
            OperatingPoint {
                rpm: state.rpm,
                load,
            },
        )?;
        self.next_cycle += 1;
        Ok(Some(plan))
    }

    /// Plans `cycle` at `op` without counting (a pure function of the inputs).
    pub fn plan(&self, cycle: u64, op: OperatingPoint) -> Result<CyclePlan, ScheduleError> {
        let cfg = &self.config;
        let range = cfg.speed;
        check(
            "rpm",
            op.rpm,
            range.min_rpm,
            range.max_rpm,
            &format!(
                "within the engine's speed range {}..={} rpm",
                range.min_rpm, range.max_rpm
            ),
        )?;
        check("load", op.load, 0.0, 1.0, "in 0..=1")?;
        let n = cfg.cylinders as usize;
        let deactivated = cfg.deactivated(op.load);
        let active = deactivated.iter().filter(|d| !**d).count().max(1);
        let cylinder_load: Vec<f64> = deactivated
            .iter()
            .map(|&off| {
                if off {
                    0.0
                } else {
                    (op.load * n as f64 / active as f64).min(1.0)
                }
            })
            .collect();
        let timing = self.timing;
        let dwell_s = cfg.strategy.min_dwell_ms * 1e-3;
        let cycle_s = deg_to_s(CYCLE_DEG, op.rpm);
        let issue_deg = self.issue_deg(cycle);
        let release_deg = s_to_deg(timing.release_delay_s, op.rpm);
        let ids = cfg.valve_ids();

        let mut skipped = vec![false; n];
        // The hold_bdc_edge placements of this plan (a bisection on the clearance check, the
        // same for every cylinder with the same request: every exhaust event, at one speed).
        let mut bdc_placements: Vec<(BdcRequest, (f64, f64))> = Vec::new();
        let mut commands = Vec::with_capacity(ids.len());
        let mut diagnostics = Vec::new();
        for c in 0..n {
            if deactivated[c] {
                continue;
            }
            let cylinder = c as u32 + 1;
            let phase = cfg.phase_deg(cylinder).unwrap_or(0.0);
            let tdc_deg = CYCLE_DEG * cycle as f64 + phase;
            let requests = [
                Request {
                    kind: ValveKind::Exhaust,
                    open: cfg.timing.evo_deg,
                    close: cfg.timing.evc_deg,
                },
                Request {
                    kind: ValveKind::Intake,
                    open: cfg.timing.ivo_deg,
                    close: cfg.ivc_for_load(cylinder_load[c]),
                },
            ];
            // Feasibility of both events of the cylinder, in its own cycle.
            let mut resolved = [(0.0, 0.0, EventAction::AsRequested); 2];
            let mut infeasible = [None; 2];
            for (j, r) in requests.iter().enumerate() {
                let min_s = timing.min_event_s(r.kind, dwell_s);
                let requested_s = deg_to_s(r.close - r.open, op.rpm);
                let (open, close, action) = if requested_s >= min_s {
                    (r.open, r.close, EventAction::AsRequested)
                } else {
                    let needed = s_to_deg(min_s, op.rpm);
                    let (open, close) = match (cfg.strategy.infeasible.rule(r.kind), r.kind) {
                        (Degrade::Centred, _) => {
                            let mid = 0.5 * (r.open + r.close);
                            (mid - 0.5 * needed, mid + 0.5 * needed)
                        }
                        (Degrade::HoldBdcEdge, kind) => {
                            let key = (kind, r.open.to_bits(), r.close.to_bits());
                            match bdc_placements.iter().find(|(k, _)| *k == key) {
                                Some(&(_, placed)) => placed,
                                None => {
                                    let placed = bdc_edge_placement(
                                        cfg, kind, r.open, r.close, needed, op.rpm, &timing,
                                    );
                                    bdc_placements.push((key, placed));
                                    placed
                                }
                            }
                        }
                        (_, ValveKind::Intake) => (r.open, r.open + needed),
                        (_, ValveKind::Exhaust) => (r.close - needed, r.close),
                    };
                    (open, close, EventAction::Degraded)
                };
                let flown_s = deg_to_s(close - open, op.rpm);
                let room = cycle_s - flown_s >= timing.release_delay_s + dwell_s
                    && tdc_deg + open - release_deg >= issue_deg;
                let resolution = match (action, room, cfg.strategy.infeasible.rule(r.kind)) {
                    (_, false, _) => Some(Resolution::NoRoom),
                    (EventAction::AsRequested, true, _) => None,
                    (EventAction::Degraded, true, Degrade::Skip) => Some(Resolution::Skipped),
                    (
                        EventAction::Degraded,
                        true,
                        Degrade::Centred | Degrade::HoldTdcEdge | Degrade::HoldBdcEdge,
                    ) => Some(Resolution::Degraded {
                        open_deg: tdc_deg + open,
                        close_deg: tdc_deg + close,
                    }),
                };
                if matches!(resolution, Some(Resolution::Skipped | Resolution::NoRoom)) {
                    skipped[c] = true;
                }
                resolved[j] = (open, close, action);
                infeasible[j] = resolution.map(|res| (res, requested_s, min_s));
            }
            // An event that cannot be flown closes the whole cylinder for the cycle.
            for (j, r) in requests.iter().enumerate() {
                let Some((mut resolution, requested_s, min_s)) = infeasible[j] else {
                    continue;
                };
                if skipped[c] && matches!(resolution, Resolution::Degraded { .. }) {
                    resolution = Resolution::Skipped;
                }
                for id in ids
                    .iter()
                    .filter(|id| id.cylinder == cylinder && id.kind == r.kind)
                {
                    diagnostics.push(Diagnostic::Infeasible {
                        cycle,
                        valve: *id,
                        rpm: op.rpm,
                        requested_ms: requested_s * 1e3,
                        min_ms: min_s * 1e3,
                        resolution,
                    });
                }
            }
            if skipped[c] {
                continue;
            }
            let gas = Blowdown::at_evo(cfg, cylinder_load[c], resolved[0].0);
            let checks = resolved
                .map(|(open, close, _)| check_event(cfg, open, close, op.rpm, timing.transition_s));
            for (k, id) in ids
                .iter()
                .enumerate()
                .filter(|(_, id)| id.cylinder == cylinder)
            {
                let j = match id.kind {
                    ValveKind::Exhaust => 0,
                    ValveKind::Intake => 1,
                };
                let (open, close, action) = resolved[j];
                let clearance = checks[j];
                if let (true, Some(closest)) = (clearance.interferes, clearance.closest) {
                    diagnostics.push(Diagnostic::Clearance {
                        cycle,
                        valve: *id,
                        rpm: op.rpm,
                        gap_mm: closest.gap_mm,
                        at_deg: closest.at_deg,
                    });
                }
                commands.push(ValveCommand {
                    valve: *id,
                    valve_index: k,
                    cycle,
                    issue_deg,
                    open_deg: tdc_deg + open,
                    close_deg: tdc_deg + close,
                    requested_open_deg: tdc_deg + requests[j].open,
                    requested_close_deg: tdc_deg + requests[j].close,
                    action,
                    tdc_deg,
                    clearance,
                    gas: (id.kind == ValveKind::Exhaust).then_some(gas),
                });
            }
        }
        Ok(CyclePlan {
            cycle,
            issue_deg,
            op,
            timing,
            cylinder_load,
            deactivated,
            skipped,
            commands,
            diagnostics,
        })
    }
}
