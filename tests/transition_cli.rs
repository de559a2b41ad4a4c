//! `camless valve transition|sweep|learn` as a user runs them: JSON keys, tables, figures, CSV,
//! and the messages and exit codes of bad input (never a panic).

#![allow(clippy::unwrap_used)]

mod common;
use common::*;

const STAT_KEYS: [&str; 6] = ["mean", "std", "max", "min", "p99", "failures"];

#[test]
fn transition_json_has_the_table_figures() {
    let v = json(&ok(&[
        "valve",
        "transition",
        "--controller",
        "open-loop",
        "--tau1-ms",
        "1.0",
        "--runs",
        "4",
        "--seed",
        "1",
        "--json",
    ]));
    has_keys(
        &v,
        &[
            "contact_velocity_mps",
            "transition_ms",
            "release_delay_ms",
            "energy_j",
            "failures",
            "failures_by_kind",
            "runs",
        ],
    );
    has_keys(&v["contact_velocity_mps"], &STAT_KEYS);
    has_keys(&v["transition_ms"], &STAT_KEYS);
    has_keys(
        &v["failures_by_kind"],
        &["no_catch", "bounce", "late", "not_held"],
    );
    assert_eq!(v["runs"], 4);
    assert_eq!(v["seed"], 1);
    assert_eq!(v["failures"], 0, "{v}");
    let mean = v["contact_velocity_mps"]["mean"].as_f64().unwrap();
    assert!(mean > 0.1 && mean < 2.0, "{v}");
    let t = &v["transition_ms"];
    assert!(t["min"].as_f64().unwrap() <= t["mean"].as_f64().unwrap());
    assert!(t["mean"].as_f64().unwrap() <= t["max"].as_f64().unwrap());
}

#[test]
fn the_same_seed_gives_the_same_figures() {
    let args = |seed: &'static str| {
        vec![
            "valve",
            "transition",
            "--controller",
            "open-loop",
            "--tau1-ms",
            "1.0",
            "--runs",
            "3",
            "--seed",
            seed,
            "--json",
        ]
    };
    assert_eq!(ok(&args("5")), ok(&args("5")));
    assert_ne!(ok(&args("5")), ok(&args("6")));
}

#[test]
fn transition_table_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let plot = dir.path().join("run.svg");
    let out = ok(&[
        "valve",
        "transition",
        "--controller",
        "open-loop",
        "--tau1-ms",
        "1.0",
        "--runs",
        "3",
        "--plot",
        plot.to_str().unwrap(),
    ]);
    for row in [
        "mean",
        "sigma",
        "p99",
        "contact velocity [m/s]",
        "transition [ms]",
        "energy [J]",
        "release delay [ms]",
        "failures: 0 of 3 runs",
        "scenario paper",
        "figures:",
    ] {
        assert!(out.contains(row), "{row:?} missing from\n{out}");
    }
    assert_svg(
        &plot,
        &[
            "position [mm]",
            "velocity [m/s]",
            "current [A]",
            "voltage [V]",
            "measured",
            "motion start",
            "contact",
        ],
    );
    assert_svg(
        &dir.path().join("run-scatter.svg"),
        &["transition time [ms]", "contact velocity [m/s]"],
    );
}

#[test]
fn lq_runs_and_draws_its_estimates() {
    let dir = tempfile::tempdir().unwrap();
    let plot = dir.path().join("lq.svg");
    let v = json(&ok(&[
        "valve",
        "transition",
        "--controller",
        "lq",
        "--runs",
        "2",
        "--json",
        "--plot",
        plot.to_str().unwrap(),
    ]));
    assert_eq!(v["controller"], "lq");
    assert_eq!(v["runs"], 2);
    assert_svg(&plot, &["observer estimate", "desired"]);
}

#[test]
fn closing_and_warm_up_and_a_scenario_file() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("gas.toml");
    std::fs::write(&file, "name = \"exhaust\"\n[gas]\nforce_n = 100.0\n").unwrap();
    let v = json(&ok(&[
        "valve",
        "transition",
        "--controller",
        "open-loop",
        "--tau1-ms",
        "1.0",
        "--runs",
        "2",
        "--direction",
        "closing",
        "--warmup",
        "1",
        "--scenario",
        file.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(v["direction"], "closing");
    assert_eq!(v["scenario"], "exhaust");
    assert_eq!(v["warmup_cycles"], 1);
    ok(&[
        "valve",
        "transition",
        "--controller",
        "open-loop",
        "--runs",
        "1",
        "--scenario",
        repo_file("deploy/scenarios/paper.toml").to_str().unwrap(),
    ]);
}

#[test]
fn bad_scenario_files_are_named_with_field_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bad.toml");
    let path = file.to_str().unwrap();
    let args = [
        "valve",
        "transition",
        "--controller",
        "open-loop",
        "--runs",
        "1",
        "--scenario",
        path,
    ];
    std::fs::write(&file, "[spread]\nmass_pct = 50.0\n").unwrap();
    let err = fails(&args, 1);
    assert!(
        err.contains(path) && err.contains("spread.mass_pct"),
        "{err}"
    );
    assert!(err.contains("got 50") && err.contains("0..=30"), "{err}");
    std::fs::write(&file, "[sensors.position]\nnoise = 1e-6\n").unwrap();
    let err = fails(&args, 1);
    assert!(
        err.contains("unknown field") && err.contains("noise"),
        "{err}"
    );
    let err = fails(
        &[
            "valve",
            "transition",
            "--controller",
            "open-loop",
            "--scenario",
            "/nonexistent/s.toml",
        ],
        1,
    );
    assert!(err.contains("/nonexistent/s.toml"), "{err}");
}

#[test]
fn bad_transition_flags_are_usage_errors() {
    let base = ["valve", "transition", "--controller", "open-loop"];
    let with = |extra: &[&'static str]| -> Vec<&'static str> {
        base.iter().chain(extra).copied().collect()
    };
    let err = fails(&with(&["--runs", "0"]), 2);
    assert!(err.contains("--runs") && err.contains("got 0"), "{err}");
    let err = fails(&with(&["--duty", "2"]), 2);
    assert!(err.contains("--duty") && err.contains("got 2"), "{err}");
    let err = fails(&with(&["--warmup", "5000"]), 2);
    assert!(err.contains("--warmup"), "{err}");
    let err = fails(&with(&["--plot", "x.png"]), 2);
    assert!(err.contains(".svg"), "{err}");
    let err = fails(&["valve", "transition", "--controller", "pid"], 2);
    assert!(err.contains("pid") && err.contains("lq-learn"), "{err}");
    let err = fails(&with(&["--direction", "sideways"]), 2);
    assert!(err.contains("sideways") && err.contains("closing"), "{err}");
    let err = fails(&["valve", "transition"], 2);
    assert!(err.contains("--controller"), "{err}");
}

#[test]
fn sweep_writes_csv_and_both_figures() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("sweep.csv");
    let plot = dir.path().join("sweep.svg");
    let out = ok(&[
        "valve",
        "sweep",
        "--param",
        "tau1",
        "--from",
        "0.8",
        "--to",
        "1.8",
        "--steps",
        "3",
        "--closed-loop-runs",
        "2",
        "--csv",
        csv.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
    ]);
    assert!(
        out.contains("open-loop sweep of tau1") && out.contains("closed loop (lq)"),
        "{out}"
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(
        lines[0],
        "value,contact_velocity_mps,transition_ms,failure,run"
    );
    assert_eq!(lines.len(), 4, "{text}");
    assert!(
        lines[1].starts_with("0.8,") && lines[1].contains(",none,0"),
        "{text}"
    );
    assert!(
        lines[3].starts_with("1.8,,,no_catch"),
        "too late to catch: {text}"
    );
    assert_svg(
        &plot,
        &[
            "transition time [ms]",
            "contact velocity [m/s]",
            "open loop",
            "closed loop (lq)",
        ],
    );
    assert_svg(
        &dir.path().join("sweep-vs-tau1.svg"),
        &["tau1 [ms]", "contact velocity [m/s]", "transition [ms]"],
    );
}

#[test]
fn sweep_of_the_duty_without_closed_loop() {
    let out = ok(&[
        "valve",
        "sweep",
        "--param",
        "dc",
        "--from",
        "0.6",
        "--to",
        "1",
        "--steps",
        "2",
        "--closed-loop-runs",
        "0",
    ]);
    assert!(
        out.contains("sweep of dc") && !out.contains("closed loop"),
        "{out}"
    );
}

#[test]
fn bad_sweep_flags_are_usage_errors() {
    let sweep = |extra: &[&'static str]| -> Vec<&'static str> {
        ["valve", "sweep", "--closed-loop-runs", "0"]
            .iter()
            .chain(extra)
            .copied()
            .collect()
    };
    let err = fails(
        &sweep(&[
            "--param", "tau1", "--from", "1", "--to", "2", "--steps", "1",
        ]),
        2,
    );
    assert!(err.contains("--steps") && err.contains("got 1"), "{err}");
    let err = fails(
        &sweep(&[
            "--param", "tau1", "--from", "20", "--to", "2", "--steps", "3",
        ]),
        2,
    );
    assert!(
        err.contains("--from") && err.contains("got 20") && err.contains("0..=10"),
        "{err}"
    );
    let err = fails(
        &sweep(&[
            "--param", "dc", "--from", "0.5", "--to", "1.5", "--steps", "3",
        ]),
        2,
    );
    assert!(
        err.contains("--to") && err.contains("got 1.5") && err.contains("0..=1"),
        "{err}"
    );
    let err = fails(
        &sweep(&[
            "--param", "tau1", "--from", "1", "--to", "2", "--steps", "3", "--csv", "s.txt",
        ]),
        2,
    );
    assert!(err.contains(".csv"), "{err}");
    let err = fails(
        &sweep(&[
            "--param", "tau3", "--from", "1", "--to", "2", "--steps", "3",
        ]),
        2,
    );
    assert!(err.contains("tau3") && err.contains("tau2"), "{err}");
}

#[test]
fn learn_reports_every_cycle_and_draws_fig_16() {
    let dir = tempfile::tempdir().unwrap();
    let plot = dir.path().join("learn.svg");
    let v = json(&ok(&[
        "valve",
        "learn",
        "--cycles",
        "3",
        "--json",
        "--plot",
        plot.to_str().unwrap(),
    ]));
    assert_eq!(v["controller"], "lq-learn");
    let cycles = v["cycles"].as_array().unwrap();
    assert_eq!(cycles.len(), 3);
    for (k, c) in cycles.iter().enumerate() {
        has_keys(
            c,
            &[
                "cycle",
                "error_norm_m",
                "contact_velocity_mps",
                "transition_ms",
                "failure",
            ],
        );
        assert_eq!(c["cycle"], k + 1);
    }
    assert_svg(
        &plot,
        &["position [mm]", "cycle 1", "cycle 3", "catching voltage"],
    );
    assert_svg(
        &dir.path().join("learn-cycles.svg"),
        &[
            "weighted position error [um]",
            "contact velocity [m/s]",
            "cycle",
        ],
    );
    let out = ok(&["valve", "learn", "--cycles", "1"]);
    assert!(
        out.contains("cycle 1") && out.contains("error norm"),
        "{out}"
    );
    let err = fails(&["valve", "learn", "--cycles", "0"], 2);
    assert!(err.contains("--cycles") && err.contains("got 0"), "{err}");
}

#[test]
fn learn_over_many_plants_reports_each_cycle_over_the_runs() {
    let dir = tempfile::tempdir().unwrap();
    let plot = dir.path().join("curve.svg");
    let out = ok(&[
        "valve",
        "learn",
        "--runs",
        "6",
        "--cycles",
        "3",
        "--json",
        "--plot",
        plot.to_str().unwrap(),
    ]);
    let v = json(&out);
    assert_eq!(v["controller"], "lq-learn");
    assert_eq!(v["runs"], 6);
    let cycles = v["cycles"].as_array().unwrap();
    assert_eq!(cycles.len(), 3);
    for (k, c) in cycles.iter().enumerate() {
        assert_eq!(c["cycle"], k + 1);
        assert_eq!(c["runs"], 6);
        assert_eq!(c["contact_velocity_mps"]["n"], 6, "{c}");
        let (mean, max) = (
            c["contact_velocity_mps"]["mean"].as_f64().unwrap(),
            c["contact_velocity_mps"]["max"].as_f64().unwrap(),
        );
        assert!(0.0 < mean && mean <= max && max < 1.0, "{c}");
        assert!(c["transition_ms"]["p99"].as_f64().unwrap() > 3.0, "{c}");
        assert_eq!(c["failures"], 0, "{c}");
    }
    assert_svg(
        &plot,
        &[
            "contact velocity [m/s]",
            "p99",
            "transition [ms]",
            "failed runs [of 6]",
        ],
    );
    let table = ok(&["valve", "learn", "--runs", "3", "--cycles", "2"]);
    assert!(
        table.contains("on each of 3 plants") && table.contains("cycle 2") && table.contains("p99"),
        "{table}"
    );
    let err = fails(&["valve", "learn", "--runs", "0"], 2);
    assert!(err.contains("--runs") && err.contains("got 0"), "{err}");
    let err = fails(&["valve", "learn", "--runs", "5000", "--cycles", "1000"], 2);
    assert!(
        err.contains("at most 1000000") && err.contains("5000 x 1000"),
        "{err}"
    );
    let t = dir.path().join("t.toml");
    let err = fails(
        &[
            "valve",
            "learn",
            "--runs",
            "2",
            "--learned",
            t.to_str().unwrap(),
        ],
        2,
    );
    assert!(
        err.contains("--learned") && err.contains("--runs 2"),
        "{err}"
    );
    assert!(!t.exists(), "a refused run wrote the learned table");
}

#[test]
fn the_global_params_file_is_the_base_of_plant_and_model() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo_file("deploy/config/actuator.toml")).unwrap();
    let file = dir.path().join("r.toml");
    std::fs::write(
        &file,
        text.replacen("resistance_ohm = 5.0", "resistance_ohm = 4.5", 1),
    )
    .unwrap();
    let out = ok(&[
        "--params",
        file.to_str().unwrap(),
        "valve",
        "transition",
        "--controller",
        "open-loop",
        "--runs",
        "1",
    ]);
    assert!(out.contains("actuator") && out.contains("r.toml"), "{out}");
}

#[test]
fn the_learned_table_is_saved_and_a_later_run_goes_on_from_it() {
    let dir = tempfile::tempdir().unwrap();
    let table = dir.path().join("learned.toml");
    let t = table.to_str().unwrap();
    let first = ok(&["valve", "learn", "--cycles", "2", "--learned", t]);
    assert!(!first.contains("loaded"), "nothing to load yet: {first}");
    let text = std::fs::read_to_string(&table).unwrap();
    assert!(
        text.contains("version = 1") && text.contains("[towards_lower]"),
        "{text}"
    );
    assert!(text.contains("cycles = 2"), "{text}");
    let second = ok(&["valve", "learn", "--cycles", "1", "--learned", t]);
    assert!(
        second.contains("loaded: 2 cycles learned before"),
        "{second}"
    );
    let text = std::fs::read_to_string(&table).unwrap();
    assert!(text.contains("cycles = 3"), "{text}");

    std::fs::write(&table, "version = 7\n").unwrap();
    let err = fails(&["valve", "learn", "--cycles", "1", "--learned", t], 1);
    assert!(err.contains(t), "{err}");
}
