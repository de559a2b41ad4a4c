//! The scenario one valve of the built-in I4 flies in (`camless sim`'s world for it): the seed,
//! and for an exhaust valve the blowdown on the plant and the gas profile its controller plans
//! for, as TOML for `camless valve transition --scenario FILE` and the lq_study example.
//!
//! `cargo run --release -p camless-enginesim --example valve_world -- RPM LOAD VALVE_INDEX SEED`
//! (the valve's run index in a scenario is its index in the engine).

use camless_engine::{EngineConfig, OperatingPoint};
use camless_enginesim::{first_planned_gas, plain_world, valve_world};
use camless_testbench::Scenario;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [rpm, load, index, seed] = args.as_slice() else {
        return Err("usage: valve_world RPM LOAD VALVE_INDEX SEED".into());
    };
    let (rpm, load, index, seed): (f64, f64, usize, u64) =
        (rpm.parse()?, load.parse()?, index.parse()?, seed.parse()?);
    let config = EngineConfig::default();
    let id = *config.valve_ids().get(index).ok_or("no such valve")?;
    let gas = first_planned_gas(&config, OperatingPoint { rpm, load }, 4, index)?;
    let world = valve_world(
        &plain_world(&Scenario::paper(), seed),
        id.kind,
        gas.as_ref(),
        &config.valve_timing(),
    );
    print!("{}", world.to_toml_string());
    Ok(())
}
