//! The crank-angle scheduler process: it plans every cycle, sends each valve its commands and
//! the crank, collects the valves' transitions and heartbeats, and reports what happened,
//! including what did not arrive.
//!
//! Virtual time: per cycle, the commands of the cycle, then a grant up to the cycle's end; the
//! next cycle starts when every live valve has acknowledged. A valve that does not acknowledge
//! within [`SchedulerOptions::ack_timeout`] is taken as down (its process died) and no longer
//! waited for until it announces itself again (a restarted process).
//!
//! Real time: the engine turns with the wall clock; commands go out at least
//! [`SchedulerOptions::lookahead_cycles`] cycles and [`SchedulerOptions::lookahead`] ahead, the
//! crank every [`SchedulerOptions::crank_period`].

use std::time::{Duration, Instant};

use camless_bus::{
    CrankState, EpochAck, Health, HealthState, Receiver, Sender, SenderGaps, Stream, Transport,
    ValveCommand, ValveEvent, Wake,
};
use camless_engine::{OperatingPoint, Scheduler, ValveCounts, ValveKind, CYCLE_DEG};
use camless_enginesim::{EventRecord, Figures};
use serde::Serialize;

use crate::convert::{command_message, event_record};
use crate::spec::{Clock, RunSpec};
use crate::ServiceError;

/// How the scheduler runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SchedulerOptions {
    /// Every valve must announce itself within this (processes start, design their
    /// controllers).
    pub ready_timeout: Duration,
    /// Virtual time: a valve that does not acknowledge an epoch within this is taken as down.
    pub ack_timeout: Duration,
    /// Real time: stop after this long (`None`: after the run's cycles, or on a signal).
    pub duration: Option<Duration>,
    /// Real time: period of the crank state.
    pub crank_period: Duration,
    /// Real time: cycles the commands go out ahead of their cycle, at least.
    pub lookahead_cycles: u64,
    /// Real time: and at least this long ahead (two crank periods and more), so a scheduler
    /// that sleeps a crank period between messages is never late with a command.
    pub lookahead: Duration,
    /// Period of the status callback after the first (`None`: only the first, at the start).
    pub status_period: Option<Duration>,
    /// Take over a run under way from a scheduler that died: the engine's time and each
    /// valve's last commanded cycle come from the valves' heartbeats, and each valve is sent
    /// only the cycles after its last.
    pub resume: bool,
}

impl Default for SchedulerOptions {
    fn default() -> Self {
        Self {
            ready_timeout: Duration::from_secs(60),
            ack_timeout: Duration::from_secs(5),
            duration: None,
            crank_period: Duration::from_millis(50),
            lookahead_cycles: 2,
            lookahead: Duration::from_millis(150),
            status_period: Some(Duration::from_secs(1)),
            resume: false,
        }
    }
}

/// How long a resumed scheduler listens for the heartbeats of the valves under way before it
/// takes over without the ones not heard (they beat every 250 ms).
const RESUME_LISTEN: Duration = Duration::from_millis(600);

/// One valve, as the scheduler saw it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValveStatus {
    pub index: usize,
    pub valve: String,
    pub kind: ValveKind,
    /// Transitions commanded (two per event sent).
    pub commanded: u64,
    /// Transitions reported.
    pub reported: u64,
    /// Commanded transitions that never arrived (the valve was down, or did not fly them).
    pub missing: u64,
    /// During the run: commanded transitions not reported yet (0 in the final report).
    pub pending: u64,
    /// Valve processes seen (1, plus one per restart).
    pub processes: u64,
    /// Epochs the valve was waited for in vain (virtual time).
    pub down_epochs: u64,
    /// Lost or reordered messages on the valve's event stream.
    pub event_gaps: u64,
    /// The valve's own count of lost or reordered crank and command messages.
    pub valve_gaps: u64,
    /// Real time: transitions the valve computed late (from its heartbeats).
    pub missed_deadlines: u64,
    /// The last state the valve reported.
    pub state: String,
    #[serde(flatten)]
    pub figures: Figures,
}

/// What a run of the service measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ServiceReport {
    pub engine: String,
    pub clock: Clock,
    pub rpm: f64,
    pub load: f64,
    /// Cycles planned and sent.
    pub cycles: u64,
    pub seed: u64,
    pub controller: String,
    pub scenario: String,
    /// Engine time covered [s].
    pub engine_s: f64,
    /// Wall time of the run, from the first command to the last acknowledgement [s].
    pub wall_s: f64,
    /// `engine_s / wall_s`.
    pub real_time_factor: f64,
    pub scheduler: String,
    pub valves: Vec<ValveStatus>,
    pub total: Figures,
    /// Over all valves.
    pub missing: u64,
    pub lost_messages: u64,
    pub missed_deadlines: u64,
    pub restarts: u64,
    /// The cycle this scheduler took the run over at (`None`: it ran it from the start). Its
    /// figures cover the transitions it received, from then on.
    pub resumed_at_cycle: Option<u64>,
    /// Resumed in real time: cycles no valve was commanded for while no scheduler ran.
    pub cycles_not_commanded: u64,
    /// Every transition received, in valve order then time (not serialised with the report).
    #[serde(skip)]
    pub events: Vec<EventRecord>,
}

struct Valve<T: Transport> {
    commands: T::Tx<ValveCommand>,
    events: T::Rx<ValveEvent>,
    acks: T::Rx<EpochAck>,
    health: T::Rx<Health>,
    records: Vec<EventRecord>,
    acked_s: f64,
    up: bool,
    announced: bool,
    pids: Vec<u32>,
    commanded: u64,
    /// Open angles of the events sent [deg] (a real-time stop cancels the later ones).
    sent_open_deg: Vec<f64>,
    down_epochs: u64,
    missed_deadlines: u64,
    valve_gaps: u64,
    state: Option<HealthState>,
    name: String,
    kind: ValveKind,
    /// Sequence check of the event stream (a restarted valve process is a new sender).
    event_seq: SenderGaps,
    /// The last cycle the valve says it has a command for (its heartbeats; -1: none).
    last_cycle: i64,
    /// The valve's last heartbeat: its engine time then, and when it was read.
    heartbeat: Option<(f64, Instant)>,
    /// The first cycle this scheduler commanded the valve for: transitions of earlier cycles
    /// (a predecessor's commands, flown after a resume) are received but not counted against
    /// what this scheduler commanded.
    first_own_cycle: Option<u64>,
}

/// Runs the scheduler of `spec` until its cycles are done (virtual time, or real time without a
/// duration), its duration passed, or a termination signal; `status` is called once every
/// valve has announced itself (engine time 0), then every [`SchedulerOptions::status_period`]
/// (if any: the statuses are computed over every transition so far, work a run without a live
/// table should not pay for)
/// with the valves so far and the engine time.
pub fn run_scheduler<T: Transport>(
    transport: &T,
    spec: &RunSpec,
    options: &SchedulerOptions,
    status: &mut dyn FnMut(&[ValveStatus], f64),
) -> Result<ServiceReport, ServiceError> {
    let e = &spec.engine_id;
    let ids = spec.valve_ids()?;
    let kinds = spec.engine.valve_ids();
    let mut crank_tx = transport.sender(&Stream::crank(e))?;
    let mut valves: Vec<Valve<T>> = Vec::with_capacity(ids.len());
    for (vid, kind) in ids.iter().zip(&kinds) {
        valves.push(Valve {
            events: transport.receiver(&Stream::event(e, vid))?,
            acks: transport.receiver(&Stream::ack(e, vid))?,
            health: transport.receiver(&Stream::health(e, vid))?,
            commands: transport.sender(&Stream::command(e, vid))?,
            records: Vec::new(),
            acked_s: f64::NEG_INFINITY,
            up: false,
            announced: false,
            pids: Vec::new(),
            commanded: 0,
            sent_open_deg: Vec::new(),
            down_epochs: 0,
            missed_deadlines: 0,
            valve_gaps: 0,
            state: None,
            name: vid.as_str().to_string(),
            kind: kind.kind,
            event_seq: SenderGaps::new(options.resume),
            last_cycle: -1,
            heartbeat: None,
            first_own_cycle: None,
        });
    }
    let names: Vec<String> = ids.iter().map(|v| v.as_str().to_string()).collect();

    // Every valve announces itself once its receivers exist. A resumed scheduler listens to
    // the heartbeats of the valves of the run under way for a while (they beat every 250 ms);
    // one that is not heard (restarting itself) is sent every cycle from the resume on and
    // drops what it already has.
    let started = Instant::now();
    while valves.iter().any(|v| !v.announced) {
        if options.resume && started.elapsed() > RESUME_LISTEN && valves.iter().any(|v| v.announced)
        {
            break;
        }
        if started.elapsed() > options.ready_timeout {
            let missing: Vec<&str> = valves
                .iter()
                .filter(|v| !v.announced)
                .map(|v| v.name.as_str())
                .collect();
            return Err(ServiceError::NotReady {
                waited_s: options.ready_timeout.as_secs_f64(),
                missing: missing.join(", "),
            });
        }
        if transport.wait(Duration::from_millis(50))? == Wake::Terminate {
            return Err(ServiceError::NotReady {
                waited_s: started.elapsed().as_secs_f64(),
                missing: "(terminated while waiting)".into(),
            });
        }
        drain(&mut valves, &names, f64::NEG_INFINITY)?;
    }

    // Everyone is there: say so (engine time 0).
    status(&statuses(&valves, &[], false), 0.0);
    let mut scheduler = Scheduler::new(spec.engine.clone(), spec.engine.valve_timing())?;
    let point = OperatingPoint {
        rpm: spec.op.rpm,
        load: spec.op.load,
    };
    // Plan once before the clock starts: an exhaust placement the load must be limited for
    // takes the scheduler a few tenths of a second the first time (memoised after), which in
    // real time would make the first cycle's commands late.
    scheduler.plan(0, point)?;
    let crank = spec.crank()?;
    // Where this scheduler starts: at cycle 0 and engine time 0, or, resumed, at the first
    // cycle some valve has no command for and at the engine time the valves keep (the
    // freshest heartbeat: each lags by the time it waited to be read, none leads).
    let heard = valves.iter().filter(|v| v.announced);
    let (first_cycle, engine_start_s) = if options.resume {
        // A valve with no command yet (a restarted process that has not been sent one) gets
        // everything from there on; it does not take the resume back to cycle 0.
        let first = heard
            .clone()
            .filter(|v| v.last_cycle >= 0)
            .map(|v| v.last_cycle + 1)
            .min()
            .unwrap_or(0) as u64;
        let now_s = match spec.clock {
            Clock::Virtual => crank.time_at(CYCLE_DEG * first as f64),
            Clock::Real => heard
                .filter_map(|v| v.heartbeat)
                .map(|(t, read)| t + read.elapsed().as_secs_f64())
                .fold(0.0, f64::max),
        };
        (first, now_s)
    } else {
        (0, 0.0)
    };
    let resumed_at_cycle = options.resume.then_some(first_cycle);
    let mut cycles_not_commanded = 0;
    let own_start = Instant::now();
    // Engine time is `wall.elapsed()` in real time.
    let wall = own_start
        .checked_sub(Duration::from_secs_f64(match spec.clock {
            Clock::Real => engine_start_s,
            Clock::Virtual => 0.0,
        }))
        .unwrap_or(own_start);
    let mut last_status = Instant::now();
    let mut planned = first_cycle;
    let crank_state = |c: u64, flags: u32, grant: f64| CrankState {
        time_s: crank.time_at(CYCLE_DEG * c as f64),
        angle_deg: CYCLE_DEG * c as f64,
        rpm: spec.op.rpm,
        granted_until_s: grant,
        cycle: c as i64,
        flags,
        ..CrankState::default()
    };

    match spec.clock {
        Clock::Virtual => {
            for c in first_cycle..spec.op.cycles {
                let plan = scheduler.plan_cycle(c, point)?;
                planned = c + 1;
                for cmd in &plan.commands {
                    send_command(&mut valves[cmd.valve_index], cmd);
                }
                let grant = crank.time_at(CYCLE_DEG * (c + 1) as f64);
                crank_tx.send(crank_state(c, CrankState::VIRTUAL, grant))?;
                if !await_acks(transport, &mut valves, &names, grant, options)? {
                    break;
                }
                if options
                    .status_period
                    .is_some_and(|p| last_status.elapsed() >= p)
                {
                    last_status = Instant::now();
                    status(&statuses(&valves, &[], false), grant);
                }
            }
            let end = crank.time_at(CYCLE_DEG * planned as f64);
            crank_tx.send(crank_state(
                planned,
                CrankState::VIRTUAL | CrankState::STOP,
                end,
            ))?;
            await_stopped(transport, &mut valves, &names, options.ack_timeout)?;
        }
        Clock::Real => {
            let mut last_crank: Option<Instant> = None;
            let cycle_s = crank.time_at(CYCLE_DEG);
            let lookahead_cycles = options
                .lookahead_cycles
                .max((options.lookahead.as_secs_f64() / cycle_s).ceil() as u64);
            // Resumed after an outage: a cycle that starts sooner than the lookahead is not
            // commanded (its events would come too late to be flown on time; and this clock
            // may lag the valves' by the time a heartbeat waited to be read).
            if options.resume {
                let soonest_s = wall.elapsed().as_secs_f64() + options.lookahead.as_secs_f64();
                while planned < spec.op.cycles
                    && crank.time_at(CYCLE_DEG * planned as f64) < soonest_s
                {
                    cycles_not_commanded += 1;
                    planned += 1;
                }
            }
            loop {
                let now_s = wall.elapsed().as_secs_f64();
                let angle = crank.angle_at(now_s);
                let cycle_now = (angle / CYCLE_DEG).floor().max(0.0) as u64;
                let done =
                    planned >= spec.op.cycles && now_s >= crank.time_at(CYCLE_DEG * planned as f64);
                // The duration is engine time: a resumed scheduler ends the run when the first
                // would have.
                let timed_out = options.duration.is_some_and(|d| now_s >= d.as_secs_f64());
                if done || timed_out {
                    break;
                }
                while planned < spec.op.cycles && planned <= cycle_now + lookahead_cycles {
                    let plan = scheduler.plan_cycle(planned, point)?;
                    for cmd in &plan.commands {
                        send_command(&mut valves[cmd.valve_index], cmd);
                    }
                    planned += 1;
                }
                if last_crank.is_none_or(|t| t.elapsed() >= options.crank_period) {
                    last_crank = Some(Instant::now());
                    crank_tx.send(CrankState {
                        time_s: now_s,
                        angle_deg: angle,
                        rpm: spec.op.rpm,
                        cycle: cycle_now as i64,
                        ..CrankState::default()
                    })?;
                }
                if options
                    .status_period
                    .is_some_and(|p| last_status.elapsed() >= p)
                {
                    last_status = Instant::now();
                    status(&statuses(&valves, &[], false), now_s);
                }
                if transport.wait(options.crank_period)? == Wake::Terminate {
                    break;
                }
                drain(&mut valves, &names, f64::NEG_INFINITY)?;
            }
            let now_s = wall.elapsed().as_secs_f64();
            // Events the stop cancels (not yet begun) are not commanded after all: the valves
            // drop them by the same rule.
            let stop_deg = crank.angle_at(now_s);
            for v in valves.iter_mut() {
                let cancelled = v.sent_open_deg.iter().filter(|&&d| d > stop_deg).count();
                v.commanded -= 2 * cancelled as u64;
            }
            crank_tx.send(CrankState {
                time_s: now_s,
                angle_deg: stop_deg,
                rpm: spec.op.rpm,
                flags: CrankState::STOP,
                ..CrankState::default()
            })?;
            await_stopped(transport, &mut valves, &names, Duration::from_millis(500))?;
        }
    }
    drain(&mut valves, &names, f64::NEG_INFINITY)?;
    // What this scheduler ran: its own wall time, and the engine time it covered.
    let wall_s = own_start.elapsed().as_secs_f64();
    let engine_s = match spec.clock {
        Clock::Virtual => crank.time_at(CYCLE_DEG * planned as f64) - engine_start_s,
        Clock::Real => wall.elapsed().as_secs_f64() - engine_start_s,
    };

    let diagnostics = scheduler.diagnostics();
    let counts: Vec<ValveCounts> = (0..valves.len())
        .map(|k| diagnostics.per_valve.get(k).copied().unwrap_or_default())
        .collect();
    let list = statuses(&valves, &counts, true);
    let events: Vec<EventRecord> = valves.iter().flat_map(|v| v.records.clone()).collect();
    let all: Vec<&EventRecord> = events.iter().collect();
    Ok(ServiceReport {
        engine: spec.engine.name.clone(),
        clock: spec.clock,
        rpm: spec.op.rpm,
        load: spec.op.load,
        cycles: planned,
        seed: spec.op.seed,
        controller: spec.controller.name().to_string(),
        scenario: spec.scenario.name.clone(),
        engine_s,
        wall_s,
        real_time_factor: if wall_s > 0.0 { engine_s / wall_s } else { 0.0 },
        scheduler: diagnostics.to_string(),
        total: Figures::of(&all, &diagnostics.total),
        missing: list.iter().map(|v| v.missing).sum(),
        lost_messages: list.iter().map(|v| v.event_gaps + v.valve_gaps).sum(),
        missed_deadlines: list.iter().map(|v| v.missed_deadlines).sum(),
        restarts: list.iter().map(|v| v.processes.saturating_sub(1)).sum(),
        resumed_at_cycle,
        cycles_not_commanded,
        valves: list,
        events,
    })
}

/// Sends one command; a valve whose buffer stays full (its process is gone) is taken as down,
/// and the transitions count as commanded (and so as missing, unless they arrive).
fn send_command<T: Transport>(valve: &mut Valve<T>, cmd: &camless_engine::ValveCommand) {
    // A resumed scheduler: the valve has this cycle from the one before.
    if (cmd.cycle as i64) <= valve.last_cycle {
        return;
    }
    valve.first_own_cycle.get_or_insert(cmd.cycle);
    valve.commanded += 2;
    valve.sent_open_deg.push(cmd.open_deg);
    if valve.commands.send(command_message(cmd)).is_err() {
        valve.up = false;
    }
}

/// Waits until every live valve has acknowledged `grant`; `false` on a termination signal.
fn await_acks<T: Transport>(
    transport: &T,
    valves: &mut [Valve<T>],
    names: &[String],
    grant: f64,
    options: &SchedulerOptions,
) -> Result<bool, ServiceError> {
    let since = Instant::now();
    loop {
        drain(valves, names, grant)?;
        if valves.iter().all(|v| !v.up || v.acked_s >= grant) {
            return Ok(true);
        }
        if since.elapsed() > options.ack_timeout {
            for v in valves.iter_mut().filter(|v| v.up && v.acked_s < grant) {
                v.up = false;
                v.down_epochs += 1;
            }
            return Ok(true);
        }
        if transport.wait(Duration::from_millis(100))? == Wake::Terminate {
            return Ok(false);
        }
    }
}

/// Waits (at most `limit`) until every live valve has reported its last transitions and that
/// it stops (its last heartbeat follows its last event).
fn await_stopped<T: Transport>(
    transport: &T,
    valves: &mut [Valve<T>],
    names: &[String],
    limit: Duration,
) -> Result<(), ServiceError> {
    let since = Instant::now();
    loop {
        drain(valves, names, f64::NEG_INFINITY)?;
        let running = valves
            .iter()
            .any(|v| v.up && v.state != Some(HealthState::Stopping));
        if !running || since.elapsed() > limit {
            return Ok(());
        }
        transport.wait(Duration::from_millis(50))?;
    }
}

/// Takes every waiting event, acknowledgement and heartbeat.
fn drain<T: Transport>(
    valves: &mut [Valve<T>],
    names: &[String],
    grant: f64,
) -> Result<(), ServiceError> {
    for (k, v) in valves.iter_mut().enumerate() {
        while let Some(e) = v.events.try_recv()? {
            v.event_seq.observe(e.header.seq);
            v.records.push(event_record(&e, &names[k])?);
        }
        while let Some(a) = v.acks.try_recv()? {
            v.acked_s = v.acked_s.max(a.ack_until_s);
        }
        while let Some(h) = v.health.try_recv()? {
            let state = h.state()?;
            if !v.pids.contains(&h.process_id) {
                // A new process (a restart): it cannot have seen the grant sent before it
                // existed, so it is waited for from the next one on.
                v.pids.push(h.process_id);
                v.acked_s = grant;
            }
            v.announced = true;
            v.up = true;
            v.state = Some(state);
            v.last_cycle = v.last_cycle.max(h.last_cycle);
            v.heartbeat = Some((h.heartbeat_s, Instant::now()));
            v.missed_deadlines = v.missed_deadlines.max(h.missed_deadlines);
            v.valve_gaps = v.valve_gaps.max(h.gaps_seen);
        }
    }
    Ok(())
}

/// The valves' status; before the end (`done` false) what has not arrived yet is `pending`,
/// at the end it is `missing`.
fn statuses<T: Transport>(
    valves: &[Valve<T>],
    counts: &[ValveCounts],
    done: bool,
) -> Vec<ValveStatus> {
    valves
        .iter()
        .enumerate()
        .map(|(k, v)| {
            let refs: Vec<&EventRecord> = v.records.iter().collect();
            let own = v.first_own_cycle.unwrap_or(u64::MAX);
            let reported = v.records.iter().filter(|r| r.cycle >= own).count() as u64;
            ValveStatus {
                index: k,
                valve: v.name.clone(),
                kind: v.kind,
                commanded: v.commanded,
                reported,
                missing: if done {
                    v.commanded.saturating_sub(reported)
                } else {
                    0
                },
                pending: if done {
                    0
                } else {
                    v.commanded.saturating_sub(reported)
                },
                processes: v.pids.len() as u64,
                down_epochs: v.down_epochs,
                event_gaps: v.event_seq.gaps(),
                valve_gaps: v.valve_gaps,
                missed_deadlines: v.missed_deadlines,
                state: v.state.map_or("unknown", state_name).to_string(),
                figures: Figures::of(&refs, &counts.get(k).copied().unwrap_or_default()),
            }
        })
        .collect()
}

fn state_name(s: HealthState) -> &'static str {
    match s {
        HealthState::Starting => "starting",
        HealthState::Holding => "holding",
        HealthState::Running => "running",
        HealthState::Faulted => "faulted",
        HealthState::Stopping => "stopped",
    }
}
