//! How soft and how fast can this model land at all? The fastest flights found on the model's
//! own plant, open loop and noise free, for a limit on the contact velocity, against what the
//! LQ controller achieves with its plan (docs/control.md, "What the model allows").
//!
//! The catching coil's voltage is bang-bang with three free levels: +supply until t1, v2 until
//! t2, +supply until t3, v4 until t4, +supply until t5, v6 until t6, +supply until the touch,
//! then the landing current of 1 A (nine parameters; with t5 = t6 it is the two-level law). The
//! releasing coil gets the controller's release: the reverse pulse until its current is zero,
//! then a current loop at zero. Nelder-Mead minimises the flight (departure to first touch), with
//! penalties for a touch faster than the limit, a bounce or no hold on the seat at the end of the
//! 8 ms window: from seven starts and the neighbouring limit's best, in two passes over the
//! limits (up and down), restarted from each best. It is a search, not a proof: a richer
//! voltage law or search may find faster flights than the table shows.
//!
//! `cargo run --release -p camless-testbench --example catch_frontier -- [--runs N]
//! [--plot FILE.svg] [--sensitivity] [--params FILE]` (FILE: another actuator, the layout of
//! deploy/config/actuator.toml, as the model and the plant; N: runs of the paper scenario per plan, default 50;
//! `--sensitivity` flies the law found for 0.1 m/s, unchanged, on plants one parameter off).

use camless_control::ControllerKind;
use camless_physics::actuator::{Actuator, ActuatorState, Contact, PlantInput, Seat, SeatEvent};
use camless_physics::params::ActuatorParams;
use camless_plot::{Series, XyFigure};
use camless_testbench::runner::DEFAULT_METHOD;
use camless_testbench::{ControllerChoice, RunOptions, Scenario, Summary, Testbench};

/// The voltage is held over this interval [s]: finer than the controller's 50 us sample, so the
/// search errs on the fast side.
const INPUT_STEP_S: f64 = 10e-6;
/// Observation window from the release command [s] (the testbench's).
const WINDOW_S: f64 = 8e-3;
/// After the touch the catching coil's current loop holds this [A] (the controller's landing).
const LANDING_CURRENT_A: f64 = 1.0;
/// Proportional gain of the simple current loops [V/A].
const CURRENT_GAIN_V_PER_A: f64 = 2000.0;
/// The contact-velocity limits searched [m/s].
const LIMITS: [f64; 6] = [0.05, 0.1, 0.16, 0.2, 0.3, 0.4];
/// The limit whose law `--sensitivity` flies on plants off the model [m/s].
const SENSITIVITY_LIMIT_MPS: f64 = 0.1;
/// Nelder-Mead iterations per start.
const SEARCH_ITERATIONS: usize = 1500;
/// A touch more than this off the seat afterwards is a bounce [m].
const BOUNCE_M: f64 = 0.1e-3;

/// Parameters of the catching voltage law: six switching times [ms from the command] and the
/// three free levels [V].
const PARAMETERS: usize = 9;

/// The catching voltage law: switching times [ms from the command] and the free levels [V].
#[derive(Debug, Clone, Copy)]
struct CatchLaw([f64; PARAMETERS]);

impl CatchLaw {
    fn voltage(&self, t_ms: f64, supply: f64) -> f64 {
        let [t1, t2, t3, t4, t5, t6, v2, v4, v6] = self.0;
        let level = if t_ms < t1 || (t_ms >= t2 && t_ms < t3) || (t_ms >= t4 && t_ms < t5) {
            supply
        } else if t_ms < t2 {
            v2
        } else if t_ms < t4 {
            v4
        } else if t_ms < t6 {
            v6
        } else {
            supply
        };
        level.clamp(-supply, supply)
    }
}

/// What one flight did.
#[derive(Debug, Clone, Copy)]
struct Flight {
    /// Flight time (departure to first touch) [ms] and contact velocity [m/s], if it touched.
    landing: Option<(f64, f64)>,
    held: bool,
    bounced: bool,
}

/// A proportional current loop within the supply, as the controller's holding and landing
/// loops: r i_target + k (i_target - i).
fn current_loop(p: &ActuatorParams, target_a: f64, current_a: f64) -> f64 {
    let supply = p.driver.supply_v;
    (p.magnet.resistance_ohm * target_a + CURRENT_GAIN_V_PER_A * (target_a - current_a))
        .clamp(-supply, supply)
}

fn fly(p: &ActuatorParams, law: &CatchLaw) -> Flight {
    let supply = p.driver.supply_v;
    let mut a = Actuator::new(*p, ActuatorState::held(p, Seat::Upper, 0.4), DEFAULT_METHOD);
    let (mut pulse, mut depart, mut touch, mut bounced) = (true, None, None, false);
    let steps = (WINDOW_S / INPUT_STEP_S).round() as usize;
    for k in 0..steps {
        let t_ms = k as f64 * INPUT_STEP_S * 1e3;
        let (iu, il) = (a.state.current_upper_a, a.state.current_lower_a);
        pulse &= iu > 0.0;
        let u = PlantInput {
            voltage_upper_v: if pulse {
                -supply
            } else {
                current_loop(p, 0.0, iu)
            },
            voltage_lower_v: match touch {
                Some(_) => current_loop(p, LANDING_CURRENT_A, il),
                None => law.voltage(t_ms, supply),
            },
            gas_force_n: 0.0,
            blowdown_tau_s: 0.0,
        };
        for e in a.advance(INPUT_STEP_S, &u).iter() {
            match *e {
                SeatEvent::Depart {
                    time_s,
                    seat: Seat::Upper,
                    ..
                } if depart.is_none() => depart = Some(time_s),
                SeatEvent::Touch {
                    time_s,
                    seat: Seat::Lower,
                    impact_velocity_mps,
                    ..
                } if touch.is_none() => touch = Some((time_s, impact_velocity_mps)),
                _ => {}
            }
        }
        bounced |= touch.is_some() && a.state.position_m > -p.mechanical.half_travel_m + BOUNCE_M;
    }
    Flight {
        landing: depart.zip(touch).map(|(d, (t, v))| ((t - d) * 1e3, v)),
        held: a.state.contact == Contact::Seated(Seat::Lower),
        bounced,
    }
}

/// The law flown unchanged on plants one parameter off the model: what open loop would meet.
fn open_loop_sensitivity(base: &ActuatorParams, law: &CatchLaw) {
    println!("the law found for 0.1 m/s, unchanged, on plants one parameter off the model");
    println!("   parameter  change  flight [ms]  contact [m/s]  held  bounced");
    type Edit = fn(&mut ActuatorParams, f64);
    let edits: [(&str, Edit); 4] = [
        ("mass", |p, k| p.mechanical.mass_kg *= k),
        ("springs", |p, k| p.mechanical.spring_n_per_m *= k),
        ("k1", |p, k| p.magnet.k1_h_m *= k),
        ("resistance", |p, k| p.magnet.resistance_ohm *= k),
    ];
    for (name, edit) in edits {
        for d in [-0.02, -0.01, 0.01, 0.02] {
            let mut p = *base;
            edit(&mut p, 1.0 + d);
            let f = fly(&p, law);
            let (flight, contact) = f.landing.map_or(("-".into(), "-".into()), |(t, v)| {
                (format!("{t:.3}"), format!("{v:.3}"))
            });
            println!(
                "  {name:>10}  {:+5.0} %  {flight:>11}  {contact:>13}  {:4}  {}",
                d * 100.0,
                if f.held { "yes" } else { "no" },
                if f.bounced { "yes" } else { "no" },
            );
        }
    }
}

/// The flight with penalties: what the search minimises.
fn cost(p: &ActuatorParams, x: &[f64; PARAMETERS], limit_mps: f64) -> f64 {
    let f = fly(p, &CatchLaw(*x));
    let Some((t, v)) = f.landing else {
        return 100.0;
    };
    let fast = (v - limit_mps).max(0.0);
    t + 50.0 * fast + if f.held && !f.bounced { 0.0 } else { 10.0 }
}

/// Nelder-Mead (reflection 1, expansion 2, contraction and shrink 1/2): the best point found
/// and its value.
fn nelder_mead(
    f: &dyn Fn(&[f64; PARAMETERS]) -> f64,
    x0: [f64; PARAMETERS],
    step: [f64; PARAMETERS],
    iters: usize,
) -> ([f64; PARAMETERS], f64) {
    const N: usize = PARAMETERS;
    let mut s: Vec<[f64; N]> = vec![x0];
    for i in 0..N {
        let mut x = x0;
        x[i] += step[i];
        s.push(x);
    }
    let mut fs: Vec<f64> = s.iter().map(f).collect();
    let along = |c: &[f64; N], w: &[f64; N], k: f64| -> [f64; N] {
        std::array::from_fn(|j| c[j] + k * (w[j] - c[j]))
    };
    for _ in 0..iters {
        let mut order: Vec<usize> = (0..=N).collect();
        order.sort_by(|&a, &b| fs[a].total_cmp(&fs[b]));
        s = order.iter().map(|&i| s[i]).collect();
        fs = order.iter().map(|&i| fs[i]).collect();
        let c: [f64; N] =
            std::array::from_fn(|j| s[..N].iter().map(|x| x[j]).sum::<f64>() / N as f64);
        let xr = along(&c, &s[N], -1.0);
        let fr = f(&xr);
        if fr < fs[0] {
            let xe = along(&c, &s[N], -2.0);
            let fe = f(&xe);
            (s[N], fs[N]) = if fe < fr { (xe, fe) } else { (xr, fr) };
        } else if fr < fs[N - 1] {
            (s[N], fs[N]) = (xr, fr);
        } else {
            let xc = along(&c, &s[N], 0.5);
            let fc = f(&xc);
            if fc < fs[N] {
                (s[N], fs[N]) = (xc, fc);
            } else {
                for i in 1..=N {
                    s[i] = along(&s[0], &s[i], 0.5);
                    fs[i] = f(&s[i]);
                }
            }
        }
    }
    let best = (0..=N)
        .min_by(|&a, &b| fs[a].total_cmp(&fs[b]))
        .unwrap_or(0);
    (s[best], fs[best])
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (mut runs, mut plot, mut sensitivity) = (50u64, None::<String>, false);
    let mut p = ActuatorParams::default();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--sensitivity" => sensitivity = true,
            "--params" => {
                let path = args.next().ok_or("--params needs a file")?;
                p = ActuatorParams::from_toml_str(&std::fs::read_to_string(&path)?)
                    .map_err(|e| format!("{path}: {e}"))?;
            }
            "--runs" => runs = args.next().ok_or("--runs needs N")?.parse()?,
            "--plot" => plot = Some(args.next().ok_or("--plot needs a file")?),
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    // Starts: the LQ plan's shape (full supply to the coasting flux, hold it, boost), three
    // with a braking phase before the catch, and one with two braking phases.
    let starts = [
        [1.15, 3.0, 3.5, 3.5, 3.5, 3.5, 16.0, 0.0, 0.0],
        [1.0, 2.8, 3.2, 3.4, 3.5, 3.6, 16.0, -180.0, 0.0],
        [1.3, 2.5, 3.0, 3.3, 3.45, 3.6, 0.0, -100.0, -100.0],
        [0.8, 2.9, 3.3, 3.6, 3.7, 3.75, 30.0, 0.0, 0.0],
        [1.0, 2.0, 2.5, 3.0, 3.3, 3.5, 10.0, 0.0, -180.0],
        // Two shapes earlier searches ended in: a late boost held to the touch, and a boost
        // with a full brake.
        [1.24, 3.16, 3.33, 3.65, 3.7, 3.75, 25.0, 0.0, 0.0],
        [1.17, 2.8, 3.21, 3.44, 3.5, 3.6, 20.0, -180.0, 0.0],
    ];
    let step = [0.2, 0.3, 0.3, 0.2, 0.2, 0.2, 20.0, 60.0, 60.0];
    println!("fastest flights found on the model's own plant, open loop, no noise");
    println!(
        "  limit [m/s]  flight [ms]  contact [m/s]   t1     t2     t3     t4     t5     t6 [ms]   v2     v4     v6 [V]"
    );
    let (mut frontier, mut law_for_sensitivity) = (Vec::new(), None);
    // Two passes of continuation, from the softest limit up and from the hardest down; each
    // limit keeps the faster of its two laws.
    // The best law of each limit and its cost.
    let mut laws: [Option<([f64; PARAMETERS], f64)>; LIMITS.len()] = [None; LIMITS.len()];
    for descending in [false, true] {
        let mut previous: Option<[f64; PARAMETERS]> = None;
        let mut order: Vec<usize> = (0..LIMITS.len()).collect();
        if descending {
            order.reverse();
        }
        for k in order {
            let limit = LIMITS[k];
            let f = |x: &[f64; PARAMETERS]| cost(&p, x, limit);
            // Every start, then the neighbouring limit's best (the curve is continuous), then
            // a restart from the best so far: Nelder-Mead is a local search.
            let searched = starts
                .iter()
                .chain(previous.iter())
                .chain(laws[k].iter().map(|(x, _)| x))
                .map(|&x0| nelder_mead(&f, x0, step, SEARCH_ITERATIONS))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .ok_or("no start")?;
            let again = nelder_mead(&f, searched.0, step, SEARCH_ITERATIONS);
            let best = if again.1 < searched.1 {
                again
            } else {
                searched
            };
            if laws[k].is_none_or(|(_, c)| best.1 < c) {
                laws[k] = Some(best);
            }
            previous = laws[k].map(|(x, _)| x);
        }
    }
    for (&limit, law) in LIMITS.iter().zip(&laws) {
        let (best, _) = law.ok_or("no law")?;
        let fl = fly(&p, &CatchLaw(best));
        let (t, v) = fl
            .landing
            .filter(|&(_, v)| fl.held && !fl.bounced && v <= limit + 1e-3)
            .ok_or("no flight within the limit found")?;
        let [t1, t2, t3, t4, t5, t6, v2, v4, v6] = best;
        println!(
            "  {limit:11.2}  {t:11.3}  {v:13.3}  {t1:5.3}  {t2:5.3}  {t3:5.3}  {t4:5.3}  {t5:5.3}  {t6:5.3}  {v2:6.1} {v4:6.1} {v6:6.1}"
        );
        frontier.push((t, v));
        if limit == SENSITIVITY_LIMIT_MPS {
            law_for_sensitivity = Some(CatchLaw(best));
        }
    }
    if let Some(law) = law_for_sensitivity.filter(|_| sensitivity) {
        open_loop_sensitivity(&p, &law);
    }
    let exact =
        Scenario::from_toml_str_over(include_str!("../../../deploy/scenarios/exact.toml"), &p)?;
    let paper = Scenario::from_toml_str_over("", &p)?;
    println!("the LQ controller by the contact velocity of its plan (the default plan: 0.2 m/s)");
    println!("  plan [m/s]  exact plant: contact [m/s] flight [ms]  paper scenario, {runs} runs: contact mean [m/s] transition mean [ms] failures");
    let (mut lq_exact, mut lq_paper) = (Vec::new(), Vec::new());
    for plan in [0.05, 0.1, 0.15, 0.2, 0.3] {
        let mut config = ControllerChoice::Lq.config();
        if let ControllerKind::Lq(s) = &mut config.kind {
            s.plan.contact_velocity_mps = plan;
        }
        let one = |scenario: &Scenario, n: u64| -> Result<Summary, Box<dyn std::error::Error>> {
            let bench = Testbench::with_config(scenario, ControllerChoice::Lq, config)?;
            Ok(Summary::of(&bench.run_many(0..n, &RunOptions::default())?))
        };
        let (e, s) = (one(&exact, 1)?, one(&paper, runs)?);
        let get = |x: Option<f64>| x.ok_or("no landing");
        let (ev, et) = (
            get(e.contact_velocity_mps.mean)?,
            get(e.transition_ms.mean)?,
        );
        let (pv, pt) = (
            get(s.contact_velocity_mps.mean)?,
            get(s.transition_ms.mean)?,
        );
        println!(
            "  {plan:10.2}  {ev:26.3} {et:11.3}  {pv:40.3} {pt:20.3} {:8}",
            s.failures
        );
        lq_exact.push((et, ev));
        lq_paper.push((pt, pv));
    }
    if let Some(path) = plot {
        let fig = XyFigure::new(
            "What the model allows: contact velocity against flight time",
            "transition (departure to touch) [ms]",
            "contact velocity [m/s]",
        )
        .series(Series::line(
            "fastest found, open loop, model's own plant",
            frontier,
        ))
        .series(Series::markers(
            "LQ by plan contact, model's own plant",
            lq_exact,
        ))
        .series(Series::markers(
            format!("LQ by plan contact, paper scenario ({runs}-run means)"),
            lq_paper,
        ))
        .series(Series::markers(
            "paper P10 (experiment, 50 runs)",
            vec![(3.42, 0.16)],
        ))
        .series(Series::dashed(
            "issue 3: lq at most 0.16 m/s and 3.6 ms",
            vec![(3.3, 0.16), (3.6, 0.16), (3.6, 0.0)],
        ))
        .series(Series::dashed(
            "issue 3: lq-learn at most 0.05 m/s and 3.5 ms",
            vec![(3.3, 0.05), (3.5, 0.05), (3.5, 0.0)],
        ))
        .x_range(3.3, 4.0)
        .y_range(0.0, 0.45);
        fig.write_svg(std::path::Path::new(&path))?;
        println!("plot: {path}");
    }
    Ok(())
}
