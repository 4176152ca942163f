//! Protocol files (TOML) that users write; errors name the file, line and field.
//!
//! A scan file ([`ScanFile`], see `examples/hysteresis.toml`) lists the frequencies and says
//! how each trial is run: the quench, the approach to Γ, the a_l trial (perturb, gas persists
//! ≥ 60 s), the a_c trial (melts by itself within 120 s), the search settings and the optional
//! ramp first guesses. [`parse_scan`] parses it (serde + `serde_path_to_error`, so an error says
//! which field); `scan::load_scan` also checks every step every trial could run against
//! the limits before anything moves. Both kinds of error carry the file, the 1-based line and
//! the field ([`FileError`]), located through the TOML parser's spans ([`span_of`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::steps::{FrontWon, Limits, Observable, PerturbKick};

/// How trials are placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The adaptive Bayesian search ([`crate::search::PsiSearch`]).
    #[default]
    Psi,
    /// Bisection with repeats (the baseline).
    Bisection,
}

/// The quench before every trial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QuenchSettings {
    pub accel_g: f64,
    pub duration_s: f64,
    pub settle_max_s: f64,
}

impl Default for QuenchSettings {
    fn default() -> Self {
        Self {
            accel_g: 2.0,
            duration_s: 25.0,
            settle_max_s: 30.0,
        }
    }
}

/// How Γ is reached (from below) and how long it is held before the trial proper starts: the
/// approach ends when the loop holds Γ ([`crate::rig::Rig::set_accel_from_below`]), `settle_s`
/// counts from there.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApproachSettings {
    pub rate_g_per_s: f64,
    pub settle_s: f64,
}

impl Default for ApproachSettings {
    fn default() -> Self {
        Self {
            rate_g_per_s: 0.5,
            settle_s: 2.0,
        }
    }
}

/// The a_l trial: perturb, then does a gaseous region persist?
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ALSettings {
    /// Prior range (Psi) or initial bracket (bisection) of a_l, g.
    pub range_g: [f64; 2],
    pub perturb: PerturbKick,
    #[serde(default = "default_persist_s")]
    pub persist_s: f64,
    #[serde(default = "default_gas_fraction")]
    pub gas_fraction: f64,
    #[serde(default = "default_min_gas_fraction")]
    pub min_gas_fraction: f64,
    /// Calibrated early decision (positive once a front this large is seen); none: off.
    #[serde(default)]
    pub front_won: Option<FrontWon>,
}

/// The a_c trial: does the layer melt by itself?
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ACSettings {
    /// Prior range (Psi) or initial bracket (bisection) of a_c, g.
    pub range_g: [f64; 2],
    #[serde(default = "default_window_s")]
    pub window_s: f64,
    #[serde(default = "default_gas_fraction")]
    pub gas_fraction: f64,
    /// Calibrated early decision (positive once a front this large is seen in time); none: off.
    #[serde(default)]
    pub front_won: Option<FrontWon>,
}

fn default_persist_s() -> f64 {
    60.0
}
fn default_window_s() -> f64 {
    120.0
}
fn default_gas_fraction() -> f64 {
    0.9
}
fn default_min_gas_fraction() -> f64 {
    0.05
}

/// Search settings shared by the a_l and a_c searches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchSettings {
    pub method: Method,
    /// Psi: stop at this 95 % interval width; bisection: at this bracket width, g.
    pub ci95_width_g: f64,
    pub max_trials: usize,
    /// Bisection: trials per midpoint (majority decides).
    pub repeats: usize,
    /// Psi: θ grid resolution, g.
    pub grid_step_g: f64,
    /// Trials a round, placed from one posterior and run at once (one rig or cluster job
    /// each); 1 = the sequential search. Bisection runs one trial a round whatever this is.
    pub trials_per_round: usize,
}

impl Default for SearchSettings {
    fn default() -> Self {
        Self {
            method: Method::Psi,
            ci95_width_g: 0.01,
            max_trials: 40,
            repeats: 5,
            grid_step_g: 0.001,
            trials_per_round: 1,
        }
    }
}

/// Ramp first guesses: a slow up-ramp without perturbation (melting → a_c) and a slow
/// down-ramp from the gas (freezing → a_l). Each centres its search's prior range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FirstGuessSettings {
    pub up_rate_g_per_s: f64,
    pub down_rate_g_per_s: f64,
    /// The down-ramp starts from the gas at this Γ.
    pub down_from_g: f64,
    /// Prior range = guess ± this (clipped to the file's range), g.
    pub half_width_g: f64,
}

impl Default for FirstGuessSettings {
    fn default() -> Self {
        Self {
            up_rate_g_per_s: 0.002,
            down_rate_g_per_s: 0.005,
            down_from_g: 1.1,
            half_width_g: 0.06,
        }
    }
}

/// Simulator settings (used by `--backend sim`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSettings {
    /// Scene file, relative to the scan file.
    pub scene: PathBuf,
    /// Quenched snapshots per frequency the trials cycle through (without `pool_every_s`).
    #[serde(default = "default_snapshots")]
    pub snapshots: usize,
    /// A quench pool instead of snapshots: every trial's quench a branch of one gas at the
    /// quench's Γ, run on for this long (s) since the previous branch (docs/physics.md,
    /// "Quench pool").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pool_every_s: Option<f64>,
}

fn default_snapshots() -> usize {
    2
}

/// Running the trials as Slurm jobs (`shaker scan FILE --executor slurm`): one job, with one
/// job step, per trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlurmSettings {
    /// `sbatch --partition`; none: the cluster's default partition.
    pub partition: Option<String>,
    /// `sbatch --time` of one trial's job (Slurm's time format, e.g. "00:30:00").
    pub time_per_trial: String,
    /// `sbatch --mem` of one trial's job (e.g. "2G").
    pub mem_per_trial: String,
    /// How often a trial whose job failed or was pre-empted is submitted again.
    pub retries: usize,
    /// Directory (visible to the compute nodes) for job scripts, logs and results; relative to
    /// the scan file. Default: `slurm-<name>` beside the scan file.
    pub workdir: Option<PathBuf>,
    /// The program a job runs, with leading arguments (e.g. a wrapper that loads modules);
    /// `shaker scan-trial …` arguments follow. Default: this `shaker` binary.
    pub command: Option<Vec<String>>,
    /// More `sbatch` arguments (account, QOS, constraints).
    pub sbatch_args: Vec<String>,
    /// How often the queue is polled, s.
    pub poll_s: f64,
}

impl Default for SlurmSettings {
    fn default() -> Self {
        Self {
            partition: None,
            time_per_trial: "00:30:00".into(),
            mem_per_trial: "2G".into(),
            retries: 3,
            workdir: None,
            command: None,
            sbatch_args: Vec::new(),
            poll_s: 1.0,
        }
    }
}

/// Front-velocity points: at each (f, Γ), perturb and fit dA/dt = β P(A).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontSettings {
    pub points: Vec<FrontPoint>,
    pub perturb: PerturbKick,
    #[serde(default = "default_front_duration")]
    pub duration_s: f64,
    #[serde(default = "default_front_sample")]
    pub sample_every_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontPoint {
    pub freq_hz: f64,
    pub accel_g: f64,
}

fn default_front_duration() -> f64 {
    30.0
}
fn default_front_sample() -> f64 {
    0.5
}

/// A hysteresis scan as users write it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScanFile {
    #[serde(default = "default_name")]
    pub name: String,
    pub frequencies_hz: Vec<f64>,
    #[serde(default)]
    pub observable: Observable,
    #[serde(default = "default_sample_every")]
    pub sample_every_s: f64,
    /// The protocol's own limits (the rig's apply too; the tighter wins).
    #[serde(default = "Limits::lab")]
    pub limits: Limits,
    #[serde(default)]
    pub quench: QuenchSettings,
    #[serde(default)]
    pub approach: ApproachSettings,
    pub a_l: ALSettings,
    pub a_c: ACSettings,
    #[serde(default)]
    pub search: SearchSettings,
    #[serde(default)]
    pub first_guess: Option<FirstGuessSettings>,
    #[serde(default)]
    pub sim: Option<SimSettings>,
    #[serde(default)]
    pub front: Option<FrontSettings>,
    #[serde(default)]
    pub slurm: Option<SlurmSettings>,
    /// The crystal's freezing and evaporation points at every frequency (Fig. 4's open
    /// symbols); absent = not measured.
    #[serde(default)]
    pub crystal: Option<crate::crystal::points::CrystalPointSettings>,
}

fn default_name() -> String {
    "scan".into()
}
fn default_sample_every() -> f64 {
    0.5
}

/// A protocol file that cannot be used, with where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}:{}: {}{}", file.display(), line.map_or("?".to_string(), |l| l.to_string()), field.as_ref().map_or(String::new(), |f| format!("field `{f}`: ")), message)]
pub struct FileError {
    pub file: PathBuf,
    /// 1-based line, when known.
    pub line: Option<usize>,
    /// Dotted path of the field (`a_c.range_g`, `frequencies_hz[2]`), when known.
    pub field: Option<String>,
    pub message: String,
}

/// 1-based line of byte offset `pos` in `text` (the one conversion every file parser of the
/// workspace uses for its error messages).
pub fn line_of(text: &str, pos: usize) -> usize {
    text[..pos.min(text.len())].matches('\n').count() + 1
}

/// The byte span of the value at a dotted path (`a_l.range_g[1]`), if present.
pub fn span_of(text: &str, path: &str) -> Option<std::ops::Range<usize>> {
    let root = toml::de::DeTable::parse(text).ok()?;
    let span = root.span();
    let mut value = toml::Spanned::new(span, toml::de::DeValue::Table(root.into_inner()));
    let mut best = None;
    for part in path.split('.') {
        let (key, indices) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        let next = value.get_ref().get(key)?.clone();
        value = next;
        best = Some(value.span());
        for idx in indices
            .split(['[', ']'])
            .filter(|s| !s.is_empty())
            .filter_map(|s| s.parse::<usize>().ok())
        {
            let next = value.get_ref().get(idx)?.clone();
            value = next;
            best = Some(value.span());
        }
    }
    best
}

/// Parses a scan file's text; `file` is only used in errors.
pub fn parse_scan(text: &str, file: &Path) -> Result<ScanFile, FileError> {
    let de = toml::Deserializer::parse(text).map_err(|e| FileError {
        file: file.to_path_buf(),
        line: e.span().map(|s| line_of(text, s.start)),
        field: None,
        message: e.message().to_string(),
    })?;
    let scan: ScanFile = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.inner();
        let line = inner
            .span()
            .map(|s| line_of(text, s.start))
            .or_else(|| span_of(text, &path).map(|s| line_of(text, s.start)));
        FileError {
            file: file.to_path_buf(),
            line,
            field: (path != ".").then_some(path),
            message: inner.message().to_string(),
        }
    })?;
    Ok(scan)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
name = "t"
frequencies_hz = [40, 80]

[a_l]
range_g = [0.70, 1.00]
perturb = { x_cm = 0.0, y_cm = 0.0, speed_m_per_s = 0.5 }

[a_c]
range_g = [0.80, 1.05]
"#;

    #[test]
    fn good_file_parses_with_defaults() {
        let s = parse_scan(GOOD, Path::new("t.toml")).unwrap();
        assert_eq!(s.frequencies_hz, vec![40.0, 80.0]);
        assert_eq!(s.a_l.persist_s, 60.0);
        assert_eq!(s.a_c.window_s, 120.0);
        assert_eq!(s.quench.accel_g, 2.0);
    }

    #[test]
    fn type_error_names_file_line_and_field() {
        let bad = GOOD.replace("speed_m_per_s = 0.5", "speed_m_per_s = \"fast\"");
        let e = parse_scan(&bad, Path::new("scan.toml")).unwrap_err();
        assert_eq!(e.line, Some(7), "{e}");
        assert_eq!(e.field.as_deref(), Some("a_l.perturb.speed_m_per_s"), "{e}");
        assert!(
            e.to_string().starts_with("scan.toml:7: field `a_l.perturb"),
            "{e}"
        );
    }

    #[test]
    fn unknown_field_and_syntax_errors_have_lines() {
        let bad = GOOD.replace("window_s", "window_seconds");
        let bad = bad.replace(
            "range_g = [0.80, 1.05]",
            "range_g = [0.80, 1.05]\nwindow_sec = 3",
        );
        let e = parse_scan(&bad, Path::new("s.toml")).unwrap_err();
        assert_eq!(e.line, Some(11), "{e}");
        assert!(e.message.contains("window_sec"), "{e}");
        let e = parse_scan("frequencies_hz = [40,", Path::new("s.toml")).unwrap_err();
        assert_eq!(e.line, Some(1), "{e}");
    }
}
