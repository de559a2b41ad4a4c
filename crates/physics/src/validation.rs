//! The paper's observations P1-P8 (shared/reference/anchors.md, section 1) as checks on a
//! parameter set: what each measures, the tolerance, and whether it holds. Used by the anchor
//! tests and printed by `camless report`, so the figures in the docs come from one place.

use crate::actuator::{Actuator, ActuatorState, PlantInput, Seat};
use crate::driver::{CoilDriver, DriveMode};
use crate::experiments::{
    open_loop_catch, release, Bench, ExperimentError, OpenLoopCatchSetup, ReleaseResult,
    ReleaseSetup, ReleaseStrategy,
};
use crate::params::ActuatorParams;
use serde::Serialize;

/// One observation of the paper checked against the model.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PaperCheck {
    /// P1 ... P8.
    pub id: &'static str,
    /// The fact as the paper states it.
    pub fact: &'static str,
    /// What the model gives, with units.
    pub measured: String,
    /// The allowed range (anchors.md).
    pub tolerance: &'static str,
    pub pass: bool,
}

/// Figures of the nominal experiments, measured once and shared by the checks.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PaperFigures {
    pub zero_voltage: ReleaseResult,
    pub reverse_pulse: ReleaseResult,
    /// Inductance chi2 on the seat at the holding current, over r [ms].
    pub holding_time_constant_ms: f64,
    /// Whether 0.4 A held the armature for 50 ms.
    pub holding_current_holds: bool,
    /// Mean catching-coil current from the touch to the end of the Fig. 8 record, full model
    /// and without saturation [A].
    pub catch_current_after_contact_a: (f64, f64),
    /// Contact velocity of the Fig. 8 experiment, full model and without saturation [m/s].
    pub catch_contact_velocity_mps: (f64, f64),
    /// Largest ratio F_lin / F over gaps <= 0.5 mm and currents up to 10 A (>= 1: over-estimate).
    pub unsaturated_force_ratio_max: f64,
    /// Smallest such ratio (must not fall below 1: the simplified model never under-estimates).
    pub unsaturated_force_ratio_min: f64,
    /// Acceleration at mid travel with no current [m/s^2] (spring equilibrium).
    pub mid_travel_acceleration: f64,
    /// Distinct coil voltages the PWM stage produces over a period at 37 % duty [V].
    pub pwm_levels_v: Vec<f64>,
}

/// The open-loop catch the P8 comparison runs (the Fig. 8 square wave).
pub fn fig8_setup() -> OpenLoopCatchSetup {
    OpenLoopCatchSetup {
        tau1_s: 1.5e-3,
        ..OpenLoopCatchSetup::default()
    }
}

/// Runs the experiments behind P1-P8 on `params`.
pub fn measure(params: &ActuatorParams) -> Result<PaperFigures, ExperimentError> {
    let bench = Bench::new(*params);
    let zero_voltage = release(
        &bench,
        &ReleaseSetup {
            strategy: ReleaseStrategy::ZeroVoltage,
            ..ReleaseSetup::default()
        },
    )?;
    let reverse_pulse = release(
        &bench,
        &ReleaseSetup {
            strategy: ReleaseStrategy::ReversePulse,
            ..ReleaseSetup::default()
        },
    )?;
    let mag = &params.magnet;
    let holding_time_constant_ms = mag.chi2(0.0, 0.4) / mag.resistance_ohm * 1e3;

    let mut plant = Actuator::new(
        *params,
        ActuatorState::held(params, Seat::Upper, 0.4),
        bench.method,
    );
    let hold = PlantInput::default().with_voltage(Seat::Upper, 0.4 * mag.resistance_ohm);
    let mut holding_current_holds = true;
    for _ in 0..50 {
        if !plant.advance(1e-3, &hold).is_empty() {
            holding_current_holds = false;
        }
    }

    let full = open_loop_catch(&bench, &fig8_setup());
    let unsat = open_loop_catch(
        &Bench::new(ActuatorParams {
            magnet: mag.without_saturation(),
            ..*params
        }),
        &fig8_setup(),
    );
    let after_contact = |r: &crate::experiments::OpenLoopCatchResult| {
        r.contact_time_s
            .and_then(|t| r.trace.mean_after(t, |s| s.current_lower_a.abs()))
            .unwrap_or(f64::NAN)
    };
    let (mut rmax, mut rmin) = (0.0_f64, f64::INFINITY);
    for gi in 0..=10 {
        let gap = 0.5e-3 * gi as f64 / 10.0;
        for ci in 1..=200 {
            let i = 10.0 * ci as f64 / 200.0;
            let ratio = mag.force_linear(gap, i) / mag.force(gap, i);
            rmax = rmax.max(ratio);
            rmin = rmin.min(ratio);
        }
    }
    let mid = crate::actuator::derivatives(
        params,
        crate::actuator::Contact::Free,
        &[0.0; crate::integrate::N],
        &PlantInput::default(),
    )[1];
    let driver = CoilDriver::new(params.driver, DriveMode::Pwm);
    let cmd = 0.37 * params.driver.supply_v;
    let mut levels: Vec<f64> = Vec::new();
    for k in 0..1000 {
        let t = k as f64 / 1000.0 / params.driver.pwm_hz;
        for v in [driver.pwm_output(t, cmd), driver.pwm_output(t, -cmd)] {
            if !levels.contains(&v) {
                levels.push(v);
            }
        }
    }
    levels.sort_by(f64::total_cmp);
    Ok(PaperFigures {
        zero_voltage,
        reverse_pulse,
        holding_time_constant_ms,
        holding_current_holds,
        catch_current_after_contact_a: (after_contact(&full), after_contact(&unsat)),
        catch_contact_velocity_mps: (
            full.contact_velocity_mps.unwrap_or(f64::NAN),
            unsat.contact_velocity_mps.unwrap_or(f64::NAN),
        ),
        unsaturated_force_ratio_max: rmax,
        unsaturated_force_ratio_min: rmin,
        mid_travel_acceleration: mid,
        pwm_levels_v: levels,
    })
}

/// The checks P1-P8 from measured figures.
pub fn checks(params: &ActuatorParams, f: &PaperFigures) -> Vec<PaperCheck> {
    let m = &params.mechanical;
    let d = &params.driver;
    let zv = &f.zero_voltage;
    let rp = &f.reverse_pulse;
    let vs = d.supply_v;
    vec![
        PaperCheck {
            id: "P1",
            fact: "travel 8 mm, z in [-4, 4] mm, spring equilibrium at z = 0",
            measured: format!(
                "travel {:.3} mm, acceleration at z = 0 {:.3e} m/s^2",
                2e3 * m.half_travel_m,
                f.mid_travel_acceleration
            ),
            tolerance: "exact",
            pass: m.half_travel_m == 4e-3 && f.mid_travel_acceleration == 0.0,
        },
        PaperCheck {
            id: "P2",
            fact: "supply 180 V, PWM 10 kHz, coil voltage in [-180, 180] V",
            measured: format!("{vs} V, {} Hz, PWM levels {:?} V", d.pwm_hz, f.pwm_levels_v),
            tolerance: "exact",
            pass: vs == 180.0 && d.pwm_hz == 10_000.0 && f.pwm_levels_v == vec![-vs, 0.0, vs],
        },
        PaperCheck {
            id: "P3",
            fact: "r about 5 ohm, L/R about 10 ms (about 50 mH) at holding",
            measured: format!(
                "r {} ohm, chi2/r at 0.4 A on the seat {:.2} ms",
                params.magnet.resistance_ohm, f.holding_time_constant_ms
            ),
            tolerance: "r 4-6 ohm; L/R 5-20 ms",
            pass: (4.0..=6.0).contains(&params.magnet.resistance_ohm)
                && (5.0..=20.0).contains(&f.holding_time_constant_ms),
        },
        PaperCheck {
            id: "P4",
            fact: "0.4 A holds the armature; motion starts near 0.1 A",
            measured: format!(
                "holds 50 ms: {}; current at motion {:.3} A",
                f.holding_current_holds, zv.current_at_motion_a
            ),
            tolerance: "release between 0.05 and 0.2 A",
            pass: f.holding_current_holds && (0.05..=0.2).contains(&zv.current_at_motion_a),
        },
        PaperCheck {
            id: "P5",
            fact: "release by V = 0: about 34 ms from command to motion",
            measured: format!("{:.2} ms", zv.release_delay_ms),
            tolerance: "25-45 ms",
            pass: (25.0..=45.0).contains(&zv.release_delay_ms),
        },
        PaperCheck {
            id: "P6",
            fact: "release by a reverse -180 V pulse: 1.2 ms",
            measured: format!(
                "{:.3} ms (pulse {:.2} ms, until the coil current is zero)",
                rp.release_delay_ms,
                rp.pulse_ms.unwrap_or(f64::NAN)
            ),
            tolerance: "<= 1.5 ms",
            pass: rp.release_delay_ms <= 1.5,
        },
        PaperCheck {
            id: "P7",
            fact: "the EMF raises the current after motion starts; drag adds 1-2 ms",
            measured: format!(
                "current {:.3} A at motion, peak {:.3} A after; transition {:.3} ms vs ideal {:.3} ms: +{:.3} ms",
                zv.current_at_motion_a,
                zv.peak_current_after_motion_a,
                zv.transition_ms,
                zv.ideal_transition_ms,
                zv.drag_ms
            ),
            tolerance: "0.5-2.5 ms extra",
            pass: zv.peak_current_after_motion_a > zv.current_at_motion_a
                && (0.5..=2.5).contains(&zv.drag_ms),
        },
        PaperCheck {
            id: "P8",
            fact: "without saturation the force at small gaps is over-estimated and the current under-predicted",
            measured: format!(
                "F_lin/F at gaps <= 0.5 mm: {:.3}..{:.1}; Fig. 8 catch: current after contact {:.3} A (full) vs {:.3} A (no saturation), contact velocity {:.3} vs {:.3} m/s",
                f.unsaturated_force_ratio_min,
                f.unsaturated_force_ratio_max,
                f.catch_current_after_contact_a.0,
                f.catch_current_after_contact_a.1,
                f.catch_contact_velocity_mps.0,
                f.catch_contact_velocity_mps.1,
            ),
            tolerance: "sign of both errors",
            pass: f.unsaturated_force_ratio_min >= 1.0 - 1e-12
                && f.unsaturated_force_ratio_max > 1.05
                && f.catch_current_after_contact_a.1 < f.catch_current_after_contact_a.0
                && f.catch_contact_velocity_mps.1 > f.catch_contact_velocity_mps.0,
        },
    ]
}
