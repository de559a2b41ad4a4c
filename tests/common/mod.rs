//! Helpers shared by the process-level tests of the `camless` binary: run it, demand success or
//! a given exit code without a panic, read its JSON, check its SVG files.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn camless(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_camless"))
        .args(args)
        .output()
        .expect("the camless binary runs")
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs a command that must succeed and returns its stdout.
pub fn ok(args: &[&str]) -> String {
    let o = camless(args);
    assert!(
        o.status.success(),
        "camless {args:?} failed: {}\n{}",
        o.status,
        stderr(&o)
    );
    stdout(&o)
}

/// Runs a command that must fail with `code`, without a panic, and returns its stderr.
pub fn fails(args: &[&str], code: i32) -> String {
    let o = camless(args);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(code), "camless {args:?}: {err}");
    assert!(
        !err.contains("panicked"),
        "camless {args:?} panicked: {err}"
    );
    assert!(err.starts_with("error:"), "camless {args:?}: {err}");
    err
}

pub fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"))
}

pub fn has_keys(v: &serde_json::Value, keys: &[&str]) {
    for k in keys {
        assert!(v.get(k).is_some(), "missing key {k:?} in {v}");
    }
}

pub fn repo_file(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// An SVG file that was written whole and carries every label.
pub fn assert_svg(path: &Path, labels: &[&str]) {
    let svg = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{} not written: {e}", path.display()));
    assert!(
        svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
        "{}",
        path.display()
    );
    for l in labels {
        assert!(svg.contains(l), "{} lacks {l:?}", path.display());
    }
}
