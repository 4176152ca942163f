//! Diagnostic probe (not a test): a 2 g gas dropped straight to Γ (no switch-off), with the
//! beads per mode (asleep, riding, in flight) and their horizontal speeds each second.
//! Run: `cargo run --release -p shaker-sim --example gas_drop_probe -- SCENE GAMMA SECONDS`.
use shaker_sim::layer::{Layer, Scene};
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let scene = Scene::from_file(std::path::Path::new(&a[1])).unwrap();
    let gamma: f64 = a[2].parse().unwrap();
    let dur: f64 = a[3].parse().unwrap();
    let mut l = Layer::new(&scene, 1);
    l.set_drive(80.0, 2.0);
    l.advance(5.0);
    l.set_drive(80.0, gamma);
    let r = l.bead_diameter_m() / 2.0;
    for k in 0..(dur as usize) {
        let e0 = l.events();
        l.advance(1.0);
        let n = l.len();
        let (mut air, mut hmov, mut vmax, mut hsum) = (0, 0, 0.0f64, 0.0);
        for i in 0..n {
            let z = l.positions_m()[i][2];
            let v = l.velocity_m_per_s(i);
            let h = (v[0] * v[0] + v[1] * v[1]).sqrt();
            if z > r + 1e-5 {
                air += 1;
            }
            if h > 0.0 {
                hmov += 1;
            }
            vmax = vmax.max(h);
            hsum += h;
        }
        let mc = l.mode_counts();
        println!(
            "t={} modes(asleep,riding,free)={:?} moving={} air(>10um)={} hmoving={} hmean={:.2e} hmax={:.2e} events/s={}",
            k + 1,
            mc,
            l.moving_count(),
            air,
            hmov,
            hsum / n as f64,
            vmax,
            l.events() - e0
        );
    }
}
