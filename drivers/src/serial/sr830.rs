//! Stanford Research Systems SR830 DSP lock-in amplifier over RS-232.
//!
//! Commands used (SR830 manual, ch. 5): `*IDN?`, `OUTX 0` (replies on RS-232), `*CLS`,
//! `FMOD i` (0 external reference, 1 internal), `FREQ f` / `FREQ?` (reference and sine-out
//! frequency, Hz), `SLVL v` / `SLVL?` (sine-out amplitude, **V rms**, 0.004–5.000), `SENS i` /
//! `SENS?` (full scale 2 nV … 1 V rms in a 1-2-5 sequence, i = 0…26), `OFLT i` / `OFLT?` (time
//! constant 10 µs … 30 ks in a 1-3 sequence, i = 0…19), `SNAP? 1,2,3,4` (X, Y, R in V rms and θ
//! in degrees, taken at one instant), `LIAS?` (status byte: bit 0 input overload, 1 filter
//! overload, 2 output overload, 3 reference unlock; reading clears it), `*STB?`.
//!
//! The SR830 replies with a CR terminator. It never answers a set command, so every setting is
//! read back and compared. `SNAP? 1,2,3,4` carries its own check: R must equal √(X² + Y²) and θ
//! must equal atan2(Y, X), so a reply that lost or changed a digit in transit is caught and
//! re-read rather than fed to the loop.
//!
//! As a drive source the SR830's sine output has no off switch: its smallest amplitude is
//! 4 mV rms. `set_output(false)` sets that minimum; a rig that drives the amplifier from the SR830
//! needs the amplifier's own enable for a true 0 V (the function generator has `OUTP OFF`).

use std::f64::consts::SQRT_2;
use std::thread;
use std::time::{Duration, Instant};

use super::link::{LinkConfig, SerialLink};
use super::lockin::{LockIn, LockInReading};
use super::parse::{self, Identity, ParseError};
use super::{SerialError, check_range, close};
use crate::drive::DriveSource;

/// Full-scale sensitivity of `SENS i`, in V rms.
pub fn sensitivity_v(index: u8) -> f64 {
    let mantissa = [2.0, 5.0, 10.0][index as usize % 3];
    mantissa * 1e-9 * 10f64.powi(index as i32 / 3)
}

/// Time constant of `OFLT i`, in s.
pub fn time_constant_s(index: u8) -> f64 {
    let mantissa = [1.0, 3.0][index as usize % 2];
    mantissa * 1e-5 * 10f64.powi(index as i32 / 2)
}

/// Largest `SENS` index (1 V rms).
pub const MAX_SENS: u8 = 26;
/// Largest `OFLT` index (30 ks).
pub const MAX_OFLT: u8 = 19;
/// Sine-out amplitude limits, V rms.
pub const SLVL_MIN_VRMS: f64 = 0.004;
pub const SLVL_MAX_VRMS: f64 = 5.0;

/// LIA status bits (`LIAS?`).
pub mod lias {
    pub const INPUT_OVERLOAD: u8 = 1 << 0;
    pub const FILTER_OVERLOAD: u8 = 1 << 1;
    pub const OUTPUT_OVERLOAD: u8 = 1 << 2;
    pub const REFERENCE_UNLOCK: u8 = 1 << 3;
}

/// How the SR830 is set up.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sr830Config {
    pub link: LinkConfig,
    /// Accelerometer (with its conditioner) sensitivity in V per g, to turn R into g.
    pub accel_v_per_g: f64,
    /// Output time constant in s (the nearest `OFLT` step at or above is used).
    pub time_constant_s: f64,
    /// Initial full-scale sensitivity in V rms (nearest `SENS` step at or above).
    pub sensitivity_v: f64,
    /// Use the internal reference (the SR830's sine output drives the amplifier) rather than an
    /// external one (a function generator's sync drives the reference input).
    pub internal_reference: bool,
    /// The rig's limit on the sine-out amplitude, peak volts (≤ 5 V rms × √2).
    pub max_drive_volts: f64,
    /// Settling wait after a sensitivity change, in time constants.
    pub settle_time_constants: f64,
}

impl Default for Sr830Config {
    fn default() -> Self {
        Self {
            link: LinkConfig::default(),
            accel_v_per_g: 0.1,
            time_constant_s: 0.03,
            sensitivity_v: 0.1,
            internal_reference: false,
            max_drive_volts: SLVL_MAX_VRMS * SQRT_2,
            settle_time_constants: 5.0,
        }
    }
}

/// A connected SR830.
pub struct Sr830 {
    link: SerialLink,
    cfg: Sr830Config,
    identity: Identity,
    sens: u8,
    oflt: u8,
    opened: Instant,
}

const DEVICE: &str = "SR830";

fn smallest_index_at_least(target: f64, max: u8, value: fn(u8) -> f64) -> u8 {
    (0..=max)
        .find(|&i| value(i) >= target * (1.0 - 1e-9))
        .unwrap_or(max)
}

fn parse_u8(bytes: &[u8]) -> Result<u8, ParseError> {
    let i = parse::parse_int_reply(bytes)?;
    u8::try_from(i).map_err(|_| ParseError::Unexpected(i.to_string()))
}

impl Sr830 {
    /// Opens the port, checks `*IDN?`, and sets reference mode, time constant and sensitivity.
    pub fn open(cfg: Sr830Config) -> Result<Self, SerialError> {
        check_range(DEVICE, "accel_v_per_g", cfg.accel_v_per_g, 1e-6, 1e3)?;
        check_range(DEVICE, "time_constant_s", cfg.time_constant_s, 1e-5, 3e4)?;
        check_range(DEVICE, "sensitivity_v", cfg.sensitivity_v, 2e-9, 1.0)?;
        check_range(
            DEVICE,
            "max_drive_volts",
            cfg.max_drive_volts,
            0.0,
            SLVL_MAX_VRMS * SQRT_2,
        )?;
        let mut link = SerialLink::open(DEVICE, cfg.link.clone())?;
        // Replies on RS-232, whatever the interface was set to before.
        link.send("OUTX 0")?;
        let identity = link.query("*IDN?", parse::parse_idn)?;
        if identity.model != "SR830" {
            return Err(SerialError::InvalidReply {
                device: DEVICE.into(),
                command: "*IDN?".into(),
                reply: identity.to_string(),
                detail: "not an SR830".into(),
            });
        }
        let mut me = Self {
            link,
            identity,
            sens: smallest_index_at_least(cfg.sensitivity_v, MAX_SENS, sensitivity_v),
            oflt: smallest_index_at_least(cfg.time_constant_s, MAX_OFLT, time_constant_s),
            cfg,
            opened: Instant::now(),
        };
        me.link.send("*CLS")?;
        let fmod = u8::from(me.cfg.internal_reference);
        me.set_verified_index("FMOD", fmod)?;
        me.set_verified_index("OFLT", me.oflt)?;
        me.set_verified_index("SENS", me.sens)?;
        // Clear any overload latched before we took over.
        me.link.query("LIAS?", parse_u8)?;
        Ok(me)
    }

    pub fn identity(&self) -> &Identity {
        &self.identity
    }
    pub fn link(&self) -> &SerialLink {
        &self.link
    }
    pub fn sensitivity_index(&self) -> u8 {
        self.sens
    }

    /// Sends `NAME i` and reads `NAME?` back until it says `i` (bounded by the link's retries).
    fn set_verified_index(&mut self, name: &str, index: u8) -> Result<(), SerialError> {
        let mut last = None;
        for _ in 0..=self.link.config().retries {
            self.link.send(&format!("{name} {index}"))?;
            let back = self.link.query(&format!("{name}?"), parse_u8)?;
            if back == index {
                return Ok(());
            }
            last = Some(back);
        }
        Err(SerialError::InvalidReply {
            device: DEVICE.into(),
            command: format!("{name} {index}"),
            reply: format!("{last:?}"),
            detail: "setting did not take (read back differs)".into(),
        })
    }

    /// Sends `NAME v` and reads `NAME?` back until it agrees to the instrument's resolution.
    fn set_verified_value(
        &mut self,
        name: &str,
        value: f64,
        abs_tol: f64,
    ) -> Result<(), SerialError> {
        let mut last = None;
        for _ in 0..=self.link.config().retries {
            self.link.send(&format!("{name} {value:.4}"))?;
            let back = self
                .link
                .query(&format!("{name}?"), parse::parse_f64_reply)?;
            if close(back, value, 1e-4, abs_tol) {
                return Ok(());
            }
            last = Some(back);
        }
        Err(SerialError::InvalidReply {
            device: DEVICE.into(),
            command: format!("{name} {value:.4}"),
            reply: format!("{last:?}"),
            detail: "setting did not take (read back differs)".into(),
        })
    }

    /// Sets the full-scale sensitivity index.
    pub fn set_sensitivity_index(&mut self, index: u8) -> Result<(), SerialError> {
        check_range(DEVICE, "SENS", f64::from(index), 0.0, f64::from(MAX_SENS))?;
        self.set_verified_index("SENS", index)?;
        self.sens = index;
        Ok(())
    }

    /// Reads and clears the LIA status byte.
    pub fn lia_status(&mut self) -> Result<u8, SerialError> {
        self.link.query("LIAS?", parse_u8)
    }

    /// Reads the serial-poll status byte.
    pub fn status_byte(&mut self) -> Result<u8, SerialError> {
        self.link.query("*STB?", parse_u8)
    }

    /// X, Y, R (V rms) and θ (degrees) at one instant, checked for consistency.
    pub fn snap(&mut self) -> Result<[f64; 4], SerialError> {
        // The resolution of the reply is well below 1e-4 of full scale.
        let resolution = sensitivity_v(self.sens) * 1e-4;
        self.link
            .query("SNAP? 1,2,3,4", |b| parse_snap(b, resolution))
    }

    fn settle(&self) {
        let wait = self.cfg.settle_time_constants * time_constant_s(self.oflt);
        thread::sleep(Duration::from_secs_f64(wait.clamp(0.0, 10.0)));
    }
}

/// Parses `SNAP? 1,2,3,4` and checks R = √(X² + Y²) and θ = atan2(Y, X): the reply's own
/// checksum. `resolution_v` is the absolute tolerance on R.
pub fn parse_snap(bytes: &[u8], resolution_v: f64) -> Result<[f64; 4], ParseError> {
    let v = parse::parse_f64_list(bytes, 4)?;
    let (x, y, r, theta) = (v[0], v[1], v[2], v[3]);
    let r_xy = x.hypot(y);
    if r < 0.0 || !close(r, r_xy, 1e-3, resolution_v) {
        return Err(ParseError::Unexpected(format!(
            "R = {r} but sqrt(X^2+Y^2) = {r_xy}"
        )));
    }
    if !(-180.0..=180.0).contains(&theta) {
        return Err(ParseError::Unexpected(format!("theta = {theta} deg")));
    }
    if r_xy > 10.0 * resolution_v.max(1e-12) {
        let theta_xy = y.atan2(x).to_degrees();
        let mut d = (theta - theta_xy).abs();
        if d > 180.0 {
            d = 360.0 - d;
        }
        if d > 0.5 {
            return Err(ParseError::Unexpected(format!(
                "theta = {theta} but atan2(Y, X) = {theta_xy}"
            )));
        }
    }
    Ok([x, y, r, theta])
}

impl LockIn for Sr830 {
    type Error = SerialError;

    /// Reads R and θ. On an input or output overload (or R above 95 % of full scale) the
    /// sensitivity is stepped coarser, the output allowed to settle, and the reading retaken;
    /// if R is below 5 % of full scale the sensitivity is stepped finer for the next reading.
    fn read_fundamental(&mut self) -> Result<LockInReading, SerialError> {
        let mut ranged = false;
        // At most a handful of steps per reading, so one call stays bounded in time.
        for _ in 0..6 {
            let status = self.lia_status()?;
            let [_, _, r, theta] = self.snap()?;
            let full_scale = sensitivity_v(self.sens);
            let overload = status & (lias::INPUT_OVERLOAD | lias::OUTPUT_OVERLOAD) != 0
                || r > 0.95 * full_scale;
            if overload {
                if self.sens >= MAX_SENS {
                    return Err(SerialError::OutOfRange {
                        device: DEVICE.into(),
                        what: "R (overload at the coarsest sensitivity), V rms".into(),
                        value: r,
                        min: 0.0,
                        max: full_scale,
                    });
                }
                self.set_sensitivity_index(self.sens + 1)?;
                ranged = true;
                self.settle();
                continue;
            }
            if status & lias::REFERENCE_UNLOCK != 0 {
                return Err(SerialError::Other {
                    device: DEVICE.into(),
                    detail: "reference unlocked (no reference signal?)".into(),
                });
            }
            let ref_freq_hz = self.link.query("FREQ?", parse::parse_f64_reply)?;
            let reading = LockInReading {
                t_s: self.opened.elapsed().as_secs_f64(),
                amplitude_g: r * SQRT_2 / self.cfg.accel_v_per_g,
                phase_deg: theta,
                ref_freq_hz,
                sensitivity_v: full_scale,
                time_constant_s: time_constant_s(self.oflt),
                ranged,
            };
            if r < 0.05 * full_scale && self.sens > 0 {
                // Finer range for the next reading; this one is still valid (just coarser).
                self.set_sensitivity_index(self.sens - 1)?;
            }
            return Ok(reading);
        }
        Err(SerialError::OutOfRange {
            device: DEVICE.into(),
            what: "sensitivity (auto-range did not converge), index".into(),
            value: f64::from(self.sens),
            min: 0.0,
            max: f64::from(MAX_SENS),
        })
    }

    fn time_constant_s(&self) -> f64 {
        time_constant_s(self.oflt)
    }
}

impl DriveSource for Sr830 {
    type Error = SerialError;

    fn set_frequency_hz(&mut self, freq_hz: f64) -> Result<(), SerialError> {
        check_range(DEVICE, "FREQ (Hz)", freq_hz, 0.001, 102_000.0)?;
        self.set_verified_value("FREQ", freq_hz, 1e-3)
    }

    /// Peak volts; the SR830 is set in V rms, at least 4 mV rms.
    fn set_amplitude_volts(&mut self, drive_volts: f64) -> Result<(), SerialError> {
        check_range(
            DEVICE,
            "drive_volts",
            drive_volts,
            0.0,
            self.cfg.max_drive_volts,
        )?;
        let vrms = (drive_volts / SQRT_2).clamp(SLVL_MIN_VRMS, SLVL_MAX_VRMS);
        self.set_verified_value("SLVL", vrms, 2e-3)
    }

    fn set_output(&mut self, on: bool) -> Result<(), SerialError> {
        if !on {
            self.set_verified_value("SLVL", SLVL_MIN_VRMS, 2e-3)?;
        }
        Ok(())
    }

    fn max_amplitude_volts(&self) -> f64 {
        self.cfg.max_drive_volts
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn sensitivity_and_time_constant_tables() {
        assert!((sensitivity_v(0) - 2e-9).abs() < 1e-21);
        assert!((sensitivity_v(23) - 0.1).abs() < 1e-12);
        assert!((sensitivity_v(26) - 1.0).abs() < 1e-12);
        assert!((time_constant_s(0) - 1e-5).abs() < 1e-15);
        assert!((time_constant_s(7) - 0.03).abs() < 1e-12);
        assert!((time_constant_s(19) - 3e4).abs() < 1e-6);
        assert_eq!(smallest_index_at_least(0.03, MAX_OFLT, time_constant_s), 7);
        assert_eq!(smallest_index_at_least(0.15, MAX_SENS, sensitivity_v), 24);
    }

    #[test]
    fn snap_consistency_check_catches_a_lost_digit() {
        let good = b"3.0000e-02,4.0000e-02,5.0000e-02,5.3130e+01";
        assert!(parse_snap(good, 1e-5).is_ok());
        // One digit of R dropped in transit: 5.000e-02 -> 5.00e-2 is fine, 5.0000e-02 -> 5.000e-03 not.
        assert!(parse_snap(b"3.0000e-02,4.0000e-02,5.0000e-03,5.3130e+01", 1e-5).is_err());
        assert!(parse_snap(b"3.0000e-02,4.0000e-02,5.0000e-02,3.130e+01", 1e-5).is_err());
        assert!(parse_snap(b"3.0000e-02,4.0000e-02,5.0000e-02", 1e-5).is_err());
    }

    proptest! {
        #[test]
        fn snap_parser_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..80), res in 0.0f64..1.0) {
            if let Ok([_, _, r, t]) = parse_snap(&bytes, res) {
                prop_assert!(r >= 0.0 && r.is_finite() && (-180.0..=180.0).contains(&t));
            }
        }
    }
}
