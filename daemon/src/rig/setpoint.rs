//! Γ held on a shaker by the control loop ([`shaker_control::ControlLoop`]): the one law every
//! rig holds Γ with.
//!
//! [`SetpointLaw`] starts the loop (with its low-level loop check) when a drive is first asked
//! for at a frequency, moves the loop's target (the loop ramps its setpoint and approaches from
//! below), runs the loop's read–update–apply cycles, and switches off at once when the target is
//! 0. After every answer of the loop the plant's safety guard is told which Γ to watch
//! ([`LawPlant::watch_gamma_g`]: the setpoint, none during the loop check's small drive or with
//! the output off). A loop abort (band, NaN, saturation, missing samples, instrument error) ends
//! the hold with the loop's reason.
//!
//! Every rig holds Γ here, with the same loop: the simulated rig (`rig::sim::SimRig`, on the
//! simulated shaker or the daemon's guarded one) runs it between its layer's advances
//! ([`SetpointLaw::run_until`]); the synthetic rig and `[hold]` jobs feed it accelerometer blocks
//! one update at a time ([`SetpointLaw::update`]); the instrument rig feeds it the readings of a
//! lock-in that demodulates itself ([`SetpointLaw::update_lockin`], through
//! `ControlLoop::update_demodulated`). Rigs that run protocols make the law with
//! [`SetpointLaw::for_protocols`] (the loop's ramp never slower than the protocol's).

use shaker_control::demodulator::block_amplitude_g;
use shaker_control::{
    ControlConfig, ControlError, ControlLoop, ControlOutput, DemodReading, LoopState, driver,
};
use shaker_drivers::error::BasicError;
use shaker_drivers::{Accelerometer, DriveSource, ErrorKind};
use shaker_protocols::rig::RigError;
use shaker_protocols::steps::Limits;

use crate::service::guard::{GuardedShaker, Stop};
use crate::service::types::Event;

/// Instruments that demodulate the accelerometer themselves (a lock-in): the reading behind the
/// block just read.
pub trait LockInReadings {
    /// The reading behind the last block read (None before the first).
    fn last_reading(&self) -> Option<DemodReading>;
    /// The last reading needed a retry (it may predate the last drive change).
    fn last_read_retried(&self) -> bool {
        false
    }
}

/// A shaker the law holds Γ on: a drive source and an accelerometer, and the Γ a safety guard
/// around them watches.
pub trait LawPlant: DriveSource + Accelerometer {
    /// The Γ the guard is to watch from now on (0: none). A plant without a guard ignores it.
    fn watch_gamma_g(&mut self, gamma_g: f64) {
        let _ = gamma_g;
    }
}

/// The service's guard watches Γ against the loop's setpoint.
impl<S: DriveSource + Accelerometer> LawPlant for GuardedShaker<S> {
    fn watch_gamma_g(&mut self, gamma_g: f64) {
        self.target().set_gamma_g(gamma_g);
    }
}

/// The Γ a guard watches after the loop's answer `out`: the ramping setpoint; none during the
/// loop check's small trial drive, or with the output off (an abort).
fn watched_g(out: &ControlOutput) -> f64 {
    if out.state == LoopState::LoopCheck || !out.output_on {
        0.0
    } else {
        out.setpoint_g
    }
}

/// The loop's answer applied: the guard told what to watch.
fn applied<P: LawPlant>(p: &mut P, out: ControlOutput) -> ControlOutput {
    p.watch_gamma_g(watched_g(&out));
    out
}

/// The loop on one shaker.
#[derive(Debug, Default)]
pub struct SetpointLaw {
    lp: Option<ControlLoop>,
    /// The loop's settings (frequency and target are set per drive).
    base: ControlConfig,
    freq_hz: f64,
    target_g: f64,
    /// The loop's setpoint ramp rate (None: the loop's default).
    pub ramp_rate_g_per_s: Option<f64>,
    /// Last measured fundamental, g.
    pub measured_g: f64,
}

/// Why the hold stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LawError {
    #[error("control loop: {0}")]
    Loop(String),
    #[error("control loop aborted: {0}")]
    Aborted(String),
}

impl From<ControlError> for LawError {
    fn from(e: ControlError) -> Self {
        LawError::Loop(e.to_string())
    }
}

impl LawError {
    /// As a rig's error: after a stop by the guard, the guard's reason (an abort); the loop's own
    /// abort is an interlock (the drive is off), any other failure of the loop a simulation error.
    pub fn into_rig_error(self, stopped: Option<&Stop>) -> RigError {
        match (stopped, self) {
            (Some(s), _) => RigError::Aborted(s.reason()),
            (None, e @ LawError::Aborted(_)) => RigError::Interlock(e.to_string()),
            (None, LawError::Loop(m)) => RigError::Simulation(m),
        }
    }
}

impl SetpointLaw {
    /// A law whose loops start from `base` (frequency and target set per drive).
    pub fn with_config(base: ControlConfig) -> Self {
        Self {
            base,
            ..Self::default()
        }
    }
    /// The law of a rig that runs protocols within `limits`: the protocol ramps Γ, so the loop's
    /// own setpoint ramp must not be the slower one (its rate is the larger of `base`'s and the
    /// limits' fastest ramp).
    pub fn for_protocols(base: ControlConfig, limits: &Limits) -> Self {
        let mut law = Self::with_config(base);
        law.ramp_rate_g_per_s = Some(law.base.ramp_rate_g_per_s.max(limits.max_ramp_rate_g_per_s));
        law
    }
    pub fn config(&self) -> &ControlConfig {
        &self.base
    }
    pub fn target_g(&self) -> f64 {
        self.target_g
    }
    pub fn freq_hz(&self) -> f64 {
        self.freq_hz
    }
    /// The loop holds the target (setpoint there, amplitude in the settle band).
    pub fn at_target(&self) -> bool {
        self.state() == Some(LoopState::Holding)
    }
    /// The loop's state (None: no loop, the drive off).
    pub fn state(&self) -> Option<LoopState> {
        self.lp.as_ref().map(ControlLoop::state)
    }
    /// The loop's last answer (None: no loop).
    pub fn status(&self) -> Option<ControlOutput> {
        self.lp.as_ref().map(ControlLoop::status)
    }
    /// A loop was started and not switched off (it may have aborted since).
    pub fn has_loop(&self) -> bool {
        self.lp.is_some()
    }
    /// A loop is running (started, not aborted).
    pub fn running(&self) -> bool {
        self.lp.as_ref().is_some_and(ControlLoop::is_running)
    }
    /// Samples per update window of the running loop at `sample_rate_hz` (a simulated shaker's
    /// block length can match it).
    pub fn window_len(&self, sample_rate_hz: f64) -> Option<usize> {
        self.lp.as_ref().map(|l| l.window_len(sample_rate_hz))
    }

    /// Sets the target on a guarded shaker, a new loop starting on the guard's clock (see
    /// [`SetpointLaw::set_target_at`]).
    pub fn set_target<S: DriveSource + Accelerometer>(
        &mut self,
        sh: &mut GuardedShaker<S>,
        freq_hz: f64,
        target_g: f64,
    ) -> Result<(), LawError> {
        let t_s = sh.time_s();
        self.set_target_at(sh, freq_hz, target_g, t_s)
    }

    /// Sets the target (0 = drive off at once, [`SetpointLaw::switch_off`]). A running loop at
    /// the same frequency ramps its setpoint to the new target; a new frequency, or a loop that
    /// is not running, starts the loop afresh at `t_s` on the accelerometer's clock (loop check
    /// first). A loop that aborts as it starts is an error.
    pub fn set_target_at<P: LawPlant>(
        &mut self,
        p: &mut P,
        freq_hz: f64,
        target_g: f64,
        t_s: f64,
    ) -> Result<(), LawError> {
        if target_g <= 0.0 {
            let off = self.switch_off(p);
            self.target_g = target_g;
            return off;
        }
        self.target_g = target_g;
        let same_freq = (freq_hz - self.freq_hz).abs() < 1e-9;
        if same_freq
            && self.running()
            && let Some(lp) = self.lp.as_mut()
        {
            lp.set_target_g(target_g)?;
            return Ok(());
        }
        self.freq_hz = freq_hz;
        let mut cfg = ControlConfig {
            freq_hz,
            target_g,
            ..self.base.clone()
        };
        if let Some(r) = self.ramp_rate_g_per_s {
            cfg.ramp_rate_g_per_s = r;
        }
        let mut lp = ControlLoop::new(cfg)?;
        // No band check while the loop checks the plant with a small drive.
        p.watch_gamma_g(0.0);
        let out = driver::start(&mut lp, p, t_s)?;
        if let Some(r) = &out.abort_reason {
            return Err(LawError::Aborted(r.to_string()));
        }
        self.lp = Some(lp);
        Ok(())
    }

    /// Drive off at once: no loop, 0 V, output off, nothing for the guard to watch.
    pub fn switch_off<P: LawPlant>(&mut self, p: &mut P) -> Result<(), LawError> {
        self.target_g = 0.0;
        p.watch_gamma_g(0.0);
        self.lp = None;
        driver::make_safe(p)?;
        Ok(())
    }

    /// Runs the loop until `until_s` on the accelerometer's clock (or until it stops), calling
    /// `observe` after every control update, the guard told what to watch before it
    /// (`shaker_control::driver::run_for`). A loop that ends aborted is an error with its reason;
    /// without a loop nothing runs.
    pub fn run_until<P: LawPlant>(
        &mut self,
        p: &mut P,
        until_s: f64,
        mut observe: impl FnMut(&ControlOutput, &mut P),
    ) -> Result<(), LawError> {
        let Some(lp) = self.lp.as_mut() else {
            return Ok(());
        };
        driver::run_for(lp, p, until_s, |out, _lp, p| {
            p.watch_gamma_g(watched_g(out));
            observe(out, p);
        })?;
        self.aborted()
    }

    /// The loop's abort, if it aborted, as an error with its reason.
    pub fn aborted(&self) -> Result<(), LawError> {
        match &self.lp {
            Some(lp) if lp.state() == LoopState::Aborted => Err(LawError::Aborted(
                lp.abort_reason().map(|r| r.to_string()).unwrap_or_default(),
            )),
            _ => Ok(()),
        }
    }

    /// One control update; returns the measured amplitude, g.
    pub fn update<S: DriveSource + Accelerometer>(
        &mut self,
        sh: &mut GuardedShaker<S>,
    ) -> Result<f64, LawError> {
        let Some(lp) = self.lp.as_mut() else {
            // Drive off: time still passes, one block per update.
            let b = sh.read_block().map_err(|e| LawError::Loop(e.to_string()))?;
            self.measured_g = block_amplitude_g(&b, self.freq_hz);
            return Ok(self.measured_g);
        };
        let out = driver::step(lp, sh)?;
        self.answered(sh, out)
    }

    /// One control update on a lock-in's reading: the block is read through the guard (which
    /// records it and watches Γ), the lock-in's own reading behind it goes to the loop. A reading
    /// that needed a retry is not used (it may predate the last drive change): the drive is held
    /// for this update. Returns the measured amplitude, g.
    pub fn update_lockin<S: DriveSource + Accelerometer + LockInReadings>(
        &mut self,
        sh: &mut GuardedShaker<S>,
    ) -> Result<f64, LawError> {
        let read = sh.read_block();
        let Some(lp) = self.lp.as_mut() else {
            // Drive off: time still passes, one reading per update.
            let b = read.map_err(|e| LawError::Loop(e.to_string()))?;
            self.measured_g = block_amplitude_g(&b, self.freq_hz);
            return Ok(self.measured_g);
        };
        let reading = match read {
            Err(e) => Err(e),
            Ok(_) => match sh.with_inner(|s| (s.last_reading(), s.last_read_retried())) {
                Ok((_, true)) => {
                    tracing::warn!("lock-in reading needed a retry; drive held for this update");
                    return Ok(self.measured_g);
                }
                Ok((Some(r), false)) => Ok(r),
                Ok((None, false)) => Err(BasicError::new(
                    ErrorKind::Other,
                    "the instruments gave a block without a lock-in reading",
                )),
                Err(e) => Err(e),
            },
        };
        let out = driver::step_demodulated(lp, sh, reading)?;
        self.answered(sh, out)
    }

    /// After the loop's answer to one update: the guard told what to watch; an abort is
    /// recorded and ends the hold.
    fn answered<S: DriveSource + Accelerometer>(
        &mut self,
        sh: &mut GuardedShaker<S>,
        out: ControlOutput,
    ) -> Result<f64, LawError> {
        let out = applied(sh, out);
        if let Some(r) = &out.abort_reason {
            // The driver has made the drive safe; record that and why.
            sh.publish_drive_state(out.measured_g.unwrap_or(self.measured_g));
            sh.sink().event(Event::Safety {
                uid: Some(sh.sink().uid().to_owned()),
                kind: "loop_abort".into(),
                reason: format!("control loop aborted: {r}"),
                update: Some(sh.updates()),
                estop: None,
            });
            return Err(LawError::Aborted(r.to_string()));
        }
        if let Some(m) = out.measured_g {
            self.measured_g = m;
        }
        Ok(self.measured_g)
    }
}
