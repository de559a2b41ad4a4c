//! Seat contact: holding, leaving when the force no longer holds, landing, rebound and rest.
#![allow(clippy::unwrap_used)]

use camless_physics::{
    Actuator, ActuatorParams, ActuatorState, Contact, Method, PlantInput, Seat, SeatEvent,
};

#[test]
fn holding_current_keeps_the_armature_seated_with_either_integrator() {
    let p = ActuatorParams::default();
    for method in [
        Method::default(),
        Method::DormandPrince {
            tolerance: 1e-8,
            max_step_s: 50e-6,
        },
    ] {
        for seat in [Seat::Upper, Seat::Lower] {
            let mut a = Actuator::new(p, ActuatorState::held(&p, seat, 0.4), method);
            let u = PlantInput::default().with_voltage(seat, 2.0);
            let events = a.advance(0.05, &u);
            assert!(events.is_empty(), "{seat:?}: {events:?}");
            assert_eq!(a.state.contact, Contact::Seated(seat));
            assert_eq!(a.state.position_m, seat.direction() * 4e-3);
            assert!((a.state.current(seat) - 0.4).abs() < 1e-6);
        }
    }
}

#[test]
fn gas_force_against_opening_pushes_a_weakly_held_armature_off_the_lower_seat() {
    let p = ActuatorParams::default();
    // 0.2 A holds the lower seat alone but not against 300 N of gas force towards +z.
    let mut a = Actuator::new(
        p,
        ActuatorState::held(&p, Seat::Lower, 0.2),
        Method::default(),
    );
    let hold = PlantInput::default().with_voltage(Seat::Lower, 1.0);
    assert!(a.advance(5e-3, &hold).is_empty());
    let gas = PlantInput {
        gas_force_n: 300.0,
        blowdown_tau_s: 0.0,
        ..hold
    };
    let events = a.advance(1e-3, &gas);
    let departs: Vec<_> = events
        .iter()
        .filter(|e| {
            matches!(
                e,
                SeatEvent::Depart {
                    seat: Seat::Lower,
                    ..
                }
            )
        })
        .collect();
    assert_eq!(departs.len(), 1, "{events:?}");
    let SeatEvent::Depart { time_s, .. } = *departs[0] else {
        unreachable!()
    };
    // The force balance fails at once when the gas force steps up.
    assert!((time_s - 5e-3).abs() < 1e-9, "departure at {time_s}");
}

#[test]
fn departure_instant_is_where_the_force_balance_fails() {
    let p = ActuatorParams::default();
    let mut a = Actuator::new(
        p,
        ActuatorState::held(&p, Seat::Upper, 0.4),
        Method::default(),
    );
    let mut depart = None;
    while depart.is_none() && a.state.time_s < 0.1 {
        for e in a.advance(1e-4, &PlantInput::default()).iter() {
            if let SeatEvent::Depart {
                holding_current_a,
                time_s,
                ..
            } = *e
            {
                depart = Some((time_s, holding_current_a));
            }
        }
    }
    let (_, i) = depart.unwrap();
    let m = &p.magnet;
    let spring = 2.0 * p.mechanical.spring_n_per_m * p.mechanical.half_travel_m;
    let residual = m.force(0.0, i) + p.mechanical.friction_n - spring;
    assert!(
        residual.abs() < 1e-3,
        "force balance off by {residual} N at departure"
    );
}

#[test]
fn landing_with_restitution_rebounds_then_comes_to_rest() {
    let mut p = ActuatorParams::default();
    p.mechanical.restitution = 0.5;
    // A steady force towards the lower seat, stronger than the springs there, plays the part of
    // gravity for a bouncing ball: each rebound is half as fast, until the armature rests.
    let mut a = Actuator::new(p, ActuatorState::free(0.0, -1.0), Method::default());
    let push = PlantInput {
        gas_force_n: -2000.0,
        blowdown_tau_s: 0.0,
        ..PlantInput::default()
    };
    let mut touches = Vec::new();
    for _ in 0..2000 {
        for e in a.advance(1e-5, &push).iter() {
            if let SeatEvent::Touch {
                impact_velocity_mps,
                rebound,
                seat,
                ..
            } = *e
            {
                touches.push((seat, impact_velocity_mps, rebound));
            }
        }
    }
    assert!(touches.len() >= 3, "{touches:?}");
    assert!(touches.iter().all(|t| t.0 == Seat::Lower));
    for w in touches.windows(2) {
        let ratio = w[1].1 / w[0].1;
        // Restitution halves the speed at the seat; damping and friction take a little more.
        assert!(
            (0.45..=0.5).contains(&ratio),
            "rebound ratio {ratio} in {touches:?}"
        );
    }
    assert!(touches[..touches.len() - 1].iter().all(|t| t.2));
    assert!(!touches.last().unwrap().2, "the last touch rests");
    assert_eq!(a.state.contact, Contact::Seated(Seat::Lower));
}

#[test]
fn a_release_with_steps_too_short_to_move_the_armature_still_leaves_the_seat() {
    // Found in a closed-loop run: the adaptive method at a step so short (1e-10 s) that the
    // departing armature moved less than one rounding unit of its position; the departure and a
    // zero-speed touch then alternated at one instant without end. The armature must leave.
    let p = ActuatorParams::default();
    // 0.109 A on the lower seat no longer holds against the springs (motion starts near 0.110 A).
    let state = ActuatorState::held(&p, Seat::Lower, 0.1090);
    let method = Method::DormandPrince {
        tolerance: 1e-9,
        max_step_s: 1e-10,
    };
    // On a thread, so that a regression fails the test instead of hanging it.
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut a = Actuator::new(p, state, method);
        let events = a.advance(
            2e-6,
            &PlantInput::default().with_voltage(Seat::Lower, -180.0),
        );
        let _ = tx.send((a, events));
    });
    let (a, events) = rx
        .recv_timeout(std::time::Duration::from_secs(20))
        .expect("advance(2 us) did not finish: the departure loops at one instant");
    assert!(
        events.iter().any(|e| matches!(
            e,
            SeatEvent::Depart {
                seat: Seat::Lower,
                ..
            }
        )),
        "{events:?}"
    );
    assert_eq!(a.state.contact, Contact::Free);
    assert!((a.state.time_s - 2e-6).abs() < 1e-15);
    assert!(a.state.position_m > -4e-3, "it moved off the seat");
}

/// A blowdown decays inside the steps with the exposure the plant integrates: a free flight
/// from the upper seat under `gas_force_n exp(-exposure / tau)` ends where the same flight
/// does when the force is re-evaluated from the exposure every 0.1 us and held in between
/// (the zero-order hold the force was once given as), and the exposure is the integral of
/// the lift fraction.
#[test]
fn a_blowdown_decays_with_the_lift_inside_the_steps() {
    let p = ActuatorParams::default();
    let z0 = p.mechanical.half_travel_m;
    let start = ActuatorState::free(z0 - 1e-9, -0.5);
    let (force, tau) = (400.0, 1e-3);
    let mut inside = Actuator::new(p, start, Method::default());
    let mut held = Actuator::new(p, start, Method::default());
    let blowdown = PlantInput {
        gas_force_n: force,
        blowdown_tau_s: tau,
        ..PlantInput::default()
    };
    let (piece, pieces) = (0.1e-6, 20_000); // 2 ms: the armature swings past mid travel
    let mut lift_area = 0.0;
    for _ in 0..pieces {
        let lift = |a: &Actuator| (0.5 * (z0 - a.state.position_m) / z0).clamp(0.0, 1.0);
        let before = lift(&held);
        let u = PlantInput {
            gas_force_n: force * (-held.state.blowdown_exposure_s / tau).exp(),
            ..PlantInput::default()
        };
        held.advance(piece, &u);
        lift_area += 0.5 * (before + lift(&held)) * piece;
    }
    inside.advance(piece * pieces as f64, &blowdown);
    let (a, b) = (inside.state, held.state);
    assert!(a.position_m < 0.0, "the flight passed mid travel: {a:?}");
    assert!(
        (a.position_m - b.position_m).abs() < 3e-8,
        "{a:?} against {b:?}"
    );
    assert!(
        (a.velocity_mps - b.velocity_mps).abs() < 4e-5,
        "{a:?} against {b:?}"
    );
    assert!((a.blowdown_exposure_s - lift_area).abs() < 1e-9);
    // The decay is real: the force fell by more than a third over the flight.
    assert!(a.blowdown_exposure_s / tau > 0.4, "{a:?}");
}
