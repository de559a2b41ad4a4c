//! The paper's figures from experiment results: unit conversion (s to ms, m to mm) and naming
//! only. Each builder returns a plot description; the caller writes it.

use camless_physics::experiments::{
    OpenLoopCatchResult, OpenLoopCatchSetup, ReleaseResult, ReleaseSetup, ReleaseStrategy, Trace,
    TraceSample,
};
use camless_physics::{MagnetParams, Seat};
use camless_plot::{palette, Panel, Rgb, Series, TimeTraces, XyFigure};

/// Current of the coil of `seat` [A].
fn coil_current(s: &TraceSample, seat: Seat) -> f64 {
    match seat {
        Seat::Upper => s.current_upper_a,
        Seat::Lower => s.current_lower_a,
    }
}

/// Commanded voltage of the coil of `seat` [V].
fn coil_voltage(s: &TraceSample, seat: Seat) -> f64 {
    match seat {
        Seat::Upper => s.voltage_upper_v,
        Seat::Lower => s.voltage_lower_v,
    }
}

fn coil_name(seat: Seat) -> &'static str {
    match seat {
        Seat::Upper => "upper coil",
        Seat::Lower => "lower coil",
    }
}

/// `f` of every sample against time in ms, shifted by `offset_s`.
fn series_of(trace: &Trace, offset_s: f64, f: impl Fn(&TraceSample) -> f64) -> Vec<(f64, f64)> {
    trace
        .samples
        .iter()
        .map(|s| ((s.time_s - offset_s) * 1e3, f(s)))
        .collect()
}

fn position_mm(trace: &Trace, offset_s: f64) -> Vec<(f64, f64)> {
    series_of(trace, offset_s, |s| s.position_m * 1e3)
}

fn velocity(trace: &Trace, offset_s: f64) -> Vec<(f64, f64)> {
    series_of(trace, offset_s, |s| s.velocity_mps)
}

/// The first sample of `trace` off the seat it started on: when the armature starts to move [s].
/// Accurate to one sample interval, which is all a figure marker needs.
pub fn motion_start_s(trace: &Trace) -> Option<f64> {
    let first = trace.samples.first()?;
    trace
        .samples
        .iter()
        .find(|s| s.position_m != first.position_m)
        .map(|s| s.time_s)
}

pub fn strategy_name(strategy: ReleaseStrategy) -> &'static str {
    match strategy {
        ReleaseStrategy::ZeroVoltage => "zero-voltage",
        ReleaseStrategy::ReversePulse => "reverse-pulse",
    }
}

/// Figs. 10 and 12: position, velocity, holding-coil current and voltage through a release,
/// with markers at the command and at motion start. `ideal` (a free oscillation from the seat,
/// starting at t = 0) is drawn dashed in the position panel from the motion start on (Fig. 11).
pub fn release(
    result: &ReleaseResult,
    setup: &ReleaseSetup,
    ideal: Option<&Trace>,
    title: &str,
) -> TimeTraces {
    let t_cmd = setup.hold_before_s;
    let t_motion = t_cmd + result.release_delay_ms * 1e-3;
    let trace = &result.trace;
    let seat = setup.seat;
    let mut position =
        Panel::new("position [mm]").series(Series::line("armature", position_mm(trace, 0.0)));
    if let Some(ideal) = ideal {
        let end_s = trace.samples.last().map_or(f64::INFINITY, |s| s.time_s);
        let points: Vec<(f64, f64)> = position_mm(ideal, -t_motion)
            .into_iter()
            .filter(|(t, _)| *t <= end_s * 1e3)
            .collect();
        position = position.series(Series::dashed("ideal damped oscillation", points));
    }
    TimeTraces::new(title)
        .panel(position)
        .panel(Panel::new("velocity [m/s]").series(Series::line("armature", velocity(trace, 0.0))))
        .panel(Panel::new("current [A]").series(Series::line(
            coil_name(seat),
            series_of(trace, 0.0, |s| coil_current(s, seat)),
        )))
        .panel(Panel::new("voltage [V]").series(Series::line(
            coil_name(seat),
            series_of(trace, 0.0, |s| coil_voltage(s, seat)),
        )))
        .marker(
            t_cmd * 1e3,
            format!("release command ({:.1} ms)", t_cmd * 1e3),
        )
        .marker(
            t_motion * 1e3,
            format!("motion start ({:.2} ms)", t_motion * 1e3),
        )
}

/// Fig. 11: the first swing after a release against the ideal damped oscillation, time from
/// motion start, with the holding-coil current that causes the difference.
pub fn first_oscillation(
    result: &ReleaseResult,
    setup: &ReleaseSetup,
    ideal: &Trace,
    title: &str,
) -> TimeTraces {
    let t_motion = setup.hold_before_s + result.release_delay_ms * 1e-3;
    let seat = setup.seat;
    let after = |pts: Vec<(f64, f64)>| -> Vec<(f64, f64)> {
        pts.into_iter().filter(|(t, _)| *t >= -0.25).collect()
    };
    let end_ms = result.transition_ms.max(result.ideal_transition_ms) + 0.3;
    let within = |pts: Vec<(f64, f64)>| -> Vec<(f64, f64)> {
        pts.into_iter().filter(|(t, _)| *t <= end_ms).collect()
    };
    TimeTraces::new(title)
        .x_label("time from motion start [ms]")
        .x_range(-0.25, end_ms)
        .panel(
            Panel::new("position [mm]")
                .series(Series::line(
                    "with magnetic drag",
                    after(position_mm(&result.trace, t_motion)),
                ))
                .series(Series::dashed(
                    "ideal damped oscillation",
                    within(position_mm(ideal, 0.0)),
                )),
        )
        .panel(
            Panel::new("velocity [m/s]")
                .series(Series::line(
                    "with magnetic drag",
                    after(velocity(&result.trace, t_motion)),
                ))
                .series(Series::dashed(
                    "ideal damped oscillation",
                    within(velocity(ideal, 0.0)),
                )),
        )
        .panel(Panel::new("current [A]").series(Series::line(
            coil_name(seat),
            after(series_of(&result.trace, t_motion, |s| {
                coil_current(s, seat)
            })),
        )))
        .marker(0.0, "motion start")
        .marker(
            result.ideal_transition_ms,
            format!("ideal turning point ({:.2} ms)", result.ideal_transition_ms),
        )
        .marker(
            result.transition_ms,
            format!("turning point ({:.2} ms)", result.transition_ms),
        )
}

/// Figs. 6-7: free oscillation, position and velocity.
pub fn free_oscillation(trace: &Trace, title: &str) -> TimeTraces {
    TimeTraces::new(title)
        .panel(Panel::new("position [mm]").series(Series::line("model", position_mm(trace, 0.0))))
        .panel(Panel::new("velocity [m/s]").series(Series::line("model", velocity(trace, 0.0))))
}

/// Fig. 8: open-loop catches (one or more model variants, each a named run): the catching coil's
/// current, position, velocity and the coil voltages, against time from each run's own motion
/// start, so that tau1 and tau2 line up (the variants leave the seat at different times). Runs
/// after the first are dashed; the voltages shown are the first run's.
pub fn catch(
    runs: &[(&str, &OpenLoopCatchResult)],
    setup: &OpenLoopCatchSetup,
    title: &str,
) -> TimeTraces {
    /// How much of the release before motion start to show [ms].
    const BEFORE_MS: f64 = 0.5;
    let from = setup.from;
    let to = from.opposite();
    let mut current = Panel::new("current [A]");
    let mut position = Panel::new("position [mm]");
    let mut speed = Panel::new("velocity [m/s]");
    let mut voltage = Panel::new("voltage [V]");
    let keep = |pts: Vec<(f64, f64)>| -> Vec<(f64, f64)> {
        pts.into_iter().filter(|(t, _)| *t >= -BEFORE_MS).collect()
    };
    let mut contact_ms = None;
    for (k, (name, r)) in runs.iter().enumerate() {
        let t0 = motion_start_s(&r.trace).unwrap_or(0.0);
        let c = palette(k);
        let styled = |label: String, pts: Vec<(f64, f64)>| {
            if k == 0 {
                Series::line(label, keep(pts)).colour(c)
            } else {
                Series::dashed(label, keep(pts)).colour(c)
            }
        };
        let label = |what: &str| {
            if runs.len() > 1 {
                format!("{what}, {name}")
            } else {
                what.to_string()
            }
        };
        current = current.series(styled(
            label(coil_name(to)),
            series_of(&r.trace, t0, |s| coil_current(s, to)),
        ));
        position = position.series(styled(label("armature"), position_mm(&r.trace, t0)));
        speed = speed.series(styled(label("armature"), velocity(&r.trace, t0)));
        if k == 0 {
            // After motion start the commands of all variants are the same (tau1, tau2 count
            // from it); one set keeps the panel readable.
            voltage = voltage
                .series(
                    Series::line(
                        format!("{} (catching)", coil_name(to)),
                        keep(series_of(&r.trace, t0, |s| coil_voltage(s, to))),
                    )
                    .colour(palette(2)),
                )
                .series(
                    Series::line(
                        format!("{} (releasing)", coil_name(from)),
                        keep(series_of(&r.trace, t0, |s| coil_voltage(s, from))),
                    )
                    .colour(palette(4)),
                );
            contact_ms = r.contact_time_s.map(|tc| (tc - t0) * 1e3);
        }
    }
    let mut fig = TimeTraces::new(title)
        .x_label("time from motion start [ms]")
        .panel(current)
        .panel(position)
        .panel(speed)
        .panel(voltage)
        .marker(0.0, "motion start")
        .marker(
            setup.tau1_s * 1e3,
            format!("catch voltage (tau1 {:.2} ms)", setup.tau1_s * 1e3),
        )
        .marker(
            setup.tau2_s * 1e3,
            format!("holding voltage (tau2 {:.2} ms)", setup.tau2_s * 1e3),
        );
    if let Some(tc) = contact_ms {
        let whose = if runs.len() > 1 {
            format!(", {}", runs[0].0)
        } else {
            String::new()
        };
        fig = fig.marker(tc, format!("contact ({tc:.2} ms{whose})"));
    }
    fig
}

/// Figs. 4-5: magnetic force against current at several gaps, the full model solid and the
/// model without saturation dashed in the same colour. The y range is that of the full model,
/// so the unsaturated curves, which grow without bound, are cut at the top.
pub fn force_vs_current(
    magnet: &MagnetParams,
    gaps_mm: &[f64],
    max_current_a: f64,
    title: &str,
) -> XyFigure {
    const N: usize = 400;
    let unsaturated = magnet.without_saturation();
    let curve = |m: &MagnetParams, gap_mm: f64| -> Vec<(f64, f64)> {
        (0..=N)
            .map(|k| {
                let i = max_current_a * k as f64 / N as f64;
                (i, m.force(gap_mm * 1e-3, i))
            })
            .collect()
    };
    let mut fig = XyFigure::new(title, "coil current [A]", "magnetic force [N]");
    let mut top: f64 = 0.0;
    for (k, &gap) in gaps_mm.iter().enumerate() {
        let full = curve(magnet, gap);
        top = full.iter().fold(top, |a, p| a.max(p.1));
        fig = fig
            .series(Series::line(format!("gap {gap} mm"), full).colour(palette(k)))
            .series(Series::dashed("", curve(&unsaturated, gap)).colour(palette(k)));
    }
    fig.series(Series::dashed("dashed: without saturation", Vec::new()).colour(Rgb(0, 0, 0)))
        .x_range(0.0, max_current_a)
        .y_range(0.0, (top * 1.1).max(1.0))
}
