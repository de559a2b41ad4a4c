//! Figures of closed-loop runs (Figs. 14-18 of the paper): unit conversion and naming only.

use crate::closed_loop::{CycleJson, SweepPoint};
use anyhow::Context;
use camless_physics::Seat;
use camless_plot::{palette, Panel, Rgb, Series, TimeTraces, XyFigure};
use camless_testbench::{
    CycleFigures, Direction, RunResult, Scenario, StateEstimate, TraceSample, TransitionOutcome,
    TransitionTrace,
};
use std::path::Path;

pub fn write(fig: &TimeTraces, path: &Path) -> anyhow::Result<()> {
    fig.write_svg(path)
        .with_context(|| format!("writing figure {}", path.display()))
}

pub fn write_xy(fig: &XyFigure, path: &Path) -> anyhow::Result<()> {
    fig.write_svg(path)
        .with_context(|| format!("writing figure {}", path.display()))
}

const GREY: Rgb = Rgb(150, 150, 150);

fn current(s: &TraceSample, seat: Seat) -> f64 {
    match seat {
        Seat::Upper => s.current_upper_a,
        Seat::Lower => s.current_lower_a,
    }
}

fn voltage(s: &TraceSample, seat: Seat) -> f64 {
    match seat {
        Seat::Upper => s.voltage_upper_v,
        Seat::Lower => s.voltage_lower_v,
    }
}

fn coil(seat: Seat) -> &'static str {
    match seat {
        Seat::Upper => "upper coil",
        Seat::Lower => "lower coil",
    }
}

/// `f` of every sample against the time from the command [ms].
fn series(trace: &TransitionTrace, f: impl Fn(&TraceSample) -> f64) -> Vec<(f64, f64)> {
    trace
        .samples
        .iter()
        .map(|s| ((s.time_s - trace.command_s) * 1e3, f(s)))
        .collect()
}

/// `f` of the samples that carry an estimate or reference (`pick`); empty when none does.
fn optional(
    trace: &TransitionTrace,
    pick: impl Fn(&TraceSample) -> Option<StateEstimate>,
    f: impl Fn(&StateEstimate) -> f64,
) -> Vec<(f64, f64)> {
    trace
        .samples
        .iter()
        .filter_map(|s| pick(s).map(|e| ((s.time_s - trace.command_s) * 1e3, f(&e))))
        .collect()
}

/// Figs. 17-18: position (true, measured, estimated, desired), velocity, currents and voltages
/// of one closed-loop transition, from 0.5 ms before the command to the end of the window.
pub fn transition(
    trace: &TransitionTrace,
    outcome: &TransitionOutcome,
    scenario: &Scenario,
    title: &str,
) -> TimeTraces {
    let from = match outcome.direction {
        Direction::Opening => Seat::Upper,
        Direction::Closing => Seat::Lower,
    };
    let to = from.opposite();
    let est = |s: &TraceSample| s.estimate;
    let refr = |s: &TraceSample| s.reference;
    let mut position = Panel::new("position [mm]")
        .series(
            Series::line("measured", series(trace, |s| s.measured_position_m * 1e3)).colour(GREY),
        )
        .series(Series::line("armature", series(trace, |s| s.position_m * 1e3)).colour(palette(0)));
    let mut velocity = Panel::new("velocity [m/s]")
        .series(Series::line("armature", series(trace, |s| s.velocity_mps)).colour(palette(0)));
    let mut currents = Panel::new("current [A]")
        .series(
            Series::line(
                format!("{} (catching)", coil(to)),
                series(trace, |s| current(s, to)),
            )
            .colour(palette(2)),
        )
        .series(
            Series::line(
                format!("{} (releasing)", coil(from)),
                series(trace, |s| current(s, from)),
            )
            .colour(palette(4)),
        );
    let e_pos = optional(trace, est, |e| e.position_m * 1e3);
    if !e_pos.is_empty() {
        position = position.series(Series::dashed("observer estimate", e_pos).colour(palette(1)));
        velocity = velocity.series(
            Series::dashed(
                "observer estimate",
                optional(trace, est, |e| e.velocity_mps),
            )
            .colour(palette(1)),
        );
        currents = currents.series(
            Series::dashed(
                "observer estimate (catching)",
                optional(trace, est, |e| e.current_a),
            )
            .colour(palette(1)),
        );
    }
    let r_pos = optional(trace, refr, |e| e.position_m * 1e3);
    if !r_pos.is_empty() {
        position = position.series(Series::dashed("desired", r_pos).colour(palette(3)));
        velocity = velocity.series(
            Series::dashed("desired", optional(trace, refr, |e| e.velocity_mps)).colour(palette(3)),
        );
    }
    let volts = Panel::new("voltage [V]")
        .series(
            Series::line(
                format!("{} (catching)", coil(to)),
                series(trace, |s| voltage(s, to)),
            )
            .colour(palette(2)),
        )
        .series(
            Series::line(
                format!("{} (releasing)", coil(from)),
                series(trace, |s| voltage(s, from)),
            )
            .colour(palette(4)),
        );
    let mut fig = TimeTraces::new(title)
        .x_label("time from the transition command [ms]")
        .panel(position)
        .panel(velocity)
        .panel(currents)
        .panel(volts);
    if trace.samples.iter().any(|s| s.gas_force_n != 0.0) {
        fig = fig.panel(Panel::new("gas force [N]").series(Series::line(
            "against opening",
            series(trace, |s| s.gas_force_n),
        )));
    }
    fig = fig.marker(0.0, "command");
    if let Some(d) = outcome.release_delay_ms {
        fig = fig.marker(d, format!("motion start ({d:.2} ms)"));
        if let (Some(t), Some(v)) = (outcome.transition_ms, outcome.contact_velocity_mps) {
            fig = fig.marker(d + t, format!("contact ({:.2} ms, {v:.2} m/s)", d + t));
        }
    }
    let deadline = scenario.transition.deadline_ms;
    fig.marker(deadline, format!("deadline ({deadline} ms)"))
}

/// Contact velocity against transition time of every run that touched.
pub fn scatter(results: &[RunResult], title: &str) -> XyFigure {
    let points: Vec<(f64, f64)> = results
        .iter()
        .filter_map(|r| Some((r.outcome.transition_ms?, r.outcome.contact_velocity_mps?)))
        .collect();
    let failed = results.iter().filter(|r| r.outcome.failures.any()).count();
    let label = format!("{} runs touched, {failed} failed", points.len());
    let mut fig = XyFigure::new(title, "transition time [ms]", "contact velocity [m/s]")
        .series(Series::markers(label, points.clone()));
    if points.is_empty() {
        fig = fig.x_range(0.0, 10.0).y_range(0.0, 1.0);
    } else {
        let vmax = points.iter().fold(0.0_f64, |a, p| a.max(p.1));
        fig = fig.y_range(0.0, (vmax * 1.1).max(0.05));
    }
    fig
}

/// Figs. 14-15: the open-loop sweep as a curve of contact velocity against transition time, with
/// closed-loop runs as scatter.
pub fn sweep_cross(
    points: &[SweepPoint],
    (param, unit): (&str, &str),
    closed: Option<&[RunResult]>,
    title: &str,
) -> XyFigure {
    let caught: Vec<(f64, f64)> = points
        .iter()
        .filter_map(|p| {
            Some((
                p.result.outcome.transition_ms?,
                p.result.outcome.contact_velocity_mps?,
            ))
        })
        .collect();
    let (first, last) = (
        points.first().map_or(0.0, |p| p.value),
        points.last().map_or(0.0, |p| p.value),
    );
    let mut fig = XyFigure::new(title, "transition time [ms]", "contact velocity [m/s]")
        .series(
            Series::line(
                format!("open loop, {param} {first} to {last}{unit}"),
                caught.clone(),
            )
            .colour(palette(0)),
        )
        .series(Series::markers("", caught.clone()).colour(palette(0)));
    let mut vmax = caught.iter().fold(0.0_f64, |a, p| a.max(p.1));
    if let Some(c) = closed {
        let pts: Vec<(f64, f64)> = c
            .iter()
            .filter_map(|r| Some((r.outcome.transition_ms?, r.outcome.contact_velocity_mps?)))
            .collect();
        vmax = pts.iter().fold(vmax, |a, p| a.max(p.1));
        fig = fig.series(
            Series::markers(format!("closed loop (lq), {} runs", pts.len()), pts)
                .colour(palette(1)),
        );
    }
    let failed = points
        .iter()
        .filter(|p| p.result.outcome.failures.any())
        .count();
    let untouched = points
        .iter()
        .filter(|p| p.result.outcome.contact_velocity_mps.is_none())
        .count();
    if failed > 0 {
        fig = fig.series(
            Series::line(
                format!("open loop: {failed} runs failed, {untouched} never touched (not drawn)"),
                Vec::new(),
            )
            .colour(GREY),
        );
    }
    if caught.is_empty() && closed.is_none_or(|c| c.is_empty()) {
        fig = fig.x_range(0.0, 10.0);
    }
    fig.y_range(0.0, (vmax * 1.1).max(0.05))
}

/// Fig. 14c: contact velocity, transition time and failures against the swept parameter.
pub fn sweep_vs_param(points: &[SweepPoint], param_label: &str, title: &str) -> TimeTraces {
    let mut values: Vec<f64> = points.iter().map(|p| p.value).collect();
    values.dedup();
    let mean_of = |f: &dyn Fn(&TransitionOutcome) -> Option<f64>| -> Vec<(f64, f64)> {
        values
            .iter()
            .map(|&v| {
                let xs: Vec<f64> = points
                    .iter()
                    .filter(|p| p.value == v)
                    .filter_map(|p| f(&p.result.outcome))
                    .collect();
                let m = if xs.is_empty() {
                    f64::NAN
                } else {
                    xs.iter().sum::<f64>() / xs.len() as f64
                };
                (v, m)
            })
            .collect()
    };
    let all = |f: &dyn Fn(&TransitionOutcome) -> Option<f64>| -> Vec<(f64, f64)> {
        points
            .iter()
            .filter_map(|p| Some((p.value, f(&p.result.outcome)?)))
            .collect()
    };
    let v = |o: &TransitionOutcome| o.contact_velocity_mps;
    let t = |o: &TransitionOutcome| o.transition_ms;
    let failures: Vec<(f64, f64)> = values
        .iter()
        .map(|&v| {
            let n = points
                .iter()
                .filter(|p| p.value == v && p.result.outcome.failures.any())
                .count();
            (v, n as f64)
        })
        .collect();
    let runs = points.len() / values.len().max(1);
    let mean_name = if runs > 1 { "mean" } else { "" };
    TimeTraces::new(title)
        .x_label(param_label)
        .panel(
            Panel::new("contact velocity [m/s]")
                .series(Series::line(mean_name, mean_of(&v)).colour(palette(0)))
                .series(Series::markers("runs", all(&v)).colour(palette(0))),
        )
        .panel(
            Panel::new("transition [ms]")
                .series(Series::line(mean_name, mean_of(&t)).colour(palette(2)))
                .series(Series::markers("runs", all(&t)).colour(palette(2))),
        )
        .panel(
            Panel::new(format!("failed runs [of {runs}]"))
                .series(Series::line("", failures.clone()).colour(palette(1)))
                .series(Series::markers("no catch, bounce or late", failures).colour(palette(1)))
                .y_range(-0.1, runs as f64 + 0.1),
        )
}

/// Fig. 16: position with desired position, and catching voltage, of a few learning cycles,
/// against the time from each transition's command.
pub fn learning(
    traces: &[(u32, TransitionTrace, TransitionOutcome)],
    direction: Direction,
    title: &str,
) -> TimeTraces {
    let to = direction.from_seat().opposite();
    let mut position = Panel::new("position [mm]");
    let mut volts = Panel::new(format!("catching voltage, {} [V]", coil(to)));
    let mut any_reference = false;
    for (k, (cycle, trace, outcome)) in traces.iter().enumerate() {
        let c = palette(k);
        let v = outcome
            .contact_velocity_mps
            .map_or_else(|| "no contact".to_string(), |v| format!("{v:.2} m/s"));
        position = position.series(
            Series::line(
                format!("cycle {cycle} ({v})"),
                series(trace, |s| s.position_m * 1e3),
            )
            .colour(c),
        );
        let desired = optional(trace, |s| s.reference, |e| e.position_m * 1e3);
        any_reference |= !desired.is_empty();
        position = position.series(Series::dashed("", desired).colour(c));
        volts = volts.series(
            Series::line(format!("cycle {cycle}"), series(trace, |s| voltage(s, to))).colour(c),
        );
    }
    if any_reference {
        position =
            position.series(Series::dashed("dashed: desired", Vec::new()).colour(Rgb(0, 0, 0)));
    }
    TimeTraces::new(title)
        .x_label("time from the transition command [ms]")
        .panel(position)
        .panel(volts)
}

/// Error norm and contact velocity per learning cycle.
pub fn learning_cycles(cycles: &[CycleJson], title: &str) -> TimeTraces {
    let err: Vec<(f64, f64)> = cycles
        .iter()
        .filter_map(|c| Some((f64::from(c.cycle), c.error_norm_m? * 1e6)))
        .collect();
    let vel: Vec<(f64, f64)> = cycles
        .iter()
        .filter_map(|c| Some((f64::from(c.cycle), c.contact_velocity_mps?)))
        .collect();
    // A cycle without a value (no learning status, no contact) is left out; a panel with none
    // at all still draws, empty, on a fixed range.
    let panel = |label: &str, name: &str, pts: Vec<(f64, f64)>, c: Rgb| {
        let empty = pts.is_empty();
        let p = Panel::new(label)
            .series(Series::line("", pts.clone()).colour(c))
            .series(
                Series::markers(
                    if empty {
                        format!("{name}: none")
                    } else {
                        name.to_string()
                    },
                    pts,
                )
                .colour(c),
            );
        if empty {
            p.y_range(0.0, 1.0)
        } else {
            p
        }
    };
    let last = cycles.last().map_or(1.0, |c| f64::from(c.cycle));
    TimeTraces::new(title)
        .x_label("cycle")
        .x_range(0.5, last + 0.5)
        .panel(panel(
            "weighted position error [um]",
            "error norm",
            err,
            palette(0),
        ))
        .panel(panel(
            "contact velocity [m/s]",
            "contact velocity",
            vel,
            palette(1),
        ))
}

/// The learning curve over many plants: contact velocity (mean, p99, max) and transition time
/// (mean, p99) per cycle, and the failed runs of each cycle.
pub fn learning_curve(curve: &[CycleFigures], title: &str) -> TimeTraces {
    let of = |f: fn(&CycleFigures) -> Option<f64>| -> Vec<(f64, f64)> {
        curve
            .iter()
            .filter_map(|c| Some((f64::from(c.cycle), f(c)?)))
            .collect()
    };
    let runs = curve.first().map_or(0, |c| c.summary.runs);
    let last = curve.last().map_or(1.0, |c| f64::from(c.cycle));
    let failed = of(|c| Some(c.summary.failures as f64));
    TimeTraces::new(title)
        .x_label("cycle")
        .x_range(0.5, last + 0.5)
        .panel(
            Panel::new("contact velocity [m/s]")
                .series(
                    Series::line("mean", of(|c| c.summary.contact_velocity_mps.mean))
                        .colour(palette(0)),
                )
                .series(
                    Series::dashed("p99", of(|c| c.summary.contact_velocity_mps.p99))
                        .colour(palette(0)),
                )
                .series(
                    Series::markers("max", of(|c| c.summary.contact_velocity_mps.max)).colour(GREY),
                ),
        )
        .panel(
            Panel::new("transition [ms]")
                .series(
                    Series::line("mean", of(|c| c.summary.transition_ms.mean)).colour(palette(2)),
                )
                .series(
                    Series::dashed("p99", of(|c| c.summary.transition_ms.p99)).colour(palette(2)),
                ),
        )
        .panel(
            Panel::new(format!("failed runs [of {runs}]"))
                .series(Series::line("", failed.clone()).colour(palette(1)))
                .series(Series::markers("no catch, bounce or late", failed).colour(palette(1)))
                .y_range(-0.1, runs as f64 + 0.1),
        )
}
