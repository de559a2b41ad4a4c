use camless_bus::{CreateError, FieldError, IdError, OpenError, RecvError, SendError, WaitError};
use camless_engine::{ProfileError, ScheduleError};
use camless_testbench::RunError;

/// Why a scheduler or valve process stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Create(#[from] CreateError),
    #[error(transparent)]
    Open(#[from] OpenError),
    #[error(transparent)]
    Send(#[from] SendError),
    #[error(transparent)]
    Recv(#[from] RecvError),
    #[error(transparent)]
    Wait(#[from] WaitError),
    #[error(transparent)]
    Id(#[from] IdError),
    #[error(transparent)]
    Field(#[from] FieldError),
    #[error(transparent)]
    Schedule(#[from] ScheduleError),
    #[error(transparent)]
    Crank(#[from] ProfileError),
    #[error("valve controller design: {0}")]
    Run(#[from] RunError),
    /// `--valve` names no valve of the engine.
    #[error("valve index must be below {count} (the engine's valves), got {index}")]
    NoSuchValve { index: usize, count: usize },
    /// Valve processes that never announced themselves.
    #[error("no valve controller announced itself within {waited_s} s for: {missing}")]
    NotReady { waited_s: f64, missing: String },
    /// A valve's memory file could not be read, parsed or written, or was refused.
    #[error("valve memory {path}: {message}")]
    Memory { path: String, message: String },
    /// A valve received a command for another valve (a wiring error).
    #[error("valve {valve} received a command for valve index {got}")]
    Misrouted { valve: String, got: usize },
}
