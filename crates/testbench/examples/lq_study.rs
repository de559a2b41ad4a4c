//! A design study of the LQ controller: the paper scenario (or a scenario file) run with
//! settings changed from the defaults, one line of figures per setting.
//!
//! `cargo run --release -p camless-testbench --example lq_study -- [--scenario FILE] [--runs N]
//! [--learn] [--list] [--poles] [--trace FILE [--run K]] [--cycles K [--trace FILE --at N]]
//! [--curve K (the learning curve of K cycles over the runs)]
//! [--params FILE] [key=value ...]`, keys: contact (plan contact velocity m/s), margin (holding margin),
//! balance (the plan's balance margin, 0 for none),
//! boost_mm, boost_v, capture (m/s), capture_mm, capture_fraction (of the plan's speed),
//! floor_um, floor_margin, switch_mm, gas_switch_mm, gas_capture, gas_floor_um (the switch gap,
//! capture speed and floor gap of an opening planned against gas), near_v, near_i, far_i, obs_w (observer bandwidth rad/s),
//! obs_i (observer current correction 1/s), self_sense_mm (self-sensing gap, 0 for none),
//! target (learning m/s), gain (learning), pace_share (the pace's share taken for springs). `--poles` prints, along the opening plan, the poles of
//! the catching dynamics linearised in flux coordinates, the current's change with the gap at
//! the plan's flux, and the near stage's gains.

use camless_control::ControllerKind;
use camless_testbench::{ControllerChoice, RunOptions, Scenario, Summary, Testbench};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let mut scenario = Scenario::paper();
    let mut runs = 20u64;
    let mut learn = false;
    let mut trace_file: Option<String> = None;
    let mut list = false;
    let mut poles = false;
    let mut cycles = 0u32;
    let mut curve = 0u32;
    let mut trace_run = 0u64;
    let mut trace_at: Option<u32> = None;
    let mut sets: Vec<(String, f64)> = Vec::new();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--scenario" => {
                let path = args.next().ok_or("--scenario needs a file")?;
                scenario = Scenario::from_toml_str(&std::fs::read_to_string(path)?)?;
            }
            // Another actuator as the paper scenario's plant and model (give it before a
            // --scenario, which is read over the nominal one).
            "--params" => {
                let path = args.next().ok_or("--params needs a file")?;
                let params = camless_physics::params::ActuatorParams::from_toml_str(
                    &std::fs::read_to_string(&path)?,
                )
                .map_err(|e| format!("{path}: {e}"))?;
                scenario = Scenario::from_toml_str_over("", &params)?;
            }
            "--runs" => runs = args.next().ok_or("--runs needs N")?.parse()?,
            "--learn" => learn = true,
            "--list" => list = true,
            "--poles" => poles = true,
            "--cycles" => cycles = args.next().ok_or("--cycles needs K")?.parse()?,
            "--curve" => curve = args.next().ok_or("--curve needs K")?.parse()?,
            "--run" => trace_run = args.next().ok_or("--run needs K")?.parse()?,
            "--at" => trace_at = Some(args.next().ok_or("--at needs K")?.parse()?),
            "--trace" => trace_file = Some(args.next().ok_or("--trace needs a file")?),
            kv => {
                let (k, v) = kv.split_once('=').ok_or("expected key=value")?;
                sets.push((k.to_string(), v.parse()?));
            }
        }
    }
    let choice = if learn {
        ControllerChoice::LqLearn
    } else {
        ControllerChoice::Lq
    };
    let mut config = choice.config();
    if let ControllerKind::Lq(s) = &mut config.kind {
        for (k, v) in &sets {
            match k.as_str() {
                "contact" => s.plan.contact_velocity_mps = *v,
                "margin" => s.plan.holding_margin = *v,
                "balance" => s.plan.balance_margin = (*v > 0.0).then_some(*v),
                "boost_mm" => s.plan.boost_gap_m = v * 1e-3,
                "boost_v" => s.plan.boost_voltage_v = *v,
                "capture" => s.capture_velocity_mps = *v,
                "pace_share" => s.pace_spring_share = *v,
                "gas_capture" => s.gas_capture_velocity_mps = *v,
                "gas_floor_um" => s.gas_floor_gap_m = v * 1e-6,
                "capture_mm" => s.capture_gap_m = v * 1e-3,
                "capture_fraction" => s.capture_fraction_of_plan = *v,
                "floor_um" => s.floor_gap_m = v * 1e-6,
                "floor_margin" => s.floor_margin = *v,
                "switch_mm" => s.switch_gap_m = v * 1e-3,
                "gas_switch_mm" => s.gas_switch_gap_m = v * 1e-3,
                "near_v" => s.near.velocity_mps = *v,
                "obs_w" => s.observer.bandwidth_rad_s = *v,
                "obs_i" => s.observer.current_correction_per_s = *v,
                "self_sense_mm" => {
                    s.observer.self_sensing =
                        (*v > 0.0).then(|| camless_control::observer::SelfSensing {
                            gap_m: v * 1e-3,
                            ..Default::default()
                        })
                }
                "near_i" => s.near.current_a = *v,
                "far_i" => s.far.current_a = *v,
                "target" => s.learning_target_mps = *v,
                "gain" => s.learning_gain = *v,
                other => return Err(format!("unknown key {other}").into()),
            }
        }
    }
    let bench = Testbench::with_config(&scenario, choice, config)?;
    if poles {
        print_poles(&scenario, &config)?;
    }
    if curve > 0 {
        // The learning curve over the runs: which cycle the learning settles by, and where.
        let figures = camless_testbench::learning_curve(
            &bench,
            0..runs,
            curve,
            camless_testbench::Direction::Opening,
        )?;
        for c in &figures {
            let (v, t) = (&c.summary.contact_velocity_mps, &c.summary.transition_ms);
            let f = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:.3}"));
            println!(
                "cycle {:3}: contact mean {} p99 {} max {} | transition {} p99 {} | failures {}",
                c.cycle,
                f(v.mean),
                f(v.p99),
                f(v.max),
                f(t.mean),
                f(t.p99),
                c.summary.failures
            );
        }
        return Ok(());
    }
    if cycles > 0 {
        let mut session = bench.session(
            trace_run,
            camless_testbench::runner::DEFAULT_METHOD,
            camless_physics::Seat::Upper,
        )?;
        for k in 0..2 * cycles {
            // Only the transition asked for is traced (a trace observes, it changes nothing).
            let traced = trace_file.as_ref().filter(|_| trace_at == Some(k));
            let mut trace = camless_testbench::runner::TransitionTrace::default();
            let o = session.transition(traced.is_some().then_some(&mut trace));
            if let Some(path) = traced {
                write_trace(path, &trace)?;
            }
            println!(
                "{k:3} {:?}: v {} t {} {} err {:?} learned up {:.2} mWb low {:.2} mWb",
                o.direction,
                o.contact_velocity_mps
                    .map_or("-".into(), |v| format!("{v:.3}")),
                o.transition_ms.map_or("-".into(), |v| format!("{v:.3}")),
                o.failures.describe(),
                o.error_norm_m.map(|e| (e * 1e6).round()),
                session
                    .controller()
                    .learned_table()
                    .towards_upper
                    .flux_offset_wb
                    * 1e3,
                session
                    .controller()
                    .learned_table()
                    .towards_lower
                    .flux_offset_wb
                    * 1e3,
            );
        }
        return Ok(());
    }
    if let Some(path) = &trace_file {
        let (_, trace) = bench.run_traced(trace_run, &RunOptions::default())?;
        write_trace(path, &trace)?;
        let session = bench.session(
            trace_run,
            camless_testbench::runner::DEFAULT_METHOD,
            camless_physics::Seat::Upper,
        )?;
        if let Some(r) = session
            .controller()
            .planned_reference(camless_physics::Seat::Lower)
        {
            let mut out = String::from("t_ms,s_mm,v,i,u,flux\n");
            for (k, x) in r.samples().iter().enumerate() {
                out += &format!(
                    "{:.4},{:.5},{:.4},{:.4},{:.1},{:.5}\n",
                    k as f64 * r.dt_s * 1e3,
                    x.position_m * 1e3,
                    x.velocity_mps,
                    x.current_a,
                    x.voltage_v,
                    x.flux_wb
                );
            }
            std::fs::write(format!("{path}.ref.csv"), out)?;
            eprintln!(
                "plan: contact {:.3} m/s, transition {:.3} ms, release {:.3} ms (pre-charge {:.1} ms)",
                r.contact_velocity_mps,
                r.transition_s * 1e3,
                r.release_delay_s * 1e3,
                r.precharge_s * 1e3
            );
        }
    }
    let results = bench.run_many(0..runs, &RunOptions::default())?;
    if list {
        let nominal = scenario.model;
        for r in &results {
            let (pm, nm) = (&r.plant.mechanical, &nominal.mechanical);
            let (pg, ng) = (&r.plant.magnet, &nominal.magnet);
            let o = &r.outcome;
            println!(
                "run {:3}: m {:+5.1}% k {:+5.1}% k1 {:+5.1}% k2 {:+5.1}% Fmax {:+5.1}% r {:+5.1}% | v {} t {} {}",
                r.run,
                (pm.mass_kg / nm.mass_kg - 1.0) * 100.0,
                (pm.spring_n_per_m / nm.spring_n_per_m - 1.0) * 100.0,
                (pg.k1_h_m / ng.k1_h_m - 1.0) * 100.0,
                (pg.k2_m / ng.k2_m - 1.0) * 100.0,
                (pg.force_max_at_seat_n / ng.force_max_at_seat_n - 1.0) * 100.0,
                (pg.resistance_ohm / ng.resistance_ohm - 1.0) * 100.0,
                o.contact_velocity_mps.map_or("-".into(), |v| format!("{v:.3}")),
                o.transition_ms.map_or("-".into(), |v| format!("{v:.3}")),
                o.failures.describe(),
            );
        }
    }
    let s = Summary::of(&results);
    let c = &s.contact_velocity_mps;
    let t = &s.transition_ms;
    let f = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:.3}"));
    println!(
        "{sets:?}: contact mean {} max {} min {} p99 {} | transition {} max {} | failures {} {:?}",
        f(c.mean),
        f(c.max),
        f(c.min),
        f(c.p99),
        f(t.mean),
        f(t.max),
        s.failures,
        s.failures_by_kind
    );
    Ok(())
}

/// Writes one transition's trace as CSV (true and measured states, estimates, reference).
fn write_trace(
    path: &str,
    trace: &camless_testbench::runner::TransitionTrace,
) -> Result<(), Box<dyn std::error::Error>> {
    let mut out = String::from(
        "t_ms,z_mm,v,z_meas_mm,i_lower,u_lower,i_upper,u_upper,z_hat_mm,v_hat,i_hat,v_ref,i_ref\n",
    );
    for p in &trace.samples {
        let (e, r) = (
            p.estimate.unwrap_or_default(),
            p.reference.unwrap_or_default(),
        );
        out += &format!(
            "{:.4},{:.5},{:.4},{:.5},{:.4},{:.1},{:.4},{:.1},{:.5},{:.4},{:.4},{:.4},{:.4}\n",
            (p.time_s - trace.command_s) * 1e3,
            p.position_m * 1e3,
            p.velocity_mps,
            p.measured_position_m * 1e3,
            p.current_lower_a,
            p.voltage_lower_v,
            p.current_upper_a,
            p.voltage_upper_v,
            e.position_m * 1e3,
            e.velocity_mps,
            e.current_a,
            r.velocity_mps,
            r.current_a
        );
    }
    std::fs::write(path, out)?;
    Ok(())
}

/// The poles of the catching dynamics [s, v, flux] linearised where the opening plan crosses a
/// few gaps (a positive real part: unstable at a constant flux), the current's change with the
/// gap there (what self-sensing reads) and the near stage's gains.
fn print_poles(
    scenario: &Scenario,
    config: &camless_control::ControllerConfig,
) -> Result<(), Box<dyn std::error::Error>> {
    let ControllerKind::Lq(settings) = config.kind else {
        return Ok(());
    };
    let model = scenario.model;
    let to = camless_physics::Seat::Lower;
    let design =
        camless_control::LqDesign::new(&model, settings, config.sample_hz, config.command_delay_s)?;
    let dir = design.direction(to);
    let z0 = model.mechanical.half_travel_m;
    println!(
        "near gains: {:.0} V/m, {:.0} V/(m/s), {:.0} V/Wb",
        dir.near.k[0], dir.near.k[1], dir.near.k[2]
    );
    for gap_mm in [2.0, 1.0, 0.5, 0.25, 0.1, 0.05, 0.02] {
        let gap = gap_mm * 1e-3;
        let r = dir.reference.at_position(z0 - gap);
        let op = camless_control::lq::OperatingPoint {
            gap_m: gap,
            current_a: r.current_a,
            velocity_mps: r.velocity_mps,
        };
        let (a, _) = camless_control::lq::linearise(&model, to, &op);
        let mut eig = a.complex_eigenvalues().as_slice().to_vec();
        eig.sort_by(|x, y| x.re.total_cmp(&y.re));
        let eig: Vec<String> = eig
            .iter()
            .map(|c| format!("{:.0}{:+.0}i", c.re, c.im))
            .collect();
        // What self-sensing reads: the current's change with the gap at the plan's flux.
        let current =
            |g: f64| camless_control::observer::current_of_flux(&model.magnet, g, r.flux_wb);
        let h = 0.5e-6;
        let slope_a_per_m = (current(gap + h) - current(gap - h)) / (2.0 * h);
        println!(
            "gap {gap_mm:5.2} mm: current {:.3} A, speed {:.3} m/s, poles [1/s] {}; current per gap {:.1} mA/um ({:.1} um per {:.0} mA)",
            r.current_a,
            r.velocity_mps,
            eig.join(" "),
            slope_a_per_m * 1e-3,
            scenario.sensors.current.noise_rms / slope_a_per_m * 1e6,
            scenario.sensors.current.noise_rms * 1e3,
        );
    }
    Ok(())
}
