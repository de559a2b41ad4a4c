//! The multi-process service (issue 5), thin over `camless-service` and `camless-bus`:
//! `camless scheduler`, `camless valve-controller --valve ID` and the launcher `camless up`,
//! which cleans stale bus resources, spawns the scheduler and one process per valve,
//! restarts a dead valve process with back-off, and on Ctrl-C or SIGTERM shuts everything down
//! in order, leaving nothing of its prefix in /dev/shm or /tmp/iceoryx2. docs/service.md
//! describes it.

use crate::closed_loop::ControllerArg;
use crate::params::ParamSource;
use crate::sim::{load_engine, load_scenario, write_events};
use crate::usage;
use crate::valve::print_json;
use anyhow::Context;
use camless_bus::{
    cleanup_stale, leftover_files, quiet_iceoryx2_logs, remove_domain, BusConfig, EngineId,
    Iox2Transport, WaitMode,
};
use camless_enginesim::SimOptions;
use camless_service::{
    load_memory, run_scheduler, run_valve, Clock, RunSpec, SchedulerOptions, ServiceReport,
    ValveOptions, ValveStatus,
};
use camless_testbench::{ControllerChoice, OpenLoopCatch};
use clap::{Args, ValueEnum};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The clock of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ClockArg {
    /// The wall clock: the engine turns at its real speed.
    Real,
    /// Virtual time: epochs granted by the scheduler, acknowledged by every valve;
    /// deterministic, as fast as the machine allows.
    Virtual,
}

/// How receivers wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum WaitArg {
    /// Sleep until a message arrives (iceoryx2 events and a WaitSet): no CPU while idle.
    Waitset,
    /// Busy-poll: lowest latency, a core per process. For latency runs only.
    Spin,
}

/// What every process of one run is given (the launcher passes the same to all).
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// Engine file (TOML, docs/engine.md). Default: the I4 built into the program.
    #[arg(long, value_name = "FILE")]
    engine: Option<PathBuf>,
    /// Scenario file (TOML, docs/scenarios.md). Default: the paper-like scenario.
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Constant engine speed [rpm], within the engine's speed range.
    #[arg(long, value_name = "R", default_value_t = 1500.0)]
    rpm: f64,
    /// Engine load, 0..=1.
    #[arg(long, value_name = "L", default_value_t = 0.6)]
    load: f64,
    /// Seed of every valve's plant spread and sensor noise.
    #[arg(long, value_name = "S", default_value_t = 1)]
    seed: u64,
    /// The valve controller. Default: the learning controller, which the engine's valves fly
    /// softer than the plain LQ and with fewer failures on weak plants (docs/sim.md).
    #[arg(long, value_enum, default_value_t = ControllerArg::LqLearn)]
    controller: ControllerArg,
    #[arg(long, value_enum, default_value_t = ClockArg::Real)]
    clock: ClockArg,
    /// Cycles to run (720 crank degrees each). Default: 200 in virtual time; in real time
    /// until Ctrl-C or --duration.
    #[arg(long, value_name = "N")]
    cycles: Option<u64>,
    /// Real time: stop after this many seconds.
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
    /// Start of every bus file name in /dev/shm and /tmp/iceoryx2 (iceoryx2's global.prefix);
    /// runs with different prefixes never meet. The default is iceoryx2's own, so `iox2
    /// service list` shows the services.
    #[arg(long, value_name = "PREFIX", default_value = "iox2_")]
    prefix: String,
    /// Names the services: camless/<ENGINE_ID>/...
    #[arg(long, value_name = "ID", default_value = "engine")]
    engine_id: String,
    #[arg(long, value_enum, default_value_t = WaitArg::Waitset)]
    wait: WaitArg,
    /// Virtual time: a valve that does not acknowledge an epoch within this is taken as down
    /// [ms].
    #[arg(long, value_name = "MS", default_value_t = 5000)]
    ack_timeout_ms: u64,
    /// Real time: a valve computes a transition (one batch over its window) once the wall clock
    /// is this close to its command instant [ms]; it misses its deadline if the batch begins
    /// more than 1 ms after the instant.
    #[arg(long, value_name = "MS", default_value_t = 60.0)]
    lead_ms: f64,
    /// Every valve publishes each transition's loop (measured position, estimated velocity,
    /// driven coil's current and voltage) as trace batches on camless/<ID>/valve/<valve>/trace.
    #[arg(long)]
    trace: bool,
}

/// Most cycles of one run.
const MAX_CYCLES: u64 = 10_000_000;
/// Cycles of a virtual-time run without --cycles.
const DEFAULT_VIRTUAL_CYCLES: u64 = 200;

impl RunArgs {
    /// The flags as given, to hand to a child process.
    fn to_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        let mut push = |k: &str, v: String| {
            a.push(k.to_string());
            a.push(v);
        };
        if let Some(p) = &self.engine {
            push("--engine", p.display().to_string());
        }
        if let Some(p) = &self.scenario {
            push("--scenario", p.display().to_string());
        }
        push("--rpm", self.rpm.to_string());
        push("--load", self.load.to_string());
        push("--seed", self.seed.to_string());
        push(
            "--controller",
            self.controller
                .to_possible_value()
                .map_or("lq".into(), |v| v.get_name().to_string()),
        );
        push(
            "--clock",
            match self.clock {
                ClockArg::Real => "real",
                ClockArg::Virtual => "virtual",
            }
            .into(),
        );
        if let Some(c) = self.cycles {
            push("--cycles", c.to_string());
        }
        if let Some(d) = self.duration {
            push("--duration", d.to_string());
        }
        push("--prefix", self.prefix.clone());
        push("--engine-id", self.engine_id.clone());
        push(
            "--wait",
            match self.wait {
                WaitArg::Waitset => "waitset",
                WaitArg::Spin => "spin",
            }
            .into(),
        );
        push("--ack-timeout-ms", self.ack_timeout_ms.to_string());
        push("--lead-ms", self.lead_ms.to_string());
        if self.trace {
            a.push("--trace".to_string());
        }
        a
    }

    fn bus(&self) -> anyhow::Result<BusConfig> {
        quiet_iceoryx2_logs();
        let config = BusConfig {
            prefix: self.prefix.clone(),
            wait_mode: match self.wait {
                WaitArg::Waitset => WaitMode::WaitSet,
                WaitArg::Spin => WaitMode::Spin,
            },
            ..BusConfig::default()
        };
        if let Err(e) = config.validate() {
            usage!("--{}: {e}", e.field.replace('_', "-"));
        }
        Ok(config)
    }

    fn spec(&self, source: &ParamSource) -> anyhow::Result<RunSpec> {
        let (engine, _) = load_engine(self.engine.as_deref())?;
        let (scenario, _) = load_scenario(source, self.scenario.as_deref())?;
        if !(self.rpm.is_finite() && self.rpm > 0.0) {
            usage!("--rpm must be a positive engine speed, got {}", self.rpm);
        }
        let range = engine.speed;
        if !(range.min_rpm..=range.max_rpm).contains(&self.rpm) {
            usage!(
                "--rpm must be within the engine's speed range {}..={} rpm, got {}",
                range.min_rpm,
                range.max_rpm,
                self.rpm
            );
        }
        if !(0.0..=1.0).contains(&self.load) {
            usage!("--load must be in 0..=1, got {}", self.load);
        }
        let clock = match self.clock {
            ClockArg::Real => Clock::Real,
            ClockArg::Virtual => Clock::Virtual,
        };
        let cycles = match (self.cycles, clock) {
            (Some(c), _) if !(1..=MAX_CYCLES).contains(&c) => {
                usage!("--cycles must be in 1..={MAX_CYCLES}, got {c}")
            }
            (Some(c), _) => c,
            (None, Clock::Virtual) => DEFAULT_VIRTUAL_CYCLES,
            (None, Clock::Real) => MAX_CYCLES,
        };
        if let Some(d) = self.duration {
            if !(d.is_finite() && d > 0.0) {
                usage!("--duration must be a positive number of seconds, got {d}");
            }
            if clock == Clock::Virtual {
                usage!("--duration is for --clock real; a virtual-time run is given --cycles");
            }
        }
        if !(self.lead_ms.is_finite() && (0.0..=100.0).contains(&self.lead_ms)) {
            usage!("--lead-ms must be in 0..=100 ms, got {}", self.lead_ms);
        }
        let engine_id = match EngineId::new(&self.engine_id) {
            Ok(id) => id,
            Err(e) => usage!("--engine-id: {e}"),
        };
        Ok(RunSpec {
            engine,
            scenario,
            controller: match self.controller {
                ControllerArg::OpenLoop => ControllerChoice::OpenLoop(OpenLoopCatch::default()),
                ControllerArg::Lq => ControllerChoice::Lq,
                ControllerArg::LqLearn => ControllerChoice::LqLearn,
            },
            op: SimOptions {
                rpm: self.rpm,
                load: self.load,
                cycles,
                seed: self.seed,
            },
            clock,
            engine_id,
        })
    }

    fn scheduler_options(&self) -> SchedulerOptions {
        SchedulerOptions {
            ack_timeout: Duration::from_millis(self.ack_timeout_ms),
            duration: self.duration.map(Duration::from_secs_f64),
            ..SchedulerOptions::default()
        }
    }
}

#[derive(Args, Debug)]
pub struct SchedulerArgs {
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    output: OutputArgs,
    /// Print the live per-valve status table every second (on a terminal: in place).
    #[arg(long)]
    status: bool,
    /// Take over a run under way from a scheduler that died (what `camless up` starts after
    /// one): the engine time and each valve's last commanded cycle come from the valves'
    /// heartbeats; the report covers the transitions received from then on.
    #[arg(long)]
    resume: bool,
}

#[derive(Args, Debug)]
pub struct ValveControllerArgs {
    /// The valve: its name (`c1.in1`) or its index in the engine's valve list.
    #[arg(long, value_name = "ID")]
    valve: String,
    /// The process replaces one that died: the armature is found in the neutral position.
    #[arg(long)]
    restarted: bool,
    /// The valve's memory (TOML: its running timing estimates against its plans and the
    /// learning controller's table): loaded at the start if the file exists, written every
    /// 10 events and at the end, so a restarted process goes on from what it had learned.
    #[arg(long, value_name = "FILE")]
    memory: Option<PathBuf>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Args, Debug)]
pub struct UpArgs {
    /// Where each valve process keeps its memory (`DIR/<valve>.toml`, see `valve-controller
    /// --memory`): given, what the valves learned carries over to the next run started with
    /// it. Default: a directory of this run's own, removed at its end, so that a valve
    /// process restarted after a crash still goes on from what it had learned.
    #[arg(long, value_name = "DIR")]
    state_dir: Option<PathBuf>,
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    output: OutputArgs,
}

/// What the scheduler reports at the end.
#[derive(Args, Debug)]
pub struct OutputArgs {
    /// Print the final report as JSON (per valve and whole engine) instead of the tables.
    #[arg(long)]
    json: bool,
    /// Write every transition received as CSV (the columns of `camless sim --events`).
    #[arg(long, value_name = "FILE")]
    events: Option<PathBuf>,
}

/// `camless scheduler`.
pub fn scheduler(source: &ParamSource, args: &SchedulerArgs) -> anyhow::Result<()> {
    let spec = args.run.spec(source)?;
    let bus = args.run.bus()?;
    let transport = Iox2Transport::new(&bus, "scheduler").context("scheduler: the bus")?;
    let live = args.status && !args.output.json;
    let terminal = std::io::stdout().is_terminal();
    let mut shown = false;
    let mut ready = false;
    let mut status = |valves: &[ValveStatus], t_s: f64| {
        if !ready {
            ready = true;
            eprintln!("scheduler: {} valves ready", valves.len());
        }
        if !live {
            return;
        }
        let mut out = std::io::stdout().lock();
        if terminal && shown {
            // Back over the last table.
            let _ = write!(out, "\x1b[{}A", valves.len() + 3);
        }
        shown = true;
        let _ = print_status(&mut out, valves, t_s, false, terminal);
    };
    // Without a live table the statuses are only wanted once, when every valve is ready.
    let options = SchedulerOptions {
        status_period: live.then_some(Duration::from_secs(1)),
        resume: args.resume,
        ..args.run.scheduler_options()
    };
    let report = run_scheduler(&transport, &spec, &options, &mut status).context("scheduler")?;
    if let Some(path) = &args.output.events {
        write_events(path, &[(None, &report.events)])?;
    }
    if args.output.json {
        print_json(&report)?;
    } else {
        let mut out = std::io::stdout().lock();
        print_status(&mut out, &report.valves, report.engine_s, true, terminal)?;
        print_summary(&mut out, &report)?;
    }
    Ok(())
}

/// `camless valve-controller`.
pub fn valve_controller(source: &ParamSource, args: &ValveControllerArgs) -> anyhow::Result<()> {
    let spec = args.run.spec(source)?;
    let ids = spec.valve_ids()?;
    let index = match ids.iter().position(|v| v.as_str() == args.valve) {
        Some(k) => k,
        None => match args.valve.parse::<usize>() {
            Ok(k) if k < ids.len() => k,
            _ => usage!(
                "--valve must be a valve of the engine ({} .. {}) or its index 0..{}, got {}",
                ids.first().map_or("", |v| v.as_str()),
                ids.last().map_or("", |v| v.as_str()),
                ids.len(),
                args.valve
            ),
        },
    };
    let bus = args.run.bus()?;
    let name = format!("valve {}", ids[index].as_str());
    let transport = Iox2Transport::new(&bus, &name).with_context(|| format!("{name}: the bus"))?;
    let options = ValveOptions {
        restarted: args.restarted,
        lead: Duration::from_secs_f64(args.run.lead_ms * 1e-3),
        trace: args.run.trace,
        on_ready: (args.run.clock == ClockArg::Real && args.run.wait == WaitArg::Waitset)
            .then_some(crate::stall::run_at_realtime_priority as fn()),
        memory: args.memory.clone(),
        ..ValveOptions::default()
    };
    let summary = run_valve(&transport, &spec, index, &options).with_context(|| name.clone())?;
    if summary.missed_deadlines > 0 {
        eprintln!(
            "{name}: {} of {} transitions missed their deadline; the latest began {:.1} ms after its instant, at engine time {:.3} s",
            summary.missed_deadlines,
            summary.transitions,
            summary.worst_lateness_s * 1e3,
            summary.worst_lateness_at_s
        );
    }
    Ok(())
}

/// Back-off of the first restart of a valve process; doubles up to [`MAX_BACKOFF`].
const FIRST_BACKOFF: Duration = Duration::from_millis(100);
const MAX_BACKOFF: Duration = Duration::from_secs(5);
/// A process that lived this long resets its back-off.
const STABLE_AFTER: Duration = Duration::from_secs(10);
/// A scheduler that dies this many times, each within [`STABLE_AFTER`] of its start, ends the
/// run instead of being replaced again.
const MAX_QUICK_SCHEDULER_RESTARTS: u32 = 3;
/// How long the launcher waits for an orderly stop before it kills.
const STOP_GRACE: Duration = Duration::from_secs(20);

/// The wait before a dead process is started again: [`FIRST_BACKOFF`], doubling with every
/// death up to [`MAX_BACKOFF`], back to the first for a process that lived [`STABLE_AFTER`].
struct Backoff(Duration);

impl Backoff {
    fn new() -> Self {
        Self(FIRST_BACKOFF)
    }

    /// The wait after a death of a process that lived `lived`.
    fn after_death(&mut self, lived: Duration) -> Duration {
        if lived > STABLE_AFTER {
            self.0 = FIRST_BACKOFF;
        }
        let wait = self.0;
        self.0 = (self.0 * 2).min(MAX_BACKOFF);
        wait
    }
}

struct Supervised {
    name: String,
    index: usize,
    child: Option<Child>,
    started: Instant,
    restart_at: Option<Instant>,
    backoff: Backoff,
    restarts: u32,
}

/// `camless up`: the launcher.
pub fn up(source: &ParamSource, args: &UpArgs) -> anyhow::Result<()> {
    // Everything checked here first, so a bad flag fails once, not in 17 processes.
    let spec = args.run.spec(source)?;
    let bus = args.run.bus()?;
    crate::sim::note_nominal_timing("camless up", source, &spec.engine);
    if let Some(p) = &args.output.events {
        if p.parent()
            .is_some_and(|d| !d.as_os_str().is_empty() && !d.is_dir())
        {
            usage!("--events: the directory of {} does not exist", p.display());
        }
    }
    let ids = spec.valve_ids()?;
    let state = StateDir::new(args.state_dir.as_deref(), &bus.prefix)?;
    eprintln!(
        "camless up: valve memories in {}{}",
        state.path.display(),
        if state.temporary.is_some() {
            " (the run's own, removed at its end)"
        } else {
            ""
        }
    );
    // A memory the valves would refuse fails here once, not in a restart loop of each.
    for id in &ids {
        load_memory(&state.memory_file(id.as_str()), id.as_str(), &spec).context("--state-dir")?;
    }
    let stale = cleanup_stale(&bus.prefix).context("cleaning stale bus resources")?;
    if stale.removed + stale.failed > 0 {
        eprintln!(
            "camless up: removed the resources of {} dead processes of prefix {} ({} could not be removed)",
            stale.removed, bus.prefix, stale.failed
        );
    }

    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop)).context("signal handler")?;
    }
    let exe = std::env::current_exe().context("the camless executable")?;
    let common = args.run.to_args();
    let started = Instant::now();
    // `cargo run` replaces itself with this process, so the children it reaped (the compiler)
    // are counted already: the run's CPU is what the count grows by from here.
    let cpu_before = children_cpu_s();

    let mut sched_cmd = Command::new(&exe);
    sched_cmd.arg("scheduler").args(&common);
    if args.output.json {
        sched_cmd.arg("--json");
    } else {
        sched_cmd.arg("--status");
    }
    if let Some(p) = &args.output.events {
        sched_cmd.arg("--events").arg(p);
    }
    // Own process groups: a Ctrl-C reaches the launcher only, which stops the rest in order.
    let mut scheduler = spawn(&mut sched_cmd).context("starting the scheduler")?;
    eprintln!("camless up: scheduler pid {}", scheduler.id());

    let valve_cmd = |name: &str, restarted: bool| {
        let mut c = Command::new(&exe);
        c.arg("valve-controller")
            .arg("--valve")
            .arg(name)
            .arg("--memory")
            .arg(state.memory_file(name))
            .args(&common)
            .stdout(Stdio::null());
        if restarted {
            c.arg("--restarted");
        }
        c
    };
    let mut valves = Vec::with_capacity(ids.len());
    for (index, id) in ids.iter().enumerate() {
        let name = id.as_str().to_string();
        let child = spawn(&mut valve_cmd(&name, false))
            .with_context(|| format!("starting valve {name}"))?;
        eprintln!("camless up: valve {name} pid {}", child.id());
        valves.push(Supervised {
            name,
            index,
            child: Some(child),
            started: Instant::now(),
            restart_at: None,
            backoff: Backoff::new(),
            restarts: 0,
        });
    }

    // Every process of the run shares the machine: a stall the watch sees, the valves saw.
    let machine = crate::stall::StallWatch::start().context("starting the stall watch")?;
    let mut stopping_since: Option<Instant> = None;
    let mut scheduler_restarts = 0u32;
    let mut scheduler_started = Instant::now();
    let mut scheduler_backoff = Backoff::new();
    let scheduler_status: ExitStatus = loop {
        if let Some(status) = scheduler.try_wait().context("watching the scheduler")? {
            // A scheduler that died while the run goes on is replaced by one that takes the
            // run over (`--resume`); one that keeps dying ends the run.
            let dying = scheduler_started.elapsed() < STABLE_AFTER;
            if status.success() || stopping_since.is_some() || stop.load(Ordering::Relaxed) {
                break status;
            }
            if dying && scheduler_restarts >= MAX_QUICK_SCHEDULER_RESTARTS {
                eprintln!(
                    "camless up: the scheduler died ({status}) again, {} times within {STABLE_AFTER:?} of starting; giving up",
                    scheduler_restarts + 1
                );
                break status;
            }
            let wait = scheduler_backoff.after_death(scheduler_started.elapsed());
            eprintln!(
                "camless up: the scheduler died ({status}); resuming the run with a new one in {wait:?}"
            );
            if let Err(e) = cleanup_stale(&bus.prefix) {
                eprintln!("camless up: cleaning after the scheduler: {e}");
            }
            std::thread::sleep(wait);
            if scheduler_restarts == 0 {
                sched_cmd.arg("--resume");
            }
            scheduler = spawn(&mut sched_cmd).context("resuming the scheduler")?;
            scheduler_restarts += 1;
            scheduler_started = Instant::now();
            eprintln!(
                "camless up: scheduler resumed, pid {} (restart {scheduler_restarts})",
                scheduler.id()
            );
            continue;
        }
        if stop.load(Ordering::Relaxed) && stopping_since.is_none() {
            eprintln!("camless up: stopping (signal)");
            stopping_since = Some(Instant::now());
            terminate(&scheduler);
        }
        if stopping_since.is_some_and(|t| t.elapsed() > STOP_GRACE) {
            eprintln!("camless up: the scheduler did not stop in {STOP_GRACE:?}; killing it");
            let _ = scheduler.kill();
        }
        for v in valves.iter_mut() {
            supervise(v, &bus.prefix, stopping_since.is_some(), &valve_cmd)?;
        }
        std::thread::sleep(Duration::from_millis(20));
    };

    // The scheduler has stopped the valves (its STOP); wait for them, then kill stragglers. A
    // scheduler that died sent no stop: the valves are asked to stop (SIGTERM) at once.
    if !scheduler_status.success() {
        eprintln!("camless up: the scheduler died ({scheduler_status}); stopping the valves");
        for child in valves.iter().filter_map(|v| v.child.as_ref()) {
            terminate(child);
        }
    }
    let grace = Instant::now();
    for v in valves.iter_mut() {
        if let Some(child) = v.child.as_mut() {
            loop {
                match child.try_wait() {
                    Ok(Some(_)) | Err(_) => break,
                    Ok(None) if grace.elapsed() > Duration::from_secs(5) => {
                        eprintln!("camless up: valve {} did not stop; killing it", v.name);
                        let _ = child.kill();
                        let _ = child.wait();
                        break;
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(20)),
                }
            }
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let (stalls, steal) = machine.finish();
    let cpu = children_cpu_s() - cpu_before;
    let restarts: u32 = valves.iter().map(|v| v.restarts).sum::<u32>() + scheduler_restarts;
    let removed = remove_domain(&bus.prefix).context("removing the run's bus resources")?;
    let left = leftover_files(&bus.prefix);
    eprintln!(
        "camless up: {} processes, {restarts} restarts, CPU {cpu:.2} s in {wall:.2} s ({:.1} % of one core); {} bus resources removed, {} files of prefix {} left",
        1 + valves.len() + restarts as usize,
        100.0 * cpu / wall.max(1e-9),
        removed.removed,
        left.len(),
        bus.prefix
    );
    eprintln!(
        "camless up: machine: {} stalls of more than {:.0} ms seen by a thread that sleeps 2 ms at {} priority{}; steal time {}",
        stalls.count,
        crate::stall::STALL_S * 1e3,
        if stalls.realtime { "real-time" } else { "normal" },
        if stalls.count > 0 {
            format!(
                " (longest {:.1} ms, {:.2} s after the launch; {:.1} ms in all)",
                stalls.longest_s * 1e3,
                stalls.longest_at_s,
                stalls.total_s * 1e3
            )
        } else {
            String::new()
        },
        steal.map_or("unknown".to_string(), |s| format!("{s:.2} s"))
    );
    if !left.is_empty() {
        anyhow::bail!(
            "bus files left behind: {}",
            left.iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if !scheduler_status.success() {
        anyhow::bail!("the scheduler failed ({scheduler_status})");
    }
    Ok(())
}

/// Where a run's valve processes keep their memories: the directory asked for, or one of the
/// run's own under the system's temporary directory (a `tempfile::TempDir`, removed when the
/// launcher ends).
struct StateDir {
    path: PathBuf,
    temporary: Option<tempfile::TempDir>,
}

impl StateDir {
    fn new(asked: Option<&Path>, prefix: &str) -> anyhow::Result<Self> {
        match asked {
            Some(dir) => {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("--state-dir: creating {}", dir.display()))?;
                Ok(Self {
                    path: dir.to_path_buf(),
                    temporary: None,
                })
            }
            None => {
                let dir = tempfile::Builder::new()
                    .prefix(&format!("camless-up-{prefix}-"))
                    .tempdir()
                    .context("the run's state directory")?;
                Ok(Self {
                    path: dir.path().to_path_buf(),
                    temporary: Some(dir),
                })
            }
        }
    }

    /// The memory file of valve `valve`.
    fn memory_file(&self, valve: &str) -> PathBuf {
        self.path.join(format!("{valve}.toml"))
    }
}

fn spawn(cmd: &mut Command) -> std::io::Result<Child> {
    use std::os::unix::process::CommandExt;
    cmd.process_group(0).stdin(Stdio::null()).spawn()
}

/// Asks a child to stop (SIGTERM).
fn terminate(child: &Child) {
    use nix::sys::signal::{kill, Signal};
    use nix::unistd::Pid;
    if let Ok(pid) = i32::try_from(child.id()) {
        let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
    }
}

/// Restarts a valve process that died while the run goes on, with back-off.
fn supervise(
    v: &mut Supervised,
    prefix: &str,
    stopping: bool,
    valve_cmd: &dyn Fn(&str, bool) -> Command,
) -> anyhow::Result<()> {
    if let Some(child) = v.child.as_mut() {
        let Some(status) = child.try_wait().context("watching a valve")? else {
            return Ok(());
        };
        v.child = None;
        if stopping || status.success() {
            return Ok(());
        }
        let wait = v.backoff.after_death(v.started.elapsed());
        eprintln!(
            "camless up: valve {} (index {}) died ({status}); restarting in {wait:?}",
            v.name, v.index
        );
        v.restart_at = Some(Instant::now() + wait);
        // What the dead process held (its node, its ports) is released for the new one.
        if let Err(e) = cleanup_stale(prefix) {
            eprintln!("camless up: cleaning after valve {}: {e}", v.name);
        }
    }
    if let Some(at) = v.restart_at {
        if !stopping && Instant::now() >= at {
            let child = spawn(&mut valve_cmd(&v.name, true))
                .with_context(|| format!("restarting valve {}", v.name))?;
            v.restarts += 1;
            eprintln!(
                "camless up: valve {} restarted, pid {} (restart {})",
                v.name,
                child.id(),
                v.restarts
            );
            v.child = Some(child);
            v.started = Instant::now();
            v.restart_at = None;
        }
    }
    Ok(())
}

/// CPU time of this process's reaped children (user + system) [s], including any reaped before
/// an exec into this process.
fn children_cpu_s() -> f64 {
    use nix::sys::resource::{getrusage, UsageWho};
    getrusage(UsageWho::RUSAGE_CHILDREN).map_or(0.0, |u| {
        let t = |tv: nix::sys::time::TimeVal| tv.tv_sec() as f64 + tv.tv_usec() as f64 * 1e-6;
        t(u.user_time()) + t(u.system_time())
    })
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.digits$}"))
}

/// The per-valve status table: `pending` during the run, `missing` at the end. On a terminal
/// every line clears the rest of its row (the table is redrawn in place).
fn print_status(
    out: &mut impl Write,
    valves: &[ValveStatus],
    t_s: f64,
    done: bool,
    terminal: bool,
) -> std::io::Result<()> {
    let eol = if terminal { "\x1b[K" } else { "" };
    let row = |cells: &[&str]| {
        format!(
            "{:<8} {:>9} {:>8} {:>7} {:>8} {:>8} {:>9} {:>5} {:>5} {:>6} {:>9}",
            cells[0],
            cells[1],
            cells[2],
            cells[3],
            cells[4],
            cells[5],
            cells[6],
            cells[7],
            cells[8],
            cells[9],
            cells[10]
        )
    };
    writeln!(out, "engine time {t_s:9.3} s{eol}")?;
    let open = if done { "missing" } else { "pending" };
    let head = [
        "valve",
        "state",
        "trans",
        open,
        "v mean",
        "v max",
        "|err|p99",
        "fail",
        "gaps",
        "procs",
        "late-calc",
    ];
    writeln!(out, "{}{eol}", row(&head))?;
    let units = ["", "", "", "", "[m/s]", "[m/s]", "[deg]", "", "", "", ""];
    writeln!(out, "{}{eol}", row(&units))?;
    for v in valves {
        let f = &v.figures;
        let cells = [
            v.valve.clone(),
            v.state.clone(),
            v.reported.to_string(),
            if done { v.missing } else { v.pending }.to_string(),
            opt(f.contact_velocity_mean_mps, 4),
            opt(f.contact_velocity_max_mps, 4),
            opt(f.timing_error_p99_deg, 3),
            f.failures.to_string(),
            (v.event_gaps + v.valve_gaps).to_string(),
            v.processes.to_string(),
            v.missed_deadlines.to_string(),
        ];
        let refs: Vec<&str> = cells.iter().map(String::as_str).collect();
        writeln!(out, "{}{eol}", row(&refs))?;
    }
    out.flush()
}

fn print_summary(out: &mut impl Write, r: &ServiceReport) -> std::io::Result<()> {
    let f = &r.total;
    // What the scheduler found infeasible, degraded, skipped or load-limited: a cylinder it
    // closed has no transitions to show in the table.
    writeln!(out, "scheduler: {}", r.scheduler)?;
    writeln!(
        out,
        "{}, {} rpm, load {}, {} clock, {} cycles, seed {}, controller {}: {} transitions, {} missing, {} lost messages, {} missed deadlines, {} restarts; contact velocity mean {} m/s, timing |err| p99 {} deg; {:.3} engine-s in {:.3} s ({:.2}x real time)",
        r.engine,
        r.rpm,
        r.load,
        r.clock.name(),
        r.cycles,
        r.seed,
        r.controller,
        f.transitions,
        r.missing,
        r.lost_messages,
        r.missed_deadlines,
        r.restarts,
        opt(f.contact_velocity_mean_mps, 4),
        opt(f.timing_error_p99_deg, 3),
        r.engine_s,
        r.wall_s,
        r.real_time_factor
    )?;
    if let Some(cycle) = r.resumed_at_cycle {
        writeln!(
            out,
            "this scheduler took the run over at cycle {cycle} (its predecessor died); the figures are of the transitions it received; {} cycles were not commanded while no scheduler ran",
            r.cycles_not_commanded
        )?;
    }
    Ok(())
}
