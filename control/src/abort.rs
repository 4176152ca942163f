//! Why the loop stopped the drive: every abort reason, with a code and a message for people.

use serde::Serialize;
use shaker_drivers::ErrorKind;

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
    /// The target stayed so small that a safe check drive (half the target on the most
    /// sensitive plausible plant) is below the smallest amplitude the drive source makes.
    LoopCheckBelowDriveFloor {
        target_g: f64,
        check_volts: f64,
        min_drive_volts: f64,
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
            AbortReason::LoopCheckBelowDriveFloor { .. } => "loop_check_below_drive_floor",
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
            AbortReason::LoopCheckBelowDriveFloor {
                target_g,
                check_volts,
                min_drive_volts,
            } => write!(
                f,
                "loop check impossible: a safe check drive for the {target_g:.4} g target is at \
                 most {check_volts:.4} V, below the drive source's smallest amplitude \
                 {min_drive_volts:.4} V; refusing to drive"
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
