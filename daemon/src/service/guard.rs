//! The guard between a run and its instruments: every drive command and every accelerometer block
//! of a run passes through [`GuardedShaker`].
//!
//! The guard is where the service's safety lives, independently of the control law: it counts
//! control updates (one per accelerometer block), feeds the watchdog, paces virtual time to the
//! wall clock if asked, demodulates each block itself (with the control crate's lock-in fit,
//! independently of the loop's windows) to watch Γ against its band, records the
//! block and the update, and acts on abort (drive halved, then 0 on the next update), e-stop and
//! shutdown (drive 0 at once). After any of these the drive stays at 0 and further blocks return an
//! interlock error, so whatever loop runs above sees the fault and stops.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use shaker_control::demodulator::block_amplitude_g;
use shaker_drivers::error::BasicError;
use shaker_drivers::{AccelBlock, Accelerometer, DriveSource, Error as _, ErrorKind};

use super::estop::EstopRequest;
use super::sink::{RecItem, Sink};
use super::types::{ControlUpdate, Event};
use super::watchdog::{Heartbeat, KillSwitch};

/// Requests from the API to the running run, checked at every control update or safe point.
#[derive(Debug, Default)]
pub struct RunFlags {
    pub pause: AtomicBool,
    /// The e-stop mark ([`super::estop`]).
    pub estop: EstopRequest,
    pub shutdown: AtomicBool,
    abort: Mutex<Option<String>>,
    fault: Mutex<Option<InjectedFault>>,
    recording: Mutex<Option<String>>,
    /// Set by whichever of the guard and the safe point publishes the recording failure first.
    recording_reported: AtomicBool,
}

impl RunFlags {
    pub fn request_abort(&self, reason: String) {
        if let Ok(mut a) = self.abort.lock() {
            a.get_or_insert(reason);
        }
    }
    pub fn abort_reason(&self) -> Option<String> {
        self.abort.lock().ok().and_then(|a| a.clone())
    }
    /// The run's recording cannot be written: the guard stops the drive at the next update and
    /// the run stops at its next safe point.
    pub fn recording_failed(&self, reason: String) {
        if let Ok(mut r) = self.recording.lock() {
            r.get_or_insert(reason.clone());
        }
        self.request_abort(format!("recording failed: {reason}"));
    }
    pub fn recording_fault(&self) -> Option<String> {
        self.recording.lock().ok().and_then(|r| r.clone())
    }
    /// True the first time it is called after a recording failure: the caller publishes the
    /// `/safety recording_failed` event (exactly one per run).
    pub fn take_recording_report(&self) -> bool {
        !self.recording_reported.swap(true, Ordering::SeqCst)
    }
    pub fn inject(&self, f: InjectedFault) {
        if let Ok(mut g) = self.fault.lock() {
            *g = Some(f);
        }
    }
    fn take_fault(&self) -> Option<InjectedFault> {
        self.fault.lock().ok().and_then(|mut g| g.take())
    }
    /// Clears everything a previous run left (called at the start of each run).
    pub fn reset(&self) {
        self.pause.store(false, Ordering::SeqCst);
        self.estop.clear();
        if let Ok(mut a) = self.abort.lock() {
            *a = None;
        }
        if let Ok(mut g) = self.fault.lock() {
            *g = None;
        }
        if let Ok(mut r) = self.recording.lock() {
            *r = None;
        }
        self.recording_reported.store(false, Ordering::SeqCst);
    }
}

/// Faults that can be injected for reliability tests (only if the config allows it).
#[derive(
    Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum InjectedFault {
    /// The control task stalls this long before its next update (the watchdog must act).
    StallControl { ms: u64 },
    /// The accelerometer stops delivering samples.
    AccelDropout,
    /// The accelerometer sensitivity jumps by this factor (a loop absorbs it: the measured Γ
    /// stays at the target while the true one moves).
    AccelGain { factor: f64 },
    /// The amplifier sticks: its output jumps to `factor` × the drive and ignores further
    /// amplitude commands (Γ leaves its band; the output switch still works).
    DriveStuck { factor: f64 },
}

/// Why the guard stopped the drive.
#[derive(Debug, Clone, PartialEq)]
pub enum Stop {
    Abort(String),
    Estop,
    Shutdown,
    Watchdog(String),
    Interlock(String),
    /// The run's recording could not be written.
    Recording(String),
}

impl Stop {
    pub fn reason(&self) -> String {
        match self {
            Stop::Abort(r) => format!("abort: {r}"),
            Stop::Estop => "e-stop".into(),
            Stop::Shutdown => "daemon shutdown (signal)".into(),
            Stop::Watchdog(r) => format!("watchdog: {r}"),
            Stop::Interlock(r) => format!("interlock: {r}"),
            Stop::Recording(r) => format!("recording failed, drive stopped: {r}"),
        }
    }
}

/// Pacing of virtual time against the wall clock.
#[derive(Debug, Clone, Copy)]
pub struct Pacing {
    /// Virtual seconds per wall second.
    pub factor: f64,
}

/// Limits the guard enforces.
#[derive(Debug, Clone, Copy)]
pub struct GuardLimits {
    pub band_fraction: f64,
    pub band_updates: u32,
    pub accel_every: u32,
}

/// Shared, cheap view of what the run is asking for (set by the protocol side).
#[derive(Debug, Default)]
pub struct Target {
    gamma_bits: AtomicU64,
}

impl Target {
    pub fn set_gamma_g(&self, g: f64) {
        self.gamma_bits.store(g.to_bits(), Ordering::Relaxed);
    }
    pub fn gamma_g(&self) -> f64 {
        f64::from_bits(self.gamma_bits.load(Ordering::Relaxed))
    }
}

/// Instruments wrapped by the service's safety and recording.
pub struct GuardedShaker<S> {
    inner: Arc<Mutex<S>>,
    flags: Arc<RunFlags>,
    heartbeat: Arc<Heartbeat>,
    sink: Sink,
    target: Arc<Target>,
    limits: GuardLimits,
    pacing: Option<(Pacing, Instant, f64)>,
    freq_hz: f64,
    drive_volts: f64,
    output_on: bool,
    update: u64,
    last_return: Option<Instant>,
    abort_stage: u8,
    over_band: u32,
    gain_factor: f64,
    dropout: bool,
    drive_stuck: bool,
    stopped: Option<Stop>,
    stop_note: Option<Arc<Mutex<Option<Stop>>>>,
    block_s: f64,
    t_end_s: f64,
}

impl<S: DriveSource + Accelerometer> GuardedShaker<S> {
    pub fn new(
        inner: S,
        flags: Arc<RunFlags>,
        heartbeat: Arc<Heartbeat>,
        sink: Sink,
        target: Arc<Target>,
        limits: GuardLimits,
        pacing: Option<Pacing>,
    ) -> Self {
        // A new instrument clock, starting at 0: the recording's time base continues.
        sink.record(RecItem::ClockEpoch);
        Self {
            inner: Arc::new(Mutex::new(inner)),
            flags,
            heartbeat,
            sink,
            target,
            limits,
            pacing: pacing.map(|p| (p, Instant::now(), f64::NAN)),
            freq_hz: 0.0,
            drive_volts: 0.0,
            output_on: false,
            update: 0,
            last_return: None,
            abort_stage: 0,
            over_band: 0,
            gain_factor: 1.0,
            dropout: false,
            drive_stuck: false,
            stopped: None,
            stop_note: None,
            block_s: 0.05,
            t_end_s: 0.0,
        }
    }

    /// Also writes why the drive was stopped into `note` (for code that only sees the rig's
    /// error, not the guard).
    pub fn with_stop_note(mut self, note: Arc<Mutex<Option<Stop>>>) -> Self {
        self.stop_note = Some(note);
        self
    }

    /// Why the guard stopped the drive, if it did.
    pub fn stopped(&self) -> Option<&Stop> {
        self.stopped.as_ref()
    }
    /// Runs `f` on the wrapped instruments (bypassing the guard: for reading ground truth).
    pub fn with_inner<R>(&self, f: impl FnOnce(&mut S) -> R) -> Result<R, BasicError> {
        let mut g = self
            .inner
            .lock()
            .map_err(|_| BasicError::new(ErrorKind::Other, "instrument lock poisoned"))?;
        Ok(f(&mut g))
    }

    /// A kill switch for the watchdog: drive 0 and output off, without waiting for the control
    /// task (it only needs the instrument lock, which the control task does not hold while it
    /// computes or stalls).
    pub fn kill_switch(&self) -> KillSwitch
    where
        S: Send + 'static,
    {
        let inner = Arc::downgrade(&self.inner);
        Box::new(move || {
            let Some(inner) = inner.upgrade() else {
                return false;
            };
            // Bounded wait: the lock is held only for single instrument calls.
            let deadline = Instant::now() + Duration::from_millis(50);
            loop {
                if let Ok(mut s) = inner.try_lock() {
                    let a = s.set_amplitude_volts(0.0).is_ok();
                    let b = s.set_output(false).is_ok();
                    return a && b;
                }
                if Instant::now() > deadline {
                    return false;
                }
                std::thread::sleep(Duration::from_micros(200));
            }
        })
    }
    pub fn target(&self) -> &Arc<Target> {
        &self.target
    }
    pub fn heartbeat(&self) -> &Arc<Heartbeat> {
        &self.heartbeat
    }
    pub fn sink(&self) -> &Sink {
        &self.sink
    }
    /// Virtual (or instrument) time covered by one block, s, from the last block seen (0.05 s
    /// before the first).
    pub fn block_duration_s(&self) -> f64 {
        self.block_s
    }
    /// Publishes (and records) the drive state now, between blocks: after the drive was switched
    /// off by the loop, so the record shows it. Counts as an update.
    pub fn publish_drive_state(&mut self, measured_g: f64) {
        let update = ControlUpdate {
            update: self.update,
            t_s: self.t_end_s,
            freq_hz: self.freq_hz,
            gamma_target_g: self.target.gamma_g(),
            gamma_measured_g: measured_g,
            drive_volts: self.drive_volts,
            output_on: self.output_on,
            latency_us: 0.0,
            late_us: 0.0,
        };
        self.sink.control(update);
        self.update += 1;
    }

    /// The accelerometer clock now: the end of the last block read (0 before the first).
    pub fn time_s(&self) -> f64 {
        self.t_end_s
    }
    pub fn updates(&self) -> u64 {
        self.update
    }

    /// Lets `dt_s` pass on the instruments without reading the accelerometer (the simulator's
    /// idle, drive off); paced like blocks, so a paced run's wall time follows virtual time.
    pub fn idle(&mut self, dt_s: f64, clock: impl FnOnce(&mut S, f64) -> f64) {
        let t = self.with_inner(|s| clock(s, dt_s)).unwrap_or(self.t_end_s);
        let _ = self.pace(t);
        self.heartbeat.beat();
    }

    /// Drive to 0 and output off on the instrument itself (not through the loop).
    pub fn force_off(&mut self) {
        let _ = self.with_inner(|s| {
            let _ = s.set_amplitude_volts(0.0);
            let _ = s.set_output(false);
        });
        self.drive_volts = 0.0;
        self.output_on = false;
        self.heartbeat.set_drive_on(false);
    }

    fn stop(&mut self, stop: Stop, kind: &str) {
        self.force_off();
        let estop = match stop {
            Stop::Estop => self.flags.estop.record(),
            _ => None,
        };
        let reason = match &estop {
            Some(e) => format!(
                "e-stop requested by {}: drive 0 after {:.1} ms",
                e.source,
                e.drive_zero_after_ms.unwrap_or(0.0)
            ),
            None => stop.reason(),
        };
        if matches!(stop, Stop::Recording(_)) && !self.flags.take_recording_report() {
            // The safe point has already published it (and stopped the drive).
            self.stopped = Some(stop);
            return;
        }
        self.sink.event(Event::Safety {
            uid: Some(self.sink.uid().to_owned()),
            kind: kind.into(),
            reason,
            update: Some(self.update),
            estop,
        });
        if let Some(n) = &self.stop_note
            && let Ok(mut n) = n.lock()
        {
            n.get_or_insert(stop.clone());
        }
        self.stopped = Some(stop);
    }

    fn err(&self) -> BasicError {
        let reason = self
            .stopped
            .as_ref()
            .map(Stop::reason)
            .unwrap_or_else(|| "stopped".into());
        BasicError::new(ErrorKind::Interlock, reason)
    }

    /// Checks requests from the API; returns true if the drive is (now) stopped.
    fn check_requests(&mut self) {
        if self.stopped.is_some() {
            return;
        }
        if self.heartbeat.tripped() {
            let why = self.heartbeat.trip_reason();
            self.stop(Stop::Watchdog(why), "watchdog");
        } else if self.flags.shutdown.load(Ordering::SeqCst) {
            self.stop(Stop::Shutdown, "shutdown");
        } else if self.flags.estop.is_set() {
            self.stop(Stop::Estop, "estop");
        } else if let Some(reason) = self.flags.recording_fault() {
            self.stop(Stop::Recording(reason), "recording_failed");
        } else if let Some(reason) = self.flags.abort_reason() {
            // Ramp down over two updates: half now, zero on the next.
            if self.abort_stage == 0 && self.drive_volts > 0.0 {
                self.abort_stage = 1;
                let half = self.drive_volts * 0.5;
                let _ = self.with_inner(|s| s.set_amplitude_volts(half));
                self.drive_volts = half;
                self.sink.event(Event::Safety {
                    uid: Some(self.sink.uid().to_owned()),
                    kind: "abort_ramp".into(),
                    reason: format!("abort ({reason}): drive halved, 0 at the next update"),
                    update: Some(self.update),
                    estop: None,
                });
            } else {
                self.stop(Stop::Abort(reason), "abort");
            }
        }
    }

    /// Sleeps until the block's end is due on the wall clock; returns how late it already was, µs.
    fn pace(&mut self, t_s: f64) -> f64 {
        if let Some((p, start, t0)) = &mut self.pacing {
            if t0.is_nan() {
                *t0 = t_s;
                *start = Instant::now();
            }
            let due = *start + Duration::from_secs_f64(((t_s - *t0) / p.factor).max(0.0));
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
                0.0
            } else {
                (now - due).as_secs_f64() * 1e6
            }
        } else {
            0.0
        }
    }
}

impl<S: DriveSource + Accelerometer> DriveSource for GuardedShaker<S> {
    type Error = BasicError;

    fn set_frequency_hz(&mut self, freq_hz: f64) -> Result<(), Self::Error> {
        self.with_inner(|s| s.set_frequency_hz(freq_hz))?
            .map_err(|e| BasicError::new(e.kind(), e.to_string()))?;
        self.freq_hz = freq_hz;
        Ok(())
    }

    fn set_amplitude_volts(&mut self, drive_volts: f64) -> Result<(), Self::Error> {
        if self.stopped.is_some() {
            // After a stop only "0" is accepted, and it is already 0.
            return if drive_volts == 0.0 {
                Ok(())
            } else {
                Err(self.err())
            };
        }
        // While ramping down for an abort, the loop may not raise the drive again.
        let v = if self.abort_stage > 0 {
            drive_volts.min(self.drive_volts)
        } else {
            drive_volts
        };
        if !self.drive_stuck {
            self.with_inner(|s| s.set_amplitude_volts(v))?
                .map_err(|e| BasicError::new(e.kind(), e.to_string()))?;
        }
        self.drive_volts = v;
        Ok(())
    }

    fn set_output(&mut self, on: bool) -> Result<(), Self::Error> {
        if on && self.stopped.is_some() {
            return Err(self.err());
        }
        if on
            && !self.output_on
            && let Some((_, _, t0)) = &mut self.pacing
        {
            // A new drive starts a new schedule: lateness from a pause or from simulation time
            // with the drive off is not made up by racing ahead.
            *t0 = f64::NAN;
        }
        self.with_inner(|s| s.set_output(on))?
            .map_err(|e| BasicError::new(e.kind(), e.to_string()))?;
        self.output_on = on;
        self.heartbeat.set_drive_on(on);
        Ok(())
    }

    fn max_amplitude_volts(&self) -> f64 {
        self.with_inner(|s| s.max_amplitude_volts()).unwrap_or(0.0)
    }
    fn min_amplitude_volts(&self) -> f64 {
        self.with_inner(|s| s.min_amplitude_volts()).unwrap_or(0.0)
    }
}

impl<S: DriveSource + Accelerometer> Accelerometer for GuardedShaker<S> {
    type Error = BasicError;

    fn read_block(&mut self) -> Result<AccelBlock, Self::Error> {
        let arrived = Instant::now();
        let latency_us = self
            .last_return
            .map(|t| (arrived - t).as_secs_f64() * 1e6)
            .unwrap_or(0.0);
        if self.stopped.is_some() {
            return Err(self.err());
        }
        match self.flags.take_fault() {
            Some(InjectedFault::StallControl { ms }) => {
                std::thread::sleep(Duration::from_millis(ms));
            }
            Some(InjectedFault::AccelDropout) => self.dropout = true,
            Some(InjectedFault::AccelGain { factor }) => self.gain_factor = factor,
            Some(InjectedFault::DriveStuck { factor }) => {
                let v = (self.drive_volts * factor).min(self.max_amplitude_volts());
                let _ = self.with_inner(|s| s.set_amplitude_volts(v));
                self.drive_stuck = true;
            }
            None => {}
        }
        if self.dropout && self.stopped.is_none() {
            self.stop(
                Stop::Interlock("accelerometer fault: no samples (timeout)".into()),
                "accel_fault",
            );
        }
        let read = self
            .with_inner(|s| s.read_block().map_err(|e| (e.to_string(), e.kind())))
            .unwrap_or_else(|e| Err((e.to_string(), e.kind)));
        let mut block = match read {
            Ok(b) => b,
            Err((e, kind)) => {
                if self.stopped.is_none() {
                    self.stop(
                        Stop::Interlock(format!("accelerometer fault: {e} ({kind})")),
                        "accel_fault",
                    );
                }
                return Err(self.err());
            }
        };
        if self.gain_factor != 1.0 {
            for s in &mut block.samples_g {
                *s *= self.gain_factor;
            }
        }
        self.block_s = block.duration_s();
        self.t_end_s = block.t0_s + block.duration_s();
        // Wait for the block's time to come (paced mode), then act on requests that arrived
        // meanwhile: the drive set in this update already honours them.
        let late_us = self.pace(block.t0_s + block.duration_s());
        self.check_requests();
        let measured = block_amplitude_g(&block, self.freq_hz);
        let target = self.target.gamma_g();
        if self.stopped.is_none()
            && self.output_on
            && target > 0.0
            && measured > target * (1.0 + self.limits.band_fraction)
        {
            self.over_band += 1;
            if self.over_band >= self.limits.band_updates {
                self.stop(
                    Stop::Interlock(format!(
                        "Γ out of band: measured {measured:.4} g > target {target:.4} g + {:.0} % for {} updates",
                        self.limits.band_fraction * 100.0,
                        self.over_band
                    )),
                    "gamma_out_of_band",
                );
            }
        } else {
            self.over_band = 0;
        }
        self.heartbeat.beat();
        let update = ControlUpdate {
            update: self.update,
            t_s: block.t0_s,
            freq_hz: self.freq_hz,
            gamma_target_g: target,
            gamma_measured_g: measured,
            drive_volts: self.drive_volts,
            output_on: self.output_on,
            latency_us,
            late_us,
        };
        self.sink.control(update);
        if self
            .update
            .is_multiple_of(u64::from(self.limits.accel_every))
        {
            let full_scale_g = self.full_scale_g();
            self.sink.record(RecItem::Accel {
                block: block.clone(),
                full_scale_g,
            });
        }
        self.update += 1;
        self.last_return = Some(Instant::now());
        if self.stopped.is_some() {
            return Err(self.err());
        }
        Ok(block)
    }

    fn sample_rate_hz(&self) -> f64 {
        self.with_inner(|s| s.sample_rate_hz()).unwrap_or(0.0)
    }

    fn full_scale_g(&self) -> Option<f64> {
        self.with_inner(|s| s.full_scale_g()).ok().flatten()
    }
}
