//! `shaker scan --executor slurm` on a one-node Slurm cluster started on this machine
//! (`.ci/slurm-local`: munged, slurmctld and slurmd on loopback, stopped at the end).
//!
//! Needs Debian's `slurm-wlm` and `munge` and root (slurmd runs the jobs); `.ci/run` installs
//! them and runs this test as a step of its own:
//!
//!     cargo nextest run -p shaker-e2e --test slurm_scan --run-ignored only
//!
//! A small synthetic scan (known thresholds, trials of a few ms) runs as one Slurm job per
//! trial, four trials a round; one job fails on purpose and must be retried; the same journal
//! then resumes with nothing left to run; a scan whose jobs hang is killed with SIGTERM and
//! its jobs must leave the queue (`scancel`).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The cluster, stopped when dropped.
struct Cluster {
    dir: PathBuf,
}

impl Cluster {
    fn start(dir: &Path) -> Self {
        let st = Command::new("timeout")
            .args(["120", "bash"])
            .arg(repo().join(".ci/slurm-local"))
            .arg("start")
            .arg(dir)
            .status()
            .expect("run .ci/slurm-local");
        assert!(st.success(), "the one-node Slurm cluster did not start");
        Self {
            dir: dir.to_path_buf(),
        }
    }
    fn conf(&self) -> PathBuf {
        self.dir.join("slurm.conf")
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new("timeout")
            .args(["60", "bash"])
            .arg(repo().join(".ci/slurm-local"))
            .arg("stop")
            .arg(&self.dir)
            .status();
    }
}

const SCAN: &str = r#"
name = "NAME"
frequencies_hz = [80]

[a_l]
range_g = [0.84, 0.94]
perturb = { x_cm = 0.0, y_cm = 0.0, speed_m_per_s = 0.5 }

[a_c]
range_g = [0.90, 1.00]

[search]
ci95_width_g = 0.02
max_trials = 60
trials_per_round = 4

[slurm]
time_per_trial = "00:05:00"
mem_per_trial = "200M"
retries = 2
poll_s = 0.2
command = ["COMMAND"]
"#;

fn write_scan(dir: &Path, name: &str, command: &Path) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    let text = SCAN
        .replace("NAME", name)
        .replace("COMMAND", &command.display().to_string());
    std::fs::write(&p, text).unwrap();
    p
}

fn wrapper(dir: &Path, name: &str, body: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, format!("#!/bin/sh\n{body}\n")).unwrap();
    Command::new("chmod").arg("+x").arg(&p).status().unwrap();
    p
}

fn squeue_names(conf: &Path, name_prefix: &str) -> Vec<String> {
    let out = Command::new("squeue")
        .env("SLURM_CONF", conf)
        .args(["--noheader", "--format=%j %T"])
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| l.starts_with(name_prefix))
        .map(str::to_string)
        .collect()
}

#[test]
#[ignore = "needs slurm-wlm, munge and root: .ci/run starts a one-node cluster and runs it"]
fn a_scan_runs_as_slurm_jobs_retries_a_failed_job_resumes_and_cancels_on_abort() {
    let t0 = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let cluster = Cluster::start(&dir.join("cluster"));
    let shaker = env!("CARGO_BIN_EXE_shaker-e2e");

    // The first job of a_l trial 2 dies before writing its record, as a failed node would.
    let marker = dir.join("failed-once");
    let flaky = wrapper(
        dir,
        "flaky.sh",
        &format!(
            "case \"$*\" in *'\"kind\":\"a_l_trial\",\"index\":2,'*) \
             [ -e '{m}' ] || {{ touch '{m}'; exit 3; }} ;; esac\nexec '{shaker}' \"$@\"",
            m = marker.display()
        ),
    );
    let file = write_scan(dir, "slurm-small", &flaky);
    let journal = dir.join("journal.jsonl");
    let scan = |file: &Path| {
        Command::new(shaker)
            .env("SLURM_CONF", cluster.conf())
            .args([
                "scan",
                "--backend",
                "synthetic",
                "--executor",
                "slurm",
                "--json",
            ])
            .arg(file)
            .arg("--journal")
            .arg(&journal)
            .output()
            .unwrap()
    };
    let out = scan(&file);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let r = &v["results"][0];
    // PsychometricRig::paper_like: a_l = 0.88 g, a_c = 0.94 g at 80 Hz.
    let a_l = r["a_l"]["estimate"].as_f64().unwrap();
    let a_c = r["a_c"]["estimate"].as_f64().unwrap();
    assert!((a_l - 0.88).abs() < 0.02, "{r}");
    assert!((a_c - 0.94).abs() < 0.02, "{r}");
    let n = r["a_l"]["trials"].as_u64().unwrap() + r["a_c"]["trials"].as_u64().unwrap();
    assert_eq!(n % 4, 0, "whole rounds of 4: {r}");
    assert!(marker.exists(), "the flaky job never ran");
    let lines = std::fs::read_to_string(&journal).unwrap();
    assert_eq!(
        lines.lines().count() as u64,
        n,
        "every trial journaled once, the retried one included"
    );

    // Resume from the journal: nothing is left to run, the result is the same.
    let again = scan(&file);
    assert!(again.status.success());
    let v2: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(v2["results"], v["results"]);
    assert_eq!(std::fs::read_to_string(&journal).unwrap(), lines);

    // Abort: jobs that hang are cancelled when the scan gets SIGTERM.
    let hang = wrapper(dir, "hang.sh", "sleep 300");
    let file = write_scan(dir, "slurm-hang", &hang);
    let mut child = Command::new(shaker)
        .env("SLURM_CONF", cluster.conf())
        .args(["scan", "--backend", "synthetic", "--executor", "slurm"])
        .arg(&file)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let prefix = format!("shaker-slurm-hang-{}", child.id());
    let deadline = Instant::now() + Duration::from_secs(30);
    while squeue_names(&cluster.conf(), &prefix).len() < 4 {
        assert!(
            Instant::now() < deadline,
            "the hanging scan's jobs never queued"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let _ = child.wait();
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let left = squeue_names(&cluster.conf(), &prefix);
        if left
            .iter()
            .all(|l| l.ends_with("CANCELLED") || l.ends_with("COMPLETING"))
        {
            break;
        }
        assert!(Instant::now() < deadline, "jobs left after abort: {left:?}");
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(
        t0.elapsed() < Duration::from_secs(600),
        "{:?}",
        t0.elapsed()
    );
}
