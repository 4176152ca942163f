//! Stanford Research Systems SR830 DSP lock-in amplifier, over RS-232 or GPIB.
//!
//! One file for one instrument: the commands, their ranges and the lock and auto-range state
//! they drive are one chapter of the manual, read together (with the driver's tests against
//! the emulator at the end), hence its length.
//!
//! Commands used (SR830 manual, ch. 5; each documented with its range and reply in
//! docs/instruments.md): `OUTX i` (0 RS-232, 1 GPIB: where replies go), `*IDN?`, `*CLS`,
//! `ERRS?`, `*ESR?`, `*STB?`, `LIAS?`, and, each set and read back, `FMOD`, `HARM`, `ISRC`,
//! `IGND`, `ICPL`, `ILIN`, `RMOD`, `OFSL`, `SYNC`, `OFLT`, `SENS`, `PHAS`, `OEXP i,x,j`, `FREQ`
//! and `SLVL`; readings are `SNAP? 1,2,3,4,9` (X, Y, R in V rms, θ in degrees and the reference
//! frequency, taken at one instant).
//!
//! The whole measurement state is set when the driver connects (reference source, harmonic 1,
//! input A, grounding, coupling, line notch, reserve, slope, synchronous filter, time constant,
//! sensitivity, phase 0, no offset and no expand on X, Y and R), never by `*RST`: a reset turns
//! the sine output on at its default amplitude, which could drive the amplifier.
//!
//! The LIA status bits (`LIAS?`) are latched until read. After a frequency change the driver
//! clears them and waits for lock within a budget, so the unlock every frequency step causes is
//! not taken for a fault; an unlock that persists is one. Each reading reads `LIAS?` *after* its
//! snapshot, so the bits cover the interval the snapshot averages. Auto-range: an input, filter
//! or output overload (or R above 95 % of full scale) steps the sensitivity coarser, clears the
//! bits latched at the old range, waits for the output filter to settle and re-reads; a reading
//! whose R would fit in the next finer range with room to spare steps finer for the next one.
//! The settle time follows the real filter: `n` cascaded RC stages (6 dB/oct each) settle to a
//! residual `ε` after the `t/τ` at which a Γ(n, 1) distribution has `ε` left in its tail
//! (5τ leaves 26 % at 24 dB/oct; 99 % takes 4.6τ, 6.6τ, 8.4τ and 10.0τ at 6, 12, 18 and
//! 24 dB/oct, as the manual's table of settling times has it, and 99.9 % 6.9τ to 13.1τ).
//!
//! The SR830 never answers a set command: every setting is read back and compared, and the
//! standard event status (`*ESR?`: bit 4 EXE, a parameter out of range; bit 5 CMD, an illegal
//! command) is checked after the set-up. `SNAP?` carries its own check: R must equal
//! √(X² + Y²) and θ must equal atan2(Y, X), so a reply that lost or changed a digit in transit is
//! caught and re-read rather than fed to the loop.
//!
//! As a drive source the SR830's sine output has no off switch: its smallest amplitude is
//! 4 mV rms. `set_output(false)` sets that minimum; a rig that drives the amplifier from the SR830
//! needs the amplifier's own enable for a true 0 V (the function generator has `OUTP OFF`).
//!
//! The file stays whole: it is the driver's whole command set in the manual's order (setup,
//! status, ranges, readings), so it is checked against the manual in one place.

use std::f64::consts::SQRT_2;
use std::thread;
use std::time::{Duration, Instant};

use super::error::{SerialError, check_range, close};
use super::link::{Link, LinkConfig};
use super::lockin::{LockIn, LockInReading};
use super::parse::{self, Identity, ParseError};
use super::verify::{Setting, nothing, set_verified};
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
/// Reference frequency limits, Hz.
pub const FREQ_MIN_HZ: f64 = 0.001;
pub const FREQ_MAX_HZ: f64 = 102_000.0;

/// LIA status bits (`LIAS?`, latched until read).
pub mod lias {
    pub const INPUT_OVERLOAD: u8 = 1 << 0;
    pub const FILTER_OVERLOAD: u8 = 1 << 1;
    pub const OUTPUT_OVERLOAD: u8 = 1 << 2;
    pub const REFERENCE_UNLOCK: u8 = 1 << 3;
    /// The detection frequency crossed 200 Hz (the instrument switched frequency range).
    pub const RANGE_CHANGE: u8 = 1 << 4;
    /// The time constant was changed indirectly (by a slope, reserve or frequency change).
    pub const TC_CHANGE: u8 = 1 << 5;
    pub const TRIGGER: u8 = 1 << 6;
}

/// Standard event status bits (`*ESR?`, cleared by reading).
pub mod esr {
    pub const INPUT_QUEUE_OVERFLOW: u8 = 1 << 0;
    pub const OUTPUT_QUEUE_OVERFLOW: u8 = 1 << 2;
    /// A parameter out of range, or a command impossible in the present mode.
    pub const EXECUTION_ERROR: u8 = 1 << 4;
    /// An illegal command.
    pub const COMMAND_ERROR: u8 = 1 << 5;
    pub const USER_REQUEST: u8 = 1 << 6;
    pub const POWER_ON: u8 = 1 << 7;
}

/// Error status bits (`ERRS?`, cleared by reading).
pub mod errs {
    pub const BACKUP: u8 = 1 << 1;
    pub const RAM: u8 = 1 << 2;
    pub const ROM: u8 = 1 << 4;
    pub const GPIB: u8 = 1 << 5;
    pub const DSP: u8 = 1 << 6;
    pub const MATH: u8 = 1 << 7;
}

/// Serial poll status bits (`*STB?`).
pub mod stb {
    /// No data storage scan in progress.
    pub const NO_SCAN: u8 = 1 << 0;
    /// No command execution in progress.
    pub const NO_COMMAND: u8 = 1 << 1;
    /// An enabled (`ERRE`) bit of the error status is set.
    pub const ERROR: u8 = 1 << 2;
    /// An enabled (`LIAE`) bit of the LIA status is set.
    pub const LIA: u8 = 1 << 3;
    /// The output buffer holds a reply.
    pub const MESSAGE_AVAILABLE: u8 = 1 << 4;
    /// An enabled (`*ESE`) bit of the standard event status is set.
    pub const EVENT: u8 = 1 << 5;
    pub const SERVICE_REQUEST: u8 = 1 << 6;
}

/// Names the set bits of a LIA status byte.
pub fn describe_lias(bits: u8) -> String {
    let names = [
        (lias::INPUT_OVERLOAD, "input overload"),
        (lias::FILTER_OVERLOAD, "filter overload"),
        (lias::OUTPUT_OVERLOAD, "output overload"),
        (lias::REFERENCE_UNLOCK, "reference unlock"),
        (lias::RANGE_CHANGE, "frequency range switched"),
        (lias::TC_CHANGE, "time constant changed"),
        (lias::TRIGGER, "triggered"),
    ];
    let v: Vec<&str> = names
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| *n)
        .collect();
    if v.is_empty() {
        "none".into()
    } else {
        v.join(", ")
    }
}

/// Input configuration (`ISRC`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputSource {
    /// Single-ended voltage on A (ISRC 0).
    #[default]
    A,
    /// Differential voltage A − B (ISRC 1).
    AMinusB,
}

/// Input coupling (`ICPL`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Coupling {
    /// AC (ICPL 0): blocks the accelerometer's DC bias; above 160 mHz.
    #[default]
    Ac,
    Dc,
}

/// Input shield grounding (`IGND`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Grounding {
    /// Shield floats through 10 kΩ (IGND 0).
    Float,
    /// Shield to ground (IGND 1).
    #[default]
    Ground,
}

/// Line notch filters (`ILIN`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LineNotch {
    /// No notch (ILIN 0): a drive near 50/60 Hz or their second harmonic is not attenuated.
    #[default]
    None,
    Line,
    TwiceLine,
    Both,
}

/// Dynamic reserve (`RMOD`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reserve {
    High,
    #[default]
    Normal,
    LowNoise,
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
    /// Output filter slope, dB/oct: 6, 12, 18 or 24 (`OFSL`).
    pub filter_slope_db_per_oct: u8,
    /// Initial full-scale sensitivity in V rms (nearest `SENS` step at or above).
    pub sensitivity_v: f64,
    /// Use the internal reference (the SR830's sine output drives the amplifier) rather than an
    /// external one (a function generator's sync drives the reference input).
    pub internal_reference: bool,
    pub input_source: InputSource,
    pub input_coupling: Coupling,
    pub input_grounding: Grounding,
    pub line_notch: LineNotch,
    pub reserve: Reserve,
    /// Synchronous filter below 200 Hz (`SYNC 1`).
    pub sync_filter: bool,
    /// The rig's limit on the sine-out amplitude, peak volts (≤ 5 V rms × √2).
    pub max_drive_volts: f64,
    /// Fraction of a step the output may still lack when a reading is taken after a range or
    /// frequency change (sets the settle wait with the slope and time constant).
    pub settle_error: f64,
    /// How long to wait for the reference to lock after a frequency change, s.
    pub lock_budget_s: f64,
}

impl Default for Sr830Config {
    fn default() -> Self {
        Self {
            link: LinkConfig::default(),
            accel_v_per_g: 0.1,
            time_constant_s: 0.03,
            filter_slope_db_per_oct: 24,
            sensitivity_v: 0.1,
            internal_reference: false,
            input_source: InputSource::A,
            input_coupling: Coupling::Ac,
            input_grounding: Grounding::Ground,
            line_notch: LineNotch::None,
            reserve: Reserve::Normal,
            sync_filter: false,
            max_drive_volts: SLVL_MAX_VRMS * SQRT_2,
            settle_error: 1e-3,
            lock_budget_s: 1.0,
        }
    }
}

/// Time for `poles` cascaded RC stages of time constant `tc_s` to settle to within `error` of
/// a step: the `t` where the tail of a Γ(poles, τ) distribution beyond `t` is `error`.
pub fn settle_time_s(poles: u32, tc_s: f64, error: f64) -> f64 {
    let error = error.clamp(1e-12, 0.5);
    // Tail of Γ(n, 1) beyond x: e^{-x} Σ_{k<n} x^k / k!, decreasing in x.
    let tail = |x: f64| {
        let mut term = 1.0;
        let mut sum = 1.0;
        for k in 1..poles.max(1) {
            term *= x / f64::from(k);
            sum += term;
        }
        (-x).exp() * sum
    };
    let (mut lo, mut hi) = (0.0f64, 100.0f64);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if tail(mid) > error {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi * tc_s
}

/// The SR830's reference acquisition time (manual, specifications): 2 cycles + 5 ms or 40 ms,
/// whichever is greater.
pub fn lock_time_s(freq_hz: f64) -> f64 {
    (2.0 / freq_hz.max(FREQ_MIN_HZ) + 0.005).max(0.040)
}

/// A connected SR830.
pub struct Sr830 {
    link: Link,
    cfg: Sr830Config,
    identity: Identity,
    sens: u8,
    oflt: u8,
    opened: Instant,
    expected_ref_hz: Option<f64>,
    /// A frequency change is waiting for its lock check.
    relock_pending: bool,
    /// The last change (range, frequency, lock) the output filter still has to settle from.
    changed_at: Option<Instant>,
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
    /// Opens the link, selects the reply interface, checks `*IDN?` and the error status, and
    /// sets the whole measurement state (see the module docs), each setting read back.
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
        check_range(DEVICE, "settle_error", cfg.settle_error, 1e-9, 0.5)?;
        check_range(DEVICE, "lock_budget_s", cfg.lock_budget_s, 0.04, 600.0)?;
        if ![6, 12, 18, 24].contains(&cfg.filter_slope_db_per_oct) {
            return Err(SerialError::OutOfRange {
                device: DEVICE.into(),
                what: "filter_slope_db_per_oct (6, 12, 18 or 24)".into(),
                value: f64::from(cfg.filter_slope_db_per_oct),
                min: 6.0,
                max: 24.0,
            });
        }
        let mut link = Link::open(DEVICE, cfg.link.clone())?;
        // Replies go to the interface OUTX names, whatever it was set to before.
        link.send(if link.config().is_gpib() {
            "OUTX 1"
        } else {
            "OUTX 0"
        })?;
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
            expected_ref_hz: None,
            relock_pending: false,
            changed_at: None,
        };
        // Self-test results survive *CLS only until read: read them first.
        let errs = me.error_status()?;
        let fatal = errs & (errs::RAM | errs::ROM | errs::DSP | errs::MATH);
        if fatal != 0 {
            return Err(SerialError::Other {
                device: DEVICE.into(),
                detail: format!(
                    "error status ERRS? = {errs} (bit 2 RAM, 4 ROM, 6 DSP, 7 math error): the instrument needs service"
                ),
            });
        }
        if errs & errs::BACKUP != 0 {
            tracing::warn!("SR830: battery backup error (settings were lost; all are set now)");
        }
        me.link.send("*CLS")?;
        me.apply_measurement_state()?;
        let events = me.event_status()?;
        if events & (esr::EXECUTION_ERROR | esr::COMMAND_ERROR) != 0 {
            return Err(SerialError::InvalidReply {
                device: DEVICE.into(),
                command: "*ESR?".into(),
                reply: events.to_string(),
                detail: "the set-up had a command refused (bit 4: parameter out of range, bit 5: illegal command)".into(),
            });
        }
        // Clear any overload or unlock latched before we took over.
        me.lia_status()?;
        me.changed_at = Some(Instant::now());
        Ok(me)
    }

    fn apply_measurement_state(&mut self) -> Result<(), SerialError> {
        let c = &self.cfg;
        let slope = c.filter_slope_db_per_oct / 6 - 1;
        let settings: [(&str, u8); 10] = [
            ("FMOD", u8::from(c.internal_reference)),
            ("HARM", 1),
            (
                "ISRC",
                match c.input_source {
                    InputSource::A => 0,
                    InputSource::AMinusB => 1,
                },
            ),
            (
                "IGND",
                match c.input_grounding {
                    Grounding::Float => 0,
                    Grounding::Ground => 1,
                },
            ),
            (
                "ICPL",
                match c.input_coupling {
                    Coupling::Ac => 0,
                    Coupling::Dc => 1,
                },
            ),
            (
                "ILIN",
                match c.line_notch {
                    LineNotch::None => 0,
                    LineNotch::Line => 1,
                    LineNotch::TwiceLine => 2,
                    LineNotch::Both => 3,
                },
            ),
            (
                "RMOD",
                match c.reserve {
                    Reserve::High => 0,
                    Reserve::Normal => 1,
                    Reserve::LowNoise => 2,
                },
            ),
            ("OFSL", slope),
            ("SYNC", u8::from(c.sync_filter)),
            ("SENS", self.sens),
        ];
        for (name, i) in settings {
            self.set_verified_index(name, i)?;
        }
        // The time constant after slope and reserve: those may change it indirectly.
        self.set_verified_index("OFLT", self.oflt)?;
        self.set_verified_value("PHAS", 0.0, 0.01)?;
        // No offset and no expand on X, Y and R.
        for ch in 1..=3 {
            self.set_verified_offset_expand(ch)?;
        }
        Ok(())
    }

    fn set_verified_offset_expand(&mut self, channel: u8) -> Result<(), SerialError> {
        let setting = Setting {
            command: &format!("OEXP {channel},0,0"),
            query: &format!("OEXP? {channel}"),
            detail: "offset/expand did not take (read back differs)",
        };
        let parse = |b: &[u8]| parse::parse_f64_list(b, 2);
        set_verified(&mut self.link, &setting, parse, nothing, |back| {
            back[0].abs() < 0.005 && back[1] == 0.0
        })
    }

    pub fn identity(&self) -> &Identity {
        &self.identity
    }
    pub fn link(&self) -> &Link {
        &self.link
    }
    pub fn sensitivity_index(&self) -> u8 {
        self.sens
    }
    pub fn config(&self) -> &Sr830Config {
        &self.cfg
    }

    /// The reference frequency the rig drives at. A reading whose reference is more than 0.1 %
    /// away is treated as an invalid reply (and re-read within the retry budget): a dropped digit
    /// must not pass for a wrong reference, and a real mismatch still fails after the retries.
    /// A change of frequency makes the next reading first clear the latched status and wait for
    /// lock (within `lock_budget_s`).
    pub fn expect_reference_hz(&mut self, freq_hz: Option<f64>) {
        let changed = match (self.expected_ref_hz, freq_hz) {
            (Some(a), Some(b)) => (a - b).abs() > 1e-9 * b.abs(),
            (None, Some(_)) => true,
            _ => false,
        };
        if changed {
            self.relock_pending = true;
        }
        self.expected_ref_hz = freq_hz;
    }

    /// Time for the output filter to settle after a step, with the configured slope, time
    /// constant and `settle_error`.
    pub fn settle_time_s(&self) -> f64 {
        settle_time_s(
            u32::from(self.cfg.filter_slope_db_per_oct / 6),
            time_constant_s(self.oflt),
            self.cfg.settle_error,
        )
    }

    /// Sends `NAME i` and reads `NAME?` back until it says `i` (bounded by the link's retries).
    fn set_verified_index(&mut self, name: &str, index: u8) -> Result<(), SerialError> {
        let setting = Setting {
            command: &format!("{name} {index}"),
            query: &format!("{name}?"),
            detail: "setting did not take (read back differs)",
        };
        set_verified(&mut self.link, &setting, parse_u8, nothing, |&back| {
            back == index
        })
    }

    /// Sends `NAME v` and reads `NAME?` back until it agrees to the instrument's resolution.
    fn set_verified_value(
        &mut self,
        name: &str,
        value: f64,
        abs_tol: f64,
    ) -> Result<(), SerialError> {
        let setting = Setting {
            command: &format!("{name} {value:.6}"),
            query: &format!("{name}?"),
            detail: "setting did not take (read back differs)",
        };
        set_verified(
            &mut self.link,
            &setting,
            parse::parse_f64_reply,
            nothing,
            |&back| close(back, value, 0.0, abs_tol),
        )
    }

    /// Sets the full-scale sensitivity index; the status bits latched at the old range are
    /// cleared and the output filter given its settle time from now.
    pub fn set_sensitivity_index(&mut self, index: u8) -> Result<(), SerialError> {
        check_range(DEVICE, "SENS", f64::from(index), 0.0, f64::from(MAX_SENS))?;
        self.set_verified_index("SENS", index)?;
        self.sens = index;
        self.lia_status()?;
        self.changed_at = Some(Instant::now());
        Ok(())
    }

    /// Reads and clears the LIA status byte (bits in [`lias`]).
    pub fn lia_status(&mut self) -> Result<u8, SerialError> {
        self.link.query("LIAS?", parse_u8)
    }

    /// Reads the serial-poll status byte (bits in [`stb`]).
    pub fn status_byte(&mut self) -> Result<u8, SerialError> {
        self.link.query("*STB?", parse_u8)
    }

    /// Reads and clears the standard event status byte (bits in [`esr`]).
    pub fn event_status(&mut self) -> Result<u8, SerialError> {
        self.link.query("*ESR?", parse_u8)
    }

    /// Reads and clears the error status byte (bits in [`errs`]).
    pub fn error_status(&mut self) -> Result<u8, SerialError> {
        self.link.query("ERRS?", parse_u8)
    }

    /// X, Y, R (V rms), θ (degrees) and the reference frequency (Hz) at one instant, checked
    /// for consistency and against the expected reference.
    pub fn snap(&mut self) -> Result<[f64; 5], SerialError> {
        // The resolution of the reply is well below 1e-4 of full scale.
        let resolution = sensitivity_v(self.sens) * 1e-4;
        let expected = self.expected_ref_hz;
        self.link.query_sized("SNAP? 1,2,3,4,9", 80, |b| {
            let v = parse::parse_f64_list(b, 5)?;
            let [x, y, r, theta] = check_snap([v[0], v[1], v[2], v[3]], resolution)?;
            let f = v[4];
            match expected {
                Some(e) if !close(f, e, 1e-3, 0.0) => Err(ParseError::Unexpected(format!(
                    "reference {f} Hz, expected {e} Hz"
                ))),
                _ => Ok([x, y, r, theta, f]),
            }
        })
    }

    /// Sleeps out what is left of the settle time since the last change.
    fn wait_settled(&self) {
        if let Some(t) = self.changed_at {
            let settle = Duration::from_secs_f64(self.settle_time_s().clamp(0.0, 60.0));
            let since = t.elapsed();
            if since < settle {
                thread::sleep(settle - since);
            }
        }
    }

    /// After a frequency change: clears the latched status, then waits (within
    /// `lock_budget_s`) until a `LIAS?` read shows no unlock.
    fn await_lock(&mut self) -> Result<(), SerialError> {
        let start = Instant::now();
        self.lia_status()?;
        let f = self.expected_ref_hz.unwrap_or(1.0);
        let step = Duration::from_secs_f64(lock_time_s(f).min(0.05));
        let budget = Duration::from_secs_f64(self.cfg.lock_budget_s);
        loop {
            thread::sleep(step);
            let s = self.lia_status()?;
            if s & lias::REFERENCE_UNLOCK == 0 {
                tracing::debug!(
                    freq_hz = f,
                    ms = start.elapsed().as_secs_f64() * 1e3,
                    "SR830 locked"
                );
                self.changed_at = Some(Instant::now());
                return Ok(());
            }
            if start.elapsed() >= budget {
                return Err(SerialError::Other {
                    device: DEVICE.into(),
                    detail: format!(
                        "reference not locked {:.2} s after the change to {f} Hz (is the generator's SYNC output on and cabled to REF IN?)",
                        self.cfg.lock_budget_s
                    ),
                });
            }
        }
    }
}

/// Checks a `SNAP? 1,2,3,4` quadruple: R = √(X² + Y²) and θ = atan2(Y, X), the reply's own
/// checksum. `resolution_v` is the absolute tolerance on R.
pub fn check_snap(v: [f64; 4], resolution_v: f64) -> Result<[f64; 4], ParseError> {
    let [x, y, r, theta] = v;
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

/// Parses `SNAP? 1,2,3,4` and checks R = √(X² + Y²) and θ = atan2(Y, X) ([`check_snap`]).
pub fn parse_snap(bytes: &[u8], resolution_v: f64) -> Result<[f64; 4], ParseError> {
    let v = parse::parse_f64_list(bytes, 4)?;
    check_snap([v[0], v[1], v[2], v[3]], resolution_v)
}

/// Readings per call that may change the range before one is returned.
const MAX_RANGE_STEPS: usize = 8;

impl LockIn for Sr830 {
    type Error = SerialError;

    /// Reads R and θ (see the module docs for the order of status reads and range changes).
    fn read_fundamental(&mut self) -> Result<LockInReading, SerialError> {
        if self.relock_pending {
            self.await_lock()?;
            self.relock_pending = false;
        }
        self.wait_settled();
        let mut ranged = false;
        let mut transient_unlocks = 0;
        for _ in 0..MAX_RANGE_STEPS {
            let [_, _, r, theta, ref_freq_hz] = self.snap()?;
            // Read after the snapshot: the latched bits cover the interval it averages.
            let status = self.lia_status()?;
            let full_scale = sensitivity_v(self.sens);
            let overload_bits =
                status & (lias::INPUT_OVERLOAD | lias::FILTER_OVERLOAD | lias::OUTPUT_OVERLOAD);
            if overload_bits != 0 || r > 0.95 * full_scale {
                if self.sens >= MAX_SENS {
                    return Err(SerialError::OutOfRange {
                        device: DEVICE.into(),
                        what: format!(
                            "R at the coarsest sensitivity ({}), V rms",
                            describe_lias(overload_bits)
                        ),
                        value: r,
                        min: 0.0,
                        max: full_scale,
                    });
                }
                tracing::debug!(
                    sens = self.sens,
                    r,
                    status = %describe_lias(status),
                    "SR830 auto-range: coarser"
                );
                self.set_sensitivity_index(self.sens + 1)?;
                ranged = true;
                self.wait_settled();
                continue;
            }
            if status & lias::REFERENCE_UNLOCK != 0 {
                // Latched: it may be over. Read again; still set means still unlocked.
                let again = self.lia_status()?;
                if again & lias::REFERENCE_UNLOCK != 0 || transient_unlocks >= 1 {
                    return Err(SerialError::Other {
                        device: DEVICE.into(),
                        detail: "reference unlocked (no reference signal at REF IN?)".into(),
                    });
                }
                // Gone again: the snapshot may hold the glitch; let the filter settle, re-read.
                tracing::warn!("SR830: transient reference unlock; reading retaken");
                transient_unlocks += 1;
                self.changed_at = Some(Instant::now());
                self.wait_settled();
                continue;
            }
            let reading = LockInReading {
                t_s: self.opened.elapsed().as_secs_f64(),
                amplitude_g: r * SQRT_2 / self.cfg.accel_v_per_g,
                phase_deg: theta,
                ref_freq_hz,
                sensitivity_v: full_scale,
                time_constant_s: time_constant_s(self.oflt),
                ranged,
            };
            // Finer for the next reading if R fills under 60 % of the next finer range: it then
            // stays well below the 95 % that would step it back.
            if self.sens > 0 && r < 0.6 * sensitivity_v(self.sens - 1) {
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

/// `FREQ` as the SR830 rounds it: to 5 digits or 0.1 mHz, whichever is coarser.
pub fn round_frequency_hz(f: f64) -> f64 {
    let digits_step = 10f64.powi(f.abs().log10().floor() as i32 - 4);
    let step = digits_step.max(1e-4);
    (f / step).round() * step
}

impl DriveSource for Sr830 {
    type Error = SerialError;

    fn set_frequency_hz(&mut self, freq_hz: f64) -> Result<(), SerialError> {
        check_range(DEVICE, "FREQ (Hz)", freq_hz, FREQ_MIN_HZ, FREQ_MAX_HZ)?;
        let f = round_frequency_hz(freq_hz);
        self.set_verified_value("FREQ", f, 1e-9 * f + 1e-6)?;
        self.relock_pending = true;
        Ok(())
    }

    /// Peak volts; the SR830 is set in V rms, at least 4 mV rms, in 2 mV steps.
    fn set_amplitude_volts(&mut self, drive_volts: f64) -> Result<(), SerialError> {
        check_range(
            DEVICE,
            "drive_volts",
            drive_volts,
            0.0,
            self.cfg.max_drive_volts,
        )?;
        let vrms = (drive_volts / SQRT_2).clamp(SLVL_MIN_VRMS, SLVL_MAX_VRMS);
        self.set_verified_value("SLVL", vrms, 1.0e-3 + 1e-9)
    }

    fn set_output(&mut self, on: bool) -> Result<(), SerialError> {
        if !on {
            self.set_verified_value("SLVL", SLVL_MIN_VRMS, 1.0e-3 + 1e-9)?;
        }
        Ok(())
    }

    fn max_amplitude_volts(&self) -> f64 {
        self.cfg.max_drive_volts
    }

    /// The sine output's 4 mV rms minimum (a smaller amplitude is raised to it).
    fn min_amplitude_volts(&self) -> f64 {
        SLVL_MIN_VRMS * SQRT_2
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
    fn settle_times_follow_the_filter_slope() {
        // The RC cascade's residual after 5 τ: e^-5 Σ_{k<n} 5^k/k! — 0.7 % at 6 dB/oct, 26 % at 24.
        let tail = |n: u32, x: f64| {
            let mut t = 1.0;
            let mut s = 1.0;
            for k in 1..n {
                t *= x / f64::from(k);
                s += t;
            }
            (-x).exp() * s
        };
        assert!((tail(4, 5.0) - 0.265).abs() < 1e-3);
        for n in 1..=4 {
            let t = settle_time_s(n, 1.0, 1e-3);
            assert!((tail(n, t) - 1e-3).abs() < 1e-9, "n = {n}: {t}");
        }
        // 99.9 %: 6.91 τ for one pole (ln 1000), 13.06 τ for four; 99 %: 10.0 τ for four (the
        // manual's settling table: 5, 7, 9, 10 τ at 6, 12, 18, 24 dB/oct).
        assert!((settle_time_s(1, 1.0, 1e-3) - 1000f64.ln()).abs() < 1e-6);
        assert!((settle_time_s(4, 0.01, 1e-3) - 0.13062).abs() < 1e-4);
        assert!((settle_time_s(4, 1.0, 1e-2) - 10.045).abs() < 1e-3);
    }

    #[test]
    fn frequencies_round_to_five_digits_or_a_tenth_of_a_millihertz() {
        assert!((round_frequency_hz(80.123456) - 80.123).abs() < 1e-9);
        assert!((round_frequency_hz(1.234567) - 1.2346).abs() < 1e-9);
        assert!((round_frequency_hz(0.0123456) - 0.0123).abs() < 1e-9);
        assert!((round_frequency_hz(12345.67) - 12346.0).abs() < 1e-9);
        assert!((lock_time_s(80.0) - 0.040).abs() < 1e-12);
        assert!((lock_time_s(10.0) - 0.205).abs() < 1e-12);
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
