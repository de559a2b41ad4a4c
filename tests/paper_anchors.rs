//! P1-P8 of shared/reference/anchors.md against the nominal parameters: each test asserts the
//! paper's figure with the tolerance anchors.md gives. The figures come from
//! `camless_physics::validation::measure`, the same code `camless report` prints.
#![allow(clippy::unwrap_used)]

use camless_physics::validation::{self, PaperFigures};
use camless_physics::ActuatorParams;
use std::sync::OnceLock;

fn figures() -> &'static PaperFigures {
    static F: OnceLock<PaperFigures> = OnceLock::new();
    F.get_or_init(|| validation::measure(&ActuatorParams::default()).unwrap())
}

fn check(id: &str) {
    let p = ActuatorParams::default();
    let c = validation::checks(&p, figures())
        .into_iter()
        .find(|c| c.id == id)
        .unwrap();
    assert!(
        c.pass,
        "{id} fails: {} (tolerance {})",
        c.measured, c.tolerance
    );
}

#[test]
fn p1_travel_and_spring_equilibrium() {
    let p = ActuatorParams::default();
    assert_eq!(p.mechanical.half_travel_m, 4e-3);
    assert_eq!(figures().mid_travel_acceleration, 0.0);
    check("P1");
}

#[test]
fn p2_supply_and_pwm_rails() {
    assert_eq!(figures().pwm_levels_v, vec![-180.0, 0.0, 180.0]);
    check("P2");
}

#[test]
fn p3_resistance_and_holding_time_constant() {
    let p = ActuatorParams::default();
    assert!((4.0..=6.0).contains(&p.magnet.resistance_ohm));
    let tau = figures().holding_time_constant_ms;
    assert!((5.0..=20.0).contains(&tau), "L/R at holding {tau} ms");
    check("P3");
}

#[test]
fn p4_holding_current_holds_and_release_current() {
    let f = figures();
    assert!(f.holding_current_holds);
    let i = f.zero_voltage.current_at_motion_a;
    assert!((0.05..=0.2).contains(&i), "current at motion {i} A");
    check("P4");
}

#[test]
fn p5_zero_voltage_release_delay() {
    let d = figures().zero_voltage.release_delay_ms;
    assert!(
        (25.0..=45.0).contains(&d),
        "zero-voltage release delay {d} ms"
    );
    check("P5");
}

#[test]
fn p6_reverse_pulse_release_delay() {
    let d = figures().reverse_pulse.release_delay_ms;
    assert!(d <= 1.5, "reverse-pulse release delay {d} ms");
    check("P6");
}

#[test]
fn p7_emf_current_rise_and_magnetic_drag() {
    let zv = &figures().zero_voltage;
    assert!(zv.peak_current_after_motion_a > zv.current_at_motion_a);
    assert!(
        (0.5..=2.5).contains(&zv.drag_ms),
        "drag {} ms (transition {} vs ideal {})",
        zv.drag_ms,
        zv.transition_ms,
        zv.ideal_transition_ms
    );
    check("P7");
}

#[test]
fn p8_no_saturation_overestimates_force_and_underpredicts_current() {
    let f = figures();
    assert!(f.unsaturated_force_ratio_min >= 1.0 - 1e-12);
    assert!(f.unsaturated_force_ratio_max > 1.05);
    let (full, unsat) = f.catch_current_after_contact_a;
    assert!(
        unsat < full,
        "current after contact: {unsat} A without saturation, {full} A with"
    );
    let (v_full, v_unsat) = f.catch_contact_velocity_mps;
    assert!(v_unsat > v_full, "the simplified model lands harder");
    check("P8");
}
