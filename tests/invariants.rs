//! The crate cut of ARCHITECTURE.md, checked: only the bus knows iceoryx2; physics, control
//! and engine depend on no middleware and read no wall clock, no file, no socket.

mod common;
use common::repo_file;

/// The names under `[dependencies]` of a crate's manifest.
fn dependencies(krate: &str) -> Vec<String> {
    let text = std::fs::read_to_string(repo_file(&format!("crates/{krate}/Cargo.toml")))
        .unwrap_or_else(|e| panic!("crates/{krate}/Cargo.toml: {e}"));
    let manifest: toml::Table = text.parse().expect("a TOML manifest");
    manifest
        .get("dependencies")
        .and_then(|d| d.as_table())
        .map(|t| t.keys().cloned().collect())
        .unwrap_or_default()
}

fn crates() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(repo_file("crates"))
        .expect("crates/")
        .flatten()
        .filter(|e| e.path().join("Cargo.toml").is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn only_the_bus_depends_on_iceoryx2() {
    let all = crates();
    assert!(all.contains(&"bus".to_string()), "{all:?}");
    for krate in &all {
        let deps = dependencies(krate);
        let middleware: Vec<&String> = deps
            .iter()
            .filter(|d| d.starts_with("iceoryx2") || d.starts_with("zenoh"))
            .collect();
        if krate == "bus" {
            assert!(deps.iter().any(|d| d == "iceoryx2"), "bus: {deps:?}");
        } else {
            assert!(middleware.is_empty(), "{krate} depends on {middleware:?}");
        }
    }
}

#[test]
fn physics_control_and_engine_are_pure() {
    let forbidden_deps = [
        "camless-bus",
        "camless-service",
        "iceoryx2",
        "zenoh",
        "prost",
    ];
    // What would read the wall clock, a file, a socket or the environment.
    let forbidden_code = [
        "std::time::Instant",
        "Instant::now",
        "SystemTime",
        "std::fs",
        "std::net",
        "std::env",
        "std::io::stdin",
    ];
    for krate in ["physics", "control", "engine"] {
        let deps = dependencies(krate);
        for d in forbidden_deps {
            assert!(!deps.iter().any(|x| x == d), "{krate} depends on {d}");
        }
        let src = repo_file(&format!("crates/{krate}/src"));
        let mut files = 0;
        for entry in std::fs::read_dir(&src).expect("src").flatten() {
            let path = entry.path();
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            files += 1;
            let code = std::fs::read_to_string(&path).expect("source");
            for f in forbidden_code {
                assert!(!code.contains(f), "{} uses {f}", path.display());
            }
        }
        assert!(files > 0, "{krate}: no sources read");
    }
}
