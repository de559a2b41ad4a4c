//! Scenarios: the world a controller is tested in, described separately from what the
//! controller believes.
//!
//! A scenario file is TOML merged into the paper-like default ([`PAPER_TOML`]), so it lists only
//! what differs; the merged table is then read strictly (unknown fields rejected) and every value
//! is checked with an error naming the field, the value and the allowed range.

use camless_physics::{ActuatorParams, DriveMode, ParamError, PlantInput, SensorParams};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, StandardNormal};
use serde::{Deserialize, Serialize};

/// The paper-like default scenario, the text of `deploy/scenarios/paper.toml`.
pub const PAPER_TOML: &str = include_str!("../../../deploy/scenarios/paper.toml");

/// A test world: the true plant and its per-run spread, the sensors, the delay and supply, the
/// gas force, and how a transition is measured; plus the controller's belief (`model`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Shown in reports.
    pub name: String,
    /// Root of every random stream of the runs (spread, sensor noise).
    pub seed: u64,
    /// The true actuator before the per-run spread; `driver.supply_v` is `supply_v`.
    pub plant: ActuatorParams,
    /// What the controller believes the actuator to be.
    pub model: ActuatorParams,
    pub spread: Spread,
    pub sensors: Sensors,
    /// From the sample a command is computed on to the instant the coil sees it [us].
    pub control_delay_us: f64,
    /// True supply rail [V]; overrides `plant.driver.supply_v`.
    pub supply_v: f64,
    /// PWM switching or its average.
    pub drive: DriveMode,
    pub gas: GasForce,
    /// The gas force against opening the controller is told to expect and plans for (an
    /// engine's blowdown model hands it over); none by default: the true `gas` is then unseen.
    #[serde(default = "GasForce::none")]
    pub model_gas: GasForce,
    pub transition: TransitionSetup,
}

/// Random spread of the true plant, drawn once per run. Every factor is drawn for every run,
/// in the order of the fields, whether its percentage is zero or not: changing one percentage
/// never changes the draws of the others.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spread {
    pub distribution: SpreadDistribution,
    /// Moving mass [%].
    pub mass_pct: f64,
    /// Both springs, one factor [%].
    pub spring_pct: f64,
    /// Viscous damping [%].
    pub damping_pct: f64,
    /// Coulomb friction [%].
    pub friction_pct: f64,
    /// Coil resistance, both coils [%].
    pub resistance_pct: f64,
    /// k1, the linear force and inductance constant [%].
    pub k1_pct: f64,
    /// k2, the effective gap offset [%].
    pub k2_pct: f64,
    /// F_max(0), the saturated force on the seat [%].
    pub force_max_pct: f64,
    /// chi2_min(0), the saturated inductance on the seat [%].
    pub chi2_min_pct: f64,
}

/// How a spread factor 1 + p/100 is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpreadDistribution {
    /// p uniform in [-pct, +pct].
    Uniform,
    /// p normal with standard deviation pct, redrawn beyond 3 sigma.
    Normal,
}

/// The position and current sensors (one current sensor per coil, same settings), and the
/// drivers' supply measurement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensors {
    /// Armature position [m].
    pub position: SensorParams,
    /// Coil current [A].
    pub current: SensorParams,
    /// The coil drivers' supply rail (DC link) [V].
    pub supply: SupplySensor,
}

/// The supply rail as the controller reads it: once, at power-up, averaged so long that its
/// noise does not matter, and rounded to `quantization` [V]. A controller that measures it
/// plans and clips its voltages to the rail it has, not the one its model was written for:
/// planned for 180 V on a 160 V rail, its full-supply phases (the release pulse, the flux
/// build-up) fall short by 20 V where it believes it has them, and the observer integrates
/// volts the coil never saw.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupplySensor {
    /// Whether the controller reads the rail; `false`: it believes `model.driver.supply_v`.
    pub measured: bool,
    /// The reading's step [V]: the controller designs for the rail rounded to it, so rails a
    /// fraction of a step apart share one design.
    pub quantization: f64,
}

/// Gas force against the opening, along +z (towards the closed seat). It acts during opening
/// transitions only, from the command until the first touch of the open seat: the cylinder has
/// blown down by then. Exactly one of the two forms is given.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GasForce {
    /// A constant force [N].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub force_n: Option<f64>,
    /// (position from the closed seat [mm], force [N]), positions increasing; linearly
    /// interpolated, held at the end values outside the table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub profile: Option<Vec<(f64, f64)>>,
    /// A cylinder blowing down through the opening valve (an exhaust valve at EVO): the force
    /// decays with the flow area the valve has opened, integrated over the time since the
    /// command (the plant integrates it along the actual lift). Plant only: a controller's
    /// belief (`model_gas`) is a constant or a profile.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blowdown: Option<BlowdownGas>,
}

/// The gas force of a blowdown: `force_n * exp(-A / tau)`, A the integral over time of the
/// lift over the full lift (the open flow area as a fraction of the full one) [s].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlowdownGas {
    /// The force on the closed valve at the command [N].
    pub force_n: f64,
    /// Decay time constant with the valve fully open [ms].
    pub tau_ms: f64,
}

impl GasForce {
    /// No gas force.
    pub fn none() -> Self {
        Self {
            force_n: Some(0.0),
            profile: None,
            blowdown: None,
        }
    }

    /// The force at `lift_m` from the closed seat [N], `open_area_s` (the integral of the lift
    /// fraction over the time since the command, [`BlowdownGas`]) into the opening: what the
    /// plant makes of [`GasForce::plant_input`].
    pub fn at_after(&self, lift_m: f64, open_area_s: f64) -> f64 {
        self.plant_input(lift_m).gas_force_at(open_area_s)
    }

    /// The gas part of the plant's input with the valve at `lift_m` (coil voltages 0): a
    /// blowdown as its force at the command and its time constant, which the plant decays with
    /// the exposure it integrates inside its steps; otherwise the force there.
    pub fn plant_input(&self, lift_m: f64) -> PlantInput {
        let (gas_force_n, blowdown_tau_s) = match self.blowdown {
            Some(b) => (b.force_n, b.tau_ms * 1e-3),
            None => (self.at(lift_m), 0.0),
        };
        PlantInput {
            gas_force_n,
            blowdown_tau_s,
            ..PlantInput::default()
        }
    }

    /// Whether the force is a profile over the lift (which the runner holds piecewise
    /// constant, re-evaluated every [`crate::GAS_PROFILE_STEP_S`] of flight).
    pub fn varies_with_lift(&self) -> bool {
        self.blowdown.is_none() && self.force_n.is_none() && self.profile.is_some()
    }

    /// The force at `lift_m` from the closed seat [N] (a blowdown: at the command).
    pub fn at(&self, lift_m: f64) -> f64 {
        if let Some(b) = self.blowdown {
            return b.force_n;
        }
        if let Some(f) = self.force_n {
            return f;
        }
        let Some(table) = self.profile.as_deref() else {
            return 0.0;
        };
        let x = lift_m * 1e3;
        match table {
            [] => 0.0,
            [(_, f)] => *f,
            [(x0, f0), ..] if x <= *x0 => *f0,
            [.., (xn, fnn)] if x >= *xn => *fnn,
            _ => table.windows(2).find(|w| x <= w[1].0).map_or(0.0, |w| {
                let ((xa, fa), (xb, fb)) = (w[0], w[1]);
                fa + (fb - fa) * (x - xa) / (xb - xa)
            }),
        }
    }

    /// The same as the controller's belief (lift in metres); a constant is one point.
    pub fn belief(&self) -> camless_control::reference::GasBelief {
        use camless_control::reference::GasBelief;
        let points: Vec<(f64, f64)> = match (self.force_n, self.profile.as_deref()) {
            (Some(f), _) => vec![(0.0, f)],
            (None, Some(table)) => table.iter().map(|&(x, f)| (x * 1e-3, f)).collect(),
            (None, None) => Vec::new(),
        };
        GasBelief::from_points(&points).unwrap_or_default()
    }

    /// Whether the force changes during a flight (the runner then steps finer).
    pub fn varies_with_travel(&self) -> bool {
        self.blowdown.is_some()
            || (self.force_n.is_none() && self.profile.as_ref().is_some_and(|p| p.len() > 1))
    }
}

/// How one transition is commanded and judged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransitionSetup {
    /// Held on the start seat this long before the command [ms].
    pub hold_before_ms: f64,
    /// Energy window and resting check after the command [ms].
    pub window_ms: f64,
    /// A first touch later than this after the command is Late [ms].
    pub deadline_ms: f64,
    /// Farther than this from the target seat after the first touch is a Bounce [mm].
    pub bounce_mm: f64,
    /// Warm-up cycles of learning controllers (one transition away, one back) [cycles].
    pub learning_cycles: u32,
}

/// A scenario that cannot be used, with the field, the value and what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    /// Not TOML, an unknown field, or a value of the wrong type.
    #[error("{0}")]
    Parse(String),
    /// A value outside its range.
    #[error("{field} must be {expected}, got {value}")]
    OutOfRange {
        field: String,
        value: f64,
        expected: String,
    },
    /// Settings that do not fit together.
    #[error("{what}: {detail}")]
    Inconsistent { what: String, detail: String },
    /// The plant or the model parameters are invalid (`which` is "plant" or "model").
    #[error("{which}.{error}")]
    Params {
        which: &'static str,
        error: ParamError,
    },
}

fn check(field: &str, value: f64, lo: f64, hi: f64, expected: &str) -> Result<(), ScenarioError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ScenarioError::OutOfRange {
            field: field.to_string(),
            value,
            expected: expected.to_string(),
        })
    }
}

/// A syntax error, with the file's line and a caret (several lines, as toml writes it).
fn parse_error(e: impl std::fmt::Display) -> ScenarioError {
    ScenarioError::Parse(e.to_string().trim_end().to_string())
}

/// A field error of the merged table: the value deserializer ends its messages with
/// "\nin `path`\n"; one line reads better.
fn field_error(e: impl std::fmt::Display) -> ScenarioError {
    let text = e.to_string();
    let one_line: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    ScenarioError::Parse(one_line.join(" "))
}

/// Merges `over` into `base`: tables field by field, everything else (arrays too) replaced.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

impl Scenario {
    /// The paper-like default scenario (nominal plant and model).
    pub fn paper() -> Self {
        Self::from_toml_str("").expect("the embedded paper scenario is valid (tested)")
    }

    /// Parses a scenario over the paper-like default with nominal plant and model.
    pub fn from_toml_str(text: &str) -> Result<Self, ScenarioError> {
        Self::from_toml_str_over(text, &ActuatorParams::default())
    }

    /// Parses a scenario over the paper-like default whose plant and model start from `base`
    /// (e.g. a `--params` file) instead of the nominal actuator.
    pub fn from_toml_str_over(text: &str, base: &ActuatorParams) -> Result<Self, ScenarioError> {
        let user: toml::Table = text.parse().map_err(parse_error)?;
        let plant_supply = user
            .get("plant")
            .and_then(|p| p.get("driver"))
            .and_then(|d| d.get("supply_v"));
        let supply = user.get("supply_v").and_then(toml::Value::as_float);
        // Written out by `to_toml_string` equal to supply_v; anything else is a contradiction.
        if let Some(v) = plant_supply.filter(|v| v.as_float() != supply) {
            return Err(ScenarioError::Inconsistent {
                what: "plant.driver.supply_v".to_string(),
                detail: format!(
                    "the true supply is set by the top-level supply_v, got plant.driver.supply_v = {v}"
                ),
            });
        }
        let mut merged: toml::Table = PAPER_TOML.parse().map_err(parse_error)?;
        let base_table = match toml::Value::try_from(base) {
            Ok(toml::Value::Table(t)) => t,
            _ => return Err(ScenarioError::Parse("actuator parameters as TOML".into())),
        };
        merged.insert("plant".into(), toml::Value::Table(base_table.clone()));
        merged.insert("model".into(), toml::Value::Table(base_table));
        let mut user = user;
        // A [gas] table replaces the default whole: it holds one of two exclusive forms.
        if let Some(gas) = user.remove("gas") {
            merged.insert("gas".into(), gas);
        }
        if let Some(gas) = user.remove("model_gas") {
            merged.insert("model_gas".into(), gas);
        }
        merge(&mut merged, user);
        let mut scenario: Scenario = toml::Value::Table(merged).try_into().map_err(field_error)?;
        scenario.plant.driver.supply_v = scenario.supply_v;
        scenario.validate()?;
        Ok(scenario)
    }

    /// The supply rail the controller designs for [V]: the true rail as its sensor reads it
    /// ([`SupplySensor`]), or what its model says if it does not measure it.
    pub fn controller_supply_v(&self) -> f64 {
        let sensor = &self.sensors.supply;
        if !sensor.measured {
            return self.model.driver.supply_v;
        }
        if sensor.quantization > 0.0 {
            (self.supply_v / sensor.quantization).round() * sensor.quantization
        } else {
            self.supply_v
        }
    }

    /// What the controller designs with and believes: the model, on the supply it measures.
    pub fn controller_model(&self) -> ActuatorParams {
        let mut model = self.model;
        model.driver.supply_v = self.controller_supply_v();
        model
    }

    /// The scenario as TOML (every field written out), readable by [`Self::from_toml_str`].
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a scenario always serialises")
    }

    /// Checks every value against its range; the plant and model with
    /// [`ActuatorParams::validate`].
    pub fn validate(&self) -> Result<(), ScenarioError> {
        check("supply_v", self.supply_v, 1.0, 1000.0, "in 1..=1000 V")?;
        check(
            "control_delay_us",
            self.control_delay_us,
            0.0,
            1000.0,
            "in 0..=1000 us",
        )?;
        self.plant
            .validate()
            .map_err(|error| ScenarioError::Params {
                which: "plant",
                error,
            })?;
        self.model
            .validate()
            .map_err(|error| ScenarioError::Params {
                which: "model",
                error,
            })?;
        check(
            "sensors.supply.quantization",
            self.sensors.supply.quantization,
            0.0,
            100.0,
            "in 0..=100 V",
        )?;
        self.controller_model()
            .validate()
            .map_err(|error| ScenarioError::Params {
                which: "model (with the measured supply)",
                error,
            })?;
        self.spread.validate()?;
        let sensors = [
            ("sensors.position", &self.sensors.position, 1e-3, "m"),
            ("sensors.current", &self.sensors.current, 10.0, "A"),
        ];
        for (name, s, max, unit) in sensors {
            check(
                &format!("{name}.noise_rms"),
                s.noise_rms,
                0.0,
                max,
                &format!("in 0..={max} {unit}"),
            )?;
            check(
                &format!("{name}.quantization"),
                s.quantization,
                0.0,
                max,
                &format!("in 0..={max} {unit}"),
            )?;
            check(
                &format!("{name}.sample_hz"),
                s.sample_hz,
                100.0,
                1e7,
                "in 100..=1e7 Hz",
            )?;
        }
        self.validate_gas()?;
        let t = &self.transition;
        check(
            "transition.hold_before_ms",
            t.hold_before_ms,
            0.5,
            100.0,
            "in 0.5..=100 ms",
        )?;
        check(
            "transition.window_ms",
            t.window_ms,
            1.0,
            100.0,
            "in 1..=100 ms",
        )?;
        check(
            "transition.deadline_ms",
            t.deadline_ms,
            0.1,
            t.window_ms,
            &format!("in 0.1..=window_ms ({} ms)", t.window_ms),
        )?;
        let travel_mm = 2e3 * self.plant.mechanical.half_travel_m;
        check(
            "transition.bounce_mm",
            t.bounce_mm,
            1e-3,
            travel_mm,
            &format!("in 0.001..={travel_mm} mm (the travel)"),
        )?;
        check(
            "transition.learning_cycles",
            f64::from(t.learning_cycles),
            0.0,
            1000.0,
            "in 0..=1000",
        )
    }

    fn validate_gas(&self) -> Result<(), ScenarioError> {
        if self.model_gas.blowdown.is_some() {
            return Err(ScenarioError::Inconsistent {
                what: "model_gas".to_string(),
                detail: "a blowdown is for the plant's gas only; tell the controller a constant \
                         or a profile"
                    .to_string(),
            });
        }
        self.validate_gas_table(&self.gas, "gas", 64)?;
        self.validate_gas_table(&self.model_gas, "model_gas", 8)
    }

    fn validate_gas_table(
        &self,
        g: &GasForce,
        name: &str,
        max_points: usize,
    ) -> Result<(), ScenarioError> {
        const MAX_N: f64 = 2000.0;
        if let Some(b) = g.blowdown {
            if g.force_n.is_some() || g.profile.is_some() {
                return Err(ScenarioError::Inconsistent {
                    what: name.to_string(),
                    detail: "give exactly one of force_n, profile or blowdown".to_string(),
                });
            }
            check(
                &format!("{name}.blowdown.force_n"),
                b.force_n,
                0.0,
                MAX_N,
                "in 0..=2000 N",
            )?;
            return check(
                &format!("{name}.blowdown.tau_ms"),
                b.tau_ms,
                0.01,
                1000.0,
                "in 0.01..=1000 ms",
            );
        }
        match (g.force_n, g.profile.as_deref()) {
            (Some(_), Some(_)) | (None, None) => Err(ScenarioError::Inconsistent {
                what: name.to_string(),
                detail: "give exactly one of force_n (a constant) or profile (a table over travel)"
                    .to_string(),
            }),
            (Some(f), None) => check(&format!("{name}.force_n"), f, 0.0, MAX_N, "in 0..=2000 N"),
            (None, Some(table)) => {
                if !(2..=max_points).contains(&table.len()) {
                    return Err(ScenarioError::OutOfRange {
                        field: format!("{name}.profile"),
                        value: table.len() as f64,
                        expected: format!(
                            "a table of 2..={max_points} [position_mm, force_n] points"
                        ),
                    });
                }
                let travel_mm = 2e3 * self.plant.mechanical.half_travel_m;
                let mut prev = f64::NEG_INFINITY;
                for (k, &(x, f)) in table.iter().enumerate() {
                    let lo = if k == 0 { 0.0 } else { prev };
                    if !(x.is_finite() && x >= 0.0 && x <= travel_mm && (k == 0 || x > prev)) {
                        return Err(ScenarioError::OutOfRange {
                            field: format!("{name}.profile[{k}] position"),
                            value: x,
                            expected: format!(
                                "in {lo}..={travel_mm} mm from the closed seat, increasing"
                            ),
                        });
                    }
                    check(
                        &format!("{name}.profile[{k}] force"),
                        f,
                        0.0,
                        MAX_N,
                        "in 0..=2000 N",
                    )?;
                    prev = x;
                }
                Ok(())
            }
        }
    }

    /// The true plant of run `run`: the spread drawn from the run's own stream.
    pub fn plant_for_run(&self, run: u64) -> Result<ActuatorParams, ScenarioError> {
        let mut rng = crate::seeds::rng(self.seed, run, crate::seeds::Stream::Spread);
        let p = self.spread.apply(&self.plant, &mut rng);
        p.validate().map_err(|error| ScenarioError::Inconsistent {
            what: format!("spread, run {run}"),
            detail: format!("the drawn plant is invalid: {error}"),
        })?;
        Ok(p)
    }
}

impl Spread {
    /// No spread at all.
    pub fn none() -> Self {
        Self {
            distribution: SpreadDistribution::Uniform,
            mass_pct: 0.0,
            spring_pct: 0.0,
            damping_pct: 0.0,
            friction_pct: 0.0,
            resistance_pct: 0.0,
            k1_pct: 0.0,
            k2_pct: 0.0,
            force_max_pct: 0.0,
            chi2_min_pct: 0.0,
        }
    }

    fn fields(&self) -> [(&'static str, f64); 9] {
        [
            ("spread.mass_pct", self.mass_pct),
            ("spread.spring_pct", self.spring_pct),
            ("spread.damping_pct", self.damping_pct),
            ("spread.friction_pct", self.friction_pct),
            ("spread.resistance_pct", self.resistance_pct),
            ("spread.k1_pct", self.k1_pct),
            ("spread.k2_pct", self.k2_pct),
            ("spread.force_max_pct", self.force_max_pct),
            ("spread.chi2_min_pct", self.chi2_min_pct),
        ]
    }

    /// Percentages up to 30 %: a normal factor cut at 3 sigma then stays above 0.1.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        for (field, v) in self.fields() {
            check(field, v, 0.0, 30.0, "in 0..=30 %")?;
        }
        Ok(())
    }

    /// One factor 1 + p/100 per field, in field order.
    fn draw(&self, rng: &mut ChaCha8Rng) -> [f64; 9] {
        let mut out = [1.0; 9];
        for (slot, (_, pct)) in out.iter_mut().zip(self.fields()) {
            let unit = match self.distribution {
                SpreadDistribution::Uniform => rng.gen_range(-1.0..=1.0),
                SpreadDistribution::Normal => loop {
                    let z: f64 = StandardNormal.sample(rng);
                    if z.abs() <= 3.0 {
                        break z;
                    }
                },
            };
            *slot = 1.0 + unit * pct / 100.0;
        }
        out
    }

    /// `nominal` with the factors of one draw applied. The saturation onset (k6, k7) follows
    /// k1, k2 and F_max so that F_max(0) keeps its calibrated margin over the linear force at
    /// the onset: the saturated branch stays well defined for every draw.
    pub fn apply(&self, nominal: &ActuatorParams, rng: &mut ChaCha8Rng) -> ActuatorParams {
        Self::apply_factors(nominal, self.draw(rng))
    }

    /// `nominal` with the factors `[mass, spring, damping, friction, resistance, k1, k2,
    /// force_max, chi2_min]` (the order of the fields) applied by the rule of a drawn spread:
    /// the saturation onset (k6, k7) follows k1, k2 and F_max. A factor of 1 leaves its
    /// parameter as it is.
    pub fn apply_factors(nominal: &ActuatorParams, factors: [f64; 9]) -> ActuatorParams {
        let [m, ks, kb, ff, r, s1, s2, sf, sl] = factors;
        let mut p = *nominal;
        p.mechanical.mass_kg *= m;
        p.mechanical.spring_n_per_m *= ks;
        p.mechanical.damping_n_s_per_m *= kb;
        p.mechanical.friction_n *= ff;
        p.magnet.resistance_ohm *= r;
        p.magnet.k1_h_m *= s1;
        p.magnet.k2_m *= s2;
        p.magnet.force_max_at_seat_n *= sf;
        p.magnet.chi2_min_at_seat_h *= sl;
        // F_lin(0, k6) = k1 k6^2 / (2 k2^2) scales with sf when k6 scales with k2 sqrt(sf / s1).
        let onset = (sf / s1).sqrt();
        p.magnet.k6_a *= s2 * onset;
        p.magnet.k7_a_per_m *= onset;
        p
    }
}
