//! `shaker sim instruments`: emulated SR830, function generator and perturber on
//! pseudo-terminals, the generator's LAN socket on 127.0.0.1, and a Prologix-style GPIB adapter
//! with the SR830 behind it.
//!
//! Prints the endpoints (one JSON line with `--json`: `sr830`, `fgen`, `perturber` and
//! `sr830_gpib` are pty paths, `sr830_gpib_address` the SR830's GPIB address behind that adapter,
//! `fgen_tcp` is `127.0.0.1:PORT`), then serves until `quit` on stdin,
//! `--duration` or a signal. Other stdin lines inject faults or ask for `status` (see
//! `shaker_sim::emulator::EmulatorSet::command`); each gets one reply line on stdout.

use std::io::BufRead;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;
use shaker_sim::emulator::{BenchConfig, DriveWiring, EmulatorSet, LinearPlantConfig};
use shaker_sim::shaker::{ShakerParams, SimShaker};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PlantChoice {
    /// The full simulated shaker (two-mass plant, harmonics, drift).
    SimShaker,
    /// A first-order stand-in with an armature resonance (allows `plant gain` steps).
    Linear,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WiringChoice {
    /// The function generator drives the amplifier; its sync is the SR830's reference.
    Fgen,
    /// The SR830's sine output drives the amplifier (internal reference).
    Sr830Sine,
}

#[derive(Debug, clap::Args)]
pub struct InstrumentsArgs {
    /// Folder for the device links (`sr830`, `fgen`, `perturber`); default: a new one in /tmp.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Seed for the plant and the emulators' noise and fault bytes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, value_enum, default_value_t = PlantChoice::SimShaker)]
    pub plant: PlantChoice,
    #[arg(long, value_enum, default_value_t = WiringChoice::Fgen)]
    pub wiring: WiringChoice,
    /// Accelerometer noise, g RMS per sample at 10 kS/s.
    #[arg(long, default_value_t = 0.01)]
    pub noise_g: f64,
    /// Accelerometer sensitivity, V/g (what the SR830 input sees).
    #[arg(long, default_value_t = 0.1)]
    pub accel_v_per_g: f64,
    /// Amplifier gain drift, %/min.
    #[arg(long, default_value_t = 1.0)]
    pub gain_drift_pct_per_min: f64,
    /// Exit after this many seconds (default: run until `quit` or a signal).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Print the device paths as one JSON line.
    #[arg(long)]
    pub json: bool,
    /// Port of the generator's LAN socket on 127.0.0.1 (default: any free port).
    #[arg(long, default_value_t = 0)]
    pub fgen_tcp_port: u16,
}

#[derive(Serialize)]
struct Paths {
    sr830: String,
    fgen: String,
    perturber: String,
    /// The generator's LAN socket (a 33220A), `127.0.0.1:PORT`.
    fgen_tcp: String,
    /// The Prologix-style GPIB adapter's pty, and the SR830's address behind it.
    sr830_gpib: String,
    sr830_gpib_address: u8,
    dir: String,
    plant: String,
    wiring: DriveWiring,
    pid: u32,
}

pub fn run(args: InstrumentsArgs) -> anyhow::Result<()> {
    for (name, v) in [
        ("--noise-g", args.noise_g),
        ("--gain-drift-pct-per-min", args.gain_drift_pct_per_min),
    ] {
        anyhow::ensure!(v.is_finite() && v >= 0.0, "{name} = {v}: must be ≥ 0");
    }
    anyhow::ensure!(
        args.accel_v_per_g.is_finite() && args.accel_v_per_g > 0.0,
        "--accel-v-per-g = {}: must be > 0",
        args.accel_v_per_g
    );
    if let Some(d) = args.duration {
        anyhow::ensure!(d.is_finite() && d > 0.0, "--duration = {d}: must be > 0");
    }
    let dir = args.dir.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("shaker-instruments-{}", std::process::id()))
    });
    let wiring = match args.wiring {
        WiringChoice::Fgen => DriveWiring::Fgen,
        WiringChoice::Sr830Sine => DriveWiring::Sr830Sine,
    };
    let cfg = BenchConfig {
        plant: LinearPlantConfig {
            gain_drift_pct_per_min: args.gain_drift_pct_per_min,
            seed: args.seed,
            ..Default::default()
        },
        wiring,
        accel_v_per_g: args.accel_v_per_g,
        accel_noise_g: args.noise_g,
        seed: args.seed,
        fgen_tcp_port: args.fgen_tcp_port,
        ..Default::default()
    };
    let gpib_address = cfg.sr830_gpib_address;
    let set = match args.plant {
        PlantChoice::Linear => EmulatorSet::start(&dir, cfg),
        PlantChoice::SimShaker => {
            let params = ShakerParams {
                gain_drift_pct_per_min: args.gain_drift_pct_per_min,
                ..Default::default()
            };
            let shaker = SimShaker::new(params, args.seed)
                .map_err(|e| anyhow::anyhow!("simulated shaker: {e}"))?;
            EmulatorSet::start_with_plant(&dir, cfg, Box::new(shaker))
        }
    }
    .with_context(|| format!("cannot start the emulators in {}", dir.display()))?;
    let path = |n: &str| {
        set.instrument(n)
            .map(|i| i.endpoint().to_string())
            .unwrap_or_default()
    };
    let paths = Paths {
        sr830: path("sr830"),
        fgen: path("fgen"),
        perturber: path("perturber"),
        fgen_tcp: path("fgen_tcp"),
        sr830_gpib: path("sr830_gpib"),
        sr830_gpib_address: gpib_address,
        dir: dir.display().to_string(),
        plant: match args.plant {
            PlantChoice::SimShaker => "sim-shaker",
            PlantChoice::Linear => "linear",
        }
        .into(),
        wiring,
        pid: std::process::id(),
    };
    if args.json {
        println!("{}", serde_json::to_string(&paths)?);
    } else {
        println!("SR830 lock-in (RS-232):        {}", paths.sr830);
        println!(
            "SR830 lock-in (GPIB {:>2}):       {} (Prologix-style adapter)",
            paths.sr830_gpib_address, paths.sr830_gpib
        );
        println!("function generator (RS-232):   {} (33250A)", paths.fgen);
        println!("function generator (LAN):      {} (33220A)", paths.fgen_tcp);
        println!("perturber:                     {}", paths.perturber);
        println!("(type `status`, a fault such as `fgen stuck 2000`, or `quit`)");
    }

    // Stdin on its own thread so that --duration still ends the run while nobody types.
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = args
        .duration
        .map(|d| Instant::now() + Duration::from_secs_f64(d));
    loop {
        if deadline.is_some_and(|d| Instant::now() >= d) {
            break;
        }
        let line = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(l) => l,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
            // Stdin closed (e.g. started in the background): keep serving.
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                std::thread::sleep(Duration::from_millis(100));
                continue;
            }
        };
        let line = line.trim();
        match line {
            "" => continue,
            "quit" | "exit" => break,
            "status" => println!("{}", serde_json::to_string(&set.status())?),
            _ => match set.command(line) {
                Ok(ack) => println!("{}", serde_json::json!({ "ok": ack })),
                Err(e) => println!("{}", serde_json::json!({ "error": e })),
            },
        }
    }
    drop(set);
    let _ = std::fs::remove_dir(&dir);
    Ok(())
}
