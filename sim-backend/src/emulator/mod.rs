//! Emulated instruments on pseudo-terminals: an SR830 lock-in, a 33220A-class SCPI function
//! generator and the serial bead perturber, speaking the same command sets as the real ones
//! (see `shaker_drivers::serial`), backed by a simulated plant.
//!
//! Each instrument owns the master side of a pty pair and serves it on its own thread; the
//! driver opens a stable symlink (`<dir>/sr830`, `<dir>/fgen`, `<dir>/perturber`) that points at
//! the slave (`/dev/pts/N`), as a udev by-id link would for a USB-serial adapter. A simulated
//! disconnect closes the master (the driver sees a hang-up) and, after the "replug" delay, opens a
//! new pair and repoints the link, so a driver that reopens its path reconnects.
//!
//! All instruments share one [`Bench`]: the plant (advanced in step with the wall clock), the
//! wiring (function generator or SR830 sine out → amplifier; accelerometer → SR830 input) and
//! the instruments' physical state. Faults are injected per instrument ([`Faults`]): delayed,
//! garbled or truncated replies, a stuck instrument, a disconnect. [`EmulatorSet::command`]
//! takes the text commands `shaker sim instruments` reads on stdin.

pub mod fgen;
pub mod perturber;
pub mod plant;
pub mod sr830;

use std::f64::consts::SQRT_2;
use std::io::{ErrorKind as IoKind, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng, rngs::StdRng};
use serialport::{SerialPort, TTYPort};

pub use plant::{LinearPlant, LinearPlantConfig, Plant};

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
        }
    }
}

/// The function generator's front panel.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FgenState {
    pub freq_hz: f64,
    pub vpp: f64,
    pub offset_v: f64,
    pub output_on: bool,
    pub errors: Vec<(i32, String)>,
}

/// The SR830's settings and output filter.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Sr830State {
    pub internal_ref: bool,
    pub freq_hz: f64,
    pub slvl_vrms: f64,
    pub sens: u8,
    pub oflt: u8,
    /// Latched LIA status bits (cleared by `LIAS?`).
    pub lias: u8,
    /// Command error since the last `*CLS` (`*STB?` bit 2).
    pub command_error: bool,
    /// Four cascaded RC stages (24 dB/oct) on X and on Y, V rms.
    filter: [[f64; 2]; 4],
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
    rng: StdRng,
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
            // Power-on defaults of the 33220A (1 kHz, 100 mVpp, output off) and the SR830.
            fgen: FgenState {
                freq_hz: 1000.0,
                vpp: 0.1,
                offset_v: 0.0,
                output_on: false,
                errors: Vec::new(),
            },
            sr830: Sr830State {
                internal_ref: true,
                freq_hz: 1000.0,
                slvl_vrms: 0.004,
                sens: 26,
                oflt: 8,
                lias: 0,
                command_error: false,
                filter: [[0.0; 2]; 4],
            },
            kicks: Vec::new(),
            perturber_interlock: false,
        }
    }

    pub fn config(&self) -> &BenchConfig {
        &self.cfg
    }

    /// Peak volts and frequency at the amplifier input, from the wiring.
    pub fn drive(&self) -> (f64, f64) {
        match self.cfg.wiring {
            DriveWiring::Fgen => {
                let v = if self.fgen.output_on {
                    self.fgen.vpp / 2.0
                } else {
                    0.0
                };
                (v, self.fgen.freq_hz)
            }
            DriveWiring::Sr830Sine => (self.sr830.slvl_vrms * SQRT_2, self.sr830.freq_hz),
        }
    }

    /// The SR830's reference frequency: its own oscillator, or the function generator's sync.
    pub fn reference_hz(&self) -> f64 {
        if self.sr830.internal_ref {
            self.sr830.freq_hz
        } else {
            self.fgen.freq_hz
        }
    }

    fn apply_drive(&mut self) {
        let (v, f) = self.drive();
        self.plant.set_drive(f, v);
    }

    /// Brings the plant (and the lock-in's output filter) up to the wall clock.
    pub fn sync(&mut self) {
        self.apply_drive();
        let target = self.started.elapsed().as_secs_f64();
        let tc = crate::emulator::sr830::time_constant_s(self.sr830.oflt);
        let (_, drive_f) = self.drive();
        let locked = (self.reference_hz() - drive_f).abs() < 1e-3;
        // Steps of at most 1 ms (and a tenth of the time constant) keep the RC cascade accurate.
        let max_dt = 1e-3f64.min(tc / 10.0).max(1e-5);
        let mut budget = 5_000_000usize;
        while self.plant.time_s() < target && budget > 0 {
            budget -= 1;
            let dt = (target - self.plant.time_s()).min(max_dt);
            self.plant.advance(dt);
            let (a_g, phase) = self.plant.fundamental();
            let vrms = if locked {
                a_g * self.cfg.accel_v_per_g / SQRT_2
            } else {
                0.0
            };
            let mut input = [vrms * phase.cos(), vrms * phase.sin()];
            let k = 1.0 - (-dt / tc).exp();
            for stage in self.sr830.filter.iter_mut() {
                for c in 0..2 {
                    stage[c] += (input[c] - stage[c]) * k;
                }
                input = *stage;
            }
        }
    }

    /// X and Y at the SR830's output, V rms: the filtered fundamental plus the accelerometer's
    /// noise in the filter's bandwidth, saturated at 110 % of full scale. Sets the overload bits.
    pub fn lockin_xy(&mut self) -> (f64, f64) {
        self.sync();
        let tc = crate::emulator::sr830::time_constant_s(self.sr830.oflt);
        let fs = crate::emulator::sr830::sensitivity_v(self.sr830.sens);
        // White noise σ per sample at rate fs_s has density σ²/(fs_s/2); the 24 dB/oct filter's
        // equivalent noise bandwidth is 5/(64 τ). Drawn fresh per reading (readings taken more
        // than a few τ apart are nearly independent).
        let enbw = 5.0 / (64.0 * tc);
        let sigma_g =
            self.cfg.accel_noise_g * (enbw / (self.cfg.accel_sample_rate_hz / 2.0)).sqrt();
        let sigma_v = sigma_g * self.cfg.accel_v_per_g / SQRT_2;
        let [x, y] = self.sr830.filter[3];
        let (mut x, mut y) = (x + sigma_v * self.normal(), y + sigma_v * self.normal());
        let (a_g, _) = self.plant.fundamental();
        if a_g * self.cfg.accel_v_per_g > 1.0 {
            self.sr830.lias |= 1; // input overload: the SR830's input range is 1 V peak
        }
        if x.abs() > fs || y.abs() > fs || x.hypot(y) > fs {
            self.sr830.lias |= 4; // output overload
        }
        x = x.clamp(-1.1 * fs, 1.1 * fs);
        y = y.clamp(-1.1 * fs, 1.1 * fs);
        (x, y)
    }

    fn normal(&mut self) -> f64 {
        let u1: f64 = self.rng.random_range(f64::EPSILON..1.0);
        let u2: f64 = self.rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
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

/// Faults to inject into one instrument's replies. Counted faults apply to the next n replies.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Delay the next `delay_count` replies by `delay`.
    pub delay: Duration,
    pub delay_count: u32,
    /// Replace the next n replies by random bytes.
    pub garbage_count: u32,
    /// Drop one random byte from each of the next n replies.
    pub drop_count: u32,
    /// Swallow every command (no reply) until this instant.
    pub stuck_until: Option<Instant>,
    /// Disconnect now, and come back after this long.
    pub disconnect_for: Option<Duration>,
}

/// An instrument's command set.
pub trait Instrument: Send {
    /// Name used in paths and fault commands (`sr830`, `fgen`, `perturber`).
    fn name(&self) -> &'static str;
    /// Reply terminator.
    fn terminator(&self) -> &'static [u8];
    /// Handles one command line; returns the reply lines (without terminators).
    fn handle(&mut self, line: &str, bench: &mut Bench) -> Vec<String>;
}

/// One running emulated instrument.
pub struct EmulatorHandle {
    name: &'static str,
    link: PathBuf,
    faults: Arc<Mutex<Faults>>,
    thread: Option<JoinHandle<()>>,
}

impl EmulatorHandle {
    /// The stable path a driver opens.
    pub fn path(&self) -> &Path {
        &self.link
    }
    pub fn name(&self) -> &'static str {
        self.name
    }
    pub fn faults(&self) -> MutexGuard<'_, Faults> {
        lock(&self.faults)
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panicking emulator thread must not take the others down with it.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Opens a pty pair and points `link` at its slave. The slave handle is dropped at once: the
/// driver opens the path itself (and until it does, reads on the master report a hang-up).
fn open_pty(link: &Path) -> std::io::Result<(TTYPort, String)> {
    let (mut master, slave) = TTYPort::pair().map_err(std::io::Error::from)?;
    let pts = slave
        .name()
        .ok_or_else(|| std::io::Error::other("pty without a name"))?;
    drop(slave);
    master
        .set_timeout(Duration::from_millis(10))
        .map_err(std::io::Error::from)?;
    let tmp = link.with_extension("new");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(&pts, &tmp)?;
    std::fs::rename(&tmp, link)?;
    Ok((master, pts))
}

fn corrupt(reply: &mut Vec<u8>, faults: &mut Faults, rng: &mut StdRng) {
    if faults.garbage_count > 0 {
        faults.garbage_count -= 1;
        let n = rng.random_range(1..24usize);
        // Random bytes, but no terminators: the driver must time out or reject, not split.
        *reply = (0..n)
            .map(|_| rng.random_range(0u8..=255))
            .map(|b| if b == b'\n' || b == b'\r' { b'#' } else { b })
            .collect();
    } else if faults.drop_count > 0 && !reply.is_empty() {
        faults.drop_count -= 1;
        let i = rng.random_range(0..reply.len());
        reply.remove(i);
    }
}

fn serve(
    mut model: Box<dyn Instrument>,
    link: PathBuf,
    mut master: TTYPort,
    bench: Arc<Mutex<Bench>>,
    faults: Arc<Mutex<Faults>>,
    stop: Arc<AtomicBool>,
    seed: u64,
) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut rx: Vec<u8> = Vec::new();
    let mut buf = [0u8; 512];
    while !stop.load(Ordering::Relaxed) {
        let unplug = lock(&faults).disconnect_for.take();
        if let Some(off) = unplug {
            tracing::info!(instrument = model.name(), ?off, "emulated disconnect");
            drop(master);
            let _ = std::fs::remove_file(&link);
            thread::sleep(off);
            match open_pty(&link) {
                Ok((m, _)) => master = m,
                Err(e) => {
                    tracing::error!(instrument = model.name(), error = %e, "cannot reopen pty");
                    return;
                }
            }
            rx.clear();
        }
        match master.read(&mut buf) {
            Ok(0) => thread::sleep(Duration::from_millis(10)),
            Ok(n) => rx.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == IoKind::TimedOut || e.kind() == IoKind::Interrupted => {}
            // No one has the slave open (hang-up): wait for a driver.
            Err(_) => thread::sleep(Duration::from_millis(10)),
        }
        while let Some(i) = rx.iter().position(|&b| b == b'\n' || b == b'\r') {
            let line: Vec<u8> = rx.drain(..=i).take(i).collect();
            let text = String::from_utf8_lossy(&line).trim().to_string();
            if text.is_empty() {
                continue;
            }
            let stuck = {
                let f = lock(&faults);
                f.stuck_until.is_some_and(|t| Instant::now() < t)
            };
            if stuck {
                continue;
            }
            let replies = model.handle(&text, &mut lock(&bench));
            for reply in replies {
                let mut bytes = reply.into_bytes();
                let delay = {
                    let mut f = lock(&faults);
                    corrupt(&mut bytes, &mut f, &mut rng);
                    if f.delay_count > 0 {
                        f.delay_count -= 1;
                        f.delay
                    } else {
                        Duration::ZERO
                    }
                };
                if !delay.is_zero() {
                    thread::sleep(delay);
                }
                bytes.extend_from_slice(model.terminator());
                let _ = master.write_all(&bytes);
            }
        }
    }
}

/// The three emulated instruments on one bench.
pub struct EmulatorSet {
    bench: Arc<Mutex<Bench>>,
    instruments: Vec<EmulatorHandle>,
    stop: Arc<AtomicBool>,
    dir: PathBuf,
}

impl EmulatorSet {
    /// Starts the SR830, function generator and perturber emulators with their links in `dir`
    /// (created if missing), on a [`LinearPlant`].
    pub fn start(dir: &Path, cfg: BenchConfig) -> std::io::Result<Self> {
        let plant = Box::new(LinearPlant::new(cfg.plant.clone()));
        Self::start_with_plant(dir, cfg, plant)
    }

    /// As [`EmulatorSet::start`], on any plant.
    pub fn start_with_plant(
        dir: &Path,
        cfg: BenchConfig,
        plant: Box<dyn Plant>,
    ) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let seed = cfg.seed;
        let bench = Arc::new(Mutex::new(Bench::new(cfg, plant)));
        let stop = Arc::new(AtomicBool::new(false));
        let models: Vec<Box<dyn Instrument>> = vec![
            Box::new(sr830::Sr830Emulator),
            Box::new(fgen::FgenEmulator),
            Box::new(perturber::PerturberEmulator::default()),
        ];
        let mut instruments = Vec::new();
        for (k, model) in models.into_iter().enumerate() {
            let name = model.name();
            let link = dir.join(name);
            let (master, _) = open_pty(&link)?;
            let faults = Arc::new(Mutex::new(Faults::default()));
            let (b, f, s) = (bench.clone(), faults.clone(), stop.clone());
            let l = link.clone();
            let thread = thread::Builder::new()
                .name(format!("emulator-{name}"))
                .spawn(move || serve(model, l, master, b, f, s, seed.wrapping_add(k as u64 + 1)))?;
            instruments.push(EmulatorHandle {
                name,
                link,
                faults,
                thread: Some(thread),
            });
        }
        Ok(Self {
            bench,
            instruments,
            stop,
            dir: dir.to_path_buf(),
        })
    }

    pub fn instrument(&self, name: &str) -> Option<&EmulatorHandle> {
        self.instruments.iter().find(|i| i.name == name)
    }
    pub fn instruments(&self) -> &[EmulatorHandle] {
        &self.instruments
    }
    pub fn dir(&self) -> &Path {
        &self.dir
    }
    pub fn bench(&self) -> MutexGuard<'_, Bench> {
        lock(&self.bench)
    }
    pub fn status(&self) -> BenchStatus {
        self.bench().status()
    }

    /// Runs one text command (fault injection and inspection), as read by
    /// `shaker sim instruments` on stdin:
    ///
    /// - `<inst> delay <ms> [n]` — delay the next n (default 1) replies by ms
    /// - `<inst> garbage [n]` — replace the next n replies by random bytes
    /// - `<inst> drop [n]` — drop one byte from each of the next n replies
    /// - `<inst> stuck <ms>` — swallow every command for ms
    /// - `<inst> disconnect <ms>` — unplug now, replug after ms (a new pty behind the same link)
    /// - `perturber interlock on|off`
    /// - `plant gain <factor>` — step the plant's gain (e.g. to overload the lock-in)
    /// - `status` — handled by the caller (prints [`BenchStatus`])
    ///
    /// `<inst>` is `sr830`, `fgen` or `perturber`. Returns a one-line acknowledgement.
    pub fn command(&self, line: &str) -> Result<String, String> {
        let words: Vec<&str> = line.split_whitespace().collect();
        let num = |i: usize, default: Option<u64>| -> Result<u64, String> {
            match words.get(i) {
                Some(w) => w
                    .parse::<u64>()
                    .map_err(|_| format!("`{w}` is not a whole number in `{line}`")),
                None => default.ok_or_else(|| format!("missing number in `{line}`")),
            }
        };
        match words.as_slice() {
            ["plant", "gain", f] => {
                let f: f64 = f
                    .parse()
                    .ok()
                    .filter(|f: &f64| f.is_finite() && *f > 0.0)
                    .ok_or_else(|| format!("bad gain factor `{f}`"))?;
                let mut b = self.bench();
                b.sync();
                b.plant_mut().scale_gain(f);
                Ok(format!("plant gain scaled by {f}"))
            }
            ["perturber", "interlock", state @ ("on" | "off")] => {
                self.bench().perturber_interlock = *state == "on";
                Ok(format!("perturber interlock {state}"))
            }
            [inst, fault, ..] => {
                let h = self
                    .instrument(inst)
                    .ok_or_else(|| format!("no instrument `{inst}` (sr830, fgen, perturber)"))?;
                let mut f = h.faults();
                match *fault {
                    "delay" => {
                        f.delay = Duration::from_millis(num(2, None)?);
                        f.delay_count = num(3, Some(1))? as u32;
                    }
                    "garbage" => f.garbage_count = num(2, Some(1))? as u32,
                    "drop" => f.drop_count = num(2, Some(1))? as u32,
                    "stuck" => {
                        f.stuck_until = Some(Instant::now() + Duration::from_millis(num(2, None)?))
                    }
                    "disconnect" => f.disconnect_for = Some(Duration::from_millis(num(2, None)?)),
                    other => return Err(format!("unknown fault `{other}` in `{line}`")),
                }
                Ok(format!("{line}: armed"))
            }
            _ => Err(format!("cannot parse `{line}`")),
        }
    }
}

impl Drop for EmulatorSet {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for i in &mut self.instruments {
            if let Some(t) = i.thread.take() {
                let _ = t.join();
            }
            let _ = std::fs::remove_file(&i.link);
        }
    }
}

#[cfg(test)]
mod tests;
