//! `camless params` and the global `--params FILE`: where the actuator parameters come from.
//! Parsing and validation are the physics crate's ([`ActuatorParams::from_toml_str`]), so a bad
//! file gets the same message (field, value, allowed range) everywhere.

use anyhow::Context;
use camless_physics::ActuatorParams;
use clap::Subcommand;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Subcommand, Debug)]
pub enum ParamsCommand {
    /// Print the effective parameters (nominal, or those of --params) as TOML.
    Show,
    /// Validate a parameter file: prints OK, or the error and exits with 1.
    Check {
        /// The TOML file to check.
        file: PathBuf,
    },
}

/// The parameters a command runs on and where they came from (for reports).
#[derive(Debug, Clone)]
pub struct ParamSource {
    pub params: ActuatorParams,
    /// `None`: the nominal set built into the program.
    pub path: Option<PathBuf>,
}

impl ParamSource {
    /// "nominal (built in)" or the file path, for headers of human output.
    pub fn describe(&self) -> String {
        match &self.path {
            None => "nominal (built in)".to_string(),
            Some(p) => p.display().to_string(),
        }
    }
}

/// Reads and validates `path`; the nominal parameters when there is none.
pub fn load(path: Option<&Path>) -> anyhow::Result<ParamSource> {
    let Some(path) = path else {
        return Ok(ParamSource {
            params: ActuatorParams::default(),
            path: None,
        });
    };
    Ok(ParamSource {
        params: read_file(path)?,
        path: Some(path.to_path_buf()),
    })
}

/// One parameter file, errors prefixed with its path.
pub fn read_file(path: &Path) -> anyhow::Result<ActuatorParams> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read parameter file {}", path.display()))?;
    ActuatorParams::from_toml_str(&text)
        .with_context(|| format!("parameter file {}", path.display()))
}

pub fn run(source: &ParamSource, cmd: &ParamsCommand) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    match cmd {
        ParamsCommand::Show => {
            writeln!(out, "# actuator parameters: {}", source.describe())?;
            write!(out, "{}", source.params.to_toml_string())?;
        }
        ParamsCommand::Check { file } => {
            read_file(file)?;
            writeln!(out, "{}: OK", file.display())?;
        }
    }
    Ok(())
}
