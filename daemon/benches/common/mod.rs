//! What the measurement benches share: settings from the environment, Γ grids, and the JSON
//! lines a bench appends its trials to (and resumes from).

// Each bench is its own crate and uses only some of these.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// `p` of the workspace root, where the commands in the docs are typed (cargo runs a bench in
/// `daemon/`); an absolute `p` as it is.
pub fn workspace_path(p: &str) -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).join(p)
}

/// The environment variable `key`, or `default` when it is unset.
pub fn env_or(key: &str, default: &str) -> String {
    std::env::var(key).unwrap_or_else(|_| default.to_string())
}

/// The environment variable `key` parsed, or `default` when it is unset or does not parse.
pub fn env_num<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The Γ values of a `lo:hi:step` grid (g, rounded to 0.1 mg); empty for anything else.
pub fn grid(spec: &str) -> Vec<f64> {
    let p: Vec<f64> = spec.split(':').filter_map(|s| s.parse().ok()).collect();
    if p.len() != 3 || p[2] <= 0.0 || p[1] < p[0] {
        return Vec::new();
    }
    let n = ((p[1] - p[0]) / p[2] + 1e-9).floor() as usize;
    (0..=n)
        .map(|i| ((p[0] + i as f64 * p[2]) * 1e4).round() / 1e4)
        .collect()
}

/// Every line of `path` that parses as a `T` (none if the file is missing).
pub fn read_lines<T: serde::de::DeserializeOwned>(path: &Path) -> Vec<T> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}
