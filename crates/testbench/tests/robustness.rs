//! The robustness grid: every point of the acceptance bounds is there, each departs from the
//! base in exactly one way, invalid points come back as invalid with the reason, and the grid's
//! figures are deterministic.
#![allow(clippy::unwrap_used)]

use camless_testbench::{
    grid, run_grid, ControllerChoice, Departure, Direction, GridPoint, OpenLoopCatch, PlantParam,
    RunOptions, Scenario, Spread,
};

const NAMES: [&str; 20] = [
    "nominal",
    "mass -15%",
    "mass +15%",
    "springs -15%",
    "springs +15%",
    "resistance -15%",
    "resistance +15%",
    "k1 -10%",
    "k1 +10%",
    "k2 -10%",
    "k2 +10%",
    "force_max -10%",
    "force_max +10%",
    "chi2_min -10%",
    "chi2_min +10%",
    "position noise 10 um",
    "supply 160 V",
    "supply 200 V",
    "gas profile 300-80-0 N",
    "gas 300 N",
];

fn point<'a>(points: &'a [GridPoint], name: &str) -> &'a GridPoint {
    points
        .iter()
        .find(|p| p.name == name)
        .unwrap_or_else(|| panic!("no grid point {name:?}"))
}

fn world<'a>(points: &'a [GridPoint], name: &str) -> &'a Scenario {
    point(points, name)
        .scenario
        .as_ref()
        .unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn the_grid_has_every_point_of_the_bounds() {
    let points = grid(&Scenario::paper());
    let names: Vec<&str> = points.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, NAMES);
    // Over the paper scenario every point is a valid world.
    for p in &points {
        assert!(p.scenario.is_ok(), "{}: {:?}", p.name, p.scenario);
    }
}

#[test]
fn each_point_departs_in_one_way_and_keeps_the_spread_and_the_model() {
    let base = Scenario::paper();
    let points = grid(&base);
    for p in &points {
        let s = p.scenario.as_ref().unwrap();
        assert_eq!(s.model, base.model, "{}: the controller's model", p.name);
        assert_eq!(s.spread, base.spread, "{}: the per-run spread", p.name);
        assert_eq!(s.seed, base.seed, "{}", p.name);
        assert_eq!(s.transition, base.transition, "{}", p.name);
    }
    assert_eq!(world(&points, "nominal").plant, base.plant);
    let m = world(&points, "mass -15%").plant.mechanical;
    assert!((m.mass_kg - 0.85 * base.plant.mechanical.mass_kg).abs() < 1e-12);
    assert_eq!(
        m.spring_n_per_m, base.plant.mechanical.spring_n_per_m,
        "only the mass"
    );
    let k = world(&points, "springs +15%")
        .plant
        .mechanical
        .spring_n_per_m;
    assert!((k - 1.15 * base.plant.mechanical.spring_n_per_m).abs() < 1e-6);
    let r = world(&points, "resistance -15%")
        .plant
        .magnet
        .resistance_ohm;
    assert!((r - 0.85 * base.plant.magnet.resistance_ohm).abs() < 1e-12);
    // A magnetic departure is applied as a spread factor is: the onset follows.
    let mut factors = [1.0; 9];
    factors[5] = 1.1;
    assert_eq!(
        world(&points, "k1 +10%").plant,
        Spread::apply_factors(&base.plant, factors)
    );
    let noisy = world(&points, "position noise 10 um");
    assert_eq!(noisy.sensors.position.noise_rms, 10e-6);
    assert_eq!(noisy.plant, base.plant);
    for v in [160.0, 200.0] {
        let s = world(&points, &format!("supply {v} V"));
        assert_eq!(s.supply_v, v);
        assert_eq!(s.plant.driver.supply_v, v);
        assert_eq!(s.model.driver.supply_v, base.model.driver.supply_v);
    }
    let profile = &world(&points, "gas profile 300-80-0 N").gas;
    assert_eq!(profile.at(0.0), 300.0);
    assert!((profile.at(1e-3) - 190.0).abs() < 1e-9);
    assert_eq!(profile.at(8e-3), 0.0);
    assert_eq!(world(&points, "gas 300 N").gas.at(4e-3), 300.0);
    let gas = &point(&points, "gas 300 N").departure;
    assert!(gas.acts_on(Direction::Opening) && !gas.acts_on(Direction::Closing));
    assert!(point(&points, "mass +15%")
        .departure
        .acts_on(Direction::Closing));
}

/// Why the magnetic points scale the onset with the constants: k1 +10 %, k2 -10 % or F_max
/// -10 % alone (k6, k7 kept) make the linear force at the onset exceed F_max over part of the
/// travel, which validation refuses; the grid's points are valid.
#[test]
fn magnetic_bounds_alone_would_be_invalid_the_grid_points_are_not() {
    let base = Scenario::paper();
    let mut k1 = base.plant;
    k1.magnet.k1_h_m *= 1.1;
    let mut k2 = base.plant;
    k2.magnet.k2_m *= 0.9;
    let mut force_max = base.plant;
    force_max.magnet.force_max_at_seat_n *= 0.9;
    let points = grid(&base);
    for (name, raw) in [
        ("k1 +10%", k1),
        ("k2 -10%", k2),
        ("force_max -10%", force_max),
    ] {
        let err = raw.validate().unwrap_err().to_string();
        assert!(err.contains("F_max"), "{name}: {err}");
        assert!(world(&points, name).plant.validate().is_ok(), "{name}");
    }
}

#[test]
fn an_invalid_point_comes_back_invalid_with_its_reason() {
    // A 1.15 g armature: 15 % lighter is below the 1 g that validation allows.
    let mut base = Scenario::paper();
    base.plant.mechanical.mass_kg = 1.15e-3;
    base.validate().unwrap();
    let points = grid(&base);
    let light = point(&points, "mass -15%");
    let err = light.scenario.as_ref().unwrap_err().to_string();
    assert!(err.contains("plant.mechanical.mass_kg"), "{err}");
    // run_grid reports it, without running anything for it.
    let outcomes = run_grid(
        std::slice::from_ref(light),
        ControllerChoice::Lq,
        0..2,
        &RunOptions::default(),
    );
    assert_eq!(outcomes.len(), 1);
    let o = &outcomes[0];
    assert_eq!(o.name, "mass -15%");
    assert!(o.summary().is_none() && !o.holds());
    let reason = o.invalid_reason().unwrap();
    assert!(
        reason.contains("mass_kg") && reason.contains("0.001..=10 kg"),
        "{reason}"
    );
}

#[test]
fn run_grid_is_deterministic() {
    let points: Vec<GridPoint> = grid(&Scenario::paper())
        .into_iter()
        .filter(|p| ["nominal", "mass +15%", "gas 300 N"].contains(&p.name.as_str()))
        .collect();
    assert_eq!(points.len(), 3);
    let controller = ControllerChoice::OpenLoop(OpenLoopCatch::default());
    let options = RunOptions::default();
    let with = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| run_grid(&points, controller, 0..2, &options))
    };
    let first = run_grid(&points, controller, 0..2, &options);
    let again = run_grid(&points, controller, 0..2, &options);
    assert_eq!(first, again);
    // Debug text compares every float bit for bit, also across thread counts.
    assert_eq!(format!("{:?}", with(1)), format!("{first:?}"));
    let names: Vec<&str> = first.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["nominal", "mass +15%", "gas 300 N"]);
    for o in &first {
        let s = o
            .summary()
            .unwrap_or_else(|| panic!("{}: {:?}", o.name, o.result));
        assert_eq!(s.runs, 2, "{}", o.name);
    }
    assert!(matches!(first[2].departure, Departure::Gas(_)));
    assert!(matches!(
        first[1].departure,
        Departure::Plant {
            param: PlantParam::Mass,
            ..
        }
    ));
}

/// The grid's plants differ, the controller's model does not: with one design cache the LQ
/// design is made once for all of them, and a run on a cached design is the run on a fresh one.
#[test]
fn one_design_serves_plants_that_differ_only_in_the_plant() {
    use camless_testbench::{DesignCache, Testbench};
    let points = grid(&Scenario::paper());
    let cache = DesignCache::new();
    let options = RunOptions::default();
    for name in ["nominal", "mass +15%", "position noise 10 um"] {
        let s = point(&points, name).scenario.as_ref().unwrap();
        let controller = ControllerChoice::Lq;
        let cached = Testbench::with_config_in(s, controller, controller.config(), &cache)
            .unwrap()
            .run(3, &options)
            .unwrap();
        let fresh = Testbench::new(s, controller)
            .unwrap()
            .run(3, &options)
            .unwrap();
        assert_eq!(format!("{cached:?}"), format!("{fresh:?}"), "{name}");
    }
    assert_eq!(cache.len(), 1);
}
