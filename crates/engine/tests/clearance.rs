//! Piston-valve clearance: slider-crank piston position, valve lift profile, flags.
#![allow(clippy::unwrap_used)]

use camless_engine::clearance::reach_window_deg;
use camless_engine::{
    check_event, piston_drop_mm, CyclePlan, EngineConfig, EventLift, OperatingPoint, Scheduler,
    ValveTiming,
};

const T: f64 = 3.6e-3;

fn deploy(name: &str) -> EngineConfig {
    let path = format!("{}/../../deploy/config/{name}", env!("CARGO_MANIFEST_DIR"));
    EngineConfig::from_toml_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn piston_position_follows_the_slider_crank() {
    let g = EngineConfig::default().geometry;
    assert!(piston_drop_mm(&g, 0.0).abs() < 1e-12);
    assert!(piston_drop_mm(&g, 360.0).abs() < 1e-9);
    assert!((piston_drop_mm(&g, 180.0) - g.stroke_mm).abs() < 1e-9);
    // Symmetric about TDC, and past half stroke at 90 deg (the rod's angularity).
    assert!((piston_drop_mm(&g, 20.0) - piston_drop_mm(&g, -20.0)).abs() < 1e-12);
    assert!((piston_drop_mm(&g, 340.0) - piston_drop_mm(&g, 380.0)).abs() < 1e-9);
    let r = g.stroke_mm / 2.0;
    let l = g.rod_mm;
    assert!((piston_drop_mm(&g, 90.0) - (r + l - (l * l - r * r).sqrt())).abs() < 1e-9);
    assert!(piston_drop_mm(&g, 90.0) > r);
}

#[test]
fn the_valve_lift_is_a_half_cosine_on_each_flank() {
    let lift = EventLift {
        open_s: 0.0,
        close_s: 20e-3,
        transition_s: T,
        full_lift_mm: 8.0,
    };
    assert_eq!(lift.lift_mm(0.0), 0.0);
    assert!((lift.lift_mm(T / 2.0) - 4.0).abs() < 1e-12);
    assert!((lift.lift_mm(T) - 8.0).abs() < 1e-12);
    assert_eq!(lift.lift_mm(10e-3), 8.0);
    assert!((lift.lift_mm(20e-3 - T / 2.0) - 4.0).abs() < 1e-12);
    assert_eq!(lift.lift_mm(20e-3), 0.0);
    assert_eq!(lift.lift_mm(25e-3), 0.0);
    // Too short for two transitions: clipped, never full lift.
    let short = EventLift {
        close_s: 5e-3,
        ..lift
    };
    assert!(short.lift_mm(2.5e-3) < 8.0);
}

#[test]
fn base_timing_of_every_shipped_engine_is_clear_over_its_speed_range() {
    for file in ["i4.toml", "i6.toml", "v8.toml"] {
        let c = deploy(file);
        let t = c.timing;
        let mut rpm = c.speed.min_rpm;
        while rpm <= c.speed.max_rpm {
            for (open, close) in [
                (t.ivo_deg, t.ivc_deg),
                (t.ivo_deg, c.strategy.early_ivc.ivc_at_low_load_deg),
                (t.evo_deg, t.evc_deg),
            ] {
                let check = check_event(&c, open, close, rpm, T);
                assert!(
                    !check.interferes,
                    "{file} {open}..{close} at {rpm} rpm: {check:?}"
                );
            }
            rpm += 50.0;
        }
    }
}

#[test]
fn a_long_event_open_across_tdc_is_flagged() {
    let c = EngineConfig::default();
    // Intake opened 30 deg before the gas-exchange TDC: at 1500 rpm the valve is 7 mm open at
    // TDC, the piston is there.
    let early_ivo = check_event(&c, 330.0, 575.0, 1500.0, T);
    assert!(early_ivo.interferes, "{early_ivo:?}");
    let at = early_ivo.closest.unwrap();
    assert!(
        at.gap_mm < c.valves.min_clearance_mm && (330.0..400.0).contains(&at.at_deg),
        "{at:?}"
    );
    // Exhaust held open 40 deg past TDC.
    let late_evc = check_event(&c, 140.0, 400.0, 1500.0, T);
    assert!(late_evc.interferes, "{late_evc:?}");
    // The base timing at the same speed is clear, with the closest approach reported.
    let base = check_event(&c, c.timing.ivo_deg, c.timing.ivc_deg, 1500.0, T);
    assert!(!base.interferes);
    assert!(base.closest.unwrap().gap_mm > c.valves.min_clearance_mm);
    // An event far from TDC never meets the piston.
    let mid_stroke = check_event(&c, 420.0, 500.0, 1500.0, T);
    assert!(mid_stroke.closest.is_none() && !mid_stroke.interferes);
    assert!(reach_window_deg(&c) > 0.0 && reach_window_deg(&c) < 90.0);
}

#[test]
fn the_scheduler_reports_a_bad_base_timing() {
    let mut c = EngineConfig::default();
    c.timing.ivo_deg = 330.0;
    let mut s = Scheduler::new(c, ValveTiming::default()).unwrap();
    let plan = s
        .plan_cycle(
            0,
            OperatingPoint {
                rpm: 1500.0,
                load: 1.0,
            },
        )
        .unwrap();
    let flagged: Vec<_> = plan
        .commands
        .iter()
        .filter(|x| x.clearance.interferes)
        .collect();
    assert_eq!(flagged.len(), 8, "every intake valve");
    assert_eq!(s.diagnostics().total.clearance, 8);
    let good = Scheduler::new(EngineConfig::default(), ValveTiming::default()).unwrap();
    let plan = good
        .plan(
            0,
            OperatingPoint {
                rpm: 1500.0,
                load: 1.0,
            },
        )
        .unwrap();
    assert!(plan.commands.iter().all(|x| !x.clearance.interferes));
}

/// Plans one cycle of each shipped engine, with `timing`, at every `rpm_step` of its speed
/// range and each of `loads`, handing every plan to `each`; the scheduler of each engine after.
fn plan_every_shipped_engine(
    timing: ValveTiming,
    rpm_step: f64,
    loads: &[f64],
    mut each: impl FnMut(&str, f64, f64, &CyclePlan),
) -> Vec<(&'static str, Scheduler)> {
    ["i4.toml", "i6.toml", "v8.toml"]
        .into_iter()
        .map(|file| {
            let c = deploy(file);
            let (lo, hi) = (c.speed.min_rpm, c.speed.max_rpm);
            let mut s = Scheduler::new(c, timing).unwrap();
            let mut rpm = lo;
            while rpm <= hi {
                for &load in loads {
                    let plan = s.plan_cycle(0, OperatingPoint { rpm, load }).unwrap();
                    each(file, rpm, load, &plan);
                }
                rpm += rpm_step;
            }
            (file, s)
        })
        .collect()
}

#[test]
fn default_scheduling_of_every_shipped_engine_never_flags_or_skips() {
    // The placement rules' geometry, with a 5.5 ms exhaust opening whatever the blowdown and
    // no blowdown ceiling: every infeasible event is degraded, none meets the piston.
    let geometry = ValveTiming::default().with_fixed_exhaust_opening(5.5e-3);
    let loads = [0.0, 0.1, 0.2, 0.3, 0.6, 1.0];
    for (file, s) in plan_every_shipped_engine(geometry, 100.0, &loads, |_, _, _, _| {}) {
        let t = s.diagnostics().total;
        assert_eq!(
            (t.clearance, t.skipped),
            (0, 0),
            "{file}: {}",
            s.diagnostics()
        );
        assert!(t.degraded > 0 && t.degraded == t.infeasible, "{file}");
    }
}

#[test]
fn blowdown_aware_scheduling_of_every_shipped_engine_never_flags() {
    // With the default timing (the exhaust opening grows with the blowdown, which has a
    // ceiling) the scheduler limits loads and skips cylinders at high speed, but what it
    // places never meets the piston, and never opens against more than the ceiling.
    let timing = ValveTiming::default();
    let loads = [0.0, 0.3, 0.6, 1.0];
    let planned = plan_every_shipped_engine(timing, 500.0, &loads, |file, rpm, load, plan| {
        for cmd in &plan.commands {
            if let Some(gas) = cmd.gas {
                assert!(
                    gas.force_at_evo_n() <= timing.max_blowdown_n + 1e-6,
                    "{file} {rpm} rpm load {load} {}: {} N",
                    cmd.valve,
                    gas.force_at_evo_n()
                );
            }
        }
    });
    for (file, s) in planned {
        let t = s.diagnostics().total;
        assert_eq!(t.clearance, 0, "{file}: {}", s.diagnostics());
        assert!(
            t.skipped > 0 && t.load_limited > 0,
            "{file}: {}",
            s.diagnostics()
        );
    }
}
