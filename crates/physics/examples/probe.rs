use camless_physics::experiments::*;
use camless_physics::*;
fn main() {
    let p = ActuatorParams::default();
    p.validate().unwrap();
    let m = &p.magnet;
    println!("chi2(0,0.4)={:.4} H  L/R={:.2} ms", m.chi2(0.0, 0.4), m.chi2(0.0, 0.4) / m.resistance_ohm * 1e3);
    for i in [0.05, 0.1, 0.15, 0.2, 0.3, 0.4] {
        println!("F(0,{i})={:.1}", m.force(0.0, i));
    }
    for x in [0.1e-3, 0.5e-3, 1e-3, 2e-3, 4e-3] {
        println!("x={x}: ix={:.2} F(3A)={:.1} F(6A)={:.1} F(10A)={:.1} chi2lin={:.4}", m.saturation_current(x), m.force(x, 3.0), m.force(x, 6.0), m.force(x, 10.0), m.chi2_linear(x));
    }
    let bench = Bench::new(p);
    for s in [ReleaseStrategy::ZeroVoltage, ReleaseStrategy::ReversePulse] {
        let r = release(&bench, &ReleaseSetup { strategy: s, ..Default::default() });
        match r {
            Ok(r) => println!("{s:?}: delay {:.3} ms i_mot {:.3} A trans {:.3} ideal {:.3} drag {:.3} peak {:.3} pulse {:?} turn {:.3}", r.release_delay_ms, r.current_at_motion_a, r.transition_ms, r.ideal_transition_ms, r.drag_ms, r.peak_current_after_motion_a, r.pulse_ms, r.turning_position_mm),
            Err(e) => println!("{s:?}: {e}"),
        }
    }
    for tau1 in [0.3e-3, 0.6e-3, 0.9e-3, 1.2e-3, 1.5e-3, 1.8e-3] {
        for (name, pp) in [("sat", p), ("nosat", ActuatorParams { magnet: p.magnet.without_saturation(), ..p })] {
            let r = open_loop_catch(&Bench::new(pp), &OpenLoopCatchSetup { tau1_s: tau1, ..Default::default() });
            println!("tau1 {tau1} {name}: v {:?} t {:?} caught {} peak {:.2}", r.contact_velocity_mps, r.transition_ms, r.caught, r.peak_catch_current_a);
        }
    }
}
