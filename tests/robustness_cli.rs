//! `camless valve robustness` as a user runs it: the JSON array of the grid and the table, and
//! the message and exit code of a bad flag (never a panic).

#![allow(clippy::unwrap_used)]

mod common;
use common::*;

#[test]
fn robustness_json_has_every_grid_point() {
    let v = json(&ok(&[
        "valve",
        "robustness",
        "--controller",
        "lq",
        "--runs",
        "2",
        "--json",
    ]));
    let rows = v.as_array().unwrap_or_else(|| panic!("not an array: {v}"));
    let names: Vec<&str> = rows.iter().map(|r| r["point"].as_str().unwrap()).collect();
    // The grid's own points, in order (crates/testbench/tests/robustness.rs pins their names).
    let grid = camless_testbench::grid(&camless_testbench::Scenario::paper());
    let expected: Vec<&str> = grid.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(expected.len(), 20);
    assert_eq!(names, expected);
    for r in rows {
        for key in [
            "point",
            "valid",
            "failures",
            "contact_velocity_mps",
            "transition_ms",
        ] {
            assert!(r.get(key).is_some(), "missing {key:?} in {r}");
        }
        for key in ["mean", "max", "p99"] {
            assert!(r["contact_velocity_mps"].get(key).is_some(), "{r}");
        }
        for key in ["mean", "max"] {
            assert!(r["transition_ms"].get(key).is_some(), "{r}");
        }
        assert_eq!(r["valid"], true, "{r}");
        assert_eq!(r["runs"], 2, "{r}");
        let failures = r["failures"].as_u64().unwrap();
        assert!(failures <= 2, "{r}");
        assert_eq!(r["holds"], failures == 0, "{r}");
    }
    assert_eq!(rows[0]["point"], "nominal");
    assert!(rows[0]["contact_velocity_mps"]["mean"].as_f64().is_some());
}

#[test]
fn robustness_table_names_the_points_and_the_gas_note() {
    let out = ok(&[
        "valve",
        "robustness",
        "--controller",
        "open-loop",
        "--runs",
        "1",
        "--direction",
        "closing",
    ]);
    for text in [
        "robustness grid, closing transition, controller open-loop, 1 runs per point",
        "grid point",
        "failures",
        "v mean [m/s]",
        "v max [m/s]",
        "t mean [ms]",
        "holds",
        "mass -15%",
        "gas 300 N *",
        "opening transitions only",
    ] {
        assert!(out.contains(text), "{text:?} missing from\n{out}");
    }
}

#[test]
fn bad_robustness_flags_are_usage_errors() {
    let err = fails(
        &["valve", "robustness", "--controller", "lq", "--runs", "0"],
        2,
    );
    assert!(err.contains("--runs") && err.contains("got 0"), "{err}");
    let err = fails(&["valve", "robustness", "--controller", "pid"], 2);
    assert!(err.contains("pid"), "{err}");
    let err = fails(&["valve", "robustness"], 2);
    assert!(err.contains("--controller"), "{err}");
}
