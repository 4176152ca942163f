//! README's main command, run exactly as README writes it (from the workspace root), must end
//! with converged a_l and a_c (0.01 g intervals) and the phase diagram it names on disk.
//!
//! A real scan on the bead layer (minutes of CPU), so ignored by default; `.ci/run` runs it
//! explicitly on the dev build (dependencies optimised, the same results as release):
//! `cargo nextest run -p shaker-e2e --test readme_main_command --run-ignored all`.

use std::path::{Path, PathBuf};
use std::process::Command;

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

/// The arguments after `--` of the first README line that runs `cargo run --release --bin
/// shaker -- scan ...`.
fn readme_main_command() -> Vec<String> {
    let readme = std::fs::read_to_string(workspace_root().join("README.md")).unwrap();
    let line = readme
        .lines()
        .map(str::trim)
        .find(|l| l.starts_with("cargo run --release --bin shaker -- scan "))
        .expect("README has a main `cargo run --release --bin shaker -- scan ...` command");
    line.split_once(" -- ")
        .unwrap()
        .1
        .split_whitespace()
        .map(String::from)
        .collect()
}

#[test]
#[ignore = "a real scan on the bead layer: run by .ci/run"]
fn the_readme_main_command_reports_converged_thresholds() {
    let args = readme_main_command();
    assert_eq!(args[0], "scan");
    let out_at = args.iter().position(|a| a == "--out").expect("names --out");
    let out_arg = Path::new(&args[out_at + 1]).to_path_buf();
    let out = workspace_root().join(&out_arg);
    let _ = std::fs::remove_dir_all(&out);
    let run = Command::new(env!("CARGO_BIN_EXE_shaker-e2e"))
        .args(&args)
        .current_dir(workspace_root())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    // The table ends with the paths written, the phase diagram among them.
    let svg = out_arg.join("fig4-phase-diagram.svg");
    assert!(
        stdout.contains(&format!("wrote {}", svg.display())),
        "{stdout}"
    );
    assert!(
        std::fs::read_to_string(workspace_root().join(&svg))
            .unwrap()
            .contains("<svg")
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("scan.json")).unwrap()).unwrap();
    let results = json["results"].as_array().unwrap();
    assert!(!results.is_empty());
    for r in results {
        for t in ["a_l", "a_c"] {
            let e = &r[t];
            let ci = e["ci95"].as_array().unwrap();
            let width = ci[1].as_f64().unwrap() - ci[0].as_f64().unwrap();
            assert!(
                e["converged"].as_bool().unwrap(),
                "{} Hz {t}: {e}",
                r["freq_hz"]
            );
            assert!(
                width <= 0.01 + 1e-9,
                "{} Hz {t}: 95 % interval {width} g",
                r["freq_hz"]
            );
        }
    }
    eprintln!("{stdout}");
}
