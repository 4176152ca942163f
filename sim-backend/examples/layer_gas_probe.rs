//! Events per second of wall time and per simulated second in the 2 g gas at 80 Hz, for a scene
//! file (default scenes/small.toml): 1 s of warm-up, then `steps` steps of 0.5 s, each timed.
//!
//! Run: `cargo run --release -p shaker-sim --example layer_gas_probe -- [scene.toml] [steps]`

mod common;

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
    let (events, wall) = common::timed_steps(&mut l, steps, |l| {
        let mean_z = l.positions_m().iter().map(|p| p[2]).sum::<f64>() / l.len() as f64;
        format!(
            "moving {} of {}, mean z {:.2} mm",
            l.moving_count(),
            l.len(),
            mean_z * 1e3
        )
    })?;
    common::print_total(events, wall, steps);
    Ok(())
}
