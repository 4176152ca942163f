//! A SCPI function generator (Agilent/Keysight 33220A class) as the drive source.
//!
//! Commands used (33220A user's guide, SCPI reference): `*IDN?`, `*CLS`, `FUNC SIN`,
//! `VOLT:UNIT VPP`, `OUTP:LOAD INF` (high-impedance amplifier input), `VOLT:OFFS 0`,
//! `FREQ f` / `FREQ?`, `VOLT v` / `VOLT?` (peak-to-peak volts, 10 mVpp minimum),
//! `OUTP ON|OFF` / `OUTP?`, `SYST:ERR?` (error queue, `+0,"No error"` when empty). Lines end in
//! LF. Every setting is read back and the error queue drained after it, so a command the
//! instrument rejected (`-222,"Data out of range"`) or that arrived garbled is an error here,
//! not a silent mismatch. Below the 10 mVpp minimum the output is switched off.

use super::link::{LinkConfig, SerialLink};
use super::parse::{self, Identity, ScpiError};
use super::{SerialError, check_range, close};
use crate::drive::DriveSource;

/// Smallest amplitude the generator produces, peak-to-peak volts.
pub const MIN_VPP: f64 = 0.01;

/// How the function generator is set up.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FunctionGeneratorConfig {
    pub link: LinkConfig,
    /// The rig's limit on the drive, peak volts (the 33220A makes up to 10 V peak into high-Z).
    pub max_drive_volts: f64,
    /// Models accepted in `*IDN?`.
    pub models: Vec<String>,
}

impl Default for FunctionGeneratorConfig {
    fn default() -> Self {
        Self {
            link: LinkConfig::default(),
            max_drive_volts: 5.0,
            models: ["33210A", "33220A", "33250A", "33521A", "33522A"]
                .map(String::from)
                .to_vec(),
        }
    }
}

/// A connected function generator.
pub struct FunctionGenerator {
    link: SerialLink,
    cfg: FunctionGeneratorConfig,
    identity: Identity,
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

impl FunctionGenerator {
    /// Opens the port, checks `*IDN?`, sets a sine into high-Z with no offset, output off.
    pub fn open(cfg: FunctionGeneratorConfig) -> Result<Self, SerialError> {
        check_range(DEVICE, "max_drive_volts", cfg.max_drive_volts, 0.0, 10.0)?;
        let mut link = SerialLink::open(DEVICE, cfg.link.clone())?;
        let identity = link.query("*IDN?", parse::parse_idn)?;
        if !cfg
            .models
            .iter()
            .any(|m| identity.model.contains(m.as_str()))
        {
            return Err(SerialError::InvalidReply {
                device: DEVICE.into(),
                command: "*IDN?".into(),
                reply: identity.to_string(),
                detail: format!("model not one of {:?}", cfg.models),
            });
        }
        let mut me = Self {
            link,
            cfg,
            identity,
            drive_volts: 0.0,
            output_on: false,
            applied_on: None,
        };
        // Off first: whatever it was doing before we took over stops.
        me.apply_output(false)?;
        me.link.send("*CLS")?;
        for cmd in ["FUNC SIN", "VOLT:UNIT VPP", "OUTP:LOAD INF", "VOLT:OFFS 0"] {
            me.link.send(cmd)?;
            me.check_errors(cmd)?;
        }
        Ok(me)
    }

    pub fn identity(&self) -> &Identity {
        &self.identity
    }
    pub fn link(&self) -> &SerialLink {
        &self.link
    }

    /// Drains the error queue after `command`; the first real error is returned.
    pub fn check_errors(&mut self, command: &str) -> Result<(), SerialError> {
        let mut first = None;
        // The 33220A queue holds 20 errors.
        for _ in 0..21 {
            let e = self.link.query("SYST:ERR?", parse::parse_scpi_error)?;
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

    /// Sends `NAME v`, checks the error queue and reads `NAME?` back (bounded retries).
    fn set_verified(
        &mut self,
        name: &str,
        value: f64,
        rel: f64,
        abs: f64,
    ) -> Result<(), SerialError> {
        let cmd = format!("{name} {value:.6}");
        let mut last = None;
        for _ in 0..=self.link.config().retries {
            self.link.send(&cmd)?;
            self.check_errors(&cmd)?;
            let back = self
                .link
                .query(&format!("{name}?"), parse::parse_f64_reply)?;
            if close(back, value, rel, abs) {
                return Ok(());
            }
            last = Some(back);
        }
        Err(SerialError::InvalidReply {
            device: DEVICE.into(),
            command: cmd,
            reply: format!("{last:?}"),
            detail: "setting did not take (read back differs)".into(),
        })
    }

    fn apply_output(&mut self, on: bool) -> Result<(), SerialError> {
        let cmd = if on { "OUTP ON" } else { "OUTP OFF" };
        let mut last = None;
        for _ in 0..=self.link.config().retries {
            self.link.send(cmd)?;
            let back = self.link.query("OUTP?", parse::parse_int_reply)?;
            if back == i64::from(on) {
                self.applied_on = Some(on);
                return Ok(());
            }
            last = Some(back);
        }
        self.applied_on = None;
        Err(SerialError::InvalidReply {
            device: DEVICE.into(),
            command: cmd.into(),
            reply: format!("{last:?}"),
            detail: "output state did not take".into(),
        })
    }

    fn update_output(&mut self) -> Result<(), SerialError> {
        let want = self.output_on && 2.0 * self.drive_volts >= MIN_VPP;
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
        check_range(DEVICE, "FREQ (Hz)", freq_hz, 1e-6, 20e6)?;
        self.set_verified("FREQ", freq_hz, 1e-9, 1e-6)
    }

    fn set_amplitude_volts(&mut self, drive_volts: f64) -> Result<(), SerialError> {
        check_range(
            DEVICE,
            "drive_volts",
            drive_volts,
            0.0,
            self.cfg.max_drive_volts,
        )?;
        let vpp = 2.0 * drive_volts;
        if vpp < MIN_VPP {
            // Too small to make: off rather than 10 mVpp.
            self.drive_volts = drive_volts;
            return self.update_output();
        }
        self.set_verified("VOLT", vpp, 1e-4, 1e-4)?;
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
}
