//! Events and a fingerprint (FNV-1a over the bits of every bead's position and velocity) of a
//! scene's layer after a drive of `duration` s at (f, Γ) from a fresh layer of seed `seed`: what
//! `layer::friction_tests` compares the smooth engine against.
//!
//! Run: `cargo run --release -p shaker-sim --example layer_fingerprint -- SCENE SEED F_HZ GAMMA_G DURATION_S`

use shaker_sim::layer::{Layer, Scene};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() != 6 {
        return Err("usage: layer_fingerprint SCENE SEED F_HZ GAMMA_G DURATION_S".into());
    }
    let s = Scene::from_file(&a[1])?;
    let mut l = Layer::new(&s, a[2].parse()?);
    l.set_drive(a[3].parse()?, a[4].parse()?);
    l.try_advance(a[5].parse()?)?;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for i in 0..l.len() {
        let (p, v) = (l.positions_m()[i], l.velocity_m_per_s(i));
        for x in p.iter().chain(&v) {
            for byte in x.to_bits().to_le_bytes() {
                h = (h ^ byte as u64).wrapping_mul(0x0100_0000_01b3);
            }
        }
    }
    println!("events {} fingerprint {h:#018x}", l.events());
    println!("{:?}", l.event_counts());
    Ok(())
}
