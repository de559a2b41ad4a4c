//! `camless identify`: the identification command (being written).

/// Flags of `camless identify`.
#[derive(clap::Args, Debug)]
pub struct IdentifyArgs {}

/// Runs the identification and prints the parameters as TOML.
pub fn run(_args: &IdentifyArgs) -> anyhow::Result<()> {
    anyhow::bail!("camless identify is not written yet")
}
