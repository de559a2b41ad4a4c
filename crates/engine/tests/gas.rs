//! Exhaust gas force at EVO: a few hundred newtons at full load, scaled with load, falling to
//! zero as the valve opens.
#![allow(clippy::unwrap_used)]

use camless_engine::gas::evo_pressure_bar;
use camless_engine::{Blowdown, EngineConfig, OperatingPoint, Scheduler, ValveKind, ValveTiming};

const T: f64 = 3.6e-3;

#[test]
fn full_load_force_at_evo_is_a_few_hundred_newtons() {
    let c = EngineConfig::default();
    let b = Blowdown::at_evo(&c, 1.0, c.timing.evo_deg);
    // (5.5 - 1.1) bar over a 28 mm head: 4.4e5 Pa x 6.16e-4 m^2 = 271 N.
    let f = b.force_at_evo_n();
    assert!((f - 4.4e5 * std::f64::consts::PI * 0.028 * 0.028 / 4.0).abs() < 1e-6);
    assert!((200.0..=400.0).contains(&f), "{f} N");
    assert_eq!(b.force_n(0.0, T), f);
    assert_eq!(b.force_n(-1e-3, T), f, "held on the closed seat before EVO");
}

#[test]
fn the_force_falls_to_zero_as_the_valve_opens() {
    let c = EngineConfig::default();
    let b = Blowdown::at_evo(&c, 1.0, c.timing.evo_deg);
    let f0 = b.force_at_evo_n();
    let mut last = f0;
    for k in 1..360 {
        let f = b.force_n(k as f64 * 1e-5, T);
        assert!(f <= last && f > 0.0, "decays while the valve opens");
        last = f;
    }
    assert!(last < 0.2 * f0, "{last} N just before full lift");
    assert_eq!(b.force_n(T, T), 0.0);
    assert_eq!(b.force_n(10e-3, T), 0.0);
    // In crank degrees: 3.6 ms is 32.4 deg at 1500 rpm.
    assert_eq!(b.force_at_crank_n(32.4, 1500.0, T), 0.0);
    assert!((b.force_at_crank_n(16.2, 1500.0, T) - b.force_n(1.8e-3, T)).abs() < 1e-9);
}

#[test]
fn the_force_scales_with_load() {
    let c = EngineConfig::default();
    let mut last = -1.0;
    for k in 0..=10 {
        let f = Blowdown::at_evo(&c, k as f64 / 10.0, c.timing.evo_deg).force_at_evo_n();
        assert!(f > last);
        last = f;
    }
    let zero = Blowdown::at_evo(&c, 0.0, c.timing.evo_deg).force_at_evo_n();
    assert!((zero - 0.9e5 * std::f64::consts::PI * 0.028 * 0.028 / 4.0).abs() < 1e-6);
}

#[test]
fn an_earlier_evo_opens_against_more_pressure() {
    let c = EngineConfig::default();
    assert_eq!(evo_pressure_bar(&c, 1.0, c.timing.evo_deg), 5.5);
    let mut last = 5.5;
    for evo in [130.0, 120.0, 100.0, 80.0] {
        let p = evo_pressure_bar(&c, 1.0, evo);
        assert!(p > last, "{evo}: {p}");
        last = p;
    }
    // The scheduler hands each exhaust valve the blowdown of its flown EVO.
    let s = Scheduler::new(c.clone(), ValveTiming::default()).unwrap();
    let low = s
        .plan(
            0,
            OperatingPoint {
                rpm: 1500.0,
                load: 1.0,
            },
        )
        .unwrap();
    let high = s
        .plan(
            0,
            OperatingPoint {
                rpm: 4000.0,
                load: 1.0,
            },
        )
        .unwrap();
    let gas = |p: &camless_engine::CyclePlan| {
        p.commands
            .iter()
            .find(|x| x.valve.kind == ValveKind::Exhaust)
            .and_then(|x| x.gas)
            .unwrap()
            .force_at_evo_n()
    };
    assert!((gas(&low) - Blowdown::at_evo(&c, 1.0, 140.0).force_at_evo_n()).abs() < 1e-9);
    // At 4000 rpm the degraded EVO comes earlier, against the most gas the valves land
    // against (the load limited to it).
    assert!(gas(&high) > gas(&low), "degraded (earlier) EVO at 4000 rpm");
    assert!(gas(&high) <= ValveTiming::default().max_blowdown_n + 1e-9);
}

#[test]
fn the_lift_profile_matches_the_time_profile() {
    let c = EngineConfig::default();
    let b = Blowdown::at_evo(&c, 1.0, c.timing.evo_deg);
    let profile = b.lift_profile(8e-3, T, 9);
    assert_eq!(profile.len(), 9);
    assert_eq!(profile[0], (0.0, b.force_at_evo_n()));
    assert_eq!(profile[8], (8.0, 0.0));
    // Half lift is reached at half the transition on the half-cosine opening.
    assert!((profile[4].1 - b.force_n(T / 2.0, T)).abs() < 1e-9);
    assert!(profile.windows(2).all(|w| w[1].1 <= w[0].1));
}
