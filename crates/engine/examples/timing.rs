//! Prints the I4 timing table at 1500 and 6000 rpm, the feasibility and clearance limits, the
//! degradation rules side by side and the exhaust gas force: the numbers of docs/engine.md.
//!
//! `cargo run -p camless-engine --example timing`

use camless_engine::clearance::reach_window_deg;
use camless_engine::gas::{evo_pressure_bar, volume_over_displacement};
use camless_engine::{
    check_event, deg_to_s, max_feasible_rpm, Blowdown, CyclePlan, Degrade, EngineConfig,
    EventAction, EventLift, OperatingPoint, ScheduleError, Scheduler, ValveKind, ValveTiming,
};

fn main() -> Result<(), ScheduleError> {
    let cfg = EngineConfig::default();
    let timing = ValveTiming::default();
    let dwell_s = cfg.strategy.min_dwell_ms * 1e-3;
    let min_s = timing.min_event_s(ValveKind::Intake, dwell_s, 0.0);
    // The exhaust against the full-load blowdown at the base EVO.
    let full_load_n = Blowdown::at_evo(&cfg, 1.0, cfg.timing.evo_deg).force_at_evo_n();
    let min_ex_s = timing.min_event_s(ValveKind::Exhaust, dwell_s, full_load_n);
    // The placement geometry of the rules, with the 5.5 ms exhaust opening of before and no
    // blowdown ceiling (with the defaults nothing can be placed at 6000 rpm).
    let geometry = timing.with_fixed_exhaust_opening(5.5e-3);
    let order: Vec<String> = cfg.firing_order.iter().map(u32::to_string).collect();
    println!(
        "{}: {} cylinders, firing order {}, {} valves",
        cfg.name,
        cfg.cylinders,
        order.join("-"),
        cfg.valve_count()
    );
    let phases: Vec<String> = (1..=cfg.cylinders)
        .map(|c| format!("c{c} {}", cfg.phase_deg(c).unwrap_or(f64::NAN)))
        .collect();
    println!("firing TDC [engine crank deg]: {}", phases.join(", "));
    println!(
        "valve timing: transition {:.2} ms, exhaust opening {:.2} ms + {:.1} us/N of blowdown ({:.2} ms against the {full_load_n:.0} N of full load), at most {:.0} N, release delay {:.2} ms, min dwell {:.2} ms: shortest event {:.2} ms intake, {:.2} ms exhaust at full load",
        timing.transition_s * 1e3,
        timing.exhaust_opening_s * 1e3,
        timing.exhaust_opening_s_per_n * 1e6,
        timing.opening_s(ValveKind::Exhaust, full_load_n) * 1e3,
        timing.max_blowdown_n,
        timing.release_delay_s * 1e3,
        cfg.strategy.min_dwell_ms,
        min_s * 1e3,
        min_ex_s * 1e3
    );
    for rpm in [800.0, 1500.0, 6000.0] {
        println!(
            "at {rpm} rpm: one crank degree {:.1} us, one transition {:.1} deg, shortest event {:.1} deg intake, {:.1} deg exhaust",
            deg_to_s(1.0, rpm) * 1e6,
            timing.transition_s / deg_to_s(1.0, rpm),
            min_s / deg_to_s(1.0, rpm),
            min_ex_s / deg_to_s(1.0, rpm)
        );
    }

    let t = &cfg.timing;
    let ex = t.evc_deg - t.evo_deg;
    let full = t.ivc_deg - t.ivo_deg;
    let low = cfg.strategy.early_ivc.ivc_at_low_load_deg - t.ivo_deg;
    println!("\nbase events (cylinder deg): exhaust {}..{} ({ex} deg), intake {}..{} ({full} deg) at full load", t.evo_deg, t.evc_deg, t.ivo_deg, t.ivc_deg);
    println!(
        "feasible up to: exhaust {:.0} rpm, intake at full load {:.0} rpm, intake at the low-load IVC {} ({low} deg) {:.0} rpm",
        max_feasible_rpm(ex, min_ex_s),
        max_feasible_rpm(full, min_s),
        cfg.strategy.early_ivc.ivc_at_low_load_deg,
        max_feasible_rpm(low, min_s)
    );
    println!(
        "anchors check: a 240 deg event with 3.42 ms transitions (no release, no dwell) is feasible up to {:.0} rpm",
        max_feasible_rpm(240.0, 2.0 * 3.42e-3)
    );

    let loads = [0.0, 0.1, 0.25, 0.5, 0.75, 1.0];
    let ivc: Vec<String> = loads
        .iter()
        .map(|&l| format!("{l}: {:.1}", cfg.ivc_for_load(l)))
        .collect();
    println!(
        "\nearly-IVC map, cylinder load: IVC [cylinder deg]: {}",
        ivc.join(", ")
    );
    let trapped = |ivc_deg: f64| {
        volume_over_displacement(&cfg.geometry, ivc_deg)
            / volume_over_displacement(&cfg.geometry, 540.0)
    };
    println!(
        "cylinder volume at IVC over the volume at BDC: {:.2} at IVC {}, {:.2} at IVC {}",
        trapped(cfg.strategy.early_ivc.ivc_at_low_load_deg),
        cfg.strategy.early_ivc.ivc_at_low_load_deg,
        trapped(t.ivc_deg),
        t.ivc_deg
    );

    let mut sched = Scheduler::new(cfg.clone(), timing)?;
    for (rpm, load) in [(1500.0, 0.6), (4000.0, 1.0), (6000.0, 1.0), (1500.0, 0.2)] {
        let plan = sched.plan_cycle(0, OperatingPoint { rpm, load })?;
        print_plan(&plan);
    }
    println!(
        "\nscheduler totals over the four plans: {}",
        sched.diagnostics()
    );

    println!(
        "\nclearance: piston within full lift of TDC for +-{:.1} deg; closest gap [mm] (min allowed {})",
        reach_window_deg(&cfg),
        cfg.valves.min_clearance_mm
    );
    let flank = EventLift::from_angles(
        0.0,
        720.0,
        1500.0,
        timing.transition_s,
        cfg.valves.full_lift_mm,
    );
    println!(
        "  the lift flanks cross the {} mm checking lift {:.3} ms off the seat: the valve leaves it that long before the open angle and lands that long after the close angle",
        t.checking_lift_mm,
        flank.time_to_lift_s(t.checking_lift_mm) * 1e3
    );
    let speeds = [800.0, 1000.0, 1200.0, 1500.0, 2000.0, 3000.0, 6000.0];
    let base = format!(
        "base timing (IVO {}, EVC {}, at {} mm lift)",
        t.ivo_deg, t.evc_deg, t.checking_lift_mm
    );
    for (label, ivo, evc) in [
        (base.as_str(), t.ivo_deg, t.evc_deg),
        ("at the gas-exchange TDC (IVO 360, EVC 360)", 360.0, 360.0),
        ("anchors' cam timing (IVO 345, EVC 372)", 345.0, 372.0),
        ("bad: IVO 330 (30 BTDC)", 330.0, t.evc_deg),
        ("bad: EVC 400 (40 ATDC)", t.ivo_deg, 400.0),
    ] {
        let cells: Vec<String> = speeds
            .iter()
            .map(|&rpm| {
                let i = check_event(&cfg, ivo, t.ivc_deg, rpm, timing.transition_s);
                let e = check_event(&cfg, t.evo_deg, evc, rpm, timing.transition_s);
                let gap = |c: camless_engine::ClearanceCheck| {
                    c.closest.map_or(f64::INFINITY, |c| c.gap_mm)
                };
                let flag = if i.interferes || e.interferes {
                    "!"
                } else {
                    ""
                };
                format!("{rpm}: {:.2}/{:.2}{flag}", gap(i), gap(e))
            })
            .collect();
        println!("  {label}, intake/exhaust: {}", cells.join("  "));
    }

    println!("\ndegradation rules at 6000 rpm with a 5.5 ms exhaust opening whatever the blowdown, one rule for both kinds (cylinder deg; gap = closest valve-piston approach):");
    for rule in [
        Degrade::HoldTdcEdge,
        Degrade::HoldBdcEdge,
        Degrade::Centred,
        Degrade::Skip,
    ] {
        let mut c = cfg.clone();
        c.strategy.infeasible = camless_engine::Infeasible {
            intake: rule,
            exhaust: rule,
        };
        let s = Scheduler::new(c, geometry)?;
        for load in [1.0, 0.1] {
            let plan = s.plan(0, OperatingPoint { rpm: 6000.0, load })?;
            let first = |kind| plan.commands.iter().find(|x| x.valve.kind == kind);
            let describe = |kind| match first(kind) {
                Some(x) => format!(
                    "{:.1}..{:.1} gap {:.2} mm",
                    x.open_deg - x.tdc_deg,
                    x.close_deg - x.tdc_deg,
                    x.clearance.closest.map_or(f64::INFINITY, |a| a.gap_mm)
                ),
                None => "closed".to_string(),
            };
            let gas = first(ValveKind::Exhaust)
                .and_then(|x| x.gas)
                .map_or(0.0, |g| g.force_at_evo_n());
            let flags = plan
                .diagnostics
                .iter()
                .filter(|d| matches!(d, camless_engine::Diagnostic::Clearance { .. }))
                .count();
            println!(
                "  {rule:?}, load {load}: exhaust {}, intake {}, gas at EVO {gas:.0} N, clearance flags {flags}, cylinders skipped {}",
                describe(ValveKind::Exhaust),
                describe(ValveKind::Intake),
                plan.skipped.iter().filter(|s| **s).count()
            );
        }
    }

    let mut sweep = Scheduler::new(cfg.clone(), timing)?;
    let (mut worst_gap, mut worst_at) = (f64::INFINITY, (0.0, 0.0));
    let (mut most_gas, mut gas_at) = (0.0, (0.0, 0.0));
    let mut rpm = cfg.speed.min_rpm;
    while rpm <= cfg.speed.max_rpm {
        for load in [0.0, 0.1, 0.2, 0.3, 0.6, 1.0] {
            let plan = sweep.plan_cycle(0, OperatingPoint { rpm, load })?;
            for x in &plan.commands {
                if let Some(a) = x.clearance.closest {
                    if a.gap_mm < worst_gap {
                        (worst_gap, worst_at) = (a.gap_mm, (rpm, load));
                    }
                }
                if let Some(g) = x.gas {
                    if g.force_at_evo_n() > most_gas {
                        (most_gas, gas_at) = (g.force_at_evo_n(), (rpm, load));
                    }
                }
            }
        }
        rpm += 100.0;
    }
    println!(
        "  default rules (intake {:?}, exhaust {:?}), {}..={} rpm by 100, loads 0/0.1/0.2/0.3/0.6/1: {}",
        cfg.strategy.infeasible.intake,
        cfg.strategy.infeasible.exhaust,
        cfg.speed.min_rpm,
        cfg.speed.max_rpm,
        sweep.diagnostics()
    );
    println!(
        "    closest valve-piston gap {worst_gap:.2} mm (at {} rpm, load {}), largest gas force at EVO {most_gas:.0} N (at {} rpm, load {})",
        worst_at.0, worst_at.1, gas_at.0, gas_at.1
    );

    println!(
        "\nexhaust gas force against the opening (transition {:.1} ms):",
        timing.transition_s * 1e3
    );
    for load in [1.0, 0.5, 0.0] {
        let b = Blowdown::at_evo(&cfg, load, t.evo_deg);
        let times = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 3.6];
        let cells: Vec<String> = times
            .iter()
            .map(|&ms| format!("{ms}: {:.0}", b.force_n(ms * 1e-3, timing.transition_s)))
            .collect();
        println!(
            "  load {load}: p_evo {:.2} bar, force [N] at t [ms] after EVO: {}",
            evo_pressure_bar(&cfg, load, t.evo_deg),
            cells.join(", ")
        );
    }
    let b = Blowdown::at_evo(&cfg, 1.0, t.evo_deg);
    let profile: Vec<String> = b
        .lift_profile(cfg.valves.full_lift_mm * 1e-3, timing.transition_s, 9)
        .iter()
        .map(|(mm, n)| format!("{mm:.0} mm: {n:.0}"))
        .collect();
    println!("  full load as a lift profile: {}", profile.join(", "));
    for evo in [120.0, 100.0, 76.0] {
        println!(
            "  full load, EVO at {evo} deg: p_evo {:.2} bar, force at EVO {:.0} N",
            evo_pressure_bar(&cfg, 1.0, evo),
            Blowdown::at_evo(&cfg, 1.0, evo).force_at_evo_n()
        );
    }
    Ok(())
}

fn print_plan(plan: &CyclePlan) {
    println!(
        "\n{} rpm, engine load {} (cylinder loads {:?}), cycle {} issued at {} deg:",
        plan.op.rpm, plan.op.load, plan.cylinder_load, plan.cycle, plan.issue_deg
    );
    println!("  valve   requested [cyl deg]  flown [cyl deg]    flown [engine deg]  length        action       gap mm  gas N");
    let deactivated: Vec<String> = plan
        .deactivated
        .iter()
        .enumerate()
        .filter(|(_, d)| **d)
        .map(|(c, _)| format!("c{}", c + 1))
        .collect();
    if !deactivated.is_empty() {
        println!(
            "  deactivated (valves closed, no events): {}",
            deactivated.join(", ")
        );
    }
    for x in &plan.commands {
        if x.valve.index != 1 {
            continue;
        }
        let ms = deg_to_s(x.duration_deg(), plan.op.rpm) * 1e3;
        println!(
            "  {:<7} {:>6.1}..{:<6.1}       {:>6.1}..{:<6.1}     {:>6.1}..{:<6.1}      {:>5.1} deg {:>4.1} ms  {:<12} {:>5.2}  {}",
            x.valve.to_string(),
            x.requested_open_deg - x.tdc_deg,
            x.requested_close_deg - x.tdc_deg,
            x.open_deg - x.tdc_deg,
            x.close_deg - x.tdc_deg,
            x.open_deg,
            x.close_deg,
            x.duration_deg(),
            ms,
            match x.action {
                EventAction::AsRequested => "as requested",
                EventAction::Degraded => "degraded",
            },
            x.clearance.closest.map_or(f64::INFINITY, |a| a.gap_mm),
            x.gas.map_or("-".to_string(), |g| format!("{:.0}", g.force_at_evo_n()))
        );
    }
    println!(
        "  (first valve of each kind shown; {} commands, {} diagnostics)",
        plan.commands.len(),
        plan.diagnostics.len()
    );
    // The first diagnostic of each kind of finding, as `Display` prints them.
    let mut seen: Vec<String> = Vec::new();
    for d in &plan.diagnostics {
        let kind = match d {
            camless_engine::Diagnostic::Infeasible { valve, .. } => {
                format!("infeasible {:?}", valve.kind)
            }
            camless_engine::Diagnostic::LoadLimited { .. } => "load limited".to_string(),
            camless_engine::Diagnostic::Clearance { .. } => "clearance".to_string(),
        };
        if !seen.contains(&kind) {
            println!("  {d}");
            seen.push(kind);
        }
    }
}
