//! Helpers shared by the daemon's end-to-end tests: start the real `shaker daemon` in a temp dir,
//! talk to it over its socket, follow its event stream, read its MCAP files.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

pub mod emulators;

pub fn shaker() -> Command {
    Command::new(env!("CARGO_BIN_EXE_shaker-e2e"))
}

/// The tiny bead scene of the tests (~290 beads on a 4 cm plate): a line for `[backend]`.
pub fn tiny_scene() -> String {
    format!(
        "scene = {:?}\n",
        concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/tiny.toml")
    )
}

/// A small scan: one frequency, short windows, few trials.
pub const SMALL_SCAN: &str = r#"
name = "small"
frequencies_hz = [80]
observable = "ground_truth"
sample_every_s = 0.5

[quench]
accel_g = 2.0
duration_s = 20.0
settle_max_s = 5.0

[approach]
rate_g_per_s = 1.0
settle_s = 0.5

[a_l]
range_g = [0.80, 1.00]
perturb = { x_cm = 0.0, y_cm = 0.0, speed_m_per_s = 0.5 }
persist_s = 10.0

[a_c]
range_g = [0.80, 1.00]
window_s = 10.0

[search]
method = "psi"
ci95_width_g = 0.05
max_trials = 3
"#;

/// A hold protocol: `n` set points at 80 Hz, each held `hold_s`.
pub fn hold_protocol(n: usize, hold_s: f64) -> String {
    let gammas: Vec<String> = (0..n)
        .map(|i| format!("{:.2}", 0.5 + 0.05 * i as f64))
        .collect();
    format!(
        "[hold]\nfreq_hz = 80.0\ngamma_g = [{}]\nhold_s = {hold_s}\nsettle_s = 0.3\n",
        gammas.join(", ")
    )
}

pub struct Daemon {
    pub dir: tempfile::TempDir,
    pub child: Option<Child>,
    pub extra: String,
}

impl Daemon {
    /// Starts a daemon in a fresh temp dir; `extra` is appended to the config file.
    pub fn start(extra: &str) -> Self {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut d = Daemon {
            dir,
            child: None,
            extra: extra.to_string(),
        };
        d.spawn();
        d
    }

    pub fn config_path(&self) -> PathBuf {
        self.dir.path().join("shaker.toml")
    }
    pub fn data(&self) -> PathBuf {
        self.dir.path().join("data")
    }
    pub fn socket(&self) -> PathBuf {
        self.data().join("shaker.sock")
    }

    /// (Re)starts the daemon process on the same dir and config.
    pub fn spawn(&mut self) {
        let cfg = format!("data_dir = \"data\"\n{}\n", self.extra);
        std::fs::write(self.config_path(), cfg).expect("write config");
        let _ = std::fs::remove_file(self.socket());
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.path().join("daemon.log"))
            .expect("log");
        let child = shaker()
            .arg("daemon")
            .arg("--config")
            .arg(self.config_path())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start daemon");
        self.child = Some(child);
        let t0 = Instant::now();
        while UnixStream::connect(self.socket()).is_err() {
            if let Some(c) = self.child.as_mut()
                && let Ok(Some(st)) = c.try_wait()
            {
                panic!("daemon exited at start ({st}):\n{}", self.log());
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "daemon did not listen:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The secret of one of the daemon's API tokens (`operator`, `viewer`), from its data dir.
    pub fn token(&self, name: &str) -> String {
        let text = std::fs::read_to_string(self.data().join("tokens")).expect("tokens file");
        text.lines()
            .filter(|l| !l.starts_with('#'))
            .find_map(|l| {
                let f: Vec<&str> = l.split_whitespace().collect();
                (f.first() == Some(&name)).then(|| f[2].to_string())
            })
            .expect("token")
    }

    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("daemon.log")).unwrap_or_default()
    }

    pub fn client(&self) -> Client {
        Client::connect(&self.socket())
    }

    pub fn call(&self, method: &str, params: Value) -> Value {
        self.client().call(method, params)
    }

    /// Is the process still running?
    pub fn alive(&mut self) -> bool {
        matches!(self.child.as_mut().map(|c| c.try_wait()), Some(Ok(None)))
    }

    pub fn kill9(&mut self) {
        if let Some(mut c) = self.child.take() {
            c.kill().expect("SIGKILL");
            let _ = c.wait();
        }
    }

    /// SIGTERM and wait; returns whether it exited 0.
    pub fn terminate(&mut self) -> bool {
        let Some(mut c) = self.child.take() else {
            return true;
        };
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(c.id().to_string())
            .status();
        let t0 = Instant::now();
        loop {
            if let Ok(Some(st)) = c.try_wait() {
                return st.success();
            }
            if t0.elapsed() > Duration::from_secs(20) {
                let _ = c.kill();
                let _ = c.wait();
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Submits protocol text; returns the item uid.
    pub fn submit(&self, text: &str, seed: u64) -> String {
        let r = self.call(
            "queue_item_add",
            json!({"item": {"protocol_text": text, "seed": seed}}),
        );
        assert_eq!(r["success"], true, "{r}");
        r["item"]["uid"].as_str().expect("uid").to_string()
    }

    /// Waits until `uid` is in the history with an outcome; returns the entry.
    pub fn wait_history(&self, uid: &str, timeout: Duration) -> Value {
        self.wait_history_attempt(uid, 1, timeout)
    }

    /// Waits until attempt `attempt` of `uid` is in the history; returns the entry.
    pub fn wait_history_attempt(&self, uid: &str, attempt: u64, timeout: Duration) -> Value {
        let t0 = Instant::now();
        loop {
            let h = self.call("history_get", Value::Null);
            if let Some(e) = h["items"].as_array().and_then(|v| {
                v.iter()
                    .rev()
                    .find(|e| e["uid"] == uid && e["attempt"].as_u64() >= Some(attempt))
            }) {
                return e.clone();
            }
            assert!(
                t0.elapsed() < timeout,
                "{uid} did not finish in {timeout:?}:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(25));
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

pub struct Client {
    reader: BufReader<UnixStream>,
    writer: UnixStream,
}

impl Client {
    pub fn connect(path: &Path) -> Self {
        let s = UnixStream::connect(path).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        Client {
            reader: BufReader::new(s.try_clone().unwrap()),
            writer: s,
        }
    }
    pub fn send_raw(&mut self, bytes: &[u8]) {
        self.writer.write_all(bytes).expect("write");
    }
    pub fn read(&mut self) -> Option<Value> {
        let mut line = String::new();
        match self.reader.read_line(&mut line) {
            Ok(0) | Err(_) => None,
            Ok(_) => Some(serde_json::from_str(&line).expect("reply is JSON")),
        }
    }
    pub fn call(&mut self, method: &str, params: Value) -> Value {
        let mut req = json!({"method": method});
        if !params.is_null() {
            req["params"] = params;
        }
        let mut line = serde_json::to_vec(&req).unwrap();
        line.push(b'\n');
        self.send_raw(&line);
        self.read().expect("reply")
    }
    pub fn set_timeout(&self, d: Duration) {
        self.reader.get_ref().set_read_timeout(Some(d)).unwrap();
    }
}

/// A subscription to the live event stream.
pub struct Events {
    c: Client,
    pub seen: Vec<Value>,
}

impl Events {
    pub fn subscribe(d: &Daemon) -> Self {
        let mut c = d.client();
        let r = c.call("subscribe", Value::Null);
        assert_eq!(r["success"], true, "{r}");
        Events { c, seen: vec![] }
    }
    /// Reads the events that arrive within `d`.
    pub fn drain(&mut self, d: Duration) {
        self.c.set_timeout(Duration::from_millis(50));
        let t0 = Instant::now();
        while t0.elapsed() < d {
            if let Some(e) = self.c.read() {
                self.seen.push(e);
            }
        }
        self.c.set_timeout(Duration::from_secs(10));
    }
    /// Reads events until `pred` holds for one (returned) or the timeout passes (panics).
    pub fn until(&mut self, timeout: Duration, mut pred: impl FnMut(&Value) -> bool) -> Value {
        let t0 = Instant::now();
        loop {
            assert!(
                t0.elapsed() < timeout,
                "event not seen in {timeout:?}; last: {:?}",
                self.seen.iter().rev().take(5).collect::<Vec<_>>()
            );
            if let Some(e) = self.c.read() {
                self.seen.push(e.clone());
                if pred(&e) {
                    return e;
                }
            }
        }
    }
}

/// Messages of an MCAP file per topic (decoded JSON), plus the provenance metadata.
pub struct Mcap {
    pub topics: std::collections::BTreeMap<String, Vec<(u64, Value)>>,
    pub schemas: std::collections::BTreeMap<String, String>,
    pub provenance: std::collections::BTreeMap<String, String>,
    pub end: std::collections::BTreeMap<String, String>,
    pub chunks: usize,
}

/// Reads a complete (finalised) MCAP file with the mcap crate.
pub fn read_mcap(path: &Path) -> Mcap {
    let bytes = std::fs::read(path).expect("read mcap");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary parses")
        .expect("finalised file has a summary");
    let mut out = Mcap {
        topics: Default::default(),
        schemas: Default::default(),
        provenance: Default::default(),
        end: Default::default(),
        chunks: summary.chunk_indexes.len(),
    };
    for ch in summary.channels.values() {
        out.topics.entry(ch.topic.clone()).or_default();
        out.schemas.insert(
            ch.topic.clone(),
            ch.schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default(),
        );
    }
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let m = m.expect("message decodes");
        let v: Value = if m.channel.message_encoding == "protobuf" {
            // `/accel` (shaker.AccelBlock): back to samples, as JSON like the other channels.
            let (b, samples) =
                shaker_daemon::service::topics::decode_accel(&m.data).expect("AccelBlock");
            json!({"t0_s": b.t0_s, "sample_rate_hz": b.sample_rate_hz, "samples_g": samples})
        } else {
            serde_json::from_slice(&m.data).expect("message is JSON")
        };
        out.topics
            .entry(m.channel.topic.clone())
            .or_default()
            .push((m.log_time, v));
    }
    for idx in &summary.metadata_indexes {
        let md = mcap::read::metadata(&bytes, idx).expect("metadata");
        match md.name.as_str() {
            "provenance" => out.provenance = md.metadata,
            "run_end" => out.end = md.metadata,
            _ => {}
        }
    }
    out
}

/// Decodes standard padded base64 (RawImage data in JSON).
pub fn decode_base64(s: &str) -> Vec<u8> {
    let val = |c: u8| -> u32 {
        match c {
            b'A'..=b'Z' => (c - b'A') as u32,
            b'a'..=b'z' => (c - b'a') as u32 + 26,
            b'0'..=b'9' => (c - b'0') as u32 + 52,
            b'+' => 62,
            b'/' => 63,
            _ => panic!("not base64: {c}"),
        }
    };
    let b = s.as_bytes();
    assert_eq!(b.len() % 4, 0, "padded base64");
    let mut out = Vec::with_capacity(b.len() / 4 * 3);
    for q in b.chunks(4) {
        let pad = q.iter().filter(|&&c| c == b'=').count();
        let n = q[..4 - pad].iter().fold(0u32, |n, &c| (n << 6) | val(c)) << (6 * pad);
        out.extend_from_slice(&n.to_be_bytes()[1..4 - pad]);
    }
    out
}

/// Journal records (JSON lines) of the daemon's data dir.
pub fn journal(d: &Daemon) -> Vec<Value> {
    std::fs::read_to_string(d.data().join("journal.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// True if the third-party checkers (node with the npm packages of `.ci/run`, the Python `mcap`
/// reader) are at `node_modules`. Without them a test skips those checks and says so, unless
/// `SHAKER_EXTERNAL_CHECKS=required` (which `.ci/run` sets): then their absence fails the test.
#[allow(dead_code)]
pub fn external_checks_available(node_modules: &Path, package: &str) -> bool {
    if node_modules.join(package).exists() {
        return true;
    }
    assert!(
        std::env::var("SHAKER_EXTERNAL_CHECKS").as_deref() != Ok("required"),
        "{} has no {package}: run the npm step of .ci/run",
        node_modules.display()
    );
    eprintln!(
        "skipping the third-party check: {} has no {package} (.ci/run installs it)",
        node_modules.display()
    );
    false
}
