//! Stale resources of dead processes, and the check that a bus left nothing behind.
//!
//! iceoryx2 keeps its state in files: shared memory segments in /dev/shm (data segments,
//! connections, dynamic service configs) and static configs, node monitors and event sockets
//! under /tmp/iceoryx2 (`services/`, `nodes/`). Every one of those file names starts with the
//! configured `global.prefix`, which is how the files of one bus are told apart. A process
//! that exits normally removes its own; one that is killed leaves them until some process
//! finds its node dead and removes them ([`cleanup_stale`]; iceoryx2 also does it when a node
//! is created or dropped).
//!
//! One file outlives every process by design: the global management segment
//! (`/dev/shm/<prefix>..._node.<iceoryx2 version>.global_mgmt`, a counter for unique node ids),
//! which iceoryx2 itself removes only through an `unsafe` test helper. [`remove_domain`]
//! removes it once no node of the prefix is alive: the launcher at shutdown, tests at their
//! end.

use std::path::{Path, PathBuf};

use iceoryx2::prelude::*;
use thiserror::Error;

use crate::iox::iceoryx2_config;
use crate::transport::{BusConfig, ConfigError};

/// Where iceoryx2 keeps shared memory (POSIX `shm_open` names).
pub const SHM_DIR: &str = "/dev/shm";
/// iceoryx2's root path on Linux (static configs, node monitors, event sockets).
pub const ICEORYX2_DIR: &str = "/tmp/iceoryx2";

/// What [`cleanup_stale`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Cleanup {
    /// Dead nodes whose resources were removed.
    pub removed: usize,
    /// Dead nodes that could not be removed (permissions, another process cleaning them, an
    /// iceoryx2 of another version).
    pub failed: usize,
    /// Nodes found alive (left alone).
    pub alive: usize,
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CleanupError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("cannot list the iceoryx2 nodes with prefix {prefix:?}: {detail}")]
    List { prefix: String, detail: String },
    #[error("prefix {prefix:?} is still in use by {alive} live node(s); stop them first")]
    InUse { prefix: String, alive: usize },
    #[error("cannot remove {path}: {detail}")]
    Remove { path: PathBuf, detail: String },
}

/// Finds the nodes of dead processes under `prefix` and removes their stale resources (their
/// ports, and the services only they used).
pub fn cleanup_stale(prefix: &str) -> Result<Cleanup, CleanupError> {
    let config = iceoryx2_config(&BusConfig {
        prefix: prefix.to_owned(),
        ..BusConfig::default()
    })?;
    let mut report = Cleanup::default();
    Node::<ipc::Service>::list(&config, |state| {
        match state {
            NodeState::Dead(view) => match view.try_remove_stale_resources() {
                Ok(()) => report.removed += 1,
                Err(_) => report.failed += 1,
            },
            NodeState::Alive(_) => report.alive += 1,
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.failed += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| CleanupError::List {
        prefix: prefix.to_owned(),
        detail: format!("{e:?}"),
    })?;
    Ok(report)
}

/// Removes everything of `prefix` once no node of it is alive: the stale resources of dead
/// nodes, the global management segment, then the node files of processes that died while
/// creating their node (iceoryx2 does not list those, so nothing else removes them). Returns
/// what [`cleanup_stale`] did, with those files counted as removed; fails without removing
/// anything more while a node is alive.
pub fn remove_domain(prefix: &str) -> Result<Cleanup, CleanupError> {
    let mut report = cleanup_stale(prefix)?;
    if report.alive > 0 {
        return Err(CleanupError::InUse {
            prefix: prefix.to_owned(),
            alive: report.alive,
        });
    }

    let config = iceoryx2_config(&BusConfig {
        prefix: prefix.to_owned(),
        ..BusConfig::default()
    })?;
    let suffix = config.global.node.global_mgmt_suffix.to_string();
    for entry in std::fs::read_dir(SHM_DIR).into_iter().flatten().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with(prefix) && name.ends_with(&suffix) {
            let path = entry.path();
            match std::fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => {
                    return Err(CleanupError::Remove {
                        path,
                        detail: e.to_string(),
                    })
                }
            }
        }
    }
    report.removed += remove_half_made_nodes(prefix)?;
    Ok(report)
}

/// The node files of `prefix` left once iceoryx2 has cleaned up: those of nodes whose process
/// died while creating them (a monitor without details, or details in a node directory of
/// their own), which iceoryx2 does not list. Only `/tmp/iceoryx2/nodes` is touched, so a
/// service or segment left behind still shows in [`leftover_files`]. Called only once no node
/// of the prefix is alive. Returns how many files were removed; a node directory left empty
/// goes too.
fn remove_half_made_nodes(prefix: &str) -> Result<usize, CleanupError> {
    let nodes = Path::new(ICEORYX2_DIR).join("nodes");
    let files: Vec<PathBuf> = leftover_files(prefix)
        .into_iter()
        .filter(|f| f.starts_with(&nodes) && !f.is_dir())
        .collect();
    for f in &files {
        std::fs::remove_file(f).map_err(|e| CleanupError::Remove {
            path: f.clone(),
            detail: e.to_string(),
        })?;
        if let Some(dir) = f.parent().filter(|d| *d != nodes) {
            // Fails (and is left) unless empty.
            let _ = std::fs::remove_dir(dir);
        }
    }
    Ok(files.len())
}

/// Every file or directory of `prefix` left in /dev/shm and /tmp/iceoryx2 (recursively), sorted.
/// Empty once every process of the bus has exited normally or was cleaned up. A missing
/// directory counts as empty; unreadable ones are skipped.
pub fn leftover_files(prefix: &str) -> Vec<PathBuf> {
    let mut found = Vec::new();
    if !prefix.is_empty() {
        collect(Path::new(SHM_DIR), prefix, false, &mut found);
        collect(Path::new(ICEORYX2_DIR), prefix, true, &mut found);
    }
    found.sort();
    found
}

fn collect(dir: &Path, prefix: &str, recurse: bool, found: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if entry.file_name().to_string_lossy().starts_with(prefix) {
            found.push(path.clone());
        }
        if recurse && entry.file_type().map(|t| t.is_dir()).unwrap_or(false) {
            collect(&path, prefix, true, found);
        }
    }
}
