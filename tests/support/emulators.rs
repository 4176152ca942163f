//! `shaker sim instruments` for the end-to-end tests on the instrument backend (e2e_serial,
//! e2e_hil): started with its device links in a test's folder, a line channel on its stdout for
//! `status` and fault commands, and `quit` when dropped.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use serde_json::Value;

/// The emulators, with a line channel on their stdout.
pub struct Emulators {
    child: Child,
    stdin: ChildStdin,
    lines: Receiver<String>,
    paths: Value,
}

impl Emulators {
    /// The emulators' process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Starts the emulators (seed 3) with their links in `dir/dev`; their log is
    /// `dir/emulators.log`.
    pub fn start(dir: &Path) -> Self {
        Self::start_with(dir, &[])
    }

    /// As [`Self::start`], with more arguments (`--layer SCENE --camera 127.0.0.1`).
    pub fn start_with(dir: &Path, extra: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_shaker-e2e"))
            .args(["sim", "instruments", "--json", "--seed", "3", "--dir"])
            .arg(dir.join("dev"))
            .args(extra)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(dir.join("emulators.log")).unwrap())
            .spawn()
            .unwrap();
        let stdin = child.stdin.take().unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for l in BufReader::new(stdout).lines() {
                let Ok(l) = l else { break };
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        let first = lines.recv_timeout(Duration::from_secs(10)).unwrap();
        let paths: Value = serde_json::from_str(&first).unwrap();
        Self {
            child,
            stdin,
            lines,
            paths,
        }
    }

    pub fn path(&self, name: &str) -> String {
        self.paths[name].as_str().unwrap().to_string()
    }

    pub fn send(&mut self, cmd: &str) -> Value {
        writeln!(self.stdin, "{cmd}").unwrap();
        let line = self.lines.recv_timeout(Duration::from_secs(5)).unwrap();
        serde_json::from_str(&line).unwrap()
    }

    pub fn status(&mut self) -> Value {
        self.send("status")
    }

    /// Waits until the plate is driven near `g` (true fundamental), up to `timeout`.
    pub fn wait_driven(&mut self, g: f64, timeout: Duration) {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            let s = self.status();
            if s["fgen"]["output_on"] == true && s["fundamental_g"].as_f64().unwrap() > 0.9 * g {
                return;
            }
            std::thread::sleep(Duration::from_millis(30));
        }
        panic!("the plate never reached {g} g");
    }
}

impl Drop for Emulators {
    fn drop(&mut self) {
        let _ = writeln!(self.stdin, "quit");
        let end = Instant::now() + Duration::from_secs(3);
        while Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
