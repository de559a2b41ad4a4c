//! Exhaust gas force on an opening exhaust valve: a blowdown model scaled with load.
//!
//! At the base EVO (`timing.evo_deg`) the cylinder holds `p_evo(load)`, linear in the cylinder
//! load between `exhaust_gas.evo_bar_at_zero_load` and `evo_bar_at_full_load`; an exhaust valve
//! opened at another angle (a degraded event) sees the closed-cylinder polytropic pressure
//! `p_evo(load) (V(base EVO) / V(EVO))^n` with the volume from the slider-crank and the
//! compression ratio. The valve leaves its seat at
//! EVO and opens with the actuator's free-flight profile (a half cosine over the transition time
//! T). The cylinder blows down through the opening valve: the pressure excess over the exhaust
//! back pressure decays at a rate proportional to the lift (the curtain area),
//!
//! ```text
//! d(dp)/dt = -dp * (L(t) / L_full) / tau      =>      dp(t) = dp_evo * exp(-I(t) / tau),
//! I(t) = integral_0^t L / L_full dt' = (t - (T / pi) sin(pi t / T)) / 2   for 0 <= t <= T,
//! ```
//!
//! with `tau = exhaust_gas.blowdown_ms` the time constant at full lift. The force against the
//! opening is `dp(t) * pi d^2 / 4` over the exhaust valve head. It is defined over the lift range:
//! before EVO (t < 0) it is the force at EVO (the valve is still on its closed seat), once the
//! valve reaches full lift (t >= T) it is zero (the open seat carries it). Piston motion during
//! the blowdown and the pressure difference across a valve already open are neglected.

use std::f64::consts::PI;

use crate::clearance::piston_drop_mm;
use crate::config::{EngineConfig, Geometry};
use crate::crank::deg_to_s;

/// Pascal per bar.
pub const PA_PER_BAR: f64 = 1e5;

/// The blowdown of one exhaust event: what the plant needs to evaluate the gas force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blowdown {
    /// Cylinder pressure minus exhaust back pressure at EVO [Pa], >= 0.
    pub delta_p_pa: f64,
    /// Exhaust valve head area [m^2].
    pub head_area_m2: f64,
    /// Blowdown time constant at full lift [s].
    pub tau_s: f64,
}

/// Cylinder volume at cylinder angle `theta_deg` over the displacement: the clearance volume
/// 1 / (CR - 1) plus the swept part s(theta) / stroke.
pub fn volume_over_displacement(geometry: &Geometry, theta_deg: f64) -> f64 {
    1.0 / (geometry.compression_ratio - 1.0)
        + piston_drop_mm(geometry, theta_deg) / geometry.stroke_mm
}

/// Cylinder pressure when the exhaust valve opens at `evo_deg` (cylinder cycle, expansion
/// stroke) at cylinder `load` (clamped to 0..=1), absolute [bar].
pub fn evo_pressure_bar(config: &EngineConfig, load: f64, evo_deg: f64) -> f64 {
    let g = &config.exhaust_gas;
    let load = if load.is_nan() {
        0.0
    } else {
        load.clamp(0.0, 1.0)
    };
    let p_base = g.evo_bar_at_zero_load + load * (g.evo_bar_at_full_load - g.evo_bar_at_zero_load);
    let geo = &config.geometry;
    let ratio = volume_over_displacement(geo, config.timing.evo_deg)
        / volume_over_displacement(geo, evo_deg);
    p_base * ratio.powf(g.polytropic_exponent)
}

impl Blowdown {
    /// The blowdown of a cylinder at `load` (clamped to 0..=1) whose exhaust valve opens at
    /// `evo_deg` of its cycle (`config.timing.evo_deg` unless the event was degraded).
    pub fn at_evo(config: &EngineConfig, load: f64, evo_deg: f64) -> Self {
        let g = &config.exhaust_gas;
        let p_evo = evo_pressure_bar(config, load, evo_deg);
        let d = config.valves.exhaust_head_mm * 1e-3;
        Self {
            delta_p_pa: ((p_evo - g.exhaust_bar) * PA_PER_BAR).max(0.0),
            head_area_m2: PI * d * d / 4.0,
            tau_s: g.blowdown_ms * 1e-3,
        }
    }

    /// The force at EVO, before the valve moves [N].
    pub fn force_at_evo_n(&self) -> f64 {
        self.delta_p_pa * self.head_area_m2
    }

    /// Force against the opening [N], `t_s` after EVO (the valve leaving its seat), for a valve
    /// that opens over `transition_s`: the force at EVO for `t_s <= 0`, decaying with the
    /// blowdown while the valve opens, zero from full lift on.
    pub fn force_n(&self, t_s: f64, transition_s: f64) -> f64 {
        if t_s <= 0.0 {
            return self.force_at_evo_n();
        }
        if t_s >= transition_s {
            return 0.0;
        }
        let open_area_time = 0.5 * (t_s - transition_s / PI * (PI * t_s / transition_s).sin());
        self.force_at_evo_n() * (-open_area_time / self.tau_s).exp()
    }

    /// [`Self::force_n`] at `deg_since_evo` crank degrees after EVO at `rpm`.
    pub fn force_at_crank_n(&self, deg_since_evo: f64, rpm: f64, transition_s: f64) -> f64 {
        self.force_n(deg_to_s(deg_since_evo, rpm), transition_s)
    }

    /// Force against the opening [N] when the valve has lifted `lift_m` off its closed seat,
    /// on the half-cosine opening of `transition_s` to `full_lift_m` (zero at and beyond full
    /// lift).
    pub fn force_at_lift_n(&self, lift_m: f64, full_lift_m: f64, transition_s: f64) -> f64 {
        if lift_m >= full_lift_m {
            return 0.0;
        }
        let x = (lift_m / full_lift_m).max(0.0);
        let t = transition_s / PI * (1.0 - 2.0 * x).acos();
        self.force_n(t, transition_s)
    }

    /// The force as a lift table `(lift from the closed seat [mm], force [N])` of `points`
    /// (>= 2) evenly spaced lifts from 0 to full lift, the last one zero: the profile form of the
    /// testbench's gas force.
    pub fn lift_profile(
        &self,
        full_lift_m: f64,
        transition_s: f64,
        points: usize,
    ) -> Vec<(f64, f64)> {
        let points = points.max(2);
        (0..points)
            .map(|k| {
                let lift = full_lift_m * k as f64 / (points - 1) as f64;
                (
                    lift * 1e3,
                    self.force_at_lift_n(lift, full_lift_m, transition_s),
                )
            })
            .collect()
    }
}
