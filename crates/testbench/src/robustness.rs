//! The robustness grid: test worlds at the bounds of the plants a controller will meet.
//!
//! The acceptance bounds are: mass, springs and coil resistance ±15 %, the magnetic constants
//! (k1, k2, F_max(0), chi2_min(0)) ±10 %, position noise up to 10 um rms, a supply of 160-200 V
//! and a gas force up to 300 N against the opening. Each [`GridPoint`] is the base scenario with
//! exactly one of these departures of the true world at a bound, everything else as in the
//! base: the per-run spread too (so a point is the bound with the base's spread on top), and
//! the controller's model untouched (it still believes the base's actuator). Nothing is tuned
//! per point: the controller is the same for every point.
//!
//! A plant departure is applied like a factor of the spread ([`Spread::apply_factors`]): the
//! saturation onset follows k1, k2 and F_max, which keeps the saturated branch of the force law
//! defined (scaled alone, k1 +10 %, k2 -10 % or F_max -10 % would make the nominal actuator
//! invalid). A point whose world fails validation, or whose runs cannot be made (a drawn plant
//! that fails [`ActuatorParams::validate`](camless_physics::ActuatorParams::validate)), is
//! reported invalid with the reason, never skipped.
//!
//! Pure computation: the runs are [`run_many`]'s (rayon, results in run order), so a grid gives
//! the same figures for any number of threads.

use crate::runner::{ControllerChoice, DesignCache, Direction, RunOptions, Testbench};
use crate::scenario::{GasForce, Scenario, ScenarioError, Spread};
use crate::stats::Summary;
use serde::Serialize;
use std::ops::Range;

/// Mass, springs and coil resistance depart by this much [%].
pub const MECHANICAL_BOUND_PCT: f64 = 15.0;
/// The magnetic constants depart by this much [%].
pub const MAGNETIC_BOUND_PCT: f64 = 10.0;
/// The noisiest position sensor [m rms].
pub const POSITION_NOISE_BOUND_M: f64 = 10e-6;
/// The supply range [V].
pub const SUPPLY_BOUNDS_V: [f64; 2] = [160.0, 200.0];
/// The largest gas force against the opening [N].
pub const GAS_BOUND_N: f64 = 300.0;
/// The gas profile of the grid: (position from the closed seat [mm], force [N]).
pub const GAS_PROFILE: [(f64, f64); 3] = [(0.0, 300.0), (2.0, 80.0), (8.0, 0.0)];

/// A parameter of the true plant a grid point scales.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PlantParam {
    /// Moving mass.
    Mass,
    /// Both springs.
    Springs,
    /// Both coils' resistance.
    Resistance,
    /// k1, the linear force and inductance constant.
    K1,
    /// k2, the effective gap offset.
    K2,
    /// F_max(0), the saturated force on the seat.
    ForceMax,
    /// chi2_min(0), the saturated inductance on the seat.
    Chi2Min,
}

impl PlantParam {
    /// The name in a grid point's name.
    pub fn name(self) -> &'static str {
        match self {
            PlantParam::Mass => "mass",
            PlantParam::Springs => "springs",
            PlantParam::Resistance => "resistance",
            PlantParam::K1 => "k1",
            PlantParam::K2 => "k2",
            PlantParam::ForceMax => "force_max",
            PlantParam::Chi2Min => "chi2_min",
        }
    }

    /// Its slot in [`Spread::apply_factors`].
    fn factor_index(self) -> usize {
        match self {
            PlantParam::Mass => 0,
            PlantParam::Springs => 1,
            PlantParam::Resistance => 4,
            PlantParam::K1 => 5,
            PlantParam::K2 => 6,
            PlantParam::ForceMax => 7,
            PlantParam::Chi2Min => 8,
        }
    }
}

/// The one way a grid point's world departs from the base.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Departure {
    /// The base scenario as it is.
    Nominal,
    /// One plant parameter scaled by 1 + pct / 100.
    Plant { param: PlantParam, pct: f64 },
    /// The position sensor's noise [m rms] (quantisation and rate as in the base).
    PositionNoise { rms_m: f64 },
    /// The true supply rail [V] (the controller still believes its model's).
    Supply { volts: f64 },
    /// The gas force against the opening.
    Gas(GasForce),
}

impl Departure {
    /// A short name: "mass -15%", "supply 160 V", "gas 300 N".
    pub fn name(&self) -> String {
        match self {
            Departure::Nominal => "nominal".to_string(),
            Departure::Plant { param, pct } => format!("{} {pct:+}%", param.name()),
            Departure::PositionNoise { rms_m } => {
                format!("position noise {} um", (rms_m * 1e9).round() / 1e3)
            }
            Departure::Supply { volts } => format!("supply {volts} V"),
            Departure::Gas(g) => match (g.force_n, g.profile.as_deref()) {
                (Some(f), _) => format!("gas {f} N"),
                (None, Some(table)) => {
                    let forces: Vec<String> = table.iter().map(|(_, f)| f.to_string()).collect();
                    format!("gas profile {} N", forces.join("-"))
                }
                (None, None) => "gas (none)".to_string(),
            },
        }
    }

    /// Whether the departure acts on a transition in `direction` (the gas force acts on
    /// openings only; a closing transition sees the base world).
    pub fn acts_on(&self, direction: Direction) -> bool {
        !matches!(self, Departure::Gas(_)) || direction == Direction::Opening
    }

    /// The base scenario with this departure, validated.
    pub fn apply(&self, base: &Scenario) -> Result<Scenario, ScenarioError> {
        let mut s = base.clone();
        match self {
            Departure::Nominal => {}
            Departure::Plant { param, pct } => {
                let mut factors = [1.0; 9];
                factors[param.factor_index()] = 1.0 + pct / 100.0;
                s.plant = Spread::apply_factors(&base.plant, factors);
            }
            Departure::PositionNoise { rms_m } => s.sensors.position.noise_rms = *rms_m,
            Departure::Supply { volts } => {
                s.supply_v = *volts;
                s.plant.driver.supply_v = *volts;
            }
            Departure::Gas(g) => s.gas = g.clone(),
        }
        s.name = format!("{}, {}", base.name, self.name());
        s.validate()?;
        Ok(s)
    }
}

/// One test world of the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct GridPoint {
    /// Short name, e.g. "mass -15%".
    pub name: String,
    pub departure: Departure,
    /// The world, or why the departure does not give a valid one.
    pub scenario: Result<Scenario, ScenarioError>,
}

impl GridPoint {
    /// The point of `departure` over `base`.
    pub fn new(base: &Scenario, departure: Departure) -> Self {
        Self {
            name: departure.name(),
            scenario: departure.apply(base),
            departure,
        }
    }
}

/// The departures of the acceptance bounds, in the order of the grid.
pub fn departures() -> Vec<Departure> {
    let mut out = vec![Departure::Nominal];
    let params = [
        (PlantParam::Mass, MECHANICAL_BOUND_PCT),
        (PlantParam::Springs, MECHANICAL_BOUND_PCT),
        (PlantParam::Resistance, MECHANICAL_BOUND_PCT),
        (PlantParam::K1, MAGNETIC_BOUND_PCT),
        (PlantParam::K2, MAGNETIC_BOUND_PCT),
        (PlantParam::ForceMax, MAGNETIC_BOUND_PCT),
        (PlantParam::Chi2Min, MAGNETIC_BOUND_PCT),
    ];
    for (param, bound) in params {
        for pct in [-bound, bound] {
            out.push(Departure::Plant { param, pct });
        }
    }
    out.push(Departure::PositionNoise {
        rms_m: POSITION_NOISE_BOUND_M,
    });
    for volts in SUPPLY_BOUNDS_V {
        out.push(Departure::Supply { volts });
    }
    out.push(Departure::Gas(GasForce {
        blowdown: None,
        force_n: None,
        profile: Some(GAS_PROFILE.to_vec()),
    }));
    out.push(Departure::Gas(GasForce {
        blowdown: None,
        force_n: Some(GAS_BOUND_N),
        profile: None,
    }));
    out
}

/// The grid over `base` (normally [`Scenario::paper`]): one point per departure of
/// [`departures`], invalid ones included.
pub fn grid(base: &Scenario) -> Vec<GridPoint> {
    departures()
        .into_iter()
        .map(|d| GridPoint::new(base, d))
        .collect()
}

/// What a grid point gave.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GridOutcome {
    pub name: String,
    pub departure: Departure,
    /// The figures of the runs, or why the point could not be run (the error text with its
    /// causes).
    pub result: Result<Summary, String>,
}

impl GridOutcome {
    /// The figures, if the point was valid.
    pub fn summary(&self) -> Option<&Summary> {
        self.result.as_ref().ok()
    }

    /// Why the point could not be run, if it could not.
    pub fn invalid_reason(&self) -> Option<&str> {
        self.result.as_ref().err().map(String::as_str)
    }

    /// Valid, and no run failed.
    pub fn holds(&self) -> bool {
        self.summary().is_some_and(|s| s.failures == 0)
    }
}

/// An error and its causes, joined by ": ".
fn error_text(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(cause) = source {
        let more = cause.to_string();
        if !text.ends_with(&more) {
            text.push_str(": ");
            text.push_str(&more);
        }
        source = cause.source();
    }
    text
}

/// Runs `runs` of every point with `controller` (the same controller, designed for each
/// point's model, which is the base's), in grid order; the runs of a point through
/// [`run_many`]. An invalid point, or one whose runs cannot be made, gives its reason.
pub fn run_grid(
    points: &[GridPoint],
    controller: ControllerChoice,
    runs: Range<u64>,
    options: &RunOptions,
) -> Vec<GridOutcome> {
    // The points differ in the plant, not in the controller's model: one design serves all
    // (except where a point's scenario changes what the controller is told).
    let designs = DesignCache::new();
    points
        .iter()
        .map(|p| {
            let result = match &p.scenario {
                Err(e) => Err(error_text(e)),
                Ok(s) => Testbench::with_config_in(s, controller, controller.config(), &designs)
                    .and_then(|bench| bench.run_many(runs.clone(), options))
                    .map(|results| Summary::of(&results))
                    .map_err(|e| error_text(&e)),
            };
            GridOutcome {
                name: p.name.clone(),
                departure: p.departure.clone(),
                result,
            }
        })
        .collect()
}
