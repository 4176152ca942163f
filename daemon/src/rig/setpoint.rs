//! Γ held on a guarded shaker by the control loop ([`shaker_control::ControlLoop`]).
//!
//! [`SetpointLaw`] is the service's handle on the loop: it starts the loop (with its low-level
//! loop check) when a drive is first asked for at a frequency, moves the loop's target (the loop
//! ramps its setpoint and approaches from below), runs one read–update–apply cycle per control
//! update through the guard, and switches off at once when the target is 0. A loop abort (band,
//! NaN, saturation, missing samples, instrument error) ends the hold with the loop's reason.
//!
//! Both backends hold Γ here, with the same loop: [`SetpointLaw::update`] feeds it accelerometer
//! blocks (the simulated shaker), [`SetpointLaw::update_lockin`] the readings of a lock-in that
//! demodulates itself (the instruments, through `ControlLoop::update_demodulated`).

use shaker_control::demodulator::block_amplitude_g;
use shaker_control::{
    ControlConfig, ControlError, ControlLoop, ControlOutput, DemodReading, LoopState, driver,
};
use shaker_drivers::error::BasicError;
use shaker_drivers::{Accelerometer, DriveSource, ErrorKind};
use shaker_protocols::rig::RigError;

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
        self.lp
            .as_ref()
            .is_some_and(|l| l.state() == LoopState::Holding)
    }

    fn running(&self) -> bool {
        self.lp.as_ref().is_some_and(ControlLoop::is_running)
    }

    /// Sets the target (0 = drive off at once). A new frequency, or a loop that is not running,
    /// starts the loop afresh (loop check first).
    pub fn set_target<S: DriveSource + Accelerometer>(
        &mut self,
        sh: &mut GuardedShaker<S>,
        freq_hz: f64,
        target_g: f64,
    ) -> Result<(), LawError> {
        self.target_g = target_g;
        if target_g <= 0.0 {
            sh.target().set_gamma_g(0.0);
            self.lp = None;
            driver::make_safe(sh)?;
            return Ok(());
        }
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
        sh.target().set_gamma_g(0.0);
        let t_s = sh.time_s();
        let out = driver::start(&mut lp, sh, t_s)?;
        if let Some(r) = &out.abort_reason {
            return Err(LawError::Aborted(r.to_string()));
        }
        self.lp = Some(lp);
        Ok(())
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

    /// After the loop's answer: an abort is recorded and ends the hold; otherwise the guard
    /// watches Γ against the loop's setpoint (not during the loop check's small drive).
    fn answered<S: DriveSource + Accelerometer>(
        &mut self,
        sh: &mut GuardedShaker<S>,
        out: ControlOutput,
    ) -> Result<f64, LawError> {
        if let Some(r) = &out.abort_reason {
            // The driver has made the drive safe; record that and why.
            sh.target().set_gamma_g(0.0);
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
        let watched = if out.state == LoopState::LoopCheck {
            0.0
        } else {
            out.setpoint_g
        };
        sh.target().set_gamma_g(watched);
        Ok(self.measured_g)
    }
}
