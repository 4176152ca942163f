//! The simulated rig: control loop + simulated shaker + bead layer, in virtual time.
//!
//! Γ is set the way the lab sets it, through the set-point law the instrument rig holds Γ with
//! ([`SetpointLaw`]: start, ramp, hold, switch-off): the loop starts with its loop check and
//! ramps the setpoint up from below; after every control update (one demodulation window, ~50
//! ms) the layer is advanced to the shaker's clock and, when the true fundamental has moved by
//! more than [`PLATE_RESEND_REL`], handed the shaker's true plate motion (harmonics included).
//!
//! **The rig's clock is the time asked for, not the loop's.** The loop reads whole windows, so
//! its shaker ends an advance at the first window end at or after the asked time; the rig's
//! clock, the layer and the camera stop at the asked time itself (the shaker then runs ahead
//! by less than one window, and the next advance starts by letting the layer catch up on it).
//! A camera filming every 1/15 s gets its frames 1/15 s apart, not 0.1 s apart at the ends of
//! 50 ms windows. The layer takes the plate motion of an update when the update is made, at
//! most one window before its own clock reaches it (the motion changes by < 0.2 % per resend).
//! Switching off is abrupt: drive 0 V, output off.
//!
//! **A loop starts at [`SimRigConfig::loop_start_g`], not at the ramp's first step.** The loop
//! check drives at most half the loop's target over the top plausible gain, so a loop started
//! at a protocol ramp's first step (0.05 g) checks at a few mV, where the accelerometer noise
//! swamps the signal and the check refuses to drive. Requests below `loop_start_g` with no loop
//! running leave the output off (the plate stays below the request); the loop starts when the
//! request reaches `loop_start_g`, or at the request itself once it stops changing (an advance
//! with no new request since the last one).
//!
//! **The quench is the simulator's shortcut.** In the lab every trial begins with a real quench
//! (> 20 s at ≥ 2 g, off, free cooling). Here the first `snapshots` quenches at a frequency are
//! simulated in full on fresh layers (seeds differ), and every later quench restores a copy of
//! one of those quenched layers in turn (`Layer: Clone`); the rig's clock still advances by
//! the quench's duration, so reported rig time is lab time. Trials from one snapshot differ by
//! where the perturbation lands (jittered by up to [`SimRigConfig::perturb_jitter_beads`] bead
//! diameters, as a hand-made perturbation would be), by the shaker's noise, and by a random
//! idle of up to 1 s after the quench that shifts the drive phase the layer meets.
//!
//! **Or every quench from a pool** ([`SimRigConfig::pool_every_s`]): the rig keeps one gas at
//! the quench's Γ, made once from a warm-up (the quench's full duration at Γ) that the rigs of
//! a frequency share and reseeded with the rig's own seed; each quench runs that gas on for
//! `pool_every_s` and cools a copy of it. Every trial then starts from a quenched state of its
//! own — each one a faithful quench, more than `duration_s` at Γ, then off — at the cost of
//! `pool_every_s` of gas instead of a full quench (docs/physics.md, "Quench pool").
//!
//! **The shaker is any [`SimPlant`]**: the simulated shaker itself (the CLI's `shaker scan
//! --backend sim`), or the daemon's guarded simulated shaker, so that in the daemon every drive
//! command and accelerometer block of the rig's own loop passes through the service's safety
//! guard (control updates recorded, watchdog fed, abort and e-stop acted on). A [`LayerHook`]
//! sees the layer after every control update (and at least every [`SimRig::set_layer_hook`]
//! interval with the drive off): the daemon records camera frames and 3-D scenes from it.
//!
//! Files: this one holds the rig and its `Rig` implementation; [`config`] its settings,
//! [`plant`] and [`layer`] what it needs from a shaker and from a layer, [`quench`] the
//! simulated quench and its snapshots, [`camera`] the simulated camera, [`factory`] the rigs of
//! a scan (`shaker scan --backend sim`). The daemon's simulated backend builds on it:
//! [`guarded`] (the guarded simulated shaker as a plant), [`bead_rig`] and [`synthetic`] (the
//! rigs a run gets), [`layer_recording`] (frames and scenes into the recording) and
//! [`backend`] (which rig a run gets).

pub mod backend;
pub mod bead_rig;
pub mod camera;
pub mod config;
pub mod factory;
pub mod guarded;
pub mod layer;
pub mod layer_recording;
pub mod plant;
pub mod quench;
pub mod synthetic;
#[cfg(test)]
mod tests;

use std::collections::HashMap;
use std::f64::consts::TAU;
use std::sync::Arc;

use rand::{RngExt, SeedableRng, rngs::StdRng};
use shaker_control::LoopState;
use shaker_drivers::Frame;
use shaker_protocols::gas_detector::{PhaseConfig, PhaseDetector};
use shaker_protocols::rig::{Observation, Rig, RigError, TrueState};
use shaker_protocols::steps::{Limits, Observable, PerturbKick, Quench};
use shaker_sim::G;
use shaker_sim::camera::SimCamera;
use shaker_sim::plate::HarmonicPlate;
use shaker_sim::shaker::SimShaker;

use shaker_protocols::crystal::centres::{CentreConfig, CentreFinder};
use shaker_protocols::crystal::{
    CrystalConfig, CrystalObservation, crystal_from_frames, crystal_from_truth,
};
use shaker_protocols::front_velocity::CameraRig;

use self::config::SimRigConfig;
use self::layer::SimLayer;
use self::plant::SimPlant;
use crate::rig::limits::refuse_drive;
use crate::rig::setpoint::{LawError, SetpointLaw};

/// Resend the plate motion to the layer when the fundamental changed by more than this.
pub const PLATE_RESEND_REL: f64 = 2e-3;

/// Sees the layer and the rig time (s) after it moved; `replaced` after a quench swapped the
/// layer for another.
pub type LayerHook<L> = Box<dyn FnMut(&L, f64, bool) + Send>;

/// Counters of what the rig simulated (for benchmarks and logs).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SimRigStats {
    pub quenches_simulated: usize,
    /// Quenches copied from another rig of the same factory (see [`SimRigFactory`]).
    pub quenches_shared: usize,
    pub snapshot_restores: usize,
    /// Quenches branched off the rig's pool gas (see [`SimRigConfig::pool_every_s`]).
    pub pool_branches: usize,
    pub perturbations: usize,
}

pub(crate) type LayerMaker<L> = Arc<dyn Fn(u64) -> L + Send + Sync>;

/// (rig seed, quench's f/Γ/duration/settle as bits, index among that quench's snapshots).
pub(crate) type QuenchKey = (u64, [u64; 4], u64);
/// Quenched layers shared by the rigs of one factory: a simulated quench depends only on its
/// key, so two rigs at one frequency (a scan runs a_l and a_c on rigs of their own) simulate
/// each quench once. A slot's lock is held while its quench is simulated, so a second rig
/// asking for it waits for that copy instead of computing it again.
pub(crate) type QuenchCache<L> =
    Arc<std::sync::Mutex<HashMap<QuenchKey, Arc<std::sync::Mutex<Option<L>>>>>>;

/// The simulated rig (see the module docs).
pub struct SimRig<L: SimLayer, P: SimPlant = SimShaker> {
    cfg: SimRigConfig,
    seed: u64,
    shaker: P,
    /// Holds Γ on the shaker (the loop, from `cfg.control`).
    law: SetpointLaw,
    make_layer: LayerMaker<L>,
    /// Shared with the other rigs of the factory that made this one (None: a rig of its own).
    quench_cache: Option<QuenchCache<L>>,
    /// Quenched layers, keyed by the quench they came from.
    snapshots: Vec<(Quench, L)>,
    next_snapshot: usize,
    /// With a quench pool: the rig's gas at the quench's Γ that its quenches branch off.
    pool_gas: Option<(Quench, L)>,
    /// Seed of the layer whose warm-up the rigs of one frequency share (see [`quench`]).
    pub(crate) warm_seed: u64,
    layer: L,
    /// shaker time − layer time.
    offset_s: f64,
    /// The rig's clock (the time asked for): ≤ the shaker's, by less than one loop window.
    t_s: f64,
    rng: StdRng,
    freq_hz: f64,
    accel_g: f64,
    plate_g_sent: f64,
    /// A request with no loop running yet (below `loop_start_g`).
    deferred: bool,
    /// `set_drive` was called since the last `advance`.
    request_changed: bool,
    stats: SimRigStats,
    /// Made on the first frame asked for (a rig that films nothing renders nothing).
    camera: Option<SimCamera>,
    hook: Option<(f64, LayerHook<L>)>,
}

fn interlock(e: impl std::fmt::Display) -> RigError {
    RigError::Interlock(e.to_string())
}

/// The law's error as the rig's: an interlock (the drive is off) naming the loop's failure, or
/// its abort and reason.
fn law_error(e: LawError) -> RigError {
    match e {
        LawError::Loop(message) => RigError::Interlock(message),
        e @ LawError::Aborted(_) => interlock(e),
    }
}

fn fundamental_g(p: &HarmonicPlate) -> f64 {
    let w = TAU * p.freq_hz;
    p.harmonics
        .iter()
        .filter(|h| h.order == 1)
        .map(|h| h.amplitude_m.abs())
        .sum::<f64>()
        * w
        * w
        / G
}

/// The same motion on a clock running `offset_s` behind: z(t_L) = z_shaker(t_L + offset).
fn shifted(mut p: HarmonicPlate, offset_s: f64) -> HarmonicPlate {
    let w = TAU * p.freq_hz;
    for h in &mut p.harmonics {
        h.phase_rad = (h.phase_rad + h.order as f64 * w * offset_s).rem_euclid(TAU);
    }
    p
}

impl<L: SimLayer> SimRig<L> {
    /// A rig whose layers come from `make_layer(seed)`.
    pub fn new(
        make_layer: impl Fn(u64) -> L + Send + Sync + 'static,
        cfg: SimRigConfig,
        seed: u64,
    ) -> Result<Self, RigError> {
        Self::with_maker(Arc::new(make_layer), cfg, seed)
    }

    fn with_maker(
        make_layer: LayerMaker<L>,
        cfg: SimRigConfig,
        seed: u64,
    ) -> Result<Self, RigError> {
        let shaker = SimShaker::new(cfg.shaker.clone(), seed)
            .map_err(|e| RigError::Simulation(format!("shaker `{}`: {}", e.field, e.message)))?;
        SimRig::on_plant(shaker, make_layer, cfg, seed)
    }
}

impl<L: SimLayer, P: SimPlant> SimRig<L, P> {
    /// A rig on the given shaker (`cfg.shaker` is then unused), its layers from
    /// `make_layer(seed)`.
    pub fn with_plant(
        shaker: P,
        make_layer: impl Fn(u64) -> L + Send + Sync + 'static,
        cfg: SimRigConfig,
        seed: u64,
    ) -> Result<Self, RigError> {
        Self::on_plant(shaker, Arc::new(make_layer), cfg, seed)
    }

    fn on_plant(
        mut shaker: P,
        make_layer: LayerMaker<L>,
        cfg: SimRigConfig,
        seed: u64,
    ) -> Result<Self, RigError> {
        let mut law = SetpointLaw::for_protocols(cfg.control.clone(), &cfg.limits);
        law.switch_off(&mut shaker).map_err(law_error)?;
        let layer = make_layer(seed);
        let offset_s = shaker.time_s() - layer.time_s();
        let t_s = shaker.time_s();
        Ok(Self {
            rng: StdRng::seed_from_u64(seed ^ 0x5eed_0f7a_1a15),
            cfg,
            seed,
            shaker,
            law,
            make_layer,
            quench_cache: None,
            snapshots: Vec::new(),
            next_snapshot: 0,
            pool_gas: None,
            warm_seed: seed,
            layer,
            offset_s,
            t_s,
            freq_hz: 80.0,
            accel_g: 0.0,
            plate_g_sent: 0.0,
            deferred: false,
            request_changed: false,
            stats: SimRigStats::default(),
            camera: None,
            hook: None,
        })
    }

    /// Calls `hook` after every control update, and every `every_s` of rig time while no loop
    /// runs (the layer is then advanced in pieces of at most `every_s`).
    pub fn set_layer_hook(&mut self, every_s: f64, hook: LayerHook<L>) {
        let every_s = if every_s.is_finite() && every_s > 0.0 {
            every_s
        } else {
            1.0
        };
        self.hook = Some((every_s, hook));
    }

    /// The shaker the rig drives.
    pub fn plant(&self) -> &P {
        &self.shaker
    }

    pub fn plant_mut(&mut self) -> &mut P {
        &mut self.shaker
    }

    pub fn stats(&self) -> SimRigStats {
        self.stats
    }

    /// The layer as it is now (for observables beyond the moving fraction).
    pub fn layer(&self) -> &L {
        &self.layer
    }

    /// The shaker's true fundamental now, g.
    pub fn true_fundamental_g(&self) -> f64 {
        self.shaker.true_fundamental_g()
    }

    /// The loop's state (None: no loop, the drive off).
    pub fn loop_state(&self) -> Option<LoopState> {
        self.law.state()
    }

    /// The law switches the drive off; the layer's plate stops.
    fn switch_off(&mut self) -> Result<(), RigError> {
        self.law.switch_off(&mut self.shaker).map_err(law_error)?;
        self.layer.set_drive(self.freq_hz, 0.0);
        self.plate_g_sent = 0.0;
        self.accel_g = 0.0;
        self.deferred = false;
        Ok(())
    }

    /// Starts a new loop through the law (loop check first) at the commanded frequency and
    /// `accel_g`, on the shaker's clock.
    fn start_loop(&mut self, accel_g: f64) -> Result<(), RigError> {
        let t = self.shaker.time_s();
        self.law
            .set_target_at(&mut self.shaker, self.freq_hz, accel_g, t)
            .map_err(law_error)?;
        // The simulated shaker's blocks are the loop's windows (starting reads no block yet).
        if let Some(n) = self.law.window_len(self.shaker.sample_rate_hz()) {
            self.shaker.set_block_len(n);
        }
        self.deferred = false;
        Ok(())
    }
}

impl<L: SimLayer, P: SimPlant> Drop for SimRig<L, P> {
    fn drop(&mut self) {
        // Drive → 0 whatever happens to the rig.
        let _ = self.law.switch_off(&mut self.shaker);
    }
}

impl<L: SimLayer, P: SimPlant> SimRig<L, P> {
    /// The phase detector's observation and the crystal (as `observe_crystal` through the
    /// camera gives it) from the same two frames: what the daemon records on `/camera/phase`
    /// when a protocol watches the layer through the camera.
    pub fn observe_phase_and_crystal(
        &mut self,
    ) -> Result<(Observation, CrystalObservation), RigError> {
        let (a, b) = self.film_pair()?;
        Ok((self.phase_of(&a, &b)?, self.crystal_of(&a, &b)?))
    }

    /// Two frames one frame interval apart, as the lab's detector sees the layer.
    fn film_pair(&mut self) -> Result<(Frame, Frame), RigError> {
        let a = self.capture_frame()?;
        self.advance(1.0 / self.frame_rate_hz())?;
        let b = self.capture_frame()?;
        Ok((a, b))
    }

    /// The phase detector on a frame pair.
    fn phase_of(&self, a: &Frame, b: &Frame) -> Result<Observation, RigError> {
        let r_mm = self.plate_radius_mm();
        let det = PhaseDetector::new(PhaseConfig {
            plate_radius_mm: Some(r_mm),
            frame_size_px: Some([self.cfg.camera.width_px, self.cfg.camera.height_px]),
            ..PhaseConfig::default()
        })
        .map_err(|e| RigError::Simulation(e.to_string()))?;
        let g = det
            .detect(a, b)
            .map_err(|e| RigError::Simulation(e.to_string()))?;
        let plate_cm2 = std::f64::consts::PI * (r_mm / 10.0).powi(2);
        Ok(Observation {
            t_s: b.t_s,
            // The share of beads that moved (what the truth counts), and the gas region's
            // share of the plate (what "turned to gas" means).
            moving_fraction: g.moving_fraction,
            gas_area_cm2: Some(g.area_cm2),
            all_asleep: g.area_cm2 == 0.0,
            // A camera cannot know that nothing will start by itself.
            settled: false,
            gas_cover_fraction: Some((g.area_cm2 / plate_cm2).min(1.0)),
            // The simulator's knowledge at the later frame, recorded beside.
            truth: Some(self.true_state()),
        })
    }

    /// The crystal in a frame pair: bead centres found in both, at rest = found again within
    /// `rest_d` diameters, ψ6 and regions of the later frame's centres.
    fn crystal_of(&self, a: &Frame, b: &Frame) -> Result<CrystalObservation, RigError> {
        let cfg = CrystalConfig::default();
        let finder = CentreFinder::new(CentreConfig {
            bead_diameter_mm: self.layer.bead_diameter_m() * 1e3,
            plate_radius_mm: Some(self.plate_radius_mm()),
            ..CentreConfig::default()
        })
        .map_err(|e| RigError::Simulation(e.to_string()))?;
        let (sum, _) = crystal_from_frames(&finder, a, b, &cfg)
            .map_err(|e| RigError::Simulation(e.to_string()))?;
        Ok(CrystalObservation::from_summary(b.t_s, &sum))
    }

    /// The simulator's own reading of the layer now: its awake flags.
    fn true_state(&self) -> TrueState {
        let n = self.layer.len().max(1);
        let m = self.layer.moving_count();
        TrueState {
            moving_fraction: m as f64 / n as f64,
            all_asleep: m == 0,
            // Without drive there are no spontaneous kicks: nothing can wake it.
            settled: m == 0 && !self.law.has_loop(),
        }
    }
}

impl<L: SimLayer, P: SimPlant> Rig for SimRig<L, P> {
    fn limits(&self) -> Limits {
        self.cfg.limits
    }

    fn time_s(&self) -> f64 {
        self.t_s
    }

    fn commanded_accel_g(&self) -> f64 {
        self.accel_g
    }

    fn commanded_freq_hz(&self) -> f64 {
        self.freq_hz
    }

    fn set_drive(&mut self, freq_hz: f64, accel_g: f64) -> Result<(), RigError> {
        if let Err(refused) = refuse_drive(&self.cfg.limits, freq_hz, accel_g) {
            self.switch_off()?;
            return Err(refused);
        }
        if accel_g == 0.0 {
            self.freq_hz = freq_hz;
            return self.switch_off();
        }
        let same = (freq_hz - self.freq_hz).abs() < 1e-9;
        if same && self.law.running() {
            // The running loop ramps its setpoint to the new target.
            let t = self.shaker.time_s();
            self.law
                .set_target_at(&mut self.shaker, freq_hz, accel_g, t)
                .map_err(law_error)?;
        } else if same && self.deferred && accel_g < self.cfg.loop_start_g {
            // Still below the start level: the output stays off.
        } else {
            self.switch_off()?;
            self.freq_hz = freq_hz;
            if accel_g < self.cfg.loop_start_g {
                self.deferred = true;
            } else {
                self.start_loop(accel_g)?;
            }
        }
        self.accel_g = accel_g;
        self.request_changed = true;
        Ok(())
    }

    fn advance(&mut self, dt_s: f64) -> Result<(), RigError> {
        if dt_s.is_nan() || dt_s <= 0.0 {
            return Ok(());
        }
        if self.deferred && !self.request_changed {
            // The request stopped changing below the start level: start the loop there.
            self.start_loop(self.accel_g)?;
        }
        self.request_changed = false;
        let until = self.t_s + dt_s;
        if !self.law.has_loop() {
            // Drive off: in one piece, or in pieces of the hook's interval (the shaker may be
            // ahead of the rig's clock by the rest of a window: it idles only past that).
            let piece = self.hook.as_ref().map_or(dt_s, |(every, _)| *every);
            let mut left = dt_s;
            while left > 1e-12 {
                let step = left.min(piece);
                left -= step;
                let t = (self.t_s + step).min(until);
                let behind = t - self.shaker.time_s();
                if behind > 0.0 {
                    self.shaker.advance(behind);
                }
                self.t_s = t;
                let dt = t - self.offset_s - self.layer.time_s();
                self.shaker.world_begin();
                self.layer.advance(dt);
                self.shaker.world_end();
                if let Some(f) = self.layer.fault() {
                    let _ = self.switch_off();
                    return Err(RigError::Simulation(f));
                }
                if let Some((_, h)) = self.hook.as_mut() {
                    h(&self.layer, t, false);
                }
            }
            return Ok(());
        }
        let layer = &mut self.layer;
        let offset = self.offset_s;
        let sent = &mut self.plate_g_sent;
        let hook = &mut self.hook;
        // The layer catches up to `t` (never past the asked time) on the plate it was given.
        let catch_up = |layer: &mut L, sim: &mut P, t: f64| {
            let dt = t.min(until) - offset - layer.time_s();
            if dt > 0.0 {
                sim.world_begin();
                layer.advance(dt);
                sim.world_end();
            }
        };
        let res = if self.shaker.time_s() < until - 1e-9 {
            self.law.run_until(&mut self.shaker, until, |_out, sim| {
                // The layer catches up on the plate it was given, then takes the new one.
                let t = sim.time_s();
                catch_up(layer, sim, t);
                if let Some((_, h)) = hook.as_mut() {
                    h(layer, t.min(until), false);
                }
                let plate = sim.true_plate();
                let g = fundamental_g(&plate);
                if (g - *sent).abs() > PLATE_RESEND_REL * g.max(0.05) {
                    layer.set_plate_motion(shifted(plate, offset));
                    *sent = g;
                }
            })
        } else {
            // The shaker is already past the asked time (the last window ran ahead).
            catch_up(layer, &mut self.shaker, until);
            self.law.aborted()
        };
        self.t_s = until;
        if let Some(f) = self.layer.fault() {
            let _ = self.switch_off();
            return Err(RigError::Simulation(f));
        }
        if let Err(e) = res {
            let _ = self.switch_off();
            return Err(law_error(e));
        }
        Ok(())
    }

    /// One control window at a time until the loop holds the target (see the trait).
    fn hold_until_at_target(&mut self, max_s: f64) -> Result<(), RigError> {
        if self.accel_g <= 0.0 {
            return Ok(());
        }
        let t0 = self.time_s();
        while self.loop_state() != Some(LoopState::Holding) {
            if self.time_s() - t0 > max_s {
                let measured = self
                    .law
                    .status()
                    .map_or(0.0, |o| o.measured_g.unwrap_or(0.0));
                self.switch_off()?;
                return Err(interlock(format!(
                    "the loop did not hold {:.4} g within {max_s} s of the approach (last reading \
                     {measured:.4} g); drive switched off",
                    self.accel_g
                )));
            }
            self.advance(self.cfg.control.min_window_s)?;
        }
        tracing::debug!(
            target_g = self.accel_g,
            waited_s = self.time_s() - t0,
            "the loop holds the target"
        );
        Ok(())
    }

    fn perturb(&mut self, kick: &PerturbKick) -> Result<(), RigError> {
        let r_cm = self.cfg.perturb_jitter_beads * self.layer.bead_diameter_m() * 100.0;
        let (rho, phi) = (
            r_cm * self.rng.random::<f64>().sqrt(),
            self.rng.random_range(0.0..TAU),
        );
        self.layer.perturb_near(
            kick.x_cm + rho * phi.cos(),
            kick.y_cm + rho * phi.sin(),
            kick.speed_m_per_s,
        );
        self.stats.perturbations += 1;
        Ok(())
    }

    fn observe(&mut self, what: Observable) -> Result<Observation, RigError> {
        match what {
            Observable::GroundTruth => {
                let t = self.true_state();
                Ok(Observation {
                    t_s: self.t_s,
                    moving_fraction: t.moving_fraction,
                    gas_area_cm2: None,
                    all_asleep: t.all_asleep,
                    settled: t.settled,
                    gas_cover_fraction: None,
                    truth: None,
                })
            }
            Observable::PhaseDetector => {
                let (a, b) = self.film_pair()?;
                self.phase_of(&a, &b)
            }
        }
    }

    fn observe_crystal(&mut self, what: Observable) -> Result<CrystalObservation, RigError> {
        match what {
            Observable::GroundTruth => {
                // Two looks one frame interval apart: at rest = moved < rest_d diameters.
                let cfg = CrystalConfig::default();
                let d = self.layer.bead_diameter_m();
                let before = self.layer.positions_m().to_vec();
                self.advance(1.0 / self.frame_rate_hz())?;
                let (sum, _) = crystal_from_truth(&before, self.layer.positions_m(), d, &cfg);
                Ok(CrystalObservation::from_summary(self.t_s, &sum))
            }
            Observable::PhaseDetector => {
                let (a, b) = self.film_pair()?;
                self.crystal_of(&a, &b)
            }
        }
    }

    fn quench(&mut self, q: &Quench) -> Result<(), RigError> {
        self.freq_hz = q.freq_hz;
        self.switch_off()?;
        let layer = self.quenched_layer(q);
        self.layer = layer;
        // Lab time passes as for a real quench (drive off meanwhile: the shaker idles).
        self.shaker.advance(q.duration_s + 5.0);
        self.t_s = self.shaker.time_s();
        self.offset_s = self.t_s - self.layer.time_s();
        if let Some((_, h)) = self.hook.as_mut() {
            h(&self.layer, self.t_s, true);
        }
        let idle = self.rng.random_range(0.0..1.0);
        self.advance(idle)
    }
}
