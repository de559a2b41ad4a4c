//! What the bus's integration tests share: the test's iceoryx2 files removed even when it fails,
//! the ids of the one valve the tests talk to, and the check that a prefix left nothing behind.
#![allow(dead_code)]

use camless_bus::{leftover_files, remove_domain, BusConfig, EngineId, ValveId};

/// Removes the test's iceoryx2 files even when the test fails (dropped last: declare first).
pub struct Domain(pub String);

impl Drop for Domain {
    fn drop(&mut self) {
        let _ = remove_domain(&self.0);
    }
}

pub fn ids() -> (EngineId, ValveId) {
    (
        EngineId::new("e1").expect("id"),
        ValveId::new("c1.in1").expect("id"),
    )
}

/// Removes everything of the prefix and checks that nothing is left.
pub fn finish(config: &BusConfig) {
    remove_domain(&config.prefix).expect("remove domain");
    assert_eq!(
        leftover_files(&config.prefix),
        Vec::<std::path::PathBuf>::new()
    );
}
