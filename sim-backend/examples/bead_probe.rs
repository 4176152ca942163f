//! Ad-hoc probe: `cargo run --release -p shaker-sim --example bead_probe -- ACCEL RATE DURATION [fixed]`.
use shaker_sim::bead::*;
fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let num = |i: usize| args[i].parse::<f64>().unwrap_or(0.0);
    let method = if args.get(3).is_some_and(|a| a == "fixed") {
        Method::FixedStep { dt_s: 5e-5 }
    } else {
        Method::Exact
    };
    let cfg = RunConfig {
        params: BeadParams {
            accel_g: num(0),
            perturb_rate_hz: num(1),
            ..BeadParams::default()
        },
        method,
        transient_s: 0.0,
        duration_s: num(2),
        ..RunConfig::default()
    };
    let t = std::time::Instant::now();
    let s = run(&cfg).unwrap();
    println!(
        "{method:?} {:.3}s E/E1={:.4} impacts={} locks={} pert={} locked={:.3} evals={}",
        t.elapsed().as_secs_f64(),
        s.mean_energy / s.e1,
        s.impacts,
        s.chatter_locks,
        s.perturbations,
        s.locked_fraction,
        s.root_evals
    );
}
