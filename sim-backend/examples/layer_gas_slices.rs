//! The quench's 2 g gas, timed per simulated second (thread CPU): events and events per CPU-s in
//! each second, to see whether the cost per event grows as the gas mixes the beads.
//!
//! Run: `cargo run --release -p shaker-sim --example layer_gas_slices -- [scene.toml] [seed] [seconds]`.

use shaker_sim::layer::{Layer, Scene};

fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant libc defines.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let path = args
        .get(1)
        .cloned()
        .unwrap_or_else(|| "scenes/paper.toml".to_string());
    let seed = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1u64);
    let secs = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(20usize);
    let scene = Scene::from_file(&path)?;
    let q = scene.quench.clone();
    let mut l = Layer::new(&scene, seed);
    l.set_drive(q.freq_hz, q.accel_g);
    let (mut tot_e, mut tot_c) = (0u64, 0.0);
    for s in 0..secs {
        let (e0, c0) = (l.events(), thread_cpu_s());
        l.advance(1.0);
        let (e, c) = (l.events() - e0, thread_cpu_s() - c0);
        tot_e += e;
        tot_c += c;
        println!(
            "{s:3} events {e:9} cpu_s {c:7.3} ns/event {:6.1}",
            c / e as f64 * 1e9
        );
    }
    eprintln!("{:?}", l.event_counts());
    println!(
        "total events {tot_e} cpu_s {tot_c:.3} ns/event {:.1}",
        tot_c / tot_e as f64 * 1e9
    );
    Ok(())
}
