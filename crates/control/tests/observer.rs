//! The nonlinear observer: from the position sensor alone (the paper's) and with the current
//! sensor's correction, it converges from a wrong initial state onto the true armature state.
#![allow(clippy::unwrap_used)]

use camless_control::observer::{Observer, ObserverGains};
use camless_physics::sensors::{Sensor, SensorParams};
use camless_physics::{Actuator, ActuatorParams, ActuatorState, Method, PlantInput, Seat};

/// Largest position and velocity errors of the observer over the window [from, to] of a free
/// oscillation from 3 mm, started from the upper seat at rest (1 mm and the whole velocity off).
fn errors_after(gains: ObserverGains, from_s: f64, to_s: f64) -> (f64, f64) {
    let p = ActuatorParams::default();
    let mut plant = Actuator::new(p, ActuatorState::free(3e-3, 0.0), Method::default());
    let mut sensor = Sensor::new(SensorParams::POSITION, 7);
    let mut observer = Observer::new(p, gains, Seat::Upper);
    let dt = 50e-6;
    let (mut e_pos, mut e_vel) = (0.0_f64, 0.0_f64);
    let coils_off = PlantInput::default();
    while plant.state.time_s < to_s {
        plant.advance(dt, &coils_off);
        let z = sensor.measure(plant.state.position_m);
        observer.update(0.0, 0.0, z, Some((0.0, 0.0)), dt);
        if plant.state.time_s >= from_s {
            let est = observer.state();
            e_pos = e_pos.max((est.position_m - plant.state.position_m).abs());
            e_vel = e_vel.max((est.velocity_mps - plant.state.velocity_mps).abs());
        }
    }
    (e_pos, e_vel)
}

#[test]
fn converges_from_a_wrong_initial_state_with_the_position_sensor_alone() {
    let gains = ObserverGains {
        current_correction_per_s: 0.0,
        ..ObserverGains::default()
    };
    // The start is 1 mm off; the first correction (1 - exp(-3 w dt) of the error) leaves 0.4 mm.
    let (e_pos, e_vel) = errors_after(gains, 0.0, 0.1e-3);
    assert!(e_pos > 0.3e-3, "the start is wrong by about 1 mm: {e_pos}");
    let (e_pos, e_vel_late) = errors_after(gains, 3e-3, 6e-3);
    assert!(e_pos < 15e-6, "position error after 3 ms: {e_pos} m");
    assert!(
        e_vel_late < 0.06,
        "velocity error after 3 ms: {e_vel_late} m/s (at first {e_vel})"
    );
}

#[test]
fn converges_with_the_current_correction_too() {
    let (e_pos, e_vel) = errors_after(ObserverGains::default(), 3e-3, 6e-3);
    assert!(e_pos < 15e-6, "position error after 3 ms: {e_pos} m");
    assert!(e_vel < 0.06, "velocity error after 3 ms: {e_vel} m/s");
}
