//! The emulated SR830 lock-in amplifier: the command set of the SR830 manual (ch. 5).
//!
//! Syntax as the manual gives it: a four-letter mnemonic (`*` and three letters for the common
//! commands) in any case, `?` for a query, parameters separated by commas, spaces optional
//! anywhere (`OUTP?1`, `OUTP? 1`, `SENS23`, `sens 23`), integers also in float or exponent form
//! (`SRAT4.000000`), several commands on a line separated by `;`. A set command never answers;
//! an illegal command sets bit 5 (CMD) of the standard event status (`*ESR?`), a parameter out of
//! range bit 4 (EXE), and is otherwise ignored. Replies end in CR and go only to the interface
//! `OUTX` selects (RS-232 by default here): a query over the other one gets no answer.
//!
//! Behaviour emulated beyond the syntax: `FREQ` rounded to 5 digits or 0.1 mHz; `SLVL` in 2 mV
//! steps; `PHAS` wrapped to ±180°; the output filter as `OFSL`+1 cascaded RC stages of the
//! `OFLT` time constant; the LIA status bits latched until read — a change of the external
//! reference frequency latches UNLK and keeps the reference unlocked for the acquisition time
//! (2 cycles + 5 ms or 40 ms), a detection frequency crossing 200 Hz latches RANGE, an input
//! above the input range (1 V, or full scale × the reserve's headroom) INPUT, a signal at the
//! filter's input above 10 × full scale FILTR, an output above full scale (÷ expand) OUTPT;
//! offsets (`OEXP`) subtracted from X, Y and R, the phase (`PHAS`) rotating X and Y, the line
//! notches (`ILIN`, Q = 4, at the bench's line frequency) attenuating a drive near them, a
//! harmonic other than 1 or a current input (`ISRC` 2, 3) seeing no fundamental, and `*RST`
//! restoring the defaults (internal reference, 1 kHz, sine out 1.000 V rms, which on the
//! SR830-sine wiring drives the amplifier). The data buffer (`SRAT`, `STRT`, `SPTS?`, `TRCA?`)
//! counts points at the sample rate and transfers the display value at the time of the transfer;
//! `TRCB?`/`TRCL?` (binary) and `FAST` streaming are not emulated.
//!
//! The file stays whole: it is the SR830's emulated command set in the manual's order, so it is
//! checked against the manual in one place.

use super::bench::{Bench, Instrument, Interface};
use super::state::Sr830State;

use shaker_drivers::serial::sr830::{
    FREQ_MAX_HZ, FREQ_MIN_HZ, MAX_OFLT, MAX_SENS, SLVL_MAX_VRMS, SLVL_MIN_VRMS,
};
use shaker_drivers::serial::sr830::{round_frequency_hz, sensitivity_v};

/// The SR830's command interpreter on one interface.
#[derive(Debug)]
pub struct Sr830Emulator {
    name: &'static str,
}

impl Sr830Emulator {
    pub fn new(name: &'static str) -> Self {
        Self { name }
    }
}

/// What went wrong with one command: bit 5 (CMD) or bit 4 (EXE) of the event status.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fault {
    Illegal,
    OutOfRange,
}

/// One parsed command: mnemonic (upper case), query flag, numeric parameters.
fn parse_command(cmd: &str) -> Result<(String, bool, Vec<f64>), Fault> {
    let s: String = cmd.chars().filter(|c| !c.is_ascii_whitespace()).collect();
    // Four letters, or `*` and three.
    let n = 4;
    let head: String = s.chars().take(n).collect();
    let letters = head.trim_start_matches('*');
    if head.len() < n || !letters.chars().all(|c| c.is_ascii_alphabetic()) {
        return Err(Fault::Illegal);
    }
    let mut rest = &s[head.len()..];
    let query = match rest.strip_prefix('?') {
        Some(r) => {
            rest = r;
            true
        }
        None => false,
    };
    let params = if rest.is_empty() {
        Vec::new()
    } else {
        rest.split(',')
            .map(|p| {
                p.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or(Fault::Illegal)
            })
            .collect::<Result<_, _>>()?
    };
    Ok((head.to_ascii_uppercase(), query, params))
}

/// A frequency to 5 digits (at most 4 decimals), as the front panel shows it.
fn fmt_frequency(f: f64) -> String {
    let decimals = (4 - f.abs().max(1e-4).log10().floor() as i32).clamp(0, 4) as usize;
    format!("{f:.decimals$}")
}

fn fmt_value(v: f64) -> String {
    format!("{v:.6e}")
}

/// An integer parameter in [lo, hi] (floats round to the nearest integer, as the manual allows
/// integers written as `5.0` or `.5E1`).
fn int_in(v: f64, lo: i64, hi: i64) -> Result<i64, Fault> {
    let i = v.round() as i64;
    if (lo..=hi).contains(&i) {
        Ok(i)
    } else {
        Err(Fault::OutOfRange)
    }
}

fn real_in(v: f64, lo: f64, hi: f64) -> Result<f64, Fault> {
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(Fault::OutOfRange)
    }
}

type Reply = Result<Option<String>, Fault>;

impl Sr830Emulator {
    /// A setting `NAME(?) {i}` held in a u8 field.
    fn byte_setting(
        query: bool,
        p: &[f64],
        field: &mut u8,
        lo: i64,
        hi: i64,
    ) -> Result<Option<String>, Fault> {
        match (query, p) {
            (true, []) => Ok(Some(field.to_string())),
            (false, [v]) => {
                *field = int_in(*v, lo, hi)? as u8;
                Ok(None)
            }
            _ => Err(Fault::Illegal),
        }
    }

    /// A status register read `NAME? {i}`: the byte, or bit i; reading clears (what it read).
    fn read_clear(query: bool, p: &[f64], reg: &mut u8) -> Reply {
        if !query {
            return Err(Fault::Illegal);
        }
        match p {
            [] => {
                let v = *reg;
                *reg = 0;
                Ok(Some(v.to_string()))
            }
            [i] => {
                let bit = int_in(*i, 0, 7)? as u8;
                let v = (*reg >> bit) & 1;
                *reg &= !(1 << bit);
                Ok(Some(v.to_string()))
            }
            _ => Err(Fault::Illegal),
        }
    }

    /// An enable register `NAME(?) {i}{,j}`: set all, set bit i to j, or query.
    fn enable_reg(query: bool, p: &[f64], reg: &mut u8) -> Reply {
        match (query, p) {
            (true, []) => Ok(Some(reg.to_string())),
            (true, [i]) => Ok(Some(((*reg >> int_in(*i, 0, 7)?) & 1).to_string())),
            (false, [v]) => {
                *reg = int_in(*v, 0, 255)? as u8;
                Ok(None)
            }
            (false, [i, j]) => {
                let bit = int_in(*i, 0, 7)?;
                if int_in(*j, 0, 1)? == 1 {
                    *reg |= 1 << bit;
                } else {
                    *reg &= !(1 << bit);
                }
                Ok(None)
            }
            _ => Err(Fault::Illegal),
        }
    }

    fn display_value(b: &mut Bench, ch: usize) -> f64 {
        let [x, y, r, theta] = b.lockin_outputs();
        match (ch, b.sr830.ddef[ch].0) {
            (0, 0) => x,
            (0, 1) => r,
            (1, 0) => y,
            (1, 1) => theta,
            // Noise and aux inputs: the emulated bench has no noise estimate and open aux inputs.
            _ => 0.0,
        }
    }

    fn one(&mut self, cmd: &str, b: &mut Bench) -> Reply {
        let (name, q, p) = parse_command(cmd)?;
        let p = p.as_slice();
        match name.as_str() {
            "*IDN" if q && p.is_empty() => Ok(Some(
                "Stanford_Research_Systems,SR830,s/n48291,ver1.07".into(),
            )),
            "*RST" if !q && p.is_empty() => {
                b.sync();
                let keep = (b.sr830.esr, b.sr830.saved.clone(), b.sr830.reference_hz);
                b.sr830 = Sr830State::defaults();
                (b.sr830.esr, b.sr830.saved, b.sr830.reference_hz) = keep;
                Ok(None)
            }
            "*CLS" if !q && p.is_empty() => {
                let s = &mut b.sr830;
                s.lias = 0;
                s.errs = 0;
                s.esr = 0;
                Ok(None)
            }
            "*STB" if q => {
                b.sync();
                let s = b.sr830.status_byte();
                match p {
                    [] => Ok(Some(s.to_string())),
                    [i] => Ok(Some(((s >> int_in(*i, 0, 7)?) & 1).to_string())),
                    _ => Err(Fault::Illegal),
                }
            }
            "*ESR" => Self::read_clear(q, p, &mut b.sr830.esr),
            "ERRS" => Self::read_clear(q, p, &mut b.sr830.errs),
            "LIAS" => {
                b.lockin_outputs(); // brings the latched bits up to now
                Self::read_clear(q, p, &mut b.sr830.lias)
            }
            "*ESE" => Self::enable_reg(q, p, &mut b.sr830.ese),
            "*SRE" => Self::enable_reg(q, p, &mut b.sr830.sre),
            "ERRE" => Self::enable_reg(q, p, &mut b.sr830.erre),
            "LIAE" => Self::enable_reg(q, p, &mut b.sr830.liae),
            "*PSC" => Self::byte_setting(q, p, &mut b.sr830.psc, 0, 1),
            "OUTX" => Self::byte_setting(q, p, &mut b.sr830.outx, 0, 1),
            "OVRM" => Self::byte_setting(q, p, &mut b.sr830.ovrm, 0, 1),
            "LOCL" => Self::byte_setting(q, p, &mut b.sr830.locl, 0, 2),
            "KCLK" => Self::byte_setting(q, p, &mut b.sr830.kclk, 0, 1),
            "ALRM" => Self::byte_setting(q, p, &mut b.sr830.alrm, 0, 1),
            "RSLP" => Self::byte_setting(q, p, &mut b.sr830.rslp, 0, 2),
            "IGND" => Self::byte_setting(q, p, &mut b.sr830.ignd, 0, 1),
            "ICPL" => Self::byte_setting(q, p, &mut b.sr830.icpl, 0, 1),
            "SEND" => Self::byte_setting(q, p, &mut b.sr830.send, 0, 1),
            "TSTR" => Self::byte_setting(q, p, &mut b.sr830.tstr, 0, 1),
            "FAST" => Self::byte_setting(q, p, &mut b.sr830.fast, 0, 2),
            "ISRC" | "ILIN" | "RMOD" | "OFSL" | "SYNC" | "SENS" | "OFLT" => {
                if !q {
                    b.sync();
                }
                let (field, hi) = match name.as_str() {
                    "ISRC" => (&mut b.sr830.isrc, 3),
                    "ILIN" => (&mut b.sr830.ilin, 3),
                    "RMOD" => (&mut b.sr830.rmod, 2),
                    "OFSL" => (&mut b.sr830.ofsl, 3),
                    "SYNC" => (&mut b.sr830.sync, 1),
                    "SENS" => (&mut b.sr830.sens, i64::from(MAX_SENS)),
                    _ => (&mut b.sr830.oflt, i64::from(MAX_OFLT)),
                };
                Self::byte_setting(q, p, field, 0, hi)
            }
            "FMOD" => match (q, p) {
                (true, []) => Ok(Some(u8::from(b.sr830.internal_ref).to_string())),
                (false, [v]) => {
                    let i = int_in(*v, 0, 1)?;
                    b.sync();
                    b.sr830.internal_ref = i == 1;
                    b.track_reference();
                    Ok(None)
                }
                _ => Err(Fault::Illegal),
            },
            "FREQ" => match (q, p) {
                (true, []) => {
                    b.sync();
                    Ok(Some(fmt_frequency(b.reference_hz())))
                }
                (false, [v]) => {
                    let h = f64::from(b.sr830.harmonic);
                    let f = real_in(*v, FREQ_MIN_HZ, FREQ_MAX_HZ / h)?;
                    if !b.sr830.internal_ref {
                        // Allowed only with the internal reference.
                        return Err(Fault::OutOfRange);
                    }
                    b.sync();
                    b.sr830.freq_hz = round_frequency_hz(f);
                    b.track_reference();
                    Ok(None)
                }
                _ => Err(Fault::Illegal),
            },
            "PHAS" => match (q, p) {
                (true, []) => Ok(Some(format!("{:.2}", b.sr830.phase_deg))),
                (false, [v]) => {
                    let x = real_in(*v, -360.0, 729.99)?;
                    let mut w = (x * 100.0).round() / 100.0;
                    while w > 180.0 {
                        w -= 360.0;
                    }
                    while w <= -180.0 {
                        w += 360.0;
                    }
                    b.sync();
                    b.sr830.phase_deg = w;
                    Ok(None)
                }
                _ => Err(Fault::Illegal),
            },
            "HARM" => match (q, p) {
                (true, []) => Ok(Some(b.sr830.harmonic.to_string())),
                (false, [v]) => {
                    let i = int_in(*v, 1, 19_999)?;
                    if i as f64 * b.reference_hz() > FREQ_MAX_HZ {
                        return Err(Fault::OutOfRange);
                    }
                    b.sync();
                    b.sr830.harmonic = i as u32;
                    Ok(None)
                }
                _ => Err(Fault::Illegal),
            },
            "SLVL" => match (q, p) {
                (true, []) => Ok(Some(format!("{:.3}", b.sr830.slvl_vrms))),
                (false, [v]) => {
                    let x = real_in(*v, SLVL_MIN_VRMS, SLVL_MAX_VRMS)?;
                    b.sync();
                    // 2 mV steps.
                    b.sr830.slvl_vrms = (x / 0.002).round() * 0.002;
                    Ok(None)
                }
                _ => Err(Fault::Illegal),
            },
            "DDEF" => match (q, p) {
                (true, [i]) => {
                    let (j, k) = b.sr830.ddef[int_in(*i, 1, 2)? as usize - 1];
                    Ok(Some(format!("{j},{k}")))
                }
                (false, [i, j, k]) => {
                    let ch = int_in(*i, 1, 2)? as usize - 1;
                    b.sr830.ddef[ch] = (int_in(*j, 0, 4)? as u8, int_in(*k, 0, 2)? as u8);
                    Ok(None)
                }
                _ => Err(Fault::Illegal),
            },
            "FPOP" => match (q, p) {
                (true, [i]) => Ok(Some(
                    b.sr830.fpop[int_in(*i, 1, 2)? as usize - 1].to_string(),
                )),
                (false, [i, j]) => {
                    let ch = int_in(*i, 1, 2)? as usize - 1;
                    b.sr830.fpop[ch] = int_in(*j, 0, 1)? as u8;
                    Ok(None)
                }
                _ => Err(Fault::Illegal),
            },
            "OEXP" => match (q, p) {
                (true, [i]) => {
                    let (x, j) = b.sr830.oexp[int_in(*i, 1, 3)? as usize - 1];
                    Ok(Some(format!("{x:.2},{j}")))
                }
                (false, [i, x, j]) => {
                    let ch = int_in(*i, 1, 3)? as usize - 1;
                    let x = real_in(*x, -105.0, 105.0)?;
                    let j = int_in(*j, 0, 2)? as u8;
                    b.sync();
                    b.sr830.oexp[ch] = ((x * 100.0).round() / 100.0, j);
                    Ok(None)
                }
                _ => Err(Fault::Illegal),
            },
            "AOFF" => match (q, p) {
                (false, [i]) => {
                    let ch = int_in(*i, 1, 3)? as usize - 1;
                    let fs = b.sr830.full_scale_v();
                    b.sr830.oexp[ch].0 = 0.0;
                    let v = b.lockin_outputs()[ch];
                    b.sr830.oexp[ch].0 =
                        ((v / fs * 100.0).clamp(-105.0, 105.0) * 100.0).round() / 100.0;
                    Ok(None)
                }
                _ => Err(Fault::Illegal),
            },
            "AGAN" if !q && p.is_empty() => {
                let r = b.lockin_outputs()[2].abs();
                b.sr830.sens = (0..=MAX_SENS)
                    .find(|&i| sensitivity_v(i) * 0.95 >= r)
                    .unwrap_or(MAX_SENS);
                Ok(None)
            }
            "ARSV" if !q && p.is_empty() => {
                b.sr830.rmod = 1;
                Ok(None)
            }
            "APHS" if !q && p.is_empty() => {
                let theta = b.lockin_outputs()[3];
                b.sr830.phase_deg = ((b.sr830.phase_deg + theta + 180.0).rem_euclid(360.0)) - 180.0;
                Ok(None)
            }
            "OUTP" => match (q, p) {
                (true, [i]) => {
                    let i = int_in(*i, 1, 4)? as usize - 1;
                    Ok(Some(fmt_value(b.lockin_outputs()[i])))
                }
                _ => Err(Fault::Illegal),
            },
            "OUTR" => match (q, p) {
                (true, [i]) => {
                    let ch = int_in(*i, 1, 2)? as usize - 1;
                    Ok(Some(fmt_value(Self::display_value(b, ch))))
                }
                _ => Err(Fault::Illegal),
            },
            "OAUX" => match (q, p) {
                (true, [i]) => {
                    int_in(*i, 1, 4)?;
                    Ok(Some(fmt_value(0.0)))
                }
                _ => Err(Fault::Illegal),
            },
            "AUXV" => match (q, p) {
                (true, [i]) => Ok(Some(format!(
                    "{:.3}",
                    b.sr830.auxv[int_in(*i, 1, 4)? as usize - 1]
                ))),
                (false, [i, x]) => {
                    let ch = int_in(*i, 1, 4)? as usize - 1;
                    b.sr830.auxv[ch] = (real_in(*x, -10.5, 10.5)? * 1000.0).round() / 1000.0;
                    Ok(None)
                }
                _ => Err(Fault::Illegal),
            },
            "SNAP" => {
                if !q || !(2..=6).contains(&p.len()) {
                    return Err(Fault::Illegal);
                }
                let v = b.lockin_outputs();
                let mut out = Vec::with_capacity(p.len());
                for &item in p {
                    out.push(match int_in(item, 1, 11)? {
                        i @ 1..=4 => fmt_value(v[i as usize - 1]),
                        5..=8 => fmt_value(0.0),
                        9 => fmt_value(b.reference_hz()),
                        10 => fmt_value(Self::display_value(b, 0)),
                        _ => fmt_value(Self::display_value(b, 1)),
                    });
                }
                Ok(Some(out.join(",")))
            }
            "SRAT" => Self::byte_setting(q, p, &mut b.sr830.srat, 0, 14),
            "STRT" if !q && p.is_empty() => {
                b.sync();
                if b.sr830.scan_started_s.is_none() {
                    b.sr830.scan_started_s = Some(b.plant_time_s());
                }
                Ok(None)
            }
            "PAUS" if !q && p.is_empty() => {
                b.sync();
                b.sr830.scan_points = Self::points(b);
                b.sr830.scan_started_s = None;
                Ok(None)
            }
            "REST" if !q && p.is_empty() => {
                b.sr830.scan_started_s = None;
                b.sr830.scan_points = 0;
                Ok(None)
            }
            "TRIG" if !q && p.is_empty() => Ok(None),
            "STRD" if !q && p.is_empty() => {
                b.sync();
                b.sr830.scan_started_s = Some(b.plant_time_s());
                Ok(None)
            }
            "SPTS" if q && p.is_empty() => {
                b.sync();
                Ok(Some(Self::points(b).to_string()))
            }
            "TRCA" => match (q, p) {
                (true, [i, j, k]) => {
                    let ch = int_in(*i, 1, 2)? as usize - 1;
                    let n = Self::points(b) as i64;
                    let start = int_in(*j, 0, (n - 1).max(0))?;
                    let count = int_in(*k, 1, n - start)?;
                    let item = format!("{},", fmt_value(Self::display_value(b, ch)));
                    Ok(Some(item.repeat(count as usize)))
                }
                _ => Err(Fault::Illegal),
            },
            "SSET" | "RSET" if !q && p.len() == 1 => {
                let i = int_in(p[0], 1, 9)? as usize - 1;
                if name == "SSET" {
                    let mut copy = b.sr830.clone();
                    copy.saved = Vec::new();
                    b.sr830.saved[i] = Some(copy);
                } else if let Some(s) = b.sr830.saved[i].clone() {
                    b.sync();
                    let saved = std::mem::take(&mut b.sr830.saved);
                    let (lias, esr, errs, reference) = (
                        b.sr830.lias,
                        b.sr830.esr,
                        b.sr830.errs,
                        b.sr830.reference_hz,
                    );
                    b.sr830 = s;
                    b.sr830.saved = saved;
                    (
                        b.sr830.lias,
                        b.sr830.esr,
                        b.sr830.errs,
                        b.sr830.reference_hz,
                    ) = (lias, esr, errs, reference);
                } else {
                    return Err(Fault::OutOfRange);
                }
                Ok(None)
            }
            _ => Err(Fault::Illegal),
        }
    }

    fn points(b: &Bench) -> u32 {
        let st = &b.sr830;
        let running = match (st.scan_started_s, st.sample_rate_hz()) {
            (Some(t0), Some(rate)) => ((b.plant_time_s() - t0).max(0.0) * rate) as u32,
            _ => 0,
        };
        (st.scan_points + running).min(16_383)
    }
}

impl Instrument for Sr830Emulator {
    fn name(&self) -> &'static str {
        self.name
    }
    fn terminator(&self) -> &'static [u8] {
        b"\r"
    }
    fn handle(&mut self, line: &str, bench: &mut Bench, iface: Interface) -> Vec<String> {
        let mut replies = Vec::new();
        for cmd in line.split(';').map(str::trim).filter(|c| !c.is_empty()) {
            match self.one(cmd, bench) {
                Ok(Some(r)) => replies.push(r),
                Ok(None) => {}
                Err(f) => {
                    tracing::debug!(cmd, ?f, "SR830 emulator: command refused");
                    bench.sr830.esr |= match f {
                        Fault::Illegal => 1 << 5,
                        Fault::OutOfRange => 1 << 4,
                    };
                }
            }
        }
        let wanted = match iface {
            Interface::Gpib => 1,
            _ => 0,
        };
        if bench.sr830.outx != wanted && !replies.is_empty() {
            tracing::debug!(
                ?iface,
                outx = bench.sr830.outx,
                "SR830 emulator: replies go to the other interface"
            );
            return Vec::new();
        }
        replies
    }
}
