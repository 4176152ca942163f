//! Holding a target on the simulated shaker in virtual time, and the figures of merit the
//! `shaker sim control` command reports (measured on the shaker's *true* plate acceleration).

use serde::Serialize;
use shaker_sim::shaker::{GainStep, ShakerParams, SimShaker, TruthSample};

use shaker_control::{ControlConfig, ControlError, ControlLoop, LoopState, driver};

/// One simulated control run.
#[derive(Debug, Clone, PartialEq)]
pub struct SimControlSpec {
    pub control: ControlConfig,
    pub shaker: ShakerParams,
    pub duration_s: f64,
    pub seed: u64,
}

impl SimControlSpec {
    /// The defaults `shaker sim control` runs with: simulated shaker defaults (0.01 g RMS noise
    /// at 10 kS/s), loop defaults, holding `accel_g` at `freq_hz` for `duration_s`.
    pub fn new(freq_hz: f64, accel_g: f64, duration_s: f64, seed: u64) -> Self {
        Self {
            control: ControlConfig::new(freq_hz, accel_g),
            shaker: ShakerParams::default(),
            duration_s,
            seed,
        }
    }
}

/// Figures of merit of a run; the JSON keys of `shaker sim control --json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimControlReport {
    /// First time from which the true fundamental stays within ±1 % of the target (the 0.5 s
    /// after a gain step excluded); null if it never does.
    pub settle_time_s: Option<f64>,
    /// Largest excess of the true amplitude over the target, from the start until 1 s after
    /// settling (the whole run if it never settles), %; 0 if it never exceeds it.
    pub overshoot_pct: f64,
    /// RMS of the true amplitude's relative error after settling, excluding 0.5 s after a gain
    /// step, %.
    pub rms_error_pct: Option<f64>,
    /// Largest |relative error| over the same samples, %.
    pub max_error_pct: Option<f64>,
    pub aborted: bool,
    /// Why the loop aborted (human-readable), or null.
    pub abort_reason: Option<String>,
    /// Machine-readable abort code, or null.
    pub abort_code: Option<String>,
    /// Drive amplitude at the amplifier input at the end, V (0 when the output is off).
    pub final_drive_volts: f64,
    /// Control updates.
    pub updates: u64,
    /// Wall-clock time of the simulation, s.
    pub wall_time_s: f64,
    // --- the run's settings and final state:
    pub freq_hz: f64,
    pub target_g: f64,
    pub simulated_s: f64,
    pub final_state: LoopState,
    /// True fundamental over the last drive cycle, g.
    pub final_true_g: f64,
    /// Loop's last measured fundamental, g.
    pub final_measured_g: Option<f64>,
    /// Loop's last THD figure, %.
    pub final_thd_pct: Option<f64>,
    /// Time the setpoint ramp reached the target, s.
    pub ramp_end_s: Option<f64>,
    /// settle_time_s − ramp_end_s.
    pub settle_after_ramp_s: Option<f64>,
    /// Plant gain found by the loop check, g/V.
    pub loop_check_gain_g_per_volt: Option<f64>,
    /// Time from the gain step until the true amplitude is within ±0.1 % of the target and
    /// stays there for 1 s (or to the end of the run), s.
    pub gain_step_recovery_s: Option<f64>,
    /// Largest excess over the target within 2 s after the gain step, %.
    pub gain_step_overshoot_pct: Option<f64>,
    /// Time the loop aborted, s.
    pub abort_time_s: Option<f64>,
    /// Control updates from the dropout start to the abort (inclusive).
    pub updates_after_dropout: Option<u64>,
}

/// Runs `spec` to its end (or to an abort) and measures it.
pub fn run_sim_control(spec: &SimControlSpec) -> Result<SimControlReport, ControlError> {
    let wall = std::time::Instant::now();
    let mut shaker = SimShaker::new(spec.shaker.clone(), spec.seed).map_err(|e| {
        ControlError::InvalidConfig {
            field: e.field,
            message: e.message,
        }
    })?;
    let mut lp = ControlLoop::new(spec.control.clone())?;
    shaker.set_block_len(lp.window_len(shaker.params().sample_rate_hz));
    shaker.set_record_truth(true);
    let target = spec.control.target_g;
    let mut truth: Vec<TruthSample> = Vec::new();
    let mut ramp_end_s = None;
    let mut check_gain = None;
    let mut abort_time_s = None;
    let mut updates_at_dropout = None;
    let dropout_at = spec.shaker.dropout_at_s;
    driver::start(&mut lp, &mut shaker, 0.0)?;
    let outcome = driver::run_for(&mut lp, &mut shaker, spec.duration_s, |out, lp, sim| {
        truth.extend(sim.drain_truth());
        if check_gain.is_none() && out.state != LoopState::LoopCheck {
            check_gain = lp.gain_g_per_volt();
        }
        if ramp_end_s.is_none()
            && matches!(out.state, LoopState::Ramping | LoopState::Holding)
            && out.setpoint_g >= target
        {
            ramp_end_s = Some(out.t_s);
        }
        if let Some(t) = dropout_at
            && updates_at_dropout.is_none()
            && out.t_s > t
        {
            // the update count before the first update that ended after the dropout
            updates_at_dropout = Some(out.updates.saturating_sub(1));
        }
        if out.state == LoopState::Aborted && abort_time_s.is_none() {
            abort_time_s = Some(out.t_s);
        }
    })?;
    truth.extend(shaker.drain_truth());
    let last = outcome.last;
    let step = spec.shaker.gain_step;
    let m = metrics(&truth, target, step);
    let aborted = last.state == LoopState::Aborted;
    let final_drive_volts = shaker.effective_drive_volts();
    Ok(SimControlReport {
        settle_time_s: m.settle_time_s,
        overshoot_pct: m.overshoot_pct,
        rms_error_pct: m.rms_error_pct,
        max_error_pct: m.max_error_pct,
        aborted,
        abort_reason: last.abort_reason.as_ref().map(|r| r.to_string()),
        abort_code: last.abort_reason.as_ref().map(|r| r.code().to_string()),
        final_drive_volts,
        updates: lp.updates(),
        wall_time_s: wall.elapsed().as_secs_f64(),
        freq_hz: spec.control.freq_hz,
        target_g: target,
        simulated_s: shaker.time_s(),
        final_state: last.state,
        final_true_g: shaker.true_fundamental_g(),
        final_measured_g: last.measured_g,
        final_thd_pct: last.thd.map(|t| t * 100.0),
        ramp_end_s,
        settle_after_ramp_s: m.settle_time_s.zip(ramp_end_s).map(|(s, r)| s - r),
        loop_check_gain_g_per_volt: check_gain,
        gain_step_recovery_s: m.step_recovery_s,
        gain_step_overshoot_pct: m.step_overshoot_pct,
        abort_time_s,
        updates_after_dropout: updates_at_dropout
            .filter(|_| aborted)
            .map(|u| lp.updates() - u),
    })
}

/// Figures computed from the per-cycle truth.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TruthMetrics {
    pub settle_time_s: Option<f64>,
    pub overshoot_pct: f64,
    pub rms_error_pct: Option<f64>,
    pub max_error_pct: Option<f64>,
    pub step_recovery_s: Option<f64>,
    pub step_overshoot_pct: Option<f64>,
}

/// Settle time, overshoot and rms error of the per-cycle true amplitudes. Errors are relative to
/// the target, in %.
pub fn metrics(truth: &[TruthSample], target_g: f64, step: Option<GainStep>) -> TruthMetrics {
    let mut m = TruthMetrics::default();
    if truth.is_empty() || target_g <= 0.0 {
        return m;
    }
    let err = |s: &TruthSample| (s.amplitude_g - target_g) / target_g * 100.0;
    let excluded = |t: f64| step.is_some_and(|st| t >= st.at_s && t < st.at_s + 0.5);
    // Settle: just after the last out-of-band (non-excluded) cycle.
    let last_bad = truth
        .iter()
        .rposition(|s| !excluded(s.t_s) && err(s).abs() > 1.0);
    m.settle_time_s = match last_bad {
        None => Some(truth[0].t_s),
        Some(i) if i + 1 < truth.len() => Some(truth[i + 1].t_s),
        Some(_) => None,
    };
    let over_until = m.settle_time_s.map(|t| t + 1.0).unwrap_or(f64::INFINITY);
    m.overshoot_pct = truth
        .iter()
        .filter(|s| s.t_s <= over_until)
        .map(err)
        .fold(0.0, f64::max);
    if let Some(ts) = m.settle_time_s {
        let errs: Vec<f64> = truth
            .iter()
            .filter(|s| s.t_s >= ts && !excluded(s.t_s))
            .map(err)
            .collect();
        if !errs.is_empty() {
            let ms = errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64;
            m.rms_error_pct = Some(ms.sqrt());
            m.max_error_pct = Some(errs.iter().map(|e| e.abs()).fold(0.0, f64::max));
        }
    }
    if let Some(st) = step {
        let after: Vec<&TruthSample> = truth.iter().filter(|s| s.t_s >= st.at_s).collect();
        if !after.is_empty() {
            m.step_overshoot_pct = Some(
                after
                    .iter()
                    .filter(|s| s.t_s <= st.at_s + 2.0)
                    .map(|s| err(s))
                    .fold(0.0, f64::max),
            );
            let end = truth.last().map(|s| s.t_s).unwrap_or(0.0);
            // first in-band sample after which it stays in band for 1 s
            'outer: for (i, s) in after.iter().enumerate() {
                if err(s).abs() > 0.1 {
                    continue;
                }
                let hold_until = (s.t_s + 1.0).min(end);
                for later in &after[i..] {
                    if later.t_s > hold_until {
                        break;
                    }
                    if err(later).abs() > 0.1 {
                        continue 'outer;
                    }
                }
                m.step_recovery_s = Some(s.t_s - st.at_s);
                break;
            }
        }
    }
    m
}
