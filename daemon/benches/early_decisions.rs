//! Calibrates the early decisions of a trial ([`FrontWon`]) on full-length trials and
//! measures how often an early decision disagrees with the lab's definition.
//!
//!     EARLY_OUT=/tmp/early80.jsonl cargo bench -p shaker-daemon --bench early_decisions
//!
//! Every trial runs the scan's own steps (quench, Γ from below, settle, kick for a_l) on the
//! simulated rig and is then watched, sampled every `sample_every_s`, for its whole window
//! with no early stop at all: an a_l trial for the full `persist_s` (the definition: positive
//! iff ≥ `min_gas_fraction` moves at its end), an a_c trial until ≥ `gas_fraction` moves (the
//! definition is then met) or the window ends. Each sample keeps the moving fraction, whether
//! all beads are at rest and the wall time so far, so that every rule can be replayed on the
//! trajectory: where it would have stopped, what it would have said, and the rig and wall
//! time it would have cost.
//!
//! Rules replayed (first to fire decides, as in the step runner):
//! - *gas*: a_l positive once ≥ `gas_fraction` moves (the step runner's standing early stop);
//! - *at rest*: a_l negative once every bead is at rest (likewise);
//! - *front won*: positive once the moving fraction reaches f* while ≥ g seconds of the window
//!   remain. f* = `EARLY_MARGIN` [2] × the largest moving fraction any negative trial (by the definition)
//!   of the calibration set ever reached; g = 1.5 × the longest any positive trial took from
//!   f* to what the definition asks (a_l: `min_gas_fraction`; a_c: `gas_fraction`).
//!
//! The error rate of *front won* is measured leave-one-rig-out: calibrated on the other rigs,
//! replayed on the rig left out; "wrong" = an early decision that differs from the definition.
//! Intervals are Clopper–Pearson 95 %.
//!
//! A cheaper purpose-built calibration set can come from `shaker sim layer … --json` runs
//! instead (the layer alone, Γ set directly, no control loop): `EARLY_IMPORT_DIR=DIR` reads
//! every `*-a<Γ>-s<seed>.json` there as a trial of `EARLY_IMPORT_KIND` [a_l] (rig = seed;
//! sample wall times unknown, so only rig time is compared) and prints the same tables.
//!
//! A scan's own trials can be the calibration set: `EARLY_JOURNAL=FILE` reads the trials of a
//! scan journal that carry their observation's trace (each its own rig, so the error rate is
//! leave-one-trial-out; `EARLY_JOURNAL_FREQ` keeps one frequency). Those trials stopped where
//! the standing stops decided, so only the rows with standing stops are printed:
//!
//!     EARLY_FILE=examples/hysteresis-paper.toml EARLY_JOURNAL=docs/data/paper-scale/journal.jsonl \
//!         cargo bench -p shaker-daemon --bench early_decisions
//!
//! Settings (environment; defaults in brackets): `EARLY_FILE` [examples/hysteresis.toml],
//! `EARLY_SCENE` (overrides the file's `[sim] scene`), `EARLY_FREQ` [80], `EARLY_AL_GRID`
//! [0.850:0.885:0.005], `EARLY_AC_GRID` [0.950:0.975:0.005] (lo:hi:step g; empty skips),
//! `EARLY_RIGS` [6] (seeds `EARLY_SEED` [200] + r), `EARLY_WORKERS` [1], `EARLY_OUT`
//! [target/early_decisions.jsonl] (one JSON line per trial, appended; an interrupted run
//! resumes), `EARLY_SUMMARY_ONLY` (only read `EARLY_OUT` and print the tables). Relative paths
//! are of the workspace root.

use std::collections::HashSet;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use rand::{SeedableRng, rngs::StdRng, seq::SliceRandom};
use serde::{Deserialize, Serialize};
use shaker_daemon::rig::sim::factory::layer_factory;
use shaker_protocols::rig::Rig;
use shaker_protocols::scan::{RigFactory, ScanPlan, TrialKind, TrialRecord, load_scan};
use shaker_protocols::step_runner::execute;
use shaker_protocols::steps::{FrontWon, Limits, Observable, Step};

mod common;
use common::{env_num, env_or, grid, read_lines, workspace_path};

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Line {
    kind: String,
    freq_hz: f64,
    accel_g: f64,
    rig: usize,
    /// Beads in the layer.
    #[serde(default)]
    beads: usize,
    /// (t since the observation began s, moving fraction, all at rest 0/1, wall since the
    /// trial began s).
    #[serde(default)]
    samples: Vec<[f64; 4]>,
    /// Wall time of everything before the observation (quench, approach, kick), s.
    #[serde(default)]
    setup_wall_s: f64,
    /// The lab's definition applied to the whole trajectory.
    #[serde(default)]
    positive: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    error: Option<String>,
    /// For a trial read from a scan's journal: whether its recorded verdict was early. Its
    /// samples end at that verdict, which the standing stops (gas, at rest) gave or the window's
    /// end, so a replay can only move a decision earlier (front won) or keep it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    recorded_early: Option<bool>,
}

/// What the definitions need from the plan.
#[derive(Debug, Clone, Copy)]
struct Definitions {
    persist_s: f64,
    min_gas_fraction: f64,
    a_l_gas_fraction: f64,
    window_s: f64,
    a_c_gas_fraction: f64,
    sample_every_s: f64,
}

impl Definitions {
    fn of(plan: &ScanPlan) -> Self {
        Self {
            persist_s: plan.a_l.persist_s,
            min_gas_fraction: plan.a_l.min_gas_fraction,
            a_l_gas_fraction: plan.a_l.gas_fraction,
            window_s: plan.a_c.window_s,
            a_c_gas_fraction: plan.a_c.gas_fraction,
            sample_every_s: plan.sample_every_s,
        }
    }
    fn window(&self, kind: &str) -> f64 {
        if kind == "a_l" {
            self.persist_s
        } else {
            self.window_s
        }
    }
    /// The fraction the definition asks a positive trial to reach.
    fn deciding_fraction(&self, kind: &str) -> f64 {
        if kind == "a_l" {
            self.min_gas_fraction
        } else {
            self.a_c_gas_fraction
        }
    }
}

/// Runs a trial's steps up to its observation, then watches the whole window.
fn full_length<R: Rig>(
    rig: &mut R,
    steps: &[Step],
    kind: &str,
    d: &Definitions,
) -> Result<(Vec<[f64; 4]>, f64, bool), String> {
    let wall = Instant::now();
    let observe_at = steps
        .iter()
        .position(|s| matches!(s, Step::Observe { .. }))
        .ok_or("a trial without an observation")?;
    execute(rig, &steps[..observe_at]).map_err(|e| e.to_string())?;
    let setup_wall_s = wall.elapsed().as_secs_f64();
    let t0 = rig.time_s();
    let window = d.window(kind);
    let mut samples = Vec::new();
    loop {
        let elapsed = rig.time_s() - t0;
        let step = d.sample_every_s.min(window - elapsed);
        if step > 1e-9 {
            rig.advance(step).map_err(|e| e.to_string())?;
        }
        let obs = rig
            .observe(Observable::GroundTruth)
            .map_err(|e| e.to_string())?;
        let t = rig.time_s() - t0;
        samples.push([
            t,
            obs.moving_fraction,
            f64::from(u8::from(obs.all_asleep)),
            wall.elapsed().as_secs_f64(),
        ]);
        // An a_c trial that melted has met its definition: nothing later can change it.
        if kind == "a_c" && obs.moving_fraction >= d.a_c_gas_fraction {
            break;
        }
        if t >= window - 1e-9 {
            break;
        }
    }
    rig.drive_off().map_err(|e| e.to_string())?;
    let positive = if kind == "a_l" {
        samples.last().is_some_and(|s| s[1] >= d.min_gas_fraction)
    } else {
        samples.iter().any(|s| s[1] >= d.a_c_gas_fraction)
    };
    Ok((samples, setup_wall_s, positive))
}

fn run_trials(file: &Path, freq_hz: f64, out: &Path) -> Result<(), String> {
    let scan = load_scan(file, &Limits::lab()).map_err(|e| e.to_string())?;
    let plan = ScanPlan::from_file(&scan).map_err(|e| e.to_string())?;
    let d = Definitions::of(&plan);
    let sim = scan
        .sim
        .clone()
        .ok_or_else(|| format!("{}: no [sim] section", file.display()))?;
    let scene = match std::env::var("EARLY_SCENE") {
        Ok(s) => workspace_path(&s),
        Err(_) => file.parent().unwrap_or(Path::new(".")).join(&sim.scene),
    };
    let grids = [
        ("a_l", grid(&env_or("EARLY_AL_GRID", "0.850:0.885:0.005"))),
        ("a_c", grid(&env_or("EARLY_AC_GRID", "0.950:0.975:0.005"))),
    ];
    let rigs: usize = env_num("EARLY_RIGS", 6);
    let workers: usize = env_num("EARLY_WORKERS", 1).max(1);
    let seed0: u64 = env_num("EARLY_SEED", 200);
    let key = |kind: &str, rig: usize, a: f64| (kind.to_string(), rig, (a * 1e4).round() as i64);
    let done: HashSet<_> = read_lines::<Line>(out)
        .iter()
        .filter(|l| l.error.is_none())
        .map(|l| key(&l.kind, l.rig, l.accel_g))
        .collect();
    let sink = Mutex::new(
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(out)
            .map_err(|e| format!("{}: {e}", out.display()))?,
    );
    let write = |l: &Line| {
        if let (Ok(s), Ok(mut f)) = (serde_json::to_string(l), sink.lock()) {
            let _ = writeln!(f, "{s}").and_then(|()| f.sync_data());
        }
    };
    let work = |w: usize| -> Result<(), String> {
        for r in (0..rigs).filter(|r| r % workers == w) {
            let mut order = StdRng::seed_from_u64(seed0 + r as u64 * 7919);
            let mut todo = Vec::new();
            for (kind, g) in &grids {
                let mut g = g.clone();
                g.shuffle(&mut order);
                todo.extend(g.into_iter().map(|a| (*kind, a)));
            }
            if todo.iter().all(|(k, a)| done.contains(&key(k, r, *a))) {
                continue;
            }
            let mut seed = seed0 + r as u64;
            let mut factory = layer_factory(&scene, sim.snapshots, sim.pool_every_s, seed)
                .map_err(|e| e.to_string())?;
            let mut rig = factory.make(freq_hz).map_err(|e| e.to_string())?;
            for (kind, a) in todo {
                if done.contains(&key(kind, r, a)) {
                    continue;
                }
                let steps = if kind == "a_l" {
                    plan.a_l_trial(freq_hz, a)
                } else {
                    plan.a_c_trial(freq_hz, a)
                };
                let mut line = Line {
                    kind: kind.to_string(),
                    freq_hz,
                    accel_g: a,
                    rig: r,
                    beads: rig.layer().len(),
                    samples: Vec::new(),
                    setup_wall_s: 0.0,
                    positive: false,
                    error: None,
                    recorded_early: None,
                };
                match full_length(&mut rig, &steps, kind, &d) {
                    Ok((samples, setup, positive)) => {
                        line.samples = samples;
                        line.setup_wall_s = setup;
                        line.positive = positive;
                    }
                    Err(e) => {
                        let _ = rig.drive_off();
                        line.error = Some(e);
                        seed += 1000;
                        factory = layer_factory(&scene, sim.snapshots, sim.pool_every_s, seed)
                            .map_err(|e| e.to_string())?;
                        rig = factory.make(freq_hz).map_err(|e| e.to_string())?;
                    }
                }
                let wall = line.samples.last().map_or(0.0, |s| s[3]);
                eprintln!(
                    "{kind} rig {r} Γ {a:.4}: {} ({} samples, {wall:.1} s wall){}",
                    if line.positive {
                        "positive"
                    } else {
                        "negative"
                    },
                    line.samples.len(),
                    line.error
                        .as_deref()
                        .map(|e| format!(" ERROR {e}"))
                        .unwrap_or_default()
                );
                write(&line);
            }
        }
        Ok(())
    };
    let results: Vec<Result<(), String>> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..workers).map(|w| s.spawn(move || work(w))).collect();
        hs.into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Err("worker panicked".into())))
            .collect()
    });
    results.into_iter().collect()
}

/// Regularised incomplete beta I_x(a, b) (continued fraction, Numerical Recipes' betacf).
fn inc_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_beta = ln_gamma(a) + ln_gamma(b) - ln_gamma(a + b);
    let front = (a * x.ln() + b * (1.0 - x).ln() - ln_beta).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_cf(a, b, x) / a
    } else {
        1.0 - front * beta_cf(b, a, 1.0 - x) / b
    }
}

fn beta_cf(a: f64, b: f64, x: f64) -> f64 {
    let tiny = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < tiny {
        d = tiny;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..300 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < tiny {
            d = tiny;
        }
        c = 1.0 + aa / c;
        if c.abs() < tiny {
            c = tiny;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < tiny {
            d = tiny;
        }
        c = 1.0 + aa / c;
        if c.abs() < tiny {
            c = tiny;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-14 {
            break;
        }
    }
    h
}

/// ln Γ(x) (Lanczos, g = 7).
fn ln_gamma(x: f64) -> f64 {
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let t = x + 7.5;
    let s: f64 = C[0]
        + C[1..]
            .iter()
            .enumerate()
            .map(|(i, c)| c / (x + i as f64 + 1.0))
            .sum::<f64>();
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + s.ln()
}

/// Clopper–Pearson 95 % interval of a binomial proportion `k / n`.
fn clopper_pearson(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (k, nf) = (k as f64, n as f64);
    // The p where I_p(a, b) = q, by bisection (I is increasing in p).
    let solve = |a: f64, b: f64, q: f64| {
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if inc_beta(a, b, mid) < q {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    };
    let lo = if k == 0.0 {
        0.0
    } else {
        solve(k, nf - k + 1.0, 0.025)
    };
    let hi = if k == nf {
        1.0
    } else {
        solve(k + 1.0, nf - k, 0.975)
    };
    [lo, hi]
}

/// A replayed decision: (positive, early, index of the deciding sample).
fn replay(
    line: &Line,
    d: &Definitions,
    standing: bool,
    won: Option<FrontWon>,
) -> (bool, bool, usize) {
    let window = d.window(&line.kind);
    let n = line.samples.len();
    if let Some(recorded_early) = line.recorded_early {
        // A scan's trial: its standing stops are in the recording, only front won is replayed.
        for (i, s) in line.samples.iter().enumerate().take(n.saturating_sub(1)) {
            if s[0] < window - 1e-9 && won.is_some_and(|w| w.decides(s[1], s[0], window)) {
                return (true, true, i);
            }
        }
        return (line.positive, recorded_early, n.saturating_sub(1));
    }
    for (i, s) in line.samples.iter().enumerate() {
        let (t, frac, asleep) = (s[0], s[1], s[2] > 0.5);
        let before_end = t < window - 1e-9;
        if line.kind == "a_c" && frac >= d.a_c_gas_fraction {
            // The a_c definition itself.
            return (true, before_end, i);
        }
        if standing && line.kind == "a_l" {
            if frac >= d.a_l_gas_fraction {
                return (true, before_end, i);
            }
            if asleep {
                return (false, before_end, i);
            }
        }
        if before_end && won.is_some_and(|w| w.decides(frac, t, window)) {
            return (true, true, i);
        }
    }
    (line.positive, false, n.saturating_sub(1))
}

/// f* and g from a calibration set (see the module docs); None if it has no negatives.
fn calibrate(lines: &[&Line], d: &Definitions) -> Option<FrontWon> {
    let neg_peak = lines
        .iter()
        .filter(|l| !l.positive)
        .flat_map(|l| l.samples.iter().map(|s| s[1]))
        .fold(None, |m: Option<f64>, f| Some(m.map_or(f, |m| m.max(f))))?;
    let kind = lines.first()?.kind.clone();
    let cap = if kind == "a_l" {
        d.a_l_gas_fraction
    } else {
        d.a_c_gas_fraction
    };
    let f_star = (env_num("EARLY_MARGIN", 2.0) * neg_peak).min(cap);
    let target = d.deciding_fraction(&kind);
    let growth = lines
        .iter()
        .filter(|l| l.positive)
        .filter_map(|l| {
            let cross = l.samples.iter().find(|s| s[1] >= f_star)?[0];
            let reach = l.samples.iter().find(|s| s[1] >= target && s[0] >= cross)?[0];
            Some(reach - cross)
        })
        .fold(0.0, f64::max);
    Some(FrontWon {
        moving_fraction: f_star,
        growth_s: 1.5 * growth,
    })
}

/// Trials of a scan's journal that carry their observation's trace (`EARLY_JOURNAL`): each its
/// own rig, so leaving one rig out leaves one trial out. `EARLY_JOURNAL_FREQ` keeps one
/// frequency's trials.
fn import_journal(path: &Path) -> Vec<Line> {
    let only_freq: Option<f64> = std::env::var("EARLY_JOURNAL_FREQ")
        .ok()
        .and_then(|f| f.parse().ok());
    let records = read_lines::<TrialRecord>(path);
    let mut out = Vec::new();
    for (rig, rec) in records.into_iter().enumerate() {
        let kind = match rec.kind {
            TrialKind::ALTrial => "a_l",
            TrialKind::ACTrial => "a_c",
            _ => continue,
        };
        if only_freq.is_some_and(|f| (f - rec.freq_hz).abs() > 1e-9) {
            continue;
        }
        let (Some(trace), Some(accel_g)) = (rec.trace, rec.accel_g) else {
            continue;
        };
        let last = trace.decided_index.min(trace.len().saturating_sub(1));
        let samples: Vec<[f64; 4]> = (0..trace.len().min(last + 1))
            .map(|i| {
                [
                    trace.elapsed_s[i],
                    trace.moving_fraction[i],
                    f64::from(u8::from(trace.all_asleep.get(i).copied().unwrap_or(false))),
                    0.0,
                ]
            })
            .collect();
        out.push(Line {
            kind: kind.to_string(),
            freq_hz: rec.freq_hz,
            accel_g,
            rig,
            beads: 0,
            samples,
            setup_wall_s: 0.0,
            positive: rec.positive,
            error: None,
            recorded_early: Some(rec.early),
        });
    }
    out
}

/// Trials from `shaker sim layer --json` outputs named `*-a<Γ>-s<seed>.json` in `dir`.
fn import_sim_layer(dir: &Path, kind: &str, d: &Definitions) -> Vec<Line> {
    #[derive(Deserialize)]
    struct Sample {
        t: f64,
        moving: usize,
        moving_fraction: f64,
    }
    #[derive(Deserialize)]
    struct Run {
        beads: usize,
        series: Vec<Sample>,
    }
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return out;
    };
    let mut paths: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
    paths.sort();
    for p in paths {
        let Some(stem) = p
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_suffix(".json"))
        else {
            continue;
        };
        let (Some(a), Some(s)) = (stem.rfind("-a"), stem.rfind("-s")) else {
            continue;
        };
        let (Ok(accel_g), Ok(seed)) = (
            stem[a + 2..s].parse::<f64>(),
            stem[s + 2..].parse::<usize>(),
        ) else {
            continue;
        };
        let Some(run) = std::fs::read_to_string(&p)
            .ok()
            .and_then(|t| serde_json::from_str::<Run>(&t).ok())
        else {
            continue;
        };
        let window = d.window(kind);
        let samples: Vec<[f64; 4]> = run
            .series
            .iter()
            .filter(|s| s.t > 0.0 && s.t <= window + 1e-9)
            .map(|s| {
                [
                    s.t,
                    s.moving_fraction,
                    f64::from(u8::from(s.moving == 0)),
                    0.0,
                ]
            })
            .collect();
        let Some(last) = samples.last() else {
            continue;
        };
        let positive = if kind == "a_l" {
            last[1] >= d.min_gas_fraction
        } else {
            samples.iter().any(|s| s[1] >= d.a_c_gas_fraction)
        };
        out.push(Line {
            kind: kind.to_string(),
            freq_hz: 0.0,
            accel_g,
            rig: seed,
            beads: run.beads,
            samples,
            setup_wall_s: 0.0,
            positive,
            error: None,
            recorded_early: None,
        });
    }
    out
}

fn summary(out: &Path, d: &Definitions) {
    let journal = std::env::var("EARLY_JOURNAL")
        .ok()
        .map(|j| workspace_path(&j));
    let imported = match &journal {
        Some(j) => Some(import_journal(j)),
        None => std::env::var("EARLY_IMPORT_DIR").ok().map(|dir| {
            import_sim_layer(
                &workspace_path(&dir),
                &env_or("EARLY_IMPORT_KIND", "a_l"),
                d,
            )
        }),
    };
    let from_file = imported.is_none();
    let raw = imported.unwrap_or_else(|| read_lines::<Line>(out));
    let lines: Vec<Line> = raw
        .iter()
        .filter(|l| l.error.is_none() && !l.samples.is_empty())
        .cloned()
        .collect();
    let errors = raw.iter().filter(|l| l.error.is_some()).count();
    let out = if from_file {
        out.to_path_buf()
    } else if let Some(j) = journal {
        j
    } else {
        workspace_path(&env_or("EARLY_IMPORT_DIR", ""))
    };
    let out = out.as_path();
    println!(
        "{} full-length trials from {} ({errors} faulted, not counted)\n",
        lines.len(),
        out.display()
    );
    for kind in ["a_l", "a_c"] {
        let of: Vec<&Line> = lines.iter().filter(|l| l.kind == kind).collect();
        if of.is_empty() {
            continue;
        }
        let pos = of.iter().filter(|l| l.positive).count();
        let beads = of[0].beads;
        println!(
            "### {kind}: {} trials, {pos} positive ({beads} beads)\n",
            of.len()
        );
        let all = calibrate(&of, d);
        println!("calibrated on all rigs: {all:?}\n");
        let rigs: std::collections::BTreeSet<usize> = of.iter().map(|l| l.rig).collect();
        // (rule, early decisions, wrong, rig time, wall time) with leave-one-rig-out rules.
        let mut rows = Vec::new();
        let full_rig: f64 = of
            .iter()
            .map(|l| l.samples.last().map_or(0.0, |s| s[0]))
            .sum();
        let full_wall: f64 = of
            .iter()
            .map(|l| l.samples.last().map_or(0.0, |s| s[3]))
            .sum();
        for (name, standing, with_won) in [
            ("none (full length)", false, false),
            ("standing stops only (gas, at rest)", true, false),
            ("front won only", false, true),
            ("standing stops + front won", true, true),
        ] {
            if of[0].recorded_early.is_some() && !standing {
                // A scan's trials stopped where the standing rules decided: no full length.
                continue;
            }
            let (mut early, mut wrong, mut rig_s, mut wall_s) = (0, 0, 0.0, 0.0);
            for &r in &rigs {
                let calib: Vec<&Line> = of.iter().copied().filter(|l| l.rig != r).collect();
                let won = if with_won { calibrate(&calib, d) } else { None };
                for l in of.iter().filter(|l| l.rig == r) {
                    let (p, e, i) = replay(l, d, standing, won);
                    if e {
                        early += 1;
                        wrong += usize::from(p != l.positive);
                    }
                    rig_s += l.samples[i][0];
                    wall_s += l.samples[i][3];
                }
            }
            rows.push((name, early, wrong, rig_s, wall_s));
        }
        println!(
            "| rules (front won: calibrated leaving the trial's rig out) | early decisions | wrong | wrong per 1,000 early decisions (95 % CP) | observation rig time | wall time (incl. setup) |"
        );
        println!("|---|---|---|---|---|---|");
        for (name, early, wrong, rig_s, wall_s) in rows {
            let [lo, hi] = clopper_pearson(wrong, early);
            let wall = if full_wall > 0.0 {
                format!("{wall_s:.0} s ({:.2})", wall_s / full_wall)
            } else {
                "not recorded".to_string()
            };
            println!(
                "| {name} | {early} | {wrong} | {:.0} [{:.0}, {:.0}] | {:.0} s ({:.2}) | {wall} |",
                if early > 0 {
                    1000.0 * wrong as f64 / early as f64
                } else {
                    0.0
                },
                1000.0 * lo,
                1000.0 * hi,
                rig_s,
                rig_s / full_rig,
            );
        }
        let peaks: Vec<String> = of
            .iter()
            .filter(|l| !l.positive)
            .map(|l| {
                let peak = l.samples.iter().map(|s| s[1]).fold(0.0, f64::max);
                if l.freq_hz > 0.0 {
                    format!("{:.4}@{:.3}g/{}Hz", peak, l.accel_g, l.freq_hz)
                } else {
                    format!("{:.3}@{:.3}g", peak, l.accel_g)
                }
            })
            .collect();
        println!(
            "\nnegative trials' peak moving fraction: {}\n",
            peaks.join(" ")
        );
    }
}

fn main() {
    let file = workspace_path(&env_or("EARLY_FILE", "examples/hysteresis.toml"));
    let out = workspace_path(&env_or("EARLY_OUT", "target/early_decisions.jsonl"));
    let freq_hz: f64 = env_num("EARLY_FREQ", 80.0);
    let plan = match load_scan(&file, &Limits::lab()).map(|s| ScanPlan::from_file(&s)) {
        Ok(Ok(p)) => p,
        Ok(Err(e)) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let d = Definitions::of(&plan);
    if std::env::var("EARLY_SUMMARY_ONLY").is_err()
        && std::env::var("EARLY_IMPORT_DIR").is_err()
        && std::env::var("EARLY_JOURNAL").is_err()
        && let Err(e) = run_trials(&file, freq_hz, &out)
    {
        eprintln!("early_decisions: {e}");
        std::process::exit(1);
    }
    summary(&out, &d);
}
