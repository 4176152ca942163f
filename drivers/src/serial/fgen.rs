//! A SCPI function generator (Agilent/Keysight 33210A, 33220A, 33250A, 33500 series) as the
//! drive source, on any link: the 33220A's LAN socket (`kind = "tcp"`, port 5025), USB
//! (`kind = "usbtmc"`) or GPIB (`kind = "prologix"`); the 33250A's RS-232 (`kind = "serial"`,
//! 57600 baud and DTR/DSR handshake from the factory).
//!
//! Commands used (33220A user's guide, ch. 4; syntax, ranges and replies in
//! docs/instruments.md): `SYST:REM` (first, on RS-232 only: the 33250A must be put in remote
//! before anything else is sent over RS-232), `*IDN?`, `OUTP OFF|ON` / `OUTP?`, `*CLS`, a clean
//! start — `FUNC SIN`, `AM:STAT OFF`, `FM:STAT OFF`, `PM:STAT OFF` (models with PM),
//! `FSK:STAT OFF`, `BURS:STAT OFF`, `SWE:STAT OFF`, `OUTP:LOAD INF|<ohms>`, `VOLT:UNIT VPP`,
//! `VOLT:OFFS 0`, `OUTP:POL NORM`, `OUTP:SYNC ON` (the SR830's reference comes from SYNC), each
//! read back — then `*OPC?`; `FREQ f` / `FREQ?`, `VOLT v` / `VOLT?` (peak-to-peak), and
//! `SYST:ERR?` drained after every setting, so a command the instrument rejected
//! (`-222,"Data out of range"`) or that arrived garbled is an error here, not a silent mismatch.
//! `*OPC?` follows each output switch, so "confirmed off" means the instrument finished it.
//!
//! The amplitude limits are the instrument's, for the configured load: the range is specified
//! into 50 Ω and scales by 2R/(R + 50) for a load R, so a 33220A into high impedance (the
//! amplifier's input) makes 20 mVpp to 20 Vpp. A request below the floor switches the output
//! off rather than being sent (the instrument would clip it up to the floor and report -222).

use super::error::{SerialError, check_range, close};
use super::link::{Link, LinkConfig};
use super::parse::{self, Identity, ScpiError};
use super::verify::{Setting, set_verified};
use crate::drive::DriveSource;

/// The generator's output load, as `OUTP:LOAD` knows it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum Load {
    /// A load in Ω (1 Ω to 10 kΩ).
    Ohms(f64),
    /// `"inf"`: high impedance (an amplifier input).
    Named(HighZ),
}

/// The one named load.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum HighZ {
    #[serde(rename = "inf", alias = "INF", alias = "high_z")]
    Inf,
}

impl Load {
    pub const HIGH_Z: Load = Load::Named(HighZ::Inf);

    /// Factor from the 50 Ω amplitude range to this load's: 2R/(R + 50), 2 for high-Z.
    pub fn range_factor(self) -> f64 {
        match self {
            Load::Named(HighZ::Inf) => 2.0,
            Load::Ohms(r) => 2.0 * r / (r + 50.0),
        }
    }

    /// What `OUTP:LOAD?` replies (9.9E+37 for high-Z).
    pub fn query_value(self) -> f64 {
        match self {
            Load::Named(HighZ::Inf) => 9.9e37,
            Load::Ohms(r) => r,
        }
    }

    fn command(self) -> String {
        match self {
            Load::Named(HighZ::Inf) => "OUTP:LOAD INF".into(),
            Load::Ohms(r) => format!("OUTP:LOAD {r}"),
        }
    }
}

/// What one model can do (its data sheet, sine wave).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelLimits {
    pub model: &'static str,
    pub max_sine_hz: f64,
    /// Amplitude range into 50 Ω, Vpp.
    pub min_vpp_50_ohm: f64,
    pub max_vpp_50_ohm: f64,
    /// Modulation subsystems the model has (each switched off at the clean start).
    pub modulations: &'static [&'static str],
}

/// The models this driver knows.
pub const MODELS: [ModelLimits; 5] = [
    ModelLimits {
        model: "33210A",
        max_sine_hz: 10e6,
        min_vpp_50_ohm: 0.01,
        max_vpp_50_ohm: 10.0,
        modulations: &["AM", "FM", "PM", "FSK"],
    },
    ModelLimits {
        model: "33220A",
        max_sine_hz: 20e6,
        min_vpp_50_ohm: 0.01,
        max_vpp_50_ohm: 10.0,
        modulations: &["AM", "FM", "PM", "FSK"],
    },
    ModelLimits {
        model: "33250A",
        max_sine_hz: 80e6,
        min_vpp_50_ohm: 0.001,
        max_vpp_50_ohm: 10.0,
        modulations: &["AM", "FM", "FSK"],
    },
    ModelLimits {
        model: "33521A",
        max_sine_hz: 30e6,
        min_vpp_50_ohm: 0.001,
        max_vpp_50_ohm: 10.0,
        modulations: &["AM", "FM", "PM", "FSK"],
    },
    ModelLimits {
        model: "33522A",
        max_sine_hz: 30e6,
        min_vpp_50_ohm: 0.001,
        max_vpp_50_ohm: 10.0,
        modulations: &["AM", "FM", "PM", "FSK"],
    },
];

/// Looks a model up by the model field of `*IDN?`.
pub fn model_limits(model: &str) -> Option<ModelLimits> {
    MODELS.iter().copied().find(|m| model.contains(m.model))
}

/// The amplitude resolution of these generators: 4 digits, and never finer than 0.1 mV.
pub fn amplitude_step_vpp(vpp: f64) -> f64 {
    let digits = 10f64.powi(vpp.abs().max(1e-4).log10().floor() as i32 - 3);
    digits.max(1e-4)
}

/// How the function generator is set up.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FunctionGeneratorConfig {
    pub link: LinkConfig,
    /// The rig's limit on the drive, peak volts (the 33220A makes up to 10 V peak into high-Z).
    pub max_drive_volts: f64,
    /// Models accepted in `*IDN?` (each must be one of [`MODELS`]).
    pub models: Vec<String>,
    /// What the output drives: `"inf"` (high impedance: the amplifier's input) or ohms.
    pub load: Load,
}

impl Default for FunctionGeneratorConfig {
    fn default() -> Self {
        Self {
            link: LinkConfig::default(),
            max_drive_volts: 5.0,
            models: MODELS.iter().map(|m| m.model.to_string()).collect(),
            load: Load::HIGH_Z,
        }
    }
}

/// A connected function generator.
pub struct FunctionGenerator {
    link: Link,
    cfg: FunctionGeneratorConfig,
    identity: Identity,
    limits: ModelLimits,
    /// Requested peak amplitude and output state; the effective output is on only if both ask.
    drive_volts: f64,
    output_on: bool,
    applied_on: Option<bool>,
}

const DEVICE: &str = "function generator";

fn map_scpi(command: &str, e: ScpiError) -> SerialError {
    match e.code {
        // -221 settings conflict, -222 data out of range, -224 illegal parameter value.
        -224..=-221 => SerialError::OutOfRange {
            device: DEVICE.into(),
            what: format!("`{command}` ({} {})", e.code, e.message),
            value: f64::NAN,
            min: f64::NAN,
            max: f64::NAN,
        },
        _ => SerialError::InvalidReply {
            device: DEVICE.into(),
            command: command.into(),
            reply: format!("{},\"{}\"", e.code, e.message),
            detail: "instrument reported an error".into(),
        },
    }
}

fn parse_word(bytes: &[u8]) -> Result<String, parse::ParseError> {
    Ok(parse::ascii_line(bytes)?
        .trim_matches('"')
        .to_ascii_uppercase())
}

/// Drains the error queue after `command`; the first real error is returned.
fn check_errors(link: &mut Link, command: &str) -> Result<(), SerialError> {
    let mut first = None;
    // The 33220A queue holds 20 errors.
    for _ in 0..21 {
        let e = link.query("SYST:ERR?", parse::parse_scpi_error)?;
        if e.code == 0 {
            return match first {
                None => Ok(()),
                Some(e) => Err(map_scpi(command, e)),
            };
        }
        tracing::warn!(code = e.code, message = %e.message, command, "function generator error");
        first.get_or_insert(e);
    }
    Err(SerialError::InvalidReply {
        device: DEVICE.into(),
        command: "SYST:ERR?".into(),
        reply: String::new(),
        detail: "error queue never emptied".into(),
    })
}

/// `*OPC?`: waits until every command sent so far has been carried out.
fn operation_complete(link: &mut Link) -> Result<(), SerialError> {
    let one = link.query("*OPC?", parse::parse_int_reply)?;
    if one != 1 {
        return Err(SerialError::InvalidReply {
            device: DEVICE.into(),
            command: "*OPC?".into(),
            reply: one.to_string(),
            detail: "expected 1".into(),
        });
    }
    Ok(())
}

impl FunctionGenerator {
    /// Opens the link, puts an RS-232 instrument in remote, checks `*IDN?`, switches the output
    /// off and makes the clean start (see the module docs).
    pub fn open(cfg: FunctionGeneratorConfig) -> Result<Self, SerialError> {
        check_range(DEVICE, "max_drive_volts", cfg.max_drive_volts, 0.0, 10.0)?;
        if let Load::Ohms(r) = cfg.load {
            check_range(DEVICE, "load (ohms)", r, 1.0, 10_000.0)?;
        }
        let mut link = Link::open(DEVICE, cfg.link.clone())?;
        if link.config().is_rs232() {
            // RS-232 models take nothing else before this (the manual: "unpredictable results").
            link.send("SYST:REM")?;
        }
        let identity = link.query("*IDN?", parse::parse_idn)?;
        let limits = model_limits(&identity.model)
            .filter(|_| {
                cfg.models
                    .iter()
                    .any(|m| identity.model.contains(m.as_str()))
            })
            .ok_or_else(|| SerialError::InvalidReply {
                device: DEVICE.into(),
                command: "*IDN?".into(),
                reply: identity.to_string(),
                detail: format!("model not one of {:?}", cfg.models),
            })?;
        let max_peak = limits.max_vpp_50_ohm * cfg.load.range_factor() / 2.0;
        if cfg.max_drive_volts > max_peak {
            return Err(SerialError::OutOfRange {
                device: DEVICE.into(),
                what: format!("max_drive_volts for a {} into {:?}", limits.model, cfg.load),
                value: cfg.max_drive_volts,
                min: 0.0,
                max: max_peak,
            });
        }
        let mut me = Self {
            link,
            cfg,
            identity,
            limits,
            drive_volts: 0.0,
            output_on: false,
            applied_on: None,
        };
        // Off first: whatever it was doing before we took over stops.
        me.apply_output(false)?;
        me.link.send("*CLS")?;
        me.clean_start()?;
        Ok(me)
    }

    /// Leaves nothing from the front panel: a plain sine, no modulation, burst or sweep, the
    /// configured load, Vpp units, no offset, normal polarity, SYNC on.
    fn clean_start(&mut self) -> Result<(), SerialError> {
        self.set_word("FUNC SIN", "FUNC?", "SIN")?;
        for m in self.limits.modulations {
            self.set_word(&format!("{m}:STAT OFF"), &format!("{m}:STAT?"), "0")?;
        }
        self.set_word("BURS:STAT OFF", "BURS:STAT?", "0")?;
        self.set_word("SWE:STAT OFF", "SWE:STAT?", "0")?;
        // The load before any amplitude: it rescales what VOLT means.
        let load_cmd = self.cfg.load.command();
        self.link.send(&load_cmd)?;
        self.check_errors(&load_cmd)?;
        let back = self.link.query("OUTP:LOAD?", parse::parse_f64_reply)?;
        if !close(back, self.cfg.load.query_value(), 1e-6, 0.0) {
            return Err(SerialError::InvalidReply {
                device: DEVICE.into(),
                command: load_cmd,
                reply: back.to_string(),
                detail: "load did not take (read back differs)".into(),
            });
        }
        self.set_word("VOLT:UNIT VPP", "VOLT:UNIT?", "VPP")?;
        self.link.send("VOLT:OFFS 0")?;
        self.check_errors("VOLT:OFFS 0")?;
        let offs = self.link.query("VOLT:OFFS?", parse::parse_f64_reply)?;
        if offs.abs() > 1e-6 {
            return Err(SerialError::InvalidReply {
                device: DEVICE.into(),
                command: "VOLT:OFFS 0".into(),
                reply: offs.to_string(),
                detail: "offset did not take".into(),
            });
        }
        self.set_word("OUTP:POL NORM", "OUTP:POL?", "NORM")?;
        self.set_word("OUTP:SYNC ON", "OUTP:SYNC?", "1")?;
        self.operation_complete()
    }

    /// Sends `command`, drains the error queue and checks that `query` replies `expected`.
    fn set_word(&mut self, command: &str, query: &str, expected: &str) -> Result<(), SerialError> {
        let setting = Setting {
            command,
            query,
            detail: &format!("setting did not take (`{query}` should say {expected})"),
        };
        let check = |link: &mut Link| check_errors(link, command);
        set_verified(&mut self.link, &setting, parse_word, check, |back| {
            back == expected
        })
    }

    /// `*OPC?`: waits until every command sent so far has been carried out.
    pub fn operation_complete(&mut self) -> Result<(), SerialError> {
        operation_complete(&mut self.link)
    }

    pub fn identity(&self) -> &Identity {
        &self.identity
    }
    pub fn link(&self) -> &Link {
        &self.link
    }
    pub fn limits(&self) -> ModelLimits {
        self.limits
    }

    /// The amplitude range for the configured load, Vpp.
    pub fn amplitude_range_vpp(&self) -> (f64, f64) {
        let k = self.cfg.load.range_factor();
        (
            self.limits.min_vpp_50_ohm * k,
            self.limits.max_vpp_50_ohm * k,
        )
    }

    /// Drains the error queue after `command`; the first real error is returned.
    pub fn check_errors(&mut self, command: &str) -> Result<(), SerialError> {
        check_errors(&mut self.link, command)
    }

    /// Sends `NAME v`, checks the error queue and reads `NAME?` back (bounded retries).
    fn set_verified(&mut self, name: &str, value: f64, tol: f64) -> Result<(), SerialError> {
        let cmd = format!("{name} {value:.6}");
        let setting = Setting {
            command: &cmd,
            query: &format!("{name}?"),
            detail: "setting did not take (read back differs)",
        };
        let check = |link: &mut Link| check_errors(link, &cmd);
        set_verified(
            &mut self.link,
            &setting,
            parse::parse_f64_reply,
            check,
            |&back| close(back, value, 0.0, tol),
        )
    }

    /// Switches the output on or off and reads `OUTP?` back; after any failure the output's state
    /// is unknown (`output_confirmed` is `None`), so the next update sends it again.
    fn apply_output(&mut self, on: bool) -> Result<(), SerialError> {
        let setting = Setting {
            command: if on { "OUTP ON" } else { "OUTP OFF" },
            query: "OUTP?",
            detail: "output state did not take",
        };
        let took = set_verified(
            &mut self.link,
            &setting,
            parse::parse_int_reply,
            operation_complete,
            |&back| back == i64::from(on),
        );
        self.applied_on = took.as_ref().ok().map(|()| on);
        took
    }

    fn update_output(&mut self) -> Result<(), SerialError> {
        let (floor, _) = self.amplitude_range_vpp();
        let want = self.output_on && 2.0 * self.drive_volts >= floor;
        if self.applied_on != Some(want) {
            self.apply_output(want)?;
        }
        Ok(())
    }

    /// Whether the output was last confirmed on (`None`: unknown, e.g. after a failed command).
    pub fn output_confirmed(&self) -> Option<bool> {
        self.applied_on
    }
}

impl DriveSource for FunctionGenerator {
    type Error = SerialError;

    fn set_frequency_hz(&mut self, freq_hz: f64) -> Result<(), SerialError> {
        check_range(DEVICE, "FREQ (Hz)", freq_hz, 1e-6, self.limits.max_sine_hz)?;
        // 1 µHz resolution.
        let f = (freq_hz * 1e6).round() / 1e6;
        self.set_verified("FREQ", f, 0.5e-6 + 1e-12 * f)
    }

    fn set_amplitude_volts(&mut self, drive_volts: f64) -> Result<(), SerialError> {
        check_range(
            DEVICE,
            "drive_volts",
            drive_volts,
            0.0,
            self.cfg.max_drive_volts,
        )?;
        let (floor, ceiling) = self.amplitude_range_vpp();
        let vpp = 2.0 * drive_volts;
        if vpp < floor {
            // Too small to make: off rather than clipped up to the floor.
            self.drive_volts = drive_volts;
            return self.update_output();
        }
        check_range(DEVICE, "VOLT (Vpp)", vpp, floor, ceiling)?;
        let step = amplitude_step_vpp(vpp);
        let vpp = ((vpp / step).round() * step).clamp(floor, ceiling);
        self.set_verified("VOLT", vpp, 0.5 * step + 1e-12)?;
        self.drive_volts = drive_volts;
        self.update_output()
    }

    fn set_output(&mut self, on: bool) -> Result<(), SerialError> {
        self.output_on = on;
        if !on {
            // Always send the off, even if we believe it is off already.
            return self.apply_output(false);
        }
        self.update_output()
    }

    fn max_amplitude_volts(&self) -> f64 {
        self.cfg.max_drive_volts
    }

    /// Half the floor of the amplitude range at the configured load (below it the output is
    /// switched off, see `set_amplitude_volts`).
    fn min_amplitude_volts(&self) -> f64 {
        0.5 * self.amplitude_range_vpp().0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn amplitude_limits_scale_with_the_load() {
        let m = model_limits("33220A").unwrap();
        assert!((m.min_vpp_50_ohm * Load::HIGH_Z.range_factor() - 0.02).abs() < 1e-12);
        assert!((m.max_vpp_50_ohm * Load::HIGH_Z.range_factor() - 20.0).abs() < 1e-12);
        assert!((Load::Ohms(50.0).range_factor() - 1.0).abs() < 1e-12);
        assert!((amplitude_step_vpp(1.234) - 0.001).abs() < 1e-15);
        assert!((amplitude_step_vpp(0.02) - 1e-4).abs() < 1e-15);
        let c: FunctionGeneratorConfig = toml::from_str("load = \"inf\"").unwrap();
        assert_eq!(c.load, Load::HIGH_Z);
        let c: FunctionGeneratorConfig = toml::from_str("load = 600.0").unwrap();
        assert_eq!(c.load, Load::Ohms(600.0));
        assert!(toml::from_str::<FunctionGeneratorConfig>("load = \"open\"").is_err());
    }
}
