//! End-to-end checks of the `shaker` command line itself.

use std::process::Command;

fn shaker() -> Command {
    Command::new(env!("CARGO_BIN_EXE_shaker-e2e"))
}

/// The command names of a `--help` text: the first word of each line of its `Commands:` block.
fn commands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect()
}

fn help_of(args: &[&str]) -> String {
    let out = shaker()
        .args(args)
        .arg("--help")
        .output()
        .expect("run shaker");
    assert!(out.status.success(), "shaker {args:?} --help failed");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn help_lists_the_simulator_and_scan_commands() {
    let top = commands(&help_of(&[]));
    for cmd in [
        "sim", "scan", "front", "daemon", "submit", "status", "watch",
    ] {
        assert!(
            top.iter().any(|c| c == cmd),
            "--help lists no command `{cmd}` (commands: {top:?})"
        );
    }
    let sim = commands(&help_of(&["sim"]));
    for cmd in ["control", "bead", "layer", "front", "instruments"] {
        assert!(
            sim.iter().any(|c| c == cmd),
            "sim --help lists no command `{cmd}` (commands: {sim:?})"
        );
    }
}

#[test]
fn unknown_command_is_a_clear_error_with_nonzero_exit() {
    let out = shaker().arg("frobnicate").output().expect("run shaker");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("frobnicate"),
        "stderr does not name the bad command:\n{err}"
    );
}

/// A `--journal` whose last line was torn by a crash resumes cleanly: the torn trial is run again
/// and the file holds whole records only (a torn line is dropped, not appended to), so it can be
/// resumed from again; the thresholds are those of the uninterrupted scan.
#[test]
fn a_scan_resumes_from_a_journal_torn_by_a_crash() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = tempfile::tempdir().unwrap();
    let journal = dir.path().join("trials.jsonl");
    let scan = |json_out: &str| {
        let out = shaker()
            .current_dir(&root)
            .args(["scan", "examples/smoke-sim.toml", "--backend", "synthetic"])
            .args(["--seed", "1", "--json", "--journal"])
            .arg(&journal)
            .output()
            .expect("run shaker");
        assert!(
            out.status.success(),
            "{json_out}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["results"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| (f["a_l"]["estimate"].clone(), f["a_c"]["estimate"].clone()))
            .collect::<Vec<_>>()
    };
    let whole = scan("first run");
    let text = std::fs::read_to_string(&journal).unwrap();
    let lines = text.lines().count();
    assert!(lines >= 2, "{text}");
    // The crash: the last record is cut mid-line.
    std::fs::write(&journal, &text[..text.len() - 20]).unwrap();
    let resumed = scan("resumed run");
    assert_eq!(resumed, whole);
    let after = std::fs::read_to_string(&journal).unwrap();
    assert!(after.ends_with('\n'));
    for (i, line) in after.lines().enumerate() {
        serde_json::from_str::<serde_json::Value>(line)
            .unwrap_or_else(|e| panic!("journal line {}: {e}: {line}", i + 1));
    }
    assert_eq!(after.lines().count(), lines);
    assert_eq!(scan("resumed again"), whole);
}

/// A reader that closes the pipe before the JSON ends (`shaker … --json | head`) ends the
/// output quietly: exit 0, nothing on stderr (a panic on the broken pipe printed a backtrace).
#[test]
fn json_output_into_a_closed_pipe_ends_quietly() {
    use std::process::Stdio;
    let mut child = shaker()
        .args([
            "sim",
            "layer",
            "--scene",
            concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/small.toml"),
            "--accel",
            "0.5",
            "--duration",
            "100",
            "--sample-every",
            "0.01",
            "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // 10,001 samples are far more than a pipe holds: the writer meets the closed end.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "exit {:?}: {stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
}
