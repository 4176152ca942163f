//! The bead layer on the emulated bench, and the frames a camera takes of it.
//!
//! [`BenchLayer`] puts a bead layer (a [`Scene`], simulated by [`Layer`]) on the emulated
//! plate. The plant's true plate motion — what the generator's drive makes, the waveform whose
//! fundamental the SR830 reads back through the accelerometer — shakes it, and every perturber
//! kick reaches it, each at the plant time the bench logged for it ([`Bench::log_plate`], to the
//! plant's 1 ms step; kicks at the time the perturber took them). The layer keeps the
//! instruments' clock: its time is the plant's, seconds since the bench started, the
//! accelerometer's clock.
//!
//! The layer runs on a thread of its own, in step with the wall clock: it advances in pieces of
//! at most [`PIECE_S`] towards the plant's time and publishes the bead positions after each; it
//! idles while it is caught up. A layer that cannot keep up with the wall clock lags (the status
//! says by how much, and what it cost: [`LayerStatus::cpu_per_layer_s`] is the real-time factor
//! of the engine on this machine); the drive and the kicks still reach it at the right times.
//!
//! [`BenchLayer::render`] paints a Mono8 frame of the latest positions with the simulated rig's
//! camera ([`SimCamera`]: the plate centred, fitted into the image with its margin, four side
//! lights, optics blur and seeded sensor noise) and returns the plant time it shows, the frame's
//! timestamp. A frame asked for while the layer lags waits up to [`MAX_FRAME_WAIT`] for it; a
//! frame then still behind shows the layer where it is, and its timestamp says when that was.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use super::bench::{Bench, KickRecord, fundamental_g};
use crate::camera::{CameraConfig, SimCamera};
use crate::layer::{Layer, Scene};
use crate::plate::HarmonicPlate;

/// Longest piece of layer time between two publications of the positions, s.
pub const PIECE_S: f64 = 0.02;
/// How long a frame waits for a lagging layer.
pub const MAX_FRAME_WAIT: Duration = Duration::from_millis(300);
/// A frame waits for the layer only when it is more than this behind the plant, s.
const FRAME_LAG_OK_S: f64 = 0.02;
/// How often a caught-up layer looks at the bench again.
const IDLE_POLL: Duration = Duration::from_millis(10);

/// What the layer thread publishes.
#[derive(Debug, Clone, Default)]
struct View {
    t_s: f64,
    positions: Vec<[f64; 3]>,
    moving: usize,
    plant_s: f64,
    kicks: usize,
    plate_changes: usize,
    fault: Option<String>,
    cpu_s: f64,
    advanced_s: f64,
    plate_g: f64,
}

struct Shared {
    view: Mutex<View>,
    fresh: Condvar,
}

/// Where the layer stands (`layer` in the status of `shaker sim instruments`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LayerStatus {
    /// The layer's time (plant time it has reached), s.
    pub time_s: f64,
    /// The plant's time when the layer last looked, minus the layer's, s.
    pub lag_s: f64,
    pub beads: usize,
    /// Beads not asleep.
    pub moving: usize,
    /// Perturber kicks and plate-motion changes the layer took.
    pub kicks: usize,
    pub plate_changes: usize,
    /// Peak acceleration of the fundamental of the plate motion the layer has now, g.
    pub plate_g: f64,
    /// Frames rendered.
    pub frames: u64,
    /// Compute time per second of layer time since the start (the engine's real-time factor:
    /// above 1 it cannot keep up).
    pub cpu_per_layer_s: f64,
    /// Why the layer stopped (an engine stall), if it did.
    pub fault: Option<String>,
}

struct Cam {
    cam: Option<SimCamera>,
    frames: u64,
}

/// A bead layer on the emulated bench's plate, on a thread of its own (see the module docs).
pub struct BenchLayer {
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    camera_cfg: CameraConfig,
    plate_radius_m: f64,
    bead_diameter_m: f64,
    beads: usize,
    cam: Mutex<Cam>,
    epoch: Instant,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

enum Event {
    Plate(HarmonicPlate),
    Kick(KickRecord),
}

impl BenchLayer {
    /// Puts the scene's layer (placed at rest, seed `seed`) on the bench's plate and starts it.
    /// `camera` sets the frames' look (its size is the frame's; its noise seed is used as is).
    pub fn start(
        bench: Arc<Mutex<Bench>>,
        scene: &Scene,
        seed: u64,
        camera: CameraConfig,
    ) -> std::io::Result<Self> {
        let layer = Layer::new(scene, seed);
        let plate_radius_m = layer.plate_radius_m();
        let bead_diameter_m = layer.bead_diameter_m();
        let beads = layer.len();
        // The camera settings must work before anything runs.
        SimCamera::new(camera.clone(), plate_radius_m)
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e.to_string()))?;
        let (kicks_before, epoch) = {
            let mut b = lock(&bench);
            b.sync();
            b.log_plate(true);
            (b.kicks.len(), b.epoch())
        };
        let shared = Arc::new(Shared {
            view: Mutex::new(View {
                positions: layer.positions_m().to_vec(),
                ..View::default()
            }),
            fresh: Condvar::new(),
        });
        let stop = Arc::new(AtomicBool::new(false));
        let (sh, st) = (shared.clone(), stop.clone());
        let thread = thread::Builder::new()
            .name("emulator-layer".into())
            .spawn(move || run(bench, layer, kicks_before, sh, st))?;
        Ok(Self {
            shared,
            stop,
            thread: Some(thread),
            camera_cfg: camera,
            plate_radius_m,
            bead_diameter_m,
            beads,
            cam: Mutex::new(Cam {
                cam: None,
                frames: 0,
            }),
            epoch,
        })
    }

    pub fn plate_radius_m(&self) -> f64 {
        self.plate_radius_m
    }

    /// The frames' scale, mm per pixel, for a `width` × `height` image.
    pub fn mm_per_px(&self, width: u32, height: u32) -> Option<f64> {
        let cfg = CameraConfig {
            width_px: width,
            height_px: height,
            ..self.camera_cfg.clone()
        };
        SimCamera::new(cfg, self.plate_radius_m)
            .ok()
            .map(|c| c.mm_per_px())
    }

    pub fn status(&self) -> LayerStatus {
        let v = lock(&self.shared.view);
        LayerStatus {
            time_s: v.t_s,
            lag_s: (v.plant_s - v.t_s).max(0.0),
            beads: self.beads,
            moving: v.moving,
            kicks: v.kicks,
            plate_changes: v.plate_changes,
            plate_g: v.plate_g,
            frames: lock(&self.cam).frames,
            cpu_per_layer_s: if v.advanced_s > 0.0 {
                v.cpu_s / v.advanced_s
            } else {
                0.0
            },
            fault: v.fault.clone(),
        }
    }

    /// The instruments' clock now (plant time the wall clock has reached), s.
    pub fn clock_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// Paints a `width` × `height` Mono8 frame of the layer as it is now into `pixels` and
    /// returns the plant time it shows (None if `pixels` is not `width × height` or the size
    /// cannot be rendered). A layer behind the clock is waited for (at most
    /// [`MAX_FRAME_WAIT`]).
    pub fn render(&self, pixels: &mut [u8], width: u32, height: u32) -> Option<f64> {
        if pixels.len() != width as usize * height as usize {
            return None;
        }
        let now_s = self.clock_s();
        let (t_s, positions) = {
            let mut v = lock(&self.shared.view);
            let until = Instant::now() + MAX_FRAME_WAIT;
            while v.t_s < now_s - FRAME_LAG_OK_S && v.fault.is_none() {
                let left = until.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    break;
                }
                v = self
                    .shared
                    .fresh
                    .wait_timeout(v, left)
                    .map(|(g, _)| g)
                    .unwrap_or_else(|e| e.into_inner().0);
            }
            (v.t_s, v.positions.clone())
        };
        let mut c = lock(&self.cam);
        let size_ok = c
            .cam
            .as_ref()
            .is_some_and(|k| k.config().width_px == width && k.config().height_px == height);
        if !size_ok {
            let cfg = CameraConfig {
                width_px: width,
                height_px: height,
                ..self.camera_cfg.clone()
            };
            c.cam = SimCamera::new(cfg, self.plate_radius_m).ok();
        }
        let d = self.bead_diameter_m();
        let frame = c.cam.as_mut()?.render(t_s, &positions, d);
        pixels.copy_from_slice(&frame.pixels);
        c.frames += 1;
        Some(t_s)
    }

    pub fn bead_diameter_m(&self) -> f64 {
        self.bead_diameter_m
    }
}

impl Drop for BenchLayer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The layer thread: takes the bench's plate motions and kicks, advances the layer towards the
/// plant's time in pieces, publishes.
fn run(
    bench: Arc<Mutex<Bench>>,
    mut layer: Layer,
    mut kicks_seen: usize,
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
) {
    let mut queue: VecDeque<(f64, Event)> = VecDeque::new();
    let (mut kicks, mut plate_changes) = (0usize, 0usize);
    let mut plate_g = 0.0;
    let (mut cpu_s, mut advanced_s) = (0.0f64, 0.0f64);
    while !stop.load(Ordering::Relaxed) {
        let plant_s = {
            let mut b = lock(&bench);
            b.sync();
            let mut batch: Vec<(f64, Event)> = b
                .take_plate_log()
                .into_iter()
                .map(|(t, p)| (t, Event::Plate(p)))
                .collect();
            batch.extend(
                b.kicks[kicks_seen.min(b.kicks.len())..]
                    .iter()
                    .map(|k| (k.t_s, Event::Kick(*k))),
            );
            kicks_seen = b.kicks.len();
            batch.sort_by(|a, b| a.0.total_cmp(&b.0));
            queue.extend(batch);
            b.plant_time_s()
        };
        if layer.stall().is_some() {
            thread::sleep(IDLE_POLL);
            continue;
        }
        let end = plant_s.min(layer.time_s() + PIECE_S);
        let t0 = Instant::now();
        let layer_t0 = layer.time_s();
        while queue.front().is_some_and(|(t, _)| *t <= end) {
            let Some((t, e)) = queue.pop_front() else {
                break;
            };
            if t > layer.time_s() {
                layer.advance(t - layer.time_s());
            }
            match e {
                Event::Plate(p) => {
                    plate_g = fundamental_g(&p);
                    layer.set_plate_motion(p);
                    plate_changes += 1;
                }
                Event::Kick(k) => {
                    let _ = layer.perturb_near(k.x_cm, k.y_cm, k.speed_m_per_s);
                    kicks += 1;
                }
            }
        }
        if end > layer.time_s() {
            layer.advance(end - layer.time_s());
        }
        cpu_s += t0.elapsed().as_secs_f64();
        advanced_s += layer.time_s() - layer_t0;
        {
            let mut v = lock(&shared.view);
            v.t_s = layer.time_s();
            v.positions.clear();
            v.positions.extend_from_slice(layer.positions_m());
            v.moving = layer.moving_count();
            v.plant_s = plant_s;
            v.kicks = kicks;
            v.plate_changes = plate_changes;
            v.plate_g = plate_g;
            v.fault = layer.stall().map(|e| e.to_string());
            v.cpu_s = cpu_s;
            v.advanced_s = advanced_s;
        }
        shared.fresh.notify_all();
        if layer.time_s() >= plant_s - 1e-6 {
            thread::sleep(IDLE_POLL);
        }
    }
}
