//! The emulated 33220A-class function generator (SCPI, replies end in LF).
//!
//! Accepts the short forms the driver uses (`FREQ`, `VOLT`, `VOLT:UNIT`, `VOLT:OFFS`,
//! `OUTP`, `OUTP:LOAD`, `FUNC`, `SYST:ERR?`, `*IDN?`, `*CLS`, `*RST`); errors go to the queue
//! with their SCPI codes, as on the instrument.

use super::{Bench, Instrument};

/// The function generator's command interpreter.
#[derive(Debug, Default)]
pub struct FgenEmulator;

fn sci(v: f64) -> String {
    format!("{v:+.15E}")
}

impl FgenEmulator {
    fn one(&mut self, cmd: &str, b: &mut Bench) -> Result<Option<String>, (i32, &'static str)> {
        let (name, arg) = match cmd.split_once(|c: char| c.is_ascii_whitespace()) {
            Some((n, a)) => (n.to_ascii_uppercase(), a.trim().to_ascii_uppercase()),
            None => (cmd.to_ascii_uppercase(), String::new()),
        };
        let num = || {
            arg.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or((-104, "Data type error"))
        };
        let reply = match name.as_str() {
            "*IDN?" => Some("Agilent Technologies,33220A,MY44012345,2.02-2.02-22-2".to_string()),
            "*CLS" => {
                b.fgen.errors.clear();
                None
            }
            "*RST" => {
                b.sync();
                b.fgen.freq_hz = 1000.0;
                b.fgen.vpp = 0.1;
                b.fgen.offset_v = 0.0;
                b.fgen.output_on = false;
                None
            }
            "FUNC" | "FUNCTION" => {
                if arg != "SIN" && arg != "SINUSOID" {
                    return Err((-224, "Illegal parameter value"));
                }
                None
            }
            "FUNC?" => Some("SIN".into()),
            "VOLT:UNIT" => {
                if arg != "VPP" {
                    return Err((-224, "Illegal parameter value"));
                }
                None
            }
            "OUTP:LOAD" => {
                if arg != "INF" {
                    return Err((-224, "Illegal parameter value"));
                }
                None
            }
            "VOLT:OFFS" => {
                let v = num()?;
                if v.abs() > 10.0 {
                    return Err((-222, "Data out of range"));
                }
                b.fgen.offset_v = v;
                None
            }
            "FREQ" | "FREQUENCY" => {
                let f = num()?;
                if !(1e-6..=20e6).contains(&f) {
                    return Err((-222, "Data out of range"));
                }
                b.sync();
                b.fgen.freq_hz = f;
                None
            }
            "FREQ?" => Some(sci(b.fgen.freq_hz)),
            "VOLT" | "VOLTAGE" => {
                let v = num()?;
                // High-Z load: 20 mVpp to 20 Vpp on the 33220A; 10 mVpp into 50 Ω.
                if !(0.01..=20.0).contains(&v) {
                    return Err((-222, "Data out of range"));
                }
                b.sync();
                b.fgen.vpp = v;
                None
            }
            "VOLT?" => Some(sci(b.fgen.vpp)),
            "OUTP" | "OUTPUT" => {
                let on = match arg.as_str() {
                    "ON" | "1" => true,
                    "OFF" | "0" => false,
                    _ => return Err((-224, "Illegal parameter value")),
                };
                b.sync();
                b.fgen.output_on = on;
                None
            }
            "OUTP?" => Some(u8::from(b.fgen.output_on).to_string()),
            "SYST:ERR?" => Some(if b.fgen.errors.is_empty() {
                "+0,\"No error\"".to_string()
            } else {
                let (c, m) = b.fgen.errors.remove(0);
                format!("{c:+},\"{m}\"")
            }),
            _ => return Err((-113, "Undefined header")),
        };
        Ok(reply)
    }
}

impl Instrument for FgenEmulator {
    fn name(&self) -> &'static str {
        "fgen"
    }
    fn terminator(&self) -> &'static [u8] {
        b"\n"
    }
    fn handle(&mut self, line: &str, bench: &mut Bench) -> Vec<String> {
        let mut replies = Vec::new();
        for cmd in line.split(';').map(str::trim).filter(|c| !c.is_empty()) {
            match self.one(cmd, bench) {
                Ok(Some(r)) => replies.push(r),
                Ok(None) => {}
                Err((code, msg)) => {
                    if bench.fgen.errors.len() < 20 {
                        bench.fgen.errors.push((code, msg.to_string()));
                    }
                }
            }
        }
        replies
    }
}
