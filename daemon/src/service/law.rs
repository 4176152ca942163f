//! The service's set-point law: holds Γ on a guarded shaker, one update per accelerometer block.
//!
//! A multiplicative gain-estimate update with a convergence factor: after each block the plant's
//! gain (g per volt) is re-estimated as `gain += c (a/v − gain)`, and the drive set to
//! `target / gain`. Targets are changed by the caller in small steps from below (ramps), and the
//! drive never exceeds what the current gain estimate says the target needs, so the law does not
//! overshoot. A low-level loop check precedes the first drive: a small drive must give a
//! plausible response, else the law refuses. This is the daemon's own minimal law, used to run
//! jobs on the simulated shaker; the full loop (lock-in over whole cycles, slew limits, warning
//! and abort bands) is `shaker_daemon::control`.

use shaker_drivers::error::BasicError;
use shaker_drivers::{Accelerometer, DriveSource};

use super::guard::{GuardedShaker, demod_amplitude_g};

/// State of the law on one shaker.
#[derive(Debug, Clone)]
pub struct SetpointLaw {
    pub convergence: f64,
    freq_hz: f64,
    gain_g_per_volt: Option<f64>,
    drive_volts: f64,
    target_g: f64,
    /// The target the drive is computed for: follows `target_g` upwards at most `slew_g` per
    /// update (so a step in the target is approached from below), downwards at once.
    effective_g: f64,
    /// Largest rise of the effective target per update, g.
    pub slew_g: f64,
    output_on: bool,
    /// Last measured fundamental, g.
    pub measured_g: f64,
}

/// Why the law stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LawError {
    #[error("{0}")]
    Instrument(#[from] BasicError),
    #[error("loop check: {0}")]
    LoopCheck(String),
}

impl Default for SetpointLaw {
    fn default() -> Self {
        Self {
            convergence: 0.5,
            freq_hz: 0.0,
            gain_g_per_volt: None,
            drive_volts: 0.0,
            target_g: 0.0,
            effective_g: 0.0,
            slew_g: 0.05,
            output_on: false,
            measured_g: 0.0,
        }
    }
}

impl SetpointLaw {
    pub fn target_g(&self) -> f64 {
        self.target_g
    }
    pub fn freq_hz(&self) -> f64 {
        self.freq_hz
    }
    /// The drive aims at the full target (the slew from below is over).
    pub fn at_target(&self) -> bool {
        self.effective_g >= self.target_g
    }

    /// Sets the target (0 = off). A new frequency redoes the loop check.
    pub fn set_target<S: DriveSource + Accelerometer>(
        &mut self,
        sh: &mut GuardedShaker<S>,
        freq_hz: f64,
        target_g: f64,
    ) -> Result<(), LawError> {
        if (freq_hz - self.freq_hz).abs() > 1e-9 {
            sh.set_amplitude_volts(0.0)?;
            sh.set_frequency_hz(freq_hz)?;
            self.freq_hz = freq_hz;
            self.gain_g_per_volt = None;
            self.drive_volts = 0.0;
        }
        self.target_g = target_g;
        if target_g <= 0.0 {
            sh.target().set_gamma_g(0.0);
            sh.set_amplitude_volts(0.0)?;
            sh.set_output(false)?;
            self.drive_volts = 0.0;
            self.effective_g = 0.0;
            self.output_on = false;
            return Ok(());
        }
        if target_g < self.effective_g {
            self.effective_g = target_g;
        }
        if self.gain_g_per_volt.is_none() {
            self.loop_check(sh)?;
        } else if !self.output_on {
            sh.set_amplitude_volts(0.0)?;
            sh.set_output(true)?;
            self.output_on = true;
            self.drive_volts = 0.0;
        }
        Ok(())
    }

    fn loop_check<S: DriveSource + Accelerometer>(
        &mut self,
        sh: &mut GuardedShaker<S>,
    ) -> Result<(), LawError> {
        // Small enough to stay below any Γ a protocol asks for (a few hundredths of a g).
        let v0 = 0.005 * sh.max_amplitude_volts();
        // No band check while the loop is being checked.
        sh.target().set_gamma_g(0.0);
        sh.set_amplitude_volts(v0)?;
        sh.set_output(true)?;
        let mut gain = 0.0;
        // A few blocks for the plant's transient to pass.
        for _ in 0..6 {
            let b = sh.read_block()?;
            gain = demod_amplitude_g(&b, self.freq_hz) / v0;
        }
        if !(gain.is_finite() && gain > 1e-4) {
            let _ = sh.set_amplitude_volts(0.0);
            let _ = sh.set_output(false);
            return Err(LawError::LoopCheck(format!(
                "{v0:.3} V gives {:.5} g at {} Hz; the shaker does not respond",
                gain * v0,
                self.freq_hz
            )));
        }
        self.gain_g_per_volt = Some(gain);
        self.drive_volts = v0;
        self.effective_g = gain * v0;
        self.output_on = true;
        Ok(())
    }

    /// One control update: reads a block, re-estimates the gain, sets the drive.
    pub fn update<S: DriveSource + Accelerometer>(
        &mut self,
        sh: &mut GuardedShaker<S>,
    ) -> Result<f64, LawError> {
        let b = sh.read_block()?;
        let a = demod_amplitude_g(&b, self.freq_hz);
        self.measured_g = a;
        if self.target_g <= 0.0 {
            return Ok(a);
        }
        let Some(mut gain) = self.gain_g_per_volt else {
            return Ok(a);
        };
        // Re-estimate only from a drive big enough to be above the noise.
        if a > 0.02 && self.drive_volts > 0.0 {
            gain += self.convergence * (a / self.drive_volts - gain);
        }
        self.gain_g_per_volt = Some(gain);
        self.effective_g = (self.effective_g + self.slew_g).min(self.target_g);
        self.drive_volts = (self.effective_g / gain).clamp(0.0, sh.max_amplitude_volts());
        // The guard watches Γ against what the drive now aims at.
        sh.target().set_gamma_g(self.effective_g);
        sh.set_amplitude_volts(self.drive_volts)?;
        Ok(a)
    }
}
