//! The instruments of the instrument rig as one `DriveSource + Accelerometer + Perturber`: an
//! SR830 lock-in that reads the accelerometer at the reference frequency, the amplifier driven
//! by a SCPI function generator (whose sync is the SR830's reference) or by the SR830's own sine
//! output, and a serial perturber that kicks beads. [`SerialInstruments`] joins them so the
//! service's guard, watchdog, recorder and jobs run on them exactly as on the simulator.
//!
//! Because a lock-in delivers the fundamental already demodulated (R, θ), each control update's
//! accelerometer block is *reconstructed* from the reading: whole cycles of a pure sine of
//! amplitude R·√2/sensitivity and phase θ at the reference frequency. Demodulating it gives back
//! exactly the lock-in's reading; the recorded raw block is therefore marked by its shape (a pure
//! sine), not a sampled waveform.
//!
//! Safety lives in the instruments here too, independent of the caller: any failed drive
//! command or lock-in reading switches the drive off (bounded retries) before the error is
//! returned, and the error says whether the off was confirmed. [`LabInstruments`] is what the
//! rig ([`crate::rig::serial`]) needs of them, so a test double can stand in.

use std::f64::consts::PI;
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use shaker_control::DemodReading;
use shaker_drivers::serial::{
    FunctionGenerator, LockIn, SerialError, SerialPerturber, Sr830, Sr830Config,
};
use shaker_drivers::{
    AccelBlock, Accelerometer, DriveSource, Error as _, ErrorKind, PerturbKick, Perturber,
};

use crate::rig::setpoint::LockInReadings;
use crate::service::guard::GuardedShaker;
use crate::service::run_ctx::{GuardMaker, JobError};
use crate::service::serial_config::{DriveChoice, SerialBackendConfig};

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
