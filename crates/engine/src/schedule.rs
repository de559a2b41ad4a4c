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

use std::cell::OnceCell;
use std::fmt;
use std::sync::{Mutex, MutexGuard, PoisonError};

use crate::clearance::{check_event, ClearanceCheck};
use crate::config::{
    BeyondCatchRule, ConfigError, Degrade, EngineConfig, ValveId, ValveKind, CYCLE_DEG,
};
use crate::crank::{deg_to_s, s_to_deg, CrankState};
use crate::gas::Blowdown;

/// What the valve side has learned about its actuator: the scheduler plans with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValveTiming {
    /// One transition, seat to seat [s]: every closing, and an intake opening.
    pub transition_s: f64,
    /// From the release command to the valve leaving its seat [s].
    pub release_delay_s: f64,
    /// An exhaust opening against no blowdown, from leaving the closed seat until it rests on
    /// the open one [s]; [`Self::opening_s`] adds `exhaust_opening_s_per_n` for every newton
    /// of blowdown at EVO. The gas takes energy from the first half of the flight and the
    /// catch pre-charges against it, so the armature arrives late (docs/engine.md,
    /// "Feasibility").
    pub exhaust_opening_s: f64,
    /// How much longer an exhaust opening takes per newton of blowdown at EVO [s/N].
    pub exhaust_opening_s_per_n: f64,
    /// The largest blowdown at EVO [N] the exhaust valves land against: no event is placed
    /// where the gas at its EVO is larger (docs/engine.md, "Degradation rule").
    pub max_blowdown_n: f64,
}

impl Default for ValveTiming {
    /// 3.6 ms transitions, 0.2 ms release delay, exhaust openings of 3.85 ms plus 13.3 us per
    /// newton of blowdown (7.45 ms against the I4's 271 N at full load), and a 285 N ceiling:
    /// measured on the I4 at 1500 rpm (docs/engine.md, "Feasibility").
    fn default() -> Self {
        Self {
            transition_s: 3.6e-3,
            release_delay_s: 0.2e-3,
            exhaust_opening_s: 3.85e-3,
            exhaust_opening_s_per_n: 13.3e-6,
            max_blowdown_n: 285.0,
        }
    }
}

/// The highest blowdown ceiling a valve timing may have [N]: in effect none.
const MAX_BLOWDOWN_LIMIT_N: f64 = 20e3;

/// A [`ValveTiming`] field's names and range: `name` in seconds and newtons, `file_name` in an
/// engine file's `[valve_timing]` table, whose `file_unit` is `per_si` times the SI unit, and
/// the range `lo..=hi` in the file's unit. One table for both checks.
pub(crate) struct TimingField {
    pub name: &'static str,
    pub si_unit: &'static str,
    pub file_name: &'static str,
    pub file_unit: &'static str,
    pub per_si: f64,
    pub lo: f64,
    pub hi: f64,
}

/// The fields of a valve timing in the order they are checked: transitions and exhaust
/// openings in 0.5..=20 ms, the opening's growth in 0..=100 us/N, the blowdown ceiling in
/// 0..=20000 N, the release delay in 0..=5 ms.
pub(crate) const TIMING_FIELDS: [TimingField; 5] = [
    TimingField {
        name: "transition_s",
        si_unit: "s",
        file_name: "transition_ms",
        file_unit: "ms",
        per_si: 1e3,
        lo: 0.5,
        hi: 20.0,
    },
    TimingField {
        name: "exhaust_opening_s",
        si_unit: "s",
        file_name: "exhaust_opening_ms",
        file_unit: "ms",
        per_si: 1e3,
        lo: 0.5,
        hi: 20.0,
    },
    TimingField {
        name: "exhaust_opening_s_per_n",
        si_unit: "s/N",
        file_name: "exhaust_opening_us_per_n",
        file_unit: "us/N",
        per_si: 1e6,
        lo: 0.0,
        hi: 100.0,
    },
    TimingField {
        name: "max_blowdown_n",
        si_unit: "N",
        file_name: "max_blowdown_n",
        file_unit: "N",
        per_si: 1.0,
        lo: 0.0,
        hi: MAX_BLOWDOWN_LIMIT_N,
    },
    TimingField {
        name: "release_delay_s",
        si_unit: "s",
        file_name: "release_delay_ms",
        file_unit: "ms",
        per_si: 1e3,
        lo: 0.0,
        hi: 5.0,
    },
];

impl ValveTiming {
    /// This timing with an exhaust opening of `exhaust_opening_s` whatever the blowdown and no
    /// blowdown ceiling: the rule the scheduler had before the opening grew with the gas (a
    /// fixed 5.5 ms), with which the degradation rules' placement geometry is compared
    /// (docs/engine.md, "Degradation rule").
    pub fn with_fixed_exhaust_opening(self, exhaust_opening_s: f64) -> Self {
        Self {
            exhaust_opening_s,
            exhaust_opening_s_per_n: 0.0,
            max_blowdown_n: MAX_BLOWDOWN_LIMIT_N,
            ..self
        }
    }

    /// The values in the order of [`TIMING_FIELDS`].
    pub(crate) fn values(&self) -> [f64; 5] {
        [
            self.transition_s,
            self.exhaust_opening_s,
            self.exhaust_opening_s_per_n,
            self.max_blowdown_n,
            self.release_delay_s,
        ]
    }

    /// Every field within its range of [`TIMING_FIELDS`].
    pub fn validate(&self) -> Result<(), ScheduleError> {
        for (f, value) in TIMING_FIELDS.iter().zip(self.values()) {
            let (lo, hi) = (f.lo / f.per_si, f.hi / f.per_si);
            check(
                &format!("valve_timing.{}", f.name),
                value,
                lo,
                hi,
                &format!("in {lo}..={hi} {}", f.si_unit),
            )?;
        }
        Ok(())
    }

    /// The opening of a `kind` valve against `blowdown_n` newtons at EVO (ignored for an
    /// intake), from leaving the closed seat to resting on the open one [s].
    pub fn opening_s(&self, kind: ValveKind, blowdown_n: f64) -> f64 {
        match kind {
            ValveKind::Intake => self.transition_s,
            ValveKind::Exhaust => {
                self.exhaust_opening_s + self.exhaust_opening_s_per_n * blowdown_n.max(0.0)
            }
        }
    }

    /// The shortest event a `kind` valve can fly against `blowdown_n` newtons at EVO: its
    /// opening, one closing, one release delay and the dwell [s].
    pub fn min_event_s(&self, kind: ValveKind, min_dwell_s: f64, blowdown_n: f64) -> f64 {
        self.opening_s(kind, blowdown_n) + self.transition_s + self.release_delay_s + min_dwell_s
    }
}

/// A request's kind, open and close angles and cylinder load (bits), the key of a plan's
/// placements.
type RequestKey = (ValveKind, u64, u64, u64);

/// Where an event of the plan is flown.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Placement {
    /// As requested.
    AsRequested,
    /// Between these cylinder angles instead.
    Degraded(f64, f64),
    /// Nowhere: every placement long enough opens against more blowdown than the valves land
    /// against, or meets the piston.
    BeyondCatch,
}

/// A placement with the shortest feasible length against the requested EVO's blowdown [s] and
/// that blowdown [N] (0 for an intake).
type Placed = (Placement, f64, f64);

/// Steps of [`Placer::exhaust`]'s scan for the least blowdown an event is long enough for,
/// from the requested EVO's blowdown to the ceiling.
const BLOWDOWN_SCAN_STEPS: usize = 16;

/// Bisection steps after the scan: 2^-16 of a scan step.
const BLOWDOWN_BISECTIONS: usize = 16;

/// Bisection steps for the EVO at which the blowdown has fallen to the ceiling.
const GAS_LIMIT_BISECTIONS: usize = 40;

/// `steps` halvings of `lo..hi` towards the boundary where `above` turns true (false on the
/// `lo` side, true on the `hi` side): the final `(lo, hi)`. The scheduler's searches (the
/// least shift that clears the piston, the latest EVC that does, the EVO where the blowdown
/// has fallen to the ceiling, the least blowdown an exhaust event is long enough for, the
/// highest load that can be placed) are all this.
fn bisect(
    mut lo: f64,
    mut hi: f64,
    steps: usize,
    mut above: impl FnMut(f64) -> bool,
) -> (f64, f64) {
    for _ in 0..steps {
        let mid = 0.5 * (lo + hi);
        if above(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    (lo, hi)
}

/// Bisection steps of [`Placer::bdc_edge`]: the shift is found to 2^-24 of its range.
const BDC_EDGE_BISECTIONS: usize = 24;

/// Bisection steps of [`Placer::latest_clear_evc`]: 2^-32 of a cycle's half.
const EVC_LIMIT_BISECTIONS: usize = 32;

/// Bisection steps of [`Placer::limited_load`]: the load is found to 2^-10.
const LOAD_LIMIT_BISECTIONS: usize = 10;

/// What every placement of one plan shares: the engine, the speed, the valve timing and the
/// dwell, and the latest EVC that clears the piston at this speed ([`Placer::latest_clear_evc`]
/// of the engine's exhaust request, where the rule is `hold_bdc_edge`, the only one that places
/// by it), made the first time a placement needs it: it does not depend on the load, so the
/// searches of one plan share it.
struct Placer<'a> {
    cfg: &'a EngineConfig,
    rpm: f64,
    timing: &'a ValveTiming,
    dwell_s: f64,
    evc_limit: OnceCell<Option<f64>>,
}

impl Placer<'_> {
    /// Whether the valve, open `open..close` (cylinder degrees), clears the piston.
    fn clears(&self, open: f64, close: f64) -> bool {
        !check_event(self.cfg, open, close, self.rpm, self.timing.transition_s).interferes
    }

    /// The `hold_bdc_edge` placement of an infeasible event of `needed` crank degrees requested
    /// as `open..close` (cylinder degrees): the BDC edge kept (EVO of an exhaust, IVC of an
    /// intake) and the event extended across the gas-exchange TDC, unless the valve would then
    /// meet the piston; then moved towards the TDC-edge placement by the least angle that
    /// clears it. At the far end the TDC edge is the requested one, which the base timing's
    /// clearance check passed.
    fn bdc_edge(&self, kind: ValveKind, open: f64, close: f64, needed: f64) -> (f64, f64) {
        let extension = (needed - (close - open)).max(0.0);
        // Shift 0: the BDC edge kept; shift = extension: the TDC edge kept.
        let place = |shift: f64| match kind {
            ValveKind::Exhaust => (open - shift, open - shift + needed),
            ValveKind::Intake => (close + shift - needed, close + shift),
        };
        let clear = |shift: f64| {
            let (o, c) = place(shift);
            self.clears(o, c)
        };
        // An exhaust event meets the piston with its closing flank: with the latest EVC that
        // clears it known ([`Placer::latest_clear_evc`]), the least shift is the one that
        // closes there. Checked once (an opening flank moved into the firing TDC's window would
        // meet it too), else found by the bisection.
        if let (ValveKind::Exhaust, Some(limit)) = (kind, self.evc_limit.get().copied().flatten()) {
            if open + needed <= limit {
                return place(0.0);
            }
            let shift = open + needed - limit;
            if clear(shift) {
                return place(shift);
            }
        }
        if clear(0.0) {
            return place(0.0);
        }
        place(bisect(0.0, extension, BDC_EDGE_BISECTIONS, clear).1)
    }

    /// The latest EVC at which an exhaust event opened at `open` still clears the piston:
    /// between the requested `close`, which the base timing's check passed, and half a cycle
    /// later, where the valve is open across the whole TDC window. Later is only ever closer
    /// (the valve stays open further into the piston's approach), so a bisection finds it.
    fn latest_clear_evc(&self, open: f64, close: f64) -> f64 {
        let latest = close + 0.5 * CYCLE_DEG;
        if self.clears(open, latest) {
            return latest;
        }
        bisect(close, latest, EVC_LIMIT_BISECTIONS, |c| {
            !self.clears(open, c)
        })
        .0
    }

    /// The placement by `rule` of an infeasible event of `needed` crank degrees requested as
    /// `open..close` (cylinder degrees).
    fn by_rule(
        &self,
        rule: Degrade,
        kind: ValveKind,
        open: f64,
        close: f64,
        needed: f64,
    ) -> (f64, f64) {
        match (rule, kind) {
            (Degrade::Centred, _) => {
                let mid = 0.5 * (open + close);
                (mid - 0.5 * needed, mid + 0.5 * needed)
            }
            (Degrade::HoldBdcEdge, kind) => self.bdc_edge(kind, open, close, needed),
            (_, ValveKind::Intake) => (open, open + needed),
            (_, ValveKind::Exhaust) => (close - needed, close),
        }
    }

    /// The exhaust event requested as `open..close` (cylinder degrees) of a cylinder at `load`.
    ///
    /// - Flown as requested when it is as long as its opening against the blowdown at its EVO
    ///   asks and that blowdown is within [`ValveTiming::max_blowdown_n`].
    /// - Otherwise, if the requested EVO's blowdown is within the ceiling, placed by `rule` long
    ///   enough for the blowdown at the *placed* EVO. An earlier EVO meets more gas and needs a
    ///   longer event, which may move EVO earlier again, so the placement is made for a
    ///   blowdown `f` (the rule's placement of the length `f` asks) and is long enough when its
    ///   EVO meets no more than `f`: the least such `f` between the requested EVO's blowdown
    ///   and the ceiling (a scan and a bisection). Where there is none, the event is
    ///   [`Placement::BeyondCatch`].
    /// - A requested EVO beyond the ceiling (a high full-load pressure) is moved later, to where
    ///   the expanding cylinder's blowdown has fallen to the ceiling, whatever the rule; EVC is
    ///   kept, or moved later if the event would be too short, and the moved event must clear
    ///   the piston. With no such EVO before BDC the event is [`Placement::BeyondCatch`].
    ///
    /// Without `refine` the scan's first long-enough placement is returned as it is (longer
    /// than needed by up to a scan step's opening): enough to tell whether there is one.
    fn exhaust(&self, rule: Degrade, open: f64, close: f64, load: f64, refine: bool) -> Placed {
        let (cfg, rpm, timing) = (self.cfg, self.rpm, self.timing);
        let gas = |evo: f64| Blowdown::at_evo(cfg, load, evo).force_at_evo_n();
        let needed =
            |f: f64| s_to_deg(timing.min_event_s(ValveKind::Exhaust, self.dwell_s, f), rpm);
        let ceiling = timing.max_blowdown_n;
        let requested_n = gas(open);
        let min_s = timing.min_event_s(ValveKind::Exhaust, self.dwell_s, requested_n);
        let placement = if requested_n > ceiling {
            // The blowdown falls as the piston expands the gas towards BDC (cylinder degrees).
            let bdc = 180.0;
            if gas(bdc) > ceiling {
                Placement::BeyondCatch
            } else {
                let evo = bisect(open, bdc, GAS_LIMIT_BISECTIONS, |e| gas(e) <= ceiling).1;
                let evc = close.max(evo + needed(gas(evo)));
                if evc > close && !self.clears(evo, evc) {
                    Placement::BeyondCatch
                } else {
                    Placement::Degraded(evo, evc)
                }
            }
        } else if close - open >= needed(requested_n) {
            Placement::AsRequested
        } else {
            // The rule's placement for the length `f` newtons ask, if its EVO meets no more
            // than `f`: the event is then long enough for its own blowdown.
            self.evc_limit.get_or_init(|| {
                (rule == Degrade::HoldBdcEdge).then(|| self.latest_clear_evc(open, close))
            });
            let long_enough = |f: f64| {
                let (o, c) = self.by_rule(rule, ValveKind::Exhaust, open, close, needed(f));
                (gas(o) <= f).then_some((o, c))
            };
            // Too short for its own blowdown below the least such `f` (the least fixed point of
            // the blowdown at the placed EVO, which rises with `f`); beyond it, not always long
            // enough again, so the least is found by a scan and a bisection.
            let step = (ceiling - requested_n) / BLOWDOWN_SCAN_STEPS as f64;
            let mut found = long_enough(requested_n).map(|p| (requested_n, p));
            let mut below = requested_n;
            for k in 1..=BLOWDOWN_SCAN_STEPS {
                if found.is_some() {
                    break;
                }
                let f = requested_n + step * k as f64;
                match long_enough(f) {
                    Some(p) => found = Some((f, p)),
                    None => below = f,
                }
            }
            match found {
                None => Placement::BeyondCatch,
                Some((least, mut placed)) => {
                    let steps = if refine { BLOWDOWN_BISECTIONS } else { 0 };
                    bisect(below, least, steps, |f| match long_enough(f) {
                        Some(p) => {
                            placed = p;
                            true
                        }
                        None => false,
                    });
                    Placement::Degraded(placed.0, placed.1)
                }
            }
        };
        (placement, min_s, requested_n)
    }

    /// The intake event requested as `open..close` (cylinder degrees): as requested when it is
    /// as long as two transitions, the release delay and the dwell at the speed, else placed by
    /// `rule`.
    fn intake(&self, rule: Degrade, open: f64, close: f64) -> Placed {
        let min_s = self
            .timing
            .min_event_s(ValveKind::Intake, self.dwell_s, 0.0);
        let placement = if deg_to_s(close - open, self.rpm) >= min_s {
            Placement::AsRequested
        } else {
            let needed = s_to_deg(min_s, self.rpm);
            let (o, c) = self.by_rule(rule, ValveKind::Intake, open, close, needed);
            Placement::Degraded(o, c)
        };
        (placement, min_s, 0.0)
    }

    /// The highest cylinder load, no more than `asked`, at which the engine's exhaust event can
    /// be placed within the blowdown the valves land against (bisection: less load, less gas, a
    /// shorter event): `asked` itself where it can, or where not even load 0 can.
    fn limited_load(&self, asked: f64) -> f64 {
        let rule = self.cfg.strategy.infeasible.rule(ValveKind::Exhaust);
        let (evo, evc) = (self.cfg.timing.evo_deg, self.cfg.timing.evc_deg);
        let placeable =
            |load: f64| self.exhaust(rule, evo, evc, load, false).0 != Placement::BeyondCatch;
        if placeable(asked) || !placeable(0.0) {
            return asked;
        }
        bisect(0.0, asked, LOAD_LIMIT_BISECTIONS, |load| !placeable(load)).0
    }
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
    /// Not flown: every placement of the exhaust event long enough to be flown either opens
    /// against more blowdown than the `max_n` newtons the valves land against
    /// ([`ValveTiming::max_blowdown_n`]) or meets the piston; the cylinder keeps its valves
    /// closed this cycle.
    BeyondCatch { max_n: f64 },
}

/// A counted, reported finding of the scheduler.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Diagnostic {
    /// An event shorter than the shortest feasible one at the planning speed, or an exhaust
    /// event whose blowdown at EVO is beyond what the valves land against.
    Infeasible {
        cycle: u64,
        valve: ValveId,
        rpm: f64,
        /// Requested length [ms].
        requested_ms: f64,
        /// Shortest feasible length against the requested EVO's blowdown, opening + T + r +
        /// dwell [ms].
        min_ms: f64,
        /// The blowdown at the requested EVO [N] (0 for an intake).
        blowdown_n: f64,
        resolution: Resolution,
    },
    /// A cylinder run at less load than asked, because its exhaust event could not be placed
    /// against the blowdown of the load asked (`strategy.beyond_catch = "limit_load"`); one per
    /// valve of the cylinder.
    LoadLimited {
        cycle: u64,
        valve: ValveId,
        rpm: f64,
        /// The cylinder's load as asked, 0..=1.
        requested_load: f64,
        /// The load it is run at.
        load: f64,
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
                blowdown_n,
                resolution,
            } => {
                write!(
                    f,
                    "cycle {cycle} {valve}: infeasible at {rpm} rpm ({requested_ms:.2} ms requested, {min_ms:.2} ms needed"
                )?;
                if blowdown_n > 0.0 {
                    write!(f, " against {blowdown_n:.0} N of blowdown")?;
                }
                write!(f, "): ")?;
                match resolution {
                    Resolution::Degraded {
                        open_deg,
                        close_deg,
                    } => write!(f, "degraded to {open_deg:.1}..{close_deg:.1} deg"),
                    Resolution::Skipped => write!(f, "skipped, cylinder closed this cycle"),
                    Resolution::NoRoom => write!(f, "no room in the cycle, cylinder closed"),
                    Resolution::BeyondCatch { max_n } => write!(
                        f,
                        "no placement within the {max_n:.0} N of blowdown the valves land against clears the piston, cylinder closed"
                    ),
                }
            }
            Diagnostic::LoadLimited {
                cycle,
                valve,
                rpm,
                requested_load,
                load,
            } => write!(
                f,
                "cycle {cycle} {valve}: cylinder load limited from {requested_load:.3} to {load:.3} at {rpm} rpm, the most whose blowdown its exhaust event can be placed against"
            ),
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
    /// Events flown at a limited cylinder load (`strategy.beyond_catch = "limit_load"`).
    pub load_limited: u64,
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
                Diagnostic::LoadLimited { valve, .. } => (valve, |c| &mut c.load_limited),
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
            total.load_limited += c.load_limited;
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
            "{} cycles, {} valve events: {} infeasible ({} degraded, {} skipped), {} at a limited load, {} clearance flags",
            self.cycles, t.events, t.infeasible, t.degraded, t.skipped, t.load_limited, t.clearance
        )
    }
}

/// The scheduler of one engine.
#[derive(Debug)]
pub struct Scheduler {
    config: EngineConfig,
    timing: ValveTiming,
    diagnostics: Diagnostics,
    next_cycle: u64,
    memo: Mutex<Memo>,
}

impl Clone for Scheduler {
    fn clone(&self) -> Self {
        Self {
            config: self.config.clone(),
            timing: self.timing,
            diagnostics: self.diagnostics.clone(),
            next_cycle: self.next_cycle,
            memo: Mutex::new(self.memo().clone()),
        }
    }
}

/// Entries the [`Memo`] holds before it starts again.
const MEMO_ENTRIES: usize = 4096;

/// Placements and load limits planned before, by speed (bits) and request: they are pure
/// functions of the engine, the valve timing, the speed and the load, and the exhaust's take
/// hundreds of clearance checks, so a plan at a speed seen before takes them from here.
#[derive(Debug, Clone, Default)]
struct Memo {
    placements: Vec<((u64, RequestKey), Placed)>,
    /// (speed, cylinder load asked) -> the load it is run at.
    limits: Vec<((u64, u64), f64)>,
}

impl Memo {
    fn placement(&mut self, key: (u64, RequestKey), make: impl FnOnce() -> Placed) -> Placed {
        memoised(&mut self.placements, key, make)
    }

    fn limit(&mut self, key: (u64, u64), make: impl FnOnce() -> f64) -> f64 {
        memoised(&mut self.limits, key, make)
    }
}

/// The value of `key` in `entries`, made and kept if it is not there (the entries start again
/// at [`MEMO_ENTRIES`]).
fn memoised<K: PartialEq + Copy, V: Copy>(
    entries: &mut Vec<(K, V)>,
    key: K,
    make: impl FnOnce() -> V,
) -> V {
    if let Some(&(_, value)) = entries.iter().find(|(k, _)| *k == key) {
        return value;
    }
    let value = make();
    if entries.len() >= MEMO_ENTRIES {
        entries.clear();
    }
    entries.push((key, value));
    value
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
            memo: Mutex::new(Memo::default()),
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
        *self.memo() = Memo::default();
        Ok(())
    }

    /// The memo, also after a panic elsewhere left its lock poisoned (it holds only finished
    /// entries).
    fn memo(&self) -> MutexGuard<'_, Memo> {
        self.memo.lock().unwrap_or_else(PoisonError::into_inner)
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
        let mut cylinder_load = cfg.cylinder_loads(op.load);
        let timing = self.timing;
        let dwell_s = cfg.strategy.min_dwell_ms * 1e-3;
        let cycle_s = deg_to_s(CYCLE_DEG, op.rpm);
        let issue_deg = self.issue_deg(cycle);
        let release_deg = s_to_deg(timing.release_delay_s, op.rpm);
        let ids = cfg.valve_ids();

        let mut skipped = vec![false; n];
        // The placements and load limits made before, at this speed (an exhaust placement
        // searches the blowdown and the clearance: hundreds of checks), and what this plan's
        // placements share.
        let mut memo = self.memo();
        let rpm_bits = op.rpm.to_bits();
        let placer = Placer {
            cfg,
            rpm: op.rpm,
            timing: &timing,
            dwell_s,
            evc_limit: OnceCell::new(),
        };
        let mut commands = Vec::with_capacity(ids.len());
        let mut diagnostics = Vec::new();
        for c in 0..n {
            if deactivated[c] {
                continue;
            }
            let cylinder = c as u32 + 1;
            let phase = cfg.phase_deg(cylinder).unwrap_or(0.0);
            let tdc_deg = CYCLE_DEG * cycle as f64 + phase;
            let asked = cylinder_load[c];
            let load = match cfg.strategy.beyond_catch {
                BeyondCatchRule::LimitLoad => {
                    memo.limit((rpm_bits, asked.to_bits()), || placer.limited_load(asked))
                }
                BeyondCatchRule::Skip => asked,
            };
            if load < asked {
                cylinder_load[c] = load;
                for id in ids.iter().filter(|id| id.cylinder == cylinder) {
                    diagnostics.push(Diagnostic::LoadLimited {
                        cycle,
                        valve: *id,
                        rpm: op.rpm,
                        requested_load: asked,
                        load,
                    });
                }
            }
            let requests = [
                Request {
                    kind: ValveKind::Exhaust,
                    open: cfg.timing.evo_deg,
                    close: cfg.timing.evc_deg,
                },
                Request {
                    kind: ValveKind::Intake,
                    open: cfg.timing.ivo_deg,
                    close: cfg.ivc_for_load(load),
                },
            ];
            // Feasibility of both events of the cylinder, in its own cycle.
            let mut resolved = [(0.0, 0.0, EventAction::AsRequested); 2];
            let mut infeasible = [None; 2];
            for (j, r) in requests.iter().enumerate() {
                let rule = cfg.strategy.infeasible.rule(r.kind);
                let requested_s = deg_to_s(r.close - r.open, op.rpm);
                let key = (r.kind, r.open.to_bits(), r.close.to_bits(), load.to_bits());
                let (placement, min_s, blowdown_n) =
                    memo.placement((rpm_bits, key), || match r.kind {
                        ValveKind::Exhaust => placer.exhaust(rule, r.open, r.close, load, true),
                        ValveKind::Intake => placer.intake(rule, r.open, r.close),
                    });
                let (open, close, action) = match placement {
                    Placement::Degraded(o, c) => (o, c, EventAction::Degraded),
                    Placement::AsRequested | Placement::BeyondCatch => {
                        (r.open, r.close, EventAction::AsRequested)
                    }
                };
                let flown_s = deg_to_s(close - open, op.rpm);
                let room = cycle_s - flown_s >= timing.release_delay_s + dwell_s
                    && tdc_deg + open - release_deg >= issue_deg;
                let resolution = match (placement, room, rule) {
                    (Placement::BeyondCatch, _, _) => Some(Resolution::BeyondCatch {
                        max_n: timing.max_blowdown_n,
                    }),
                    (_, false, _) => Some(Resolution::NoRoom),
                    (Placement::AsRequested, true, _) => None,
                    (Placement::Degraded(..), true, Degrade::Skip) => Some(Resolution::Skipped),
                    (
                        Placement::Degraded(..),
                        true,
                        Degrade::Centred | Degrade::HoldTdcEdge | Degrade::HoldBdcEdge,
                    ) => Some(Resolution::Degraded {
                        open_deg: tdc_deg + open,
                        close_deg: tdc_deg + close,
                    }),
                };
                if resolution.is_some_and(|res| !matches!(res, Resolution::Degraded { .. })) {
                    skipped[c] = true;
                }
                resolved[j] = (open, close, action);
                infeasible[j] = resolution.map(|res| (res, requested_s, min_s, blowdown_n));
            }
            // An event that cannot be flown closes the whole cylinder for the cycle.
            for (j, r) in requests.iter().enumerate() {
                let Some((mut resolution, requested_s, min_s, blowdown_n)) = infeasible[j] else {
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
                        blowdown_n,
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
