//! The rigs scans and scripts run on, on the simulated backend.
//!
//! With `[backend] layer = "beads"` (the default) a run gets [`BeadRig`]: the simulated rig of
//! [`crate::rig::sim`] (its own control loop, quench snapshots, the bead layer driven by the
//! shaker's true plate motion) on the service's *guarded* simulated shaker, so every drive
//! command and accelerometer block passes through [`super::guard`] (control updates and raw
//! blocks recorded and published, the watchdog fed, Γ watched against the loop's setpoint, abort
//! and e-stop acted on within two updates). The layer is recorded as it moves: camera frames of
//! the simulated camera (`/camera/image`, foxglove.RawImage), the beads as 3-D spheres
//! (`/layer/scene`, foxglove.SceneUpdate, decimated) and every observation with the true gas
//! region (`/camera/phase`). With `layer = "synthetic"` a run gets the psychometric stand-in
//! behind the service's set-point law ([`ShakerRig`]): fast, known thresholds, no picture.

use std::sync::Arc;

use serde_json::{Value, json};
use shaker_drivers::Frame;
use shaker_protocols::rig::synthetic::PsychometricRig;
use shaker_protocols::rig::{Observation, Rig, RigError};
use shaker_protocols::steps::{Limits, Observable, PerturbKick, Quench, RampWatch};
use shaker_sim::camera::{CameraConfig, GasRegionSpec, SimCamera, Snapshot, true_gas_region};
use shaker_sim::layer::{Layer, Scene};
use shaker_sim::plate::HarmonicPlate;

use super::config::{BackendConfig, LayerKind, RecorderConfig};
use super::guard::GuardedShaker;
use super::job::{JobError, RunCtx, SimInstruments, SimMaker};
use super::scan_job::{ScanProtocol, ShakerRig};
use super::sink::{RecItem, Sink};
use super::types::Event;
use super::watchdog::Heartbeat;
use crate::control::{ControlOutput, LoopState};
use crate::rig::sim::{SimPlant, SimRig, SimRigConfig};

/// The guarded simulated shaker as the simulated rig's shaker: instrument calls through the
/// guard, the simulator's clock and true plate read beside it.
impl SimPlant for GuardedShaker<SimInstruments> {
    fn time_s(&self) -> f64 {
        self.with_inner(|s| s.time_s())
            .unwrap_or_else(|_| GuardedShaker::time_s(self))
    }
    fn advance(&mut self, dt_s: f64) {
        self.idle(dt_s, |s, dt| {
            s.advance(dt);
            s.time_s()
        });
    }
    fn set_block_len(&mut self, block_len: usize) {
        let _ = self.with_inner(|s| s.set_block_len(block_len));
    }
    fn true_plate(&self) -> HarmonicPlate {
        // A poisoned lock (a panic elsewhere) reads as a still plate; the guard refuses to drive.
        self.with_inner(|s| s.true_plate())
            .unwrap_or_else(|_| HarmonicPlate {
                freq_hz: 80.0,
                harmonics: Vec::new(),
            })
    }
    fn true_fundamental_g(&self) -> f64 {
        self.with_inner(|s| s.true_fundamental_g()).unwrap_or(0.0)
    }
    fn loop_updated(&mut self, out: &ControlOutput) {
        // As the set-point law does: the guard watches Γ against the ramping setpoint, not
        // during the loop check's small trial drive.
        let watched = if out.state == LoopState::LoopCheck || !out.output_on {
            0.0
        } else {
            out.setpoint_g
        };
        self.target().set_gamma_g(watched);
    }
    fn world_begin(&mut self) {
        self.heartbeat().world_begin();
    }
    fn world_end(&mut self) {
        self.heartbeat().world_end();
    }
}

/// The layer model a run's rigs use.
#[derive(Clone)]
enum LayerSource {
    Synthetic,
    Beads { scene: Arc<Scene>, snapshots: usize },
}

/// Makes the rigs of one run (one per scan frequency, one per script coverage).
#[derive(Clone)]
pub struct SimRigs {
    maker: SimMaker,
    limits: Limits,
    source: LayerSource,
    seed: u64,
    recorder: RecorderConfig,
    heartbeat: Arc<Heartbeat>,
}

/// A rig of the simulated backend.
pub enum BackendRig {
    Synthetic(Box<ShakerRig<PsychometricRig>>),
    Beads(Box<BeadRig>),
}

impl SimRigs {
    /// The run's rig maker; reads the scene (errors name the file and the field).
    pub fn new(ctx: &RunCtx) -> Result<Self, JobError> {
        let BackendConfig::Sim(sim) = &ctx.config.backend else {
            return Err(JobError::Failed(
                "this protocol runs on the simulated backend only".into(),
            ));
        };
        let source = match sim.layer {
            LayerKind::Synthetic => LayerSource::Synthetic,
            LayerKind::Beads => LayerSource::Beads {
                scene: Arc::new(sim.load_scene().map_err(JobError::Failed)?),
                snapshots: sim.snapshots,
            },
        };
        Ok(Self {
            maker: ctx.sim_maker(),
            limits: ScanProtocol::rig_limits(ctx.config.safety.max_gamma_g),
            source,
            seed: sim.seed ^ ctx.seed,
            recorder: ctx.config.recorder.clone(),
            heartbeat: ctx.heartbeat.clone(),
        })
    }

    pub fn maker(&self) -> &SimMaker {
        &self.maker
    }

    pub fn limits(&self) -> Limits {
        self.limits
    }

    /// A rig on a new guarded shaker. `salt` makes its seeds (a frequency's, a coverage's);
    /// `coverage` replaces the scene's.
    pub fn make(&self, salt: u64, coverage: Option<f64>) -> Result<BackendRig, RigError> {
        let sim_err = |e: JobError| RigError::Simulation(e.to_string());
        let seed = self.seed.wrapping_mul(1_000_003).wrapping_add(salt);
        let sh = self.maker.make().map_err(sim_err)?;
        match &self.source {
            LayerSource::Synthetic => Ok(BackendRig::Synthetic(Box::new(ShakerRig::new(
                sh,
                PsychometricRig::paper_like(seed),
                self.limits,
                self.maker.sink().clone(),
            )))),
            LayerSource::Beads { scene, snapshots } => {
                let mut scene = (**scene).clone();
                if let Some(c) = coverage {
                    scene.beads.coverage = c;
                    scene.beads.count = None;
                    scene
                        .validate("with the script's coverage")
                        .map_err(|e| RigError::Simulation(e.to_string()))?;
                }
                let control = crate::control::ControlConfig::default();
                let mut limits = self.limits;
                limits.max_accel_g = limits.max_accel_g.min(control.max_target_g);
                let cfg = SimRigConfig {
                    control,
                    limits,
                    snapshots: *snapshots,
                    ..SimRigConfig::default()
                };
                let mut rig = SimRig::with_plant(sh, move |s| Layer::new(&scene, s), cfg, seed)?;
                let mut rec = LayerRecorder::new(
                    self.maker.sink().clone(),
                    self.heartbeat.clone(),
                    &self.recorder,
                    seed,
                );
                rig.set_layer_hook(
                    rec.interval_s(),
                    Box::new(move |layer, t_s, replaced| rec.on_layer(layer, t_s, replaced)),
                );
                Ok(BackendRig::Beads(Box::new(BeadRig {
                    rig,
                    sink: self.maker.sink().clone(),
                    gas: GasRegionSpec::default(),
                })))
            }
        }
    }
}

/// The bead layer on the guarded simulated shaker (see the module docs).
pub struct BeadRig {
    rig: SimRig<Layer, GuardedShaker<SimInstruments>>,
    sink: Sink,
    gas: GasRegionSpec,
}

impl BeadRig {
    pub fn layer(&self) -> &Layer {
        self.rig.layer()
    }

    /// Maps the simulated rig's error: a stop by the guard is an abort with the guard's
    /// reason; the rig's own loop aborting (band, saturation, missing samples) is recorded as
    /// a safety action here, as the set-point law records it.
    fn fault(&mut self, e: RigError) -> RigError {
        if let Some(stop) = self.rig.plant().stopped() {
            return RigError::Aborted(stop.reason());
        }
        if let RigError::Interlock(reason) = &e {
            let sh = self.rig.plant_mut();
            sh.target().set_gamma_g(0.0);
            sh.publish_drive_state(0.0);
            let update = sh.updates();
            // The loop's own abort, or a drive the rig refused (limits): both switch off.
            let kind = if reason.starts_with("control loop aborted") {
                "loop_abort"
            } else {
                "interlock"
            };
            self.sink.event(Event::Safety {
                uid: Some(self.sink.uid().to_owned()),
                kind: kind.into(),
                reason: reason.clone(),
                update: Some(update),
            });
        }
        e
    }
}

impl Rig for BeadRig {
    fn limits(&self) -> Limits {
        self.rig.limits()
    }
    fn time_s(&self) -> f64 {
        self.rig.time_s()
    }
    fn commanded_accel_g(&self) -> f64 {
        self.rig.commanded_accel_g()
    }
    fn commanded_freq_hz(&self) -> f64 {
        self.rig.commanded_freq_hz()
    }
    fn set_drive(&mut self, freq_hz: f64, accel_g: f64) -> Result<(), RigError> {
        self.rig
            .set_drive(freq_hz, accel_g)
            .map_err(|e| self.fault(e))
    }
    fn advance(&mut self, dt_s: f64) -> Result<(), RigError> {
        self.rig.advance(dt_s).map_err(|e| self.fault(e))
    }
    fn perturb(&mut self, kick: &PerturbKick) -> Result<(), RigError> {
        self.sink.event(Event::Step {
            uid: self.sink.uid().to_owned(),
            step: format!(
                "kick at ({:.1}, {:.1}) cm, {:.2} m/s",
                kick.x_cm, kick.y_cm, kick.speed_m_per_s
            ),
            trial: None,
        });
        self.rig.perturb(kick).map_err(|e| self.fault(e))
    }
    fn observe(&mut self, what: Observable) -> Result<Observation, RigError> {
        let o = self.rig.observe(what).map_err(|e| self.fault(e))?;
        let layer = self.rig.layer();
        let moving: Vec<bool> = (0..layer.len()).map(|i| layer.is_moving(i)).collect();
        let truth = true_gas_region(
            &[Snapshot {
                positions_m: layer.positions_m(),
                moving: &moving,
            }],
            layer.bead_diameter_m(),
            layer.plate_radius_m(),
            &self.gas,
        );
        let mut value = serde_json::to_value(o).unwrap_or(Value::Null);
        if let Value::Object(m) = &mut value {
            m.insert(
                "true_gas".into(),
                serde_json::to_value(truth).unwrap_or(Value::Null),
            );
            m.insert("moving_beads".into(), json!(layer.moving_count()));
            m.insert("beads".into(), json!(layer.len()));
        }
        self.sink.record(RecItem::Phase { t_s: o.t_s, value });
        Ok(o)
    }
    fn ramp_step_s(&self) -> f64 {
        self.rig.ramp_step_s()
    }
    fn quench(&mut self, q: &Quench) -> Result<(), RigError> {
        self.rig.quench(q).map_err(|e| self.fault(e))
    }
}

/// Records the layer from the rig's hook: camera frames while the drive is on or beads move,
/// scene updates at most every `scene_every_s` and only when the layer changed.
struct LayerRecorder {
    sink: Sink,
    heartbeat: Arc<Heartbeat>,
    camera_cfg: Option<CameraConfig>,
    camera: Option<SimCamera>,
    frame_every_s: f64,
    next_frame_s: f64,
    scene_every_s: f64,
    next_scene_s: f64,
    /// The layer changed since the last scene update.
    scene_dirty: bool,
}

impl LayerRecorder {
    fn new(sink: Sink, heartbeat: Arc<Heartbeat>, cfg: &RecorderConfig, seed: u64) -> Self {
        let camera_cfg = (cfg.frame_rate_hz > 0.0).then(|| CameraConfig {
            width_px: cfg.frame_px,
            height_px: cfg.frame_px,
            frame_rate_hz: cfg.frame_rate_hz,
            seed,
            ..CameraConfig::default()
        });
        Self {
            sink,
            heartbeat,
            frame_every_s: camera_cfg
                .as_ref()
                .map_or(f64::INFINITY, |c| 1.0 / c.frame_rate_hz),
            camera_cfg,
            camera: None,
            next_frame_s: f64::NEG_INFINITY,
            scene_every_s: cfg.scene_every_s,
            next_scene_s: f64::NEG_INFINITY,
            scene_dirty: true,
        }
    }

    /// How often the hook must see the layer while no loop runs.
    fn interval_s(&self) -> f64 {
        self.frame_every_s.min(self.scene_every_s)
    }

    fn on_layer(&mut self, layer: &Layer, t_s: f64, replaced: bool) {
        let moving = layer.moving_count() > 0;
        if moving || replaced {
            self.scene_dirty = true;
        }
        let active = moving || replaced || self.heartbeat.drive_on();
        if active && t_s >= self.next_frame_s {
            if let Some(frame) = self.render(layer, t_s) {
                self.sink.record(RecItem::Frame(frame));
            }
            self.next_frame_s = t_s + self.frame_every_s;
        }
        if self.scene_dirty && t_s >= self.next_scene_s {
            self.sink.record(RecItem::Scene {
                t_s,
                bead_diameter_m: layer.bead_diameter_m(),
                positions_m: layer.positions_m().to_vec(),
                moving: (0..layer.len()).map(|i| layer.is_moving(i)).collect(),
            });
            self.next_scene_s = t_s + self.scene_every_s;
            // Moving beads keep it dirty, so the state they come to rest in is recorded too.
            self.scene_dirty = moving;
        }
    }

    fn render(&mut self, layer: &Layer, t_s: f64) -> Option<Frame> {
        if self.camera.is_none() {
            let cfg = self.camera_cfg.take()?;
            match SimCamera::new(cfg, layer.plate_radius_m()) {
                Ok(c) => self.camera = Some(c),
                Err(e) => {
                    // Checked with the config; a plate the camera cannot take records no frames.
                    tracing::error!("simulated camera: {e}; no camera frames in this run");
                    return None;
                }
            }
        }
        let cam = self.camera.as_mut()?;
        Some(cam.render(t_s, layer.positions_m(), layer.bead_diameter_m()))
    }
}

impl Rig for BackendRig {
    fn limits(&self) -> Limits {
        match self {
            BackendRig::Synthetic(r) => r.limits(),
            BackendRig::Beads(r) => r.limits(),
        }
    }
    fn time_s(&self) -> f64 {
        match self {
            BackendRig::Synthetic(r) => r.time_s(),
            BackendRig::Beads(r) => r.time_s(),
        }
    }
    fn commanded_accel_g(&self) -> f64 {
        match self {
            BackendRig::Synthetic(r) => r.commanded_accel_g(),
            BackendRig::Beads(r) => r.commanded_accel_g(),
        }
    }
    fn commanded_freq_hz(&self) -> f64 {
        match self {
            BackendRig::Synthetic(r) => r.commanded_freq_hz(),
            BackendRig::Beads(r) => r.commanded_freq_hz(),
        }
    }
    fn set_drive(&mut self, freq_hz: f64, accel_g: f64) -> Result<(), RigError> {
        match self {
            BackendRig::Synthetic(r) => r.set_drive(freq_hz, accel_g),
            BackendRig::Beads(r) => r.set_drive(freq_hz, accel_g),
        }
    }
    fn advance(&mut self, dt_s: f64) -> Result<(), RigError> {
        match self {
            BackendRig::Synthetic(r) => r.advance(dt_s),
            BackendRig::Beads(r) => r.advance(dt_s),
        }
    }
    fn perturb(&mut self, kick: &PerturbKick) -> Result<(), RigError> {
        match self {
            BackendRig::Synthetic(r) => r.perturb(kick),
            BackendRig::Beads(r) => r.perturb(kick),
        }
    }
    fn observe(&mut self, what: Observable) -> Result<Observation, RigError> {
        match self {
            BackendRig::Synthetic(r) => r.observe(what),
            BackendRig::Beads(r) => r.observe(what),
        }
    }
    fn ramp_step_s(&self) -> f64 {
        match self {
            BackendRig::Synthetic(r) => r.ramp_step_s(),
            BackendRig::Beads(r) => r.ramp_step_s(),
        }
    }
    fn drive_off(&mut self) -> Result<(), RigError> {
        match self {
            BackendRig::Synthetic(r) => r.drive_off(),
            BackendRig::Beads(r) => r.drive_off(),
        }
    }
    fn quench(&mut self, q: &Quench) -> Result<(), RigError> {
        match self {
            BackendRig::Synthetic(r) => r.quench(q),
            BackendRig::Beads(r) => r.quench(q),
        }
    }
    fn set_accel_from_below(
        &mut self,
        freq_hz: f64,
        accel_g: f64,
        rate_g_per_s: f64,
    ) -> Result<(), RigError> {
        match self {
            BackendRig::Synthetic(r) => r.set_accel_from_below(freq_hz, accel_g, rate_g_per_s),
            BackendRig::Beads(r) => r.set_accel_from_below(freq_hz, accel_g, rate_g_per_s),
        }
    }
    fn ramp(
        &mut self,
        freq_hz: f64,
        to_g: f64,
        rate_g_per_s: f64,
        watch: Option<&RampWatch>,
        what: Observable,
    ) -> Result<Option<f64>, RigError> {
        match self {
            BackendRig::Synthetic(r) => r.ramp(freq_hz, to_g, rate_g_per_s, watch, what),
            BackendRig::Beads(r) => r.ramp(freq_hz, to_g, rate_g_per_s, watch, what),
        }
    }
}
