//! Between the engine's and the simulation's types and the wire messages of the bus. Every
//! number crosses as the same `f64`, bit for bit, so a valve process computes exactly what the
//! in-process simulation computes.

use camless_bus::{FieldError, TransitionKind, ValveCommand, ValveEvent};
use camless_engine::Blowdown;
use camless_enginesim::{EventKind, EventRecord, EventTargets};
use camless_testbench::Failures;

/// The wire command of one planned, flown event.
pub fn command_message(cmd: &camless_engine::ValveCommand) -> ValveCommand {
    let targets = EventTargets::from(cmd);
    let mut flags = 0;
    if targets.degraded {
        flags |= ValveCommand::DEGRADED;
    }
    if targets.clearance_flag {
        flags |= ValveCommand::CLEARANCE;
    }
    let (gas_force_n, gas_tau_s) = match cmd.gas {
        Some(g) => {
            flags |= ValveCommand::GAS;
            (g.force_at_evo_n(), g.tau_s)
        }
        None => (0.0, 0.0),
    };
    ValveCommand {
        cycle: cmd.cycle,
        issue_deg: cmd.issue_deg,
        open_deg: cmd.open_deg,
        close_deg: cmd.close_deg,
        tdc_deg: cmd.tdc_deg,
        gas_force_n,
        gas_tau_s,
        valve_index: cmd.valve_index as u32,
        flags,
        ..ValveCommand::default()
    }
}

/// What the valve side needs of a received command: its targets and, for an exhaust event, the
/// blowdown (rebuilt from force and time constant: the model only uses pressure x area).
pub fn targets_of(msg: &ValveCommand) -> (EventTargets, Option<Blowdown>) {
    let targets = EventTargets {
        valve_index: msg.valve_index as usize,
        cycle: msg.cycle,
        open_deg: msg.open_deg,
        close_deg: msg.close_deg,
        degraded: msg.flags & ValveCommand::DEGRADED != 0,
        clearance_flag: msg.flags & ValveCommand::CLEARANCE != 0,
    };
    let gas = msg.gas().map(|(force_n, tau_s)| Blowdown {
        delta_p_pa: force_n,
        head_area_m2: 1.0,
        tau_s,
    });
    (targets, gas)
}

/// The wire event of one measured transition.
pub fn event_message(r: &EventRecord) -> ValveEvent {
    let mut e = ValveEvent {
        cycle: r.cycle,
        target_deg: r.target_deg,
        command_s: r.command_s,
        command_deg: r.command_deg,
        energy_j: r.energy_j,
        gas_force_n: r.gas_force_n,
        valve_index: r.valve_index as u32,
        ..ValveEvent::default()
    };
    e.set_kind(match r.kind {
        EventKind::Open => TransitionKind::Open,
        EventKind::Close => TransitionKind::Close,
    });
    e.set_depart_deg(r.depart_deg);
    e.set_touch_deg(r.touch_deg);
    e.set_actual_deg(r.actual_deg);
    e.set_timing_error_deg(r.timing_error_deg);
    e.set_release_delay_ms(r.release_delay_ms);
    e.set_transition_ms(r.transition_ms);
    e.set_contact_velocity_mps(r.contact_velocity_mps);
    let f = &r.failures;
    for (bit, on) in [
        (ValveEvent::NOT_HELD, f.not_held),
        (ValveEvent::NO_CATCH, f.no_catch),
        (ValveEvent::BOUNCE, f.bounce),
        (ValveEvent::LATE, f.late),
    ] {
        if on {
            e.failures |= bit;
        }
    }
    if r.degraded {
        e.flags |= ValveEvent::DEGRADED;
    }
    if r.clearance_flag {
        e.flags |= ValveEvent::CLEARANCE;
    }
    e
}

/// The record of a received event; `valve` is its name (`c1.in1`).
pub fn event_record(e: &ValveEvent, valve: &str) -> Result<EventRecord, FieldError> {
    let kind = match e.kind()? {
        TransitionKind::Open => EventKind::Open,
        TransitionKind::Close => EventKind::Close,
    };
    Ok(EventRecord {
        valve_index: e.valve_index as usize,
        valve: valve.to_string(),
        cycle: e.cycle,
        kind,
        target_deg: e.target_deg,
        command_s: e.command_s,
        command_deg: e.command_deg,
        depart_deg: e.depart_deg(),
        touch_deg: e.touch_deg(),
        actual_deg: e.actual_deg(),
        timing_error_deg: e.timing_error_deg(),
        release_delay_ms: e.release_delay_ms(),
        transition_ms: e.transition_ms(),
        contact_velocity_mps: e.contact_velocity_mps(),
        energy_j: e.energy_j,
        gas_force_n: e.gas_force_n,
        degraded: e.flags & ValveEvent::DEGRADED != 0,
        clearance_flag: e.flags & ValveEvent::CLEARANCE != 0,
        failures: Failures {
            not_held: e.failures & ValveEvent::NOT_HELD != 0,
            no_catch: e.failures & ValveEvent::NO_CATCH != 0,
            bounce: e.failures & ValveEvent::BOUNCE != 0,
            late: e.failures & ValveEvent::LATE != 0,
        },
    })
}
