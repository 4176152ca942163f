//! The instruments' front panels: the function generator's and the SR830's settings and status
//! registers (and the SR830's output filter), as the bench holds them and the command
//! interpreters ([`super::fgen`], [`super::sr830`]) read and set them.

use std::f64::consts::SQRT_2;

use shaker_drivers::serial::sr830::sensitivity_v;

use super::scpi::{self, ScpiErr};

/// The generator's settings (its front panel).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FgenState {
    /// Short form: SIN, SQU, RAMP, PULS, NOIS, DC, USER.
    pub function: String,
    pub freq_hz: f64,
    /// Amplitude as displayed for `load_ohms`, Vpp.
    pub vpp: f64,
    pub offset_v: f64,
    /// VPP, VRMS or DBM.
    pub unit: String,
    /// `OUTP:LOAD`; 9.9E+37 is high impedance.
    pub load_ohms: f64,
    pub output_on: bool,
    pub sync_on: bool,
    pub polarity_inverted: bool,
    pub range_auto: bool,
    pub am: bool,
    pub fm: bool,
    pub pm: bool,
    pub fsk: bool,
    pub pwm: bool,
    pub burst: bool,
    pub sweep: bool,
    pub burst_mode: String,
    pub burst_ncycles: f64,
    pub trigger_source: String,
    pub output_trigger: bool,
    pub trigger_slope: String,
    pub square_dcyc_pct: f64,
    pub ramp_symm_pct: f64,
    pub pulse_period_s: f64,
    pub pulse_width_s: f64,
    pub pulse_dcyc_pct: f64,
    pub pulse_transition_s: f64,
    pub pulse_hold: String,
    pub beeper: bool,
    /// LOC, REM or RWL.
    pub remote: String,
    pub esr: u8,
    pub ese: u8,
    pub sre: u8,
    pub errors: Vec<(i32, String)>,
}

/// High impedance as `OUTP:LOAD?` reports it.
pub const HIGH_Z: f64 = 9.9e37;

impl FgenState {
    /// The power-on (and `*RST`) state: 1 kHz sine, 100 mVpp into 50 Ω, output off, SYNC on.
    pub fn power_on() -> Self {
        Self {
            function: "SIN".into(),
            freq_hz: 1000.0,
            vpp: 0.1,
            offset_v: 0.0,
            unit: "VPP".into(),
            load_ohms: 50.0,
            output_on: false,
            sync_on: true,
            polarity_inverted: false,
            range_auto: true,
            am: false,
            fm: false,
            pm: false,
            fsk: false,
            pwm: false,
            burst: false,
            sweep: false,
            burst_mode: "TRIG".into(),
            burst_ncycles: 1.0,
            trigger_source: "IMM".into(),
            output_trigger: false,
            trigger_slope: "POS".into(),
            square_dcyc_pct: 50.0,
            ramp_symm_pct: 100.0,
            pulse_period_s: 1e-3,
            pulse_width_s: 100e-6,
            pulse_dcyc_pct: 10.0,
            pulse_transition_s: 5e-9,
            pulse_hold: "WIDT".into(),
            beeper: true,
            remote: "LOC".into(),
            esr: 0x80,
            ese: 0,
            sre: 0,
            errors: Vec::new(),
        }
    }

    /// Factor from the 50 Ω amplitude range to the configured load's: 2R/(R + 50).
    pub fn load_factor(&self) -> f64 {
        load_factor(self.load_ohms)
    }

    /// Peak volts at a high-impedance input (the open-circuit output), 0 with the output off.
    pub fn open_circuit_peak_volts(&self) -> f64 {
        if self.output_on {
            self.vpp / self.load_factor()
        } else {
            0.0
        }
    }

    pub(super) fn push_error(&mut self, (code, msg): ScpiErr) {
        self.esr |= match code {
            -199..=-100 => 1 << 5,
            -299..=-200 => 1 << 4,
            -399..=-300 => 1 << 3,
            -499..=-400 => 1 << 2,
            _ => 0,
        };
        if self.errors.len() >= 20 {
            if let Some(last) = self.errors.last_mut() {
                *last = (scpi::QUEUE_OVERFLOW.0, scpi::QUEUE_OVERFLOW.1.to_string());
            }
        } else {
            self.errors.push((code, msg.to_string()));
        }
    }
}

/// 2R/(R + 50) for a load of `r` ohms (2 into high impedance).
pub(super) fn load_factor(r: f64) -> f64 {
    if r >= 1e37 { 2.0 } else { 2.0 * r / (r + 50.0) }
}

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
    pub(super) saved: Vec<Option<Sr830State>>,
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
    pub(super) fn sample_rate_hz(&self) -> Option<f64> {
        (self.srat < 14).then(|| 0.0625 * 2f64.powi(i32::from(self.srat)))
    }
}
