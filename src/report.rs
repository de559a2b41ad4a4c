//! `camless report`: the paper's model figures (Figs. 4-8, 10-12) and checks P1-P8 on one
//! parameter set, as SVG files, summary.json and a table of the model's figures next to the
//! paper's. The README quick start; the measurements and checks themselves are
//! `camless_physics::validation`'s, so docs, tests and this report agree.

use crate::figures;
use crate::params::ParamSource;
use crate::valve::{catch_rows, ideal_oscillation, print_rows};
use anyhow::Context;
use camless_physics::experiments::{
    self, Bench, FreeOscillationResult, FreeOscillationSetup, OpenLoopCatchResult, ReleaseResult,
    ReleaseSetup,
};
use camless_physics::validation::{self, PaperCheck};
use camless_physics::{ActuatorParams, Seat};
use clap::Args;
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct ReportArgs {
    /// Directory for the figures and summary.json (created if missing).
    #[arg(long, default_value = "out", value_name = "DIR")]
    out: PathBuf,
}

/// Amplitudes of the paper's large and small free oscillations (Figs. 6 and 7) [mm].
const FREE_AMPLITUDES_MM: [(f64, &str); 2] = [
    (3.5, "fig06_free_oscillation_large.svg"),
    (1.0, "fig07_free_oscillation_small.svg"),
];
/// Length of the free-oscillation records [ms]: a few periods, like the paper's figures.
const FREE_DURATION_MS: f64 = 20.0;
/// Gaps of the force characteristics (Figs. 4 and 5) [mm] and the current range [A].
const LARGE_GAPS_MM: [f64; 4] = [1.0, 2.0, 3.0, 4.0];
const LARGE_GAP_CURRENT_A: f64 = 10.0;
const SMALL_GAPS_MM: [f64; 5] = [0.0, 0.05, 0.1, 0.2, 0.5];
const SMALL_GAP_CURRENT_A: f64 = 2.0;

/// Everything the report measured, as written to summary.json.
#[derive(Serialize)]
struct Summary<'a> {
    /// "nominal (built in)" or the parameter file.
    params_source: String,
    params: &'a ActuatorParams,
    release_zero_voltage: &'a ReleaseResult,
    release_reverse_pulse: &'a ReleaseResult,
    free_oscillation: Vec<&'a FreeOscillationResult>,
    catch_setup: CatchSetupJson,
    catch_full_model: &'a OpenLoopCatchResult,
    catch_without_saturation: &'a OpenLoopCatchResult,
    /// The paper's observations P1-P8 checked on these parameters.
    checks: &'a [PaperCheck],
    figures: Vec<String>,
}

#[derive(Serialize)]
struct CatchSetupJson {
    tau1_ms: f64,
    tau2_ms: f64,
    duty: f64,
    duration_ms: f64,
}

pub fn run(source: &ParamSource, args: &ReportArgs) -> anyhow::Result<()> {
    let params = &source.params;
    let dir = &args.out;
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output directory {}", dir.display()))?;
    let bench = Bench::new(*params);

    let paper = validation::measure(params).context("measuring the paper's figures")?;
    let checks = validation::checks(params, &paper);
    let (zv, rp) = (&paper.zero_voltage, &paper.reverse_pulse);
    let release_setup = |strategy| ReleaseSetup {
        strategy,
        ..ReleaseSetup::default()
    };
    let zv_setup = release_setup(zv.strategy);
    let rp_setup = release_setup(rp.strategy);
    let free: Vec<FreeOscillationResult> = FREE_AMPLITUDES_MM
        .iter()
        .map(|(a, _)| {
            experiments::free_oscillation(
                &bench,
                &FreeOscillationSetup {
                    amplitude_m: a * 1e-3,
                    duration_s: FREE_DURATION_MS * 1e-3,
                },
            )
        })
        .collect();
    let catch_setup = validation::fig8_setup();
    let catch_full = experiments::open_loop_catch(&bench, &catch_setup);
    let unsaturated = ActuatorParams {
        magnet: params.magnet.without_saturation(),
        ..*params
    };
    let catch_unsat = experiments::open_loop_catch(&Bench::new(unsaturated), &catch_setup);
    let ideal = ideal_oscillation(&bench, Seat::Upper, 2.0 * zv.transition_ms * 1e-3);

    let mut written = Vec::new();
    let mut write = |name: &str, fig: Figure| -> anyhow::Result<()> {
        let path = dir.join(name);
        match fig {
            Figure::Traces(f) => f.write_svg(&path),
            Figure::Xy(f) => f.write_svg(&path),
        }
        .with_context(|| format!("writing figure {}", path.display()))?;
        written.push(name.to_string());
        Ok(())
    };
    write(
        "fig04_force_large_gaps.svg",
        Figure::Xy(figures::force_vs_current(
            &params.magnet,
            &LARGE_GAPS_MM,
            LARGE_GAP_CURRENT_A,
            "Fig. 4: magnetic force versus current, large gaps",
        )),
    )?;
    write(
        "fig05_force_small_gaps.svg",
        Figure::Xy(figures::force_vs_current(
            &params.magnet,
            &SMALL_GAPS_MM,
            SMALL_GAP_CURRENT_A,
            "Fig. 5: magnetic force versus current, small gaps",
        )),
    )?;
    for (k, ((a, name), r)) in FREE_AMPLITUDES_MM.iter().zip(&free).enumerate() {
        let title = format!(
            "Fig. {}: free oscillation from {a} mm, {:.1} Hz",
            6 + k,
            r.frequency_hz
        );
        write(
            name,
            Figure::Traces(figures::free_oscillation(&r.trace, &title)),
        )?;
    }
    write(
        "fig08_catch_saturation.svg",
        Figure::Traces(figures::catch(
            &[
                ("full model", &catch_full),
                ("without saturation", &catch_unsat),
            ],
            &catch_setup,
            "Fig. 8: open-loop catch, full model (solid) and without saturation (dashed)",
        )),
    )?;
    write(
        "fig10_release_zero_voltage.svg",
        Figure::Traces(figures::release(
            zv,
            &zv_setup,
            Some(&ideal),
            &format!(
                "Fig. 10: release by V = 0, {:.1} ms from command to motion",
                zv.release_delay_ms
            ),
        )),
    )?;
    write(
        "fig11_first_oscillation.svg",
        Figure::Traces(figures::first_oscillation(
            zv,
            &zv_setup,
            &ideal,
            &format!(
                "Fig. 11: first swing after release by V = 0, magnetic drag {:+.2} ms",
                zv.drag_ms
            ),
        )),
    )?;
    let ideal_rp = ideal_oscillation(&bench, Seat::Upper, 2.0 * rp.transition_ms * 1e-3);
    write(
        "fig12_release_reverse_pulse.svg",
        Figure::Traces(figures::release(
            rp,
            &rp_setup,
            Some(&ideal_rp),
            &format!(
                "Fig. 12: release by a reverse pulse, {:.2} ms from command to motion",
                rp.release_delay_ms
            ),
        )),
    )?;

    let summary = Summary {
        params_source: source.describe(),
        params,
        release_zero_voltage: zv,
        release_reverse_pulse: rp,
        free_oscillation: free.iter().collect(),
        catch_setup: CatchSetupJson {
            tau1_ms: catch_setup.tau1_s * 1e3,
            tau2_ms: catch_setup.tau2_s * 1e3,
            duty: catch_setup.duty,
            duration_ms: catch_setup.duration_s * 1e3,
        },
        catch_full_model: &catch_full,
        catch_without_saturation: &catch_unsat,
        checks: &checks,
        figures: written.clone(),
    };
    let summary_path = dir.join("summary.json");
    let json = serde_json::to_string_pretty(&summary).context("serialising summary.json")?;
    std::fs::write(&summary_path, json + "\n")
        .with_context(|| format!("writing {}", summary_path.display()))?;

    let mut out = std::io::stdout().lock();
    print_summary(&mut out, source, &summary, &free, &checks)?;
    writeln!(out)?;
    writeln!(
        out,
        "wrote {} figures and summary.json to {}",
        written.len(),
        display_dir(dir)
    )?;
    for name in &written {
        writeln!(out, "  {name}")?;
    }
    Ok(())
}

enum Figure {
    Traces(camless_plot::TimeTraces),
    Xy(camless_plot::XyFigure),
}

fn display_dir(dir: &Path) -> String {
    let s = dir.display().to_string();
    if s.ends_with('/') {
        s
    } else {
        s + "/"
    }
}

/// The model's figures beside the paper's, then the P1-P8 checks.
fn print_summary(
    out: &mut impl Write,
    source: &ParamSource,
    s: &Summary<'_>,
    free: &[FreeOscillationResult],
    checks: &[PaperCheck],
) -> std::io::Result<()> {
    let (zv, rp) = (s.release_zero_voltage, s.release_reverse_pulse);
    writeln!(
        out,
        "camless report: actuator parameters {}",
        source.describe()
    )?;
    writeln!(out)?;
    let rows: Vec<[String; 3]> = vec![
        [
            "release delay, V = 0 (Fig. 10)".into(),
            format!("{:.2} ms", zv.release_delay_ms),
            "about 34 ms".into(),
        ],
        [
            "current at motion start, V = 0".into(),
            format!("{:.3} A", zv.current_at_motion_a),
            "about 0.1 A (from 0.4 A)".into(),
        ],
        [
            "peak current after motion, V = 0".into(),
            format!("{:.3} A", zv.peak_current_after_motion_a),
            "rises (EMF)".into(),
        ],
        [
            "transition, V = 0 / ideal".into(),
            format!("{:.2} / {:.2} ms", zv.transition_ms, zv.ideal_transition_ms),
            String::new(),
        ],
        [
            "magnetic drag, V = 0 (Fig. 11)".into(),
            format!("{:+.2} ms", zv.drag_ms),
            "1-2 ms".into(),
        ],
        [
            "release delay, reverse pulse (Fig. 12)".into(),
            format!("{:.2} ms", rp.release_delay_ms),
            "1.2 ms".into(),
        ],
        [
            "reverse pulse length".into(),
            rp.pulse_ms
                .map_or_else(|| "none".into(), |p| format!("{p:.2} ms")),
            "tuned".into(),
        ],
        [
            "magnetic drag, reverse pulse".into(),
            format!("{:+.2} ms", rp.drag_ms),
            "smaller".into(),
        ],
    ];
    let mut rows = rows;
    for r in free {
        rows.push([
            format!("free oscillation from {} mm (Figs. 6-7)", r.amplitude_mm),
            format!("{:.1} Hz", r.frequency_hz),
            format!("model fits ({:.1} Hz undamped)", r.natural_frequency_hz),
        ]);
    }
    let catch = |r: &OpenLoopCatchResult| match (r.contact_velocity_mps, r.transition_ms) {
        (Some(v), Some(t)) => format!("{v:.2} m/s, {t:.2} ms"),
        _ => "no contact".to_string(),
    };
    rows.push([
        "Fig. 8 catch, full model".into(),
        catch(s.catch_full_model),
        "soft landing, bounce".into(),
    ]);
    rows.push([
        "Fig. 8 catch, without saturation".into(),
        catch(s.catch_without_saturation),
        "sharp acceleration".into(),
    ]);
    let w0 = rows.iter().map(|r| r[0].len()).max().unwrap_or(0);
    let w1 = rows.iter().map(|r| r[1].len()).max().unwrap_or(0).max(5);
    writeln!(out, "  {:<w0$}  {:<w1$}  paper", "experiment", "model")?;
    for [a, b, c] in &rows {
        writeln!(out, "  {a:<w0$}  {b:<w1$}  {c}")?;
    }
    writeln!(out)?;
    writeln!(
        out,
        "Fig. 8 catch in detail (tau1 {} ms, tau2 {} ms, duty {}):",
        s.catch_setup.tau1_ms, s.catch_setup.tau2_ms, s.catch_setup.duty
    )?;
    for (name, r) in [
        ("full model", s.catch_full_model),
        ("without saturation", s.catch_without_saturation),
    ] {
        writeln!(out, " {name}:")?;
        print_rows(out, &catch_rows(r))?;
    }
    writeln!(out)?;
    let passed = checks.iter().filter(|c| c.pass).count();
    writeln!(
        out,
        "paper checks (shared/reference/anchors.md section 1): {passed} of {} pass",
        checks.len()
    )?;
    for c in checks {
        let verdict = if c.pass { "pass" } else { "FAIL" };
        writeln!(out, "  {} {verdict}  {}", c.id, c.fact)?;
        writeln!(out, "           model: {}", c.measured)?;
        writeln!(out, "           tolerance: {}", c.tolerance)?;
    }
    Ok(())
}
