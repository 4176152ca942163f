//! The instrument rig: the daemon's backend on real instruments over serial ports.
//!
//! An SR830 lock-in reads the accelerometer at the reference frequency; the amplifier is driven by
//! a SCPI function generator (whose sync is the SR830's reference) or by the SR830's own sine
//! output; a serial perturber kicks beads. [`SerialInstruments`] joins them into one
//! `DriveSource + Accelerometer + Perturber`, so the service's guard, watchdog, recorder and jobs
//! run on them exactly as on the simulator. Because a lock-in delivers the fundamental already
//! demodulated (R, θ), each control update's accelerometer block is *reconstructed* from the
//! reading: whole cycles of a pure sine of amplitude R·√2/sensitivity and phase θ at the reference
//! frequency. Demodulating it gives back exactly the lock-in's reading; the recorded raw block is
//! therefore marked by its shape (a pure sine), not a sampled waveform.
//!
//! Safety lives in the instruments here too, independent of the caller: any failed drive
//! command or lock-in reading switches the drive off (bounded retries) before the error is
//! returned, and the error says whether the off was confirmed.
//!
//! [`SerialRig`] implements the protocols' `Rig` (set Γ, advance, quench, perturb), holding Γ
//! with the control crate's loop on the lock-in's readings (the same law as the simulator, see
//! [`crate::rig::setpoint`]); the daemon runs `[steps]` and `[hold]` protocols on it
//! ([`crate::jobs`]). The settings are [`crate::service::serial_config`]'s.
//!
//! With `[backend.camera]` the rig also films the plate ([`crate::rig::lab_camera`]): frames are
//! stamped on the instruments' clock (the accelerometer blocks' zero), recorded on
//! `/camera/image`, and judged by the phase detector, so scans run on the instruments as on the
//! simulator; a camera that is lost or delivers no usable frame switches the drive off and ends
//! the trial with the reason.

use std::f64::consts::{PI, SQRT_2};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use shaker_control::{ControlConfig, DemodReading};
use shaker_drivers::Frame;
use shaker_drivers::serial::{
    FunctionGenerator, LockIn, SerialError, SerialPerturber, Sr830, Sr830Config,
};
use shaker_drivers::{
    AccelBlock, Accelerometer, DriveSource, Error as _, ErrorKind, PerturbKick, Perturber,
};
use shaker_protocols::front_velocity::CameraRig;
use shaker_protocols::rig::{Observation, Rig, RigError};
use shaker_protocols::steps::{Limits, Observable, Quench};

use crate::rig::errors::instrument_error;
use crate::rig::lab_camera::{LabCamera, camera_fault, phase_observation};
use crate::rig::limits::{daemon_limits, refuse_drive};
use crate::rig::setpoint::{LawError, LockInReadings, SetpointLaw};
use crate::service::guard::{GuardedShaker, Stop};
use crate::service::run_ctx::{GuardMaker, JobError};
use crate::service::serial_config::{DriveChoice, SerialBackendConfig};
use crate::service::sink::{RecItem, Sink};

/// Samples per second of the reconstructed accelerometer blocks.
const BLOCK_RATE_HZ: f64 = 10_000.0;

/// The serial instruments as one drive source, accelerometer and perturber.
pub struct SerialInstruments {
    lockin: Sr830,
    fgen: Option<FunctionGenerator>,
    perturber: Option<SerialPerturber>,
    cfg: SerialBackendConfig,
    freq_hz: f64,
    next_due: Option<Instant>,
    opened: Instant,
    /// End of the last reconstructed block on the sample clock: the next block starts there, so
    /// the stream is contiguous (one lock-in reading = one block, whatever the read latency).
    next_t0_s: Option<f64>,
    /// The last reading needed a retry (timeout, invalid reply, reconnect).
    last_read_retried: bool,
    /// The lock-in's reading behind the last block, in the loop's terms.
    last_reading: Option<DemodReading>,
    /// When the last drive command (amplitude or output) returned.
    drive_changed: Option<Instant>,
}

impl SerialInstruments {
    /// Opens every instrument; the drive is switched off first thing.
    pub fn open(cfg: &SerialBackendConfig) -> Result<Self, SerialError> {
        cfg.validate().map_err(|e| SerialError::Other {
            device: "serial backend".into(),
            detail: e,
        })?;
        let fgen = match cfg.drive {
            DriveChoice::Fgen => Some(FunctionGenerator::open(cfg.fgen.clone())?),
            DriveChoice::Sr830Sine => None,
        };
        let lockin = Sr830::open(Sr830Config {
            internal_reference: cfg.drive == DriveChoice::Sr830Sine,
            ..cfg.sr830.clone()
        })?;
        let perturber = cfg
            .perturber
            .clone()
            .map(SerialPerturber::open)
            .transpose()?;
        let mut me = Self {
            lockin,
            fgen,
            perturber,
            cfg: cfg.clone(),
            freq_hz: 0.0,
            next_due: None,
            opened: Instant::now(),
            next_t0_s: None,
            last_read_retried: false,
            last_reading: None,
            drive_changed: None,
        };
        me.drive_mut().set_output(false)?;
        Ok(me)
    }

    /// The zero of the instruments' clock (the accelerometer blocks', and the camera's frames').
    pub fn epoch(&self) -> Instant {
        self.opened
    }

    fn drive_mut(&mut self) -> &mut dyn DriveSource<Error = SerialError> {
        match self.fgen.as_mut() {
            Some(f) => f,
            None => &mut self.lockin,
        }
    }

    /// Switches the drive off, retrying for up to `off_retry_s`; returns how long it took or
    /// the last error.
    pub fn drive_off_confirmed(&mut self) -> Result<Duration, SerialError> {
        let start = Instant::now();
        let deadline = start + Duration::from_secs_f64(self.cfg.off_retry_s);
        loop {
            match self.drive_mut().set_output(false) {
                Ok(()) => return Ok(start.elapsed()),
                Err(e) if Instant::now() >= deadline => return Err(e),
                Err(e) => {
                    tracing::warn!(error = %e, "drive off not confirmed yet; retrying");
                    std::thread::sleep(Duration::from_millis(50));
                }
            }
        }
    }

    /// After a failure: drive off first, then report the failure with the off's outcome.
    fn fail_safe(&mut self, source: SerialError) -> InstrumentFault {
        let off = match self.drive_off_confirmed() {
            Ok(d) => format!(
                "drive switched off (confirmed after {:.0} ms)",
                d.as_secs_f64() * 1e3
            ),
            Err(off_err) => format!("DRIVE OFF NOT CONFIRMED: {off_err}"),
        };
        tracing::error!(error = %source, %off, "instrument fault");
        InstrumentFault {
            source,
            off: Some(off),
        }
    }

    /// Whether the last reading needed a retry: the rig then holds the drive rather than act on
    /// it (a retried reading may be older than the last drive change).
    pub fn last_read_retried(&self) -> bool {
        self.last_read_retried
    }

    pub fn link_stats(&self) -> Value {
        json!({
            "sr830": self.lockin.link().stats(),
            "fgen": self.fgen.as_ref().map(|f| f.link().stats()),
            "perturber": self.perturber.as_ref().map(|p| p.link().stats()),
        })
    }
}

/// An instrument failure, with what became of the drive (`None`: the drive was not touched,
/// e.g. a setting refused before anything was sent).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{source}{}", .off.as_ref().map(|o| format!("; {o}")).unwrap_or_default())]
pub struct InstrumentFault {
    pub source: SerialError,
    pub off: Option<String>,
}

impl shaker_drivers::Error for InstrumentFault {
    fn kind(&self) -> ErrorKind {
        self.source.kind()
    }
}

impl From<SerialError> for InstrumentFault {
    fn from(source: SerialError) -> Self {
        Self { source, off: None }
    }
}

impl DriveSource for SerialInstruments {
    type Error = InstrumentFault;

    fn set_frequency_hz(&mut self, freq_hz: f64) -> Result<(), InstrumentFault> {
        match self.drive_mut().set_frequency_hz(freq_hz) {
            Ok(()) => {
                self.freq_hz = freq_hz;
                self.lockin.expect_reference_hz(Some(freq_hz));
                Ok(())
            }
            Err(e) if e.kind() == ErrorKind::OutOfRange => Err(e.into()),
            Err(e) => Err(self.fail_safe(e)),
        }
    }

    fn set_amplitude_volts(&mut self, drive_volts: f64) -> Result<(), InstrumentFault> {
        let r = self.drive_mut().set_amplitude_volts(drive_volts);
        self.drive_changed = Some(Instant::now());
        match r {
            Ok(()) => Ok(()),
            Err(e) => Err(self.fail_safe(e)),
        }
    }

    fn set_output(&mut self, on: bool) -> Result<(), InstrumentFault> {
        let r = self.drive_mut().set_output(on);
        self.drive_changed = Some(Instant::now());
        match r {
            Ok(()) => Ok(()),
            Err(e) if on => Err(self.fail_safe(e)),
            // Off failed: keep trying for the retry budget.
            Err(_) => self
                .drive_off_confirmed()
                .map(|_| ())
                .map_err(|e| InstrumentFault {
                    source: e,
                    off: Some("DRIVE OFF NOT CONFIRMED".into()),
                }),
        }
    }

    fn max_amplitude_volts(&self) -> f64 {
        match self.fgen.as_ref() {
            Some(f) => f.max_amplitude_volts(),
            None => self.lockin.max_amplitude_volts(),
        }
    }

    fn min_amplitude_volts(&self) -> f64 {
        match self.fgen.as_ref() {
            Some(f) => f.min_amplitude_volts(),
            None => self.lockin.min_amplitude_volts(),
        }
    }
}

impl Accelerometer for SerialInstruments {
    type Error = InstrumentFault;

    /// One control update: waits for the update interval, reads the lock-in, and returns whole
    /// cycles of the fundamental it measured (see the module docs). Blocks are contiguous on the
    /// sample clock: each starts where the previous one ended (the first at the time since the
    /// instruments were opened), and updates are paced by the block's span of whole cycles, so
    /// that clock keeps up with real time. A reading that cannot be had is an error (a timeout is
    /// a missed update for the control loop), never a hole in the stream.
    fn read_block(&mut self) -> Result<AccelBlock, InstrumentFault> {
        let f_now = self.freq_hz;
        let span_s = if f_now > 0.0 {
            (self.cfg.update_interval_s * f_now).round().max(1.0) / f_now
        } else {
            self.cfg.update_interval_s
        };
        let interval = Duration::from_secs_f64(span_s);
        let now = Instant::now();
        let due = self.next_due.unwrap_or(now);
        if due > now {
            std::thread::sleep(due - now);
        }
        self.next_due = Some(due.max(now) + interval);
        // A reading shows a drive change only once the lock-in's output filter has settled
        // (its slope and time constant; the SR830 manual's wait after an input step): read no
        // earlier, or the loop would take the old drive's response for the new drive's and
        // under-estimate the plant gain on the way up (an overshoot, then an offset that decays
        // as slowly as the gain filter follows).
        if let Some(changed) = self.drive_changed {
            let settle = Duration::from_secs_f64(self.lockin.settle_time_s().clamp(0.0, 60.0));
            let ready = changed + settle;
            let now = Instant::now();
            if ready > now {
                std::thread::sleep(ready - now);
            }
        }
        let retries_before = self.lockin.link().stats().retries;
        let r = self.lockin.read_fundamental();
        self.last_read_retried = self.lockin.link().stats().retries != retries_before;
        let r = match r {
            Ok(r) => r,
            Err(e) => return Err(self.fail_safe(e)),
        };
        tracing::debug!(
            amplitude_g = r.amplitude_g,
            since_drive_change_ms = self.drive_changed.map(|t| t.elapsed().as_secs_f64() * 1e3),
            "lock-in reading"
        );
        if self.freq_hz > 0.0 && (r.ref_freq_hz - self.freq_hz).abs() > 1e-3 * self.freq_hz {
            let e = SerialError::InvalidReply {
                device: "SR830".into(),
                command: "FREQ?".into(),
                reply: format!("{}", r.ref_freq_hz),
                detail: format!(
                    "lock-in reference at {} Hz but the drive is at {} Hz",
                    r.ref_freq_hz, self.freq_hz
                ),
            };
            return Err(self.fail_safe(e));
        }
        let f = if self.freq_hz > 0.0 {
            self.freq_hz
        } else {
            r.ref_freq_hz
        };
        let t0_s = self
            .next_t0_s
            .unwrap_or_else(|| self.opened.elapsed().as_secs_f64());
        let cycles = (self.cfg.update_interval_s * f).round().max(1.0);
        let n = (cycles / f * BLOCK_RATE_HZ).round().max(1.0) as usize;
        let w = 2.0 * PI * f;
        let phase = r.phase_deg.to_radians();
        // Exactly whole cycles: the sample rate is adjusted so n samples span them.
        let fs = n as f64 * f / cycles;
        let samples_g = (0..n)
            .map(|k| r.amplitude_g * (w * (t0_s + k as f64 / fs) + phase).sin())
            .collect();
        self.next_t0_s = Some(t0_s + n as f64 / fs);
        self.last_reading = Some(DemodReading {
            t_s: t0_s + n as f64 / fs,
            amplitude_g: r.amplitude_g,
            phase_rad: phase,
            thd: None,
            // The SR830 reports no noise figure: the loop assumes its relative default.
            amplitude_sigma_g: None,
        });
        Ok(AccelBlock {
            t0_s,
            sample_rate_hz: fs,
            samples_g,
        })
    }

    fn sample_rate_hz(&self) -> f64 {
        BLOCK_RATE_HZ
    }
}

impl Perturber for SerialInstruments {
    type Error = InstrumentFault;

    /// A failed kick does not touch the drive (the loop keeps holding Γ); the caller decides.
    fn perturb(&mut self, kick: PerturbKick) -> Result<(), InstrumentFault> {
        match self.perturber.as_mut() {
            Some(p) => p.perturb(kick).map_err(Into::into),
            None => Err(SerialError::Other {
                device: "perturber".into(),
                detail: "no perturber configured (backend.perturber)".into(),
            }
            .into()),
        }
    }
}

/// Opens the drive at daemon start and switches it off.
pub fn force_drive_off(cfg: &SerialBackendConfig) -> Result<(), String> {
    let open_off = || -> Result<(), SerialError> {
        match cfg.drive {
            DriveChoice::Fgen => FunctionGenerator::open(cfg.fgen.clone())?.set_output(false),
            DriveChoice::Sr830Sine => Sr830::open(Sr830Config {
                internal_reference: true,
                ..cfg.sr830.clone()
            })?
            .set_output(false),
        }
    };
    open_off().map_err(|e| format!("cannot switch the drive off at start: {e}"))
}

/// The run's serial instruments, wrapped by the service's guard, with the watchdog armed.
pub fn serial_shaker(
    guards: &GuardMaker,
    cfg: &SerialBackendConfig,
) -> Result<GuardedShaker<SerialInstruments>, JobError> {
    let inner = SerialInstruments::open(cfg)
        .map_err(|e| JobError::Failed(format!("opening the serial instruments: {e}")))?;
    Ok(guards.guard(inner, None))
}

/// What the instrument rig needs from its instruments beyond driving and reading: the lock-in's
/// own reading behind each block, and the drive switched off for certain. The serial
/// instruments implement it; so can a test double.
pub trait LabInstruments: DriveSource + Accelerometer + LockInReadings + Send + 'static {
    /// Switches the drive off, retrying within the instruments' budget; the error says why not.
    fn drive_off_confirmed(&mut self) -> Result<(), String>;
    /// Kicks the layer; the error's kind and message.
    fn kick(&mut self, kick: PerturbKick) -> Result<(), (ErrorKind, String)>;
    /// What the links had to do (retries, reconnects), for trial records.
    fn link_stats(&self) -> Value {
        Value::Null
    }
}

impl LockInReadings for SerialInstruments {
    fn last_reading(&self) -> Option<DemodReading> {
        self.last_reading
    }
    fn last_read_retried(&self) -> bool {
        self.last_read_retried
    }
}

impl LabInstruments for SerialInstruments {
    fn drive_off_confirmed(&mut self) -> Result<(), String> {
        SerialInstruments::drive_off_confirmed(self)
            .map(|_| ())
            .map_err(|e| e.to_string())
    }
    fn kick(&mut self, kick: PerturbKick) -> Result<(), (ErrorKind, String)> {
        self.perturb(kick).map_err(|e| (e.kind(), e.to_string()))
    }
    fn link_stats(&self) -> Value {
        SerialInstruments::link_stats(self)
    }
}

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
        let mut law = SetpointLaw::with_config(control);
        // The protocol ramps; the loop's own ramp must not be the slower one (as on the
        // simulator).
        law.ramp_rate_g_per_s = Some(
            law.config()
                .ramp_rate_g_per_s
                .max(limits.max_ramp_rate_g_per_s),
        );
        Self {
            sh,
            law,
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
        let Some(rc) = self.camera.as_mut() else {
            return Err(RigError::Unsupported {
                what: "observing the layer without [backend.camera]",
            });
        };
        let oldest_s = now_s + rc.offset_s - 1.0 / rc.cam.frame_rate_hz();
        // Aravis queues at most its buffers (4 by default): a few stale frames, then a fresh one.
        let mut result = Err(None);
        for _ in 0..16 {
            match rc.cam.capture() {
                Ok(f) if f.t_s < oldest_s => continue,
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
                        message: format!("camera frames all older than a frame interval; {off}"),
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

    /// The quench: the file's Γ for its time, then off, waiting for the layer to settle. With a
    /// camera, settled is two looks in a row without gas (at most `settle_max_s`); without one
    /// the rig cannot see it and waits the full `settle_max_s`.
    fn quench(&mut self, q: &Quench) -> Result<(), RigError> {
        self.set_drive(q.freq_hz, q.accel_g)?;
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

/// Peak volts from a reading of R in V rms, for tests and tools.
pub fn peak_from_rms(v_rms: f64) -> f64 {
    v_rms * SQRT_2
}
