//! The planned reference: against a gas force the softest landing asked for may be a creep
//! (the model stalls just off the seat and falls in after many milliseconds); the plan then
//! asks for a harder landing until it flies. Capped at the balance flux, the same plan flies at
//! the speed asked.
#![allow(clippy::unwrap_used)]

use camless_control::reference::GasBelief;
use camless_control::{LqDesign, LqSettings, Seat};
use camless_physics::ActuatorParams;

/// The lifts of the scheduler's blowdown profiles as the engine hands them to the controller
/// [m]: eight points over the 8 mm travel.
const PROFILE_LIFTS_M: [f64; 8] = [
    0.0, 1.143e-3, 2.286e-3, 3.429e-3, 4.571e-3, 5.714e-3, 6.857e-3, 8.0e-3,
];

/// A blowdown profile: `forces_n` [N] at [`PROFILE_LIFTS_M`].
fn profile(forces_n: [f64; 8]) -> GasBelief {
    let points: Vec<(f64, f64)> = PROFILE_LIFTS_M.into_iter().zip(forces_n).collect();
    GasBelief::from_points(&points).unwrap()
}

/// The I4's exhaust blowdown at 1500 rpm and load 0.6 as the scheduler hands it to the
/// controller (times `BLOWDOWN_PLAN_MARGIN` 1.1).
fn blowdown() -> GasBelief {
    profile([203.2, 194.6, 178.7, 158.1, 134.2, 107.6, 78.2, 0.0])
}

fn design(gas: GasBelief) -> LqDesign {
    design_capped(gas, LqSettings::default().plan.balance_margin)
}

fn design_capped(gas: GasBelief, balance_margin: Option<f64>) -> LqDesign {
    let mut settings = LqSettings::default();
    settings.plan.opening_gas = gas;
    settings.plan.balance_margin = balance_margin;
    LqDesign::new(&ActuatorParams::default(), settings, 20_000.0, 50e-6).unwrap()
}

#[test]
fn a_plan_that_would_creep_lands_harder_and_flies() {
    let with_gas = design_capped(blowdown(), None);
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

/// The slowest speed of a reference over its last `window_m` before the seat, and its touch speed.
fn slowest_and_touch(r: &camless_control::reference::Reference, window_m: f64) -> (f64, f64) {
    let z0 = ActuatorParams::default().mechanical.half_travel_m;
    let approach = &r.samples()[..r.contact_index];
    let slowest = approach
        .iter()
        .filter(|s| s.position_m > z0 - window_m)
        .map(|s| s.velocity_mps)
        .fold(f64::INFINITY, f64::min);
    (slowest, r.contact_velocity_mps)
}

#[test]
fn a_plan_capped_at_the_balance_flux_flies_as_softly_as_asked() {
    let asked = LqSettings::default().plan.contact_velocity_mps;
    let capped = design(blowdown());
    let opening = &capped.direction(Seat::Lower).reference;
    assert!(opening.schedule.cap.is_some());
    assert!(opening.transition_s < 7.5e-3, "{} s", opening.transition_s);
    assert!(
        (opening.contact_velocity_mps - asked).abs() < 0.02,
        "{}",
        opening.contact_velocity_mps
    );
    // Uncapped, the schedule falling from its coasting flux pulls near the saturated force all
    // the way in: the armature, nearly stopped 0.7 mm off the seat, is driven into it. Capped,
    // it keeps about the speed it had there.
    let uncapped = design_capped(blowdown(), None);
    let (slow, touch) = slowest_and_touch(&uncapped.direction(Seat::Lower).reference, 1.0e-3);
    assert!(
        touch > 2.0 * slow,
        "uncapped: slowest {slow}, touch {touch}"
    );
    let (slow, touch) = slowest_and_touch(opening, 1.0e-3);
    assert!(touch < 1.5 * slow, "capped: slowest {slow}, touch {touch}");
    // A plan without gas never coasts above its touch flux: the cap does not change it.
    let plain = design(GasBelief::none());
    let plain_uncapped = design_capped(GasBelief::none(), None);
    for to in [Seat::Lower, Seat::Upper] {
        assert_eq!(
            plain.direction(to).reference.samples(),
            plain_uncapped.direction(to).reference.samples()
        );
    }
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

/// The I4's exhaust blowdown at 1500 rpm and full load as the scheduler hands it to the
/// controller (271 N at EVO: `valve_world 1500 1 2 1`, its `model_gas`).
fn full_load_blowdown() -> GasBelief {
    profile([270.93, 259.48, 238.25, 210.84, 178.90, 143.42, 104.27, 0.0])
}

#[test]
fn against_the_full_load_blowdown_the_catching_coil_is_pre_charged() {
    let asked = LqSettings::default().plan.contact_velocity_mps;
    let full = design(full_load_blowdown());
    let opening = &full.direction(Seat::Lower).reference;
    // Without a pre-charge even full voltage from the command only just brings the model to
    // the stall edge 0.7 mm off the seat, and the capped plan creeps; the shortest pre-charge
    // that flies is taken, and the cap then lands it as asked.
    assert!(
        opening.precharge_s > 0.0 && opening.precharge_s <= 1.0e-3,
        "{} s",
        opening.precharge_s
    );
    assert!(opening.schedule.cap.is_some());
    assert!(opening.transition_s < 7.5e-3, "{} s", opening.transition_s);
    assert!(
        (opening.contact_velocity_mps - asked).abs() < 0.02,
        "{}",
        opening.contact_velocity_mps
    );
    // The model leaves the seat after the pre-charge and the pulse.
    assert!(opening.release_delay_s > opening.precharge_s);
    // A plan that flies without one is not pre-charged: the load-0.6 blowdown, no gas, and
    // this valve's closing.
    let part = design(blowdown());
    let plain = design(GasBelief::none());
    for r in [
        &part.direction(Seat::Lower).reference,
        &plain.direction(Seat::Lower).reference,
        &plain.direction(Seat::Upper).reference,
        &full.direction(Seat::Upper).reference,
    ] {
        assert_eq!(r.precharge_s, 0.0, "{r:?}");
    }
    // An opening planned against gas feeds the speed back from farther out.
    let settings = LqSettings::default();
    assert_eq!(
        full.direction(Seat::Lower).switch_gap_m,
        settings.gas_switch_gap_m
    );
    assert_eq!(
        part.direction(Seat::Lower).switch_gap_m,
        settings.gas_switch_gap_m
    );
    assert_eq!(
        full.direction(Seat::Upper).switch_gap_m,
        settings.switch_gap_m
    );
    assert_eq!(
        plain.direction(Seat::Lower).switch_gap_m,
        settings.switch_gap_m
    );
    // A belief of zero force is no gas.
    let zero = design(GasBelief::from_points(&[(0.0, 0.0)]).unwrap());
    assert_eq!(
        zero.direction(Seat::Lower).switch_gap_m,
        settings.switch_gap_m
    );
}

#[test]
fn more_learned_flux_brings_the_arrival_earlier_and_leaves_the_departure() {
    // What an engine valve moves its edge estimates by when its learning changes the flux
    // offset (`Reference::offset_time_shift`): a raised catching flux pulls the armature in
    // sooner over the last millimetre, and hardly touches when it leaves the other seat.
    let model = ActuatorParams::default();
    let settings = LqSettings::default();
    let d = design(GasBelief::none());
    let closing = &d.direction(Seat::Upper).reference;
    let z0 = model.mechanical.half_travel_m;
    let arrival = closing.offset_time_shift(&model, &settings.plan, z0 - 0.15e-3);
    let departure = closing.offset_time_shift(&model, &settings.plan, -z0 + 0.15e-3);
    // -2.8 ms/Wb at the checking lift (about 3 us earlier per mWb of offset), 0 at the
    // departure.
    assert!(arrival < -1e-3, "arrival {arrival} s/Wb");
    assert!(arrival > -0.1, "arrival {arrival} s/Wb");
    assert!(
        departure.abs() < 0.2 * arrival.abs(),
        "departure {departure} s/Wb"
    );
}
