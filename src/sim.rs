//! `camless sim`: the in-process simulation of a whole engine (issue 4), thin over
//! `camless-enginesim`: the scheduler plans every cycle, every valve flies its events in closed
//! loop in the scenario, rayon over valves. A table per valve and a whole-engine line, or the
//! report as JSON; every transition as CSV with `--events`; with `--plot` a valve-lift diagram
//! of the last cycle per cylinder and a contact velocity histogram. With `--rpm-sweep` the same
//! simulation at every speed of a sweep: a row per speed, where events first become infeasible
//! and how the scheduler degraded them, the figures against rpm. docs/sim.md describes it.

use crate::closed_loop::ControllerArg;
use crate::params::ParamSource;
use crate::usage;
use crate::valve::{check_plot_path, print_json};
use anyhow::Context;
use camless_engine::{Blowdown, Crank, SpeedProfile, SpeedRange, ValveKind};
use camless_engine::{Degrade, EngineConfig, Infeasible, ValveTiming, DEFAULT_I4_TOML};
use camless_enginesim::{
    simulate_speed, EventRecord, Figures, LiftTrace, SimOptions, SimReport, TraceOptions,
};
use camless_plot::{palette, Panel, Rgb, Series, TimeTraces, XyFigure};
use camless_testbench::{ControllerChoice, DesignCache, OpenLoopCatch, Scenario};
use clap::{ArgGroup, Args};
use serde::Serialize;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// The most cycles one command simulates.
const MAX_CYCLES: u64 = 100_000;
/// The most speeds of one `--rpm-sweep`.
const MAX_SWEEP_POINTS: usize = 200;

/// The columns of `--events`, in order (docs/sim.md).
pub const EVENT_COLUMNS: [&str; 19] = [
    "valve_index",
    "valve",
    "cycle",
    "kind",
    "target_deg",
    "command_s",
    "command_deg",
    "depart_deg",
    "touch_deg",
    "actual_deg",
    "timing_error_deg",
    "release_delay_ms",
    "transition_ms",
    "contact_velocity_mps",
    "energy_j",
    "gas_force_n",
    "degraded",
    "clearance_flag",
    "failures",
];

#[derive(Args, Debug)]
#[command(group(ArgGroup::new("speed").required(true).args(["rpm", "rpm_sweep", "speed_profile"])))]
pub struct SimArgs {
    /// Engine file (TOML, docs/engine.md). Default: the I4 built into the program
    /// (deploy/config/i4.toml).
    #[arg(long, value_name = "FILE")]
    engine: Option<PathBuf>,
    /// Constant engine speed [rpm], within the engine's speed range. One of --rpm and
    /// --rpm-sweep is required.
    #[arg(long, value_name = "R")]
    rpm: Option<f64>,
    /// Run the same simulation at every speed FROM, FROM+STEP, ... up to TO [rpm] (at most 200
    /// speeds, within the engine's speed range): a row per speed instead of the valve table.
    #[arg(long, value_name = "FROM:TO:STEP", allow_hyphen_values = true)]
    rpm_sweep: Option<String>,
    /// The crank follows a speed table instead of one speed: a CSV file of `time_s,rpm` lines
    /// (optional header `time_s,rpm`, `#` comments), linearly interpolated, held before the
    /// first and after the last point, every speed within the engine's range. The scheduler
    /// plans each cycle at the speed its cycle starts with.
    #[arg(long, value_name = "FILE.csv")]
    speed_profile: Option<PathBuf>,
    /// Engine load, 0..=1.
    #[arg(long, value_name = "L")]
    load: f64,
    /// Engine cycles (720 crank degrees each) to simulate.
    #[arg(long, value_name = "N", default_value_t = 20)]
    cycles: u64,
    /// Seed of every valve's plant spread and sensor noise. Default: the scenario's.
    #[arg(long, value_name = "S")]
    seed: Option<u64>,
    /// Scenario file (TOML, docs/scenarios.md), merged into the paper-like default; its [gas]
    /// is replaced by the engine's blowdown (exhaust) or none (intake).
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// The valve controller. Default: the learning controller, which the engine's valves fly
    /// softer than the plain LQ and with fewer failures on weak plants (docs/sim.md).
    #[arg(long, value_enum, default_value_t = ControllerArg::LqLearn)]
    controller: ControllerArg,
    /// Print the report as JSON instead of the table (with --rpm-sweep: {"sweep": [report per
    /// speed], "first_infeasible_rpm", "degradation_rule"}).
    #[arg(long)]
    json: bool,
    /// Write every transition as CSV to this file (columns in docs/sim.md; with --rpm-sweep an
    /// `rpm` column first).
    #[arg(long, value_name = "FILE")]
    events: Option<PathBuf>,
    /// Write the valve-lift diagram of the last cycle (one panel per cylinder) to FILE.svg and
    /// the contact velocity histogram to FILE-contact.svg; with --rpm-sweep the sweep's figures
    /// against rpm to FILE.svg.
    #[arg(long, value_name = "FILE.svg")]
    plot: Option<PathBuf>,
}

/// Bin width of the contact velocity histogram [m/s].
const CONTACT_BIN_MPS: f64 = 0.05;
/// Top of the lift axis [mm].
const LIFT_AXIS_MM: f64 = 8.0;

/// Sibling file of `path` with `-suffix` added to its stem: `a/lift.svg` -> `a/lift-contact.svg`.
fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let stem = path
        .file_stem()
        .map_or_else(|| "plot".to_string(), |s| s.to_string_lossy().into_owned());
    let ext = path
        .extension()
        .map_or_else(|| "svg".to_string(), |e| e.to_string_lossy().into_owned());
    path.with_file_name(format!("{stem}-{suffix}.{ext}"))
}

pub(crate) fn load_engine(path: Option<&Path>) -> anyhow::Result<(EngineConfig, String)> {
    match path {
        None => Ok((
            EngineConfig::from_toml_str(DEFAULT_I4_TOML).context("the built-in I4")?,
            "built in".to_string(),
        )),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read engine file {}", p.display()))?;
            let config = EngineConfig::from_toml_str(&text)
                .with_context(|| format!("engine file {}", p.display()))?;
            Ok((config, p.display().to_string()))
        }
    }
}

pub(crate) fn load_scenario(
    source: &ParamSource,
    path: Option<&Path>,
) -> anyhow::Result<(Scenario, String)> {
    match path {
        None => Ok((
            Scenario::from_toml_str_over("", &source.params)
                .context("the built-in paper scenario")?,
            "built in".to_string(),
        )),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read scenario file {}", p.display()))?;
            let s = Scenario::from_toml_str_over(&text, &source.params)
                .with_context(|| format!("scenario file {}", p.display()))?;
            Ok((s, p.display().to_string()))
        }
    }
}

/// The speeds of a `--rpm-sweep FROM:TO:STEP`, as given and expanded.
#[derive(Debug, Clone, PartialEq)]
struct RpmSweep {
    /// The flag's value as given, for messages.
    text: String,
    from: f64,
    to: f64,
    step: f64,
    /// `FROM + k STEP` for k = 0, 1, ... while not beyond TO, ascending.
    points: Vec<f64>,
}

/// Parses `FROM:TO:STEP` (rpm): three finite numbers, FROM <= TO, STEP > 0, at most
/// [`MAX_SWEEP_POINTS`] speeds. The engine's speed range is checked later ([`check_sweep_range`]).
fn parse_sweep(text: &str) -> anyhow::Result<RpmSweep> {
    let parts: Vec<&str> = text.split(':').map(str::trim).collect();
    if parts.len() != 3 || parts.iter().any(|p| p.is_empty()) {
        usage!("--rpm-sweep must be FROM:TO:STEP, three speeds [rpm] separated by ':', got {text}");
    }
    let mut numbers = [0.0; 3];
    for ((slot, part), name) in numbers.iter_mut().zip(&parts).zip(["FROM", "TO", "STEP"]) {
        match part.parse::<f64>() {
            Ok(x) if x.is_finite() => *slot = x,
            _ => usage!(
                "--rpm-sweep must be FROM:TO:STEP with numbers [rpm], got {text} ({name} {part:?} is not a finite number)"
            ),
        }
    }
    let [from, to, step] = numbers;
    if step <= 0.0 {
        usage!("--rpm-sweep must be FROM:TO:STEP with 0 < STEP, got {text}");
    }
    if from > to {
        usage!("--rpm-sweep must be FROM:TO:STEP with FROM <= TO, got {text}");
    }
    // A hair of tolerance so that TO is a point when TO - FROM is a multiple of STEP.
    let count = ((to - from) / step + 1e-9).floor() + 1.0;
    if count > MAX_SWEEP_POINTS as f64 {
        usage!(
            "--rpm-sweep must be FROM:TO:STEP with at most {MAX_SWEEP_POINTS} speeds, got {text} ({count} speeds)"
        );
    }
    let points = (0..count as usize)
        .map(|k| (from + k as f64 * step).min(to))
        .collect();
    Ok(RpmSweep {
        text: text.to_string(),
        from,
        to,
        step,
        points,
    })
}

/// Every speed of the sweep within the engine's speed range.
fn check_sweep_range(sweep: &RpmSweep, range: SpeedRange) -> anyhow::Result<()> {
    let outside = if sweep.from < range.min_rpm {
        Some(format!(
            "FROM {} is below {} rpm",
            sweep.from, range.min_rpm
        ))
    } else if sweep.to > range.max_rpm {
        Some(format!("TO {} is above {} rpm", sweep.to, range.max_rpm))
    } else {
        None
    };
    if let Some(why) = outside {
        usage!(
            "--rpm-sweep must be within the engine's speed range {}..={} rpm, got {} ({why})",
            range.min_rpm,
            range.max_rpm,
            sweep.text
        );
    }
    Ok(())
}

/// A progress line is due when `k` (after a step of `step`) reaches the end or a new percent of
/// `total`.
fn progress_due(k: u64, step: u64, total: u64) -> bool {
    let total = total.max(1);
    k >= total || (k * 100) / total != (k.saturating_sub(step) * 100) / total
}

/// What the command runs: one speed or a sweep.
enum Speeds {
    One(f64),
    Sweep(RpmSweep),
    Profile(SpeedProfile, PathBuf),
}

/// Says on stderr that the scheduler plans with the nominal actuator's valve timing when the
/// actuator is another (`--params`) and the engine file has no `[valve_timing]` of its own: the
/// feasibility rule is measured on the nominal actuator (benches/exhaust-opening.py), so say so
/// rather than plan silently with it.
pub(crate) fn note_nominal_timing(who: &str, source: &ParamSource, config: &EngineConfig) {
    if let (Some(path), None) = (&source.path, &config.valve_timing) {
        let t = ValveTiming::default();
        eprintln!(
            "{who}: note: the scheduler plans with the nominal actuator's valve timing ({:.2} ms transitions, exhaust openings of {:.2} ms + {:.1} us/N of blowdown, at most {:.0} N), not one measured on {}; an engine file's [valve_timing] table sets it (docs/engine.md)",
            t.transition_s * 1e3,
            t.exhaust_opening_s * 1e3,
            t.exhaust_opening_s_per_n * 1e6,
            t.max_blowdown_n,
            path.display()
        );
    }
}

/// Everything a simulation needs besides its speed, loaded and checked.
struct Setup {
    config: EngineConfig,
    engine_from: String,
    scenario: Scenario,
    scenario_from: String,
    controller: ControllerChoice,
}

pub fn run(source: &ParamSource, args: &SimArgs) -> anyhow::Result<()> {
    // Flags that need no file first, so a bad flag is a usage error whatever the files.
    if !(args.load.is_finite() && (0.0..=1.0).contains(&args.load)) {
        usage!("--load must be in 0..=1, got {}", args.load);
    }
    if !(1..=MAX_CYCLES).contains(&args.cycles) {
        usage!("--cycles must be in 1..={MAX_CYCLES}, got {}", args.cycles);
    }
    let speeds = match (
        args.rpm,
        args.rpm_sweep.as_deref(),
        args.speed_profile.as_deref(),
    ) {
        (Some(rpm), None, None) => {
            if !(rpm.is_finite() && rpm > 0.0) {
                usage!("--rpm must be a positive engine speed, got {rpm}");
            }
            Speeds::One(rpm)
        }
        (None, Some(text), None) => Speeds::Sweep(parse_sweep(text)?),
        (None, None, Some(path)) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read speed profile {}", path.display()))?;
            let profile = SpeedProfile::from_csv_str(&text)
                .with_context(|| format!("speed profile {}", path.display()))?;
            Speeds::Profile(profile, path.to_path_buf())
        }
        // clap's group makes exactly one of them required; this is its message.
        _ => usage!("give exactly one of --rpm, --rpm-sweep and --speed-profile"),
    };
    check_plot_path(args.plot.as_deref())?;
    for (what, path) in [("events file", &args.events), ("figure", &args.plot)] {
        if let Some(dir) = path.as_deref().and_then(Path::parent) {
            if !dir.as_os_str().is_empty() && !dir.is_dir() {
                anyhow::bail!(
                    "cannot write {what}: directory {} does not exist",
                    dir.display()
                );
            }
        }
    }
    let (config, engine_from) = load_engine(args.engine.as_deref())?;
    let range = config.speed;
    match &speeds {
        Speeds::One(rpm) => {
            if !(range.min_rpm..=range.max_rpm).contains(rpm) {
                usage!(
                    "--rpm must be within the engine's speed range {}..={} rpm, got {}",
                    range.min_rpm,
                    range.max_rpm,
                    rpm
                );
            }
        }
        Speeds::Sweep(sweep) => check_sweep_range(sweep, range)?,
        Speeds::Profile(profile, path) => {
            let crank =
                Crank::new(profile).with_context(|| format!("speed profile {}", path.display()))?;
            crank
                .check_range(&range)
                .with_context(|| format!("speed profile {}", path.display()))?;
        }
    }
    let (scenario, scenario_from) = load_scenario(source, args.scenario.as_deref())?;
    let controller = match args.controller {
        ControllerArg::OpenLoop => ControllerChoice::OpenLoop(OpenLoopCatch::default()),
        ControllerArg::Lq => ControllerChoice::Lq,
        ControllerArg::LqLearn => ControllerChoice::LqLearn,
    };
    note_nominal_timing("camless sim", source, &config);
    let setup = Setup {
        config,
        engine_from,
        scenario,
        scenario_from,
        controller,
    };
    match speeds {
        Speeds::One(rpm) => run_one(source, args, &setup, &SpeedProfile::Constant { rpm }),
        Speeds::Sweep(sweep) => run_sweep(source, args, &setup, &sweep),
        Speeds::Profile(profile, _) => run_one(source, args, &setup, &profile),
    }
}

fn run_one(
    source: &ParamSource,
    args: &SimArgs,
    setup: &Setup,
    speed: &SpeedProfile,
) -> anyhow::Result<()> {
    let rpm = match speed {
        SpeedProfile::Constant { rpm } => *rpm,
        _ => 0.0,
    };
    let Setup {
        config,
        scenario,
        controller,
        ..
    } = setup;
    let seed = args.seed.unwrap_or(scenario.seed);
    let op = SimOptions {
        rpm,
        load: args.load,
        cycles: args.cycles,
        seed,
    };

    let terminal = std::io::stderr().is_terminal();
    let done = AtomicU64::new(0);
    let progress = |step: u64, total: u64| {
        if !terminal {
            return;
        }
        let k = done.fetch_add(step, Ordering::Relaxed) + step;
        if progress_due(k, step, total) {
            eprint!("\rsim: {k}/{total} transitions");
        }
    };
    let trace = TraceOptions {
        last_cycle_lift: args.plot.is_some(),
        ..TraceOptions::default()
    };
    let designs = DesignCache::new();
    let report = simulate_speed(
        config,
        scenario,
        *controller,
        op,
        speed,
        trace,
        &progress,
        &designs,
    )
    .context("engine simulation")?;
    if terminal {
        eprint!("\r\x1b[K");
    }

    if let Some(path) = &args.events {
        write_events(path, &[(None, &report.events)])
            .with_context(|| format!("cannot write events file {}", path.display()))?;
    }
    let figures = match &args.plot {
        Some(path) => {
            let contact = sibling(path, "contact");
            lift_figure(&report)
                .write_svg(path)
                .with_context(|| format!("writing figure {}", path.display()))?;
            contact_figure(&report)
                .write_svg(&contact)
                .with_context(|| format!("writing figure {}", contact.display()))?;
            Some((path.clone(), contact))
        }
        None => None,
    };
    if args.json {
        return print_json(&report);
    }
    let mut out = std::io::stdout().lock();
    let speed = if report.speed == "constant" {
        format!("{} rpm", report.rpm)
    } else {
        format!("speed {} (mean {:.0} rpm)", report.speed, report.rpm)
    };
    let cycles = format!("{} cycles ({:.3} s)", report.cycles, report.duration_s);
    print_header(&mut out, source, setup, &report, &speed, &cycles, true)?;
    print_table(&mut out, &report)?;
    if let Some(path) = &args.events {
        writeln!(
            out,
            "{} transitions written to {}",
            report.events.len(),
            path.display()
        )?;
    }
    if let Some((lift, contact)) = figures {
        writeln!(
            out,
            "figures written to {} (valve lift) and {} (contact velocity)",
            lift.display(),
            contact.display()
        )?;
    }
    Ok(())
}

/// The lines above a table: what was simulated, where its engine and scenario came from, the
/// scheduler's summary (one run) and the deactivated cylinders.
fn print_header(
    out: &mut impl Write,
    source: &ParamSource,
    setup: &Setup,
    r: &SimReport,
    speed: &str,
    cycles: &str,
    scheduler: bool,
) -> std::io::Result<()> {
    let mut header = format!(
        "engine {} ({}), {speed}, load {}, {cycles}, controller {}, seed {}; scenario {} ({})",
        r.engine, setup.engine_from, r.load, r.controller, r.seed, r.scenario, setup.scenario_from
    );
    if source.path.is_some() {
        header.push_str(&format!(", actuator {}", source.describe()));
    }
    writeln!(out, "{header}")?;
    if scheduler {
        writeln!(out, "scheduler: {}", r.scheduler)?;
    }
    if !r.deactivated_cylinders.is_empty() {
        writeln!(
            out,
            "deactivated cylinders: {:?} (their valves stay closed)",
            r.deactivated_cylinders
        )?;
    }
    Ok(())
}

fn kind_name(kind: ValveKind) -> &'static str {
    match kind {
        ValveKind::Intake => "intake",
        ValveKind::Exhaust => "exhaust",
    }
}

/// The valve-lift diagram: one panel per cylinder over its own last cycle, each valve's lift
/// [mm] against the crank angle of the cylinder's cycle, its target open and close angles as
/// dashed vertical lines in its colour.
fn lift_figure(report: &SimReport) -> TimeTraces {
    let cycle = report.cycles;
    let mut fig = TimeTraces::new(format!(
        "Valve lift over the last cycle (cycle {cycle} of {cycle}): {}, {} rpm, load {}, controller {}",
        report.engine, report.rpm, report.load, report.controller
    ))
    .x_label("crank angle of the cylinder's cycle [deg] (0 = its firing TDC)")
    .x_range(0.0, 720.0);
    for cylinder in 1..=report.cylinders {
        let traces: Vec<&LiftTrace> = report
            .lift
            .iter()
            .filter(|t| t.cylinder == cylinder)
            .collect();
        let mut label = format!("cylinder {cylinder} lift [mm]");
        if report.deactivated_cylinders.contains(&cylinder) {
            label = format!("cylinder {cylinder} (off) lift [mm]");
        }
        let mut panel = Panel::new(label).y_range(0.0, LIFT_AXIS_MM);
        // Intake valves in blues, exhaust valves in reds; a kind's targets once, in its colour.
        let mut targets: Vec<(f64, Rgb)> = Vec::new();
        for kind in [ValveKind::Intake, ValveKind::Exhaust] {
            let shades = match kind {
                ValveKind::Intake => [palette(0), palette(7), palette(4)],
                ValveKind::Exhaust => [palette(1), palette(3), palette(5)],
            };
            for (j, t) in traces.iter().filter(|t| t.kind == kind).enumerate() {
                let colour = shades[j % shades.len()];
                let points: Vec<(f64, f64)> = t
                    .samples
                    .iter()
                    .map(|&(deg, lift)| (deg, lift * 1e3))
                    .collect();
                panel = panel.series(Series::line(t.valve.clone(), points).colour(colour));
                for &(open, close) in &t.targets {
                    for x in [open, close] {
                        if !targets
                            .iter()
                            .any(|&(y, c)| c == shades[0] && (y - x).abs() < 1e-6)
                        {
                            targets.push((x, shades[0]));
                        }
                    }
                }
            }
        }
        for (x, colour) in targets {
            panel =
                panel.series(Series::dashed("", vec![(x, 0.0), (x, LIFT_AXIS_MM)]).colour(colour));
        }
        if cylinder == 1 {
            panel = panel.series(
                Series::dashed(
                    "dashed: target open, close (intake blue, exhaust red)",
                    Vec::new(),
                )
                .colour(Rgb(0, 0, 0)),
            );
        }
        fig = fig.panel(panel);
    }
    fig
}

/// Counts per bin of `CONTACT_BIN_MPS` from 0 over `bins` bins, as a step outline.
fn histogram(values: &[f64], bins: usize) -> Vec<(f64, f64)> {
    let mut counts = vec![0u64; bins];
    for &v in values {
        let k = ((v.max(0.0) / CONTACT_BIN_MPS).floor() as usize).min(bins - 1);
        counts[k] += 1;
    }
    let mut pts = vec![(0.0, 0.0)];
    for (k, &c) in counts.iter().enumerate() {
        let lo = k as f64 * CONTACT_BIN_MPS;
        pts.push((lo, c as f64));
        pts.push((lo + CONTACT_BIN_MPS, c as f64));
    }
    pts.push((bins as f64 * CONTACT_BIN_MPS, 0.0));
    pts
}

/// Histogram of the contact velocities of every landed transition (touched, no failure),
/// intake and exhaust valves as separate series.
fn contact_figure(report: &SimReport) -> XyFigure {
    let landed = |kind: ValveKind| -> Vec<f64> {
        report
            .events
            .iter()
            .filter(|e| e.touch_deg.is_some() && !e.failed())
            .filter(|e| report.valves.get(e.valve_index).map(|v| v.kind) == Some(kind))
            .filter_map(|e| e.contact_velocity_mps)
            .collect()
    };
    let groups = [ValveKind::Intake, ValveKind::Exhaust].map(|k| (k, landed(k)));
    let top = groups
        .iter()
        .flat_map(|(_, v)| v.iter().copied())
        .fold(0.0_f64, f64::max);
    let bins = ((top / CONTACT_BIN_MPS).floor() as usize + 1).max(2);
    let mut fig = XyFigure::new(
        format!(
            "Contact velocity of the landed transitions, bins of {CONTACT_BIN_MPS} m/s: {}, {} rpm, load {}, {} cycles",
            report.engine, report.rpm, report.load, report.cycles
        ),
        "contact velocity [m/s]",
        "landed transitions per bin",
    )
    .x_range(0.0, bins as f64 * CONTACT_BIN_MPS);
    let mut most = 1.0_f64;
    for (j, (kind, values)) in groups.iter().enumerate() {
        let pts = histogram(values, bins);
        most = pts.iter().map(|p| p.1).fold(most, f64::max);
        fig = fig.series(
            Series::line(
                format!("{} ({} landed)", kind_name(*kind), values.len()),
                pts,
            )
            .colour(palette(j)),
        );
    }
    fig.y_range(0.0, most * 1.1)
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.digits$}"))
}

fn row(label: &str, f: &Figures, note: &str) -> String {
    format!(
        "{label:<8} {:>6} {:>6} {:>8} {:>8} {:>9} {:>9} {:>9} {:>6} {:>10}{note}",
        f.events,
        f.landed,
        opt(f.contact_velocity_mean_mps, 4),
        opt(f.contact_velocity_max_mps, 4),
        opt(f.timing_error_p99_deg, 3),
        opt(f.timing_error_mean_deg, 3),
        opt(f.energy_per_event_j, 3),
        f.failures,
        f.infeasible,
    )
}

fn print_table(out: &mut impl Write, report: &SimReport) -> std::io::Result<()> {
    writeln!(
        out,
        "{:<8} {:>6} {:>6} {:>8} {:>8} {:>9} {:>9} {:>9} {:>6} {:>10}",
        "valve",
        "events",
        "landed",
        "v mean",
        "v max",
        "|err| p99",
        "err mean",
        "E/event",
        "fail",
        "infeasible"
    )?;
    writeln!(
        out,
        "{:<8} {:>6} {:>6} {:>8} {:>8} {:>9} {:>9} {:>9} {:>6} {:>10}",
        "", "", "", "[m/s]", "[m/s]", "[deg]", "[deg]", "[J]", "", ""
    )?;
    for v in &report.valves {
        let mut note = String::new();
        if v.deactivated {
            note.push_str("  deactivated");
        }
        if !v.closed_at_end {
            note.push_str("  NOT closed at the end");
        }
        writeln!(out, "{}", row(&v.valve, &v.figures, &note))?;
    }
    let t = &report.total;
    writeln!(
        out,
        "{}",
        row(
            "engine",
            t,
            &format!(
                "  ({} of {} transitions landed, {} degraded, {} skipped, {} at a limited load{}, {} clearance flags)",
                t.landed,
                t.transitions,
                t.degraded,
                t.skipped,
                t.load_limited,
                // How far the scheduler took the load down, where it did.
                match (t.load_limited, report.lowest_cylinder_load) {
                    (1.., Some(load)) => format!(" (cylinder load down to {load:.3})"),
                    _ => String::new(),
                },
                t.clearance_flags
            )
        )
    )
}

fn cell(v: Option<f64>) -> String {
    v.map_or_else(String::new, |x| x.to_string())
}

/// Writes the transitions of one run (`rpm` `None`: the columns of [`EVENT_COLUMNS`]) or of a
/// sweep (every run with its speed: an `rpm` column first).
pub(crate) fn write_events(
    path: &Path,
    runs: &[(Option<f64>, &[EventRecord])],
) -> anyhow::Result<()> {
    let sweep = runs.iter().any(|(rpm, _)| rpm.is_some());
    let mut w = csv::Writer::from_path(path)?;
    if sweep {
        w.write_record(std::iter::once("rpm").chain(EVENT_COLUMNS))?;
    } else {
        w.write_record(EVENT_COLUMNS)?;
    }
    for (rpm, events) in runs {
        for e in *events {
            let cells = [
                e.valve_index.to_string(),
                e.valve.clone(),
                e.cycle.to_string(),
                e.kind.name().to_string(),
                e.target_deg.to_string(),
                e.command_s.to_string(),
                e.command_deg.to_string(),
                cell(e.depart_deg),
                cell(e.touch_deg),
                cell(e.actual_deg),
                cell(e.timing_error_deg),
                cell(e.release_delay_ms),
                cell(e.transition_ms),
                cell(e.contact_velocity_mps),
                e.energy_j.to_string(),
                e.gas_force_n.to_string(),
                e.degraded.to_string(),
                e.clearance_flag.to_string(),
                e.failures.describe(),
            ];
            if sweep {
                w.write_record(std::iter::once(cell(*rpm)).chain(cells))?;
            } else {
                w.write_record(cells)?;
            }
        }
    }
    w.flush()?;
    Ok(())
}

/// The JSON of a sweep: every speed's report as `camless sim --json` prints it, ascending.
#[derive(Debug, Serialize)]
struct SweepJson<'a> {
    sweep: &'a [SimReport],
    /// The lowest speed of the sweep with an infeasible event (none: `null`).
    first_infeasible_rpm: Option<f64>,
    /// The engine's `strategy.infeasible`: how an infeasible event was flown, per valve kind.
    degradation_rule: Infeasible,
}

/// One valve kind's scheduler counts over a report: (infeasible, degraded, skipped).
fn kind_counts(report: &SimReport, kind: ValveKind) -> (u64, u64, u64) {
    report
        .valves
        .iter()
        .filter(|v| v.kind == kind)
        .fold((0, 0, 0), |(i, d, s), v| {
            (
                i + v.figures.infeasible,
                d + v.figures.degraded,
                s + v.figures.skipped,
            )
        })
}

/// The lowest speed whose report has an infeasible event (of `kind`, or of any kind).
fn first_infeasible(reports: &[SimReport], kind: Option<ValveKind>) -> Option<f64> {
    reports
        .iter()
        .find(|r| match kind {
            None => r.total.infeasible > 0,
            Some(k) => kind_counts(r, k).0 > 0,
        })
        .map(|r| r.rpm)
}

fn degrade_name(rule: Degrade) -> &'static str {
    match rule {
        Degrade::HoldTdcEdge => "hold_tdc_edge",
        Degrade::HoldBdcEdge => "hold_bdc_edge",
        Degrade::Centred => "centred",
        Degrade::Skip => "skip",
    }
}

/// What a rule does to an infeasible event of `kind` (docs/engine.md, "Degradation rule").
fn degrade_meaning(rule: Degrade, kind: ValveKind) -> &'static str {
    match (rule, kind) {
        (Degrade::HoldTdcEdge, ValveKind::Intake) => {
            "shortest feasible event, IVO kept, IVC moved later"
        }
        (Degrade::HoldTdcEdge, ValveKind::Exhaust) => {
            "shortest feasible event, EVC kept, EVO moved earlier"
        }
        (Degrade::HoldBdcEdge, ValveKind::Intake) => {
            "shortest feasible event, IVC kept as far as the piston allows, IVO moved earlier"
        }
        (Degrade::HoldBdcEdge, ValveKind::Exhaust) => {
            "shortest feasible event, EVO kept as far as the piston allows, EVC moved later"
        }
        (Degrade::Centred, _) => "shortest feasible event around the middle of the requested one",
        (Degrade::Skip, _) => "nothing flown, the cylinder closed for the cycle",
    }
}

fn run_sweep(
    source: &ParamSource,
    args: &SimArgs,
    setup: &Setup,
    sweep: &RpmSweep,
) -> anyhow::Result<()> {
    let Setup {
        config,
        scenario,
        controller,
        ..
    } = setup;
    let seed = args.seed.unwrap_or(scenario.seed);
    let terminal = std::io::stderr().is_terminal();
    let n = sweep.points.len();
    let mut reports = Vec::with_capacity(n);
    // One load, one blowdown: the valves' designs are the same at every speed.
    let designs = DesignCache::new();
    for (i, &rpm) in sweep.points.iter().enumerate() {
        let op = SimOptions {
            rpm,
            load: args.load,
            cycles: args.cycles,
            seed,
        };
        let done = AtomicU64::new(0);
        let progress = |step: u64, total: u64| {
            if !terminal {
                return;
            }
            let k = done.fetch_add(step, Ordering::Relaxed) + step;
            if progress_due(k, step, total) {
                eprint!(
                    "\rsim: {rpm} rpm (speed {} of {n}): {k}/{total} transitions\x1b[K",
                    i + 1
                );
            }
        };
        let speed = SpeedProfile::Constant { rpm };
        let trace = TraceOptions::default();
        let report = simulate_speed(
            config,
            scenario,
            *controller,
            op,
            &speed,
            trace,
            &progress,
            &designs,
        )
        .with_context(|| format!("engine simulation at {rpm} rpm"))?;
        reports.push(report);
    }
    if terminal {
        eprint!("\r\x1b[K");
    }
    let first = first_infeasible(&reports, None);
    let rule = config.strategy.infeasible;

    if let Some(path) = &args.events {
        let runs: Vec<(Option<f64>, &[EventRecord])> = reports
            .iter()
            .map(|r| (Some(r.rpm), r.events.as_slice()))
            .collect();
        write_events(path, &runs)
            .with_context(|| format!("cannot write events file {}", path.display()))?;
    }
    if let Some(path) = &args.plot {
        sweep_figure(&reports, first)
            .write_svg(path)
            .with_context(|| format!("writing figure {}", path.display()))?;
    }
    if args.json {
        return print_json(&SweepJson {
            sweep: &reports,
            first_infeasible_rpm: first,
            degradation_rule: rule,
        });
    }

    let mut out = std::io::stdout().lock();
    let Some(r0) = reports.first() else {
        anyhow::bail!("--rpm-sweep {} has no speeds", sweep.text);
    };
    let speed = format!(
        "rpm sweep {} ({n} speeds from {} to {} rpm)",
        sweep.text,
        sweep.points.first().copied().unwrap_or(sweep.from),
        sweep.points.last().copied().unwrap_or(sweep.to),
    );
    let cycles = format!("{} cycles per speed", r0.cycles);
    print_header(&mut out, source, setup, r0, &speed, &cycles, false)?;
    print_sweep_table(&mut out, &reports)?;

    // Where events first become infeasible, per kind, with the speed below it in the sweep.
    match first {
        None => writeln!(
            out,
            "no infeasible events in the sweep ({} to {} rpm)",
            r0.rpm,
            reports.last().map_or(r0.rpm, |r| r.rpm)
        )?,
        Some(rpm) => {
            let mut line = format!("events first become infeasible at {rpm} rpm");
            let below = reports.iter().rev().find(|r| r.rpm < rpm).map(|r| r.rpm);
            if let Some(b) = below {
                line.push_str(&format!(" (none at {b} rpm)"));
            } else {
                line.push_str(" (the lowest speed of the sweep)");
            }
            let kinds: Vec<String> = [ValveKind::Intake, ValveKind::Exhaust]
                .into_iter()
                .map(|k| match first_infeasible(&reports, Some(k)) {
                    Some(r) => format!("{} from {r} rpm", kind_name(k)),
                    None => format!("{} never", kind_name(k)),
                })
                .collect();
            line.push_str(&format!(": {}", kinds.join(", ")));
            writeln!(out, "{line}")?;
        }
    }
    // The rule as the scheduler applied it (the engine's valve timing, as in
    // `camless_enginesim::simulate`), against the blowdown at the base EVO of the most loaded
    // cylinder.
    let timing = config.valve_timing();
    let dwell_s = config.strategy.min_dwell_ms * 1e-3;
    let cylinder_load = config
        .cylinder_loads(r0.load)
        .into_iter()
        .fold(0.0, f64::max);
    let blowdown_n =
        Blowdown::at_evo(config, cylinder_load, config.timing.evo_deg).force_at_evo_n();
    writeln!(
        out,
        "scheduler: an event shorter than its opening + T + r + dwell at the speed is infeasible, {:.2} ms intake and {:.2} ms exhaust (T {:.2} ms and an intake opening the same, an exhaust opening {:.2} ms against the {:.0} N of blowdown at the base EVO, {:.2} ms + {:.1} us/N, r {:.2} ms, dwell {:.2} ms); no exhaust event is placed against more than {:.0} N of blowdown; the engine's degradation rule:",
        timing.min_event_s(ValveKind::Intake, dwell_s, 0.0) * 1e3,
        timing.min_event_s(ValveKind::Exhaust, dwell_s, blowdown_n) * 1e3,
        timing.transition_s * 1e3,
        timing.opening_s(ValveKind::Exhaust, blowdown_n) * 1e3,
        blowdown_n,
        timing.exhaust_opening_s * 1e3,
        timing.exhaust_opening_s_per_n * 1e6,
        timing.release_delay_s * 1e3,
        dwell_s * 1e3,
        timing.max_blowdown_n
    )?;
    for kind in [ValveKind::Intake, ValveKind::Exhaust] {
        let (i, d, s) = reports.iter().fold((0, 0, 0), |acc, r| {
            let c = kind_counts(r, kind);
            (acc.0 + c.0, acc.1 + c.1, acc.2 + c.2)
        });
        writeln!(
            out,
            "  {:<7} {} ({}): {i} infeasible events over the sweep, {d} degraded, {s} skipped",
            kind_name(kind),
            degrade_name(rule.rule(kind)),
            degrade_meaning(rule.rule(kind), kind)
        )?;
    }
    if let Some(path) = &args.events {
        let count: usize = reports.iter().map(|r| r.events.len()).sum();
        writeln!(
            out,
            "{count} transitions at {n} speeds written to {}",
            path.display()
        )?;
    }
    if let Some(path) = &args.plot {
        writeln!(
            out,
            "figure written to {} (sweep against rpm)",
            path.display()
        )?;
    }
    Ok(())
}

/// `num / den` in percent, NaN (a gap in the line) when `den` is 0.
fn percent(num: u64, den: u64) -> f64 {
    if den == 0 {
        f64::NAN
    } else {
        100.0 * num as f64 / den as f64
    }
}

fn print_sweep_table(out: &mut impl Write, reports: &[SimReport]) -> std::io::Result<()> {
    let line = |cols: [&str; 15]| {
        format!(
            "{:>7} {:>6} {:>10} {:>9} {:>8} {:>7} {:>7} {:>9} {:>13} {:>6} {:>8} {:>8} {:>9} {:>8} {:>9}",
            cols[0],
            cols[1],
            cols[2],
            cols[3],
            cols[4],
            cols[5],
            cols[6],
            cols[7],
            cols[8],
            cols[9],
            cols[10],
            cols[11],
            cols[12],
            cols[13],
            cols[14]
        )
    };
    writeln!(
        out,
        "{}",
        line([
            "rpm",
            "events",
            "infeasible",
            "(in/ex)",
            "degraded",
            "skipped",
            "limited",
            "clearance",
            "landed/trans",
            "fail",
            "v mean",
            "v max",
            "|err| p99",
            "E/event",
            "cyl load",
        ])
    )?;
    writeln!(
        out,
        "{}",
        line(["", "", "", "", "", "", "", "", "", "", "[m/s]", "[m/s]", "[deg]", "[J]", "min"])
    )?;
    for r in reports {
        let t = &r.total;
        let (inf_in, _, _) = kind_counts(r, ValveKind::Intake);
        let (inf_ex, _, _) = kind_counts(r, ValveKind::Exhaust);
        writeln!(
            out,
            "{}",
            line([
                &r.rpm.to_string(),
                &t.events.to_string(),
                &t.infeasible.to_string(),
                &format!("{inf_in}/{inf_ex}"),
                &t.degraded.to_string(),
                &t.skipped.to_string(),
                &t.load_limited.to_string(),
                &t.clearance_flags.to_string(),
                &format!("{}/{}", t.landed, t.transitions),
                &t.failures.to_string(),
                &opt(t.contact_velocity_mean_mps, 4),
                &opt(t.contact_velocity_max_mps, 4),
                &opt(t.timing_error_p99_deg, 3),
                &opt(t.energy_per_event_j, 3),
                &opt(r.lowest_cylinder_load, 3),
            ])
        )?;
    }
    Ok(())
}

/// A line through a sweep's values with a cross at each (the cross shows a lone point too).
fn sweep_series(panel: Panel, name: &str, colour: Rgb, points: Vec<(f64, f64)>) -> Panel {
    panel
        .series(Series::line(name, points.clone()).colour(colour))
        .series(Series::markers("", points).colour(colour))
}

/// A fitted panel, or 0..1 when it has no value at all (a fitted axis needs data).
fn fitted(panel: Panel) -> Panel {
    let any = panel
        .series
        .iter()
        .any(|s| s.points.iter().any(|p| p.1.is_finite()));
    if any {
        panel
    } else {
        panel.y_range(0.0, 1.0)
    }
}

/// The sweep against rpm: infeasible events and failed transitions in percent, contact
/// velocity mean and max, timing error p99, energy per event; a marker where events first
/// become infeasible.
fn sweep_figure(reports: &[SimReport], first: Option<f64>) -> TimeTraces {
    let series = |f: &dyn Fn(&SimReport) -> f64| -> Vec<(f64, f64)> {
        reports.iter().map(|r| (r.rpm, f(r))).collect()
    };
    let nan = |v: Option<f64>| v.unwrap_or(f64::NAN);
    let (engine, load, cycles, controller, seed) = reports.first().map_or_else(
        || (String::new(), 0.0, 0, String::new(), 0),
        |r| {
            (
                r.engine.clone(),
                r.load,
                r.cycles,
                r.controller.clone(),
                r.seed,
            )
        },
    );
    let mut fig = TimeTraces::new(format!(
        "Speed sweep: {engine}, load {load}, {cycles} cycles per speed, controller {controller}, seed {seed}"
    ))
    .x_label("engine speed [rpm]");
    let mut share = Panel::new("share of events [%]").y_range(0.0, 100.0);
    share = sweep_series(
        share,
        "infeasible events (% of planned)",
        palette(1),
        series(&|r| percent(r.total.infeasible, r.total.events + r.total.skipped)),
    );
    share = sweep_series(
        share,
        "failed transitions (% of flown)",
        palette(0),
        series(&|r| percent(r.total.failures, r.total.transitions)),
    );
    let mut velocity = Panel::new("contact velocity [m/s]");
    velocity = sweep_series(
        velocity,
        "mean",
        palette(0),
        series(&|r| nan(r.total.contact_velocity_mean_mps)),
    );
    velocity = sweep_series(
        velocity,
        "max",
        palette(1),
        series(&|r| nan(r.total.contact_velocity_max_mps)),
    );
    let timing = sweep_series(
        Panel::new("timing error |err| p99 [deg]"),
        "|timing error| p99",
        palette(2),
        series(&|r| nan(r.total.timing_error_p99_deg)),
    );
    let energy = sweep_series(
        Panel::new("energy per event [J]"),
        "supply energy per event",
        palette(4),
        series(&|r| nan(r.total.energy_per_event_j)),
    );
    // What the scheduler left of the load: below the load asked where the exhaust could not be
    // placed against the full blowdown, nothing where every cylinder was skipped.
    let cylinder_load = sweep_series(
        Panel::new("cylinder load").y_range(0.0, 1.05),
        "lowest cylinder load planned",
        palette(3),
        series(&|r| nan(r.lowest_cylinder_load)),
    );
    for panel in [share, velocity, timing, energy] {
        fig = fig.panel(fitted(panel));
    }
    fig = fig.panel(cylinder_load);
    if let Some(rpm) = first {
        fig = fig.marker(rpm, format!("first infeasible events ({rpm} rpm)"));
    }
    fig
}
