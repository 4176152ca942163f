//! The loop's settings and their checks.

use serde::Serialize;

use crate::error::ControlError;

/// Settings of the loop. [`ControlConfig::new`] fills in defaults suited to the simulated shaker
/// and the paper's rig (40–140 Hz, 0.5–3 g).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControlConfig {
    /// Drive frequency, Hz.
    pub freq_hz: f64,
    /// Target peak acceleration of the fundamental, g.
    pub target_g: f64,
    /// Shortest update window, s; windows are whole drive cycles.
    pub min_window_s: f64,
    /// Fraction of the remaining drive error taken per update on the way up (0 < c < 1).
    pub convergence: f64,
    /// Fraction taken on the way down (toward a lower amplitude; may be 1).
    pub convergence_down: f64,
    /// Random-walk allowance of the plant gain per update (relative standard deviation): the
    /// process noise of the gain's Kalman filter, so it follows drift.
    pub gain_walk_rel: f64,
    /// A gain change beyond this many standard deviations of the estimate is taken at once.
    pub gain_jump_sigmas: f64,
    /// Relative noise of a demodulated reading when the instrument does not report one.
    pub demod_noise_rel: f64,
    /// Setpoint ramp rate, g/s, up and down.
    pub ramp_rate_g_per_s: f64,
    /// Largest drive amplitude the loop will command, V.
    pub max_drive_volts: f64,
    /// Largest drive change per second, V/s.
    pub max_slew_volts_per_s: f64,
    /// Largest upward step per update as a fraction of the drive the target needs.
    pub max_up_step_frac: f64,
    /// Largest target the loop accepts, g (a limit checked before anything moves).
    pub max_target_g: f64,
    /// Loop-check drive, V; lowered so that a plant at the top of the plausible gain band would
    /// reach only half the target.
    pub check_drive_volts: f64,
    /// Windows measured during the loop check (the first one is discarded as settling).
    pub check_updates: u32,
    /// Plausible plant gain for the loop check, g/V: [min, max].
    pub plausible_gain_g_per_volt: [f64; 2],
    /// Relative error of the fundamental that raises a warning, %.
    pub warning_band_pct: f64,
    /// Updates the warning band must be exceeded in a row.
    pub warning_updates: u32,
    /// Relative error that aborts, %.
    pub abort_band_pct: f64,
    /// Updates the abort band must be exceeded in a row.
    pub abort_updates: u32,
    /// Relative error within which a finished ramp counts as holding, %.
    pub settle_band_pct: f64,
    /// Consecutive updates without samples (timeouts, gaps) that abort.
    pub max_missed_updates: u32,
    /// Samples after a drive change that are ignored while the plant settles, s.
    pub settle_after_change_s: f64,
    /// Accelerometer clipping level, g (samples at or above 99.9 % of it abort); None = unknown.
    pub full_scale_g: Option<f64>,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            freq_hz: 80.0,
            target_g: 0.0,
            min_window_s: 0.05,
            convergence: 0.6,
            convergence_down: 0.9,
            gain_walk_rel: 1e-4,
            gain_jump_sigmas: 4.0,
            demod_noise_rel: 0.002,
            ramp_rate_g_per_s: 1.0,
            max_drive_volts: 4.0,
            max_slew_volts_per_s: 20.0,
            max_up_step_frac: 0.1,
            max_target_g: 3.5,
            check_drive_volts: 0.05,
            check_updates: 3,
            plausible_gain_g_per_volt: [0.2, 10.0],
            warning_band_pct: 2.0,
            warning_updates: 3,
            abort_band_pct: 10.0,
            abort_updates: 3,
            settle_band_pct: 1.0,
            max_missed_updates: 1,
            settle_after_change_s: 0.0,
            full_scale_g: None,
        }
    }
}

impl ControlConfig {
    /// Defaults for holding `target_g` at `freq_hz`.
    pub fn new(freq_hz: f64, target_g: f64) -> Self {
        Self {
            freq_hz,
            target_g,
            ..Self::default()
        }
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ControlError> {
        let bad = |field: &'static str, message: String| {
            Err(ControlError::InvalidConfig { field, message })
        };
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if !pos(self.freq_hz) {
            return bad("freq_hz", format!("{} Hz must be positive", self.freq_hz));
        }
        if !pos(self.max_target_g) {
            return bad("max_target_g", "must be positive".into());
        }
        if !(self.target_g.is_finite() && (0.0..=self.max_target_g).contains(&self.target_g)) {
            return bad(
                "target_g",
                format!(
                    "{} g is outside [0, {} g] (max_target_g)",
                    self.target_g, self.max_target_g
                ),
            );
        }
        if !pos(self.min_window_s) {
            return bad("min_window_s", "must be positive".into());
        }
        if !(self.convergence > 0.0 && self.convergence < 1.0) {
            return bad(
                "convergence",
                format!("{} must be in (0, 1)", self.convergence),
            );
        }
        if !(self.convergence_down > 0.0 && self.convergence_down <= 1.0) {
            return bad(
                "convergence_down",
                format!("{} must be in (0, 1]", self.convergence_down),
            );
        }
        if !(self.gain_walk_rel.is_finite() && self.gain_walk_rel > 0.0 && self.gain_walk_rel < 1.0)
        {
            return bad(
                "gain_walk_rel",
                format!("{} must be in (0, 1)", self.gain_walk_rel),
            );
        }
        if !pos(self.gain_jump_sigmas) {
            return bad("gain_jump_sigmas", "must be positive".into());
        }
        if !pos(self.demod_noise_rel) {
            return bad("demod_noise_rel", "must be positive".into());
        }
        if !pos(self.ramp_rate_g_per_s) {
            return bad("ramp_rate_g_per_s", "must be positive".into());
        }
        if !pos(self.max_drive_volts) {
            return bad("max_drive_volts", "must be positive".into());
        }
        if !pos(self.max_slew_volts_per_s) {
            return bad("max_slew_volts_per_s", "must be positive".into());
        }
        if !pos(self.max_up_step_frac) {
            return bad("max_up_step_frac", "must be positive".into());
        }
        if !(pos(self.check_drive_volts) && self.check_drive_volts <= self.max_drive_volts) {
            return bad(
                "check_drive_volts",
                format!(
                    "{} V must be positive and at most max_drive_volts",
                    self.check_drive_volts
                ),
            );
        }
        if self.check_updates < 2 {
            return bad("check_updates", "must be at least 2".into());
        }
        let [lo, hi] = self.plausible_gain_g_per_volt;
        if !(pos(lo) && hi.is_finite() && hi > lo) {
            return bad(
                "plausible_gain_g_per_volt",
                format!("[{lo}, {hi}] must be an increasing pair of positive numbers"),
            );
        }
        if !(pos(self.warning_band_pct) && self.warning_band_pct < self.abort_band_pct) {
            return bad(
                "warning_band_pct",
                "must be positive and below abort_band_pct".into(),
            );
        }
        if !self.abort_band_pct.is_finite() {
            return bad("abort_band_pct", "must be finite".into());
        }
        if self.warning_updates == 0 || self.abort_updates == 0 {
            return bad(
                "abort_updates",
                "band hold counts must be at least 1".into(),
            );
        }
        if !pos(self.settle_band_pct) {
            return bad("settle_band_pct", "must be positive".into());
        }
        if self.max_missed_updates == 0 {
            return bad("max_missed_updates", "must be at least 1".into());
        }
        if !(self.settle_after_change_s.is_finite() && self.settle_after_change_s >= 0.0) {
            return bad("settle_after_change_s", "must be ≥ 0".into());
        }
        if let Some(fs) = self.full_scale_g {
            if !pos(fs) {
                return bad("full_scale_g", "must be positive".into());
            }
            if self.target_g >= 0.9 * fs {
                return bad(
                    "target_g",
                    format!(
                        "{} g is too close to the accelerometer's {fs} g full scale (limit 90 %)",
                        self.target_g
                    ),
                );
            }
        }
        Ok(())
    }
}
