//! The instrument rig: the daemon's backend on real instruments over serial ports.
//!
//! The instruments (SR830 lock-in, function generator or the SR830's sine as the drive, serial
//! perturber) are joined into one drive source, accelerometer and perturber in
//! [`crate::rig::instruments`], which also switches the drive off on any failed command.
//!
//! [`SerialRig`] implements the protocols' `Rig` (set Γ, advance, quench, perturb), holding Γ
//! with the control crate's loop on the lock-in's readings (the same law as the simulated rig,
//! [`crate::rig::setpoint`]); the daemon runs `[steps]` and `[hold]` protocols on it
//! ([`crate::jobs`]). The settings are [`crate::service::serial_config`]'s.
//!
//! With `[backend.camera]` the rig also films the plate ([`crate::rig::lab_camera`]): frames are
//! stamped on the instruments' clock (the accelerometer blocks' zero), recorded on
//! `/camera/image`, and judged by the phase detector, so scans run on the instruments as on the
//! simulator; a camera that is lost or delivers no usable frame switches the drive off and ends
//! the trial with the reason.

use std::time::{Duration, Instant};

use serde_json::Value;
use shaker_control::ControlConfig;
use shaker_drivers::Frame;
use shaker_drivers::{Error as _, ErrorKind, PerturbKick};
use shaker_protocols::front_velocity::CameraRig;
use shaker_protocols::rig::{AT_TARGET_MAX_S, Observation, Rig, RigError};
use shaker_protocols::steps::{Limits, Observable, Quench};

use crate::rig::errors::instrument_error;
use crate::rig::instruments::{LabInstruments, SerialInstruments};
use crate::rig::lab_camera::{LabCamera, camera_fault, phase_observation};
use crate::rig::limits::{daemon_limits, refuse_drive};
use crate::rig::setpoint::{LawError, SetpointLaw};
use crate::service::guard::{GuardedShaker, Stop};
use crate::service::serial_config::SerialBackendConfig;
use crate::service::sink::{RecItem, Sink};

/// The loop's settings on the instruments: the config's `[backend.control]`, with one update
/// per lock-in reading (the update interval is the loop's window).
pub fn loop_settings(cfg: &SerialBackendConfig) -> ControlConfig {
    ControlConfig {
        min_window_s: cfg.update_interval_s,
        ..cfg.control.clone()
    }
}

/// One control update at a set point, as the lock-in measured it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoldSample {
    pub target_g: f64,
    pub measured_g: f64,
    /// The loop was in [`shaker_control::LoopState::Holding`] (setpoint at the target, amplitude
    /// inside the settle band) through this update's window, before and after it: the reading
    /// was taken while holding, not while checking the loop, ramping or settling (the reading
    /// that brings the loop into the band belongs to its approach).
    pub holding: bool,
}

/// The protocols' `Rig` on the guarded instruments. Γ is held by the control crate's loop
/// through [`SetpointLaw`], fed the lock-in's demodulated readings
/// (`ControlLoop::update_demodulated`): the same limits, ramps, bands, loop check and abort rules
/// as on the simulator. A reading that needed a retry is not fed to the loop (it may predate the
/// last drive change): the drive is held for that update.
pub struct SerialRig<I: LabInstruments = SerialInstruments> {
    sh: GuardedShaker<I>,
    law: SetpointLaw,
    update_interval_s: f64,
    limits: Limits,
    freq_hz: f64,
    target_g: f64,
    started: Instant,
    /// Every update with a target, with the loop's state after it.
    pub holds: Vec<HoldSample>,
    pub kicks: u32,
    /// The camera filming the plate, if `[backend.camera]` is configured.
    camera: Option<RigCamera>,
}

/// The rig's camera, where its frames are recorded, and its clock's offset from the rig's.
struct RigCamera {
    cam: LabCamera,
    sink: Sink,
    /// Rig time = instruments' time − this (the rig starts after the instruments are opened).
    offset_s: f64,
}

impl<I: LabInstruments> SerialRig<I> {
    /// A rig on `sh` with the loop's settings `control` (see [`loop_settings`]), Γ capped at
    /// `max_g`.
    pub fn new(
        sh: GuardedShaker<I>,
        control: ControlConfig,
        update_interval_s: f64,
        max_g: f64,
    ) -> Self {
        let limits = daemon_limits(max_g);
        Self {
            sh,
            law: SetpointLaw::for_protocols(control, &limits),
            update_interval_s,
            limits,
            freq_hz: 0.0,
            target_g: 0.0,
            started: Instant::now(),
            holds: Vec::new(),
            kicks: 0,
            camera: None,
        }
    }

    /// Whether the rig films the plate.
    pub fn has_camera(&self) -> bool {
        self.camera.is_some()
    }

    /// Frames the camera delivered to this rig and frames it missed.
    pub fn camera_frames(&self) -> Option<(u64, u64)> {
        self.camera.as_ref().map(|c| (c.cam.frames, c.cam.missed))
    }

    /// The next frame that is no older than one frame interval (older ones, queued while nobody
    /// looked, are dropped), recorded on `/camera/image`. Any camera failure switches the drive
    /// off first and says so. The frame keeps the instruments' clock.
    fn fresh_frame(&mut self) -> Result<Frame, RigError> {
        let now_s = self.time_s();
        let rig_zero = self.started;
        let Some(rc) = self.camera.as_mut() else {
            return Err(RigError::Unsupported {
                what: "observing the layer without [backend.camera]",
            });
        };
        let interval_s = 1.0 / rc.cam.frame_rate_hz();
        let oldest_s = now_s + rc.offset_s - interval_s;
        // Aravis queues at most its buffers (4 by default): a few stale frames, at once, then a
        // fresh one. Stale frames still coming after two frame intervals are not a queue but a
        // camera whose pictures lag the instruments' clock: refused then, so that a look never
        // holds the control task for long.
        let started = Instant::now();
        let mut result = Err(None);
        let mut newest_age_s = f64::NAN;
        for _ in 0..16 {
            match rc.cam.capture() {
                Ok(f) if f.t_s < oldest_s => {
                    newest_age_s = rig_zero.elapsed().as_secs_f64() + rc.offset_s - f.t_s;
                    if started.elapsed().as_secs_f64() > 2.0 * interval_s {
                        break;
                    }
                }
                Ok(f) => {
                    rc.sink.record(RecItem::Frame(f.clone()));
                    result = Ok(f);
                    break;
                }
                Err(e) => {
                    result = Err(Some(e));
                    break;
                }
            }
        }
        match result {
            Ok(f) => Ok(f),
            Err(e) => {
                let off = match self.shutdown() {
                    Ok(()) => "drive switched off".to_string(),
                    Err(off) => off,
                };
                Err(match e {
                    Some(e) => camera_fault(&e, &off),
                    None => RigError::Instrument {
                        kind: ErrorKind::Timeout,
                        message: format!(
                            "camera frames lag the instruments' clock: for {:.1} s every frame \
                             showed the past, the last one the plate {newest_age_s:.2} s before it \
                             came (at most one frame interval is taken); {off}",
                            started.elapsed().as_secs_f64()
                        ),
                    },
                })
            }
        }
    }

    /// One look by the phase detector: two fresh frames one frame interval apart (holding Γ in
    /// between while the drive is on), recorded with the measurement on `/camera/phase`.
    fn look(&mut self) -> Result<Observation, RigError> {
        let a = self.fresh_frame()?;
        let (dt_s, r_mm, offset_s) = match &self.camera {
            Some(rc) => (
                1.0 / rc.cam.frame_rate_hz(),
                rc.cam.plate_radius_mm(),
                rc.offset_s,
            ),
            None => unreachable_camera()?,
        };
        if self.target_g > 0.0 {
            self.advance(dt_s)?;
        }
        let b = self.fresh_frame()?;
        let (o, g) = phase_observation(&a, &b, r_mm).map_err(|message| {
            let _ = self.shutdown();
            RigError::Instrument {
                kind: ErrorKind::InvalidReply,
                message: format!("phase detector on camera frames: {message}; drive switched off"),
            }
        })?;
        if let Some(rc) = &self.camera {
            let mut value = serde_json::to_value(o).unwrap_or(Value::Null);
            if let Value::Object(m) = &mut value {
                m.insert("gas".into(), serde_json::to_value(g).unwrap_or(Value::Null));
            }
            rc.sink.record(RecItem::Phase { t_s: o.t_s, value });
        }
        Ok(Observation {
            t_s: o.t_s - offset_s,
            ..o
        })
    }

    fn law_err(&self, e: LawError) -> RigError {
        match (self.sh.stopped(), e) {
            // Not a simulation here: the instruments or the loop's settings failed.
            (None, LawError::Loop(message)) => RigError::Instrument {
                kind: ErrorKind::Other,
                message,
            },
            (stopped, e) => e.into_rig_error(stopped),
        }
    }

    /// The loop's setpoint ramp rate (the larger of the loop's and the limits').
    pub fn loop_ramp_rate_g_per_s(&self) -> Option<f64> {
        self.law.ramp_rate_g_per_s
    }

    /// Why the guard stopped the drive, if it did.
    pub fn stopped(&self) -> Option<&Stop> {
        self.sh.stopped()
    }

    /// The guarded instruments (for tests and records).
    pub fn instruments(&self) -> &GuardedShaker<I> {
        &self.sh
    }

    /// One control update: one lock-in reading through the guard, fed to the loop.
    pub fn update(&mut self) -> Result<(), RigError> {
        let was_holding = self.law.at_target();
        let a = self
            .law
            .update_lockin(&mut self.sh)
            .map_err(|e| self.law_err(e))?;
        if self.target_g > 0.0 {
            self.holds.push(HoldSample {
                target_g: self.target_g,
                measured_g: a,
                holding: was_holding && self.law.at_target(),
            });
        }
        Ok(())
    }

    /// Drive off at the end (or after a fault), confirmed; the reason names what happened.
    pub fn shutdown(&mut self) -> Result<(), String> {
        self.sh.force_off();
        match self.sh.with_inner(|s| s.drive_off_confirmed()) {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(format!("DRIVE OFF NOT CONFIRMED: {e}")),
            Err(e) => Err(format!("DRIVE OFF NOT CONFIRMED: {e}")),
        }
    }

    pub fn link_stats(&self) -> Value {
        self.sh
            .with_inner(|s| s.link_stats())
            .unwrap_or(Value::Null)
    }
}

impl<I: LabInstruments> Rig for SerialRig<I> {
    fn limits(&self) -> Limits {
        self.limits
    }
    fn time_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
    fn commanded_accel_g(&self) -> f64 {
        self.target_g
    }
    fn commanded_freq_hz(&self) -> f64 {
        self.freq_hz
    }

    fn set_drive(&mut self, freq_hz: f64, accel_g: f64) -> Result<(), RigError> {
        refuse_drive(&self.limits, freq_hz, accel_g)?;
        self.law
            .set_target(&mut self.sh, freq_hz, accel_g)
            .map_err(|e| self.law_err(e))?;
        self.freq_hz = freq_hz;
        self.target_g = accel_g;
        Ok(())
    }

    fn advance(&mut self, dt_s: f64) -> Result<(), RigError> {
        let end = self.time_s() + dt_s;
        while self.time_s() < end {
            self.update()?;
        }
        Ok(())
    }

    fn perturb(&mut self, kick: &PerturbKick) -> Result<(), RigError> {
        let r = self
            .sh
            .with_inner(|s| s.kick(*kick))
            .map_err(|e| instrument_error(self.sh.stopped(), e.kind, e.message))?;
        r.map_err(|(kind, message)| instrument_error(None, kind, message))?;
        self.kicks += 1;
        Ok(())
    }

    fn observe(&mut self, what: Observable) -> Result<Observation, RigError> {
        match what {
            Observable::PhaseDetector => self.look(),
            Observable::GroundTruth => Err(RigError::Unsupported {
                what: "ground truth on the instruments (observable = \"phase_detector\": the camera)",
            }),
        }
    }

    fn ramp_step_s(&self) -> f64 {
        self.update_interval_s
    }

    /// One lock-in reading per update until the loop holds the target (see the trait).
    fn hold_until_at_target(&mut self, max_s: f64) -> Result<(), RigError> {
        if self.target_g <= 0.0 {
            return Ok(());
        }
        let t0 = self.time_s();
        while !self.law.at_target() {
            if self.time_s() - t0 > max_s {
                let off = match self.shutdown() {
                    Ok(()) => "drive switched off".to_string(),
                    Err(off) => off,
                };
                return Err(RigError::Interlock(format!(
                    "the loop did not hold {:.4} g within {max_s} s of the approach (last reading \
                     {:.4} g); {off}",
                    self.target_g, self.law.measured_g
                )));
            }
            self.update()?;
        }
        tracing::info!(
            target_g = self.target_g,
            measured_g = self.law.measured_g,
            waited_s = self.time_s() - t0,
            "the loop holds the target"
        );
        Ok(())
    }

    /// The quench: the file's Γ for its time, then off, waiting for the layer to settle. With a
    /// camera, settled is two looks in a row without gas (at most `settle_max_s`); without one
    /// the rig cannot see it and waits the full `settle_max_s`.
    fn quench(&mut self, q: &Quench) -> Result<(), RigError> {
        self.set_drive(q.freq_hz, q.accel_g)?;
        // The file's time at the quench Γ, counted from when the loop holds it (as the
        // simulator's quench shakes its layer at Γ for that time).
        self.hold_until_at_target(AT_TARGET_MAX_S)?;
        self.advance(q.duration_s)?;
        self.drive_off()?;
        let t0 = self.time_s();
        let mut still = 0;
        while self.time_s() - t0 < q.settle_max_s {
            if self.camera.is_some() {
                still = if self.look()?.all_asleep {
                    still + 1
                } else {
                    0
                };
                if still >= 2 {
                    break;
                }
            } else {
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        Ok(())
    }
}

impl<I: LabInstruments> CameraRig for SerialRig<I> {
    /// A fresh frame, its time on the rig's clock.
    fn capture_frame(&mut self) -> Result<Frame, RigError> {
        let offset_s = self.camera.as_ref().map_or(0.0, |c| c.offset_s);
        let f = self.fresh_frame()?;
        Ok(Frame {
            t_s: f.t_s - offset_s,
            ..f
        })
    }
    fn frame_rate_hz(&self) -> f64 {
        self.camera.as_ref().map_or(0.0, |c| c.cam.frame_rate_hz())
    }
    fn plate_radius_mm(&self) -> f64 {
        self.camera
            .as_ref()
            .map_or(0.0, |c| c.cam.plate_radius_mm())
    }
}

impl SerialRig<SerialInstruments> {
    /// The rig a job runs on: the guarded instruments `sh`, Γ held by the loop of `cfg`
    /// ([`loop_settings`], one update per `update_interval_s`) and capped at `max_gamma_g`,
    /// filming with `[backend.camera]` if `cfg` has one ([`SerialRig::with_camera`]).
    pub fn for_run(
        sh: GuardedShaker<SerialInstruments>,
        cfg: &SerialBackendConfig,
        max_gamma_g: f64,
        sink: &Sink,
    ) -> Result<Self, RigError> {
        Self::new(sh, loop_settings(cfg), cfg.update_interval_s, max_gamma_g).with_camera(cfg, sink)
    }

    /// Opens `[backend.camera]`, if configured, on the instruments' clock, and checks one frame
    /// ([`SerialRig::with_lab_camera`]); frames and phase measurements go to `sink` (the run's
    /// recording). The drive is off while it opens.
    pub fn with_camera(self, cfg: &SerialBackendConfig, sink: &Sink) -> Result<Self, RigError> {
        let Some(cam_cfg) = &cfg.camera else {
            return Ok(self);
        };
        let failed = |kind: ErrorKind, message: String| RigError::Instrument { kind, message };
        let epoch = self
            .sh
            .with_inner(|s| s.epoch())
            .map_err(|e| failed(e.kind, format!("opening the camera: {}", e.message)))?;
        let cam = LabCamera::open(cam_cfg, epoch).map_err(|e| {
            failed(
                e.kind(),
                format!("opening the camera: {e}; the drive is off"),
            )
        })?;
        self.with_lab_camera(cam, sink, epoch)
    }
}

impl<I: LabInstruments> SerialRig<I> {
    /// Films the plate with `cam`, whose frames count from `epoch` (the instruments' clock
    /// zero), and checks one frame before the drive can come on: a camera that delivers nothing,
    /// or frames that cannot be judged (lights off, saturated), stops the run before it shakes
    /// the plate for trials it could not decide. That frame is recorded like every other.
    pub fn with_lab_camera(
        mut self,
        mut cam: LabCamera,
        sink: &Sink,
        epoch: Instant,
    ) -> Result<Self, RigError> {
        match cam.capture() {
            Ok(f) => sink.record(RecItem::Frame(f)),
            Err(e) => {
                return Err(RigError::Instrument {
                    kind: e.kind(),
                    message: format!(
                        "camera check before the drive comes on: {e}; the drive is off"
                    ),
                });
            }
        }
        tracing::info!(camera = %cam.info_json(), "camera open");
        let offset_s = self.started.saturating_duration_since(epoch).as_secs_f64();
        self.camera = Some(RigCamera {
            cam,
            sink: sink.clone(),
            offset_s,
        });
        Ok(self)
    }
}

/// The camera vanished between two statements of one look: a bug, reported as a rig error.
fn unreachable_camera() -> Result<(f64, f64, f64), RigError> {
    Err(RigError::Unsupported {
        what: "observing the layer without [backend.camera]",
    })
}
