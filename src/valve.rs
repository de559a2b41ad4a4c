//! `camless valve ...`: the paper's bench experiments on one simulated valve, each printed as a
//! short table or JSON and optionally drawn as the paper's figure.

use crate::params::ParamSource;
use crate::{closed_loop, figures, usage};
use anyhow::Context;
use camless_physics::experiments::{
    self, Bench, FreeOscillationSetup, OpenLoopCatchResult, OpenLoopCatchSetup, ReleaseSetup,
    ReleaseStrategy, Trace,
};
use camless_physics::validation::fig8_setup;
use camless_physics::{ActuatorParams, DriveMode, Seat};
use clap::{Args, Subcommand, ValueEnum};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Subcommand, Debug)]
pub enum ValveCommand {
    /// Hold the armature on the upper seat at 0.4 A, command the release after 2 ms and follow
    /// it to the first turning point (Figs. 10-12).
    Release(ReleaseArgs),
    /// Let the armature swing freely from an initial displacement, coils open (Figs. 6-7).
    Free(FreeArgs),
    /// Release by a reverse pulse and catch with one step of voltage: catching duty from tau1
    /// after motion start, holding voltage from tau2 (Figs. 2 and 8).
    Catch(CatchArgs),
    /// Closed-loop transitions of a controller in a scenario, over many runs of a spread plant:
    /// the paper's Table 1 (mean, sigma, max, min) plus p99, energy, release delay and failures.
    Transition(closed_loop::TransitionArgs),
    /// Open-loop sweep of tau1, tau2 or the catching duty: contact velocity against transition
    /// time (Figs. 14-15), with closed-loop runs for comparison.
    Sweep(closed_loop::SweepArgs),
    /// A learning run of lq-learn: error norm and contact velocity per cycle (Fig. 16).
    Learn(closed_loop::LearnArgs),
    /// A controller over the robustness grid: one departure of the true plant or world per
    /// point at the acceptance bounds (mass, springs, resistance ±15 %, magnetic constants
    /// ±10 %, 10 um noise, 160/200 V, 300 N gas), the base spread on top.
    Robustness(closed_loop::RobustnessArgs),
}

/// Output flags shared by the experiments.
#[derive(Args, Debug)]
pub struct OutputArgs {
    /// Print the result as one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Also draw the experiment into this SVG file.
    #[arg(long, value_name = "FILE.svg")]
    plot: Option<PathBuf>,
}

#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum StrategyArg {
    /// V = 0: the holding current decays through the coil resistance (Fig. 10).
    ZeroVoltage,
    /// -supply until the holding current is zero, then 0 V (Fig. 12).
    ReversePulse,
}

impl From<StrategyArg> for ReleaseStrategy {
    fn from(s: StrategyArg) -> Self {
        match s {
            StrategyArg::ZeroVoltage => ReleaseStrategy::ZeroVoltage,
            StrategyArg::ReversePulse => ReleaseStrategy::ReversePulse,
        }
    }
}

#[derive(Args, Debug)]
pub struct ReleaseArgs {
    /// How the holding coil lets go.
    #[arg(long, value_enum)]
    strategy: StrategyArg,
    /// Drive the coil through the switching PWM stage instead of its average voltage.
    #[arg(long)]
    pwm: bool,
    #[command(flatten)]
    output: OutputArgs,
}

#[derive(Args, Debug)]
pub struct FreeArgs {
    /// Initial displacement from mid travel [mm]; nonzero and inside the half travel (±4 mm).
    #[arg(long, allow_negative_numbers = true, value_name = "MM")]
    amplitude_mm: f64,
    /// Length of the record [ms], at most 1000.
    #[arg(long, default_value_t = 20.0, value_name = "MS")]
    duration_ms: f64,
    #[command(flatten)]
    output: OutputArgs,
}

#[derive(Args, Debug)]
pub struct CatchArgs {
    /// Motion start to catching voltage [ms]. Default: the Fig. 8 setup (1.5 ms).
    #[arg(long, value_name = "MS")]
    tau1_ms: Option<f64>,
    /// Motion start to holding voltage [ms], at least tau1. Default: the Fig. 8 setup (3.5 ms).
    #[arg(long, value_name = "MS")]
    tau2_ms: Option<f64>,
    /// Catching duty between tau1 and tau2, a fraction of the supply in 0..=1. Default: 1.
    #[arg(long, value_name = "FRACTION")]
    duty: Option<f64>,
    /// Record length after motion start [ms], at most 200. Default: 8 ms.
    #[arg(long, value_name = "MS")]
    duration_ms: Option<f64>,
    /// Run the paper's simplified magnet without saturation (the dashed line of Fig. 8).
    #[arg(long, conflicts_with = "compare_saturation")]
    no_saturation: bool,
    /// Run both the full model and the model without saturation and draw them together (Fig. 8).
    #[arg(long)]
    compare_saturation: bool,
    /// Drive the coils through the switching PWM stage instead of their average voltage.
    #[arg(long)]
    pwm: bool,
    #[command(flatten)]
    output: OutputArgs,
}

pub fn run(source: &ParamSource, cmd: &ValveCommand) -> anyhow::Result<()> {
    match cmd {
        ValveCommand::Release(args) => release(source, args),
        ValveCommand::Free(args) => free(source, args),
        ValveCommand::Catch(args) => catch(source, args),
        ValveCommand::Transition(args) => closed_loop::transition(source, args),
        ValveCommand::Sweep(args) => closed_loop::sweep(source, args),
        ValveCommand::Learn(args) => closed_loop::learn(source, args),
        ValveCommand::Robustness(args) => closed_loop::robustness(source, args),
    }
}

fn bench(params: ActuatorParams, pwm: bool) -> Bench {
    let mut bench = Bench::new(params);
    if pwm {
        bench.drive = DriveMode::Pwm;
    }
    bench
}

/// Refuses a `--plot` target that is not an SVG file before any simulation runs.
pub(crate) fn check_plot_path(path: Option<&Path>) -> anyhow::Result<()> {
    if let Some(p) = path {
        let svg = p.extension().is_some_and(|e| e.eq_ignore_ascii_case("svg"));
        if !svg {
            usage!(
                "--plot writes SVG: the file name must end in .svg, got {}",
                p.display()
            );
        }
    }
    Ok(())
}

/// Writes a figure, saying which command's figure failed.
pub fn write_figure(fig: &camless_plot::TimeTraces, path: &Path) -> anyhow::Result<()> {
    fig.write_svg(path)
        .with_context(|| format!("writing figure {}", path.display()))
}

/// Prints `value` as pretty JSON on stdout.
pub fn print_json(value: &impl Serialize) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    serde_json::to_writer_pretty(&mut out, value).context("writing JSON to stdout")?;
    writeln!(out)?;
    Ok(())
}

/// A free oscillation from (just inside) `seat` with the coils off: the paper's "ideal damped
/// oscillation" that a release is compared with (Fig. 11), starting at t = 0.
pub fn ideal_oscillation(bench: &Bench, seat: Seat, duration_s: f64) -> Trace {
    let z0 = bench.params.mechanical.half_travel_m;
    let setup = FreeOscillationSetup {
        amplitude_m: seat.direction() * z0 * (1.0 - 1e-9),
        duration_s,
    };
    experiments::free_oscillation(bench, &setup).trace
}

fn release(source: &ParamSource, args: &ReleaseArgs) -> anyhow::Result<()> {
    check_plot_path(args.output.plot.as_deref())?;
    let bench = bench(source.params, args.pwm);
    let setup = ReleaseSetup {
        strategy: args.strategy.into(),
        ..ReleaseSetup::default()
    };
    let name = figures::strategy_name(setup.strategy);
    let result = experiments::release(&bench, &setup).with_context(|| format!("{name} release"))?;
    if let Some(path) = &args.output.plot {
        let ideal = ideal_oscillation(&bench, setup.seat, 2.0 * result.transition_ms * 1e-3);
        let title = format!(
            "Valve release, {name}: {:.2} ms from command to motion",
            result.release_delay_ms
        );
        write_figure(
            &figures::release(&result, &setup, Some(&ideal), &title),
            path,
        )?;
    }
    if args.output.json {
        return print_json(&result);
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "release ({name}{}), holding {} A on the {} seat, command at {} ms; parameters: {}",
        if args.pwm { ", PWM" } else { "" },
        setup.holding_current_a,
        seat_name(setup.seat),
        setup.hold_before_s * 1e3,
        source.describe()
    )?;
    let rows = [
        (
            "release delay",
            format!("{:.3} ms", result.release_delay_ms),
        ),
        (
            "current at motion",
            format!("{:.3} A", result.current_at_motion_a),
        ),
        ("transition", format!("{:.3} ms", result.transition_ms)),
        (
            "ideal transition",
            format!("{:.3} ms", result.ideal_transition_ms),
        ),
        ("magnetic drag", format!("{:+.3} ms", result.drag_ms)),
        (
            "pulse length",
            result
                .pulse_ms
                .map_or_else(|| "none".to_string(), |p| format!("{p:.3} ms")),
        ),
        (
            "peak current after motion",
            format!("{:.3} A", result.peak_current_after_motion_a),
        ),
        (
            "first turning point",
            format!("{:.3} mm", result.turning_position_mm),
        ),
    ];
    print_rows(&mut out, &rows)?;
    if let Some(path) = &args.output.plot {
        writeln!(out, "figure: {}", path.display())?;
    }
    Ok(())
}

fn seat_name(seat: Seat) -> &'static str {
    match seat {
        Seat::Upper => "upper",
        Seat::Lower => "lower",
    }
}

/// Two aligned columns.
pub fn print_rows(out: &mut impl Write, rows: &[(&str, String)]) -> std::io::Result<()> {
    let width = rows.iter().map(|r| r.0.len()).max().unwrap_or(0);
    for (label, value) in rows {
        writeln!(out, "  {label:<width$}  {value}")?;
    }
    Ok(())
}

fn free(source: &ParamSource, args: &FreeArgs) -> anyhow::Result<()> {
    check_plot_path(args.output.plot.as_deref())?;
    let half_mm = source.params.mechanical.half_travel_m * 1e3;
    let a = args.amplitude_mm;
    if !(a.is_finite() && a != 0.0 && a.abs() < half_mm) {
        usage!("--amplitude-mm must be nonzero and strictly between -{half_mm} and {half_mm} mm (the half travel), got {a}");
    }
    let d = args.duration_ms;
    if !(d.is_finite() && d > 0.0 && d <= 1000.0) {
        usage!("--duration-ms must be in (0, 1000] ms, got {d}");
    }
    let bench = Bench::new(source.params);
    let result = experiments::free_oscillation(
        &bench,
        &FreeOscillationSetup {
            amplitude_m: a * 1e-3,
            duration_s: d * 1e-3,
        },
    );
    if let Some(path) = &args.output.plot {
        let title = format!(
            "Free oscillation from {a} mm: {:.1} Hz",
            result.frequency_hz
        );
        write_figure(&figures::free_oscillation(&result.trace, &title), path)?;
    }
    if args.output.json {
        return print_json(&result);
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "free oscillation from {a} mm for {d} ms; parameters: {}",
        source.describe()
    )?;
    let peaks: Vec<String> = result.peaks_mm.iter().map(|p| format!("{p:.3}")).collect();
    let rows = [
        (
            "damped frequency",
            if result.frequency_hz > 0.0 {
                format!("{:.2} Hz", result.frequency_hz)
            } else {
                "not measured (record shorter than a period)".to_string()
            },
        ),
        (
            "natural frequency",
            format!(
                "{:.2} Hz (sqrt(2 k_s / m) / 2 pi)",
                result.natural_frequency_hz
            ),
        ),
        ("turning points", format!("[{}] mm", peaks.join(", "))),
    ];
    print_rows(&mut out, &rows)?;
    if let Some(path) = &args.output.plot {
        writeln!(out, "figure: {}", path.display())?;
    }
    Ok(())
}

/// The catch setup from the flags, Fig. 8's where a flag is absent; ranges checked.
fn catch_setup(args: &CatchArgs) -> anyhow::Result<OpenLoopCatchSetup> {
    let base = fig8_setup();
    let tau1 = args.tau1_ms.unwrap_or(base.tau1_s * 1e3);
    let tau2 = args.tau2_ms.unwrap_or(base.tau2_s * 1e3);
    let duty = args.duty.unwrap_or(base.duty);
    let duration = args.duration_ms.unwrap_or(base.duration_s * 1e3);
    if !(tau1.is_finite() && (0.0..=100.0).contains(&tau1)) {
        usage!("--tau1-ms must be in 0..=100 ms, got {tau1}");
    }
    if !(tau2.is_finite() && tau2 >= tau1 && tau2 <= 100.0) {
        usage!("--tau2-ms must be in tau1..=100 ms (tau1 = {tau1} ms), got {tau2}");
    }
    if !(duty.is_finite() && (0.0..=1.0).contains(&duty)) {
        usage!("--duty must be a fraction of the supply in 0..=1, got {duty}");
    }
    if !(duration.is_finite() && duration > 0.0 && duration <= 200.0) {
        usage!("--duration-ms must be in (0, 200] ms, got {duration}");
    }
    Ok(OpenLoopCatchSetup {
        tau1_s: tau1 * 1e-3,
        tau2_s: tau2 * 1e-3,
        duty,
        duration_s: duration * 1e-3,
        ..base
    })
}

/// JSON of a catch: the setup it ran and what it gave.
#[derive(Serialize)]
struct CatchReport<'a> {
    tau1_ms: f64,
    tau2_ms: f64,
    duty: f64,
    duration_ms: f64,
    saturation: bool,
    #[serde(flatten)]
    result: &'a OpenLoopCatchResult,
    #[serde(skip_serializing_if = "Option::is_none")]
    without_saturation: Option<&'a OpenLoopCatchResult>,
}

fn catch(source: &ParamSource, args: &CatchArgs) -> anyhow::Result<()> {
    check_plot_path(args.output.plot.as_deref())?;
    let setup = catch_setup(args)?;
    let mut params = source.params;
    if args.no_saturation {
        params.magnet = params.magnet.without_saturation();
    }
    let result = experiments::open_loop_catch(&bench(params, args.pwm), &setup);
    let unsaturated = args.compare_saturation.then(|| {
        let mut p = params;
        p.magnet = p.magnet.without_saturation();
        experiments::open_loop_catch(&bench(p, args.pwm), &setup)
    });
    let model = if params.magnet.saturation {
        "full model"
    } else {
        "without saturation"
    };
    if let Some(path) = &args.output.plot {
        let mut runs = vec![(model, &result)];
        if let Some(u) = &unsaturated {
            runs.push(("without saturation", u));
        }
        let title = format!(
            "Open-loop catch: tau1 {} ms, tau2 {} ms, duty {}",
            setup.tau1_s * 1e3,
            setup.tau2_s * 1e3,
            setup.duty
        );
        write_figure(&figures::catch(&runs, &setup, &title), path)?;
    }
    if args.output.json {
        return print_json(&CatchReport {
            tau1_ms: setup.tau1_s * 1e3,
            tau2_ms: setup.tau2_s * 1e3,
            duty: setup.duty,
            duration_ms: setup.duration_s * 1e3,
            saturation: params.magnet.saturation,
            result: &result,
            without_saturation: unsaturated.as_ref(),
        });
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "open-loop catch: tau1 {} ms, tau2 {} ms, duty {}{}; parameters: {}",
        setup.tau1_s * 1e3,
        setup.tau2_s * 1e3,
        setup.duty,
        if args.pwm { ", PWM" } else { "" },
        source.describe()
    )?;
    let mut runs = vec![(model, &result)];
    if let Some(u) = &unsaturated {
        runs.push(("without saturation", u));
    }
    for (name, r) in runs {
        writeln!(out, "{name}:")?;
        print_rows(&mut out, &catch_rows(r))?;
    }
    if let Some(path) = &args.output.plot {
        writeln!(out, "figure: {}", path.display())?;
    }
    Ok(())
}

/// Table rows of one catch.
pub fn catch_rows(r: &OpenLoopCatchResult) -> Vec<(&'static str, String)> {
    let opt = |v: Option<f64>, unit: &str| {
        v.map_or_else(|| "no contact".to_string(), |v| format!("{v:.3} {unit}"))
    };
    vec![
        ("contact velocity", opt(r.contact_velocity_mps, "m/s")),
        ("transition", opt(r.transition_ms, "ms")),
        ("caught", if r.caught { "yes" } else { "no" }.to_string()),
        ("current at contact", opt(r.current_at_contact_a, "A")),
        (
            "peak catch current",
            format!("{:.3} A", r.peak_catch_current_a),
        ),
    ]
}
