use shaker_sim::bead::*;
fn main() {
    let args: Vec<f64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    let (accel, rate, dur) = (args[0], args[1], args[2]);
    for method in [Method::Exact, Method::FixedStep { dt_s: 5e-5 }] {
        let cfg = RunConfig {
            params: BeadParams {
                accel_g: accel,
                perturb_rate_hz: rate,
                ..BeadParams::default()
            },
            method,
            transient_s: 0.0,
            duration_s: dur,
            ..RunConfig::default()
        };
        let t = std::time::Instant::now();
        let s = run(&cfg).unwrap();
        println!(
            "{method:?} {:.3}s E/E1={:.4} E0/E1={:.4} impacts={} locks={} pert={} locked={:.3} errb={:.2e} evals={}",
            t.elapsed().as_secs_f64(),
            s.mean_energy / s.e1,
            s.e0 / s.e1,
            s.impacts,
            s.chatter_locks,
            s.perturbations,
            s.locked_fraction,
            s.mean_energy_error_bound,
            s.root_evals
        );
    }
}
