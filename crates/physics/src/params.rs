//! Actuator parameters: mechanical, magnetic, coil driver.
//!
//! Every struct is `Copy`, has a `Default` equal to the nominal calibrated actuator
//! (`deploy/config/actuator.toml` holds the same numbers), and is validated by [`ActuatorParams::validate`]
//! with an error that names the field, the value and the allowed range.

use serde::{Deserialize, Serialize};

/// Everything the plant model needs. Both coils share one [`MagnetParams`]: the actuator is symmetric.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ActuatorParams {
    pub mechanical: MechanicalParams,
    pub magnet: MagnetParams,
    pub driver: DriverParams,
}

/// Lumped moving mass on two preloaded springs (equilibrium at mid travel).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MechanicalParams {
    /// Moving mass: armature, valve, retainers and a share of the springs [kg].
    pub mass_kg: f64,
    /// Stiffness of each of the two springs, k_s [N/m]; the combined stiffness is 2 k_s.
    pub spring_n_per_m: f64,
    /// Viscous damping k_b [N s/m].
    pub damping_n_s_per_m: f64,
    /// Coulomb friction F_f [N].
    pub friction_n: f64,
    /// Half of the armature travel z_0 [m]: the seats are at z = ±z_0.
    pub half_travel_m: f64,
    /// Coefficient of restitution at the seats (0 = dead landing, 1 = elastic).
    pub restitution: f64,
}

/// The magnetic circuit of one coil: the paper's force law (eqs. 3-6) and incremental
/// inductance (eqs. 8-9). `x` is the air gap [m], `i` the coil current [A].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MagnetParams {
    /// Coil resistance r [ohm].
    pub resistance_ohm: f64,
    /// k1 of F_lin = k1 i^2 / (2 (k2 + x)^2) [H m].
    pub k1_h_m: f64,
    /// k2, the effective gap offset [m].
    pub k2_m: f64,
    /// k3 of chi2_lin = k1 / (k2 + x) - k3 [H]. Negative values are a leakage inductance: flux
    /// that links the coil without crossing the gap, so the force falls as the gap opens at
    /// constant flux (what lets the armature leave the seat; see CALIBRATION.md).
    pub k3_h: f64,
    /// k6 of the saturation onset i_x = k6 + k7 x [A].
    pub k6_a: f64,
    /// k7 of the saturation onset i_x = k6 + k7 x [A/m].
    pub k7_a_per_m: f64,
    /// F_max(0) of F_max(x) = F_max(0) / (1 + x / x_F)^2 [N].
    pub force_max_at_seat_n: f64,
    /// x_F, the gap over which the saturated force falls [m].
    pub force_max_gap_m: f64,
    /// chi2_min(0) of chi2_min(x) = chi2_min(0) / (1 + x / x_L) [H].
    pub chi2_min_at_seat_h: f64,
    /// x_L, the gap over which the saturated inductance falls [m].
    pub chi2_min_gap_m: f64,
    /// k of eq. 9: how fast chi2 falls to chi2_min above i_x [1/A].
    pub chi2_decay_per_a: f64,
    /// `false` gives the paper's simplified model without saturation (Fig. 8 dashed line).
    #[serde(default = "yes")]
    pub saturation: bool,
}

fn yes() -> bool {
    true
}

/// The PWM voltage driver of each coil.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverParams {
    /// Supply rail: the coil voltage is limited to ±supply [V].
    pub supply_v: f64,
    /// PWM switching frequency [Hz].
    pub pwm_hz: f64,
}

impl Default for MechanicalParams {
    fn default() -> Self {
        Self {
            mass_kg: 0.27,
            spring_n_per_m: 158_000.0,
            damping_n_s_per_m: 7.5,
            friction_n: 4.0,
            half_travel_m: 4.0e-3,
            restitution: 0.2,
        }
    }
}

impl Default for MagnetParams {
    fn default() -> Self {
        Self {
            resistance_ohm: 5.0,
            k1_h_m: 4.0e-5,
            k2_m: 13.8e-6,
            k3_h: -0.06,
            k6_a: 0.112,
            k7_a_per_m: 8116.0,
            force_max_at_seat_n: 1450.0,
            force_max_gap_m: 200.0e-3,
            chi2_min_at_seat_h: 0.05,
            chi2_min_gap_m: 0.5e-3,
            chi2_decay_per_a: 500.0,
            saturation: true,
        }
    }
}

impl Default for DriverParams {
    fn default() -> Self {
        Self {
            supply_v: 180.0,
            pwm_hz: 10_000.0,
        }
    }
}

/// A parameter outside its allowed range, or a set that is inconsistent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("{field} must be {expected}, got {value}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("{what}: {detail}")]
    Inconsistent { what: &'static str, detail: String },
    #[error("{0}")]
    Parse(String),
}

/// Checks `lo <= value <= hi` (and that it is finite).
pub(crate) fn check(
    field: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    expected: &'static str,
) -> Result<(), ParamError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ParamError::OutOfRange {
            field,
            value,
            expected,
        })
    }
}

impl ActuatorParams {
    /// Parses TOML (unknown fields rejected) and validates the result.
    pub fn from_toml_str(text: &str) -> Result<Self, ParamError> {
        let params: Self = toml::from_str(text).map_err(|e| ParamError::Parse(e.to_string()))?;
        params.validate()?;
        Ok(params)
    }

    /// The parameters as TOML, in the layout [`Self::from_toml_str`] reads.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("actuator parameters always serialise")
    }

    /// Checks every value against its physical range, then the consistency of the magnetic
    /// curves over the whole travel (the saturated branch must lie above the linear one).
    pub fn validate(&self) -> Result<(), ParamError> {
        let m = &self.mechanical;
        check(
            "mechanical.mass_kg",
            m.mass_kg,
            1e-3,
            10.0,
            "in 0.001..=10 kg",
        )?;
        check(
            "mechanical.spring_n_per_m",
            m.spring_n_per_m,
            1.0,
            1e7,
            "in 1..=1e7 N/m",
        )?;
        check(
            "mechanical.damping_n_s_per_m",
            m.damping_n_s_per_m,
            0.0,
            1e4,
            "in 0..=1e4 N s/m",
        )?;
        check(
            "mechanical.friction_n",
            m.friction_n,
            0.0,
            1e4,
            "in 0..=1e4 N",
        )?;
        check(
            "mechanical.half_travel_m",
            m.half_travel_m,
            1e-4,
            0.05,
            "in 1e-4..=0.05 m",
        )?;
        check(
            "mechanical.restitution",
            m.restitution,
            0.0,
            1.0,
            "in 0..=1",
        )?;
        let g = &self.magnet;
        check(
            "magnet.resistance_ohm",
            g.resistance_ohm,
            1e-3,
            1e3,
            "in 0.001..=1000 ohm",
        )?;
        check("magnet.k1_h_m", g.k1_h_m, 1e-9, 1.0, "in 1e-9..=1 H m")?;
        check("magnet.k2_m", g.k2_m, 1e-8, 0.01, "in 1e-8..=0.01 m")?;
        check("magnet.k3_h", g.k3_h, -10.0, 10.0, "in -10..=10 H")?;
        check("magnet.k6_a", g.k6_a, 1e-4, 100.0, "in 1e-4..=100 A")?;
        check(
            "magnet.k7_a_per_m",
            g.k7_a_per_m,
            0.0,
            1e7,
            "in 0..=1e7 A/m",
        )?;
        check(
            "magnet.force_max_at_seat_n",
            g.force_max_at_seat_n,
            1.0,
            1e6,
            "in 1..=1e6 N",
        )?;
        check(
            "magnet.force_max_gap_m",
            g.force_max_gap_m,
            1e-5,
            1.0,
            "in 1e-5..=1 m",
        )?;
        check(
            "magnet.chi2_min_at_seat_h",
            g.chi2_min_at_seat_h,
            1e-6,
            100.0,
            "in 1e-6..=100 H",
        )?;
        check(
            "magnet.chi2_min_gap_m",
            g.chi2_min_gap_m,
            1e-6,
            1.0,
            "in 1e-6..=1 m",
        )?;
        check(
            "magnet.chi2_decay_per_a",
            g.chi2_decay_per_a,
            1e-3,
            1e5,
            "in 0.001..=1e5 1/A",
        )?;
        let d = &self.driver;
        check("driver.supply_v", d.supply_v, 1.0, 1000.0, "in 1..=1000 V")?;
        check("driver.pwm_hz", d.pwm_hz, 100.0, 1e6, "in 100..=1e6 Hz")?;
        self.magnet.check_curves(2.0 * m.half_travel_m)
    }
}
