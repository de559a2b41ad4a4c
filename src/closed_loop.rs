//! `camless valve transition|sweep|learn|robustness`: closed-loop runs of the controllers in a
//! scenario, printed like the paper's Table 1, swept like Figs. 14-15, learned like Fig. 16, and
//! over the robustness grid of the acceptance bounds. Thin over `camless-testbench`; the figures
//! are built in `bench_figures`.

use crate::params::ParamSource;
use crate::valve::{check_plot_path, print_json, print_rows};
use crate::{bench_figures, usage};
use anyhow::Context;
use camless_testbench::{
    grid, learning_curve, learning_cycle, run_grid, run_many, run_traced, warmup_cycles,
    ControllerChoice, CycleFigures, Direction, FailureCounts, GridOutcome, LearnedTable,
    OpenLoopCatch, RunOptions, RunResult, Scenario, Stat, Summary, Testbench, TransitionOutcome,
    TransitionTrace,
};
use clap::{Args, ValueEnum};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The most runs one command makes (1000 runs take about a second of open loop).
const MAX_RUNS: u64 = 100_000;

#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerArg {
    /// The paper's one-step catching voltage (tau1, tau2, duty).
    OpenLoop,
    /// Two-stage LQ state feedback with the nonlinear observer.
    Lq,
    /// LQ with cycle-to-cycle learning feedforward (warm-up cycles before the measurement).
    LqLearn,
}

#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum DirectionArg {
    /// Upper (closed) seat to lower, against the gas force.
    Opening,
    /// Lower seat to upper.
    Closing,
}

impl From<DirectionArg> for Direction {
    fn from(d: DirectionArg) -> Self {
        match d {
            DirectionArg::Opening => Direction::Opening,
            DirectionArg::Closing => Direction::Closing,
        }
    }
}

/// The world of a command.
#[derive(Args, Debug)]
pub struct WorldArgs {
    /// Scenario file (TOML, docs/scenarios.md), merged into the paper-like default.
    /// Default: the paper scenario built into the program (deploy/scenarios/paper.toml).
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Seed of the runs' spread and noise. Default: the scenario's.
    #[arg(long, value_name = "S")]
    seed: Option<u64>,
    /// Which transition is measured.
    #[arg(long, value_enum, default_value_t = DirectionArg::Opening)]
    direction: DirectionArg,
}

/// The open-loop catch law where it is used (defaults: the control crate's `OpenLoopCatch`).
#[derive(Args, Debug)]
pub struct OpenLoopArgs {
    /// Open loop: motion start to catching voltage [ms], 0..=10.
    #[arg(long, value_name = "MS")]
    tau1_ms: Option<f64>,
    /// Open loop: motion start to holding voltage [ms], 0..=10.
    #[arg(long, value_name = "MS")]
    tau2_ms: Option<f64>,
    /// Open loop: catching duty between tau1 and tau2, a fraction of the supply in 0..=1.
    #[arg(long, value_name = "FRACTION")]
    duty: Option<f64>,
}

#[derive(Args, Debug)]
pub struct TransitionArgs {
    /// The controller that releases and catches.
    #[arg(long, value_enum)]
    controller: ControllerArg,
    /// Runs, each with its own plant spread and sensor noise (run k is the same for any N).
    #[arg(long, default_value_t = 50, value_name = "N")]
    runs: u64,
    /// Warm-up cycles (one transition away, one back) before each measured transition.
    /// Default: the scenario's learning_cycles for lq-learn, 0 for the others.
    #[arg(long, value_name = "K")]
    warmup: Option<u32>,
    #[command(flatten)]
    world: WorldArgs,
    #[command(flatten)]
    open_loop: OpenLoopArgs,
    /// Print the figures as one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Draw run 0 (Figs. 17-18) into this SVG file, and contact velocity against transition
    /// time of every run into FILE-scatter.svg.
    #[arg(long, value_name = "FILE.svg")]
    plot: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct RobustnessArgs {
    /// The controller tested at every grid point (open-loop: the default law, not retuned).
    #[arg(long, value_enum)]
    controller: ControllerArg,
    /// Runs per grid point, each with its own plant spread and sensor noise.
    #[arg(long, default_value_t = 20, value_name = "N")]
    runs: u64,
    /// The base scenario the grid departs from, its seed and the measured transition.
    #[command(flatten)]
    world: WorldArgs,
    /// Print the grid as a JSON array (one object per point) instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum SweepParam {
    /// Motion start to catching voltage [ms].
    Tau1,
    /// Motion start to holding voltage [ms].
    Tau2,
    /// Catching duty [fraction of the supply].
    Dc,
}

impl SweepParam {
    fn name(self) -> &'static str {
        match self {
            SweepParam::Tau1 => "tau1",
            SweepParam::Tau2 => "tau2",
            SweepParam::Dc => "dc",
        }
    }

    /// Unit suffix of a value (empty for the duty).
    pub fn unit(self) -> &'static str {
        match self {
            SweepParam::Tau1 | SweepParam::Tau2 => " ms",
            SweepParam::Dc => "",
        }
    }

    /// Axis label with unit.
    pub fn label(self) -> &'static str {
        match self {
            SweepParam::Tau1 => "tau1 [ms]",
            SweepParam::Tau2 => "tau2 [ms]",
            SweepParam::Dc => "catching duty dc [1]",
        }
    }

    /// The law with this parameter set to `value` (ms for tau, a fraction for dc).
    fn apply(self, base: OpenLoopCatch, value: f64) -> OpenLoopCatch {
        match self {
            SweepParam::Tau1 => OpenLoopCatch {
                tau1_s: value * 1e-3,
                ..base
            },
            SweepParam::Tau2 => OpenLoopCatch {
                tau2_s: value * 1e-3,
                ..base
            },
            SweepParam::Dc => OpenLoopCatch {
                duty: value,
                ..base
            },
        }
    }
}

#[derive(Args, Debug)]
pub struct SweepArgs {
    /// The open-loop parameter to sweep (tau in ms, dc as a fraction of the supply).
    #[arg(long, value_enum)]
    param: SweepParam,
    /// First value.
    #[arg(long, value_name = "A", allow_negative_numbers = true)]
    from: f64,
    /// Last value.
    #[arg(long, value_name = "B", allow_negative_numbers = true)]
    to: f64,
    /// Number of values from A to B, both included, 2..=1000.
    #[arg(long, value_name = "K")]
    steps: usize,
    /// Runs per value (runs 0..N of the scenario).
    #[arg(long, default_value_t = 1, value_name = "N")]
    runs: u64,
    /// Closed-loop (lq) runs drawn on the cross plot, 0 for none.
    #[arg(long, default_value_t = 20, value_name = "N")]
    closed_loop_runs: u64,
    #[command(flatten)]
    world: WorldArgs,
    #[command(flatten)]
    open_loop: OpenLoopArgs,
    /// Write the sweep as CSV: value, contact_velocity_mps, transition_ms, failure, run.
    #[arg(long, value_name = "FILE.csv")]
    csv: Option<PathBuf>,
    /// Draw contact velocity against transition time (Figs. 14-15) into this SVG file, and both
    /// against the swept parameter (Fig. 14c) into FILE-vs-PARAM.svg.
    #[arg(long, value_name = "FILE.svg")]
    plot: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct LearnArgs {
    /// Learning cycles (each: the measured transition, then the one back), 1..=1000.
    #[arg(long, default_value_t = 10, value_name = "K")]
    cycles: u32,
    /// Plants that learn, each from scratch (runs 0..N, drawn as `valve transition` draws
    /// them). 1: run 0's cycles one by one (Fig. 16); more: each cycle's figures over the runs
    /// (mean, p99, max, failures), the learning curve.
    #[arg(long, default_value_t = 1, value_name = "N")]
    runs: u64,
    #[command(flatten)]
    world: WorldArgs,
    /// Print the cycles as one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Draw position, desired position and catching voltage of cycles 1, 3, 5 and K (Fig. 16)
    /// into this SVG file, and error norm and contact velocity per cycle into FILE-cycles.svg.
    #[arg(long, value_name = "FILE.svg")]
    plot: Option<PathBuf>,
    /// The learned table (TOML): loaded before the first cycle if the file exists, written
    /// after the last, so a later run (a restarted valve process) goes on from there.
    #[arg(long, value_name = "FILE.toml")]
    learned: Option<PathBuf>,
}

/// Reads a learned table, refusing a bad file with what is wrong in it.
fn read_learned(path: &Path) -> anyhow::Result<LearnedTable> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the learned table {}", path.display()))?;
    let table: LearnedTable =
        toml::from_str(&text).with_context(|| format!("learned table {}", path.display()))?;
    table
        .validate()
        .with_context(|| format!("learned table {}", path.display()))?;
    Ok(table)
}

/// `dir/stem-suffix.svg` beside `path`.
pub fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let stem = path
        .file_stem()
        .map_or_else(|| "figure".into(), |s| s.to_string_lossy().into_owned());
    path.with_file_name(format!("{stem}-{suffix}.svg"))
}

/// The scenario of a command: the file (or the built-in paper scenario) over the `--params`
/// actuator, with the seed flag applied.
fn load_scenario(source: &ParamSource, world: &WorldArgs) -> anyhow::Result<(Scenario, String)> {
    let (mut scenario, from) = match &world.scenario {
        None => (
            Scenario::from_toml_str_over("", &source.params)
                .context("the built-in paper scenario")?,
            "built in".to_string(),
        ),
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read scenario file {}", path.display()))?;
            let s = Scenario::from_toml_str_over(&text, &source.params)
                .with_context(|| format!("scenario file {}", path.display()))?;
            (s, path.display().to_string())
        }
    };
    if let Some(seed) = world.seed {
        scenario.seed = seed;
    }
    let mut describe = format!("{} ({from})", scenario.name);
    if source.path.is_some() {
        describe.push_str(&format!(", actuator {}", source.describe()));
    }
    Ok((scenario, describe))
}

/// The open-loop law from the flags over `OpenLoopCatch::default()`, ranges checked.
fn open_loop_law(args: &OpenLoopArgs) -> anyhow::Result<OpenLoopCatch> {
    let base = OpenLoopCatch::default();
    let tau1 = args.tau1_ms.unwrap_or(base.tau1_s * 1e3);
    let tau2 = args.tau2_ms.unwrap_or(base.tau2_s * 1e3);
    let duty = args.duty.unwrap_or(base.duty);
    for (flag, v) in [("--tau1-ms", tau1), ("--tau2-ms", tau2)] {
        if !(v.is_finite() && (0.0..=10.0).contains(&v)) {
            usage!("{flag} must be in 0..=10 ms, got {v}");
        }
    }
    if !(duty.is_finite() && (0.0..=1.0).contains(&duty)) {
        usage!("--duty must be a fraction of the supply in 0..=1, got {duty}");
    }
    Ok(OpenLoopCatch {
        tau1_s: tau1 * 1e-3,
        tau2_s: tau2 * 1e-3,
        duty,
    })
}

fn check_runs(flag: &str, n: u64, min: u64) -> anyhow::Result<()> {
    if !(min..=MAX_RUNS).contains(&n) {
        usage!("{flag} must be in {min}..={MAX_RUNS}, got {n}");
    }
    Ok(())
}

fn controller_of(arg: ControllerArg, law: OpenLoopCatch) -> ControllerChoice {
    match arg {
        ControllerArg::OpenLoop => ControllerChoice::OpenLoop(law),
        ControllerArg::Lq => ControllerChoice::Lq,
        ControllerArg::LqLearn => ControllerChoice::LqLearn,
    }
}

fn direction_name(d: Direction) -> &'static str {
    match d {
        Direction::Opening => "opening",
        Direction::Closing => "closing",
    }
}

/// One quantity of the JSON report: its statistics and the failed runs (the same count in every
/// object and at the top level).
#[derive(Serialize)]
struct MetricJson {
    #[serde(flatten)]
    stat: Stat,
    failures: usize,
}

#[derive(Serialize)]
struct TransitionJson<'a> {
    controller: &'a str,
    direction: Direction,
    scenario: &'a str,
    seed: u64,
    runs: usize,
    warmup_cycles: u32,
    contact_velocity_mps: MetricJson,
    transition_ms: MetricJson,
    release_delay_ms: MetricJson,
    energy_j: MetricJson,
    peak_current_a: MetricJson,
    failures: usize,
    failures_by_kind: FailureCounts,
}

pub fn transition(source: &ParamSource, args: &TransitionArgs) -> anyhow::Result<()> {
    check_plot_path(args.plot.as_deref())?;
    check_runs("--runs", args.runs, 1)?;
    if let Some(k) = args.warmup {
        if k > 1000 {
            usage!("--warmup must be in 0..=1000 cycles, got {k}");
        }
    }
    let law = open_loop_law(&args.open_loop)?;
    let controller = controller_of(args.controller, law);
    let (scenario, describe) = load_scenario(source, &args.world)?;
    let options = RunOptions {
        direction: args.world.direction.into(),
        warmup_cycles: args.warmup,
        ..RunOptions::default()
    };
    let started = Instant::now();
    let results = run_many(&scenario, &controller, 0..args.runs, &options)?;
    let elapsed = started.elapsed().as_secs_f64();
    let summary = Summary::of(&results);
    let warmup = warmup_cycles(&scenario, &controller, &options);
    if let Some(path) = &args.plot {
        let (run0, trace) = run_traced(&scenario, &controller, 0, &options)?;
        let title = format!(
            "Closed-loop {} transition, {}, run 0 of scenario {}: {}",
            direction_name(options.direction),
            controller.name(),
            scenario.name,
            outcome_words(&run0.outcome)
        );
        bench_figures::write(
            &bench_figures::transition(&trace, &run0.outcome, &scenario, &title),
            path,
        )?;
        let scatter = sibling(path, "scatter");
        let title = format!(
            "{} over {} runs: contact velocity against transition time",
            controller.name(),
            results.len()
        );
        bench_figures::write_xy(&bench_figures::scatter(&results, &title), &scatter)?;
    }
    let threads = camless_testbench::threads();
    eprintln!(
        "{} runs in {elapsed:.2} s ({:.0} runs/s on {threads} thread{})",
        results.len(),
        results.len() as f64 / elapsed.max(1e-9),
        if threads == 1 { "" } else { "s" }
    );
    if args.json {
        let metric = |stat: Stat| MetricJson {
            stat,
            failures: summary.failures,
        };
        return print_json(&TransitionJson {
            controller: controller.name(),
            direction: options.direction,
            scenario: &scenario.name,
            seed: scenario.seed,
            runs: summary.runs,
            warmup_cycles: warmup,
            contact_velocity_mps: metric(summary.contact_velocity_mps),
            transition_ms: metric(summary.transition_ms),
            release_delay_ms: metric(summary.release_delay_ms),
            energy_j: metric(summary.energy_j),
            peak_current_a: metric(summary.peak_current_a),
            failures: summary.failures,
            failures_by_kind: summary.failures_by_kind,
        });
    }
    let mut out = std::io::stdout().lock();
    let law_text = match controller {
        ControllerChoice::OpenLoop(ol) => format!(
            " (tau1 {} ms, tau2 {} ms, duty {})",
            ol.tau1_s * 1e3,
            ol.tau2_s * 1e3,
            ol.duty
        ),
        _ => String::new(),
    };
    writeln!(
        out,
        "{} transition, controller {}{law_text}, {} runs, seed {}, {} warm-up cycles; scenario {describe}",
        direction_name(options.direction),
        controller.name(),
        summary.runs,
        scenario.seed,
        warmup,
    )?;
    print_summary(&mut out, &summary)?;
    if let Some(path) = &args.plot {
        writeln!(
            out,
            "figures: {}, {}",
            path.display(),
            sibling(path, "scatter").display()
        )?;
    }
    Ok(())
}

/// "0.71 m/s in 3.45 ms" or the failure kinds.
fn outcome_words(o: &TransitionOutcome) -> String {
    let mut s = match (o.contact_velocity_mps, o.transition_ms) {
        (Some(v), Some(t)) => format!("{v:.2} m/s in {t:.2} ms"),
        _ => "no contact".to_string(),
    };
    if o.failures.any() {
        s.push_str(&format!(" ({})", o.failures.describe().replace('_', " ")));
    }
    s
}

fn fmt_opt(v: Option<f64>, decimals: usize) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.decimals$}"))
}

/// The Table 1 layout: one row per quantity.
fn print_summary(out: &mut impl Write, s: &Summary) -> std::io::Result<()> {
    writeln!(
        out,
        "  {:<24} {:>9} {:>9} {:>9} {:>9} {:>9} {:>6}",
        "", "mean", "sigma", "max", "min", "p99", "n"
    )?;
    let rows = [
        ("contact velocity [m/s]", &s.contact_velocity_mps, 3),
        ("transition [ms]", &s.transition_ms, 3),
        ("release delay [ms]", &s.release_delay_ms, 3),
        ("energy [J]", &s.energy_j, 4),
        ("peak current [A]", &s.peak_current_a, 3),
    ];
    for (name, st, d) in rows {
        writeln!(
            out,
            "  {name:<24} {:>9} {:>9} {:>9} {:>9} {:>9} {:>6}",
            fmt_opt(st.mean, d),
            fmt_opt(st.std, d),
            fmt_opt(st.max, d),
            fmt_opt(st.min, d),
            fmt_opt(st.p99, d),
            st.n
        )?;
    }
    let k = &s.failures_by_kind;
    writeln!(
        out,
        "  failures: {} of {} runs (no catch {}, bounce {}, late {}, not held {})",
        s.failures, s.runs, k.no_catch, k.bounce, k.late, k.not_held
    )
}

/// One row of a sweep.
#[derive(Debug, Clone, Copy)]
pub struct SweepPoint {
    pub value: f64,
    pub result: RunResult,
}

pub fn sweep(source: &ParamSource, args: &SweepArgs) -> anyhow::Result<()> {
    check_plot_path(args.plot.as_deref())?;
    if let Some(p) = &args.csv {
        if !p.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv")) {
            usage!(
                "--csv writes CSV: the file name must end in .csv, got {}",
                p.display()
            );
        }
    }
    let (lo, hi, what) = match args.param {
        SweepParam::Tau1 | SweepParam::Tau2 => (0.0, 10.0, "ms"),
        SweepParam::Dc => (0.0, 1.0, "(a fraction of the supply)"),
    };
    for (flag, v) in [("--from", args.from), ("--to", args.to)] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            usage!(
                "{flag} must be in {lo}..={hi} {what} for --param {}, got {v}",
                args.param.name()
            );
        }
    }
    if !(2..=1000).contains(&args.steps) {
        usage!("--steps must be in 2..=1000, got {}", args.steps);
    }
    check_runs("--runs", args.runs, 1)?;
    if args.closed_loop_runs > MAX_RUNS {
        usage!(
            "--closed-loop-runs must be in 0..={MAX_RUNS}, got {}",
            args.closed_loop_runs
        );
    }
    let base = open_loop_law(&args.open_loop)?;
    let (scenario, describe) = load_scenario(source, &args.world)?;
    let options = RunOptions {
        direction: args.world.direction.into(),
        ..RunOptions::default()
    };
    let mut points = Vec::with_capacity(args.steps * args.runs as usize);
    for k in 0..args.steps {
        let value = args.from + (args.to - args.from) * k as f64 / (args.steps - 1) as f64;
        let law = args.param.apply(base, value);
        let results = run_many(
            &scenario,
            &ControllerChoice::OpenLoop(law),
            0..args.runs,
            &options,
        )?;
        points.extend(
            results
                .into_iter()
                .map(|result| SweepPoint { value, result }),
        );
    }
    let closed = if args.closed_loop_runs > 0 {
        Some(run_many(
            &scenario,
            &ControllerChoice::Lq,
            0..args.closed_loop_runs,
            &options,
        )?)
    } else {
        None
    };
    if let Some(path) = &args.csv {
        write_sweep_csv(path, &points)?;
    }
    if let Some(path) = &args.plot {
        let title = format!(
            "Open-loop catch, {} from {} to {}: contact velocity against transition time",
            args.param.name(),
            args.from,
            args.to
        );
        bench_figures::write_xy(
            &bench_figures::sweep_cross(
                &points,
                (args.param.name(), args.param.unit()),
                closed.as_deref(),
                &title,
            ),
            path,
        )?;
        let title = format!(
            "Open-loop catch against {}: contact velocity and transition time",
            args.param.name()
        );
        let vs = sibling(path, &format!("vs-{}", args.param.name()));
        bench_figures::write(
            &bench_figures::sweep_vs_param(&points, args.param.label(), &title),
            &vs,
        )?;
    }
    let mut out = std::io::stdout().lock();
    let fixed: Vec<String> = [
        (SweepParam::Tau1, format!("tau1 {} ms", base.tau1_s * 1e3)),
        (SweepParam::Tau2, format!("tau2 {} ms", base.tau2_s * 1e3)),
        (SweepParam::Dc, format!("dc {}", base.duty)),
    ]
    .into_iter()
    .filter(|(p, _)| *p != args.param)
    .map(|(_, text)| text)
    .collect();
    writeln!(
        out,
        "open-loop sweep of {} from {} to {} in {} steps, {} run(s) each, {}; scenario {describe}, seed {}",
        args.param.name(),
        args.from,
        args.to,
        args.steps,
        args.runs,
        fixed.join(", "),
        scenario.seed
    )?;
    writeln!(
        out,
        "  {:>10} {:>5} {:>12} {:>10}  failure",
        args.param.name(),
        "run",
        "v [m/s]",
        "t [ms]"
    )?;
    for p in &points {
        let o = &p.result.outcome;
        writeln!(
            out,
            "  {:>10.4} {:>5} {:>12} {:>10}  {}",
            p.value,
            p.result.run,
            fmt_opt(o.contact_velocity_mps, 3),
            fmt_opt(o.transition_ms, 3),
            o.failures.describe()
        )?;
    }
    if let Some(c) = &closed {
        let s = Summary::of(c);
        writeln!(out, "closed loop (lq), {} runs:", s.runs)?;
        print_summary(&mut out, &s)?;
    }
    if let Some(p) = &args.csv {
        writeln!(out, "csv: {}", p.display())?;
    }
    if let Some(path) = &args.plot {
        writeln!(
            out,
            "figures: {}, {}",
            path.display(),
            sibling(path, &format!("vs-{}", args.param.name())).display()
        )?;
    }
    Ok(())
}

fn write_sweep_csv(path: &Path, points: &[SweepPoint]) -> anyhow::Result<()> {
    let err = || format!("writing {}", path.display());
    let mut w = csv::Writer::from_path(path).with_context(err)?;
    w.write_record([
        "value",
        "contact_velocity_mps",
        "transition_ms",
        "failure",
        "run",
    ])
    .with_context(err)?;
    for p in points {
        let o = &p.result.outcome;
        let opt = |v: Option<f64>| v.map_or_else(String::new, |v| format!("{v}"));
        w.write_record([
            format!("{}", p.value),
            opt(o.contact_velocity_mps),
            opt(o.transition_ms),
            o.failures.describe(),
            p.result.run.to_string(),
        ])
        .with_context(err)?;
    }
    w.flush().with_context(err)?;
    Ok(())
}

/// One learning cycle as reported.
#[derive(Debug, Clone, Serialize)]
pub struct CycleJson {
    pub cycle: u32,
    pub error_norm_m: Option<f64>,
    pub contact_velocity_mps: Option<f64>,
    pub transition_ms: Option<f64>,
    pub energy_j: f64,
    pub failure: String,
}

#[derive(Serialize)]
struct LearnJson<'a> {
    controller: &'a str,
    direction: Direction,
    scenario: &'a str,
    seed: u64,
    run: u64,
    cycles: Vec<CycleJson>,
}

/// Cycles whose transition Fig. 16 draws: 1, 3, 5 and the last.
fn drawn_cycles(k: u32) -> Vec<u32> {
    let mut c: Vec<u32> = [1, 3, 5].into_iter().filter(|&c| c < k).collect();
    c.push(k);
    c
}

pub fn learn(source: &ParamSource, args: &LearnArgs) -> anyhow::Result<()> {
    check_plot_path(args.plot.as_deref())?;
    if !(1..=1000).contains(&args.cycles) {
        usage!("--cycles must be in 1..=1000, got {}", args.cycles);
    }
    if !(1..=MAX_RUNS).contains(&args.runs) {
        usage!("--runs must be in 1..={MAX_RUNS}, got {}", args.runs);
    }
    // Each cycle's figures keep every run's transition of that cycle until the end.
    const MAX_LEARN_TRANSITIONS: u64 = 1_000_000;
    if args.runs * u64::from(args.cycles) > MAX_LEARN_TRANSITIONS {
        usage!(
            "--runs times --cycles must be at most {MAX_LEARN_TRANSITIONS} (every run's transitions are kept for each cycle's figures), got {} x {}",
            args.runs,
            args.cycles
        );
    }
    if args.runs > 1 && args.learned.is_some() {
        usage!(
            "--learned is one valve's table: it goes with --runs 1, got --runs {}",
            args.runs
        );
    }
    let (scenario, describe) = load_scenario(source, &args.world)?;
    let controller = ControllerChoice::LqLearn;
    let direction: Direction = args.world.direction.into();
    let bench = Testbench::new(&scenario, controller)?;
    if args.runs > 1 {
        return learn_over_runs(&bench, args, direction, &describe);
    }
    let mut session = bench.session(0, RunOptions::default().method, direction.from_seat())?;
    let mut loaded_from = None;
    if let Some(path) = args.learned.as_deref().filter(|p| p.exists()) {
        let table = read_learned(path)?;
        session
            .controller_mut()
            .set_learned_table(table)
            .with_context(|| format!("learned table {}", path.display()))?;
        loaded_from = Some(table);
    }
    let drawn = drawn_cycles(args.cycles);
    let mut cycles = Vec::with_capacity(args.cycles as usize);
    let mut traces: Vec<(u32, TransitionTrace, TransitionOutcome)> = Vec::new();
    for c in 1..=args.cycles {
        let mut trace = TransitionTrace::default();
        let traced = drawn.contains(&c);
        let o = learning_cycle(&mut session, direction, traced.then_some(&mut trace));
        if traced {
            traces.push((c, trace, o));
        }
        cycles.push(CycleJson {
            cycle: c,
            error_norm_m: o.error_norm_m,
            contact_velocity_mps: o.contact_velocity_mps,
            transition_ms: o.transition_ms,
            energy_j: o.energy_j,
            failure: o.failures.describe(),
        });
    }
    if let Some(path) = &args.learned {
        let table = session.controller().learned_table();
        let text = toml::to_string(table).context("encoding the learned table")?;
        std::fs::write(path, text)
            .with_context(|| format!("writing the learned table {}", path.display()))?;
    }
    if let Some(path) = &args.plot {
        let title = format!(
            "Learning feedforward, {} transitions of run 0: position, desired position and catching voltage",
            direction_name(direction)
        );
        bench_figures::write(&bench_figures::learning(&traces, direction, &title), path)?;
        let title = "Learning per cycle: weighted position error and contact velocity";
        bench_figures::write(
            &bench_figures::learning_cycles(&cycles, title),
            &sibling(path, "cycles"),
        )?;
    }
    if args.json {
        return print_json(&LearnJson {
            controller: controller.name(),
            direction,
            scenario: &scenario.name,
            seed: scenario.seed,
            run: 0,
            cycles,
        });
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "learning run (lq-learn), {} {} cycles on run 0's plant; scenario {describe}, seed {}",
        args.cycles,
        direction_name(direction),
        scenario.seed
    )?;
    if let (Some(path), Some(table)) = (&args.learned, loaded_from) {
        let d = table.direction(direction.from_seat().opposite());
        writeln!(
            out,
            "learned table {} loaded: {} cycles learned before, flux offset {:.2} mWb",
            path.display(),
            d.cycles,
            d.flux_offset_wb * 1e3
        )?;
    }
    let rows: Vec<(String, String)> = cycles
        .iter()
        .map(|c| {
            (
                format!("cycle {}", c.cycle),
                format!(
                    "error norm {} um, contact {} m/s, transition {} ms, failure {}",
                    fmt_opt(c.error_norm_m.map(|e| e * 1e6), 2),
                    fmt_opt(c.contact_velocity_mps, 3),
                    fmt_opt(c.transition_ms, 3),
                    c.failure
                ),
            )
        })
        .collect();
    let rows: Vec<(&str, String)> = rows.iter().map(|(a, b)| (a.as_str(), b.clone())).collect();
    print_rows(&mut out, &rows)?;
    if let Some(path) = &args.plot {
        writeln!(
            out,
            "figures: {}, {}",
            path.display(),
            sibling(path, "cycles").display()
        )?;
    }
    Ok(())
}

#[derive(Serialize)]
struct LearnCurveJson<'a> {
    controller: &'a str,
    direction: Direction,
    scenario: &'a str,
    seed: u64,
    runs: u64,
    cycles: &'a [CycleFigures],
}

/// `valve learn --runs N` for N > 1: every run learns from scratch; each cycle's figures over
/// the runs.
fn learn_over_runs(
    bench: &Testbench<'_>,
    args: &LearnArgs,
    direction: Direction,
    describe: &str,
) -> anyhow::Result<()> {
    let scenario = bench.scenario;
    let curve = learning_curve(bench, 0..args.runs, args.cycles, direction)?;
    if let Some(path) = &args.plot {
        let title = format!(
            "Learning curve: {} transitions of {} plants learning from scratch, per cycle",
            direction_name(direction),
            args.runs
        );
        bench_figures::write(&bench_figures::learning_curve(&curve, &title), path)?;
    }
    if args.json {
        return print_json(&LearnCurveJson {
            controller: bench.controller.name(),
            direction,
            scenario: &scenario.name,
            seed: scenario.seed,
            runs: args.runs,
            cycles: &curve,
        });
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "learning curve (lq-learn), {} {} cycles on each of {} plants (runs 0-{}); scenario {describe}, seed {}",
        args.cycles,
        direction_name(direction),
        args.runs,
        args.runs - 1,
        scenario.seed
    )?;
    let rows: Vec<(String, String)> = curve
        .iter()
        .map(|c| {
            let (v, t) = (&c.summary.contact_velocity_mps, &c.summary.transition_ms);
            (
                format!("cycle {}", c.cycle),
                format!(
                    "contact mean {} p99 {} max {} m/s, transition mean {} p99 {} ms, failures {} of {}",
                    fmt_opt(v.mean, 3),
                    fmt_opt(v.p99, 3),
                    fmt_opt(v.max, 3),
                    fmt_opt(t.mean, 3),
                    fmt_opt(t.p99, 3),
                    c.summary.failures,
                    c.summary.runs
                ),
            )
        })
        .collect();
    let rows: Vec<(&str, String)> = rows.iter().map(|(a, b)| (a.as_str(), b.clone())).collect();
    print_rows(&mut out, &rows)?;
    if let Some(path) = &args.plot {
        writeln!(out, "figure: {}", path.display())?;
    }
    Ok(())
}

/// Mean, max and p99 of a quantity at a grid point.
#[derive(Serialize)]
struct GridStatJson {
    mean: Option<f64>,
    max: Option<f64>,
    p99: Option<f64>,
}

/// Mean and max of a quantity at a grid point.
#[derive(Serialize)]
struct GridTimeJson {
    mean: Option<f64>,
    max: Option<f64>,
}

/// One grid point of `camless valve robustness --json`.
#[derive(Serialize)]
struct GridPointJson<'a> {
    point: &'a str,
    valid: bool,
    /// Why the point could not be run (null when valid).
    reason: Option<&'a str>,
    /// Whether the departure acts on the measured transition (gas: openings only).
    acts: bool,
    runs: Option<usize>,
    failures: Option<usize>,
    failures_by_kind: Option<FailureCounts>,
    holds: bool,
    contact_velocity_mps: GridStatJson,
    transition_ms: GridTimeJson,
}

fn grid_json(o: &GridOutcome, direction: Direction) -> GridPointJson<'_> {
    let s = o.summary();
    let v = s.map(|s| s.contact_velocity_mps).unwrap_or_default();
    let t = s.map(|s| s.transition_ms).unwrap_or_default();
    GridPointJson {
        point: &o.name,
        valid: s.is_some(),
        reason: o.invalid_reason(),
        acts: o.departure.acts_on(direction),
        runs: s.map(|s| s.runs),
        failures: s.map(|s| s.failures),
        failures_by_kind: s.map(|s| s.failures_by_kind),
        holds: o.holds(),
        contact_velocity_mps: GridStatJson {
            mean: v.mean,
            max: v.max,
            p99: v.p99,
        },
        transition_ms: GridTimeJson {
            mean: t.mean,
            max: t.max,
        },
    }
}

/// "no catch 3, not held 20", or "-" without failures.
fn failure_kinds(k: &FailureCounts) -> String {
    let kinds: Vec<String> = [
        ("no catch", k.no_catch),
        ("bounce", k.bounce),
        ("late", k.late),
        ("not held", k.not_held),
    ]
    .iter()
    .filter(|(_, n)| *n > 0)
    .map(|(what, n)| format!("{what} {n}"))
    .collect();
    if kinds.is_empty() {
        "-".to_string()
    } else {
        kinds.join(", ")
    }
}

pub fn robustness(source: &ParamSource, args: &RobustnessArgs) -> anyhow::Result<()> {
    check_runs("--runs", args.runs, 1)?;
    let controller = controller_of(args.controller, OpenLoopCatch::default());
    let (base, describe) = load_scenario(source, &args.world)?;
    let options = RunOptions {
        direction: args.world.direction.into(),
        ..RunOptions::default()
    };
    let points = grid(&base);
    let started = Instant::now();
    let outcomes = run_grid(&points, controller, 0..args.runs, &options);
    let elapsed = started.elapsed().as_secs_f64();
    let total: usize = outcomes
        .iter()
        .filter_map(|o| o.summary())
        .map(|s| s.runs)
        .sum();
    let threads = camless_testbench::threads();
    eprintln!(
        "{} grid points, {total} runs in {elapsed:.2} s ({:.0} runs/s on {threads} thread{})",
        outcomes.len(),
        total as f64 / elapsed.max(1e-9),
        if threads == 1 { "" } else { "s" }
    );
    if args.json {
        let rows: Vec<GridPointJson<'_>> = outcomes
            .iter()
            .map(|o| grid_json(o, options.direction))
            .collect();
        return print_json(&rows);
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "robustness grid, {} transition, controller {}, {} runs per point, seed {}, {} warm-up cycles; base scenario {describe}",
        direction_name(options.direction),
        controller.name(),
        args.runs,
        base.seed,
        warmup_cycles(&base, &controller, &options),
    )?;
    writeln!(
        out,
        "  {:<24} {:>5} {:>8} {:>13} {:>12} {:>12}  {:<5}  failure kinds",
        "grid point", "runs", "failures", "v mean [m/s]", "v max [m/s]", "t mean [ms]", "holds"
    )?;
    for o in &outcomes {
        let mark = if o.departure.acts_on(options.direction) {
            ""
        } else {
            " *"
        };
        let name = format!("{}{mark}", o.name);
        match &o.result {
            Ok(s) => writeln!(
                out,
                "  {name:<24} {:>5} {:>8} {:>13} {:>12} {:>12}  {:<5}  {}",
                s.runs,
                s.failures,
                fmt_opt(s.contact_velocity_mps.mean, 3),
                fmt_opt(s.contact_velocity_mps.max, 3),
                fmt_opt(s.transition_ms.mean, 3),
                if s.failures == 0 { "yes" } else { "no" },
                failure_kinds(&s.failures_by_kind),
            )?,
            Err(reason) => writeln!(out, "  {name:<24} invalid: {reason}")?,
        }
    }
    let held = outcomes.iter().filter(|o| o.holds()).count();
    writeln!(
        out,
        "  holds at {held} of {} points (holds: valid and no failed run; the 0.1 m/s soft-landing target is not a failure)",
        outcomes.len()
    )?;
    writeln!(
        out,
        "  each point: one departure at its bound, the base spread on top, the controller's model the base's"
    )?;
    let note = match options.direction {
        Direction::Opening => "the gas points act on opening transitions only (from the command to the first touch)",
        Direction::Closing => "* the gas points act on opening transitions only: on these closing transitions they are the base world",
    };
    writeln!(out, "  {note}")?;
    Ok(())
}
