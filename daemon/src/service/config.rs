//! The daemon's configuration file (`shaker.toml`).
//!
//! Every section has defaults, so an empty file runs the simulated backend with a private socket
//! under the data directory. Unknown keys are refused (a typo must not silently become a default)
//! and errors name the file, the line and the field.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use shaker_protocols::file::line_of;

/// Errors reading the configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: field `{field}`: {message}")]
    Invalid {
        path: PathBuf,
        field: &'static str,
        message: String,
    },
}

/// The whole configuration file.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Which instruments the daemon drives.
    pub backend: BackendConfig,
    /// Where the control API listens.
    pub socket: SocketConfig,
    /// Where recordings (`runs/*.mcap`) and the journal (`journal.jsonl`) go.
    pub data_dir: PathBuf,
    /// Safety limits and the watchdog.
    pub safety: SafetyConfig,
    /// Recording options.
    pub recorder: RecorderConfig,
    /// How a script's `find_a_l` / `find_a_c` searches make their trials.
    pub script: ScriptSearchConfig,
    /// The live view for Foxglove's app (off unless `listen` is set).
    pub live_view: LiveViewConfig,
}

/// The live view: the running recording served over the Foxglove WebSocket protocol.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct LiveViewConfig {
    /// Where it listens, e.g. "127.0.0.1:8765" (port 0: any free port, named in the daemon's
    /// log). Only loopback addresses are accepted: the protocol carries no credential, so a
    /// remote viewer reaches it through an SSH tunnel (docs/recording.md).
    pub listen: Option<String>,
}

/// The search recipe of protocol scripts (a scan file states its own; a script's searches use
/// these). Defaults are the paper's: a_l trials watch 60 s for the gas to persist, a_c trials
/// 120 s for a spontaneous melt, each search runs until its 95 % interval is ≤ 0.01 g.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ScriptSearchConfig {
    /// A search stops when its 95 % interval is this narrow, g ...
    pub ci95_width_g: f64,
    /// ... or after this many trials.
    pub max_trials: usize,
    /// How long an a_l trial watches whether the perturbed gas persists, s.
    pub a_l_persist_s: f64,
    /// How long an a_c trial waits for a spontaneous melt, s.
    pub a_c_window_s: f64,
    /// Settling time at Γ before a trial's kick or watch, s.
    pub settle_s: f64,
}

impl Default for ScriptSearchConfig {
    fn default() -> Self {
        Self {
            ci95_width_g: 0.01,
            max_trials: 40,
            a_l_persist_s: 60.0,
            a_c_window_s: 120.0,
            settle_s: 2.0,
        }
    }
}

impl Default for Config {
    fn default() -> Self {
        Self {
            backend: BackendConfig::default(),
            socket: SocketConfig::default(),
            data_dir: PathBuf::from("shaker-data"),
            safety: SafetyConfig::default(),
            recorder: RecorderConfig::default(),
            script: ScriptSearchConfig::default(),
            live_view: LiveViewConfig::default(),
        }
    }
}

/// The instrument backend. Tagged by `kind`; the simulated one is the default so the daemon runs
/// on any machine. A serial backend (real instruments) is added as a further variant.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum BackendConfig {
    /// The built-in simulator in virtual time.
    Sim(SimBackendConfig),
    /// Real instruments over serial ports (SR830, function generator, perturber).
    Serial(Box<super::serial_config::SerialBackendConfig>),
}

impl Default for BackendConfig {
    fn default() -> Self {
        BackendConfig::Sim(SimBackendConfig::default())
    }
}

/// How fast the simulator's virtual time runs against the wall clock.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum SimSpeed {
    /// As fast as the CPU allows.
    Fast,
    /// Paced so that one virtual second takes one wall second (times `pace_factor`).
    Realtime,
}

/// The simulated backend.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SimBackendConfig {
    /// Seed for every random thing in the simulator (noise, drift, layer).
    pub seed: u64,
    /// `fast` or `realtime`.
    pub speed: SimSpeed,
    /// With `speed = "realtime"`: virtual seconds per wall second (1 = real time).
    pub pace_factor: f64,
    /// What answers for the beads: `beads` (the event-driven bead layer of `scene`, driven by
    /// the simulated shaker's true plate motion) or `synthetic` (a psychometric stand-in with
    /// known thresholds: fast, no picture; for tests of the queue and the searches).
    pub layer: LayerKind,
    /// Scene file of the bead layer (relative paths are relative to the config file); none =
    /// the built-in small scene (`scenes/small.toml`, ~2,000 beads on a 10.6 cm plate).
    pub scene: Option<PathBuf>,
    /// Quenched layers simulated in full per frequency; later quenches restore copies of them
    /// (the simulator's shortcut, see `rig::sim`).
    pub snapshots: usize,
}

/// The layer model of the simulated backend.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum LayerKind {
    /// The simulated bead layer.
    #[default]
    Beads,
    /// `shaker_protocols::rig::synthetic::PsychometricRig`.
    Synthetic,
}

/// The built-in scene (used when the config names none).
pub const BUILT_IN_SCENE: &str = include_str!("../../../scenes/small.toml");

impl SimBackendConfig {
    /// The bead layer's scene: the configured file, or the built-in small scene.
    pub fn load_scene(&self) -> Result<shaker_sim::layer::Scene, String> {
        match &self.scene {
            Some(p) => shaker_sim::layer::Scene::from_file(p).map_err(|e| e.to_string()),
            None => shaker_sim::layer::Scene::from_toml_str(BUILT_IN_SCENE)
                .map_err(|e| format!("built-in scene: {e}")),
        }
    }
}

impl Default for SimBackendConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            speed: SimSpeed::Fast,
            pace_factor: 1.0,
            layer: LayerKind::Beads,
            scene: None,
            snapshots: 2,
        }
    }
}

/// The control API's listeners.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SocketConfig {
    /// Unix socket path; relative paths are under `data_dir`.
    pub path: PathBuf,
    /// File mode of the socket, octal as a string ("0600": only the daemon's user).
    pub mode: String,
    /// Optional loopback TCP listener, e.g. "127.0.0.1:7878". Only loopback addresses are
    /// accepted; TCP has no peer credentials, so every request on it carries one of the data
    /// dir's tokens (`shaker token show`; docs/security.md).
    pub tcp: Option<String>,
    /// Unix groups (by name, or a gid as a string) granted a role on the unix socket, e.g.
    /// `groups = { lab = "watching", shaker-ops = "operating" }`. The socket's `mode` must let
    /// them connect (e.g. "0666": the daemon checks each peer's credentials itself).
    pub groups: std::collections::BTreeMap<String, super::types::Role>,
    /// A watcher (watching role) may e-stop once per this many seconds; an operator at any
    /// time, the daemon's own user also by `shaker estop --signal`.
    pub estop_cooldown_s: u64,
    /// Refusals (bad or missing credential, role too low) of one source (a uid, a TCP address)
    /// answered at once; each further one within a minute waits longer (0.1 s doubling to 5 s).
    pub refusal_burst: u32,
    /// Connections served at once (unix and TCP together); more are refused with a message, so
    /// idle clients cannot use up the daemon's file descriptors. The e-stop does not need a
    /// connection: `shaker estop --signal` (SIGUSR1).
    pub max_connections: usize,
    /// A request line that has begun must end (newline) within this time, ms, else the
    /// connection is closed.
    pub line_timeout_ms: u64,
    /// A connection that sends no request for this long is closed (subscribers excepted), s.
    pub idle_timeout_s: u64,
}

impl Default for SocketConfig {
    fn default() -> Self {
        Self {
            path: PathBuf::from("shaker.sock"),
            mode: "0600".into(),
            tcp: None,
            groups: std::collections::BTreeMap::new(),
            estop_cooldown_s: 600,
            refusal_burst: 5,
            max_connections: 128,
            line_timeout_ms: 2000,
            idle_timeout_s: 300,
        }
    }
}

/// Safety limits: the watchdog and the interlocks.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// The control task must deliver an update within this wall time of the previous one
    /// (paced mode: of its scheduled time), else the watchdog sets the drive to 0.
    pub watchdog_ms: u64,
    /// Γ out of band: the measured acceleration may exceed the target by this fraction for
    /// `gamma_band_updates` updates in a row before the run is aborted.
    pub gamma_band_fraction: f64,
    pub gamma_band_updates: u32,
    /// The shaker's safe maximum Γ in g; requests above are refused.
    pub max_gamma_g: f64,
    /// What an interlock does to the run: `abort` or `pause`.
    pub interlock_action: InterlockAction,
    /// Accept the `inject_fault` API method (reliability tests only; never on a real rig).
    pub allow_fault_injection: bool,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            watchdog_ms: 500,
            gamma_band_fraction: 0.1,
            gamma_band_updates: 5,
            max_gamma_g: 3.0,
            interlock_action: InterlockAction::Abort,
            allow_fault_injection: false,
        }
    }
}

/// What an interlock does to the current run.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum InterlockAction {
    Abort,
    Pause,
}

/// Recording options.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// Target uncompressed chunk size in bytes.
    pub chunk_bytes: u64,
    /// `zstd`, `lz4` or `none`.
    pub compression: String,
    /// Record every n-th raw accelerometer block (1 = all).
    pub accel_every: u32,
    /// Write a 3-D scene update of the simulated layer (`/layer/scene`) at most every this many
    /// virtual seconds, and only when it changed (beads moving, or a new layer after a quench).
    pub scene_every_s: f64,
    /// Camera frames (`/camera/image`) per virtual second from the simulated camera over the
    /// bead layer, while the drive is on or beads move; 0 = none.
    pub frame_rate_hz: f64,
    /// Side of the (square) camera frames, pixels.
    pub frame_px: u32,
    /// Finish the open chunk and flush to the file at least this often (wall ms), so a killed
    /// daemon loses at most this much.
    pub flush_ms: u64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            chunk_bytes: 256 * 1024,
            compression: "zstd".into(),
            accel_every: 1,
            scene_every_s: 1.0,
            frame_rate_hz: 2.0,
            frame_px: 512,
            flush_ms: 200,
        }
    }
}

impl Config {
    /// Reads and checks a configuration file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        let mut cfg = Self::from_toml_str(&text, path)?;
        // Relative data dirs (and scene files) are relative to the config file, so the daemon
        // can be started from anywhere.
        if let Some(dir) = path.parent() {
            if cfg.data_dir.is_relative() {
                cfg.data_dir = dir.join(&cfg.data_dir);
            }
            if let BackendConfig::Sim(sim) = &mut cfg.backend
                && let Some(scene) = &mut sim.scene
                && scene.is_relative()
            {
                *scene = dir.join(&*scene);
            }
        }
        // A bad scene is refused at start, not at the first run.
        if let BackendConfig::Sim(sim) = &cfg.backend
            && sim.layer == LayerKind::Beads
        {
            sim.load_scene().map_err(|message| ConfigError::Invalid {
                path: path.to_owned(),
                field: "backend.scene",
                message,
            })?;
        }
        Ok(cfg)
    }

    /// Parses configuration text; `path` only names the source in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| {
            let line = e.span().map_or(0, |s| line_of(text, s.start));
            ConfigError::Parse {
                path: path.to_owned(),
                line,
                message: e.message().to_string(),
            }
        })?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |field: &'static str, message: String| ConfigError::Invalid {
            path: path.to_owned(),
            field,
            message,
        };
        self.socket_mode()
            .map_err(|m| bad("socket.mode", m.to_string()))?;
        if let Some(addr) = &self.socket.tcp {
            let a: std::net::SocketAddr = addr
                .parse()
                .map_err(|e| bad("socket.tcp", format!("`{addr}`: {e}")))?;
            if !a.ip().is_loopback() {
                return Err(bad(
                    "socket.tcp",
                    format!("`{addr}` is not a loopback address"),
                ));
            }
        }
        if let Some(addr) = &self.live_view.listen {
            let a: std::net::SocketAddr = addr
                .parse()
                .map_err(|e| bad("live_view.listen", format!("`{addr}`: {e}")))?;
            if !a.ip().is_loopback() {
                return Err(bad(
                    "live_view.listen",
                    format!(
                        "`{addr}` is not a loopback address (the live view has no credential; \
                         reach it from another machine through an SSH tunnel)"
                    ),
                ));
            }
        }
        if let BackendConfig::Sim(sim) = &self.backend {
            if !(sim.pace_factor.is_finite() && sim.pace_factor > 0.0) {
                return Err(bad(
                    "backend.pace_factor",
                    format!("must be > 0, got {}", sim.pace_factor),
                ));
            }
            if !(1..=100).contains(&sim.snapshots) {
                return Err(bad(
                    "backend.snapshots",
                    format!("must be in 1..=100, got {}", sim.snapshots),
                ));
            }
        }
        if let BackendConfig::Serial(serial) = &self.backend {
            serial.validate().map_err(|m| bad("backend", m))?;
        }
        let s = &self.safety;
        if s.watchdog_ms == 0 {
            return Err(bad("safety.watchdog_ms", "must be > 0".into()));
        }
        if !(s.gamma_band_fraction.is_finite() && s.gamma_band_fraction > 0.0) {
            return Err(bad("safety.gamma_band_fraction", "must be > 0".into()));
        }
        if !(s.max_gamma_g.is_finite() && s.max_gamma_g > 0.0 && s.max_gamma_g <= 10.0) {
            return Err(bad("safety.max_gamma_g", "must be in (0, 10] g".into()));
        }
        let r = &self.recorder;
        if !["zstd", "lz4", "none"].contains(&r.compression.as_str()) {
            return Err(bad(
                "recorder.compression",
                format!("`{}`: expected zstd, lz4 or none", r.compression),
            ));
        }
        if r.chunk_bytes < 1024 {
            return Err(bad("recorder.chunk_bytes", "must be ≥ 1024".into()));
        }
        if r.accel_every == 0 {
            return Err(bad("recorder.accel_every", "must be ≥ 1".into()));
        }
        if !(r.scene_every_s.is_finite() && r.scene_every_s > 0.0) {
            return Err(bad("recorder.scene_every_s", "must be > 0".into()));
        }
        if !(r.frame_rate_hz.is_finite() && (0.0..=60.0).contains(&r.frame_rate_hz)) {
            return Err(bad(
                "recorder.frame_rate_hz",
                format!("must be in [0, 60] frames/s, got {}", r.frame_rate_hz),
            ));
        }
        let sc = &self.script;
        for (field, v) in [
            ("script.ci95_width_g", sc.ci95_width_g),
            ("script.a_l_persist_s", sc.a_l_persist_s),
            ("script.a_c_window_s", sc.a_c_window_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, format!("must be > 0, got {v}")));
            }
        }
        if !(sc.settle_s.is_finite() && sc.settle_s >= 0.0) {
            return Err(bad("script.settle_s", "must be ≥ 0".into()));
        }
        if !(1..=1000).contains(&sc.max_trials) {
            return Err(bad("script.max_trials", "must be in 1..=1000".into()));
        }
        if !(16..=4096).contains(&r.frame_px) {
            return Err(bad(
                "recorder.frame_px",
                format!("must be in 16..=4096 pixels, got {}", r.frame_px),
            ));
        }
        Ok(())
    }

    /// The socket file mode, parsed from its octal string.
    pub fn socket_mode(&self) -> Result<u32, &'static str> {
        let m = u32::from_str_radix(self.socket.mode.trim_start_matches("0o"), 8)
            .map_err(|_| "not an octal file mode such as \"0600\"")?;
        if m > 0o777 {
            return Err("not a file mode (> 0777)");
        }
        if m & 0o600 != 0o600 {
            return Err("the owner needs read and write (0600)");
        }
        Ok(m)
    }

    /// The unix socket path (relative ones are under `data_dir`).
    pub fn socket_path(&self) -> PathBuf {
        if self.socket.path.is_absolute() {
            self.socket.path.clone()
        } else {
            self.data_dir.join(&self.socket.path)
        }
    }

    /// The folder MCAP recordings go to.
    pub fn runs_dir(&self) -> PathBuf {
        self.data_dir.join("runs")
    }

    /// The journal file.
    pub fn journal_path(&self) -> PathBuf {
        self.data_dir.join("journal.jsonl")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_simulated_backend() {
        let c = Config::from_toml_str("", Path::new("x.toml")).unwrap();
        assert_eq!(c.backend, BackendConfig::Sim(SimBackendConfig::default()));
        assert_eq!(c.socket_mode().unwrap(), 0o600);
    }

    #[test]
    fn errors_name_the_line_and_field() {
        let text = "data_dir = \"d\"\n[backend]\nkind = \"sim\"\nsped = \"fast\"\n";
        let e = Config::from_toml_str(text, Path::new("s.toml"))
            .unwrap_err()
            .to_string();
        // The backend is a tagged enum: toml reports the error at its table header (line 2).
        assert!(e.contains("s.toml:2"), "{e}");
        assert!(e.contains("sped"), "{e}");
        let e = Config::from_toml_str("[socket]\nmode = \"0644x\"\n", Path::new("s.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("socket.mode"), "{e}");
        let e = Config::from_toml_str("[socket]\ntcp = \"0.0.0.0:1\"\n", Path::new("s.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("loopback"), "{e}");
    }

    #[test]
    fn the_layer_and_the_scene_are_checked_at_load() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("shaker.toml");
        // Default: the bead layer on the built-in scene, which must parse.
        std::fs::write(&path, "").unwrap();
        let c = Config::from_file(&path).unwrap();
        let BackendConfig::Sim(sim) = &c.backend else {
            panic!("not the sim backend")
        };
        assert_eq!(sim.layer, LayerKind::Beads);
        assert!(sim.load_scene().unwrap().bead_count() > 1000);
        // A scene path is relative to the config file; a missing one is refused at load.
        std::fs::write(&path, "[backend]\nkind = \"sim\"\nscene = \"nope.toml\"\n").unwrap();
        let e = Config::from_file(&path).unwrap_err().to_string();
        assert!(
            e.contains("backend.scene") && e.contains("nope.toml"),
            "{e}"
        );
        // ... unless the layer is the synthetic one, which has no scene.
        std::fs::write(
            &path,
            "[backend]\nkind = \"sim\"\nlayer = \"synthetic\"\nscene = \"nope.toml\"\n",
        )
        .unwrap();
        assert!(Config::from_file(&path).is_ok());
        std::fs::write(dir.path().join("bad.toml"), "[beads]\ncoverage = 2.0\n").unwrap();
        std::fs::write(&path, "[backend]\nkind = \"sim\"\nscene = \"bad.toml\"\n").unwrap();
        let e = Config::from_file(&path).unwrap_err().to_string();
        assert!(e.contains("beads.coverage"), "{e}");
        for (text, field) in [
            ("[recorder]\nframe_px = 8\n", "recorder.frame_px"),
            (
                "[recorder]\nframe_rate_hz = 100.0\n",
                "recorder.frame_rate_hz",
            ),
            ("[script]\nmax_trials = 0\n", "script.max_trials"),
            (
                "[backend]\nkind = \"sim\"\nsnapshots = 0\n",
                "backend.snapshots",
            ),
        ] {
            let e = Config::from_toml_str(text, Path::new("s.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{text}: {e}");
        }
    }

    #[test]
    fn speed_and_backend_parse() {
        let c = Config::from_toml_str(
            "[backend]\nkind = \"sim\"\nspeed = \"realtime\"\npace_factor = 4.0\nseed = 9\n",
            Path::new("s.toml"),
        )
        .unwrap();
        let BackendConfig::Sim(s) = c.backend else {
            panic!("not the sim backend")
        };
        assert_eq!(s.speed, SimSpeed::Realtime);
        assert_eq!(s.seed, 9);
    }

    #[test]
    fn serial_backend_parses_from_the_config_file() {
        let text = "[backend]\nkind = \"serial\"\nupdate_interval_s = 0.2\n\
                    [backend.sr830.link]\npath = \"/dev/ttyUSB0\"\n\
                    [backend.fgen.link]\npath = \"/dev/ttyUSB1\"\ntimeout_ms = 300\n\
                    [backend.perturber.link]\npath = \"/dev/ttyUSB2\"\n";
        let c: Config = toml::from_str(text).unwrap();
        let BackendConfig::Serial(s) = c.backend else {
            panic!("not serial")
        };
        assert_eq!(s.fgen.link.timeout_ms, Some(300));
        assert_eq!(s.perturber.as_ref().unwrap().link.path, "/dev/ttyUSB2");
        assert!(s.validate().is_ok());
        let bad = toml::from_str::<Config>("[backend]\nkind = \"serial\"\nupdate_intervl_s = 1\n");
        assert!(bad.is_err());
        let mut s = crate::service::serial_config::SerialBackendConfig::default();
        s.sr830.link.path = "x".into();
        s.fgen.link.path = "y".into();
        s.update_interval_s = 0.001;
        assert!(s.validate().unwrap_err().contains("update_interval_s"));
    }

    #[test]
    fn the_serial_backend_takes_a_genicam_camera() {
        let text = "[backend]\nkind = \"serial\"\n[backend.camera]\nkind = \"genicam\"\n\
                    device = \"192.168.10.20\"\nmm_per_px = 0.65\n";
        let c: Config = toml::from_str(text).unwrap();
        let BackendConfig::Serial(mut s) = c.backend else {
            panic!("not serial")
        };
        s.sr830.link.path = "x".into();
        s.fgen.link.path = "y".into();
        let Some(shaker_drivers::genicam::CameraBackendConfig::Genicam(cam)) = &s.camera else {
            panic!("no camera")
        };
        assert_eq!(
            (cam.device.as_str(), cam.frame_rate_hz),
            ("192.168.10.20", 2.0)
        );
        assert!(s.validate().is_ok());
        let bad = text.replace("mm_per_px = 0.65", "pixel_format = \"Mono16\"");
        let c: Config = toml::from_str(&bad).unwrap();
        let BackendConfig::Serial(mut s) = c.backend else {
            panic!("not serial")
        };
        s.sr830.link.path = "x".into();
        s.fgen.link.path = "y".into();
        assert!(s.validate().unwrap_err().contains("pixel_format"));
    }
}
