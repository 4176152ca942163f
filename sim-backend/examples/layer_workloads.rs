//! The three workloads of the paper-scale layer, timed in CPU seconds of this thread: the quench's
//! 2 g gas, the asleep layer at 0.5 g sampled every second, and a front at 0.90 g started by one
//! kicked bead — each from the same seeded start, so that two builds can be compared on the same
//! events (the event counts are printed; equal counts mean the same trajectories).
//!
//! Run: `cargo run --release -p shaker-sim --example layer_workloads -- [scene.toml] [seed]
//! [front_s] [asleep_s]` (defaults scenes/paper.toml, 1, 20, 200). Prints one JSON object.
//!
//! The quench is done by hand as `Layer::quench` does it (drive at `quench.accel_g` for
//! `quench.duration_s`, off, free cooling in 0.05 s steps) so that its gas phase is timed alone.

use shaker_sim::layer::{Layer, Scene};

/// CPU time of the calling thread (s).
fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant libc defines.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Events and CPU seconds of `f` on `l`.
fn timed(l: &mut Layer, f: impl FnOnce(&mut Layer)) -> (u64, f64) {
    let (e0, c0) = (l.events(), thread_cpu_s());
    f(l);
    (l.events() - e0, thread_cpu_s() - c0)
}

fn workload(name: &str, sim_s: f64, (events, cpu_s): (u64, f64)) -> String {
    format!(
        "\"{name}\": {{\"simulated_s\": {sim_s}, \"events\": {events}, \"cpu_s\": {cpu_s:.3}, \
         \"events_per_cpu_s\": {:.4e}, \"cpu_s_per_simulated_s\": {:.4e}}}",
        events as f64 / cpu_s,
        cpu_s / sim_s
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).cloned().unwrap_or_else(|| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/paper.toml").to_string()
    });
    let arg = |k: usize, default: f64| {
        args.get(k)
            .and_then(|s| s.parse::<f64>().ok())
            .unwrap_or(default)
    };
    let seed = arg(2, 1.0) as u64;
    let (front_s, asleep_s) = (arg(3, 20.0), arg(4, 200.0));
    let scene = Scene::from_file(&path)?;
    let q = scene.quench.clone();
    let mut l = Layer::new(&scene, seed);

    // 1. The quench's gas at 2 g.
    l.set_drive(q.freq_hz, q.accel_g);
    let gas = timed(&mut l, |l| l.advance(q.duration_s));
    l.set_drive(q.freq_hz, 0.0);
    let t0 = l.time_s();
    let cooling = timed(&mut l, |l| {
        while l.moving_count() > 0 && l.time_s() - t0 < q.max_cooling_s {
            l.advance(0.05);
        }
    });
    let quenched = l.clone();

    // 2. The asleep layer at 0.5 g, its moving count read every simulated second.
    let mut asleep = quenched.clone();
    asleep.set_drive(80.0, 0.5);
    let mut still_moving = 0;
    let sleep = timed(&mut asleep, |l| {
        for _ in 0..asleep_s.round() as usize {
            l.advance(1.0);
            still_moving = still_moving.max(l.moving_count());
        }
    });

    // 3. A front at 0.90 g from one bead kicked at the centre.
    let mut front = quenched;
    front.set_drive(80.0, 0.90);
    front.perturb_near(0.0, 0.0, 0.3);
    let run = timed(&mut front, |l| l.advance(front_s));

    println!(
        "{{\"scene\": \"{path}\", \"beads\": {}, \"seed\": {seed}, {}, \"cooling_s\": {:.3}, \
         \"cooling_events\": {}, {}, \"asleep_max_moving\": {still_moving}, {}, \
         \"front_moving_fraction\": {:.4}}}",
        l.len(),
        workload("gas_2g", q.duration_s, gas),
        l.time_s() - t0,
        cooling.0,
        workload("asleep_0.5g", asleep_s, sleep),
        workload("front_0.90g", front_s, run),
        front.moving_count() as f64 / front.len().max(1) as f64,
    );
    Ok(())
}
