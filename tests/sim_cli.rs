//! `camless sim` as a user runs it: JSON with one entry per valve, CSV of every transition, and
//! the messages and exit codes of bad input (never a panic).

#![allow(clippy::unwrap_used)]

mod common;
use common::*;

#[test]
fn sim_json_has_an_entry_per_valve_of_the_i4() {
    let o = camless(&[
        "sim", "--rpm", "1500", "--load", "0.6", "--cycles", "2", "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Not a terminal: no progress on stderr.
    assert!(
        o.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let valves = v["valves"].as_array().unwrap();
    assert_eq!(valves.len(), 16);
    for (k, valve) in valves.iter().enumerate() {
        assert_eq!(valve["index"], k);
        assert_eq!(valve["events"], 2);
        assert!(valve["contact_velocity_mean_mps"].is_number());
        assert!(valve["timing_error_p99_deg"].is_number());
    }
    assert_eq!(v["total"]["transitions"], 64);
    assert_eq!(v["valve_count"], 16);
    // The default controller is the learning one (docs/sim.md).
    assert_eq!(v["controller"], "lq-learn", "{}", v["controller"]);
}

#[test]
fn sim_table_and_events_csv() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("events.csv");
    let csv_s = csv.to_str().unwrap();
    let out = ok(&[
        "sim", "--rpm", "1500", "--load", "0.2", "--cycles", "1", "--events", csv_s,
    ]);
    assert!(out.contains("c1.in1"), "{out}");
    assert!(out.contains("engine "), "{out}");
    assert!(out.contains("deactivated"), "{out}");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert!(lines
        .next()
        .unwrap()
        .starts_with("valve_index,valve,cycle,kind,target_deg"));
    // Cylinders 2 and 3 are off at load 0.2: 8 valves, one event, two transitions each.
    assert_eq!(lines.count(), 16);
}

#[test]
fn bad_flags_exit_2_naming_the_flag() {
    let err = fails(&["sim", "--rpm", "0", "--load", "0.6"], 2);
    assert!(err.contains("--rpm"), "{err}");
    let err = fails(&["sim", "--rpm", "99999", "--load", "0.6"], 2);
    assert!(
        err.contains("--rpm") && err.contains("speed range"),
        "{err}"
    );
    let err = fails(&["sim", "--rpm", "1500", "--load", "1.5"], 2);
    assert!(err.contains("--load"), "{err}");
    let err = fails(
        &["sim", "--rpm", "1500", "--load", "0.5", "--cycles", "0"],
        2,
    );
    assert!(err.contains("--cycles"), "{err}");
}

#[test]
fn bad_files_exit_1_with_the_path() {
    let err = fails(
        &[
            "sim",
            "--rpm",
            "1500",
            "--load",
            "0.6",
            "--engine",
            "/nonexistent/e.toml",
        ],
        1,
    );
    assert!(err.contains("/nonexistent/e.toml"), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "cylinders = \"four\"\n").unwrap();
    let bad_s = bad.to_str().unwrap();
    let err = fails(
        &["sim", "--rpm", "1500", "--load", "0.6", "--engine", bad_s],
        1,
    );
    assert!(err.contains(bad_s), "{err}");
    let err = fails(
        &[
            "sim",
            "--rpm",
            "1500",
            "--load",
            "0.6",
            "--scenario",
            "/nonexistent/s.toml",
        ],
        1,
    );
    assert!(err.contains("/nonexistent/s.toml"), "{err}");
}

#[test]
fn sim_plot_writes_the_lift_diagram_and_the_contact_histogram() {
    let dir = tempfile::tempdir().unwrap();
    let lift = dir.path().join("lift.svg");
    let lift_s = lift.to_str().unwrap();
    let out = ok(&[
        "sim", "--rpm", "1500", "--load", "0.6", "--cycles", "2", "--plot", lift_s,
    ]);
    assert!(out.contains("lift-contact.svg"), "{out}");
    let svg = std::fs::read_to_string(&lift).unwrap();
    assert!(
        svg.starts_with("<svg") || svg.contains("<svg"),
        "not an SVG"
    );
    for label in [
        "crank angle",
        "lift [mm]",
        "cylinder 1",
        "cylinder 4",
        "c1.in1",
        "c4.ex2",
        "dashed: target open, close",
    ] {
        assert!(svg.contains(label), "lift diagram lacks {label:?}");
    }
    let contact = std::fs::read_to_string(dir.path().join("lift-contact.svg")).unwrap();
    for label in [
        "contact velocity",
        "contact velocity [m/s]",
        "landed transitions per bin",
        "intake",
        "exhaust",
    ] {
        assert!(contact.contains(label), "histogram lacks {label:?}");
    }
}

#[test]
fn sim_plot_must_be_svg() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("x.png");
    let err = fails(
        &[
            "sim",
            "--rpm",
            "1500",
            "--load",
            "0.6",
            "--plot",
            png.to_str().unwrap(),
        ],
        2,
    );
    assert!(err.contains("--plot") && err.contains(".svg"), "{err}");
    assert!(!png.exists());
    let err = fails(
        &[
            "sim",
            "--rpm",
            "1500",
            "--load",
            "0.6",
            "--plot",
            "/nonexistent/dir/lift.svg",
        ],
        1,
    );
    assert!(err.contains("/nonexistent/dir"), "{err}");
}

/// Cells of the sweep table's row for `rpm` (first cell the speed).
fn sweep_row(out: &str, rpm: &str) -> Vec<String> {
    out.lines()
        .map(|l| l.split_whitespace().map(String::from).collect::<Vec<_>>())
        .find(|cells| cells.first().map(String::as_str) == Some(rpm))
        .unwrap_or_else(|| panic!("no row for {rpm} rpm in\n{out}"))
}

#[test]
fn rpm_sweep_table_says_where_events_become_infeasible_with_events_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let svg = dir.path().join("sweep.svg");
    let csv = dir.path().join("sweep.csv");
    let o = camless(&[
        "sim",
        "--rpm-sweep",
        "1500:4500:3000",
        "--load",
        "0.6",
        "--cycles",
        "2",
        "--seed",
        "1",
        "--plot",
        svg.to_str().unwrap(),
        "--events",
        csv.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Not a terminal: no progress on stderr.
    assert!(o.stderr.is_empty(), "{}", stderr(&o));
    let out = stdout(&o);
    // Columns: rpm events infeasible (in/ex) degraded skipped limited clearance landed/trans ...
    let low = sweep_row(&out, "1500");
    let high = sweep_row(&out, "4500");
    assert_eq!(low[1], "32", "{out}");
    assert_eq!(low[2], "0", "{out}");
    assert!(high[2].parse::<u64>().unwrap() > 0, "{out}");
    assert_eq!(high[2], high[4], "every infeasible event degraded: {out}");
    assert!(
        out.contains("events first become infeasible at 4500 rpm (none at 1500 rpm)"),
        "{out}"
    );
    for text in [
        "opening + T + r + dwell",
        "7.90 ms intake and 10.61 ms exhaust",
        "an exhaust opening 6.31 ms against the 185 N of blowdown at the base EVO",
        "intake  hold_tdc_edge",
        "exhaust hold_bdc_edge",
    ] {
        assert!(out.contains(text), "lacks {text:?}: {out}");
    }
    assert!(out.contains("figure written to"), "{out}");

    assert_svg(
        &svg,
        &[
            "engine speed [rpm]",
            "share of events [%]",
            "infeasible events",
            "failed transitions",
            "contact velocity [m/s]",
            "timing error |err| p99 [deg]",
            "energy per event [J]",
            "cylinder load",
            "lowest cylinder load planned",
            "first infeasible events (4500 rpm)",
        ],
    );

    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert!(lines
        .next()
        .unwrap()
        .starts_with("rpm,valve_index,valve,cycle,kind,target_deg"));
    let rpms: Vec<&str> = lines.map(|l| l.split(',').next().unwrap()).collect();
    // 16 valves, 2 cycles, 2 transitions each, per speed, speeds in order.
    assert_eq!(rpms.len(), 128);
    assert!(rpms[..64].iter().all(|r| *r == "1500"));
    assert!(rpms[64..].iter().all(|r| *r == "4500"));
}

#[test]
fn rpm_sweep_json_has_one_report_per_speed_ascending() {
    let o = camless(&[
        "sim",
        "--rpm-sweep",
        "1500:6000:2250",
        "--load",
        "0.6",
        "--cycles",
        "2",
        "--seed",
        "1",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(o.stderr.is_empty(), "{}", stderr(&o));
    let v = json(&stdout(&o));
    has_keys(&v, &["sweep", "first_infeasible_rpm", "degradation_rule"]);
    let sweep = v["sweep"].as_array().unwrap();
    let rpms: Vec<f64> = sweep.iter().map(|r| r["rpm"].as_f64().unwrap()).collect();
    assert_eq!(rpms, [1500.0, 3750.0, 6000.0]);
    let infeasible: Vec<u64> = sweep
        .iter()
        .map(|r| r["total"]["infeasible"].as_u64().unwrap())
        .collect();
    assert_eq!(infeasible[0], 0);
    assert!(infeasible[1] > 0 && infeasible[2] > 0, "{infeasible:?}");
    assert_eq!(v["first_infeasible_rpm"], 3750.0);
    assert_eq!(v["degradation_rule"]["intake"], "hold_tdc_edge");
    assert_eq!(v["degradation_rule"]["exhaust"], "hold_bdc_edge");
    for r in sweep {
        assert_eq!(r["valves"].as_array().unwrap().len(), 16);
        assert_eq!(r["cycles"], 2);
        assert_eq!(r["load"], 0.6);
    }
    // Each entry is the report `--rpm` prints at that speed.
    let one = camless(&[
        "sim", "--rpm", "1500", "--load", "0.6", "--cycles", "2", "--seed", "1", "--json",
    ]);
    assert!(one.status.success(), "{}", stderr(&one));
    assert_eq!(sweep[0], json(&stdout(&one)));
}

#[test]
fn rpm_sweep_with_no_infeasible_event_says_so() {
    let out = ok(&[
        "sim",
        "--rpm-sweep",
        "1500:1500:100",
        "--load",
        "0.6",
        "--cycles",
        "1",
    ]);
    assert_eq!(sweep_row(&out, "1500")[2], "0", "{out}");
    assert!(out.contains("no infeasible events in the sweep"), "{out}");
}

#[test]
fn bad_rpm_sweeps_exit_2_naming_the_flag_and_the_value() {
    for (value, expected) in [
        ("1000:6000", "FROM:TO:STEP"),
        ("1000:6000:", "FROM:TO:STEP"),
        ("1000:2000:500:5", "FROM:TO:STEP"),
        ("1000:6000:0", "0 < STEP"),
        ("1000:6000:-500", "0 < STEP"),
        ("6000:1000:500", "FROM <= TO"),
        ("1000:abc:500", "not a finite number"),
        ("x:6000:500", "not a finite number"),
        ("1000:inf:500", "not a finite number"),
        ("500:6000:500", "speed range"),
        ("1000:9000:500", "speed range"),
        ("-1000:6000:500", "speed range"),
        ("1000:6000:1", "at most 200 speeds"),
    ] {
        let err = fails(&["sim", "--rpm-sweep", value, "--load", "0.6"], 2);
        assert!(
            err.contains("--rpm-sweep") && err.contains(value) && err.contains(expected),
            "{value}: {err}"
        );
    }
}

#[test]
fn rpm_and_rpm_sweep_exclude_each_other_and_one_is_required() {
    let err = fails(
        &[
            "sim",
            "--rpm",
            "1500",
            "--rpm-sweep",
            "1000:2000:500",
            "--load",
            "0.6",
        ],
        2,
    );
    assert!(
        err.contains("--rpm ") && err.contains("--rpm-sweep") && err.contains("cannot be used"),
        "{err}"
    );
    let err = fails(&["sim", "--load", "0.6"], 2);
    assert!(
        err.contains("--rpm") && err.contains("--rpm-sweep"),
        "{err}"
    );
}

#[test]
fn a_speed_profile_drives_the_crank_and_the_plans() {
    let dir = tempfile::tempdir().unwrap();
    let profile = dir.path().join("ramp.csv");
    std::fs::write(
        &profile,
        "# a ramp from 1500 to 3000 rpm over the first second\ntime_s,rpm\n0,1500\n1.0,3000\n",
    )
    .unwrap();
    let events = dir.path().join("events.csv");
    let out = ok(&[
        "sim",
        "--speed-profile",
        profile.to_str().unwrap(),
        "--load",
        "0.6",
        "--cycles",
        "12",
        "--json",
        "--events",
        events.to_str().unwrap(),
    ]);
    let report = json(&out);
    assert_eq!(report["speed"], "table of 2 points, 1500 to 3000 rpm");
    let rpm = report["rpm"].as_f64().unwrap();
    // 12 cycles from 1500 rpm up the ramp: the mean lies between the ends, and the run is
    // shorter than 12 cycles at 1500 rpm (0.96 s).
    assert!((1500.0..3000.0).contains(&rpm) && rpm > 1600.0, "{rpm}");
    let duration = report["duration_s"].as_f64().unwrap();
    assert!(duration < 0.95, "{duration}");
    assert_eq!(report["total"]["transitions"], 16 * 12 * 2);
    // The intake valves keep their timing on the accelerating crank.
    let csv = std::fs::read_to_string(&events).unwrap();
    let mut intake_errors = Vec::new();
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f[1].contains(".in") {
            if let Ok(e) = f[10].parse::<f64>() {
                intake_errors.push(e.abs());
            }
        }
    }
    assert_eq!(intake_errors.len(), 8 * 12 * 2);
    assert!(intake_errors.iter().all(|e| *e < 5.0), "{intake_errors:?}");

    // A profile file with `text` is refused (exit 1); the error.
    let bad = dir.path().join("bad.csv");
    let refused = |text: &str| {
        std::fs::write(&bad, text).unwrap();
        let path = bad.to_str().unwrap();
        fails(&["sim", "--speed-profile", path, "--load", "0.6"], 1)
    };
    let err = refused("time_s,rpm\n0,1500\n1.0,fast\n");
    assert!(
        err.contains("bad.csv") && err.contains("line 3") && err.contains("fast"),
        "{err}"
    );
    let err = refused("0,1500\n1.0,9000\n");
    assert!(err.contains("9000") && err.contains("max_rpm"), "{err}");
    let err = fails(
        &[
            "sim",
            "--rpm",
            "1500",
            "--speed-profile",
            profile.to_str().unwrap(),
            "--load",
            "0.6",
        ],
        2,
    );
    assert!(
        err.contains("--speed-profile") || err.contains("--rpm"),
        "{err}"
    );
}

/// The scheduler's valve timing is the nominal actuator's: a simulation of another actuator
/// (`--params`) says so on stderr, and its output is made all the same.
#[test]
fn a_params_actuator_is_told_the_scheduler_plans_with_the_nominal_timing() {
    let params = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/config/actuator.toml");
    let o = camless(&[
        "--params", params, "sim", "--rpm", "1500", "--load", "0.6", "--cycles", "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("nominal actuator's valve timing") && err.contains("actuator.toml"),
        "{err}"
    );
    assert!(stdout(&o).contains("engine "), "{}", stdout(&o));
    let plain = camless(&["sim", "--rpm", "1500", "--load", "0.6", "--cycles", "1"]);
    assert!(plain.stderr.is_empty(), "{}", stderr(&plain));
    // An engine file with its own [valve_timing] is planned with that: no note.
    let dir = tempfile::tempdir().unwrap();
    let engine = dir.path().join("i4-timed.toml");
    let i4 = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/deploy/config/i4.toml"
    ))
    .unwrap();
    std::fs::write(
        &engine,
        format!(
            "{i4}\n[valve_timing]\ntransition_ms = 3.6\nrelease_delay_ms = 0.2\n\
             exhaust_opening_ms = 3.85\nexhaust_opening_us_per_n = 13.3\nmax_blowdown_n = 285.0\n"
        ),
    )
    .unwrap();
    let timed = camless(&[
        "--params",
        params,
        "sim",
        "--engine",
        engine.to_str().unwrap(),
        "--rpm",
        "1500",
        "--load",
        "0.6",
        "--cycles",
        "1",
    ]);
    assert!(timed.status.success(), "{}", stderr(&timed));
    assert!(timed.stderr.is_empty(), "{}", stderr(&timed));
}

/// Where the scheduler limits the load, the engine line says how far.
#[test]
fn the_engine_line_says_how_far_the_load_was_limited() {
    let o = camless(&["sim", "--rpm", "4000", "--load", "1", "--cycles", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(
        out.contains("16 at a limited load (cylinder load down to 0.84"),
        "{out}"
    );
    let o = camless(&["sim", "--rpm", "1500", "--load", "1", "--cycles", "1"]);
    let out = stdout(&o);
    assert!(
        out.contains("0 at a limited load, 0 clearance flags") && !out.contains("down to"),
        "{out}"
    );
}
