//! Prints the P1-P8 checks of the nominal parameters (the same table `camless report` prints).
use camless_physics::{validation, ActuatorParams};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let p = ActuatorParams::default();
    let figures = validation::measure(&p)?;
    for c in validation::checks(&p, &figures) {
        println!("{} {} | {} | {} | {}", c.id, if c.pass { "ok  " } else { "FAIL" }, c.fact, c.measured, c.tolerance);
    }
    Ok(())
}
