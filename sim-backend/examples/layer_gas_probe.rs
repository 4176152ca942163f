//! Events per second of wall time and per simulated second in the 2 g gas at 80 Hz, for a scene
//! file (default scenes/small.toml): 1 s of warm-up, then `steps` steps of 0.5 s, each timed.
//!
//! Run: `cargo run --release -p shaker-sim --example layer_gas_probe -- [scene.toml] [steps]`

use std::time::Instant;

use shaker_sim::layer::{Layer, Scene};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).cloned().unwrap_or_else(|| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/small.toml").to_string()
    });
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(6);
    let s = Scene::from_file(&path)?;
    let mut l = Layer::new(&s, 3);
    l.set_drive(80.0, 2.0);
    l.try_advance(1.0)?;
    let (mut events, mut wall) = (0u64, 0.0f64);
    for _ in 0..steps {
        let e = l.events();
        let t0 = Instant::now();
        l.try_advance(0.5)?;
        let dt = t0.elapsed().as_secs_f64();
        let de = l.events() - e;
        (events, wall) = (events + de, wall + dt);
        let mean_z = l.positions_m().iter().map(|p| p[2]).sum::<f64>() / l.len() as f64;
        println!(
            "t={:.1} s: {} events ({:.0} per simulated s), {:.3} s wall ({:.3e} events/s), \
             moving {} of {}, mean z {:.2} mm",
            l.time_s(),
            de,
            de as f64 / 0.5,
            dt,
            de as f64 / dt,
            l.moving_count(),
            l.len(),
            mean_z * 1e3
        );
    }
    println!(
        "total: {events} events in {wall:.3} s wall: {:.3e} events/s, {:.3} s wall per simulated s",
        events as f64 / wall,
        wall / (0.5 * steps as f64)
    );
    Ok(())
}
