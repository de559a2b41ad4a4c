//! The paper's bench experiments as pure simulations: valve release (Figs. 10-12), free
//! oscillation (Figs. 6-7) and an open-loop catch with the square-wave voltage of Fig. 2 (Fig. 8).
//! Each returns a trace and the figures the paper reports; nothing here does I/O.

use crate::actuator::{Actuator, ActuatorState, Contact, PlantInput, Seat, SeatEvent};
use crate::driver::{CoilDriver, DriveMode};
use crate::integrate::Method;
use crate::params::ActuatorParams;
use serde::Serialize;

/// One recorded instant of an experiment.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TraceSample {
    pub time_s: f64,
    pub position_m: f64,
    pub velocity_mps: f64,
    pub current_upper_a: f64,
    pub current_lower_a: f64,
    /// Commanded (average) coil voltages [V].
    pub voltage_upper_v: f64,
    pub voltage_lower_v: f64,
}

/// A time series of an experiment, sampled at a fixed interval plus every seat event.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Trace {
    pub samples: Vec<TraceSample>,
}

impl Trace {
    /// Mean of `f` over the samples at or after `from_s`; `None` if there are none.
    pub fn mean_after(&self, from_s: f64, f: impl Fn(&TraceSample) -> f64) -> Option<f64> {
        let (sum, n) = self
            .samples
            .iter()
            .filter(|s| s.time_s >= from_s)
            .fold((0.0, 0usize), |(a, n), s| (a + f(s), n + 1));
        (n > 0).then(|| sum / n as f64)
    }

    fn record(&mut self, s: &ActuatorState, u: &PlantInput) {
        self.samples.push(TraceSample {
            time_s: s.time_s,
            position_m: s.position_m,
            velocity_mps: s.velocity_mps,
            current_upper_a: s.current_upper_a,
            current_lower_a: s.current_lower_a,
            voltage_upper_v: u.voltage_upper_v,
            voltage_lower_v: u.voltage_lower_v,
        });
    }
}

/// Common settings of the experiments.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bench {
    pub params: ActuatorParams,
    pub method: Method,
    pub drive: DriveMode,
    /// Interval at which the voltage command is updated and the trace sampled [s].
    pub sample_s: f64,
}

impl Bench {
    pub fn new(params: ActuatorParams) -> Self {
        Self {
            params,
            method: Method::default(),
            drive: DriveMode::Averaged,
            sample_s: 10e-6,
        }
    }

    fn driver(&self) -> CoilDriver {
        CoilDriver::new(self.params.driver, self.drive)
    }
}

/// How the holding coil lets go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReleaseStrategy {
    /// V = 0: the current decays through the coil resistance (paper Fig. 10, P5).
    ZeroVoltage,
    /// -supply until the holding current reaches zero, then 0 V (paper Fig. 12, P6).
    ReversePulse,
}

/// Settings of a release experiment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReleaseSetup {
    pub strategy: ReleaseStrategy,
    /// The seat the armature is held on.
    pub seat: Seat,
    /// Holding current before the command [A] (paper: about 0.4 A).
    pub holding_current_a: f64,
    /// Time held before the release command [s].
    pub hold_before_s: f64,
    /// Give up if the armature has not reached its first turning point by then [s].
    pub timeout_s: f64,
}

impl Default for ReleaseSetup {
    fn default() -> Self {
        Self {
            strategy: ReleaseStrategy::ZeroVoltage,
            seat: Seat::Upper,
            holding_current_a: 0.4,
            hold_before_s: 2e-3,
            timeout_s: 0.2,
        }
    }
}

/// What a release experiment measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReleaseResult {
    pub strategy: ReleaseStrategy,
    /// Release command to the armature leaving the seat [ms] (paper: 34 ms at V = 0, 1.2 ms pulsed).
    pub release_delay_ms: f64,
    /// Holding-coil current at the instant the armature leaves the seat [A] (paper: about 0.1 A).
    pub current_at_motion_a: f64,
    /// Leaving the seat to the first turning point of the free flight [ms].
    pub transition_ms: f64,
    /// The same for an ideal damped oscillation (coils absent) from the same seat [ms].
    pub ideal_transition_ms: f64,
    /// transition_ms - ideal_transition_ms: the magnetic drag of P7 [ms].
    pub drag_ms: f64,
    /// Highest holding-coil current after motion starts (the EMF-induced rise) [A].
    pub peak_current_after_motion_a: f64,
    /// Length of the reverse pulse, if one was applied [ms].
    pub pulse_ms: Option<f64>,
    /// Position at the first turning point [mm].
    pub turning_position_mm: f64,
    #[serde(skip)]
    pub trace: Trace,
}

/// Error of an experiment that did not reach its end.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExperimentError {
    #[error("the armature did not leave the {seat:?} seat within {timeout_ms} ms of the release command")]
    NoRelease { seat: Seat, timeout_ms: f64 },
    #[error("no turning point within {timeout_ms} ms")]
    NoTurningPoint { timeout_ms: f64 },
}

/// Holds the armature on `setup.seat` with `setup.holding_current_a`, commands the release and
/// follows the free flight to its first turning point.
pub fn release(bench: &Bench, setup: &ReleaseSetup) -> Result<ReleaseResult, ExperimentError> {
    let p = &bench.params;
    let seat = setup.seat;
    let hold_v = setup.holding_current_a * p.magnet.resistance_ohm;
    let mut plant = Actuator::new(
        *p,
        ActuatorState::held(p, seat, setup.holding_current_a),
        bench.method,
    );
    let driver = bench.driver();
    let mut trace = Trace::default();
    let t_cmd = setup.hold_before_s;
    let mut departed: Option<(f64, f64)> = None;
    let mut pulse_end: Option<f64> = None;
    let mut peak: f64 = 0.0;
    let mut prev_v = 0.0;
    let mut turning: Option<(f64, f64)> = None;
    let d = seat.direction();
    let mut u = PlantInput::default().with_voltage(seat, hold_v);
    trace.record(&plant.state, &u);
    while turning.is_none() {
        let t = plant.state.time_s;
        if t > t_cmd + setup.timeout_s {
            return Err(match departed {
                None => ExperimentError::NoRelease {
                    seat,
                    timeout_ms: setup.timeout_s * 1e3,
                },
                Some(_) => ExperimentError::NoTurningPoint {
                    timeout_ms: setup.timeout_s * 1e3,
                },
            });
        }
        let i = plant.state.current(seat);
        let volts = if t + 1e-12 < t_cmd {
            hold_v
        } else {
            match setup.strategy {
                ReleaseStrategy::ZeroVoltage => 0.0,
                ReleaseStrategy::ReversePulse => {
                    if pulse_end.is_none() && i <= 0.0 {
                        pulse_end = Some(t);
                    }
                    if pulse_end.is_none() {
                        -p.driver.supply_v
                    } else {
                        0.0
                    }
                }
            }
        };
        u = u.with_voltage(seat, volts);
        let events = driver.drive(&mut plant, bench.sample_s, &u);
        for e in events.iter() {
            if let SeatEvent::Depart {
                time_s,
                holding_current_a,
                ..
            } = *e
            {
                departed.get_or_insert((time_s, holding_current_a));
            }
        }
        trace.record(&plant.state, &u);
        if departed.is_some() {
            peak = peak.max(plant.state.current(seat).abs());
            // First turning point: the velocity towards the seat changes sign from negative.
            let v_toward = d * plant.state.velocity_mps;
            if prev_v < 0.0 && v_toward >= 0.0 {
                let t1 = plant.state.time_s;
                let frac = prev_v / (prev_v - v_toward);
                turning = Some((
                    t1 - bench.sample_s + frac * bench.sample_s,
                    plant.state.position_m,
                ));
            }
            if plant.state.contact == Contact::Free {
                prev_v = v_toward;
            }
        }
    }
    let (t_dep, i_dep) = departed.expect("turning point implies departure");
    let (t_turn, z_turn) = turning.expect("loop ends at the turning point");
    let ideal = ideal_transition_s(bench, seat)?;
    let transition = t_turn - t_dep;
    Ok(ReleaseResult {
        strategy: setup.strategy,
        release_delay_ms: (t_dep - t_cmd) * 1e3,
        current_at_motion_a: i_dep,
        transition_ms: transition * 1e3,
        ideal_transition_ms: ideal * 1e3,
        drag_ms: (transition - ideal) * 1e3,
        peak_current_after_motion_a: peak,
        pulse_ms: pulse_end.map(|t| (t - t_cmd) * 1e3),
        turning_position_mm: z_turn * 1e3,
        trace,
    })
}

/// Time from leaving `seat` with no magnetic force to the first turning point [s]: the paper's
/// "ideal damped oscillation" (springs, damping and friction only), by the same integrator.
pub fn ideal_transition_s(bench: &Bench, seat: Seat) -> Result<f64, ExperimentError> {
    let p = &bench.params;
    let z0 = p.mechanical.half_travel_m;
    let mut plant = Actuator::new(
        *p,
        ActuatorState::free(seat.direction() * z0 * (1.0 - 1e-12), 0.0),
        bench.method,
    );
    let d = seat.direction();
    let u = PlantInput::default();
    let mut prev = 0.0;
    let h = bench.sample_s;
    while plant.state.time_s < 0.1 {
        plant.advance(h, &u);
        let v = d * plant.state.velocity_mps;
        if prev < 0.0 && v >= 0.0 {
            return Ok(plant.state.time_s - h + prev / (prev - v) * h);
        }
        prev = v;
    }
    Err(ExperimentError::NoTurningPoint { timeout_ms: 100.0 })
}

/// Settings of a free oscillation (coils open-circuited at zero current).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FreeOscillationSetup {
    /// Initial displacement from mid travel [m]; |A| must be below the half travel.
    pub amplitude_m: f64,
    /// Length of the record [s].
    pub duration_s: f64,
}

/// What a free oscillation shows: the record and its measured frequency and decay.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FreeOscillationResult {
    pub amplitude_mm: f64,
    /// Damped natural frequency from the zero crossings [Hz].
    pub frequency_hz: f64,
    /// Successive turning-point amplitudes [mm].
    pub peaks_mm: Vec<f64>,
    /// Undamped natural frequency sqrt(2 k_s / m) / 2 pi from the parameters [Hz].
    pub natural_frequency_hz: f64,
    #[serde(skip)]
    pub trace: Trace,
}

/// Lets the armature swing freely from `amplitude_m` (paper Figs. 6-7).
pub fn free_oscillation(bench: &Bench, setup: &FreeOscillationSetup) -> FreeOscillationResult {
    let p = &bench.params;
    let mut plant = Actuator::new(
        *p,
        ActuatorState::free(setup.amplitude_m, 0.0),
        bench.method,
    );
    let u = PlantInput::default();
    let mut trace = Trace::default();
    trace.record(&plant.state, &u);
    let mut crossings = Vec::new();
    let mut peaks = Vec::new();
    let (mut prev_z, mut prev_v) = (plant.state.position_m, plant.state.velocity_mps);
    while plant.state.time_s < setup.duration_s {
        plant.advance(bench.sample_s, &u);
        let s = plant.state;
        if prev_z.signum() != s.position_m.signum() && s.position_m != 0.0 {
            let f = prev_z / (prev_z - s.position_m);
            crossings.push(s.time_s - bench.sample_s + f * bench.sample_s);
        }
        if prev_v.signum() != s.velocity_mps.signum() && prev_v != 0.0 {
            peaks.push(s.position_m * 1e3);
        }
        prev_z = s.position_m;
        prev_v = s.velocity_mps;
        trace.record(&s, &u);
    }
    let frequency_hz = if crossings.len() >= 3 {
        let n = crossings.len() - 1;
        0.5 * n as f64 / (crossings[n] - crossings[0])
    } else {
        0.0
    };
    let m = &p.mechanical;
    FreeOscillationResult {
        amplitude_mm: setup.amplitude_m * 1e3,
        frequency_hz,
        peaks_mm: peaks,
        natural_frequency_hz: (2.0 * m.spring_n_per_m / m.mass_kg).sqrt()
            / (2.0 * std::f64::consts::PI),
        trace,
    }
}

/// Open-loop catching with the one-step voltage of the paper's Fig. 2: the armature is released
/// from `from` by a reverse pulse; the catching coil gets `dc` x supply from tau1 after the
/// motion starts, then the holding voltage from tau2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpenLoopCatchSetup {
    pub from: Seat,
    pub holding_current_a: f64,
    /// Motion start to catching voltage [s].
    pub tau1_s: f64,
    /// Motion start to holding voltage [s].
    pub tau2_s: f64,
    /// Catching duty (fraction of the supply) between tau1 and tau2.
    pub duty: f64,
    /// Record length after motion start [s].
    pub duration_s: f64,
}

impl Default for OpenLoopCatchSetup {
    fn default() -> Self {
        Self {
            from: Seat::Upper,
            holding_current_a: 0.4,
            tau1_s: 0.9e-3,
            tau2_s: 3.5e-3,
            duty: 1.0,
            duration_s: 8e-3,
        }
    }
}

/// What an open-loop catch gave.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OpenLoopCatchResult {
    /// First touch of the catching seat: speed [m/s] and time after motion start [ms].
    pub contact_velocity_mps: Option<f64>,
    pub transition_ms: Option<f64>,
    /// Whether the armature rests on the catching seat at the end of the record.
    pub caught: bool,
    /// Highest catching-coil current [A].
    pub peak_catch_current_a: f64,
    /// Catching-coil current at the first touch [A].
    pub current_at_contact_a: Option<f64>,
    /// Simulated time of the first touch [s].
    pub contact_time_s: Option<f64>,
    #[serde(skip)]
    pub trace: Trace,
}

/// Runs an open-loop catch (the voltage sequence of Fig. 2, used for Figs. 8 and 14).
pub fn open_loop_catch(bench: &Bench, setup: &OpenLoopCatchSetup) -> OpenLoopCatchResult {
    let p = &bench.params;
    let from = setup.from;
    let to = from.opposite();
    let mut plant = Actuator::new(
        *p,
        ActuatorState::held(p, from, setup.holding_current_a),
        bench.method,
    );
    let driver = bench.driver();
    let vs = p.driver.supply_v;
    let hold_v = setup.holding_current_a * p.magnet.resistance_ohm;
    let mut trace = Trace::default();
    let mut t0: Option<f64> = None;
    let mut touch: Option<(f64, f64)> = None;
    let mut current_at_contact = None;
    let mut contact_time = None;
    let mut peak: f64 = 0.0;
    let mut u = PlantInput::default();
    trace.record(&plant.state, &u);
    let mut pulse_done = false;
    loop {
        let t = plant.state.time_s;
        if let Some(t0) = t0 {
            if t - t0 > setup.duration_s {
                break;
            }
        } else if t > 0.1 {
            break;
        }
        if plant.state.current(from) <= 0.0 {
            pulse_done = true;
        }
        let release_v = if pulse_done { 0.0 } else { -vs };
        let catch_v = match t0 {
            Some(t0) if t - t0 >= setup.tau2_s => hold_v,
            Some(t0) if t - t0 >= setup.tau1_s => setup.duty * vs,
            _ => 0.0,
        };
        u = u.with_voltage(from, release_v).with_voltage(to, catch_v);
        let events = driver.drive(&mut plant, bench.sample_s, &u);
        for e in events.iter() {
            match *e {
                SeatEvent::Depart { time_s, seat, .. } if seat == from => {
                    t0.get_or_insert(time_s);
                }
                SeatEvent::Touch {
                    time_s,
                    seat,
                    impact_velocity_mps,
                    ..
                } if seat == to && touch.is_none() => {
                    touch = Some((impact_velocity_mps, time_s - t0.unwrap_or(time_s)));
                    contact_time = Some(time_s);
                    // Events are located inside the interval; the state is at its end, which is
                    // at most one sample later: good enough for a current that changes slowly.
                    current_at_contact = Some(plant.state.current(to));
                }
                _ => {}
            }
        }
        peak = peak.max(plant.state.current(to).abs());
        trace.record(&plant.state, &u);
    }
    OpenLoopCatchResult {
        contact_velocity_mps: touch.map(|t| t.0),
        transition_ms: touch.map(|t| t.1 * 1e3),
        caught: plant.state.contact == Contact::Seated(to),
        peak_catch_current_a: peak,
        current_at_contact_a: current_at_contact,
        contact_time_s: contact_time,
        trace,
    }
}
