//! `camless identify` as a user runs it: synthetic bench data written by `--synthesize`,
//! identified back into a parameter file the program accepts, and the messages and exit codes
//! of bad input (file, line, column, value; never a panic).

#![allow(clippy::unwrap_used)]

mod common;
use common::*;

use camless_physics::ActuatorParams;
use std::path::Path;

/// A directory with the four synthetic data sets of the nominal actuator.
fn bench() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    ok(&["identify", "--synthesize", s(dir.path()), "--seed", "3"]);
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `camless identify` arguments for the files in `dir`, with `force` replaced.
fn identify_args(dir: &Path, force: &Path) -> Vec<String> {
    let f = |name: &str| dir.join(name).display().to_string();
    vec![
        "identify".into(),
        "--force".into(),
        force.display().to_string(),
        "--oscillation".into(),
        f("oscillation.csv"),
        "--circuit".into(),
        f("circuit.csv"),
        "--spring".into(),
        f("spring.csv"),
    ]
}

fn run_with(args: &[String]) -> Vec<&str> {
    args.iter().map(String::as_str).collect()
}

/// The force file of `dir` with line `line` (1-based, the header is line 1) replaced.
fn edit_force(dir: &Path, line: usize, replacement: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(dir.join("force.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    lines[line - 1] = replacement.to_string();
    let out = dir.join("edited.csv");
    std::fs::write(&out, lines.join("\n") + "\n").unwrap();
    out
}

#[test]
fn synthesized_data_identify_back_into_a_valid_parameter_file() {
    let dir = bench();
    for (name, header) in [
        ("force.csv", "gap_m,current_a,force_n"),
        ("spring.csv", "compression_m,force_n"),
        ("oscillation.csv", "time_s,position_m"),
        ("circuit.csv", "time_s,gap_m,voltage_v,current_a"),
    ] {
        let text = std::fs::read_to_string(dir.path().join(name)).unwrap();
        assert_eq!(text.lines().next(), Some(header), "{name}");
    }
    let out = ok(&run_with(&identify_args(
        dir.path(),
        &dir.path().join("force.csv"),
    )));
    let p = ActuatorParams::from_toml_str(&out).unwrap();
    let n = ActuatorParams::default();
    let close = |got: f64, want: f64, tol: f64, what: &str| {
        assert!(
            (got / want - 1.0).abs() <= tol,
            "{what}: {got} vs {want}\n{out}"
        );
    };
    close(p.mechanical.mass_kg, n.mechanical.mass_kg, 0.01, "mass");
    close(
        p.mechanical.spring_n_per_m,
        n.mechanical.spring_n_per_m,
        0.01,
        "spring",
    );
    close(
        p.mechanical.friction_n,
        n.mechanical.friction_n,
        0.03,
        "friction",
    );
    close(p.magnet.k1_h_m, n.magnet.k1_h_m, 0.01, "k1");
    close(p.magnet.resistance_ohm, n.magnet.resistance_ohm, 0.01, "r");
    close(p.magnet.k3_h, n.magnet.k3_h, 0.03, "k3");
    // The document says where the non-identified values came from.
    assert!(out.contains("# Not identifiable from these experiments, taken from the nominal set"));
    assert!(out.contains("restitution = 0.2  # not identified: from the nominal set"));
    assert!(out.contains("[driver]  # not identified: from the nominal set"));
    assert!(out.contains("spring_n_per_m = "));
}

#[test]
fn base_file_supplies_what_is_not_identifiable() {
    let dir = bench();
    let mut base = ActuatorParams::default();
    base.mechanical.restitution = 0.45;
    base.driver.supply_v = 200.0;
    let base_path = dir.path().join("base.toml");
    std::fs::write(&base_path, base.to_toml_string()).unwrap();
    let mut args = identify_args(dir.path(), &dir.path().join("force.csv"));
    // k_s as a flag instead of the spring file.
    args.truncate(7);
    args.extend(["--spring-n-per-m".into(), "158000".into()]);
    args.extend(["--base".into(), base_path.display().to_string()]);
    let out = ok(&run_with(&args));
    let p = ActuatorParams::from_toml_str(&out).unwrap();
    assert_eq!(p.mechanical.restitution, 0.45);
    assert_eq!(p.driver.supply_v, 200.0);
    assert_eq!(p.mechanical.spring_n_per_m, 158_000.0);
    assert!(
        out.contains(&format!("taken from {}", base_path.display())),
        "{out}"
    );
    assert!(
        out.contains("# measured statically: --spring-n-per-m"),
        "{out}"
    );
}

#[test]
fn synthesis_is_reproducible_from_its_seed() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    for d in [&a, &b] {
        let out = ok(&[
            "identify",
            "--synthesize",
            s(d.path()),
            "--seed",
            "7",
            "--noise-scale",
            "0.5",
        ]);
        assert!(out.contains("camless identify --force"), "{out}");
    }
    for name in ["force.csv", "spring.csv", "oscillation.csv", "circuit.csv"] {
        let read = |d: &tempfile::TempDir| std::fs::read(d.path().join(name)).unwrap();
        assert_eq!(read(&a), read(&b), "{name}");
    }
}

#[test]
fn bad_files_are_reported_with_file_line_column_and_value() {
    let dir = bench();
    let d = dir.path();

    let missing = d.join("nope.csv");
    let err = fails(&run_with(&identify_args(d, &missing)), 1);
    assert!(
        err.contains(&format!("cannot open force data {}", missing.display())),
        "{err}"
    );

    let bad = edit_force(d, 5, "0.0,0.05,abc");
    let err = fails(&run_with(&identify_args(d, &bad)), 1);
    assert!(
        err.contains(&format!(
            "{} line 5, column `force_n`: `abc` is not a number (expected the magnetic force in newtons)",
            bad.display()
        )),
        "{err}"
    );

    let bad = edit_force(d, 7, "0.0,NaN,3.0");
    let err = fails(&run_with(&identify_args(d, &bad)), 1);
    assert!(
        err.contains("line 7, column `current_a`: `NaN` is not a finite number"),
        "{err}"
    );

    let bad = edit_force(d, 4, "0.0,0.05");
    let err = fails(&run_with(&identify_args(d, &bad)), 1);
    assert!(err.contains("line 4: 2 fields, the header has 3"), "{err}");

    let bad = edit_force(d, 1, "gap_m,amps,force_n");
    let err = fails(&run_with(&identify_args(d, &bad)), 1);
    assert!(
        err.contains("missing column `current_a` (the coil current in amperes)"),
        "{err}"
    );
    assert!(err.contains("the header has gap_m, amps, force_n"), "{err}");

    // Negative gap: found by the identification, mapped back to the file line.
    let bad = edit_force(d, 3, "-0.001,0.05,100");
    let err = fails(&run_with(&identify_args(d, &bad)), 1);
    assert!(
        err.contains("(the sample is line 3): force sample 1: gap_m = -0.001 must be >= 0"),
        "{err}"
    );

    let short = d.join("short.csv");
    std::fs::write(
        &short,
        "gap_m,current_a,force_n\n0,0.01,1\n0,0.02,4\n0.001,0.5,3\n",
    )
    .unwrap();
    let err = fails(&run_with(&identify_args(d, &short)), 1);
    assert!(
        err.contains(&format!("identification from {}", short.display())),
        "{err}"
    );
    assert!(
        err.contains("has 3 points, at least 15 are needed"),
        "{err}"
    );

    let empty = d.join("empty.csv");
    std::fs::write(&empty, "gap_m,current_a,force_n\n").unwrap();
    let err = fails(&run_with(&identify_args(d, &empty)), 1);
    assert!(err.contains("no data rows after the header"), "{err}");
}

#[test]
fn bad_flags_are_usage_errors() {
    let dir = bench();
    let d = dir.path();
    let mut args = identify_args(d, &d.join("force.csv"));
    args.truncate(7);
    // No spring stiffness at all.
    let err = fails(&run_with(&args), 2);
    assert!(err.contains("--spring-n-per-m"), "{err}");
    let mut zero = args.clone();
    zero.extend(["--spring-n-per-m".into(), "-5".into()]);
    let err = fails(&run_with(&zero), 2);
    assert!(
        err.contains("--spring-n-per-m must be a stiffness > 0 N/m, got -5"),
        "{err}"
    );
    let mut seeded = args.clone();
    seeded.extend([
        "--spring-n-per-m".into(),
        "158000".into(),
        "--seed".into(),
        "2".into(),
    ]);
    let err = fails(&run_with(&seeded), 2);
    assert!(err.contains("only apply to --synthesize"), "{err}");
    let err = fails(
        &["identify", "--synthesize", s(d), "--noise-scale", "-1"],
        2,
    );
    assert!(
        err.contains("--noise-scale must be in 0..=100, got -1"),
        "{err}"
    );
    let err = fails(&["identify", "--synthesize", s(d), "--force", "x.csv"], 2);
    assert!(err.contains("cannot be used with"), "{err}");
}
