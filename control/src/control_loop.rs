//! The loop's state machine: [`ControlLoop`] takes accelerometer blocks or demodulated readings,
//! checks the stream, runs the update law ([`crate::law`]) once per window and moves between
//! the states of [`LoopState`]; every fault ends in [`LoopState::Aborted`] with the drive at 0.

use shaker_drivers::AccelBlock;

use crate::abort::AbortReason;
use crate::config::ControlConfig;
use crate::demodulator::{self, Demodulator, StreamFault};
use crate::error::ControlError;
use crate::law::{self, Bands, GainFilter};
use crate::signals::{ControlOutput, DemodReading, Measurement};
use crate::state::LoopState;

/// The feedback loop. See the module documentation.
#[derive(Debug, Clone)]
pub struct ControlLoop {
    cfg: ControlConfig,
    state: LoopState,
    demod: Option<Demodulator>,
    drive_volts: f64,
    output_on: bool,
    setpoint_g: f64,
    gain: GainFilter,
    check_gains: Vec<(f64, f64)>,
    /// The smallest nonzero drive the source makes, V (0: none; see [`Self::set_min_drive_volts`]).
    min_drive_volts: f64,
    /// The loop check waits, drive off, for a target whose safe check drive the source can make:
    /// updates since the target last changed (None: not waiting).
    check_wait: Option<u32>,
    last: Option<Measurement>,
    last_t_s: f64,
    updates: u64,
    missed: u32,
    bands: Bands,
    /// Updates in a row at which the target needed more than the drive limit.
    limit_count: u32,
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
            demod: None,
            drive_volts: 0.0,
            output_on: false,
            setpoint_g: 0.0,
            gain: GainFilter::default(),
            check_gains: Vec::new(),
            min_drive_volts: 0.0,
            check_wait: None,
            last: None,
            last_t_s: f64::NEG_INFINITY,
            updates: 0,
            missed: 0,
            bands: Bands::default(),
            limit_count: 0,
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
        self.gain.gain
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
        demodulator::window_len(self.cfg.freq_hz, sample_rate_hz, self.cfg.min_window_s)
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

    /// Sets the smallest nonzero amplitude the drive source makes (a generator's floor; the
    /// driver takes it from the instrument). A loop check drive below it would not be made (or
    /// would be made larger than asked), so the check waits for a target that allows one.
    pub fn set_min_drive_volts(&mut self, min_volts: f64) {
        if min_volts.is_finite() && min_volts >= 0.0 {
            self.min_drive_volts = min_volts;
        }
    }

    /// The loop check's drive for the current target: the configured level, lowered so that even
    /// the most sensitive plausible plant stays at half the target.
    fn check_level_volts(&self) -> f64 {
        let mut check = self.cfg.check_drive_volts;
        if self.cfg.target_g > 0.0 {
            check = check.min(0.5 * self.cfg.target_g / self.cfg.plausible_gain_g_per_volt[1]);
        }
        check
    }

    /// Puts the check drive on, or, if the source cannot make it (below its floor), keeps the
    /// drive off and waits for a larger target: a Γ the source cannot make safely is approached
    /// from below by not making it.
    fn arm_check(&mut self) {
        let check = self.check_level_volts();
        self.check_gains.clear();
        if check < self.min_drive_volts {
            self.drive_volts = 0.0;
            self.output_on = false;
            self.check_wait = Some(0);
        } else {
            self.drive_volts = check;
            self.output_on = true;
            self.check_wait = None;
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
        self.demod = None;
        self.gain = GainFilter::default();
        self.last = None;
        self.setpoint_g = 0.0;
        self.missed = 0;
        self.bands.clear();
        self.limit_count = 0;
        self.abort_reason = None;
        self.state = LoopState::LoopCheck;
        self.arm_check();
        self.last_t_s = t_s;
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
                self.bands.clear();
            }
            LoopState::Aborted => {
                return Err(ControlError::NotRunning { state: self.state });
            }
        }
        let changed = cfg.target_g != self.cfg.target_g;
        self.cfg = cfg;
        if changed && self.state == LoopState::LoopCheck && self.check_wait.is_some() {
            self.arm_check();
        }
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
                self.bands.warning = false;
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
        let demod = self.demod.get_or_insert_with(|| {
            let mut li = Demodulator::new(
                self.cfg.freq_hz,
                block.sample_rate_hz,
                self.cfg.min_window_s,
            );
            li.restart_at(self.last_t_s);
            li
        });
        let windows = match demod.push(block) {
            Ok(w) => w,
            Err(fault) => {
                let reason = match fault {
                    StreamFault::NotANumber { t_s } => AbortReason::NotANumber { t_s },
                    StreamFault::Stale { t0_s, expected_t_s } => {
                        AbortReason::StaleSamples { t0_s, expected_t_s }
                    }
                    StreamFault::Gap { t0_s, expected_t_s } => {
                        let missed = ((t0_s - expected_t_s) / demod.window_s()).ceil() as u32;
                        self.missed += missed.max(1);
                        if self.missed < self.cfg.max_missed_updates {
                            // Tolerated gap: restart the window after it.
                            demod.restart_at(t0_s);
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
            && let Some(li) = self.demod.as_mut()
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
            .demod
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
        if let Some(li) = self.demod.as_mut() {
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
            measured_sigma_g: self.last.map(|m| m.sigma_g),
            thd: self.last.and_then(|m| m.thd),
            gain_g_per_volt: self.gain.gain,
            updated: self.updated,
            warning: self.bands.warning,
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
            .demod
            .as_ref()
            .map(|l| l.window_s())
            .unwrap_or(self.cfg.min_window_s);
        match self.state {
            LoopState::LoopCheck => {
                if let Some(waited) = self.check_wait.as_mut() {
                    // Drive off until the target allows a check drive the source makes; a
                    // target that stays too small is refused.
                    *waited += 1;
                    if *waited >= self.cfg.abort_updates {
                        self.abort(AbortReason::LoopCheckBelowDriveFloor {
                            target_g: self.cfg.target_g,
                            check_volts: self.check_level_volts(),
                            min_drive_volts: self.min_drive_volts,
                        });
                    }
                    return;
                }
                tracing::debug!(
                    t_s = m.t_s,
                    amplitude_g = m.amplitude_g,
                    sigma_g = m.sigma_g,
                    applied_volts = applied,
                    gain_g_per_volt = m.amplitude_g / applied,
                    target_g = self.cfg.target_g,
                    "loop check window"
                );
                self.check_gains.push((
                    m.amplitude_g / applied,
                    m.sigma_g / m.amplitude_g.max(1e-300),
                ));
                if (self.check_gains.len() as u32) < self.cfg.check_updates {
                    return;
                }
                match law::loop_check(&self.check_gains, &self.cfg) {
                    Err(reason) => {
                        self.abort(reason);
                    }
                    Ok(check) => {
                        self.gain = GainFilter::from_check(check);
                        self.setpoint_g = m.amplitude_g.min(self.cfg.target_g);
                        self.state = LoopState::Ramping;
                        self.next_drive(m, window_s);
                    }
                }
            }
            LoopState::Ramping | LoopState::Holding | LoopState::RampingDown => {
                self.gain
                    .update(&self.cfg, m.amplitude_g, m.sigma_g, applied);
                self.next_drive(m, window_s);
                if self.is_running() {
                    self.check_bands(m);
                }
            }
            _ => {}
        }
    }

    /// Setpoint and drive for the next window, and the transitions they bring: a target beyond
    /// the drive limit held for `abort_updates` aborts, a finished ramp down stops, a ramp that
    /// reached the target within the settle band holds.
    fn next_drive(&mut self, m: Measurement, window_s: f64) {
        let Some(k) = self.gain.gain.filter(|k| *k > 0.0 && k.is_finite()) else {
            self.abort(AbortReason::NotANumber { t_s: m.t_s });
            return;
        };
        // Advance the setpoint one window toward the target (or toward 0 when ramping down).
        let goal = if self.state == LoopState::RampingDown {
            0.0
        } else {
            self.cfg.target_g
        };
        self.setpoint_g =
            law::advance_setpoint(self.setpoint_g, goal, self.cfg.ramp_rate_g_per_s * window_s);
        let step = law::next_drive(&self.cfg, self.drive_volts, self.setpoint_g, k, window_s);
        // A target the drive limit cannot reach: hold at the limit for a few updates (drift may
        // reverse), then abort.
        if step.wanted_volts > self.cfg.max_drive_volts {
            self.limit_count += 1;
            if self.limit_count >= self.cfg.abort_updates {
                self.abort(AbortReason::DriveLimit {
                    needed_volts: step.wanted_volts,
                    limit_volts: self.cfg.max_drive_volts,
                });
                return;
            }
        } else {
            self.limit_count = 0;
        }
        if !step.volts.is_finite() {
            self.abort(AbortReason::NotANumber { t_s: m.t_s });
            return;
        }
        self.drive_volts = step.volts;
        if self.state == LoopState::RampingDown && self.setpoint_g <= 0.0 {
            self.drive_volts = 0.0;
            self.output_on = false;
            self.state = LoopState::Stopped;
            return;
        }
        if self.state == LoopState::Ramping
            && self.setpoint_g == self.cfg.target_g
            && law::within_settle_band(&self.cfg, m.amplitude_g)
        {
            self.state = LoopState::Holding;
        }
    }

    fn check_bands(&mut self, m: Measurement) {
        if self.state != LoopState::Holding || self.cfg.target_g <= 0.0 {
            self.bands.clear();
            return;
        }
        if let Some(reason) = self.bands.check(&self.cfg, m.amplitude_g) {
            self.abort(reason);
        }
    }
}
