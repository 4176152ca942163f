//! Runs one case of the stress campaign and prints its result and, on a stall, the engine's
//! sample of the events after it.
//!
//! Run: `cargo run --release -p shaker-sim --example campaign_case_probe -- COVERAGE ALPHA FREQ_HZ
//! ACCEL_G TILT(on|off) KICKS(on|off) SEED [MU BETA0]`

use shaker_sim::layer::Layer;
use shaker_sim::layer::campaign::{
    CampaignScene, DRIVE_STEP_S, DRIVE_STEPS, STALL_GUARD, run_case,
};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() != 7 && args.len() != 9 {
        eprintln!("usage: COVERAGE ALPHA FREQ_HZ ACCEL_G TILT KICKS SEED [MU BETA0]");
        std::process::exit(2);
    }
    let num = |k: usize| -> f64 {
        args[k].parse().unwrap_or_else(|_| {
            eprintln!("argument {} ({:?}) is not a number", k + 1, args[k]);
            std::process::exit(2)
        })
    };
    let on = |k: usize| args[k] == "on";
    let sc = CampaignScene {
        coverage: num(0),
        alpha: num(1),
        freq_hz: num(2),
        accel_g: num(3),
        tilt: on(4),
        kicks: on(5),
        friction: (args.len() == 9).then(|| (num(7), num(8))),
    };
    let seed = num(6) as u64;
    let r = run_case(&sc, seed);
    println!("{sc} seed {seed}: failed {}\n{r:#?}", r.failed());
    if r.stall.is_some() {
        // The driven phase again, to print the engine's sample of the stuck sequence.
        let mut layer = Layer::new(&sc.scene(), seed);
        layer.set_stall_guard(STALL_GUARD.0, STALL_GUARD.1);
        layer.set_drive(sc.freq_hz, sc.accel_g);
        layer.perturb_near(0.0, 0.0, 0.3);
        for _ in 0..DRIVE_STEPS {
            if layer.try_advance(DRIVE_STEP_S).is_err() {
                break;
            }
        }
        if let Some(e) = layer.stall() {
            for line in &e.sample {
                println!("{line}");
            }
        }
    }
}
