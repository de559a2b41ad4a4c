//! Scenario files: the shipped paper scenario, merging over it, and the messages of bad input
//! (which name the field, the value and the allowed range); the per-run spread.
#![allow(clippy::unwrap_used)]

use camless_physics::{ActuatorParams, DriveMode};
use camless_testbench::{Scenario, ScenarioError, Spread, SpreadDistribution};
use std::path::Path;

fn err(text: &str) -> String {
    Scenario::from_toml_str(text).unwrap_err().to_string()
}

#[test]
fn paper_scenario_has_the_documented_numbers() {
    let s = Scenario::paper();
    assert_eq!(s.name, "paper");
    assert_eq!(s.plant, ActuatorParams::default());
    assert_eq!(s.model, ActuatorParams::default());
    assert_eq!(s.supply_v, 180.0);
    assert_eq!(s.drive, DriveMode::Averaged);
    assert_eq!(s.control_delay_us, 50.0);
    assert_eq!(s.sensors.position.noise_rms, 5e-6);
    assert_eq!(s.sensors.position.quantization, 1e-6);
    assert_eq!(s.sensors.position.sample_hz, 20_000.0);
    assert_eq!(s.sensors.current.noise_rms, 0.01);
    assert_eq!(s.spread.distribution, SpreadDistribution::Uniform);
    assert_eq!(s.spread.mass_pct, 5.0);
    assert_eq!(s.spread.force_max_pct, 5.0);
    assert_eq!(s.gas.at(0.0), 0.0);
    assert_eq!(s.transition.window_ms, 8.0);
    assert_eq!(s.transition.deadline_ms, 5.0);
    assert_eq!(s.transition.bounce_mm, 0.1);
    assert_eq!(s.transition.learning_cycles, 10);
}

#[test]
fn a_file_lists_only_what_differs() {
    let s = Scenario::from_toml_str(
        "name = \"heavy\"\nseed = 7\n[plant.mechanical]\nmass_kg = 0.3\n[sensors.position]\nnoise_rms = 1e-5\n",
    )
    .unwrap();
    assert_eq!(s.name, "heavy");
    assert_eq!(s.seed, 7);
    assert_eq!(s.plant.mechanical.mass_kg, 0.3);
    // Everything else of the plant stays nominal; the controller still believes the nominal.
    assert_eq!(
        s.plant.mechanical.spring_n_per_m,
        ActuatorParams::default().mechanical.spring_n_per_m
    );
    assert_eq!(s.model, ActuatorParams::default());
    assert_eq!(s.sensors.position.noise_rms, 1e-5);
    assert_eq!(s.sensors.position.sample_hz, 20_000.0);
    assert_eq!(s.spread, Scenario::paper().spread);
}

#[test]
fn supply_overrides_the_plant_only() {
    let s = Scenario::from_toml_str("supply_v = 160.0").unwrap();
    assert_eq!(s.plant.driver.supply_v, 160.0);
    assert_eq!(s.model.driver.supply_v, 180.0);
    let e = err("[plant.driver]\nsupply_v = 200.0");
    assert!(
        e.contains("plant.driver.supply_v") && e.contains("supply_v"),
        "{e}"
    );
}

#[test]
fn the_controller_designs_for_the_supply_it_measures() {
    let s = Scenario::paper();
    assert!(s.sensors.supply.measured);
    assert_eq!(s.sensors.supply.quantization, 5.0);
    assert_eq!(s.controller_supply_v(), 180.0);
    assert_eq!(s.controller_model(), s.model);
    for (rail, read) in [
        (160.0, 160.0),
        (162.4, 160.0),
        (162.6, 165.0),
        (200.0, 200.0),
    ] {
        let s = Scenario::from_toml_str(&format!("supply_v = {rail}")).unwrap();
        assert_eq!(s.controller_supply_v(), read, "rail {rail} V");
        assert_eq!(s.controller_model().driver.supply_v, read);
        // Only the supply: the rest of the model is the controller's belief, untouched.
        assert_eq!(s.controller_model().magnet, s.model.magnet);
        assert_eq!(s.model.driver.supply_v, 180.0);
    }
    let blind =
        Scenario::from_toml_str("supply_v = 160.0\n[sensors.supply]\nmeasured = false").unwrap();
    assert_eq!(blind.controller_supply_v(), 180.0);
    let exact =
        Scenario::from_toml_str("supply_v = 162.4\n[sensors.supply]\nquantization = 0.0").unwrap();
    assert_eq!(exact.controller_supply_v(), 162.4);
}

#[test]
fn a_base_actuator_replaces_the_nominal_one() {
    let mut base = ActuatorParams::default();
    base.magnet.resistance_ohm = 4.5;
    let s = Scenario::from_toml_str_over("", &base).unwrap();
    assert_eq!(s.plant.magnet.resistance_ohm, 4.5);
    assert_eq!(s.model.magnet.resistance_ohm, 4.5);
}

#[test]
fn the_scenario_round_trips_through_toml() {
    let mut s = Scenario::from_toml_str("[gas]\nprofile = [[0.0, 300.0], [2.0, 50.0]]").unwrap();
    s.seed = 99;
    let back = Scenario::from_toml_str(&s.to_toml_string()).unwrap();
    assert_eq!(back, s);
}

#[test]
fn unknown_fields_are_named() {
    let e = err("colour = \"red\"");
    assert!(e.contains("colour") && e.contains("unknown field"), "{e}");
    let e = err("[spread]\nmass = 5.0");
    assert!(e.contains("`mass`") && e.contains("spread"), "{e}");
    let e = err("[plant.mechanical]\nmass_lb = 0.6");
    assert!(
        e.contains("mass_lb") && e.contains("plant.mechanical"),
        "{e}"
    );
    let e = err("[sensors.position]\nrms = 1e-6");
    assert!(e.contains("rms") && e.contains("sensors.position"), "{e}");
}

#[test]
fn wrong_types_and_bad_toml_are_refused() {
    let e = err("seed = \"one\"");
    assert!(e.contains("seed"), "{e}");
    let e = err("seed = -1");
    assert!(e.contains("seed") || e.contains("-1"), "{e}");
    let e = err("[spread\nmass_pct = 1");
    assert!(e.contains("line 1"), "{e}");
    let e = err("drive = \"pulsed\"");
    assert!(e.contains("pulsed") && e.contains("averaged"), "{e}");
}

#[test]
fn out_of_range_values_name_field_value_and_range() {
    let cases = [
        (
            "[spread]\nmass_pct = 50.0",
            "spread.mass_pct",
            "50",
            "0..=30",
        ),
        ("supply_v = -5.0", "supply_v", "-5", "1..=1000"),
        (
            "[sensors.supply]\nquantization = 500.0",
            "sensors.supply.quantization",
            "500",
            "0..=100",
        ),
        (
            "control_delay_us = 5000.0",
            "control_delay_us",
            "5000",
            "0..=1000",
        ),
        (
            "[sensors.position]\nnoise_rms = 0.01",
            "sensors.position.noise_rms",
            "0.01",
            "0..=0.001",
        ),
        (
            "[sensors.current]\nsample_hz = 0.0",
            "sensors.current.sample_hz",
            "0",
            "100..=1e7",
        ),
        ("[gas]\nforce_n = 5000.0", "gas.force_n", "5000", "0..=2000"),
        (
            "[transition]\ndeadline_ms = 9.0",
            "transition.deadline_ms",
            "9",
            "window_ms",
        ),
        (
            "[transition]\nbounce_mm = 0.0",
            "transition.bounce_mm",
            "0",
            "0.001",
        ),
        (
            "[plant.mechanical]\nmass_kg = -1.0",
            "plant.mechanical.mass_kg",
            "-1",
            "0.001..=10",
        ),
        (
            "[model.magnet]\nresistance_ohm = 0.0",
            "model.magnet.resistance_ohm",
            "0",
            "0.001",
        ),
    ];
    for (text, field, value, range) in cases {
        let e = Scenario::from_toml_str(text).unwrap_err();
        let m = e.to_string();
        assert!(
            m.contains(field) && m.contains(&format!("got {value}")) && m.contains(range),
            "{text:?} gave {m:?}"
        );
        assert!(
            matches!(
                e,
                ScenarioError::OutOfRange { .. } | ScenarioError::Params { .. }
            ),
            "{e:?}"
        );
    }
}

#[test]
fn gas_force_is_one_of_two_forms() {
    let e = err("[gas]\nforce_n = 100.0\nprofile = [[0.0, 1.0], [1.0, 0.0]]");
    assert!(e.contains("gas") && e.contains("exactly one"), "{e}");
    let e = err("[gas]\nprofile = [[0.0, 300.0], [2.0, 100.0], [1.0, 0.0]]");
    assert!(e.contains("gas.profile[2]") && e.contains("got 1"), "{e}");
    let e = err("[gas]\nprofile = [[0.0, 300.0], [9.0, 0.0]]");
    assert!(e.contains("gas.profile[1]") && e.contains("got 9"), "{e}");
    let e = err("[gas]\nprofile = [[0.0, 300.0]]");
    assert!(e.contains("gas.profile") && e.contains("2..=64"), "{e}");
    // A profile replaces the default constant; interpolated, held outside.
    let s = Scenario::from_toml_str("[gas]\nprofile = [[1.0, 300.0], [3.0, 100.0]]").unwrap();
    assert_eq!(s.gas.at(0.0), 300.0);
    assert!((s.gas.at(2e-3) - 200.0).abs() < 1e-9);
    assert_eq!(s.gas.at(6e-3), 100.0);
    let s = Scenario::from_toml_str("[gas]\nforce_n = 250.0").unwrap();
    assert_eq!(s.gas.at(3e-3), 250.0);
}

#[test]
fn a_blowdown_decays_with_the_open_area_over_time() {
    let s = Scenario::from_toml_str("[gas]\nblowdown = { force_n = 200.0, tau_ms = 1.0 }").unwrap();
    assert_eq!(s.gas.at(0.0), 200.0);
    assert_eq!(s.gas.at_after(2e-3, 0.0), 200.0);
    // One time constant of full-open area: 1/e.
    assert!((s.gas.at_after(8e-3, 1e-3) - 200.0 / std::f64::consts::E).abs() < 1e-9);
    assert!(s.gas.varies_with_travel());
    let e = err("[gas]\nblowdown = { force_n = 200.0, tau_ms = 0.0 }");
    assert!(
        e.contains("gas.blowdown.tau_ms") && e.contains("0.01..=1000"),
        "{e}"
    );
    let e = err("[gas]\nblowdown = { force_n = 5000.0, tau_ms = 1.0 }");
    assert!(
        e.contains("gas.blowdown.force_n") && e.contains("5000"),
        "{e}"
    );
    let e = err("[gas]\nforce_n = 1.0\nblowdown = { force_n = 200.0, tau_ms = 1.0 }");
    assert!(e.contains("exactly one"), "{e}");
    let e = err("[model_gas]\nblowdown = { force_n = 200.0, tau_ms = 1.0 }");
    assert!(e.contains("model_gas") && e.contains("plant"), "{e}");
}

#[test]
fn spread_is_reproducible_per_run_and_within_its_bounds() {
    let s = Scenario::paper();
    let p3 = s.plant_for_run(3).unwrap();
    assert_eq!(p3, s.plant_for_run(3).unwrap(), "same run, same plant");
    assert_ne!(p3, s.plant_for_run(4).unwrap(), "runs differ");
    let mut other = s.clone();
    other.seed = 2;
    assert_ne!(p3, other.plant_for_run(3).unwrap(), "seeds differ");
    let nominal = ActuatorParams::default();
    for run in 0..200 {
        let p = s.plant_for_run(run).unwrap();
        for (v, n) in [
            (p.mechanical.mass_kg, nominal.mechanical.mass_kg),
            (
                p.mechanical.spring_n_per_m,
                nominal.mechanical.spring_n_per_m,
            ),
            (p.mechanical.friction_n, nominal.mechanical.friction_n),
            (p.magnet.resistance_ohm, nominal.magnet.resistance_ohm),
            (p.magnet.k1_h_m, nominal.magnet.k1_h_m),
            (
                p.magnet.force_max_at_seat_n,
                nominal.magnet.force_max_at_seat_n,
            ),
        ] {
            let r = v / n;
            assert!((0.95..=1.05).contains(&r), "run {run}: factor {r}");
        }
        // The saturated branch keeps its calibrated margin over the onset force.
        let margin = |p: &ActuatorParams| {
            p.magnet.force_max(0.0) / p.magnet.force_linear(0.0, p.magnet.saturation_current(0.0))
        };
        assert!((margin(&p) - margin(&nominal)).abs() < 1e-9);
        // The onset stays proportional to the flux (k7 = k6 / k2).
        let ratio = |p: &ActuatorParams| p.magnet.k7_a_per_m * p.magnet.k2_m / p.magnet.k6_a;
        assert!((ratio(&p) - ratio(&nominal)).abs() < 1e-9);
    }
}

#[test]
fn changing_one_percentage_leaves_the_other_draws_alone() {
    let s = Scenario::paper();
    let mut t = s.clone();
    t.spread.mass_pct = 0.0;
    let (a, b) = (s.plant_for_run(5).unwrap(), t.plant_for_run(5).unwrap());
    assert_eq!(
        b.mechanical.mass_kg,
        ActuatorParams::default().mechanical.mass_kg
    );
    assert_eq!(a.mechanical.spring_n_per_m, b.mechanical.spring_n_per_m);
    assert_eq!(a.magnet.k2_m, b.magnet.k2_m);
}

#[test]
fn no_spread_is_the_plant_itself_and_normal_stays_within_three_sigma() {
    let mut s = Scenario::paper();
    s.spread = Spread::none();
    assert_eq!(s.plant_for_run(11).unwrap(), s.plant);
    s.spread = Spread {
        distribution: SpreadDistribution::Normal,
        mass_pct: 10.0,
        ..Spread::none()
    };
    let masses: Vec<f64> = (0..500)
        .map(|k| s.plant_for_run(k).unwrap().mechanical.mass_kg / 0.27)
        .collect();
    assert!(masses.iter().all(|r| (0.7..=1.3).contains(r)));
    let mean = masses.iter().sum::<f64>() / masses.len() as f64;
    let sd = (masses.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / 499.0).sqrt();
    assert!(
        (mean - 1.0).abs() < 0.02 && (sd - 0.1).abs() < 0.015,
        "{mean} {sd}"
    );
}

#[test]
fn every_shipped_scenario_parses_and_validates() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/scenarios");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let text = std::fs::read_to_string(&path).unwrap();
            let s = Scenario::from_toml_str(&text)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            s.validate()
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            seen += 1;
        }
    }
    assert!(
        seen >= 2,
        "expected the shipped scenarios in {}",
        dir.display()
    );
}
