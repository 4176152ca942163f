//! `shaker sim instruments`: emulated SR830, function generator and perturber on
//! pseudo-terminals, the generator's LAN socket on 127.0.0.1, and a Prologix-style GPIB adapter
//! with the SR830 behind it.
//!
//! With `--layer SCENE` a bead layer rides on the emulated plate (`shaker_sim::emulator::layer`):
//! the plant's true plate motion, made by the generator's drive and read back by the SR830,
//! shakes it, and the perturber's kicks reach it. With `--camera ADDRESS` as well (a build with
//! the `genicam` feature) an emulated GigE Vision camera films it: Aravis's fake camera
//! (`shaker_drivers::genicam::emulated`) serves the rendered layer on that address, each frame
//! stamped with the instruments' time it shows, so the daemon's GenICam driver reaches it as it
//! reaches a lab camera.
//!
//! Prints the endpoints (one JSON line with `--json`: `sr830`, `fgen`, `perturber` and
//! `sr830_gpib` are pty paths, `sr830_gpib_address` the SR830's GPIB address behind that adapter,
//! `fgen_tcp` is `127.0.0.1:PORT`, `camera` the camera's address and `camera_mm_per_px` its
//! scale at 512 × 512 px), then serves until `quit` on stdin, `--duration` or a signal. Other
//! stdin lines inject faults or ask for `status` (see
//! `shaker_sim::emulator::EmulatorSet::command`; with a layer, `status` has a `layer` object:
//! its time, lag behind the clock, moving beads, kicks and the engine's real-time factor); each
//! gets one reply line on stdout.

use std::io::BufRead;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;
use shaker_sim::camera::CameraConfig;
use shaker_sim::emulator::{BenchConfig, DriveWiring, EmulatorSet, LinearPlantConfig};
use shaker_sim::layer::Scene;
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
    /// Put a bead layer on the plate: this scene file (e.g. scenes/small.toml), its beads placed
    /// at rest (seed --seed), shaken by the plant's true plate motion and kicked by the
    /// perturber. It runs in real time: pick a scene the machine can keep up with (`status`
    /// reports the layer's lag and real-time factor).
    #[arg(long, value_name = "SCENE")]
    pub layer: Option<PathBuf>,
    /// Film the layer with an emulated GigE Vision camera on this local address (e.g.
    /// 127.0.0.1; needs --layer and a build with `--features genicam`): 512 × 512 Mono8 frames
    /// of the rendered layer, the plate centred with a 4 % margin, stamped on the instruments'
    /// clock. A daemon reaches it with `[backend.camera] kind = "genicam"`, `device` = this
    /// address. One camera per address (GigE Vision's UDP port 3956).
    #[arg(long, value_name = "ADDRESS", requires = "layer")]
    pub camera: Option<String>,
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
    /// The layer's scene file, if a layer rides on the plate.
    #[serde(skip_serializing_if = "Option::is_none")]
    layer: Option<String>,
    /// The emulated camera's address, and its scale at 512 × 512 px (mm per pixel).
    #[serde(skip_serializing_if = "Option::is_none")]
    camera: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    camera_mm_per_px: Option<f64>,
}

/// Frames of 512 × 512 px, the fake camera's sensor.
const CAMERA_PX: u32 = 512;

#[cfg(feature = "genicam")]
type ServedCamera = shaker_drivers::genicam::emulated::EmulatedGvCamera;
/// No camera without the `genicam` feature (never made).
#[cfg(not(feature = "genicam"))]
struct ServedCamera(#[allow(dead_code)] std::convert::Infallible);

/// The bead layer and the camera filming it (dropped in this order: the camera stops first).
struct Filmed {
    _camera: Option<ServedCamera>,
    layer: Option<std::sync::Arc<shaker_sim::emulator::BenchLayer>>,
}

/// The emulated GigE Vision camera filming `layer` on `address`.
#[cfg(feature = "genicam")]
fn serve_camera(
    layer: std::sync::Arc<shaker_sim::emulator::BenchLayer>,
    address: &str,
) -> anyhow::Result<ServedCamera> {
    ServedCamera::start(address, "SHAKER-LAYER", move |req| {
        if let Some(t_s) = layer.render(req.pixels, req.width, req.height) {
            req.timestamp_ns = (t_s.max(0.0) * 1e9).round() as u64;
        }
    })
    .map_err(anyhow::Error::msg)
}

#[cfg(not(feature = "genicam"))]
fn serve_camera(
    _layer: std::sync::Arc<shaker_sim::emulator::BenchLayer>,
    address: &str,
) -> anyhow::Result<ServedCamera> {
    anyhow::bail!(
        "--camera {address}: the emulated GigE Vision camera needs a build with \
         `--features genicam` (Debian's libaravis-dev)"
    )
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
    let layer = match &args.layer {
        Some(scene_path) => {
            let scene = Scene::from_file(scene_path)
                .with_context(|| format!("--layer {}", scene_path.display()))?;
            let camera = CameraConfig {
                width_px: CAMERA_PX,
                height_px: CAMERA_PX,
                seed: args.seed ^ 0x00ca_3e7a,
                ..CameraConfig::default()
            };
            let l = set
                .start_layer(&scene, args.seed, camera)
                .with_context(|| format!("bead layer of {}", scene_path.display()))?;
            Some(std::sync::Arc::new(l))
        }
        None => None,
    };
    let camera_mm_per_px = layer
        .as_ref()
        .and_then(|l| l.mm_per_px(CAMERA_PX, CAMERA_PX));
    let filmed = Filmed {
        _camera: match (&args.camera, &layer) {
            (Some(address), Some(l)) => Some(serve_camera(l.clone(), address)?),
            _ => None,
        },
        layer,
    };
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
        layer: args.layer.as_ref().map(|p| p.display().to_string()),
        camera: args.camera.clone(),
        camera_mm_per_px: args.camera.as_ref().and(camera_mm_per_px),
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
        if let Some(l) = &paths.layer {
            println!("bead layer:                    {l}");
        }
        if let (Some(c), Some(s)) = (&paths.camera, paths.camera_mm_per_px) {
            println!(
                "GigE Vision camera:            {c} ({CAMERA_PX} × {CAMERA_PX} px, {s:.4} mm/px)"
            );
        }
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
            "status" => {
                let mut v = serde_json::to_value(set.status())?;
                if let (Some(l), serde_json::Value::Object(m)) = (&filmed.layer, &mut v) {
                    m.insert("layer".into(), serde_json::to_value(l.status())?);
                }
                println!("{v}");
            }
            _ => match set.command(line) {
                Ok(ack) => println!("{}", serde_json::json!({ "ok": ack })),
                Err(e) => println!("{}", serde_json::json!({ "error": e })),
            },
        }
    }
    drop(filmed);
    drop(set);
    let _ = std::fs::remove_dir(&dir);
    Ok(())
}
