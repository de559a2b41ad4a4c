//! The `camless` binary as a user runs it: each command's output, its files, and the messages and
//! exit codes of bad input (which must never be a panic).

#![allow(clippy::unwrap_used)]

mod common;
use common::*;

use camless_physics::ActuatorParams;
use std::path::{Path, PathBuf};

/// The nominal file with `from` replaced by `to`, written into `dir`.
fn edited_params(dir: &Path, from: &str, to: &str) -> PathBuf {
    let text = std::fs::read_to_string(repo_file("deploy/config/actuator.toml")).unwrap();
    assert!(text.contains(from), "{from:?} not in the nominal file");
    let path = dir.join("edited.toml");
    std::fs::write(&path, text.replacen(from, to, 1)).unwrap();
    path
}

#[test]
fn release_zero_voltage_json_has_the_papers_figures() {
    let v = json(&ok(&[
        "valve",
        "release",
        "--strategy",
        "zero-voltage",
        "--json",
    ]));
    has_keys(
        &v,
        &[
            "release_delay_ms",
            "current_at_motion_a",
            "transition_ms",
            "ideal_transition_ms",
            "drag_ms",
            "peak_current_after_motion_a",
        ],
    );
    assert_eq!(v["strategy"], "zero-voltage");
    assert!(v["pulse_ms"].is_null());
}

#[test]
fn release_reverse_pulse_plots_four_panels_with_markers() {
    let dir = tempfile::tempdir().unwrap();
    let plot = dir.path().join("release.svg");
    let out = ok(&[
        "valve",
        "release",
        "--strategy",
        "reverse-pulse",
        "--plot",
        plot.to_str().unwrap(),
    ]);
    for row in ["release delay", "pulse length", "magnetic drag", "figure:"] {
        assert!(out.contains(row), "{row:?} missing from\n{out}");
    }
    assert_svg(
        &plot,
        &[
            "position [mm]",
            "velocity [m/s]",
            "current [A]",
            "voltage [V]",
            "time [ms]",
            "release command",
            "motion start",
        ],
    );
}

#[test]
fn release_with_pwm_runs() {
    let v = json(&ok(&[
        "valve",
        "release",
        "--strategy",
        "reverse-pulse",
        "--pwm",
        "--json",
    ]));
    assert!(v["pulse_ms"].as_f64().unwrap() > 0.0);
}

#[test]
fn free_oscillation_json_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let plot = dir.path().join("free.svg");
    let v = json(&ok(&[
        "valve",
        "free",
        "--amplitude-mm",
        "1",
        "--duration-ms",
        "8",
        "--json",
        "--plot",
        plot.to_str().unwrap(),
    ]));
    has_keys(
        &v,
        &[
            "amplitude_mm",
            "frequency_hz",
            "natural_frequency_hz",
            "peaks_mm",
        ],
    );
    assert!(v["frequency_hz"].as_f64().unwrap() > 100.0);
    assert_svg(&plot, &["position [mm]", "velocity [m/s]"]);
}

#[test]
fn free_oscillation_accepts_a_negative_amplitude() {
    ok(&[
        "valve",
        "free",
        "--amplitude-mm",
        "-2",
        "--duration-ms",
        "2",
    ]);
}

#[test]
fn catch_json_and_saturation_comparison_plot() {
    let dir = tempfile::tempdir().unwrap();
    let plot = dir.path().join("catch.svg");
    let v = json(&ok(&[
        "valve",
        "catch",
        "--tau1-ms",
        "1.5",
        "--tau2-ms",
        "3.5",
        "--duty",
        "1",
        "--duration-ms",
        "5",
        "--compare-saturation",
        "--json",
        "--plot",
        plot.to_str().unwrap(),
    ]));
    has_keys(
        &v,
        &[
            "tau1_ms",
            "contact_velocity_mps",
            "transition_ms",
            "caught",
            "peak_catch_current_a",
            "without_saturation",
        ],
    );
    assert_eq!(v["saturation"], true);
    has_keys(&v["without_saturation"], &["contact_velocity_mps"]);
    assert_svg(&plot, &["full model", "without saturation", "tau1"]);
}

#[test]
fn catch_without_saturation_prints_a_table() {
    let out = ok(&["valve", "catch", "--no-saturation", "--duration-ms", "5"]);
    assert!(
        out.contains("without saturation") && out.contains("contact velocity"),
        "{out}"
    );
}

#[test]
fn params_show_prints_the_nominal_set_which_parses_back() {
    let text = ok(&["params", "show"]);
    assert_eq!(
        ActuatorParams::from_toml_str(&text).unwrap(),
        ActuatorParams::default()
    );
}

#[test]
fn deploy_config_is_exactly_the_nominal_set() {
    let text = std::fs::read_to_string(repo_file("deploy/config/actuator.toml")).unwrap();
    assert_eq!(
        ActuatorParams::from_toml_str(&text).unwrap(),
        ActuatorParams::default()
    );
    let out = ok(&[
        "params",
        "check",
        repo_file("deploy/config/actuator.toml").to_str().unwrap(),
    ]);
    assert!(out.contains("OK"), "{out}");
}

#[test]
fn global_params_file_is_used() {
    let dir = tempfile::tempdir().unwrap();
    let file = edited_params(dir.path(), "resistance_ohm = 5.0", "resistance_ohm = 4.5");
    let text = ok(&["--params", file.to_str().unwrap(), "params", "show"]);
    let p = ActuatorParams::from_toml_str(&text).unwrap();
    assert_eq!(p.magnet.resistance_ohm, 4.5);
    // After the subcommand too (a global flag).
    ok(&[
        "valve",
        "free",
        "--amplitude-mm",
        "1",
        "--duration-ms",
        "1",
        "--params",
        file.to_str().unwrap(),
    ]);
}

#[test]
fn unknown_strategy_is_a_usage_error() {
    let err = fails(&["valve", "release", "--strategy", "gentle"], 2);
    assert!(
        err.contains("gentle") && err.contains("--strategy"),
        "{err}"
    );
    assert!(
        err.contains("zero-voltage"),
        "lists the allowed values: {err}"
    );
}

#[test]
fn amplitude_beyond_the_half_travel_is_refused() {
    for a in ["5", "-4", "0"] {
        let err = fails(
            &["valve", "free", "--amplitude-mm", a, "--duration-ms", "1"],
            2,
        );
        assert!(
            err.contains("--amplitude-mm") && err.contains(&format!("got {a}")),
            "{err}"
        );
        assert!(err.contains("4 mm"), "names the range: {err}");
    }
}

#[test]
fn bad_catch_flags_are_refused() {
    let err = fails(&["valve", "catch", "--duty", "1.5"], 2);
    assert!(err.contains("--duty") && err.contains("1.5"), "{err}");
    let err = fails(&["valve", "catch", "--tau1-ms", "3", "--tau2-ms", "2"], 2);
    assert!(err.contains("--tau2-ms") && err.contains("got 2"), "{err}");
    fails(
        &["valve", "catch", "--no-saturation", "--compare-saturation"],
        2,
    );
}

#[test]
fn plot_must_be_svg() {
    let err = fails(
        &[
            "valve",
            "release",
            "--strategy",
            "zero-voltage",
            "--plot",
            "x.png",
        ],
        2,
    );
    assert!(err.contains("x.png") && err.contains(".svg"), "{err}");
}

#[test]
fn unwritable_plot_path_is_a_runtime_error() {
    let err = fails(
        &[
            "valve",
            "free",
            "--amplitude-mm",
            "1",
            "--duration-ms",
            "1",
            "--plot",
            "/nonexistent-dir/f.svg",
        ],
        1,
    );
    assert!(err.contains("/nonexistent-dir/f.svg"), "{err}");
}

#[test]
fn missing_params_file_is_named() {
    let err = fails(
        &["--params", "/nonexistent/actuator.toml", "params", "show"],
        1,
    );
    assert!(err.contains("/nonexistent/actuator.toml"), "{err}");
    let err = fails(&["params", "check", "/nonexistent/actuator.toml"], 1);
    assert!(err.contains("/nonexistent/actuator.toml"), "{err}");
}

#[test]
fn unknown_field_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let file = edited_params(
        dir.path(),
        "mass_kg = 0.27",
        "mass_kg = 0.27\nmass_lb = 0.6",
    );
    let path = file.to_str().unwrap();
    let err = fails(
        &[
            "--params",
            path,
            "valve",
            "release",
            "--strategy",
            "zero-voltage",
        ],
        1,
    );
    assert!(
        err.contains("mass_lb") && err.contains("unknown field"),
        "{err}"
    );
    assert!(err.contains(path), "prefixed with the file: {err}");
    let err = fails(&["params", "check", path], 1);
    assert!(err.contains("mass_lb"), "{err}");
}

#[test]
fn out_of_range_value_is_named_with_its_range() {
    let dir = tempfile::tempdir().unwrap();
    let file = edited_params(dir.path(), "mass_kg = 0.27", "mass_kg = -1");
    let path = file.to_str().unwrap();
    let err = fails(
        &["--params", path, "valve", "free", "--amplitude-mm", "1"],
        1,
    );
    assert!(
        err.contains("mechanical.mass_kg") && err.contains("-1"),
        "{err}"
    );
    assert!(err.contains("0.001"), "names the allowed range: {err}");
    assert!(err.contains(path), "prefixed with the file: {err}");
}

#[test]
fn identify_is_wired() {
    ok(&["identify", "--help"]);
}

#[test]
fn report_writes_every_figure_and_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("out");
    let out = ok(&["report", "--out", out_dir.to_str().unwrap()]);
    for name in [
        "fig04_force_large_gaps.svg",
        "fig05_force_small_gaps.svg",
        "fig06_free_oscillation_large.svg",
        "fig07_free_oscillation_small.svg",
        "fig08_catch_saturation.svg",
        "fig10_release_zero_voltage.svg",
        "fig11_first_oscillation.svg",
        "fig12_release_reverse_pulse.svg",
    ] {
        let path = out_dir.join(name);
        assert!(
            std::fs::metadata(&path).unwrap().len() > 1000,
            "{name} is empty"
        );
        assert!(out.contains(name), "{name} not listed:\n{out}");
    }
    assert_svg(
        &out_dir.join("fig04_force_large_gaps.svg"),
        &["coil current [A]", "magnetic force [N]"],
    );
    let summary = json(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap());
    has_keys(
        &summary,
        &[
            "params",
            "release_zero_voltage",
            "release_reverse_pulse",
            "free_oscillation",
            "catch_full_model",
            "catch_without_saturation",
            "checks",
            "figures",
        ],
    );
    has_keys(&summary["release_zero_voltage"], &["release_delay_ms"]);
    let checks = summary["checks"].as_array().unwrap();
    assert!(checks.iter().any(|c| c["id"] == "P5"), "{checks:?}");
    for row in ["release delay, V = 0", "about 34 ms", "P5", "P8"] {
        assert!(out.contains(row), "{row:?} missing:\n{out}");
    }
}
