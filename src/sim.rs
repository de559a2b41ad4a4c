//! `camless sim`: the in-process simulation of a whole engine (issue 4), thin over
//! `camless-enginesim`: the scheduler plans every cycle, every valve flies its events in closed
//! loop in the scenario, rayon over valves. A table per valve and a whole-engine line, or the
//! report as JSON; every transition as CSV with `--events`; with `--plot` a valve-lift diagram
//! of the last cycle per cylinder and a contact velocity histogram. docs/sim.md describes it.

use crate::closed_loop::ControllerArg;
use crate::params::ParamSource;
use crate::usage;
use crate::valve::{check_plot_path, print_json};
use anyhow::Context;
use camless_engine::ValveKind;
use camless_engine::{EngineConfig, DEFAULT_I4_TOML};
use camless_enginesim::{
    simulate_traced, EventRecord, Figures, LiftTrace, SimOptions, SimReport, TraceOptions,
};
use camless_plot::{palette, Panel, Rgb, Series, TimeTraces, XyFigure};
use camless_testbench::{ControllerChoice, OpenLoopCatch, Scenario};
use clap::Args;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// The most cycles one command simulates.
const MAX_CYCLES: u64 = 100_000;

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
pub struct SimArgs {
    /// Engine file (TOML, docs/engine.md). Default: the I4 built into the program
    /// (deploy/config/i4.toml).
    #[arg(long, value_name = "FILE")]
    engine: Option<PathBuf>,
    /// Constant engine speed [rpm], within the engine's speed range.
    #[arg(long, value_name = "R")]
    rpm: f64,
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
    /// The valve controller.
    #[arg(long, value_enum, default_value_t = ControllerArg::Lq)]
    controller: ControllerArg,
    /// Print the report as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Write every transition as CSV to this file (columns in docs/sim.md).
    #[arg(long, value_name = "FILE")]
    events: Option<PathBuf>,
    /// Write the valve-lift diagram of the last cycle (one panel per cylinder) to FILE.svg and
    /// the contact velocity histogram to FILE-contact.svg.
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

fn load_engine(path: Option<&Path>) -> anyhow::Result<(EngineConfig, String)> {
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

fn load_scenario(source: &ParamSource, path: Option<&Path>) -> anyhow::Result<(Scenario, String)> {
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

pub fn run(source: &ParamSource, args: &SimArgs) -> anyhow::Result<()> {
    // Flags that need no file first, so a bad flag is a usage error whatever the files.
    if !(args.load.is_finite() && (0.0..=1.0).contains(&args.load)) {
        usage!("--load must be in 0..=1, got {}", args.load);
    }
    if !(1..=MAX_CYCLES).contains(&args.cycles) {
        usage!("--cycles must be in 1..={MAX_CYCLES}, got {}", args.cycles);
    }
    if !(args.rpm.is_finite() && args.rpm > 0.0) {
        usage!("--rpm must be a positive engine speed, got {}", args.rpm);
    }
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
    if !(range.min_rpm..=range.max_rpm).contains(&args.rpm) {
        usage!(
            "--rpm must be within the engine's speed range {}..={} rpm, got {}",
            range.min_rpm,
            range.max_rpm,
            args.rpm
        );
    }
    let (scenario, scenario_from) = load_scenario(source, args.scenario.as_deref())?;
    let seed = args.seed.unwrap_or(scenario.seed);
    let controller = match args.controller {
        ControllerArg::OpenLoop => ControllerChoice::OpenLoop(OpenLoopCatch::default()),
        ControllerArg::Lq => ControllerChoice::Lq,
        ControllerArg::LqLearn => ControllerChoice::LqLearn,
    };
    let op = SimOptions {
        rpm: args.rpm,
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
        if k == total || k % (total / 100).max(1) == 0 {
            eprint!("\rsim: {k}/{total} transitions");
        }
    };
    let trace = TraceOptions {
        last_cycle_lift: args.plot.is_some(),
        ..TraceOptions::default()
    };
    let report = simulate_traced(&config, &scenario, controller, op, trace, &progress)
        .context("engine simulation")?;
    if terminal {
        eprint!("\r\x1b[K");
    }

    if let Some(path) = &args.events {
        write_events(path, &report.events)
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
    let mut header = format!(
        "engine {} ({engine_from}), {} rpm, load {}, {} cycles ({:.3} s), controller {}, seed {}; scenario {} ({scenario_from})",
        report.engine,
        report.rpm,
        report.load,
        report.cycles,
        report.duration_s,
        report.controller,
        report.seed,
        report.scenario
    );
    if source.path.is_some() {
        header.push_str(&format!(", actuator {}", source.describe()));
    }
    writeln!(out, "{header}")?;
    writeln!(out, "scheduler: {}", report.scheduler)?;
    if !report.deactivated_cylinders.is_empty() {
        writeln!(
            out,
            "deactivated cylinders: {:?} (their valves stay closed)",
            report.deactivated_cylinders
        )?;
    }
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
                "  ({} of {} transitions landed, {} degraded, {} skipped, {} clearance flags)",
                t.landed, t.transitions, t.degraded, t.skipped, t.clearance_flags
            )
        )
    )
}

fn cell(v: Option<f64>) -> String {
    v.map_or_else(String::new, |x| x.to_string())
}

fn write_events(path: &Path, events: &[EventRecord]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(EVENT_COLUMNS)?;
    for e in events {
        w.write_record([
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
        ])?;
    }
    w.flush()?;
    Ok(())
}
