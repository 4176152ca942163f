//! End-to-end checks of the `shaker` command line itself.

use std::process::Command;

fn shaker() -> Command {
    Command::new(env!("CARGO_BIN_EXE_shaker"))
}

#[test]
fn help_lists_the_simulator_and_scan_commands() {
    let out = shaker().arg("--help").output().expect("run shaker");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for cmd in ["sim", "scan", "daemon"] {
        assert!(
            text.contains(cmd),
            "--help does not mention `{cmd}`:\n{text}"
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
