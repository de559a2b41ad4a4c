//! The service loops over the in-process bus: the virtual-time run gives exactly the
//! in-process simulation's transitions, and nothing is lost.

use camless_bus::{BusConfig, EngineId, InProcHub};
use camless_engine::EngineConfig;
use camless_enginesim::{simulate, SimOptions};
use camless_service::{run_scheduler, run_valve, Clock, RunSpec, SchedulerOptions, ValveOptions};
use camless_testbench::{ControllerChoice, Scenario};

fn spec(cycles: u64) -> RunSpec {
    RunSpec {
        engine: EngineConfig::default(),
        scenario: Scenario::paper(),
        controller: ControllerChoice::Lq,
        op: SimOptions {
            rpm: 1500.0,
            load: 0.6,
            cycles,
            seed: 5,
        },
        clock: Clock::Virtual,
        engine_id: EngineId::new("i4").expect("id"),
    }
}

#[test]
fn virtual_time_over_the_in_process_bus_equals_the_simulation() {
    let spec = spec(3);
    let hub = InProcHub::new(&BusConfig::unique("equiv")).expect("hub");
    let n = spec.engine.valve_ids().len();
    let report = std::thread::scope(|s| {
        for k in 0..n {
            let hub = hub.clone();
            let spec = &spec;
            s.spawn(move || {
                let t = hub.endpoint();
                run_valve(&t, spec, k, &ValveOptions::default()).expect("valve")
            });
        }
        let t = hub.endpoint();
        run_scheduler(&t, &spec, &SchedulerOptions::default(), &mut |_, _| {}).expect("scheduler")
    });
    let sim = simulate(&spec.engine, &spec.scenario, spec.controller, spec.op).expect("sim");
    assert_eq!(report.missing, 0, "{report:#?}");
    assert_eq!(report.lost_messages, 0);
    assert_eq!(report.events.len(), sim.events.len());
    assert_eq!(report.events, sim.events);
    assert_eq!(report.total, sim.total);
}
