//! The engine description: geometry, valves, firing order, base timing, speed range, strategy
//! and the exhaust gas model, read from TOML (unknown fields rejected) and validated field by
//! field with an error that names the field, the value and the allowed range.
//!
//! Crank-angle convention (used everywhere in this crate): an angle of a cylinder is in degrees of
//! *that cylinder's own* 720° cycle, counted from its firing TDC (top dead centre at the start of
//! the expansion stroke). 0-180 is expansion, 180 bottom dead centre, 180-360 exhaust, 360 the
//! gas-exchange TDC, 360-540 intake, 540 BDC, 540-720 compression. So "IVO 15° BTDC" is
//! `ivo_deg = 345`, "IVC 35° ABDC" is `ivc_deg = 575`, "EVO 40° BBDC" is `evo_deg = 140` and
//! "EVC 12° ATDC" is `evc_deg = 372`. The engine's crank angle (see [`crate::crank`]) is counted
//! from the firing TDC of cylinder 1; cylinder k reaches its firing TDC at [`EngineConfig::phase_deg`].
//!
//! An event's open angle is where the valve's lift rises through `timing.checking_lift_mm`, its
//! close angle where the lift falls through it again (as cam timing is quoted at a checking
//! lift): the valve leaves the closed seat a little before the open angle and lands on it a
//! little after the close angle.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::schedule::{ValveTiming, TIMING_FIELDS};

/// `deploy/config/i4.toml`, the default engine, embedded at build time.
pub const DEFAULT_I4_TOML: &str = include_str!("../../../deploy/config/i4.toml");

/// Degrees of crank rotation in one four-stroke cycle.
pub const CYCLE_DEG: f64 = 720.0;

/// A whole engine. `Default` is the I4 of `deploy/config/i4.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EngineConfig {
    /// A name for reports.
    pub name: String,
    /// Number of cylinders, 1..=16.
    pub cylinders: u32,
    /// Inline or vee.
    pub layout: Layout,
    /// Angle between the banks of a vee engine [deg]; absent for an inline engine.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bank_angle_deg: Option<f64>,
    /// Cylinder numbers (1-based) in firing order; cylinder `firing_order[i]` fires `i * 720 / n`
    /// degrees after cylinder `firing_order[0]`, which must be cylinder 1.
    pub firing_order: Vec<u32>,
    pub geometry: Geometry,
    pub valves: Valves,
    pub timing: BaseTiming,
    pub speed: SpeedRange,
    pub strategy: Strategy,
    pub exhaust_gas: ExhaustGas,
    /// The valve side's timing the scheduler plans with (optional; absent: the nominal
    /// actuator's, [`ValveTiming::default`]): for another actuator, measured with
    /// `benches/exhaust-opening.py`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub valve_timing: Option<ValveTimingConfig>,
}

/// The `[valve_timing]` table of an engine file: [`ValveTiming`] in the file's units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValveTimingConfig {
    /// One transition, seat to seat [ms]: every closing, and an intake opening.
    pub transition_ms: f64,
    /// From the release command to the valve leaving its seat [ms].
    pub release_delay_ms: f64,
    /// An exhaust opening against no blowdown [ms].
    pub exhaust_opening_ms: f64,
    /// How much longer an exhaust opening takes per newton of blowdown at EVO [us/N].
    pub exhaust_opening_us_per_n: f64,
    /// The largest blowdown at EVO the exhaust valves land against [N].
    pub max_blowdown_n: f64,
}

impl ValveTimingConfig {
    /// The values as written, in the order of the scheduler's timing fields (`TIMING_FIELDS`,
    /// which holds their ranges).
    fn values(&self) -> [f64; 5] {
        [
            self.transition_ms,
            self.exhaust_opening_ms,
            self.exhaust_opening_us_per_n,
            self.max_blowdown_n,
            self.release_delay_ms,
        ]
    }
}

impl From<ValveTimingConfig> for ValveTiming {
    fn from(c: ValveTimingConfig) -> Self {
        Self {
            transition_s: c.transition_ms * 1e-3,
            release_delay_s: c.release_delay_ms * 1e-3,
            exhaust_opening_s: c.exhaust_opening_ms * 1e-3,
            exhaust_opening_s_per_n: c.exhaust_opening_us_per_n * 1e-6,
            max_blowdown_n: c.max_blowdown_n,
        }
    }
}

/// Cylinder arrangement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    Inline,
    Vee,
}

/// Slider-crank geometry of every cylinder.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geometry {
    /// Cylinder bore [mm].
    pub bore_mm: f64,
    /// Piston stroke [mm] (twice the crank radius).
    pub stroke_mm: f64,
    /// Connecting rod length, centre to centre [mm].
    pub rod_mm: f64,
    /// Geometric compression ratio (cylinder volume at BDC over volume at TDC).
    pub compression_ratio: f64,
}

/// Valves of every cylinder and their clearance to the piston.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Valves {
    /// Intake valves per cylinder, 1..=3.
    pub intake_per_cylinder: u32,
    /// Exhaust valves per cylinder, 1..=3.
    pub exhaust_per_cylinder: u32,
    /// Intake valve head diameter [mm].
    pub intake_head_mm: f64,
    /// Exhaust valve head diameter [mm]: the area the blowdown pressure acts on.
    pub exhaust_head_mm: f64,
    /// Full valve lift [mm]: the actuator's travel between its seats (8 mm, anchors P1).
    pub full_lift_mm: f64,
    /// Distance along the valve axis from the closed valve head to the piston (the floor of its
    /// valve pocket) with the piston at TDC [mm]. The valve is taken parallel to the bore axis,
    /// which is conservative for an inclined valve.
    pub tdc_clearance_mm: f64,
    /// Smallest valve-to-piston gap allowed while the valve is open [mm]; less is flagged.
    pub min_clearance_mm: f64,
}

/// Base (full-load) timing in degrees of each cylinder's own 720° cycle from its firing TDC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaseTiming {
    /// Intake valve opening [deg], 270..=450 (90° BTDC to 90° ATDC of the gas-exchange TDC).
    pub ivo_deg: f64,
    /// Intake valve closing at full load [deg], 480..=690 (60° BBDC to 150° ABDC).
    pub ivc_deg: f64,
    /// Exhaust valve opening [deg], 90..=240 (90° BBDC to 60° ABDC).
    pub evo_deg: f64,
    /// Exhaust valve closing [deg], 300..=450 (60° BTDC to 90° ATDC).
    pub evc_deg: f64,
    /// The checking lift the four angles are timed at [mm], 0.01..=2: an opening is where the
    /// lift rises through it, a closing where it falls through it, as cam timing is quoted. A
    /// soft landing's last micrometres vary in time from flight to flight; the gas flow has
    /// all but stopped by then. Default [`DEFAULT_CHECKING_LIFT_MM`].
    #[serde(default = "default_checking_lift_mm")]
    pub checking_lift_mm: f64,
}

/// The checking lift of a configuration that gives none [mm] (0.006 in).
pub const DEFAULT_CHECKING_LIFT_MM: f64 = 0.15;

fn default_checking_lift_mm() -> f64 {
    DEFAULT_CHECKING_LIFT_MM
}

/// Allowed engine speed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedRange {
    /// Lowest speed [rpm].
    pub min_rpm: f64,
    /// Highest speed [rpm].
    pub max_rpm: f64,
}

/// Scheduling strategy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Strategy {
    /// Shortest time a valve rests on its open seat before it is released again [ms].
    pub min_dwell_ms: f64,
    /// How far ahead of a cycle its plan is issued [crank deg]: the plan of cycle c is issued
    /// at engine crank angle `720 c - lookahead_deg`.
    pub lookahead_deg: f64,
    /// What the scheduler does with an event too short to be flown at the current speed.
    pub infeasible: Infeasible,
    /// What the scheduler does where no placement of a cylinder's exhaust event opens against
    /// a blowdown the valves land against (default `limit_load`).
    #[serde(default)]
    pub beyond_catch: BeyondCatchRule,
    pub early_ivc: EarlyIvc,
    pub deactivation: Deactivation,
}

/// The degradation rule of infeasible events, per valve kind (see docs/engine.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Infeasible {
    /// Rule for intake events (default `hold_tdc_edge`: IVO kept, IVC as early as feasible).
    pub intake: Degrade,
    /// Rule for exhaust events (default `hold_bdc_edge`: EVO kept where the piston allows).
    pub exhaust: Degrade,
}

impl Infeasible {
    /// The rule for `kind`.
    pub fn rule(&self, kind: ValveKind) -> Degrade {
        match kind {
            ValveKind::Intake => self.intake,
            ValveKind::Exhaust => self.exhaust,
        }
    }
}

/// The stated degradation of an infeasible event (see docs/engine.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Degrade {
    /// Fly the shortest feasible event instead, keeping the edge at the gas-exchange TDC (IVO of
    /// an intake event, EVC of an exhaust event) and moving the other edge towards BDC (IVC later,
    /// EVO earlier). Degradation then never brings a valve nearer the piston.
    HoldTdcEdge,
    /// Fly the shortest feasible event instead, keeping the edge at BDC (IVC of an intake event,
    /// EVO of an exhaust event) and moving the other edge across the gas-exchange TDC (IVO
    /// earlier, EVC later) as far as the piston allows; beyond that, moving the event towards
    /// the [`Degrade::HoldTdcEdge`] placement by the least angle that clears the piston. An
    /// exhaust valve then opens against the cylinder pressure it was planned for where it can.
    HoldBdcEdge,
    /// Fly the shortest feasible event instead, centred on the requested one (the valve opens
    /// earlier and closes later by the same angle).
    Centred,
    /// Keep every valve of the cylinder closed for that cycle (the cylinder is deactivated for
    /// one cycle, so an intake never opens against trapped exhaust gas).
    Skip,
}

/// What the scheduler does with a cylinder whose exhaust event cannot be placed within the
/// blowdown the valves land against (docs/engine.md, "Degradation rule").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BeyondCatchRule {
    /// Run the cylinder at the highest load (no more than asked) whose blowdown the exhaust
    /// event can be placed against: less torque, but the cylinder keeps firing.
    #[default]
    LimitLoad,
    /// Keep every valve of the cylinder closed for that cycle.
    Skip,
}

/// Load control by early intake valve closing. The map is linear in load between two endpoints:
/// IVC = `ivc_at_low_load_deg` at load <= `load_range[0]`, IVC = `timing.ivc_deg` at load >=
/// `load_range[1]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EarlyIvc {
    /// Loads (0..=1) at which the map reaches its early and its base endpoint.
    pub load_range: [f64; 2],
    /// IVC at low load [deg of the cylinder cycle], in `timing.ivo_deg` (exclusive) to
    /// `timing.ivc_deg`.
    pub ivc_at_low_load_deg: f64,
}

/// Cylinder deactivation: the valves of a deactivated cylinder stay closed, no events.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Deactivation {
    /// Cylinders deactivated at every load.
    pub always: Vec<u32>,
    /// Cylinders deactivated while the engine load is below `below_load`.
    pub at_low_load: Vec<u32>,
    /// Load threshold of `at_low_load`, 0..=1 (0 never deactivates them).
    pub below_load: f64,
}

/// The blowdown model of the exhaust gas force (see [`crate::gas`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExhaustGas {
    /// Exhaust manifold (back) pressure, absolute [bar].
    pub exhaust_bar: f64,
    /// Cylinder pressure at the base EVO (`timing.evo_deg`) at zero load, absolute [bar].
    pub evo_bar_at_zero_load: f64,
    /// Cylinder pressure at the base EVO at full load, absolute [bar].
    pub evo_bar_at_full_load: f64,
    /// Polytropic exponent of the expansion: an EVO at another angle sees the pressure scaled by
    /// (V(base EVO) / V(EVO))^exponent.
    pub polytropic_exponent: f64,
    /// Blowdown time constant with the exhaust valves at full lift [ms]; the effective constant
    /// scales with the inverse of the lift.
    pub blowdown_ms: f64,
}

/// Intake or exhaust.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ValveKind {
    Intake,
    Exhaust,
}

/// One valve of the engine: cylinder (1-based), kind and index within the kind (1-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ValveId {
    pub cylinder: u32,
    pub kind: ValveKind,
    pub index: u32,
}

impl fmt::Display for ValveId {
    /// `c1.in1`, `c3.ex2`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let kind = match self.kind {
            ValveKind::Intake => "in",
            ValveKind::Exhaust => "ex",
        };
        write!(f, "c{}.{}{}", self.cylinder, kind, self.index)
    }
}

/// A configuration that cannot be read or is out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A value outside its allowed range (or an inconsistent set, such as a firing order that
    /// is not a permutation of the cylinders).
    #[error("{field} must be {expected}, got {value}")]
    OutOfRange {
        field: String,
        value: String,
        expected: String,
    },
    /// Not TOML of the expected shape (unknown or missing field, wrong type).
    #[error("engine config: {0}")]
    Parse(String),
}

fn out_of_range(field: &str, value: impl fmt::Display, expected: impl Into<String>) -> ConfigError {
    ConfigError::OutOfRange {
        field: field.to_string(),
        value: value.to_string(),
        expected: expected.into(),
    }
}

/// `lo <= value <= hi` and finite, else an error naming field, value and `lo..=hi unit`.
fn check(field: &str, value: f64, lo: f64, hi: f64, unit: &str) -> Result<(), ConfigError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        let unit = if unit.is_empty() {
            String::new()
        } else {
            format!(" {unit}")
        };
        Err(out_of_range(field, value, format!("in {lo}..={hi}{unit}")))
    }
}

fn check_int(field: &str, value: u32, lo: u32, hi: u32) -> Result<(), ConfigError> {
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(out_of_range(field, value, format!("in {lo}..={hi}")))
    }
}

fn list(values: &[u32]) -> String {
    let items: Vec<String> = values.iter().map(u32::to_string).collect();
    format!("[{}]", items.join(", "))
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self::from_toml_str(DEFAULT_I4_TOML).expect("the embedded i4.toml is valid (tested)")
    }
}

impl EngineConfig {
    /// Parses TOML (unknown fields rejected) and validates the result.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// The configuration as TOML in the layout [`Self::from_toml_str`] reads (no comments).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("an engine config always serialises")
    }

    /// Checks every value against its range, then the consistency of the whole.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.name.trim().is_empty() || self.name.len() > 80 {
            return Err(out_of_range(
                "name",
                format!("{:?}", self.name),
                "a non-empty name of at most 80 bytes",
            ));
        }
        check_int("cylinders", self.cylinders, 1, 16)?;
        self.validate_layout()?;
        self.validate_firing_order()?;
        self.validate_geometry()?;
        self.validate_valves()?;
        self.validate_timing()?;
        let s = &self.speed;
        check("speed.min_rpm", s.min_rpm, 100.0, 20_000.0, "rpm")?;
        check("speed.max_rpm", s.max_rpm, s.min_rpm, 20_000.0, "rpm")?;
        if s.max_rpm <= s.min_rpm {
            return Err(out_of_range(
                "speed.max_rpm",
                s.max_rpm,
                format!("above speed.min_rpm = {}", s.min_rpm),
            ));
        }
        self.validate_strategy()?;
        self.validate_gas()?;
        self.validate_valve_timing()
    }

    /// The valve timing the scheduler plans with: the file's `[valve_timing]`, or the nominal
    /// actuator's.
    pub fn valve_timing(&self) -> ValveTiming {
        self.valve_timing
            .map_or_else(ValveTiming::default, ValveTiming::from)
    }

    fn validate_valve_timing(&self) -> Result<(), ConfigError> {
        let Some(c) = self.valve_timing else {
            return Ok(());
        };
        for (f, value) in TIMING_FIELDS.iter().zip(c.values()) {
            check(
                &format!("valve_timing.{}", f.file_name),
                value,
                f.lo,
                f.hi,
                f.file_unit,
            )?;
        }
        Ok(())
    }

    fn validate_layout(&self) -> Result<(), ConfigError> {
        match (self.layout, self.bank_angle_deg) {
            (Layout::Inline, None) => Ok(()),
            (Layout::Inline, Some(a)) => Err(out_of_range(
                "bank_angle_deg",
                a,
                "absent for layout = \"inline\"",
            )),
            (Layout::Vee, None) => Err(out_of_range(
                "bank_angle_deg",
                "nothing",
                "given for layout = \"vee\" (in 15..=180 deg)",
            )),
            (Layout::Vee, Some(a)) => {
                check("bank_angle_deg", a, 15.0, 180.0, "deg")?;
                if self.cylinders.is_multiple_of(2) {
                    Ok(())
                } else {
                    Err(out_of_range(
                        "cylinders",
                        self.cylinders,
                        "even for layout = \"vee\" (two equal banks)",
                    ))
                }
            }
        }
    }

    fn validate_firing_order(&self) -> Result<(), ConfigError> {
        let n = self.cylinders;
        let order = &self.firing_order;
        let mut sorted = order.clone();
        sorted.sort_unstable();
        let permutation = sorted.iter().copied().eq(1..=n);
        if !permutation {
            return Err(out_of_range(
                "firing_order",
                list(order),
                format!("each cylinder 1..={n} exactly once"),
            ));
        }
        if order.first() != Some(&1) {
            return Err(out_of_range(
                "firing_order",
                list(order),
                "a list starting with cylinder 1 (the crank angle is counted from its firing TDC)",
            ));
        }
        Ok(())
    }

    fn validate_geometry(&self) -> Result<(), ConfigError> {
        let g = &self.geometry;
        check("geometry.bore_mm", g.bore_mm, 30.0, 200.0, "mm")?;
        check("geometry.stroke_mm", g.stroke_mm, 30.0, 200.0, "mm")?;
        let r = g.stroke_mm / 2.0;
        check(
            "geometry.rod_mm",
            g.rod_mm,
            2.0 * r,
            6.0 * r,
            "mm (2 to 6 crank radii)",
        )?;
        check(
            "geometry.compression_ratio",
            g.compression_ratio,
            4.0,
            25.0,
            "",
        )
    }

    fn validate_valves(&self) -> Result<(), ConfigError> {
        let v = &self.valves;
        let bore = self.geometry.bore_mm;
        check_int("valves.intake_per_cylinder", v.intake_per_cylinder, 1, 3)?;
        check_int("valves.exhaust_per_cylinder", v.exhaust_per_cylinder, 1, 3)?;
        let unit = format!("mm (10 mm to 0.6 x geometry.bore_mm = {bore} mm)");
        check(
            "valves.intake_head_mm",
            v.intake_head_mm,
            10.0,
            0.6 * bore,
            &unit,
        )?;
        check(
            "valves.exhaust_head_mm",
            v.exhaust_head_mm,
            10.0,
            0.6 * bore,
            &unit,
        )?;
        check("valves.full_lift_mm", v.full_lift_mm, 2.0, 15.0, "mm")?;
        check(
            "valves.tdc_clearance_mm",
            v.tdc_clearance_mm,
            0.0,
            30.0,
            "mm",
        )?;
        check(
            "valves.min_clearance_mm",
            v.min_clearance_mm,
            0.0,
            5.0,
            "mm",
        )
    }

    fn validate_timing(&self) -> Result<(), ConfigError> {
        let t = &self.timing;
        check(
            "timing.ivo_deg",
            t.ivo_deg,
            270.0,
            450.0,
            "deg of the cylinder cycle",
        )?;
        check(
            "timing.ivc_deg",
            t.ivc_deg,
            480.0,
            690.0,
            "deg of the cylinder cycle",
        )?;
        check(
            "timing.evo_deg",
            t.evo_deg,
            90.0,
            240.0,
            "deg of the cylinder cycle",
        )?;
        check(
            "timing.evc_deg",
            t.evc_deg,
            300.0,
            450.0,
            "deg of the cylinder cycle",
        )?;
        let half_lift_mm = 0.5 * self.valves.full_lift_mm;
        check(
            "timing.checking_lift_mm",
            t.checking_lift_mm,
            0.01,
            2.0f64.min(half_lift_mm),
            "mm (and below half the full lift)",
        )
    }

    fn validate_strategy(&self) -> Result<(), ConfigError> {
        let s = &self.strategy;
        check("strategy.min_dwell_ms", s.min_dwell_ms, 0.0, 10.0, "ms")?;
        check(
            "strategy.lookahead_deg",
            s.lookahead_deg,
            90.0,
            720.0,
            "crank deg",
        )?;
        let e = &s.early_ivc;
        let [lo, hi] = e.load_range;
        check("strategy.early_ivc.load_range[0]", lo, 0.0, 1.0, "")?;
        check("strategy.early_ivc.load_range[1]", hi, 0.0, 1.0, "")?;
        if hi <= lo {
            return Err(out_of_range(
                "strategy.early_ivc.load_range",
                format!("[{lo}, {hi}]"),
                "two loads in 0..=1, the first below the second",
            ));
        }
        let (ivo, ivc) = (self.timing.ivo_deg, self.timing.ivc_deg);
        let v = e.ivc_at_low_load_deg;
        if !(v.is_finite() && v > ivo && v <= ivc) {
            return Err(out_of_range(
                "strategy.early_ivc.ivc_at_low_load_deg",
                v,
                format!(
                    "after timing.ivo_deg = {ivo} and not after timing.ivc_deg = {ivc} (deg of the cylinder cycle)"
                ),
            ));
        }
        let d = &s.deactivation;
        let n = self.cylinders;
        for (field, cylinders) in [
            ("strategy.deactivation.always", &d.always),
            ("strategy.deactivation.at_low_load", &d.at_low_load),
        ] {
            let mut seen = vec![false; n as usize];
            for &c in cylinders.iter() {
                let fresh =
                    (1..=n).contains(&c) && !std::mem::replace(&mut seen[c as usize - 1], true);
                if !fresh {
                    return Err(out_of_range(
                        field,
                        list(cylinders),
                        format!("distinct cylinder numbers in 1..={n}"),
                    ));
                }
            }
        }
        check(
            "strategy.deactivation.below_load",
            d.below_load,
            0.0,
            1.0,
            "",
        )?;
        let all_off = (1..=n).all(|c| d.always.contains(&c) || d.at_low_load.contains(&c));
        if all_off {
            return Err(out_of_range(
                "strategy.deactivation",
                format!(
                    "always = {} and at_low_load = {}",
                    list(&d.always),
                    list(&d.at_low_load)
                ),
                "lists that leave at least one cylinder firing",
            ));
        }
        Ok(())
    }

    fn validate_gas(&self) -> Result<(), ConfigError> {
        let g = &self.exhaust_gas;
        check("exhaust_gas.exhaust_bar", g.exhaust_bar, 0.5, 5.0, "bar")?;
        check(
            "exhaust_gas.evo_bar_at_zero_load",
            g.evo_bar_at_zero_load,
            g.exhaust_bar,
            20.0,
            "bar (from exhaust_gas.exhaust_bar)",
        )?;
        check(
            "exhaust_gas.evo_bar_at_full_load",
            g.evo_bar_at_full_load,
            g.evo_bar_at_zero_load,
            20.0,
            "bar (from exhaust_gas.evo_bar_at_zero_load)",
        )?;
        check(
            "exhaust_gas.polytropic_exponent",
            g.polytropic_exponent,
            1.0,
            1.7,
            "",
        )?;
        check("exhaust_gas.blowdown_ms", g.blowdown_ms, 0.05, 20.0, "ms")
    }

    /// Valves of one cylinder (intake plus exhaust).
    pub fn valves_per_cylinder(&self) -> usize {
        (self.valves.intake_per_cylinder + self.valves.exhaust_per_cylinder) as usize
    }

    /// Valves of the engine.
    pub fn valve_count(&self) -> usize {
        self.cylinders as usize * self.valves_per_cylinder()
    }

    /// Every valve, in index order: cylinder by cylinder, intake valves before exhaust valves.
    pub fn valve_ids(&self) -> Vec<ValveId> {
        let v = &self.valves;
        (1..=self.cylinders)
            .flat_map(|cylinder| {
                let intake = (1..=v.intake_per_cylinder).map(move |index| ValveId {
                    cylinder,
                    kind: ValveKind::Intake,
                    index,
                });
                let exhaust = (1..=v.exhaust_per_cylinder).map(move |index| ValveId {
                    cylinder,
                    kind: ValveKind::Exhaust,
                    index,
                });
                intake.chain(exhaust)
            })
            .collect()
    }

    /// The position of `id` in [`Self::valve_ids`], if the engine has that valve.
    pub fn valve_index(&self, id: ValveId) -> Option<usize> {
        let v = &self.valves;
        let per_kind = match id.kind {
            ValveKind::Intake => v.intake_per_cylinder,
            ValveKind::Exhaust => v.exhaust_per_cylinder,
        };
        if !(1..=self.cylinders).contains(&id.cylinder) || !(1..=per_kind).contains(&id.index) {
            return None;
        }
        let offset = match id.kind {
            ValveKind::Intake => 0,
            ValveKind::Exhaust => v.intake_per_cylinder,
        };
        Some(
            (id.cylinder as usize - 1) * self.valves_per_cylinder()
                + (offset + id.index - 1) as usize,
        )
    }

    /// Degrees between two consecutive firings, 720 / n.
    pub fn firing_interval_deg(&self) -> f64 {
        CYCLE_DEG / f64::from(self.cylinders)
    }

    /// Engine crank angle of the firing TDC of `cylinder` (1-based) within a cycle: its index in
    /// the firing order times 720 / n. `None` for a cylinder the engine does not have.
    pub fn phase_deg(&self, cylinder: u32) -> Option<f64> {
        let k = self.firing_order.iter().position(|&c| c == cylinder)?;
        Some(k as f64 * self.firing_interval_deg())
    }

    /// IVC for a cylinder load (clamped to 0..=1) by the early-IVC map [deg of the cylinder
    /// cycle]: non-decreasing in load, `ivc_at_low_load_deg` at and below `load_range[0]`,
    /// `timing.ivc_deg` at and above `load_range[1]`, linear between.
    pub fn ivc_for_load(&self, load: f64) -> f64 {
        let e = &self.strategy.early_ivc;
        let [lo, hi] = e.load_range;
        let load = if load.is_nan() {
            0.0
        } else {
            load.clamp(0.0, 1.0)
        };
        let s = ((load - lo) / (hi - lo)).clamp(0.0, 1.0);
        e.ivc_at_low_load_deg + s * (self.timing.ivc_deg - e.ivc_at_low_load_deg)
    }

    /// Whether each cylinder (index = cylinder - 1) is deactivated at engine load `load`.
    pub fn deactivated(&self, load: f64) -> Vec<bool> {
        let d = &self.strategy.deactivation;
        (1..=self.cylinders)
            .map(|c| d.always.contains(&c) || (load < d.below_load && d.at_low_load.contains(&c)))
            .collect()
    }

    /// The load of each cylinder (index = cylinder - 1) at engine load `load`: the active
    /// cylinders carry the engine's, `load * n / active`, at most 1; a deactivated one 0.
    pub fn cylinder_loads(&self, load: f64) -> Vec<f64> {
        let deactivated = self.deactivated(load);
        let active = deactivated.iter().filter(|d| !**d).count().max(1);
        let n = self.cylinders as usize;
        deactivated
            .iter()
            .map(|&off| {
                if off {
                    0.0
                } else {
                    (load * n as f64 / active as f64).min(1.0)
                }
            })
            .collect()
    }
}
