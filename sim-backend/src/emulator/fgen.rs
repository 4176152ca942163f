//! The emulated Agilent 33220A / 33250A function generator: the SCPI command set of the
//! 33220A user's guide (ch. 4) — short and long forms in any case, the optional `SOURce`
//! prefix and other optional nodes, compound commands, `MIN`/`MAX`/`DEF`, unit suffixes
//! (`KHZ`, `MHZ`, `MV`, `VPP`, `VRMS`, `DBM`, ...), a query for every setting, `APPLy`, the
//! common commands and the error queue with the SCPI codes (-102, -104, -108, -109, -113, -131,
//! -138, -221, -222, -224, -350; ESR bits 4 and 5 set with them). Replies end in LF.
//!
//! Out-of-range numbers are clipped to the limit and reported as -222 "Data out of range;value
//! clipped to upper/lower limit", as the instrument does. The amplitude limits follow the load
//! setting: 10 mVpp–10 Vpp into 50 Ω on the 33220A (1 mVpp on the 33250A), scaled by 2R/(R+50),
//! so into high impedance (`OUTP:LOAD INF`) the 33220A's floor is 20 mVpp; changing the load
//! rescales the displayed amplitude and offset, not the output. The physical output (what the
//! emulated amplifier sees, a true high-impedance input) is the open-circuit voltage, so a load
//! set to 50 Ω in front of a high-impedance amplifier doubles the drive, as on the bench.
//! `OUTP:SYNC OFF` removes the SR830's reference; `APPLy` switches the output on.
//!
//! The same emulated generator answers as a 33250A on RS-232 (the pty: commands other than
//! `SYST:REM`/`SYST:RWL` are ignored until it is put in remote, standing in for the manual's
//! "unpredictable results") and as a 33220A on its LAN socket (TCP).
//!
//! The file stays whole: it is the generator's emulated SCPI tree in the manual's order, so it is
//! checked against the manual in one place.

use std::f64::consts::SQRT_2;
use std::sync::OnceLock;

use super::bench::{Bench, Instrument, Interface};
use super::scpi::{self, Num, Pattern, Quantity, ScpiErr, Unit};
use super::state::{FgenState, HIGH_Z, load_factor};

/// The model an endpoint answers as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FgenModel {
    A33220,
    A33250,
}

impl FgenModel {
    fn idn(self) -> &'static str {
        match self {
            FgenModel::A33220 => "Agilent Technologies,33220A,MY44012345,2.02-2.02-22-2",
            FgenModel::A33250 => "Agilent Technologies,33250A,0,1.03-1.01-1.00-03-1",
        }
    }
    /// Amplitude range into 50 Ω, Vpp.
    fn vpp_50_ohm(self) -> (f64, f64) {
        match self {
            FgenModel::A33220 => (0.01, 10.0),
            FgenModel::A33250 => (0.001, 10.0),
        }
    }
    /// Highest frequency of a function, Hz.
    fn max_freq_hz(self, function: &str) -> f64 {
        match (self, function) {
            (FgenModel::A33220, "SIN" | "SQU") => 20e6,
            (FgenModel::A33220, "RAMP") => 200e3,
            (FgenModel::A33220, "PULS") => 5e6,
            (FgenModel::A33220, _) => 6e6,
            (FgenModel::A33250, "SIN" | "SQU") => 80e6,
            (FgenModel::A33250, "RAMP") => 1e6,
            (FgenModel::A33250, "PULS") => 50e6,
            (FgenModel::A33250, _) => 25e6,
        }
    }
}

/// 4 significant digits, never finer than 0.1 mV (the generators' amplitude resolution).
fn round_amplitude(vpp: f64) -> f64 {
    let step = 10f64
        .powi(vpp.abs().max(1e-4).log10().floor() as i32 - 3)
        .max(1e-4);
    (vpp / step).round() * step
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Cmd {
    Apply(&'static str),
    ApplyQuery,
    Func,
    SquDcyc,
    RampSymm,
    PulsWidth,
    PulsDcyc,
    PulsTran,
    PulsHold,
    PulsPer,
    Freq,
    Volt,
    VoltOffs,
    VoltHigh,
    VoltLow,
    VoltUnit,
    VoltRangAuto,
    Outp,
    OutpLoad,
    OutpPol,
    OutpSync,
    OutpTrig,
    OutpTrigSlop,
    Mod(&'static str),
    BursState,
    BursMode,
    BursNcyc,
    SweState,
    TrigSour,
    SystErr,
    SystRem,
    SystLoc,
    SystRwl,
    SystRlst,
    SystBeep,
    SystBeepStat,
    SystVers,
}

fn table() -> &'static [(Pattern, Cmd)] {
    static T: OnceLock<Vec<(Pattern, Cmd)>> = OnceLock::new();
    T.get_or_init(|| {
        let src: &[(&str, Cmd)] = &[
            ("APPLy:SINusoid", Cmd::Apply("SIN")),
            ("APPLy:SQUare", Cmd::Apply("SQU")),
            ("APPLy:RAMP", Cmd::Apply("RAMP")),
            ("APPLy:PULSe", Cmd::Apply("PULS")),
            ("APPLy:NOISe", Cmd::Apply("NOIS")),
            ("APPLy:DC", Cmd::Apply("DC")),
            ("APPLy:USER", Cmd::Apply("USER")),
            ("APPLy", Cmd::ApplyQuery),
            ("[SOURce:]FUNCtion:SQUare:DCYCle", Cmd::SquDcyc),
            ("[SOURce:]FUNCtion:RAMP:SYMMetry", Cmd::RampSymm),
            ("[SOURce:]FUNCtion:PULSe:WIDTh", Cmd::PulsWidth),
            ("[SOURce:]FUNCtion:PULSe:DCYCle", Cmd::PulsDcyc),
            ("[SOURce:]FUNCtion:PULSe:TRANsition", Cmd::PulsTran),
            ("[SOURce:]FUNCtion:PULSe:HOLD", Cmd::PulsHold),
            ("[SOURce:]FUNCtion[:SHAPe]", Cmd::Func),
            ("[SOURce:]PULSe:PERiod", Cmd::PulsPer),
            ("[SOURce:]FREQuency[:FIXed]", Cmd::Freq),
            ("[SOURce:]VOLTage[:LEVel][:IMMediate]:OFFSet", Cmd::VoltOffs),
            ("[SOURce:]VOLTage[:LEVel][:IMMediate]:HIGH", Cmd::VoltHigh),
            ("[SOURce:]VOLTage[:LEVel][:IMMediate]:LOW", Cmd::VoltLow),
            ("[SOURce:]VOLTage:UNIT", Cmd::VoltUnit),
            ("[SOURce:]VOLTage:RANGe:AUTO", Cmd::VoltRangAuto),
            (
                "[SOURce:]VOLTage[:LEVel][:IMMediate][:AMPLitude]",
                Cmd::Volt,
            ),
            ("OUTPut:LOAD", Cmd::OutpLoad),
            ("OUTPut:POLarity", Cmd::OutpPol),
            ("OUTPut:SYNC", Cmd::OutpSync),
            ("OUTPut:TRIGger:SLOPe", Cmd::OutpTrigSlop),
            ("OUTPut:TRIGger", Cmd::OutpTrig),
            ("OUTPut[:STATe]", Cmd::Outp),
            ("[SOURce:]AM:STATe", Cmd::Mod("AM")),
            ("[SOURce:]FM:STATe", Cmd::Mod("FM")),
            ("[SOURce:]PM:STATe", Cmd::Mod("PM")),
            ("[SOURce:]FSKey:STATe", Cmd::Mod("FSK")),
            ("[SOURce:]PWM:STATe", Cmd::Mod("PWM")),
            ("[SOURce:]BURSt:STATe", Cmd::BursState),
            ("[SOURce:]BURSt:MODE", Cmd::BursMode),
            ("[SOURce:]BURSt:NCYCles", Cmd::BursNcyc),
            ("[SOURce:]SWEep:STATe", Cmd::SweState),
            ("TRIGger[:SEQuence]:SOURce", Cmd::TrigSour),
            ("SYSTem:ERRor[:NEXT]", Cmd::SystErr),
            ("SYSTem:REMote", Cmd::SystRem),
            ("SYSTem:LOCal", Cmd::SystLoc),
            ("SYSTem:RWLock", Cmd::SystRwl),
            ("SYSTem:COMMunicate:RLSTate", Cmd::SystRlst),
            ("SYSTem:BEEPer:STATe", Cmd::SystBeepStat),
            ("SYSTem:BEEPer[:IMMediate]", Cmd::SystBeep),
            ("SYSTem:VERSion", Cmd::SystVers),
        ];
        src.iter().map(|(p, c)| (Pattern::new(p), *c)).collect()
    })
}

/// The function generator's command interpreter on one endpoint.
#[derive(Debug)]
pub struct FgenEmulator {
    model: FgenModel,
    name: &'static str,
}

impl FgenEmulator {
    pub fn new(model: FgenModel, name: &'static str) -> Self {
        Self { model, name }
    }
}

const FUNCTIONS: [&str; 7] = ["SINusoid", "SQUare", "RAMP", "PULSe", "NOISe", "DC", "USER"];

type Out = Result<Option<String>, ScpiErr>;

fn one_param(u: &Unit) -> Result<&str, ScpiErr> {
    match u.params.as_slice() {
        [p] => Ok(p.as_str()),
        [] => Err(scpi::MISSING_PARAMETER),
        _ => Err(scpi::PARAMETER_NOT_ALLOWED),
    }
}

fn no_params(u: &Unit) -> Result<(), ScpiErr> {
    if u.params.is_empty() {
        Ok(())
    } else {
        Err(scpi::PARAMETER_NOT_ALLOWED)
    }
}

/// Resolves a numeric parameter against [min, max] (default `def`), clipping as the
/// instrument does; the clip error is queued and the clipped value still applied.
fn resolve(n: Num, min: f64, max: f64, def: f64, st: &mut FgenState) -> f64 {
    match n {
        Num::Min => min,
        Num::Max => max,
        Num::Def => def,
        Num::Inf => max,
        Num::Value(v) | Num::Amplitude(v, _) => {
            if v > max * (1.0 + 1e-12) {
                st.push_error(scpi::CLIPPED_UPPER);
                max
            } else if v < min * (1.0 - 1e-12) {
                st.push_error(scpi::CLIPPED_LOWER);
                min
            } else {
                v
            }
        }
    }
}

/// A numeric query: the value, or its MIN/MAX limit.
fn num_query(u: &Unit, value: f64, min: f64, max: f64, q: Quantity) -> Out {
    match u.params.as_slice() {
        [] => Ok(Some(scpi::nr3(value))),
        [p] => match scpi::numeric(p, q)? {
            Num::Min => Ok(Some(scpi::nr3(min))),
            Num::Max => Ok(Some(scpi::nr3(max))),
            _ => Err(scpi::ILLEGAL_PARAMETER),
        },
        _ => Err(scpi::PARAMETER_NOT_ALLOWED),
    }
}

fn bool_reply(b: bool) -> Out {
    Ok(Some(u8::from(b).to_string()))
}

impl FgenEmulator {
    /// Amplitude limits in Vpp for the present load and offset.
    fn vpp_limits(&self, st: &FgenState) -> (f64, f64) {
        let (lo, hi) = self.model.vpp_50_ohm();
        let k = st.load_factor();
        let max = (hi * k - 2.0 * st.offset_v.abs()).max(lo * k);
        (lo * k, max)
    }

    /// Converts an amplitude in `unit` to Vpp (sine), or a settings conflict.
    fn to_vpp(v: f64, unit: &str, st: &FgenState) -> Result<f64, ScpiErr> {
        match unit {
            "VRMS" => Ok(v * 2.0 * SQRT_2),
            "DBM" => {
                if st.load_ohms >= 1e37 {
                    return Err(scpi::SETTINGS_CONFLICT);
                }
                let vrms = (1e-3 * st.load_ohms * 10f64.powf(v / 10.0)).sqrt();
                Ok(vrms * 2.0 * SQRT_2)
            }
            _ => Ok(v),
        }
    }

    fn from_vpp(vpp: f64, unit: &str, st: &FgenState) -> f64 {
        match unit {
            "VRMS" => vpp / (2.0 * SQRT_2),
            "DBM" if st.load_ohms < 1e37 => {
                let vrms = vpp / (2.0 * SQRT_2);
                10.0 * (vrms * vrms / st.load_ohms / 1e-3).log10()
            }
            _ => vpp,
        }
    }

    fn set_amplitude(&self, n: Num, st: &mut FgenState) -> Result<(), ScpiErr> {
        let (lo, hi) = self.vpp_limits(st);
        let vpp = match n {
            Num::Value(v) => Self::to_vpp(v, &st.unit.clone(), st)?,
            Num::Amplitude(v, unit) => {
                let u = match unit {
                    scpi::AmplUnit::Vpp => "VPP",
                    scpi::AmplUnit::Vrms => "VRMS",
                    scpi::AmplUnit::Dbm => "DBM",
                };
                Self::to_vpp(v, u, st)?
            }
            other => resolve(other, lo, hi, 0.1 * st.load_factor(), st),
        };
        let vpp = resolve(Num::Value(vpp), lo, hi, 0.1, st);
        st.vpp = round_amplitude(vpp).clamp(lo, hi);
        Ok(())
    }

    fn set_frequency(&self, n: Num, st: &mut FgenState) {
        let max = self.model.max_freq_hz(&st.function);
        let f = resolve(n, 1e-6, max, 1000.0, st);
        st.freq_hz = (f * 1e6).round() / 1e6;
    }

    fn offset_limit(&self, st: &FgenState) -> f64 {
        let (_, hi) = self.model.vpp_50_ohm();
        (hi * st.load_factor() / 2.0 - st.vpp / 2.0).max(0.0)
    }

    fn handle_unit(&self, u: &Unit, b: &mut Bench) -> Out {
        let node = u.nodes[0].as_str();
        if node.starts_with('*') {
            return self.common(node, u, b);
        }
        let Some(cmd) = table()
            .iter()
            .find(|(p, _)| p.matches(&u.nodes))
            .map(|(_, c)| *c)
        else {
            return Err(scpi::UNDEFINED_HEADER);
        };
        if matches!(cmd, Cmd::Freq | Cmd::Volt | Cmd::Outp | Cmd::Apply(_)) {
            // The drive changes: bring the plant up to now first.
            b.sync();
        }
        let st = &mut b.fgen;
        let q = u.query;
        match cmd {
            Cmd::Apply(func) => {
                if q {
                    return Err(scpi::UNDEFINED_HEADER);
                }
                if u.params.len() > 3 {
                    return Err(scpi::PARAMETER_NOT_ALLOWED);
                }
                st.function = func.to_string();
                if let Some(p) = u.params.first() {
                    let n = scpi::numeric(p, Quantity::Frequency)?;
                    self.set_frequency(n, st);
                }
                if let Some(p) = u.params.get(1) {
                    let n = scpi::numeric(p, Quantity::Amplitude)?;
                    self.set_amplitude(n, st)?;
                }
                if let Some(p) = u.params.get(2) {
                    let lim = self.offset_limit(st);
                    let n = scpi::numeric(p, Quantity::Voltage)?;
                    st.offset_v = resolve(n, -lim, lim, 0.0, st);
                }
                st.am = false;
                st.fm = false;
                st.pm = false;
                st.fsk = false;
                st.pwm = false;
                st.burst = false;
                st.sweep = false;
                // APPLy switches the output on.
                st.output_on = true;
                Ok(None)
            }
            Cmd::ApplyQuery => {
                if !q {
                    return Err(scpi::UNDEFINED_HEADER);
                }
                no_params(u)?;
                let ampl = Self::from_vpp(st.vpp, &st.unit, st);
                Ok(Some(format!(
                    "\"{} {},{},{}\"",
                    st.function,
                    scpi::nr3(st.freq_hz),
                    scpi::nr3(ampl),
                    scpi::nr3(st.offset_v)
                )))
            }
            Cmd::Func => {
                if q {
                    no_params(u)?;
                    return Ok(Some(st.function.clone()));
                }
                let i = scpi::choice(one_param(u)?, &FUNCTIONS)?;
                st.function = scpi::short_form(FUNCTIONS[i]);
                let max = self.model.max_freq_hz(&st.function);
                if st.freq_hz > max {
                    st.freq_hz = max;
                    st.push_error(scpi::SETTINGS_CONFLICT);
                }
                if st.function != "PULS" {
                    st.pwm = false;
                }
                Ok(None)
            }
            Cmd::SquDcyc => self.plain_num(u, st, 20.0, 80.0, 50.0, |s| &mut s.square_dcyc_pct),
            Cmd::RampSymm => self.plain_num(u, st, 0.0, 100.0, 100.0, |s| &mut s.ramp_symm_pct),
            Cmd::PulsDcyc => self.plain_num(u, st, 0.0, 100.0, 10.0, |s| &mut s.pulse_dcyc_pct),
            Cmd::PulsWidth => self.time_num(u, st, 20e-9, 2000.0, 100e-6, |s| &mut s.pulse_width_s),
            Cmd::PulsTran => {
                self.time_num(u, st, 5e-9, 100e-9, 5e-9, |s| &mut s.pulse_transition_s)
            }
            Cmd::PulsPer => self.time_num(u, st, 200e-9, 2000.0, 1e-3, |s| &mut s.pulse_period_s),
            Cmd::PulsHold => self.word(u, st, &["WIDTh", "DCYCle"], |s| &mut s.pulse_hold),
            Cmd::Freq => {
                let max = self.model.max_freq_hz(&st.function);
                if q {
                    return num_query(u, st.freq_hz, 1e-6, max, Quantity::Frequency);
                }
                let n = scpi::numeric(one_param(u)?, Quantity::Frequency)?;
                self.set_frequency(n, st);
                Ok(None)
            }
            Cmd::Volt => {
                let (lo, hi) = self.vpp_limits(st);
                if q {
                    let unit = st.unit.clone();
                    let conv = |v: f64| Self::from_vpp(v, &unit, st);
                    return num_query(u, conv(st.vpp), conv(lo), conv(hi), Quantity::Amplitude);
                }
                let n = scpi::numeric(one_param(u)?, Quantity::Amplitude)?;
                self.set_amplitude(n, st)?;
                Ok(None)
            }
            Cmd::VoltOffs => {
                let lim = self.offset_limit(st);
                if q {
                    return num_query(u, st.offset_v, -lim, lim, Quantity::Voltage);
                }
                let n = scpi::numeric(one_param(u)?, Quantity::Voltage)?;
                st.offset_v = resolve(n, -lim, lim, 0.0, st);
                Ok(None)
            }
            Cmd::VoltHigh | Cmd::VoltLow => {
                let (lo_vpp, _) = self.vpp_limits(st);
                let (_, hi50) = self.model.vpp_50_ohm();
                let vmax = hi50 * st.load_factor() / 2.0;
                let high = st.offset_v + st.vpp / 2.0;
                let low = st.offset_v - st.vpp / 2.0;
                let is_high = cmd == Cmd::VoltHigh;
                if q {
                    let v = if is_high { high } else { low };
                    return num_query(u, v, -vmax, vmax, Quantity::Voltage);
                }
                let n = scpi::numeric(one_param(u)?, Quantity::Voltage)?;
                let (h, l) = if is_high {
                    let h = resolve(n, low + lo_vpp, vmax, 0.05, st);
                    (h, low)
                } else {
                    let l = resolve(n, -vmax, high - lo_vpp, -0.05, st);
                    (high, l)
                };
                st.vpp = round_amplitude(h - l);
                st.offset_v = (h + l) / 2.0;
                Ok(None)
            }
            Cmd::VoltUnit => {
                if q {
                    no_params(u)?;
                    return Ok(Some(st.unit.clone()));
                }
                let i = scpi::choice(one_param(u)?, &["VPP", "VRMS", "DBM"])?;
                if i == 2 && st.load_ohms >= 1e37 {
                    return Err(scpi::SETTINGS_CONFLICT);
                }
                st.unit = ["VPP", "VRMS", "DBM"][i].into();
                Ok(None)
            }
            Cmd::VoltRangAuto => {
                if q {
                    no_params(u)?;
                    return bool_reply(st.range_auto);
                }
                let p = one_param(u)?;
                st.range_auto = if p.eq_ignore_ascii_case("ONCE") {
                    false
                } else {
                    scpi::boolean(p)?
                };
                Ok(None)
            }
            Cmd::Outp => {
                if q {
                    no_params(u)?;
                    return bool_reply(st.output_on);
                }
                st.output_on = scpi::boolean(one_param(u)?)?;
                Ok(None)
            }
            Cmd::OutpLoad => {
                if q {
                    return num_query(u, st.load_ohms, 1.0, 10e3, Quantity::Resistance);
                }
                let r = match scpi::numeric(one_param(u)?, Quantity::Resistance)? {
                    Num::Inf => HIGH_Z,
                    n => resolve(n, 1.0, 10e3, 50.0, st),
                };
                // The output stays; what is displayed for it scales with the load.
                let scale = load_factor(r) / st.load_factor();
                st.vpp *= scale;
                st.offset_v *= scale;
                st.load_ohms = r;
                if r >= 1e37 && st.unit == "DBM" {
                    st.unit = "VPP".into();
                }
                Ok(None)
            }
            Cmd::OutpPol => {
                if q {
                    no_params(u)?;
                    return Ok(Some(
                        if st.polarity_inverted { "INV" } else { "NORM" }.into(),
                    ));
                }
                st.polarity_inverted = scpi::choice(one_param(u)?, &["NORMal", "INVerted"])? == 1;
                Ok(None)
            }
            Cmd::OutpSync => self.flag(u, st, |s| &mut s.sync_on),
            Cmd::OutpTrig => self.flag(u, st, |s| &mut s.output_trigger),
            Cmd::OutpTrigSlop => {
                self.word(u, st, &["POSitive", "NEGative"], |s| &mut s.trigger_slope)
            }
            Cmd::Mod(m) => {
                if m == "PM" && self.model == FgenModel::A33250 {
                    return Err(scpi::UNDEFINED_HEADER);
                }
                match m {
                    "AM" => self.flag(u, st, |s| &mut s.am),
                    "FM" => self.flag(u, st, |s| &mut s.fm),
                    "PM" => self.flag(u, st, |s| &mut s.pm),
                    "FSK" => self.flag(u, st, |s| &mut s.fsk),
                    _ => {
                        if !q && st.function != "PULS" && scpi::boolean(one_param(u)?)? {
                            return Err(scpi::SETTINGS_CONFLICT);
                        }
                        self.flag(u, st, |s| &mut s.pwm)
                    }
                }
            }
            Cmd::BursState => self.flag(u, st, |s| &mut s.burst),
            Cmd::SweState => self.flag(u, st, |s| &mut s.sweep),
            Cmd::BursMode => self.word(u, st, &["TRIGgered", "GATed"], |s| &mut s.burst_mode),
            Cmd::BursNcyc => {
                if q {
                    return num_query(u, st.burst_ncycles, 1.0, 50_000.0, Quantity::Plain);
                }
                let p = one_param(u)?;
                st.burst_ncycles =
                    if p.eq_ignore_ascii_case("INF") || p.eq_ignore_ascii_case("INFINITY") {
                        HIGH_Z
                    } else {
                        let n = scpi::numeric(p, Quantity::Plain)?;
                        resolve(n, 1.0, 50_000.0, 1.0, st).round()
                    };
                Ok(None)
            }
            Cmd::TrigSour => self.word(u, st, &["IMMediate", "EXTernal", "BUS"], |s| {
                &mut s.trigger_source
            }),
            Cmd::SystErr => {
                if !q {
                    return Err(scpi::UNDEFINED_HEADER);
                }
                no_params(u)?;
                Ok(Some(if st.errors.is_empty() {
                    "+0,\"No error\"".to_string()
                } else {
                    let (c, m) = st.errors.remove(0);
                    format!("{c:+},\"{m}\"")
                }))
            }
            Cmd::SystRem | Cmd::SystLoc | Cmd::SystRwl => {
                if q {
                    return Err(scpi::UNDEFINED_HEADER);
                }
                no_params(u)?;
                st.remote = match cmd {
                    Cmd::SystRem => "REM",
                    Cmd::SystLoc => "LOC",
                    _ => "RWL",
                }
                .into();
                Ok(None)
            }
            Cmd::SystRlst => self.word(u, st, &["LOCal", "REMote", "RWLock"], |s| &mut s.remote),
            Cmd::SystBeep => {
                if q {
                    return Err(scpi::UNDEFINED_HEADER);
                }
                no_params(u)?;
                Ok(None)
            }
            Cmd::SystBeepStat => self.flag(u, st, |s| &mut s.beeper),
            Cmd::SystVers => {
                if !q {
                    return Err(scpi::UNDEFINED_HEADER);
                }
                Ok(Some("1999.0".into()))
            }
        }
    }

    fn flag(&self, u: &Unit, st: &mut FgenState, f: fn(&mut FgenState) -> &mut bool) -> Out {
        if u.query {
            no_params(u)?;
            return bool_reply(*f(st));
        }
        let v = scpi::boolean(one_param(u)?)?;
        *f(st) = v;
        Ok(None)
    }

    fn word(
        &self,
        u: &Unit,
        st: &mut FgenState,
        choices: &[&str],
        f: fn(&mut FgenState) -> &mut String,
    ) -> Out {
        if u.query {
            no_params(u)?;
            return Ok(Some(f(st).clone()));
        }
        let i = scpi::choice(one_param(u)?, choices)?;
        *f(st) = scpi::short_form(choices[i]);
        Ok(None)
    }

    fn plain_num(
        &self,
        u: &Unit,
        st: &mut FgenState,
        min: f64,
        max: f64,
        def: f64,
        f: fn(&mut FgenState) -> &mut f64,
    ) -> Out {
        self.quantity_num(u, st, min, max, def, Quantity::Plain, f)
    }

    fn time_num(
        &self,
        u: &Unit,
        st: &mut FgenState,
        min: f64,
        max: f64,
        def: f64,
        f: fn(&mut FgenState) -> &mut f64,
    ) -> Out {
        self.quantity_num(u, st, min, max, def, Quantity::Time, f)
    }

    #[allow(clippy::too_many_arguments)]
    fn quantity_num(
        &self,
        u: &Unit,
        st: &mut FgenState,
        min: f64,
        max: f64,
        def: f64,
        q: Quantity,
        f: fn(&mut FgenState) -> &mut f64,
    ) -> Out {
        if u.query {
            let v = *f(st);
            return num_query(u, v, min, max, q);
        }
        let n = scpi::numeric(one_param(u)?, q)?;
        let v = resolve(n, min, max, def, st);
        *f(st) = v;
        Ok(None)
    }

    fn common(&self, node: &str, u: &Unit, b: &mut Bench) -> Out {
        let q = u.query;
        let st = &mut b.fgen;
        let int_param = |u: &Unit| -> Result<u8, ScpiErr> {
            let v: f64 = one_param(u)?.parse().map_err(|_| scpi::DATA_TYPE_ERROR)?;
            if (0.0..=255.0).contains(&v) {
                Ok(v.round() as u8)
            } else {
                Err(scpi::CLIPPED_UPPER)
            }
        };
        match (node, q) {
            ("*IDN", true) => Ok(Some(self.model.idn().into())),
            ("*RST", false) => {
                b.sync();
                let keep = (
                    std::mem::take(&mut b.fgen.errors),
                    b.fgen.esr,
                    b.fgen.remote.clone(),
                );
                b.fgen = FgenState::power_on();
                (b.fgen.errors, b.fgen.esr, b.fgen.remote) = keep;
                Ok(None)
            }
            ("*CLS", false) => {
                st.errors.clear();
                st.esr = 0;
                Ok(None)
            }
            ("*OPC", true) => Ok(Some("1".into())),
            ("*OPC", false) => {
                st.esr |= 1;
                Ok(None)
            }
            ("*WAI" | "*TRG", false) => Ok(None),
            ("*ESR", true) => {
                let e = st.esr;
                st.esr = 0;
                Ok(Some(format!("{e:+}")))
            }
            ("*ESE", true) => Ok(Some(format!("{:+}", st.ese))),
            ("*ESE", false) => {
                st.ese = int_param(u)?;
                Ok(None)
            }
            ("*SRE", true) => Ok(Some(format!("{:+}", st.sre))),
            ("*SRE", false) => {
                st.sre = int_param(u)?;
                Ok(None)
            }
            ("*STB", true) => {
                let mut s = 0u8;
                if !st.errors.is_empty() {
                    s |= 1 << 2;
                }
                if st.esr & st.ese != 0 {
                    s |= 1 << 5;
                }
                if s & st.sre != 0 {
                    s |= 1 << 6;
                }
                Ok(Some(format!("{s:+}")))
            }
            ("*TST", true) => Ok(Some("+0".into())),
            _ => Err(scpi::UNDEFINED_HEADER),
        }
    }
}

impl Instrument for FgenEmulator {
    fn name(&self) -> &'static str {
        self.name
    }
    fn terminator(&self) -> &'static [u8] {
        b"\n"
    }
    fn handle(&mut self, line: &str, bench: &mut Bench, iface: Interface) -> Vec<String> {
        let units = scpi::split_units(line);
        if iface == Interface::Rs232 && bench.fgen.remote == "LOC" {
            // In local, an RS-232 generator takes nothing but the switch to remote.
            let mut path = Vec::new();
            let wants_remote = units.iter().any(|t| {
                matches!(scpi::parse_unit(t, &mut path), Ok(Some(u))
                    if table().iter().any(|(p, c)| matches!(c, Cmd::SystRem | Cmd::SystRwl) && p.matches(&u.nodes)))
            });
            if !wants_remote {
                tracing::debug!(line, "33250A emulator in local: ignored");
                return Vec::new();
            }
        } else if iface != Interface::Rs232 && bench.fgen.remote == "LOC" {
            // LAN, USB and GPIB go to remote with the first command.
            bench.fgen.remote = "REM".into();
        }
        let mut replies = Vec::new();
        let mut path = Vec::new();
        for text in units {
            let unit = match scpi::parse_unit(text, &mut path) {
                Ok(Some(u)) => u,
                Ok(None) => continue,
                Err(e) => {
                    bench.fgen.push_error(e);
                    continue;
                }
            };
            match self.handle_unit(&unit, bench) {
                Ok(Some(r)) => replies.push(r),
                Ok(None) => {}
                Err(e) => bench.fgen.push_error(e),
            }
        }
        // One response message: the replies to a line's queries, separated by `;`.
        if replies.is_empty() {
            replies
        } else {
            vec![replies.join(";")]
        }
    }
}
