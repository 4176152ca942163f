use shaker_sim::bead::contact::find_first_root_local;
use shaker_sim::plate::{CosinePlate, PlateMotion};
fn main() {
    let plate = CosinePlate::from_accel_g(80.0, 1.1);
    let g = shaker_sim::G;
    let t_a = 0.0123;
    let p = plate.state(t_a);
    let v_a = p.v_m_per_s + 0.2;
    let z_a = p.z_m;
    let top = plate.amplitude_m;
    let tau_down = (v_a + (v_a * v_a + 2.0 * g * (z_a - top)).sqrt()) / g;
    let gap = |t: f64| {
        let tau = t - t_a;
        let p = plate.state(t);
        let r = (
            z_a + tau * (v_a - 0.5 * g * tau) - p.z_m,
            v_a - g * tau - p.v_m_per_s,
            -g - p.a_m_per_s2,
        );
        eprintln!("  eval t={t:.15} h={:.3e} d={:.3e}", r.0, r.1);
        r
    };
    let r = find_first_root_local(
        gap,
        t_a + tau_down,
        None,
        1.0,
        g + plate.accel_bound_m_per_s2(),
        plate.jerk_bound_m_per_s3(),
    );
    println!("{r:?}");
}
