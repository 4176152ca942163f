//! The paper's experiment on the small scene: quench once per frequency, then for each Γ a
//! perturbed trial (one bead kicked at the centre) and a spontaneous one (no kick), each from a
//! clone of the same quenched state. Prints one JSON line per trial, and (for `LAYER_FRONT=1`) the
//! gas area and perimeter series for dA/dt vs P.
//!
//! Run: `cargo bench -p shaker-sim --bench layer_band` (env: `LAYER_FREQS=80,120`,
//! `LAYER_ACCELS=0.80,0.85,0.90,0.93,0.96`, `LAYER_OBSERVE_S=60`, `LAYER_SCENE=path`).

use std::time::Instant;

use shaker_sim::layer::{Layer, Scene};

fn list(var: &str, default: &str) -> Vec<f64> {
    std::env::var(var)
        .unwrap_or_else(|_| default.to_string())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect()
}

/// Area and perimeter (cm², cm) of the region of 2 mm grid cells holding a moving bead.
fn gas_region(l: &Layer) -> (f64, f64) {
    let cell = 0.002;
    let r = l.plate_radius_m();
    let n = (2.0 * r / cell).ceil() as usize;
    let mut grid = vec![false; n * n];
    for (i, p) in l.positions_m().iter().enumerate() {
        if l.is_moving(i) {
            let cx = (((p[0] + r) / cell) as usize).min(n - 1);
            let cy = (((p[1] + r) / cell) as usize).min(n - 1);
            grid[cy * n + cx] = true;
        }
    }
    let (mut area, mut edges) = (0usize, 0usize);
    for y in 0..n {
        for x in 0..n {
            if grid[y * n + x] {
                area += 1;
                for (dx, dy) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
                    let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                    let inside = xx >= 0 && yy >= 0 && (xx as usize) < n && (yy as usize) < n;
                    if !inside || !grid[yy as usize * n + xx as usize] {
                        edges += 1;
                    }
                }
            }
        }
    }
    let c_cm = cell * 100.0;
    (area as f64 * c_cm * c_cm, edges as f64 * c_cm)
}

fn trial(quenched: &Layer, f: f64, a: f64, perturb: bool, observe: f64, front: bool) -> String {
    let started = Instant::now();
    let mut l = quenched.clone();
    let e0 = l.events();
    l.set_drive(f, a);
    if perturb {
        l.perturb_near(0.0, 0.0, 0.3);
    }
    let n = l.len() as f64;
    let mut series = Vec::new();
    let mut front_series = Vec::new();
    let dt = 0.5;
    let mut t = 0.0;
    let mut outcome = "neither";
    while t < observe {
        l.advance(dt);
        t += dt;
        let frac = l.moving_count() as f64 / n;
        series.push(format!("[{t:.1},{frac:.3}]"));
        if front {
            let (area, per) = gas_region(&l);
            front_series.push(format!("[{t:.1},{area:.2},{per:.2}]"));
        }
        if frac >= 0.9 {
            outcome = "gas";
            break;
        }
    }
    if outcome != "gas" && (l.moving_count() as f64) < 0.05 * n {
        outcome = "died";
    }
    format!(
        "{{\"freq\":{f},\"accel\":{a},\"perturbed\":{perturb},\"outcome\":\"{outcome}\",\"t_end\":{t},\"events\":{},\"cpu_wall_s\":{:.2},\"series\":[{}]{}}}",
        l.events() - e0,
        started.elapsed().as_secs_f64(),
        series.join(","),
        if front {
            format!(",\"front\":[{}]", front_series.join(","))
        } else {
            String::new()
        }
    )
}

fn main() {
    if std::env::args().any(|a| a == "--list" || a == "--test") {
        return;
    }
    let scene_path = std::env::var("LAYER_SCENE")
        .unwrap_or_else(|_| format!("{}/../scenes/small.toml", env!("CARGO_MANIFEST_DIR")));
    let scene = Scene::from_file(&scene_path).expect("scene");
    let freqs = list("LAYER_FREQS", "80");
    let accels = list("LAYER_ACCELS", "0.80,0.85,0.90,0.93,0.96");
    let observe = list("LAYER_OBSERVE_S", "60")[0];
    let front = std::env::var("LAYER_FRONT").is_ok();
    for f in freqs {
        let t0 = Instant::now();
        let mut l = Layer::new(&scene, 1);
        l.set_drive(f, 0.0);
        let q = l.quench();
        println!(
            "{{\"freq\":{f},\"quench_cooling_s\":{:.2},\"all_asleep\":{},\"quench_events\":{},\"quench_wall_s\":{:.2}}}",
            q.cooling_s,
            q.all_asleep,
            q.events,
            t0.elapsed().as_secs_f64()
        );
        let jobs: Vec<(f64, bool)> = accels
            .iter()
            .flat_map(|&a| [(a, true), (a, false)])
            .collect();
        // Two workers (the machine has 2 cores), trials from clones of one quenched state.
        let next = std::sync::atomic::AtomicUsize::new(0);
        std::thread::scope(|s| {
            for _ in 0..2 {
                s.spawn(|| {
                    loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                        let Some(&(a, p)) = jobs.get(k) else { break };
                        println!("{}", trial(&l, f, a, p, observe, front && p));
                    }
                });
            }
        });
    }
}
