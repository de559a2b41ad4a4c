//! The planned reference: against a gas force the softest landing asked for may be a creep
//! (the model stalls just off the seat and falls in after many milliseconds); the plan then
//! asks for a harder landing until it flies.
#![allow(clippy::unwrap_used)]

use camless_control::reference::GasBelief;
use camless_control::{LqDesign, LqSettings, Seat};
use camless_physics::ActuatorParams;

/// The I4's exhaust blowdown at 1500 rpm and load 0.6 as the scheduler hands it to the
/// controller ([lift m, force N], times `BLOWDOWN_PLAN_MARGIN` 1.1).
fn blowdown() -> GasBelief {
    let points = [
        (0.0, 203.2),
        (1.143e-3, 194.6),
        (2.286e-3, 178.7),
        (3.429e-3, 158.1),
        (4.571e-3, 134.2),
        (5.714e-3, 107.6),
        (6.857e-3, 78.2),
        (8.0e-3, 0.0),
    ];
    GasBelief::from_points(&points).unwrap()
}

fn design(gas: GasBelief) -> LqDesign {
    let mut settings = LqSettings::default();
    settings.plan.opening_gas = gas;
    LqDesign::new(&ActuatorParams::default(), settings, 20_000.0, 50e-6).unwrap()
}

#[test]
fn a_plan_that_would_creep_lands_harder_and_flies() {
    let with_gas = design(blowdown());
    let opening = &with_gas.direction(Seat::Lower).reference;
    let asked = LqSettings::default().plan.contact_velocity_mps;
    assert!(opening.transition_s < 7.5e-3, "{} s", opening.transition_s);
    assert!(
        opening.contact_velocity_mps > 1.5 * asked,
        "{}",
        opening.contact_velocity_mps
    );
    assert!(
        opening.contact_velocity_mps < 0.6,
        "{}",
        opening.contact_velocity_mps
    );
    // Without gas nothing creeps: the plan lands at the speed asked (bisection tolerance).
    let plain = design(GasBelief::none());
    for to in [Seat::Lower, Seat::Upper] {
        let r = &plain.direction(to).reference;
        assert!(
            (r.contact_velocity_mps - asked).abs() < 0.01,
            "{to:?}: {r:?}"
        );
        assert!(r.transition_s < 4.0e-3, "{to:?}: {} s", r.transition_s);
    }
    // The closing of the exhaust valve has no gas either.
    let closing = &with_gas.direction(Seat::Upper).reference;
    assert!((closing.contact_velocity_mps - asked).abs() < 0.01);
}

#[test]
fn the_openings_may_be_planned_softer_than_the_closings() {
    // An engine valve's openings and closings may want different landings: the plan of the
    // openings (towards the lower seat) takes its own contact velocity.
    let mut settings = LqSettings::default();
    settings.plan.contact_velocity_mps = 0.3;
    settings.plan.opening_contact_velocity_mps = Some(0.15);
    let d = LqDesign::new(&ActuatorParams::default(), settings, 20_000.0, 50e-6).unwrap();
    let (opening, closing) = (
        &d.direction(Seat::Lower).reference,
        &d.direction(Seat::Upper).reference,
    );
    assert!(
        (opening.contact_velocity_mps - 0.15).abs() < 0.02,
        "{}",
        opening.contact_velocity_mps
    );
    assert!(
        (closing.contact_velocity_mps - 0.3).abs() < 0.03,
        "{}",
        closing.contact_velocity_mps
    );
    // A softer landing takes longer.
    assert!(opening.transition_s > closing.transition_s);
}
