//! The emulated bench: the plant, the wiring between the instruments (function generator or
//! SR830 sine out → amplifier; accelerometer → SR830 input; generator SYNC → SR830 REF IN), the
//! instruments' state ([`super::state`]), and the signal path through the lock-in (reference
//! tracking, input notches, the output filter, noise at the outputs). Every instrument's command
//! interpreter acts on one shared [`Bench`] through the [`Instrument`] trait.

use std::f64::consts::SQRT_2;
use std::time::Instant;

use rand::{RngExt, SeedableRng, rngs::StdRng};
use shaker_drivers::serial::sr830::{lias, lock_time_s, time_constant_s};

use super::plant::{LinearPlantConfig, Plant};
use super::state::{FgenState, Sr830State};
use crate::plate::HarmonicPlate;

/// Which source drives the power amplifier.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriveWiring {
    /// The function generator's output (its sync drives the SR830's reference input).
    Fgen,
    /// The SR830's sine output (internal reference).
    Sr830Sine,
}

/// Settings of the emulated bench.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BenchConfig {
    pub plant: LinearPlantConfig,
    pub wiring: DriveWiring,
    /// Accelerometer sensitivity, V per g (what the SR830 input sees).
    pub accel_v_per_g: f64,
    /// Accelerometer noise, g RMS per sample at `accel_sample_rate_hz` (white).
    pub accel_noise_g: f64,
    pub accel_sample_rate_hz: f64,
    /// Seed of the emulators' own randomness (measurement noise, fault bytes).
    pub seed: u64,
    /// Mains frequency the SR830's line notches are tuned to, Hz.
    pub line_hz: f64,
    /// The SR830's GPIB address behind the emulated Prologix adapter (the SR830's default: 8).
    pub sr830_gpib_address: u8,
    /// Port of the generator's LAN socket on 127.0.0.1 (0: any free port).
    pub fgen_tcp_port: u16,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            plant: LinearPlantConfig::default(),
            wiring: DriveWiring::Fgen,
            accel_v_per_g: 0.1,
            accel_noise_g: 0.01,
            accel_sample_rate_hz: 10_000.0,
            seed: 1,
            line_hz: 50.0,
            sr830_gpib_address: 8,
            fgen_tcp_port: 0,
        }
    }
}

/// The SR830's sine-out amplitude the emulated bench starts with (its minimum), V rms.
const SLVL_PARKED_VRMS: f64 = 0.004;

/// The interface a command arrived on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interface {
    Rs232,
    Gpib,
    Lan,
}

/// One kick the perturber made.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct KickRecord {
    pub t_s: f64,
    pub x_cm: f64,
    pub y_cm: f64,
    pub speed_m_per_s: f64,
}

/// Shared state of the emulated bench.
pub struct Bench {
    cfg: BenchConfig,
    plant: Box<dyn Plant>,
    started: Instant,
    pub fgen: FgenState,
    pub sr830: Sr830State,
    pub kicks: Vec<KickRecord>,
    pub perturber_interlock: bool,
    /// The cable from the generator's SYNC to the SR830's REF IN is plugged in.
    pub reference_cable: bool,
    rng: StdRng,
    /// The plate motions a bead layer on the plate must take, with their plant times (kept only
    /// while [`Bench::log_plate`] is on).
    plate_log: Option<PlateLog>,
}

/// Changes of the plate's motion, at the plant time each took effect.
#[derive(Debug, Default)]
struct PlateLog {
    /// (frequency, fundamental in g) of the last entry.
    last: Option<(f64, f64)>,
    entries: Vec<(f64, HarmonicPlate)>,
}

/// A plate motion is logged again when its fundamental moves by more than this share of it
/// (of 0.05 g at least), as the simulated rig resends it to its layer.
pub const PLATE_LOG_REL: f64 = 2e-3;

/// Peak acceleration of a plate's fundamental, g.
pub fn fundamental_g(p: &HarmonicPlate) -> f64 {
    let w = std::f64::consts::TAU * p.freq_hz;
    p.harmonics
        .iter()
        .filter(|h| h.order == 1)
        .map(|h| h.amplitude_m.abs())
        .sum::<f64>()
        * w
        * w
        / crate::G
}

/// A snapshot for `status`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BenchStatus {
    pub time_s: f64,
    pub wiring: DriveWiring,
    /// Peak volts at the amplifier input, and their frequency.
    pub drive_volts: f64,
    pub drive_freq_hz: f64,
    /// True peak acceleration of the fundamental, g.
    pub fundamental_g: f64,
    pub fgen: FgenState,
    pub sr830: Sr830State,
    pub kicks: Vec<KickRecord>,
    pub perturber_interlock: bool,
}

impl Bench {
    pub fn new(cfg: BenchConfig, plant: Box<dyn Plant>) -> Self {
        Self {
            rng: StdRng::seed_from_u64(cfg.seed),
            cfg,
            plant,
            started: Instant::now(),
            fgen: FgenState::power_on(),
            sr830: {
                // As the last user left it: sine out at its minimum.
                let mut st = Sr830State::defaults();
                st.slvl_vrms = SLVL_PARKED_VRMS;
                st
            },
            kicks: Vec::new(),
            perturber_interlock: false,
            reference_cable: true,
            plate_log: None,
        }
    }

    /// Keeps (on) or stops keeping (off) a log of the plate's motion for a bead layer: every
    /// change of frequency, and every change of the fundamental by more than
    /// [`PLATE_LOG_REL`], with the plant time it took effect (to the plant's step, ≤ 1 ms).
    /// Switching it on logs the motion now.
    pub fn log_plate(&mut self, on: bool) {
        self.plate_log = on.then(PlateLog::default);
        self.note_plate();
    }

    /// The plate motions logged since the last call, oldest first.
    pub fn take_plate_log(&mut self) -> Vec<(f64, HarmonicPlate)> {
        self.plate_log
            .as_mut()
            .map(|l| std::mem::take(&mut l.entries))
            .unwrap_or_default()
    }

    fn note_plate(&mut self) {
        let Some(log) = self.plate_log.as_mut() else {
            return;
        };
        let p = self.plant.plate();
        let (f, g) = (p.freq_hz, fundamental_g(&p));
        let changed = match log.last {
            None => true,
            Some((f0, g0)) => {
                (f - f0).abs() > 1e-9
                    || (g - g0).abs() > PLATE_LOG_REL * g.max(g0).max(0.05)
                    || ((g == 0.0) != (g0 == 0.0))
            }
        };
        if changed {
            log.last = Some((f, g));
            log.entries.push((self.plant.time_s(), p));
        }
    }

    pub fn config(&self) -> &BenchConfig {
        &self.cfg
    }

    /// The wall-clock instant of plant time 0 (the instruments' clock).
    pub fn epoch(&self) -> Instant {
        self.started
    }

    /// Peak volts and frequency at the amplifier input, from the wiring.
    pub fn drive(&self) -> (f64, f64) {
        match self.cfg.wiring {
            DriveWiring::Fgen => (self.fgen.open_circuit_peak_volts(), self.fgen.freq_hz),
            DriveWiring::Sr830Sine => (self.sr830.slvl_vrms * SQRT_2, self.sr830.freq_hz),
        }
    }

    fn apply_drive(&mut self) {
        let (v, f) = self.drive();
        self.plant.set_drive(f, v);
    }

    /// Brings the plant (and the lock-in's reference tracking and output filter) up to the wall
    /// clock.
    pub fn sync(&mut self) {
        self.apply_drive();
        self.note_plate();
        self.track_reference();
        let target = self.started.elapsed().as_secs_f64();
        let tc = time_constant_s(self.sr830.oflt);
        // Steps of at most 1 ms (and a tenth of the time constant) keep the RC cascade accurate.
        let max_dt = 1e-3f64.min(tc / 10.0).max(1e-5);
        let mut budget = 5_000_000usize;
        while self.plant.time_s() < target && budget > 0 {
            budget -= 1;
            let before = self.plant.time_s();
            let dt = (target - before).min(max_dt);
            self.plant.advance(dt);
            let dt = self.plant.time_s() - before;
            if dt <= 0.0 {
                // The plant steps in whole samples: the remainder waits for the next sync.
                break;
            }
            let t = self.plant.time_s();
            self.step_lockin(t, dt);
            self.note_plate();
        }
        self.track_reference();
    }

    pub(crate) fn normal(&mut self) -> f64 {
        let u1: f64 = self.rng.random_range(f64::EPSILON..1.0);
        let u2: f64 = self.rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// The plant's simulated time, s.
    pub fn plant_time_s(&self) -> f64 {
        self.plant.time_s()
    }

    pub fn plant_mut(&mut self) -> &mut dyn Plant {
        self.plant.as_mut()
    }

    pub fn status(&mut self) -> BenchStatus {
        self.sync();
        let (drive_volts, drive_freq_hz) = self.drive();
        BenchStatus {
            time_s: self.plant.time_s(),
            wiring: self.cfg.wiring,
            drive_volts,
            drive_freq_hz,
            fundamental_g: self.plant.fundamental().0,
            fgen: self.fgen.clone(),
            sr830: self.sr830.clone(),
            kicks: self.kicks.clone(),
            perturber_interlock: self.perturber_interlock,
        }
    }
}

/// An instrument's command set.
pub trait Instrument: Send {
    /// Endpoint name used in paths and fault commands (`sr830`, `fgen`, `fgen_tcp`, ...).
    fn name(&self) -> &'static str;
    /// Reply terminator.
    fn terminator(&self) -> &'static [u8];
    /// Takes one command line (without its terminator) off the front of `rx`, if complete.
    fn take_line(&self, rx: &mut Vec<u8>) -> Option<Vec<u8>> {
        let i = rx.iter().position(|&b| b == b'\n' || b == b'\r')?;
        Some(rx.drain(..=i).take(i).collect())
    }
    /// Handles one command line that arrived on `iface`; returns the reply lines (without
    /// terminators).
    fn handle(&mut self, line: &str, bench: &mut Bench, iface: Interface) -> Vec<String>;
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
        let inverted = self.fgen.polarity_inverted && self.cfg.wiring == DriveWiring::Fgen;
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
