use camless_physics::experiments::*;
use camless_physics::*;
fn main() {
    let a: Vec<f64> = std::env::args().skip(1).map(|s| s.parse().unwrap()).collect();
    let mut p = ActuatorParams::default();
    p.magnet.k2_m = a[0]; p.magnet.k3_h = a[1]; p.magnet.k6_a = a[2]; p.magnet.force_max_at_seat_n = a[3]; p.magnet.chi2_decay_per_a = a[4];
    p.magnet.k7_a_per_m = a[2] / a[0] * a[5];
    if let Err(e) = p.validate() { println!("{e}"); return; }
    let m = &p.magnet;
    println!("chi2(0,0.4)={:.4} F(0,.4)={:.0} Flin0(ix)={:.0}", m.chi2(0.0, 0.4), m.force(0.0,0.4), m.force_linear(0.0, m.k6_a));
    let bench = Bench::new(p);
    for s in [ReleaseStrategy::ZeroVoltage, ReleaseStrategy::ReversePulse] {
        match release(&bench, &ReleaseSetup { strategy: s, ..Default::default() }) {
            Ok(r) => println!("{s:?}: delay {:.3} ms i_mot {:.3} A trans {:.3} drag {:.3} peak {:.3} pulse {:?} turn {:.3}", r.release_delay_ms, r.current_at_motion_a, r.transition_ms, r.drag_ms, r.peak_current_after_motion_a, r.pulse_ms, r.turning_position_mm),
            Err(e) => println!("{s:?}: {e}"),
        }
    }
    for duty in [0.3, 0.5, 1.0] {
    for tau1 in [0.0, 0.5e-3, 1.0e-3, 1.5e-3, 2.0e-3] {
            let r = open_loop_catch(&bench, &OpenLoopCatchSetup { tau1_s: tau1, duty, ..Default::default() });
            println!("duty {duty} tau1 {tau1}: v {:?} t {:?} caught {} peak {:.2}", r.contact_velocity_mps.map(|v| (v*1000.0).round()/1000.0), r.transition_ms.map(|v| (v*1000.0).round()/1000.0), r.caught, r.peak_catch_current_a);
    }}
}
