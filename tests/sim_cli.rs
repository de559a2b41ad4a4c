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
}

#[test]
fn sim_table_and_events_csv() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("events.csv");
    let csv_s = csv.to_str().unwrap();
    let o = camless(&[
        "sim", "--rpm", "1500", "--load", "0.2", "--cycles", "1", "--events", csv_s,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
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
    let o = camless(&[
        "sim", "--rpm", "1500", "--load", "0.6", "--cycles", "2", "--plot", lift_s,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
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
