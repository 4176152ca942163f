//! The emulated SR830 lock-in amplifier (RS-232 command set, replies end in CR).
//!
//! Like the real one it never answers a set command, and an unknown command or a parameter out
//! of range gets no reply at all, only the command-error bit in `*STB?`.

use super::{Bench, Instrument};

use shaker_drivers::serial::sr830::{MAX_OFLT, MAX_SENS, SLVL_MAX_VRMS, SLVL_MIN_VRMS};
pub use shaker_drivers::serial::sr830::{sensitivity_v, time_constant_s};

/// The SR830's command interpreter.
#[derive(Debug, Default)]
pub struct Sr830Emulator;

fn fmt(v: f64) -> String {
    format!("{v:.6e}")
}

impl Sr830Emulator {
    fn one(&mut self, cmd: &str, b: &mut Bench) -> Result<Option<String>, ()> {
        let (name, arg) = match cmd.split_once(|c: char| c.is_ascii_whitespace()) {
            Some((n, a)) => (n.to_ascii_uppercase(), a.trim()),
            None => (cmd.to_ascii_uppercase(), ""),
        };
        let num = || arg.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or(());
        let idx = |max: u8| arg.parse::<u8>().ok().filter(|&i| i <= max).ok_or(());
        let reply = match name.as_str() {
            "*IDN?" => Some("Stanford_Research_Systems,SR830,s/n48291,ver1.07".to_string()),
            "*CLS" => {
                b.sr830.lias = 0;
                b.sr830.command_error = false;
                None
            }
            "*STB?" => {
                let err = u8::from(b.sr830.command_error) << 2;
                let lia = u8::from(b.sr830.lias != 0) << 3;
                Some((err | lia).to_string())
            }
            "OUTX" => {
                idx(1)?;
                None
            }
            "FMOD" => {
                b.sync();
                b.sr830.internal_ref = idx(1)? == 1;
                None
            }
            "FMOD?" => Some(u8::from(b.sr830.internal_ref).to_string()),
            "FREQ" => {
                let f = num()?;
                if !(0.001..=102_000.0).contains(&f) || !b.sr830.internal_ref {
                    return Err(());
                }
                b.sync();
                b.sr830.freq_hz = f;
                None
            }
            "FREQ?" => Some(format!("{:.4}", b.reference_hz())),
            "SLVL" => {
                let v = num()?;
                if !(SLVL_MIN_VRMS..=SLVL_MAX_VRMS).contains(&v) {
                    return Err(());
                }
                b.sync();
                // The SR830 sets the amplitude in 2 mV steps.
                b.sr830.slvl_vrms = (v / 0.002).round() * 0.002;
                None
            }
            "SLVL?" => Some(format!("{:.3}", b.sr830.slvl_vrms)),
            "SENS" => {
                let i = idx(MAX_SENS)?;
                b.sync();
                b.sr830.sens = i;
                None
            }
            "SENS?" => Some(b.sr830.sens.to_string()),
            "OFLT" => {
                let i = idx(MAX_OFLT)?;
                b.sync();
                b.sr830.oflt = i;
                None
            }
            "OFLT?" => Some(b.sr830.oflt.to_string()),
            "LIAS?" => {
                b.lockin_xy(); // updates the overload bits
                if arg.is_empty() {
                    let s = b.sr830.lias;
                    b.sr830.lias = 0;
                    Some(s.to_string())
                } else {
                    let bit = idx(7)?;
                    let s = (b.sr830.lias >> bit) & 1;
                    b.sr830.lias &= !(1 << bit);
                    Some(s.to_string())
                }
            }
            "OUTP?" => {
                let (x, y) = b.lockin_xy();
                let v = match idx(4)? {
                    1 => x,
                    2 => y,
                    3 => x.hypot(y),
                    4 => y.atan2(x).to_degrees(),
                    _ => return Err(()),
                };
                Some(fmt(v))
            }
            "SNAP?" => {
                let (x, y) = b.lockin_xy();
                let mut out = Vec::new();
                let params: Vec<&str> = arg.split(',').map(str::trim).collect();
                if !(2..=6).contains(&params.len()) {
                    return Err(());
                }
                for p in params {
                    let v = match p {
                        "1" => x,
                        "2" => y,
                        "3" => x.hypot(y),
                        "4" => y.atan2(x).to_degrees(),
                        "9" => b.reference_hz(),
                        _ => return Err(()),
                    };
                    out.push(fmt(v));
                }
                Some(out.join(","))
            }
            _ => return Err(()),
        };
        Ok(reply)
    }
}

impl Instrument for Sr830Emulator {
    fn name(&self) -> &'static str {
        "sr830"
    }
    fn terminator(&self) -> &'static [u8] {
        b"\r"
    }
    fn handle(&mut self, line: &str, bench: &mut Bench) -> Vec<String> {
        let mut replies = Vec::new();
        for cmd in line.split(';').map(str::trim).filter(|c| !c.is_empty()) {
            match self.one(cmd, bench) {
                Ok(Some(r)) => replies.push(r),
                Ok(None) => {}
                Err(()) => {
                    tracing::debug!(cmd, "SR830 emulator: command error");
                    bench.sr830.command_error = true;
                }
            }
        }
        replies
    }
}
