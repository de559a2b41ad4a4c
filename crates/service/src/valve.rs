//! One valve controller process: it receives its commands and the crank, flies its events with
//! the simulation's [`ValveRunner`] (the plant behind the actuator is the simulated one today),
//! and reports every transition, its epoch acknowledgements and heartbeats.
//!
//! An event is flown once the valve knows the event after it (whose opening bounds the closing's
//! measuring window), or knows there is none (the scheduler's stop): exactly what the in-process
//! simulation does, so both give the same transitions.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use camless_bus::{
    CrankState, EpochAck, Health, HealthState, Receiver, Sender, SenderGaps, Stream, TraceBatch,
    TraceSample as BusTraceSample, Transport, ValveCommand, ValveEvent, Wake,
};
use camless_engine::{Blowdown, OperatingPoint};
use camless_enginesim::{
    first_planned_gas, plain_world, valve_bench, valve_world, EventRecord, EventTargets,
    ValveMemory, ValveRunner,
};
use camless_testbench::{DesignCache, TransitionTrace};

use crate::convert::{event_message, targets_of};
use crate::spec::{Clock, RunSpec};
use crate::ServiceError;

/// How a valve process runs.
#[derive(Debug, Clone)]
pub struct ValveOptions {
    /// The process was restarted after a crash: it finds the armature at rest in the neutral
    /// position and starts up onto the closed seat before it flies anything; events whose
    /// opening was due before it holds again are not flown (the scheduler reports them missing).
    pub restarted: bool,
    /// Heartbeat period.
    pub heartbeat: Duration,
    /// Real time: a transition is computed (as one batch: the simulated plant and the
    /// controller over its whole window) once the wall clock is this close to its command
    /// instant, so waking up a little late costs nothing and a stall of the machine shorter
    /// than this costs no deadline (60 ms by default: at 15 ms, stalls of 24-42 ms missed
    /// deadlines in 3 of 5 runs at 6000 rpm; at 60 ms a 46.6 ms stall missed none,
    /// docs/service.md). Commands arrive at least 150 ms ahead, so the next event is known.
    pub lead: Duration,
    /// Real time: a transition whose batch begins later than this after its command instant
    /// counts as a missed deadline (the valve has fallen behind the engine).
    pub deadline: Duration,
    /// With no message from the scheduler for this long the valve stops (an orphan).
    pub orphan_timeout: Duration,
    /// Publish every transition's loop as trace batches (for dashboards and recorders; costs
    /// some CPU per transition, changes no result).
    pub trace: bool,
    /// Called once, when the controller is designed and the valve is about to fly its first
    /// event: a real-time run's binary raises the process to real-time priority here (the
    /// design's seconds of CPU at that priority would trip the kernel's real-time throttling,
    /// which stops every real-time thread for tens of milliseconds).
    pub on_ready: Option<fn()>,
    /// The valve's memory file ([`ValveMemory`], TOML): loaded before the first event if it
    /// exists, written every [`MEMORY_SAVE_EVENTS`] events and at the end (through a file
    /// beside it and a rename, so a crash never leaves half a file). What the valve has
    /// learned of itself (its running timing estimates, the learning controller's table)
    /// survives a restart of the process.
    pub memory: Option<PathBuf>,
}

impl Default for ValveOptions {
    fn default() -> Self {
        Self {
            restarted: false,
            heartbeat: Duration::from_millis(250),
            lead: Duration::from_millis(60),
            deadline: Duration::from_millis(1),
            orphan_timeout: Duration::from_secs(30),
            trace: false,
            on_ready: None,
            memory: None,
        }
    }
}

/// A valve writes its memory after this many events (and at the end): a crash loses at most
/// that much of what it learned (the learning settles in three cycles, docs/control.md).
pub const MEMORY_SAVE_EVENTS: u64 = 10;

/// Longest start-up from neutral [s] before the valve reports itself faulted.
const START_UP_LIMIT_S: f64 = 0.5;

/// What a valve process did.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct ValveSummary {
    /// Transitions flown and reported.
    pub transitions: u64,
    /// Events received but not flown (a restarted valve's, due before it held again).
    pub not_flown: u64,
    /// Real time: transitions computed later than the deadline after their instant.
    pub missed_deadlines: u64,
    /// Real time: the latest a transition's batch began after its instant [s] (0 if none was
    /// late), and the engine time it happened at: misses of many valves at one instant are a
    /// stall of the machine, not of the valve.
    pub worst_lateness_s: f64,
    pub worst_lateness_at_s: f64,
    /// Messages lost or reordered on the crank and command streams.
    pub gaps: u64,
    /// Start-up from neutral after a restart [s].
    pub start_up_s: Option<f64>,
    /// The scheduler stopped the run (rather than a signal or an orphan timeout).
    pub stopped_by_scheduler: bool,
}

struct Ports<T: Transport> {
    crank: T::Rx<CrankState>,
    commands: T::Rx<ValveCommand>,
    events: T::Tx<ValveEvent>,
    acks: T::Tx<EpochAck>,
    health: T::Tx<Health>,
    trace: T::Tx<TraceBatch>,
}

/// Everything the loop keeps between wake-ups.
struct State {
    index: usize,
    name: String,
    /// A write of the memory file has failed (said once).
    memory_write_failed: bool,
    queue: VecDeque<EventTargets>,
    gas: Option<Blowdown>,
    received_any: bool,
    /// Latest crank state and when it arrived.
    crank: Option<(CrankState, Instant)>,
    /// Real time: engine time = time since `origin` minus this offset, the least of (arrival
    /// minus engine time) over every crank state received: the least delayed message gives
    /// the truest offset, so a message drained late (the valve was busy) cannot set the
    /// valve's clock back and make it look late afterwards.
    origin: Instant,
    clock_offset_s: Option<f64>,
    virtual_time: bool,
    /// The latest virtual-time grant not yet acknowledged.
    pending_grant: Option<f64>,
    stop: bool,
    last_heard: Instant,
    last_heartbeat: Option<Instant>,
    summary: ValveSummary,
    health_state: HealthState,
    last_command_seq: u64,
    /// The last cycle a command was received for: a resumed scheduler sends the cycles after
    /// the one each valve reports, and anything not newer is a duplicate, dropped.
    last_cycle: Option<u64>,
    /// Sequence checks of the crank and command streams: from sequence 1 for a valve there
    /// from the start, from the first message seen for a restarted one (it joins streams
    /// already under way); a resumed scheduler is a new sender, from 1 again.
    crank_seq: SenderGaps,
    command_seq: SenderGaps,
}

/// Runs valve `index` of `spec` until the scheduler stops the run, a termination signal, or
/// the orphan timeout.
pub fn run_valve<T: Transport>(
    transport: &T,
    spec: &RunSpec,
    index: usize,
    options: &ValveOptions,
) -> Result<ValveSummary, ServiceError> {
    let ids = spec.valve_ids()?;
    let engine_ids = spec.engine.valve_ids();
    let (Some(vid), Some(engine_vid)) = (ids.get(index), engine_ids.get(index)) else {
        return Err(ServiceError::NoSuchValve {
            index,
            count: ids.len(),
        });
    };
    // A memory this valve would refuse stops it before it announces itself.
    let memory = match options.memory.as_deref() {
        Some(path) => load_memory(path, vid.as_str(), spec)?,
        None => None,
    };
    let e = &spec.engine_id;
    // Receivers first: a receiver only gets what is sent after it exists.
    let mut ports = Ports::<T> {
        crank: transport.receiver(&Stream::crank(e))?,
        commands: transport.receiver(&Stream::command(e, vid))?,
        events: transport.sender(&Stream::event(e, vid))?,
        acks: transport.sender(&Stream::ack(e, vid))?,
        health: transport.sender(&Stream::health(e, vid))?,
        trace: transport.sender(&Stream::trace(e, vid))?,
    };
    let mut st = State {
        index,
        name: vid.as_str().to_string(),
        queue: VecDeque::new(),
        gas: None,
        received_any: false,
        crank: None,
        origin: Instant::now(),
        clock_offset_s: None,
        virtual_time: spec.clock == Clock::Virtual,
        pending_grant: None,
        stop: false,
        last_heard: Instant::now(),
        last_heartbeat: None,
        summary: ValveSummary::default(),
        health_state: HealthState::Starting,
        last_command_seq: 0,
        last_cycle: None,
        crank_seq: SenderGaps::new(options.restarted),
        command_seq: SenderGaps::new(options.restarted),
        memory_write_failed: false,
    };
    // The controller design takes a while: make it before announcing the valve, for the gas
    // force the valve expects from its own plan of the first cycles. The first command decides;
    // a different gas force than expected means a second design (the same design from the same
    // world either way, so the transitions do not depend on the guess).
    let plain = plain_world(&spec.scenario, spec.op.seed);
    let timing = spec.engine.valve_timing();
    let expected_world = valve_world(
        &plain,
        engine_vid.kind,
        expected_gas(spec, index)?.as_ref(),
        &timing,
    );
    let designs = DesignCache::new();
    let (expected_bench, _) = valve_bench(&expected_world, &plain, spec.controller, &designs)?;
    st.heartbeat(&mut ports, options, true);

    // Until the first command (or the stop) the valve only holds: its world depends on the
    // gas force the first command brings. A restarted valve also waits for the crank, to know
    // when it came back.
    while !(st.stop || (st.received_any && (!options.restarted || st.crank.is_some()))) {
        // Nothing to fly yet: every grant is done at once.
        if let Some(grant) = st.pending_grant.take() {
            st.ack(&mut ports, grant)?;
        }
        if !st.poll(transport, &mut ports, options, None)? {
            return Ok(st.summary);
        }
    }

    let world = valve_world(&plain, engine_vid.kind, st.gas.as_ref(), &timing);
    let redesigned;
    let bench = if world == expected_world {
        &expected_bench
    } else {
        redesigned = valve_bench(&world, &plain, spec.controller, &designs)?.0;
        &redesigned
    };
    let gas_at_open_n = st.gas.map_or(0.0, |g| g.force_at_evo_n());
    let mut runner = ValveRunner::new(
        bench,
        index,
        &st.name,
        spec.crank()?,
        gas_at_open_n,
        spec.window_s(),
        spec.engine.timing.checking_lift_mm * 1e-3,
    )?;
    runner.set_tracing(options.trace);
    if let (Some(path), Some(memory)) = (options.memory.as_deref(), memory) {
        runner.restore(&memory).map_err(|e| memory_error(path, e))?;
        let flights = memory.learned.towards_upper.cycles + memory.learned.towards_lower.cycles;
        eprintln!(
            "valve {}: goes on from its memory {} ({} {} flights learned)",
            st.name,
            path.display(),
            flights,
            memory.controller
        );
    }
    drive(transport, &mut ports, st, &mut runner, spec, options)
}

fn memory_error(path: &Path, e: impl std::fmt::Display) -> ServiceError {
    ServiceError::Memory {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Reads a valve memory file (TOML), refusing a bad one with what is wrong in it.
fn read_memory(path: &Path) -> Result<ValveMemory, ServiceError> {
    let text = std::fs::read_to_string(path).map_err(|e| memory_error(path, e))?;
    toml::from_str(&text).map_err(|e| memory_error(path, e))
}

/// The memory of valve `valve` in the run `spec` from `path`: `None` if there is no such file
/// yet, an error if it is not a memory or one of another valve, plant (seed) or controller.
pub fn load_memory(
    path: &Path,
    valve: &str,
    spec: &RunSpec,
) -> Result<Option<ValveMemory>, ServiceError> {
    if !path.exists() {
        return Ok(None);
    }
    let memory = read_memory(path)?;
    memory
        .check(valve, spec.op.seed, spec.controller.name())
        .map_err(|e| memory_error(path, e))?;
    Ok(Some(memory))
}

/// Writes a valve memory file: to a file beside it first, then renamed over it, so that a
/// crash in between leaves the old memory whole.
fn write_memory(path: &Path, memory: &ValveMemory) -> Result<(), ServiceError> {
    let text = toml::to_string(memory).map_err(|e| memory_error(path, e))?;
    let mut partial = path.as_os_str().to_owned();
    partial.push(".partial");
    let partial = PathBuf::from(partial);
    std::fs::write(&partial, text).map_err(|e| memory_error(&partial, e))?;
    std::fs::rename(&partial, path).map_err(|e| memory_error(path, e))
}

/// What a valve process drives: one valve's actuator under its controller, flying each
/// transition when told and reporting what it measured. The simulation's [`ValveRunner`] (the
/// actuator model with the testbench's sensors and the `ValveController`) is the one
/// implementation today; a hardware driver would implement it over the real coils and
/// sensors with the same controller, which sees only measurements and issues only coil
/// voltages either way. The process loop below knows only this trait.
pub trait ValveActuator {
    /// The actuator's clock [s] (simulated time, or the hardware's).
    fn time_s(&self) -> f64;
    /// When the opening of `event` is to be commanded, from the running estimates [s].
    fn open_command_s(&self, event: &EventTargets) -> f64;
    /// When its closing is to be commanded [s].
    fn close_command_s(&self, event: &EventTargets) -> f64;
    /// The opening of `event`: commanded at its instant, measured over its window.
    fn open(&mut self, event: &EventTargets) -> EventRecord;
    /// Its closing; `next` bounds the measuring window.
    fn close(&mut self, event: &EventTargets, next: Option<&EventTargets>) -> EventRecord;
    /// Holds the valve where it is until `t_s`.
    fn hold_until(&mut self, t_s: f64);
    /// From rest in the neutral position onto the closed seat, at `t_s`: the start-up time, or
    /// `None` if it did not hold within `limit_s`.
    fn restart_from_neutral(&mut self, t_s: f64, limit_s: f64) -> Option<f64>;
    /// The loop of the last transition, when the actuator records it.
    fn last_trace(&self) -> Option<&TransitionTrace> {
        None
    }
    /// What the valve has learned of itself, to be saved.
    fn memory(&self) -> Option<ValveMemory> {
        None
    }
}

impl ValveActuator for ValveRunner<'_> {
    fn time_s(&self) -> f64 {
        self.session().plant_state().time_s
    }
    fn open_command_s(&self, event: &EventTargets) -> f64 {
        ValveRunner::open_command_s(self, event)
    }
    fn close_command_s(&self, event: &EventTargets) -> f64 {
        ValveRunner::close_command_s(self, event)
    }
    fn open(&mut self, event: &EventTargets) -> EventRecord {
        ValveRunner::open(self, event)
    }
    fn close(&mut self, event: &EventTargets, next: Option<&EventTargets>) -> EventRecord {
        ValveRunner::close(self, event, next)
    }
    fn hold_until(&mut self, t_s: f64) {
        ValveRunner::hold_until(self, t_s)
    }
    fn restart_from_neutral(&mut self, t_s: f64, limit_s: f64) -> Option<f64> {
        ValveRunner::restart_from_neutral(self, t_s, limit_s)
    }
    fn last_trace(&self) -> Option<&TransitionTrace> {
        ValveRunner::last_trace(self)
    }
    fn memory(&self) -> Option<ValveMemory> {
        Some(ValveRunner::memory(self))
    }
}

/// The process loop over any [`ValveActuator`]: virtual-time epochs or the wall clock.
fn drive<T: Transport, A: ValveActuator>(
    transport: &T,
    ports: &mut Ports<T>,
    mut st: State,
    actuator: &mut A,
    spec: &RunSpec,
    options: &ValveOptions,
) -> Result<ValveSummary, ServiceError> {
    let mut ready_s = 0.0;
    if options.restarted {
        let now = st.crank.map_or(0.0, |(c, _)| c.time_s);
        st.summary.start_up_s = actuator.restart_from_neutral(now, START_UP_LIMIT_S);
        if st.summary.start_up_s.is_none() {
            st.health_state = HealthState::Faulted;
        }
        ready_s = actuator.time_s();
    }
    if st.health_state != HealthState::Faulted {
        st.health_state = HealthState::Holding;
    }
    st.heartbeat(ports, options, true);
    if let Some(ready) = options.on_ready {
        ready();
    }

    // Half an event done: the opening flown, the closing not yet (real time).
    let mut opened = false;
    let end_s = actuator
        .time_s()
        .max(spec.crank()?.time_at(720.0 * spec.op.cycles as f64));
    loop {
        // A restarted valve does not fly what was due before it held again.
        while !opened
            && st
                .queue
                .front()
                .is_some_and(|e| actuator.open_command_s(e) < ready_s)
        {
            st.queue.pop_front();
            st.summary.not_flown += 1;
        }
        match spec.clock {
            Clock::Virtual => {
                // Fly every event whose successor is known (all of them once stopped).
                while st.queue.len() >= 2 || (st.stop && !st.queue.is_empty()) {
                    let Some(ev) = st.queue.pop_front() else {
                        break;
                    };
                    // The two halves of `fly`, each reported with its trace.
                    let opening = actuator.open(&ev);
                    st.report(ports, &opening, actuator.last_trace())?;
                    let closing = actuator.close(&ev, st.queue.front());
                    st.report(ports, &closing, actuator.last_trace())?;
                    st.save_memory(actuator, options, false)?;
                }
                if st.stop {
                    actuator.hold_until(end_s);
                    st.ack(ports, end_s)?;
                    break;
                }
                if let Some(grant) = st.pending_grant.take() {
                    st.ack(ports, grant)?;
                }
                if !st.poll(transport, ports, options, None)? {
                    break;
                }
            }
            Clock::Real => {
                if st.stop {
                    // The events the stop leaves: those that began before it are finished (the
                    // plant is simulated, so this takes no wall time to speak of); the others
                    // are cancelled, which the scheduler counts the same way.
                    let stop_deg = st.crank.map_or(f64::NEG_INFINITY, |(c, _)| c.angle_deg);
                    while let Some(ev) = st.queue.pop_front() {
                        if ev.open_deg > stop_deg {
                            continue;
                        }
                        let next = st.queue.front().filter(|n| n.open_deg <= stop_deg).copied();
                        if !opened {
                            let record = actuator.open(&ev);
                            st.report(ports, &record, actuator.last_trace())?;
                        }
                        opened = false;
                        let record = actuator.close(&ev, next.as_ref());
                        st.report(ports, &record, actuator.last_trace())?;
                    }
                    break;
                }
                let now = st.engine_now();
                let due = st.queue.front().map(|e| {
                    if opened {
                        actuator.close_command_s(e)
                    } else {
                        actuator.open_command_s(e)
                    }
                });
                let lead = options.lead.as_secs_f64();
                match (due, now) {
                    (Some(due), Some(now)) if now >= due - lead => {
                        if now - due > options.deadline.as_secs_f64() {
                            st.summary.missed_deadlines += 1;
                        }
                        if now - due > st.summary.worst_lateness_s {
                            st.summary.worst_lateness_s = now - due;
                            st.summary.worst_lateness_at_s = now;
                        }
                        let Some(ev) = st.queue.front().copied() else {
                            continue;
                        };
                        let record = if opened {
                            st.queue.pop_front();
                            actuator.close(&ev, st.queue.front())
                        } else {
                            actuator.open(&ev)
                        };
                        opened = !opened;
                        st.report(ports, &record, actuator.last_trace())?;
                        if !opened {
                            st.save_memory(actuator, options, false)?;
                        }
                        st.health_state = HealthState::Running;
                    }
                    _ => {
                        let wait = match (due, now) {
                            (Some(due), Some(now)) => {
                                Some(Duration::from_secs_f64((due - lead - now).max(0.0)))
                            }
                            _ => None,
                        };
                        if !st.poll(transport, ports, options, wait)? {
                            break;
                        }
                    }
                }
            }
        }
    }
    st.save_memory(actuator, options, true)?;
    st.health_state = HealthState::Stopping;
    st.heartbeat(ports, options, true);
    Ok(st.summary)
}

/// The blowdown of the valve's first planned event (of the first four cycles), `None` for an
/// intake valve or none planned.
fn expected_gas(spec: &RunSpec, index: usize) -> Result<Option<Blowdown>, ServiceError> {
    let point = OperatingPoint {
        rpm: spec.op.rpm,
        load: spec.op.load,
    };
    Ok(first_planned_gas(
        &spec.engine,
        point,
        spec.op.cycles.min(4),
        index,
    )?)
}

impl State {
    /// Writes the valve's memory, if it has a file: at the end (`last`), or after the closing
    /// of every [`MEMORY_SAVE_EVENTS`]th event (called after each closing). A failed write in
    /// the run is reported once and the valve flies on (the engine needs it more than the
    /// file); the last one is an error.
    fn save_memory<A: ValveActuator>(
        &mut self,
        actuator: &A,
        options: &ValveOptions,
        last: bool,
    ) -> Result<(), ServiceError> {
        let Some(path) = options.memory.as_deref() else {
            return Ok(());
        };
        let events = self.summary.transitions / 2;
        if !last && (events == 0 || !events.is_multiple_of(MEMORY_SAVE_EVENTS)) {
            return Ok(());
        }
        let Some(memory) = actuator.memory() else {
            return Ok(());
        };
        match write_memory(path, &memory) {
            Ok(()) => Ok(()),
            Err(e) if last => Err(e),
            Err(e) => {
                if !self.memory_write_failed {
                    eprintln!(
                        "valve {}: {e} (flying on; retried every {MEMORY_SAVE_EVENTS} events)",
                        self.name
                    );
                    self.memory_write_failed = true;
                }
                Ok(())
            }
        }
    }

    /// Engine time now, from the last crank state and the time since it arrived.
    fn engine_now(&self) -> Option<f64> {
        self.clock_offset_s
            .map(|offset| self.origin.elapsed().as_secs_f64() - offset)
    }

    /// Waits for messages (at most `wait`, and never past the next heartbeat), drains them and
    /// sends a heartbeat when due. `false` when the process is to stop now (signal, orphan).
    fn poll<T: Transport>(
        &mut self,
        transport: &T,
        ports: &mut Ports<T>,
        options: &ValveOptions,
        wait: Option<Duration>,
    ) -> Result<bool, ServiceError> {
        let timeout = wait.map_or(options.heartbeat, |w| w.min(options.heartbeat));
        if self.drain(ports)? == 0 {
            match transport.wait(timeout)? {
                Wake::Terminate => return Ok(false),
                Wake::Ready => {
                    self.drain(ports)?;
                }
                Wake::Timeout => {}
            }
        }
        self.heartbeat(ports, options, false);
        Ok(self.last_heard.elapsed() < options.orphan_timeout)
    }

    /// Takes every waiting command and crank state; returns how many.
    fn drain<T: Transport>(&mut self, ports: &mut Ports<T>) -> Result<usize, ServiceError> {
        let mut n = 0;
        // Commands before the crank: the scheduler sends an epoch's commands before its grant
        // and its last commands before the stop.
        loop {
            n += self.take_commands(ports)?;
            let Some(c) = ports.crank.try_recv()? else {
                break;
            };
            n += 1;
            self.crank_seq.observe(c.header.seq);
            let now = Instant::now();
            let offset = now.duration_since(self.origin).as_secs_f64() - c.time_s;
            self.clock_offset_s = Some(self.clock_offset_s.map_or(offset, |o| o.min(offset)));
            self.crank = Some((c, now));
            if let Some(grant) = c.grant_s() {
                self.pending_grant = Some(grant);
            }
            if c.is_stop() {
                self.stop = true;
                // The stop is the last message: take the commands sent before it.
                n += self.take_commands(ports)?;
                break;
            }
        }
        if n > 0 {
            self.last_heard = Instant::now();
        }
        self.summary.gaps = self.crank_seq.gaps() + self.command_seq.gaps();
        Ok(n)
    }

    /// Queues every waiting command the valve flies (the first one's gas force sets its
    /// world); returns how many were taken.
    fn take_commands<T: Transport>(&mut self, ports: &mut Ports<T>) -> Result<usize, ServiceError> {
        let mut n = 0;
        while let Some(cmd) = ports.commands.try_recv()? {
            n += 1;
            self.last_command_seq = cmd.header.seq;
            self.command_seq.observe(cmd.header.seq);
            let (targets, gas) = targets_of(&cmd);
            if targets.valve_index != self.index {
                return Err(ServiceError::Misrouted {
                    valve: self.name.clone(),
                    got: targets.valve_index,
                });
            }
            // A resumed scheduler's command for a cycle the valve already has.
            if self.last_cycle.is_some_and(|last| cmd.cycle <= last) {
                continue;
            }
            self.last_cycle = Some(cmd.cycle);
            if !cmd.flies() {
                continue;
            }
            if self.gas.is_none() {
                self.gas = gas;
            }
            self.received_any = true;
            self.queue.push_back(targets);
        }
        Ok(n)
    }

    /// Sends a transition, then its trace (if recorded) in batches. The trace is telemetry: a
    /// full receiver drops batches (counted by the sender), never the event.
    fn report<T: Transport>(
        &mut self,
        ports: &mut Ports<T>,
        record: &EventRecord,
        trace: Option<&TransitionTrace>,
    ) -> Result<(), ServiceError> {
        ports.events.send(event_message(record))?;
        self.summary.transitions += 1;
        let Some(trace) = trace else {
            return Ok(());
        };
        let mut batch = TraceBatch {
            cycle: record.cycle,
            valve_index: self.index as u32,
            ..TraceBatch::default()
        };
        for s in &trace.samples {
            // The coil being driven: the one with the larger voltage (the holding coil at rest).
            let (current_a, voltage_v) = if s.voltage_lower_v.abs() > s.voltage_upper_v.abs() {
                (s.current_lower_a, s.voltage_lower_v)
            } else {
                (s.current_upper_a, s.voltage_upper_v)
            };
            batch.push(BusTraceSample {
                t_s: s.time_s,
                position_m: s.measured_position_m,
                est_velocity_mps: s.estimate.map_or(0.0, |e| e.velocity_mps),
                current_a,
                voltage_v,
            });
            if batch.is_full() {
                let _ = ports.trace.send(batch);
                batch.clear();
            }
        }
        if !batch.is_empty() {
            let _ = ports.trace.send(batch);
        }
        Ok(())
    }

    fn ack<T: Transport>(
        &mut self,
        ports: &mut Ports<T>,
        until_s: f64,
    ) -> Result<(), ServiceError> {
        ports.acks.send(EpochAck {
            ack_until_s: until_s,
            last_event_seq: ports.events.last_seq(),
            valve_index: self.index as u32,
            ..EpochAck::default()
        })?;
        Ok(())
    }

    fn heartbeat<T: Transport>(&mut self, ports: &mut Ports<T>, options: &ValveOptions, now: bool) {
        let due = self
            .last_heartbeat
            .is_none_or(|t| t.elapsed() >= options.heartbeat);
        if !(now || due) {
            return;
        }
        self.last_heartbeat = Some(Instant::now());
        let mut h = Health {
            // Engine time: the last epoch's start in virtual time, the wall-clock estimate in
            // real time.
            heartbeat_s: if self.virtual_time {
                self.crank.map_or(0.0, |(c, _)| c.time_s)
            } else {
                self.engine_now().unwrap_or(0.0)
            },
            missed_deadlines: self.summary.missed_deadlines,
            gaps_seen: self.summary.gaps,
            last_seq_seen: self.last_command_seq,
            last_cycle: self.last_cycle.map_or(-1, |c| c as i64),
            process_id: std::process::id(),
            valve_index: self.index as u32,
            ..Health::default()
        };
        h.set_state(self.health_state);
        // Telemetry: a heartbeat nobody reads is dropped, which is no error.
        let _ = ports.health.send(h);
    }
}
