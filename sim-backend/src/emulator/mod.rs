//! Emulated instruments: an SR830 lock-in, a 33220A/33250A function generator and the serial
//! bead perturber, speaking the command sets of the instruments' manuals (not of this project's
//! drivers; see docs/instruments.md), backed by a simulated plant, over the transports a lab
//! uses: pseudo-terminals for RS-232, a TCP socket for the generator's LAN interface, and a
//! Prologix-style GPIB adapter (its own pty) in front of the SR830.
//!
//! Each pty endpoint owns the master side of a pty pair and serves it on its own thread; the
//! client opens a stable symlink (`<dir>/sr830`, `<dir>/fgen`, `<dir>/perturber`,
//! `<dir>/sr830_gpib`) that points at the slave (`/dev/pts/N`), as a udev by-id link would for a
//! USB-serial adapter. The generator's LAN socket listens on 127.0.0.1 (`fgen_tcp`). A simulated
//! disconnect closes the master (the client sees a hang-up) or the TCP connection and, after the
//! "replug" delay, opens a new pty pair and repoints the link (or accepts connections again), so a
//! client that reopens reconnects.
//!
//! All endpoints share one [`Bench`]: the plant (advanced in step with the wall clock), the
//! wiring (function generator or SR830 sine out → amplifier; accelerometer → SR830 input;
//! generator SYNC → SR830 REF IN) and the instruments' physical state. Faults are injected per
//! endpoint ([`Faults`]): delayed, garbled or truncated replies, a stuck instrument, a disconnect.
//! [`EmulatorSet::command`] takes the text commands `shaker sim instruments` reads on stdin.
//!
//! A bead layer can ride on the plate ([`layer`]: shaken by the plant's true plate motion,
//! kicked by the perturber, rendered into camera frames on the instruments' clock).
//!
//! Imports run one way: this file (the endpoints and their threads) → the command interpreters
//! ([`fgen`], [`sr830`], [`prologix`], [`perturber`]) and the bead [`layer`] → [`bench`] (the shared bench, its wiring
//! and the lock-in's signal path, the [`Instrument`] trait) → [`state`] (each instrument's
//! settings and registers) and [`plant`].

pub mod bench;
pub mod fgen;
pub mod layer;
pub mod perturber;
pub mod plant;
pub mod prologix;
pub mod scpi;
pub mod sr830;
pub mod state;

use std::io::{ErrorKind as IoKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng, rngs::StdRng};
use serialport::{SerialPort, TTYPort};

pub use bench::{
    Bench, BenchConfig, BenchStatus, DriveWiring, Instrument, Interface, KickRecord, enbw_tau,
};
pub use fgen::FgenModel;
pub use layer::{BenchLayer, LayerStatus};
pub use plant::{LinearPlant, LinearPlantConfig, Plant};
pub use state::{FgenState, HIGH_Z, Sr830State};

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

/// Where an endpoint is reached.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// A stable symlink to a pty slave.
    Pty(PathBuf),
    /// A TCP listener.
    Tcp(SocketAddr),
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::Pty(p) => write!(f, "{}", p.display()),
            Endpoint::Tcp(a) => write!(f, "{a}"),
        }
    }
}

/// One running emulated endpoint.
pub struct EmulatorHandle {
    name: &'static str,
    endpoint: Endpoint,
    faults: Arc<Mutex<Faults>>,
    thread: Option<JoinHandle<()>>,
}

impl EmulatorHandle {
    /// The stable path a driver opens (empty for a TCP endpoint).
    pub fn path(&self) -> &Path {
        match &self.endpoint {
            Endpoint::Pty(p) => p,
            Endpoint::Tcp(_) => Path::new(""),
        }
    }
    /// The pty path or the TCP address, as a client names it.
    pub fn endpoint(&self) -> &Endpoint {
        &self.endpoint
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

/// The byte pipe of one endpoint, and how to get it back after a simulated unplug.
enum Pipe {
    Pty {
        link: PathBuf,
        master: Option<TTYPort>,
    },
    Tcp {
        listener: TcpListener,
        conn: Option<TcpStream>,
        refuse_until: Option<Instant>,
    },
}

impl Pipe {
    /// Simulates an unplug for `off`.
    fn unplug(&mut self, name: &str, off: Duration) -> std::io::Result<()> {
        match self {
            Pipe::Pty { link, master } => {
                *master = None;
                let _ = std::fs::remove_file(&*link);
                thread::sleep(off);
                let (m, _) = open_pty(link)?;
                *master = Some(m);
            }
            Pipe::Tcp {
                conn, refuse_until, ..
            } => {
                tracing::info!(endpoint = name, "emulated LAN disconnect");
                *conn = None;
                *refuse_until = Some(Instant::now() + off);
            }
        }
        Ok(())
    }

    /// Reads what arrived (up to ~10 ms); 0 when nothing did.
    fn read(&mut self, buf: &mut [u8]) -> usize {
        match self {
            Pipe::Pty { master, .. } => match master.as_mut().map(|m| m.read(buf)) {
                Some(Ok(n)) => {
                    if n == 0 {
                        thread::sleep(Duration::from_millis(10));
                    }
                    n
                }
                Some(Err(e)) if e.kind() == IoKind::TimedOut || e.kind() == IoKind::Interrupted => {
                    0
                }
                // No one has the slave open (hang-up): wait for a driver.
                _ => {
                    thread::sleep(Duration::from_millis(10));
                    0
                }
            },
            Pipe::Tcp {
                listener,
                conn,
                refuse_until,
            } => {
                if conn.is_none() {
                    match listener.accept() {
                        Ok((c, _)) => {
                            if refuse_until.is_some_and(|t| Instant::now() < t) {
                                drop(c);
                            } else {
                                let _ = c.set_nodelay(true);
                                let _ = c.set_read_timeout(Some(Duration::from_millis(10)));
                                *conn = Some(c);
                            }
                        }
                        Err(_) => thread::sleep(Duration::from_millis(10)),
                    }
                    return 0;
                }
                match conn.as_mut().map(|c| c.read(buf)) {
                    Some(Ok(0)) | None => {
                        *conn = None;
                        0
                    }
                    Some(Ok(n)) => n,
                    Some(Err(e))
                        if matches!(
                            e.kind(),
                            IoKind::TimedOut | IoKind::WouldBlock | IoKind::Interrupted
                        ) =>
                    {
                        0
                    }
                    Some(Err(_)) => {
                        *conn = None;
                        0
                    }
                }
            }
        }
    }

    fn write_all(&mut self, bytes: &[u8]) {
        match self {
            Pipe::Pty { master, .. } => {
                if let Some(m) = master.as_mut() {
                    let _ = m.write_all(bytes);
                }
            }
            Pipe::Tcp { conn, .. } => {
                if let Some(c) = conn.as_mut()
                    && c.write_all(bytes).is_err()
                {
                    *conn = None;
                }
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn serve(
    mut model: Box<dyn Instrument>,
    iface: Interface,
    mut pipe: Pipe,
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
            if let Err(e) = pipe.unplug(model.name(), off) {
                tracing::error!(instrument = model.name(), error = %e, "cannot replug");
                return;
            }
            rx.clear();
        }
        let n = pipe.read(&mut buf);
        rx.extend_from_slice(&buf[..n]);
        if rx.len() > 65_536 {
            rx.clear();
        }
        while let Some(line) = model.take_line(&mut rx) {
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
            let replies = model.handle(&text, &mut lock(&bench), iface);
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
                pipe.write_all(&bytes);
            }
        }
    }
}

/// The emulated instruments on one bench.
pub struct EmulatorSet {
    bench: Arc<Mutex<Bench>>,
    instruments: Vec<EmulatorHandle>,
    stop: Arc<AtomicBool>,
    dir: PathBuf,
}

impl EmulatorSet {
    /// Starts the endpoints — `sr830` (RS-232), `sr830_gpib` (the SR830 behind a Prologix
    /// adapter), `fgen` (RS-232, answering as a 33250A), `fgen_tcp` (LAN, answering as a 33220A)
    /// and `perturber` — with their links in `dir` (created if missing), on a [`LinearPlant`].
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
        let gpib = cfg.sr830_gpib_address;
        let port = cfg.fgen_tcp_port;
        let bench = Arc::new(Mutex::new(Bench::new(cfg, plant)));
        let stop = Arc::new(AtomicBool::new(false));
        let models: Vec<(Box<dyn Instrument>, Interface, bool)> = vec![
            (
                Box::new(sr830::Sr830Emulator::new("sr830")),
                Interface::Rs232,
                false,
            ),
            (
                Box::new(fgen::FgenEmulator::new(FgenModel::A33250, "fgen")),
                Interface::Rs232,
                false,
            ),
            (
                Box::new(perturber::PerturberEmulator::default()),
                Interface::Rs232,
                false,
            ),
            (
                Box::new(prologix::PrologixAdapter::new(gpib)),
                Interface::Rs232,
                false,
            ),
            (
                Box::new(fgen::FgenEmulator::new(FgenModel::A33220, "fgen_tcp")),
                Interface::Lan,
                true,
            ),
        ];
        let mut instruments = Vec::new();
        for (k, (model, iface, tcp)) in models.into_iter().enumerate() {
            let name = model.name();
            let (pipe, endpoint) = if tcp {
                let listener = TcpListener::bind(("127.0.0.1", port))?;
                listener.set_nonblocking(true)?;
                let addr = listener.local_addr()?;
                (
                    Pipe::Tcp {
                        listener,
                        conn: None,
                        refuse_until: None,
                    },
                    Endpoint::Tcp(addr),
                )
            } else {
                let link = dir.join(name);
                let (master, _) = open_pty(&link)?;
                (
                    Pipe::Pty {
                        link: link.clone(),
                        master: Some(master),
                    },
                    Endpoint::Pty(link),
                )
            };
            let faults = Arc::new(Mutex::new(Faults::default()));
            let (b, f, s) = (bench.clone(), faults.clone(), stop.clone());
            let thread = thread::Builder::new()
                .name(format!("emulator-{name}"))
                .spawn(move || {
                    serve(model, iface, pipe, b, f, s, seed.wrapping_add(k as u64 + 1))
                })?;
            instruments.push(EmulatorHandle {
                name,
                endpoint,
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
    /// The generator's LAN socket.
    pub fn fgen_tcp_address(&self) -> Option<SocketAddr> {
        match self.instrument("fgen_tcp").map(|h| h.endpoint()) {
            Some(Endpoint::Tcp(a)) => Some(*a),
            _ => None,
        }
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

    /// Puts a bead layer on the bench's plate (see [`layer`]): the scene's beads placed at rest
    /// (seed `seed`), filmed as `camera` says.
    pub fn start_layer(
        &self,
        scene: &crate::layer::Scene,
        seed: u64,
        camera: crate::camera::CameraConfig,
    ) -> std::io::Result<BenchLayer> {
        BenchLayer::start(self.bench.clone(), scene, seed, camera)
    }

    /// Runs one text command (fault injection and inspection), as read by
    /// `shaker sim instruments` on stdin:
    ///
    /// - `<inst> delay <ms> [n]` — delay the next n (default 1) replies by ms
    /// - `<inst> garbage [n]` — replace the next n replies by random bytes
    /// - `<inst> drop [n]` — drop one byte from each of the next n replies
    /// - `<inst> stuck <ms>` — swallow every command for ms
    /// - `<inst> disconnect <ms>` — unplug now, replug after ms (a new pty behind the same link,
    ///   or the LAN socket refusing connections)
    /// - `perturber interlock on|off`
    /// - `reference cable on|off` — plug or pull the SYNC → REF IN cable
    /// - `plant gain <factor>` — step the plant's gain (e.g. to overload the lock-in)
    /// - `status` — handled by the caller (prints [`BenchStatus`])
    ///
    /// `<inst>` is an endpoint: `sr830`, `sr830_gpib`, `fgen`, `fgen_tcp` or `perturber`.
    /// Returns a one-line acknowledgement.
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
                if !b.plant_mut().scale_gain(f) {
                    return Err("this plant cannot step its gain".into());
                }
                Ok(format!("plant gain scaled by {f}"))
            }
            ["perturber", "interlock", state @ ("on" | "off")] => {
                self.bench().perturber_interlock = *state == "on";
                Ok(format!("perturber interlock {state}"))
            }
            ["reference", "cable", state @ ("on" | "off")] => {
                let mut b = self.bench();
                b.sync();
                b.reference_cable = *state == "on";
                Ok(format!("reference cable {state}"))
            }
            [inst, fault, ..] => {
                let h = self.instrument(inst).ok_or_else(|| {
                    format!("no instrument `{inst}` (sr830, sr830_gpib, fgen, fgen_tcp, perturber)")
                })?;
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
            if let Endpoint::Pty(p) = &i.endpoint {
                let _ = std::fs::remove_file(p);
            }
        }
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod conformance;
