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

use std::f64::consts::SQRT_2;

use super::{Bench, Instrument, Interface};

use shaker_drivers::serial::sr830::{
    FREQ_MAX_HZ, FREQ_MIN_HZ, MAX_OFLT, MAX_SENS, SLVL_MAX_VRMS, SLVL_MIN_VRMS, lias, lock_time_s,
};
pub use shaker_drivers::serial::sr830::{round_frequency_hz, sensitivity_v, time_constant_s};

/// The SR830's settings, status registers and output filter.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Sr830State {
    /// Reply interface: 0 RS-232, 1 GPIB.
    pub outx: u8,
    pub internal_ref: bool,
    /// The internal oscillator's frequency, Hz.
    pub freq_hz: f64,
    pub phase_deg: f64,
    pub harmonic: u32,
    pub rslp: u8,
    pub slvl_vrms: f64,
    pub isrc: u8,
    pub ignd: u8,
    pub icpl: u8,
    pub ilin: u8,
    pub sens: u8,
    pub rmod: u8,
    pub oflt: u8,
    pub ofsl: u8,
    pub sync: u8,
    /// `DDEF` per channel: (display, ratio).
    pub ddef: [(u8, u8); 2],
    pub fpop: [u8; 2],
    /// `OEXP` for X, Y, R: (offset %, expand index).
    pub oexp: [(f64, u8); 3],
    pub auxv: [f64; 4],
    pub locl: u8,
    pub ovrm: u8,
    pub kclk: u8,
    pub alrm: u8,
    pub srat: u8,
    pub send: u8,
    pub tstr: u8,
    pub fast: u8,
    /// Plant time the data-storage scan started at, and points stored before a pause.
    pub scan_started_s: Option<f64>,
    pub scan_points: u32,
    /// Latched LIA status (cleared by `LIAS?`), error status, standard event status.
    pub lias: u8,
    pub errs: u8,
    pub esr: u8,
    pub ese: u8,
    pub sre: u8,
    pub psc: u8,
    pub erre: u8,
    pub liae: u8,
    /// The reference as the PLL last saw it (Hz, none without a reference signal).
    pub reference_hz: Option<f64>,
    /// Plant time until which the reference stays unlocked after a frequency change.
    pub unlocked_until_s: f64,
    /// `OFSL`+1 cascaded RC stages on X and on Y, V rms.
    #[serde(skip)]
    pub(crate) filter: [[f64; 2]; 4],
    #[serde(skip)]
    saved: Vec<Option<Sr830State>>,
}

impl Sr830State {
    /// The state after `*RST` (and at first power-on): internal reference at 1 kHz, sine out
    /// 1.000 V rms, 1 V full scale, 100 ms at 12 dB/oct, RS-232 replies.
    pub fn defaults() -> Self {
        Self {
            outx: 0,
            internal_ref: true,
            freq_hz: 1000.0,
            phase_deg: 0.0,
            harmonic: 1,
            rslp: 0,
            slvl_vrms: 1.0,
            isrc: 0,
            ignd: 0,
            icpl: 0,
            ilin: 0,
            sens: 26,
            rmod: 1,
            oflt: 8,
            ofsl: 1,
            sync: 0,
            ddef: [(0, 0), (0, 0)],
            fpop: [0, 0],
            oexp: [(0.0, 0); 3],
            auxv: [0.0; 4],
            locl: 0,
            ovrm: 0,
            kclk: 1,
            alrm: 1,
            srat: 4,
            send: 1,
            tstr: 0,
            fast: 0,
            scan_started_s: None,
            scan_points: 0,
            lias: 0,
            errs: 0,
            esr: 0x80,
            ese: 0,
            sre: 0,
            psc: 1,
            erre: 0,
            liae: 0,
            reference_hz: None,
            unlocked_until_s: 0.0,
            filter: [[0.0; 2]; 4],
            saved: vec![None; 9],
        }
    }

    /// Full scale in V rms.
    pub fn full_scale_v(&self) -> f64 {
        sensitivity_v(self.sens)
    }

    /// Input-stage headroom over full scale for the reserve mode (the emulator's model:
    /// high reserve 1000×, normal 100×, low noise 10×), capped by the 1 V input range.
    pub fn input_range_vrms(&self) -> f64 {
        let headroom = [1000.0, 100.0, 10.0][usize::from(self.rmod.min(2))];
        (self.full_scale_v() * headroom).min(1.0 / SQRT_2)
    }

    /// The serial poll status byte: bit 0 no scan, 1 no command executing, 2 an enabled error
    /// bit, 3 an enabled LIA bit, 5 an enabled event bit, 6 service request.
    pub fn status_byte(&self) -> u8 {
        let mut s = 0u8;
        if self.scan_started_s.is_none() {
            s |= 1;
        }
        s |= 1 << 1;
        if self.errs & self.erre != 0 {
            s |= 1 << 2;
        }
        if self.lias & self.liae != 0 {
            s |= 1 << 3;
        }
        if self.esr & self.ese != 0 {
            s |= 1 << 5;
        }
        if s & self.sre & !(1 << 6) != 0 {
            s |= 1 << 6;
        }
        s
    }

    /// The sample rate of `SRAT i`, Hz (14 = trigger).
    fn sample_rate_hz(&self) -> Option<f64> {
        (self.srat < 14).then(|| 0.0625 * 2f64.powi(i32::from(self.srat)))
    }
}

/// ENBW of `n` cascaded RC stages of time constant τ, times τ.
pub fn enbw_tau(stages: usize) -> f64 {
    [0.25, 0.125, 3.0 / 32.0, 5.0 / 64.0][stages.clamp(1, 4) - 1]
}

/// Gain of a line notch (Q = 4) at `f`.
fn notch_gain(f: f64, f0: f64) -> f64 {
    let r = f / f0;
    let re = 1.0 - r * r;
    re.abs() / re.hypot(r / 4.0)
}

impl Bench {
    /// The reference the SR830's PLL sees: its own oscillator, or the generator's SYNC (if it is
    /// on and cabled to REF IN).
    pub fn reference_input_hz(&self) -> Option<f64> {
        if self.sr830.internal_ref {
            Some(self.sr830.freq_hz)
        } else if self.fgen.sync_on && self.reference_cable {
            Some(self.fgen.freq_hz)
        } else {
            None
        }
    }

    /// The reference frequency the SR830 reports (`FREQ?`, `SNAP?` item 9).
    pub fn reference_hz(&self) -> f64 {
        self.sr830
            .reference_hz
            .or_else(|| self.reference_input_hz())
            .unwrap_or(self.sr830.freq_hz)
    }

    /// Notes a change of the reference: unlock (latched) for the acquisition time, and the
    /// range bit if the detection frequency crossed 200 Hz.
    pub(crate) fn track_reference(&mut self) {
        let now = self.plant.time_s();
        let input = self.reference_input_hz();
        let st = &mut self.sr830;
        match (st.reference_hz, input) {
            (_, None) => st.lias |= lias::REFERENCE_UNLOCK,
            (Some(old), Some(new)) if (old - new).abs() <= 1e-9 * new => {}
            (old, Some(new)) => {
                if !st.internal_ref {
                    st.lias |= lias::REFERENCE_UNLOCK;
                    st.unlocked_until_s = now + lock_time_s(new);
                }
                let h = f64::from(st.harmonic);
                if old.is_some_and(|o| (o * h > 200.0) != (new * h > 200.0)) {
                    st.lias |= lias::RANGE_CHANGE;
                }
                st.reference_hz = Some(new);
            }
        }
        if input.is_some() && now < st.unlocked_until_s {
            st.lias |= lias::REFERENCE_UNLOCK;
        }
    }

    /// One step of the SR830's input and output filter over `dt` at plant time `t`.
    pub(crate) fn step_lockin(&mut self, t: f64, dt: f64) {
        let drive_f = self.drive().1;
        let (a_g, plant_phase) = self.plant.fundamental();
        let line_hz = self.cfg.line_hz;
        let v_per_g = self.cfg.accel_v_per_g;
        let inverted = self.fgen.polarity_inverted && self.cfg.wiring == super::DriveWiring::Fgen;
        let reference = self.reference_input_hz();
        let st = &mut self.sr830;
        let input_vrms = a_g * v_per_g / SQRT_2;
        let mut seen = if st.isrc >= 2 { 0.0 } else { input_vrms };
        if st.ilin & 1 != 0 {
            seen *= notch_gain(drive_f, line_hz);
        }
        if st.ilin & 2 != 0 {
            seen *= notch_gain(drive_f, 2.0 * line_hz);
        }
        if seen > st.input_range_vrms() {
            st.lias |= lias::INPUT_OVERLOAD;
        }
        let locked = reference.is_some() && t >= st.unlocked_until_s;
        let detect_hz = reference.unwrap_or(0.0) * f64::from(st.harmonic);
        let in_band = locked && (detect_hz - drive_f).abs() < 1e-3;
        let vrms = if in_band { seen } else { 0.0 };
        let phase = plant_phase + if inverted { std::f64::consts::PI } else { 0.0 }
            - st.phase_deg.to_radians();
        let mut input = [vrms * phase.cos(), vrms * phase.sin()];
        let tc = time_constant_s(st.oflt);
        let k = 1.0 - (-dt / tc).exp();
        let stages = usize::from(st.ofsl) + 1;
        let fs = st.full_scale_v();
        // The filter's dynamic range: 10 × full scale at its input.
        if input[0].hypot(input[1]) > 10.0 * fs {
            st.lias |= lias::FILTER_OVERLOAD;
        }
        for stage in st.filter.iter_mut().take(stages) {
            for c in 0..2 {
                stage[c] += (input[c] - stage[c]) * k;
            }
            input = *stage;
        }
    }

    /// X, Y, R (V rms, offsets applied) and θ (degrees) at the SR830's outputs: the filtered
    /// fundamental plus the accelerometer's noise in the filter's bandwidth, saturated at 110 %
    /// of full scale. Latches the output overload bit.
    pub fn lockin_outputs(&mut self) -> [f64; 4] {
        self.sync();
        let st = &self.sr830;
        let tc = time_constant_s(st.oflt);
        let stages = usize::from(st.ofsl) + 1;
        let fs = st.full_scale_v();
        // White noise σ per sample at rate fs_s has density σ²/(fs_s/2); drawn fresh per reading
        // (readings taken more than a few τ apart are nearly independent).
        let enbw = enbw_tau(stages) / tc;
        let sigma_g =
            self.cfg.accel_noise_g * (enbw / (self.cfg.accel_sample_rate_hz / 2.0)).sqrt();
        let sigma_v = sigma_g * self.cfg.accel_v_per_g / SQRT_2;
        let [x, y] = self.sr830.filter[stages - 1];
        let (x, y) = (x + sigma_v * self.normal(), y + sigma_v * self.normal());
        let st = &mut self.sr830;
        let expand = |i: usize| [1.0, 10.0, 100.0][usize::from(st.oexp[i].1.min(2))];
        let ox = x - st.oexp[0].0 / 100.0 * fs;
        let oy = y - st.oexp[1].0 / 100.0 * fs;
        let r = x.hypot(y) - st.oexp[2].0 / 100.0 * fs;
        if ox.abs() * expand(0) > fs || oy.abs() * expand(1) > fs || r.abs() * expand(2) > fs {
            st.lias |= lias::OUTPUT_OVERLOAD;
        }
        // Saturation at 110 % of full scale, of the vector (X, Y and R stay consistent).
        let sat = 1.1 * fs;
        let m = ox.hypot(oy).max(r.abs());
        let k = if m > sat { sat / m } else { 1.0 };
        let (ox, oy, r) = (ox * k, oy * k, r * k);
        let theta = y.atan2(x).to_degrees();
        [ox, oy, r, theta]
    }
}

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
                    b.sr830.scan_started_s = Some(b.plant.time_s());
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
                b.sr830.scan_started_s = Some(b.plant.time_s());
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
            (Some(t0), Some(rate)) => ((b.plant.time_s() - t0).max(0.0) * rate) as u32,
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
