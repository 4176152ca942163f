//! The constant-amplitude feedback loop.
//!
//! [`ControlLoop`] is a sans-I/O state machine in the style of Sandia's Rattlesnake controller:
//! it is fed accelerometer blocks ([`ControlLoop::update`]) or already-demodulated lock-in
//! readings ([`ControlLoop::update_demodulated`], for an SR830 that reports R and θ) and answers
//! with the next drive amplitude and what it measured ([`ControlOutput`]). It never touches an
//! instrument; [`driver`] runs it against any [`DriveSource`](shaker_drivers::DriveSource) +
//! [`Accelerometer`](shaker_drivers::Accelerometer), in virtual time for the simulator.
//!
//! One update per demodulation window (whole drive cycles, ≥ 50 ms by default; [`lockin`]):
//! the plant gain K = measured/drive is estimated, filtered with a noise-aware gain (a change
//! larger than `gain_jump_sigmas` standard deviations is taken at once, smaller ones are
//! averaged), and the drive moves a fraction `convergence` of the way to setpoint/K. Because
//! the step is a fraction < 1 of the remaining error, the amplitude approaches the set point
//! monotonically from below and does not overshoot it. Before that, a low-level loop check
//! (small drive) must find K in a plausible band, else the loop refuses. The setpoint ramps to
//! the target at `ramp_rate_g_per_s`; ramping down ends with the drive at 0 and the output off.
//! Limits: drive volts, slew, upward step; warning and abort bands on the relative error, each
//! held for N updates before it counts; abort with drive → 0 on NaN, ADC saturation, stale or
//! missing samples, an instrument error, or a drive limit the target cannot be held within.

pub mod driver;
pub mod lockin;
pub mod sim;

use serde::Serialize;
use shaker_drivers::{AccelBlock, ErrorKind};

pub use driver::{Instruments, RunOutcome, make_safe, run_for, start, step};
pub use lockin::{Demodulated, LockIn, StreamFault};

/// Settings of the loop. [`ControlConfig::new`] fills in defaults suited to the simulated shaker
/// and the paper's rig (40–140 Hz, 0.5–3 g).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
#[serde(default)]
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

/// Errors of the loop's API (not aborts: those are outcomes, see [`AbortReason`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("invalid control setting `{field}`: {message}")]
    InvalidConfig {
        field: &'static str,
        message: String,
    },
    #[error("the loop is {state}, not running")]
    NotRunning { state: LoopState },
    /// The drive could not be brought to 0 V after a fault: the rig may still be shaking.
    #[error("DRIVE NOT SAFE: could not set the drive to 0 V ({kind}): {message}")]
    DriveNotSafe { kind: ErrorKind, message: String },
}

/// Where the loop is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopState {
    /// Not started; drive off.
    Idle,
    /// Small-drive check of the plant gain.
    LoopCheck,
    /// The setpoint is moving toward the target (up or down).
    Ramping,
    /// The setpoint is at the target and the amplitude within the settle band of it.
    Holding,
    /// Ramping to 0 before switching off.
    RampingDown,
    /// Ramped down; drive 0, output off.
    Stopped,
    /// Stopped by a fault or refusal; drive 0, output off.
    Aborted,
}

impl std::fmt::Display for LoopState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = match self {
            LoopState::Idle => "idle",
            LoopState::LoopCheck => "loop_check",
            LoopState::Ramping => "ramping",
            LoopState::Holding => "holding",
            LoopState::RampingDown => "ramping_down",
            LoopState::Stopped => "stopped",
            LoopState::Aborted => "aborted",
        };
        f.write_str(s)
    }
}

/// Why the loop stopped the drive.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "code", rename_all = "snake_case")]
pub enum AbortReason {
    /// The low-level loop check found an implausible plant gain: the loop refuses to run.
    LoopCheckFailed {
        gain_g_per_volt: f64,
        min_g_per_volt: f64,
        max_g_per_volt: f64,
    },
    /// The loop check's signal was too noisy to trust.
    LoopCheckNoisy {
        relative_sigma: f64,
    },
    NotANumber {
        t_s: f64,
    },
    Saturation {
        peak_g: f64,
        full_scale_g: f64,
    },
    StaleSamples {
        t0_s: f64,
        expected_t_s: f64,
    },
    MissingSamples {
        missed_updates: u32,
        detail: String,
    },
    SampleRateChanged {
        expected_hz: f64,
        got_hz: f64,
    },
    AbortBand {
        error_pct: f64,
        band_pct: f64,
        updates: u32,
    },
    DriveLimit {
        needed_volts: f64,
        limit_volts: f64,
    },
    Instrument {
        kind: ErrorKind,
        message: String,
    },
    Requested,
}

impl AbortReason {
    /// A short machine-readable name.
    pub fn code(&self) -> &'static str {
        match self {
            AbortReason::LoopCheckFailed { .. } => "loop_check_failed",
            AbortReason::LoopCheckNoisy { .. } => "loop_check_noisy",
            AbortReason::NotANumber { .. } => "not_a_number",
            AbortReason::Saturation { .. } => "saturation",
            AbortReason::StaleSamples { .. } => "stale_samples",
            AbortReason::MissingSamples { .. } => "missing_samples",
            AbortReason::SampleRateChanged { .. } => "sample_rate_changed",
            AbortReason::AbortBand { .. } => "abort_band",
            AbortReason::DriveLimit { .. } => "drive_limit",
            AbortReason::Instrument { .. } => "instrument",
            AbortReason::Requested => "requested",
        }
    }
}

impl std::fmt::Display for AbortReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            AbortReason::LoopCheckFailed {
                gain_g_per_volt,
                min_g_per_volt,
                max_g_per_volt,
            } => write!(
                f,
                "loop check failed: measured plant gain {gain_g_per_volt:.4} g/V is outside the \
                 plausible band [{min_g_per_volt}, {max_g_per_volt}] g/V (amplifier off, \
                 accelerometer unplugged or mis-scaled?); refusing to drive"
            ),
            AbortReason::LoopCheckNoisy { relative_sigma } => write!(
                f,
                "loop check failed: the accelerometer signal at the check drive is too noisy \
                 (relative sigma {:.1} %); refusing to drive",
                relative_sigma * 100.0
            ),
            AbortReason::NotANumber { t_s } => {
                write!(f, "accelerometer sample at t = {t_s:.4} s is not a number")
            }
            AbortReason::Saturation {
                peak_g,
                full_scale_g,
            } => write!(
                f,
                "accelerometer saturated: |a| reached {peak_g:.3} g of its {full_scale_g} g full \
                 scale (ADC clipping)"
            ),
            AbortReason::StaleSamples { t0_s, expected_t_s } => write!(
                f,
                "stale accelerometer samples: block starts at {t0_s:.4} s, expected {expected_t_s:.4} s"
            ),
            AbortReason::MissingSamples {
                missed_updates,
                detail,
            } => write!(
                f,
                "accelerometer dropout: no samples for {missed_updates} control update(s) ({detail})"
            ),
            AbortReason::SampleRateChanged {
                expected_hz,
                got_hz,
            } => write!(
                f,
                "accelerometer sample rate changed from {expected_hz} Hz to {got_hz} Hz"
            ),
            AbortReason::AbortBand {
                error_pct,
                band_pct,
                updates,
            } => write!(
                f,
                "amplitude error {error_pct:+.2} % outside the ±{band_pct} % abort band for \
                 {updates} updates"
            ),
            AbortReason::DriveLimit {
                needed_volts,
                limit_volts,
            } => write!(
                f,
                "target needs {needed_volts:.3} V, beyond the {limit_volts} V drive limit"
            ),
            AbortReason::Instrument { kind, message } => {
                write!(f, "instrument error ({kind}): {message}")
            }
            AbortReason::Requested => f.write_str("abort requested"),
        }
    }
}

/// An already-demodulated reading (e.g. an SR830 lock-in's R and θ, converted to g).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DemodReading {
    /// Time at the end of the reading's integration, s.
    pub t_s: f64,
    /// Fundamental amplitude, g (peak).
    pub amplitude_g: f64,
    /// Phase against the drive, rad.
    pub phase_rad: f64,
    /// THD if the instrument measures it.
    pub thd: Option<f64>,
    /// Standard deviation of `amplitude_g`, g, if known.
    pub amplitude_sigma_g: Option<f64>,
}

/// What the loop answers after each input.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControlOutput {
    /// Time of the end of the data the answer is based on, s.
    pub t_s: f64,
    /// The drive amplitude to apply now, V.
    pub drive_volts: f64,
    /// Whether the generator output should be on.
    pub output_on: bool,
    pub state: LoopState,
    pub target_g: f64,
    /// The ramping setpoint, g.
    pub setpoint_g: f64,
    /// Fundamental of the last completed window, g.
    pub measured_g: Option<f64>,
    pub phase_rad: Option<f64>,
    pub thd: Option<f64>,
    /// Filtered plant gain, g/V.
    pub gain_g_per_volt: Option<f64>,
    /// A window completed with this input.
    pub updated: bool,
    /// The warning band has been exceeded for the set number of updates.
    pub warning: bool,
    pub abort_reason: Option<AbortReason>,
    /// Control updates so far.
    pub updates: u64,
}

/// One measurement in the loop's terms.
#[derive(Debug, Clone, Copy)]
struct Measurement {
    t_s: f64,
    amplitude_g: f64,
    phase_rad: f64,
    thd: Option<f64>,
    sigma_g: f64,
}

/// The feedback loop. See the module documentation.
#[derive(Debug, Clone)]
pub struct ControlLoop {
    cfg: ControlConfig,
    state: LoopState,
    lockin: Option<LockIn>,
    drive_volts: f64,
    output_on: bool,
    setpoint_g: f64,
    gain: Option<f64>,
    /// Variance of the gain estimate, (g/V)².
    gain_var: f64,
    check_gains: Vec<(f64, f64)>,
    last: Option<Measurement>,
    last_t_s: f64,
    updates: u64,
    missed: u32,
    warn_count: u32,
    abort_count: u32,
    limit_count: u32,
    warning: bool,
    abort_reason: Option<AbortReason>,
    updated: bool,
}

impl ControlLoop {
    /// A loop for `cfg`, idle. The configuration is validated here.
    pub fn new(cfg: ControlConfig) -> Result<Self, ControlError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            state: LoopState::Idle,
            lockin: None,
            drive_volts: 0.0,
            output_on: false,
            setpoint_g: 0.0,
            gain: None,
            gain_var: 0.0,
            check_gains: Vec::new(),
            last: None,
            last_t_s: f64::NEG_INFINITY,
            updates: 0,
            missed: 0,
            warn_count: 0,
            abort_count: 0,
            limit_count: 0,
            warning: false,
            abort_reason: None,
            updated: false,
        })
    }

    pub fn config(&self) -> &ControlConfig {
        &self.cfg
    }
    pub fn state(&self) -> LoopState {
        self.state
    }
    pub fn drive_volts(&self) -> f64 {
        self.drive_volts
    }
    pub fn target_g(&self) -> f64 {
        self.cfg.target_g
    }
    pub fn setpoint_g(&self) -> f64 {
        self.setpoint_g
    }
    pub fn updates(&self) -> u64 {
        self.updates
    }
    pub fn abort_reason(&self) -> Option<&AbortReason> {
        self.abort_reason.as_ref()
    }
    /// Filtered plant gain, g/V, once the loop check has measured it.
    pub fn gain_g_per_volt(&self) -> Option<f64> {
        self.gain
    }
    /// Whether the loop is driving (loop check, ramping, holding or ramping down).
    pub fn is_running(&self) -> bool {
        matches!(
            self.state,
            LoopState::LoopCheck | LoopState::Ramping | LoopState::Holding | LoopState::RampingDown
        )
    }
    /// Whether the loop has stopped for good (ramped down or aborted).
    pub fn is_finished(&self) -> bool {
        matches!(self.state, LoopState::Stopped | LoopState::Aborted)
    }
    /// Samples per update window at `sample_rate_hz` (a simulator's block length can match it).
    pub fn window_len(&self, sample_rate_hz: f64) -> usize {
        lockin::window_len(self.cfg.freq_hz, sample_rate_hz, self.cfg.min_window_s)
    }
    /// Sets the accelerometer's clipping level (the driver takes it from the instrument).
    pub fn set_full_scale_g(&mut self, full_scale_g: Option<f64>) -> Result<(), ControlError> {
        let mut cfg = self.cfg.clone();
        cfg.full_scale_g = full_scale_g;
        cfg.validate()?;
        self.cfg = cfg;
        Ok(())
    }
    /// Caps the drive limit (the driver lowers it to what the source can produce).
    pub fn limit_drive_volts(&mut self, max_volts: f64) {
        if max_volts.is_finite() && max_volts > 0.0 {
            self.cfg.max_drive_volts = self.cfg.max_drive_volts.min(max_volts);
            self.cfg.check_drive_volts = self.cfg.check_drive_volts.min(self.cfg.max_drive_volts);
        }
    }

    /// Starts the loop check at time `t_s` (the accelerometer clock's current time): the drive
    /// goes to the check level. Allowed when idle or stopped (after a ramp down: every start
    /// checks the loop again); after an abort, [`ControlLoop::reset`] first.
    pub fn start(&mut self, t_s: f64) -> Result<ControlOutput, ControlError> {
        if !matches!(self.state, LoopState::Idle | LoopState::Stopped) {
            return Err(ControlError::NotRunning { state: self.state });
        }
        // A new sample stream: continuity is checked from its first block on.
        self.lockin = None;
        self.gain = None;
        self.last = None;
        self.setpoint_g = 0.0;
        self.missed = 0;
        self.warn_count = 0;
        self.abort_count = 0;
        self.limit_count = 0;
        self.warning = false;
        self.abort_reason = None;
        self.state = LoopState::LoopCheck;
        // Even the most sensitive plausible plant must stay at half the target during the check.
        let mut check = self.cfg.check_drive_volts;
        if self.cfg.target_g > 0.0 {
            check = check.min(0.5 * self.cfg.target_g / self.cfg.plausible_gain_g_per_volt[1]);
        }
        self.drive_volts = check;
        self.output_on = true;
        self.last_t_s = t_s;
        self.check_gains.clear();
        Ok(self.output())
    }

    /// Moves the target to `target_g` while running: the setpoint ramps there at the ramp rate;
    /// upward it is approached from below, downward from above (never crossing it). Idle or
    /// stopped: sets the target for the next start. Aborted: refused until [`ControlLoop::reset`].
    pub fn set_target_g(&mut self, target_g: f64) -> Result<(), ControlError> {
        let mut cfg = self.cfg.clone();
        cfg.target_g = target_g;
        cfg.validate()?;
        match self.state {
            LoopState::Idle | LoopState::LoopCheck | LoopState::Stopped => {}
            LoopState::Ramping | LoopState::Holding | LoopState::RampingDown => {
                self.state = LoopState::Ramping;
                self.warn_count = 0;
                self.abort_count = 0;
                self.warning = false;
            }
            LoopState::Aborted => {
                return Err(ControlError::NotRunning { state: self.state });
            }
        }
        self.cfg = cfg;
        Ok(())
    }

    /// Ramps the setpoint to 0 at the ramp rate, then switches the output off (state Stopped).
    pub fn ramp_down(&mut self) {
        match self.state {
            LoopState::Idle => self.state = LoopState::Stopped,
            LoopState::LoopCheck => {
                self.drive_volts = 0.0;
                self.output_on = false;
                self.state = LoopState::Stopped;
            }
            LoopState::Ramping | LoopState::Holding => {
                self.state = LoopState::RampingDown;
                self.warning = false;
            }
            _ => {}
        }
    }

    /// Clears an abort (an operator has seen it): back to idle, drive 0, output off. The reason
    /// stays readable in [`ControlLoop::abort_reason`] until the next start.
    pub fn reset(&mut self) {
        if self.state == LoopState::Aborted {
            self.state = LoopState::Idle;
        }
        self.drive_volts = 0.0;
        self.output_on = false;
    }

    /// Aborts: drive 0, output off, at once.
    pub fn abort(&mut self, reason: AbortReason) -> ControlOutput {
        if self.state != LoopState::Aborted {
            tracing::warn!(reason = %reason, "control loop abort");
            self.abort_reason = Some(reason);
        }
        self.state = LoopState::Aborted;
        self.drive_volts = 0.0;
        self.output_on = false;
        self.output()
    }

    /// Feeds a block of accelerometer samples.
    pub fn update(&mut self, block: &AccelBlock) -> ControlOutput {
        self.updated = false;
        if !self.is_running() {
            return self.output();
        }
        let t_end = block.t0_s + block.duration_s();
        let lockin = self.lockin.get_or_insert_with(|| {
            let mut li = LockIn::new(
                self.cfg.freq_hz,
                block.sample_rate_hz,
                self.cfg.min_window_s,
            );
            li.restart_at(self.last_t_s);
            li
        });
        let windows = match lockin.push(block) {
            Ok(w) => w,
            Err(fault) => {
                let reason = match fault {
                    StreamFault::NotANumber { t_s } => AbortReason::NotANumber { t_s },
                    StreamFault::Stale { t0_s, expected_t_s } => {
                        AbortReason::StaleSamples { t0_s, expected_t_s }
                    }
                    StreamFault::Gap { t0_s, expected_t_s } => {
                        let missed = ((t0_s - expected_t_s) / lockin.window_s()).ceil() as u32;
                        self.missed += missed.max(1);
                        if self.missed < self.cfg.max_missed_updates {
                            // Tolerated gap: restart the window after it.
                            lockin.restart_at(t0_s);
                            return self.output();
                        }
                        AbortReason::MissingSamples {
                            missed_updates: self.missed,
                            detail: format!(
                                "gap from {expected_t_s:.4} s to {t0_s:.4} s in the sample stream"
                            ),
                        }
                    }
                    StreamFault::SampleRate {
                        expected_hz,
                        got_hz,
                    } => AbortReason::SampleRateChanged {
                        expected_hz,
                        got_hz,
                    },
                };
                self.last_t_s = t_end;
                return self.abort(reason);
            }
        };
        self.last_t_s = t_end;
        let before = self.drive_volts;
        for w in windows {
            if let Some(fs) = self.cfg.full_scale_g
                && w.peak_abs_g >= 0.999 * fs
            {
                return self.abort(AbortReason::Saturation {
                    peak_g: w.peak_abs_g,
                    full_scale_g: fs,
                });
            }
            self.process(
                Measurement {
                    t_s: w.t_end_s,
                    amplitude_g: w.amplitude_g,
                    phase_rad: w.phase_rad,
                    thd: Some(w.thd),
                    sigma_g: w.amplitude_sigma_g,
                },
                before,
            );
            if !self.is_running() {
                break;
            }
        }
        if self.drive_volts != before
            && let Some(li) = self.lockin.as_mut()
        {
            li.restart_at(t_end + self.cfg.settle_after_change_s);
        }
        self.output()
    }

    /// Feeds an already-demodulated reading (one reading = one control update).
    pub fn update_demodulated(&mut self, reading: &DemodReading) -> ControlOutput {
        self.updated = false;
        if !self.is_running() {
            return self.output();
        }
        if reading.t_s.is_nan() || reading.t_s <= self.last_t_s {
            return self.abort(AbortReason::StaleSamples {
                t0_s: reading.t_s,
                expected_t_s: self.last_t_s,
            });
        }
        if !(reading.amplitude_g.is_finite() && reading.phase_rad.is_finite()) {
            return self.abort(AbortReason::NotANumber { t_s: reading.t_s });
        }
        self.last_t_s = reading.t_s;
        // The reading was taken with the drive of the last answer.
        let applied = self.drive_volts;
        let sigma = reading
            .amplitude_sigma_g
            .filter(|s| s.is_finite() && *s >= 0.0)
            .unwrap_or(self.cfg.demod_noise_rel * reading.amplitude_g.abs());
        self.process(
            Measurement {
                t_s: reading.t_s,
                amplitude_g: reading.amplitude_g,
                phase_rad: reading.phase_rad,
                thd: reading.thd,
                sigma_g: sigma,
            },
            applied,
        );
        self.output()
    }

    /// Reports that the accelerometer delivered nothing for one update (a timeout).
    pub fn report_missing(&mut self, detail: &str) -> ControlOutput {
        self.updated = false;
        if !self.is_running() {
            return self.output();
        }
        self.missed += 1;
        self.updates += 1;
        let window = self
            .lockin
            .as_ref()
            .map(|l| l.window_s())
            .unwrap_or(self.cfg.min_window_s);
        self.last_t_s += window;
        if self.missed >= self.cfg.max_missed_updates {
            return self.abort(AbortReason::MissingSamples {
                missed_updates: self.missed,
                detail: detail.to_string(),
            });
        }
        // Hold the drive; the next window starts after the hole.
        if let Some(li) = self.lockin.as_mut() {
            li.restart_at(f64::NEG_INFINITY);
        }
        self.output()
    }

    /// The loop's current answer (state, drive, last measurement), without feeding it anything.
    pub fn status(&self) -> ControlOutput {
        self.output()
    }

    fn output(&self) -> ControlOutput {
        ControlOutput {
            t_s: self.last_t_s,
            drive_volts: self.drive_volts,
            output_on: self.output_on,
            state: self.state,
            target_g: self.cfg.target_g,
            setpoint_g: self.setpoint_g,
            measured_g: self.last.map(|m| m.amplitude_g),
            phase_rad: self.last.map(|m| m.phase_rad),
            thd: self.last.and_then(|m| m.thd),
            gain_g_per_volt: self.gain,
            updated: self.updated,
            warning: self.warning,
            abort_reason: self.abort_reason.clone(),
            updates: self.updates,
        }
    }

    /// One control update from one measurement.
    /// `applied` is the drive that was in effect while `m` was measured.
    fn process(&mut self, m: Measurement, applied: f64) {
        self.updates += 1;
        self.updated = true;
        self.missed = 0;
        if !(m.amplitude_g.is_finite() && m.sigma_g.is_finite()) {
            self.abort(AbortReason::NotANumber { t_s: m.t_s });
            return;
        }
        self.last = Some(m);
        let window_s = self
            .lockin
            .as_ref()
            .map(|l| l.window_s())
            .unwrap_or(self.cfg.min_window_s);
        match self.state {
            LoopState::LoopCheck => {
                self.check_gains.push((
                    m.amplitude_g / applied,
                    m.sigma_g / m.amplitude_g.max(1e-300),
                ));
                if (self.check_gains.len() as u32) < self.cfg.check_updates {
                    return;
                }
                // The first window holds the switch-on transient: average the rest.
                let rest = &self.check_gains[1..];
                let k = rest.iter().map(|g| g.0).sum::<f64>() / rest.len() as f64;
                let rel = rest.iter().map(|g| g.1).fold(0.0, f64::max);
                let [lo, hi] = self.cfg.plausible_gain_g_per_volt;
                if !(k.is_finite() && k >= lo && k <= hi) {
                    self.abort(AbortReason::LoopCheckFailed {
                        gain_g_per_volt: k,
                        min_g_per_volt: lo,
                        max_g_per_volt: hi,
                    });
                    return;
                }
                if rel > 0.1 {
                    self.abort(AbortReason::LoopCheckNoisy {
                        relative_sigma: rel,
                    });
                    return;
                }
                let needed = self.cfg.target_g / k;
                if needed > self.cfg.max_drive_volts {
                    self.abort(AbortReason::DriveLimit {
                        needed_volts: needed,
                        limit_volts: self.cfg.max_drive_volts,
                    });
                    return;
                }
                self.gain = Some(k);
                // variance of a mean of the check windows
                let var_rel =
                    rest.iter().map(|g| g.1 * g.1).sum::<f64>() / (rest.len() as f64).powi(2);
                self.gain_var = var_rel * k * k;
                self.setpoint_g = m.amplitude_g.min(self.cfg.target_g);
                self.state = LoopState::Ramping;
                self.next_drive(m, window_s);
            }
            LoopState::Ramping | LoopState::Holding | LoopState::RampingDown => {
                self.update_gain(m, applied);
                self.next_drive(m, window_s);
                if self.is_running() {
                    self.check_bands(m);
                }
            }
            _ => {}
        }
    }

    /// Noise-aware filter of the plant gain K = measured/drive: a scalar Kalman filter whose
    /// measurement variance comes from the lock-in's noise estimate (so low-amplitude windows
    /// weigh little) and whose process noise lets it follow drift. An innovation beyond
    /// `gain_jump_sigmas` standard deviations is a real change (a gain step): it is taken at once.
    fn update_gain(&mut self, m: Measurement, applied: f64) {
        if applied <= 0.0 {
            return;
        }
        let k_new = m.amplitude_g / applied;
        let r = (m.sigma_g / applied).powi(2).max(1e-30);
        let Some(k) = self.gain else {
            self.gain = Some(k_new);
            self.gain_var = r;
            return;
        };
        let p = self.gain_var + (self.cfg.gain_walk_rel * k).powi(2);
        let innovation = k_new - k;
        if innovation.abs() > self.cfg.gain_jump_sigmas * (p + r).sqrt() {
            self.gain = Some(k_new);
            self.gain_var = r;
            return;
        }
        let g = p / (p + r);
        self.gain = Some(k + g * innovation);
        self.gain_var = (1.0 - g) * p;
    }

    fn next_drive(&mut self, m: Measurement, window_s: f64) {
        let Some(k) = self.gain.filter(|k| *k > 0.0 && k.is_finite()) else {
            self.abort(AbortReason::NotANumber { t_s: m.t_s });
            return;
        };
        // Advance the setpoint one window toward the target (or toward 0 when ramping down).
        let goal = if self.state == LoopState::RampingDown {
            0.0
        } else {
            self.cfg.target_g
        };
        let step = self.cfg.ramp_rate_g_per_s * window_s;
        self.setpoint_g = if self.setpoint_g < goal {
            (self.setpoint_g + step).min(goal)
        } else {
            (self.setpoint_g - step).max(goal)
        };
        let d = self.drive_volts;
        let wanted = self.setpoint_g / k;
        let mut next = if wanted > d {
            let up = self.cfg.convergence * (wanted - d);
            let cap = self.cfg.max_up_step_frac * self.cfg.target_g.max(self.setpoint_g) / k;
            d + up.min(cap)
        } else {
            d + self.cfg.convergence_down * (wanted - d)
        };
        let slew = self.cfg.max_slew_volts_per_s * window_s;
        next = next.clamp(d - slew, d + slew);
        if next > self.cfg.max_drive_volts {
            next = self.cfg.max_drive_volts;
        }
        next = next.max(0.0);
        // A target the drive limit cannot reach: hold at the limit for a few updates (drift may
        // reverse), then abort.
        if wanted > self.cfg.max_drive_volts {
            self.limit_count += 1;
            if self.limit_count >= self.cfg.abort_updates {
                self.abort(AbortReason::DriveLimit {
                    needed_volts: wanted,
                    limit_volts: self.cfg.max_drive_volts,
                });
                return;
            }
        } else {
            self.limit_count = 0;
        }
        if !next.is_finite() {
            self.abort(AbortReason::NotANumber { t_s: m.t_s });
            return;
        }
        self.drive_volts = next;
        if self.state == LoopState::RampingDown && self.setpoint_g <= 0.0 {
            self.drive_volts = 0.0;
            self.output_on = false;
            self.state = LoopState::Stopped;
            return;
        }
        if self.state == LoopState::Ramping
            && self.setpoint_g == self.cfg.target_g
            && self.cfg.target_g > 0.0
            && ((m.amplitude_g - self.cfg.target_g) / self.cfg.target_g).abs() * 100.0
                <= self.cfg.settle_band_pct
        {
            self.state = LoopState::Holding;
        }
    }

    fn check_bands(&mut self, m: Measurement) {
        if self.state != LoopState::Holding || self.cfg.target_g <= 0.0 {
            self.warn_count = 0;
            self.abort_count = 0;
            self.warning = false;
            return;
        }
        let err_pct = (m.amplitude_g - self.cfg.target_g) / self.cfg.target_g * 100.0;
        if err_pct.abs() > self.cfg.warning_band_pct {
            self.warn_count += 1;
        } else {
            self.warn_count = 0;
        }
        self.warning = self.warn_count >= self.cfg.warning_updates;
        if err_pct.abs() > self.cfg.abort_band_pct {
            self.abort_count += 1;
            if self.abort_count >= self.cfg.abort_updates {
                self.abort(AbortReason::AbortBand {
                    error_pct: err_pct,
                    band_pct: self.cfg.abort_band_pct,
                    updates: self.abort_count,
                });
            }
        } else {
            self.abort_count = 0;
        }
    }
}

#[cfg(test)]
mod tests;
