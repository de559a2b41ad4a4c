//! The service loops over the in-process bus: the virtual-time run gives exactly the
//! in-process simulation's transitions, and nothing is lost.

use camless_bus::{BusConfig, EngineId, InProcHub, Receiver, Stream, Transport, ValveId};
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
    equals_the_simulation(false);
}

#[test]
fn traced_valves_publish_their_loops_and_change_nothing() {
    equals_the_simulation(true);
}

fn equals_the_simulation(trace: bool) {
    let spec = spec(3);
    let hub = InProcHub::new(&BusConfig::unique("equiv")).expect("hub");
    // A dashboard's receiver of one valve's trace, there before the valves start.
    let watcher = hub.endpoint();
    let valve = ValveId::new("c1.in1").expect("id");
    let mut traces = watcher
        .receiver(&Stream::trace(&spec.engine_id, &valve))
        .expect("trace receiver");
    let options = ValveOptions {
        trace,
        ..ValveOptions::default()
    };
    let n = spec.engine.valve_ids().len();
    let done = std::sync::atomic::AtomicBool::new(false);
    let mut samples = Vec::new();
    let mut batches = 0;
    let report = std::thread::scope(|s| {
        // Drained as the run goes (telemetry buffers are small and drop when full).
        s.spawn(|| loop {
            let finished = done.load(std::sync::atomic::Ordering::SeqCst);
            while let Some(b) = traces.try_recv().expect("trace batch") {
                batches += 1;
                assert_eq!(b.valve_index, 0);
                samples.extend_from_slice(b.samples());
            }
            if finished {
                break;
            }
            std::thread::sleep(std::time::Duration::from_micros(200));
        });
        for k in 0..n {
            let hub = hub.clone();
            let spec = &spec;
            let options = &options;
            s.spawn(move || {
                let t = hub.endpoint();
                run_valve(&t, spec, k, options).expect("valve")
            });
        }
        let t = hub.endpoint();
        let report = run_scheduler(&t, &spec, &SchedulerOptions::default(), &mut |_, _| {})
            .expect("scheduler");
        done.store(true, std::sync::atomic::Ordering::SeqCst);
        report
    });
    let sim = simulate(&spec.engine, &spec.scenario, spec.controller, spec.op).expect("sim");
    assert_eq!(report.missing, 0, "{report:#?}");
    assert_eq!(report.lost_messages, 0);
    assert_eq!(report.events.len(), sim.events.len());
    assert_eq!(report.events, sim.events);
    assert_eq!(report.total, sim.total);

    // With tracing, every transition of the valve comes as batches: from before its command to
    // the end of its window, in time order, positions within the travel.
    if !trace {
        assert_eq!(batches, 0);
        return;
    }
    let opens: Vec<f64> = sim
        .events
        .iter()
        .filter(|e| e.valve_index == 0)
        .map(|e| e.command_s)
        .collect();
    assert_eq!(opens.len(), 6);
    assert!(batches >= 6, "{batches} batches");
    for c in &opens {
        assert!(
            samples.iter().any(|s| (s.t_s - c).abs() < 60e-6),
            "no sample at the command {c}"
        );
    }
    let z0 = spec.scenario.model.mechanical.half_travel_m;
    assert!(samples
        .iter()
        .all(|s| s.position_m.abs() < z0 + 50e-6 && s.current_a.is_finite()));
    assert!(samples.iter().any(|s| s.position_m < 0.0), "never open");
    assert!(samples.windows(2).filter(|w| w[1].t_s <= w[0].t_s).count() <= opens.len());
}
