//! `camless`: one command, thin over the library crates. `main` only parses and calls `run`;
//! every failure comes back as an error, printed once with its cause chain.
//!
//! Exit codes: 0 success, 1 a runtime failure (a file, a parameter set, an experiment),
//! 2 a usage error (clap's own, or a flag value outside its range).

mod bench_figures;
mod closed_loop;
mod figures;
mod identify;
mod params;
mod report;
mod service;
mod sim;
mod stall;
mod valve;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

/// Soft-landing control of electromechanical valve actuators for camless engines.
#[derive(Parser, Debug)]
#[command(name = "camless", version, about, long_about = None)]
struct Cli {
    /// Actuator parameter file (TOML, the layout of deploy/config/actuator.toml).
    /// Default: the nominal calibrated actuator built into the program.
    #[arg(long, global = true, value_name = "FILE")]
    params: Option<PathBuf>,

    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The paper's bench experiments on one simulated valve, and closed-loop runs of the
    /// controllers in a scenario (transition, sweep, learn).
    #[command(subcommand)]
    Valve(valve::ValveCommand),
    /// Show the effective actuator parameters or check a parameter file.
    #[command(subcommand)]
    Params(params::ParamsCommand),
    /// Reproduce the paper's model figures and checks: SVG figures, summary.json and a table.
    Report(report::ReportArgs),
    /// Identify actuator parameters from measurements.
    Identify(identify::IdentifyArgs),
    /// Simulate a whole engine in process: the scheduler plans every cycle, every valve flies
    /// its events in closed loop (rayon over valves).
    Sim(sim::SimArgs),
    /// The multi-process service: the scheduler, one controller process per valve over
    /// iceoryx2, supervised. With no flags: the built-in I4 at 1500 rpm in real time, a live
    /// status table until Ctrl-C.
    Up(service::UpArgs),
    /// The crank-angle scheduler process (started by `up`).
    Scheduler(service::SchedulerArgs),
    /// One valve's controller process (started by `up`).
    ValveController(service::ValveControllerArgs),
}

/// A flag value clap accepted but the command cannot use (out of its range): exit code 2, like
/// clap's own usage errors.
#[derive(Debug)]
pub struct UsageError(pub String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// Returns a [`UsageError`] from the enclosing function.
macro_rules! usage {
    ($($arg:tt)*) => {
        return Err(anyhow::Error::new($crate::UsageError(format!($($arg)*))))
    };
}
pub(crate) use usage;

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => exit_with(&err),
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let source = params::load(cli.params.as_deref())?;
    match cli.command {
        Command::Valve(cmd) => valve::run(&source, &cmd),
        Command::Params(cmd) => params::run(&source, &cmd),
        Command::Report(args) => report::run(&source, &args),
        Command::Identify(args) => identify::run(&args),
        Command::Sim(args) => sim::run(&source, &args),
        Command::Up(args) => service::up(&source, &args),
        Command::Scheduler(args) => service::scheduler(&source, &args),
        Command::ValveController(args) => service::valve_controller(&source, &args),
    }
}

/// Prints the error with its causes and picks the exit code. A closed stdout (`camless ... |
/// head`) is not an error worth a message.
fn exit_with(err: &anyhow::Error) -> ExitCode {
    let broken_pipe = err.chain().any(|cause| {
        cause
            .downcast_ref::<std::io::Error>()
            .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
    });
    if broken_pipe {
        return ExitCode::SUCCESS;
    }
    eprintln!("error: {err:#}");
    if err.downcast_ref::<UsageError>().is_some() {
        ExitCode::from(2)
    } else {
        ExitCode::FAILURE
    }
}
