//! The simulator's own a_l and a_c at one frequency, by brute force: many trials on a dense Γ
//! grid on the simulated rig (the same rig, scene and trial steps a scan uses), then the
//! psychometric curve fitted to all of them; and the trial cost of Psi and of bisection with
//! repeats, replayed on that measured curve.
//!
//!     REF_WORKERS=1 REF_OUT=/tmp/ref80.jsonl \
//!         cargo bench -p shaker-daemon --bench threshold_reference
//!
//! Settings (environment; defaults in brackets):
//! - `REF_FILE` [examples/hysteresis.toml] — the scan file whose trial steps, rules and scene
//!   are used; `REF_FREQ` [80] Hz.
//! - `REF_AL_GRID` [0.840:0.890:0.005] and `REF_AC_GRID` [0.940:0.985:0.005] — lo:hi:step, g;
//!   an empty value skips that threshold.
//! - `REF_RIGS` [8] — independent rigs (seeds `REF_SEED` [100] + r), each with its own quenched
//!   snapshots; `REF_REPEATS` [1] — passes over the grid per rig (each pass in a shuffled
//!   order); `REF_WORKERS` [1] — threads, each owning whole rigs.
//! - `REF_OUT` [target/threshold_reference.jsonl] — one JSON line per trial, appended and
//!   fsync'd; an interrupted run resumes from it (finished trials are not run again).
//! - `REF_SUMMARY_ONLY` — only read `REF_OUT` and print the tables.
//!
//! Relative paths are of the workspace root.
//!
//! A rig that faults (the engine's stall guard) is recorded as an `"error"` line and replaced
//! by a fresh rig (seed + 1000); faulted trials are not counted.

use std::collections::HashSet;
use std::io::Write;
use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use rand::{RngExt, SeedableRng, rngs::StdRng, seq::SliceRandom};
use serde::{Deserialize, Serialize};
use shaker_daemon::rig::sim::factory::layer_factory;
use shaker_protocols::rig::Rig;
use shaker_protocols::scan::load_scan;
use shaker_protocols::scan::{RigFactory, ScanPlan};
use shaker_protocols::search::oracle::Oracle;
use shaker_protocols::search::{
    Bisection, BisectionConfig, PsiConfig, PsiSearch, ThresholdSearch, Trial, p_positive,
    run_to_end,
};
use shaker_protocols::step_runner::execute;
use shaker_protocols::steps::Limits;

mod common;
use common::{env_num, env_or, grid, read_lines, workspace_path};

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Line {
    kind: String,
    freq_hz: f64,
    accel_g: f64,
    rig: usize,
    rep: usize,
    #[serde(default)]
    positive: bool,
    #[serde(default)]
    early: bool,
    #[serde(default)]
    rig_time_s: f64,
    #[serde(default)]
    wall_s: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    error: Option<String>,
}

fn key(kind: &str, rig: usize, rep: usize, a: f64) -> (String, usize, usize, i64) {
    (kind.to_string(), rig, rep, (a * 1e4).round() as i64)
}

/// Runs every missing (kind, rig, rep, Γ) trial.
fn run_trials(
    file: &Path,
    freq_hz: f64,
    grids: &[(&str, Vec<f64>)],
    out: &Path,
) -> Result<(), String> {
    let scan = load_scan(file, &Limits::lab()).map_err(|e| e.to_string())?;
    let plan = ScanPlan::from_file(&scan).map_err(|e| e.to_string())?;
    let sim = scan
        .sim
        .clone()
        .ok_or_else(|| format!("{}: no [sim] section", file.display()))?;
    let scene = file.parent().unwrap_or(Path::new(".")).join(&sim.scene);
    let rigs: usize = env_num("REF_RIGS", 8);
    let repeats: usize = env_num("REF_REPEATS", 1);
    let workers: usize = env_num("REF_WORKERS", 1).max(1);
    let seed0: u64 = env_num("REF_SEED", 100);
    let done: HashSet<_> = read_lines::<Line>(out)
        .iter()
        .filter(|l| l.error.is_none())
        .map(|l| key(&l.kind, l.rig, l.rep, l.accel_g))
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
            // The whole rig's trial list in its order: passes × kinds × shuffled grid.
            let mut todo = Vec::new();
            for rep in 0..repeats {
                let mut order = StdRng::seed_from_u64(seed0 + r as u64 * 7919 + rep as u64);
                for (kind, g) in grids {
                    let mut g = g.clone();
                    g.shuffle(&mut order);
                    todo.extend(g.into_iter().map(|a| (*kind, rep, a)));
                }
            }
            if todo
                .iter()
                .all(|(k, rep, a)| done.contains(&key(k, r, *rep, *a)))
            {
                continue;
            }
            let mut seed = seed0 + r as u64;
            let mut factory = layer_factory(&scene, sim.snapshots, sim.pool_every_s, seed)
                .map_err(|e| e.to_string())?;
            let mut rig = factory.make(freq_hz).map_err(|e| e.to_string())?;
            for (kind, rep, a) in todo {
                if done.contains(&key(kind, r, rep, a)) {
                    continue;
                }
                let steps = if kind == "a_l" {
                    plan.a_l_trial(freq_hz, a)
                } else {
                    plan.a_c_trial(freq_hz, a)
                };
                let wall = Instant::now();
                let mut line = Line {
                    kind: kind.to_string(),
                    freq_hz,
                    accel_g: a,
                    rig: r,
                    rep,
                    positive: false,
                    early: false,
                    rig_time_s: 0.0,
                    wall_s: 0.0,
                    error: None,
                };
                match execute(&mut rig, &steps) {
                    Ok(ex) => {
                        let v = ex.verdict.ok_or("a trial without a verdict")?;
                        line.positive = v.positive;
                        line.early = v.early;
                        line.rig_time_s = ex.duration_s;
                    }
                    Err(e) => {
                        let _ = rig.drive_off();
                        line.error = Some(e.to_string());
                        seed += 1000;
                        factory = layer_factory(&scene, sim.snapshots, sim.pool_every_s, seed)
                            .map_err(|e| e.to_string())?;
                        rig = factory.make(freq_hz).map_err(|e| e.to_string())?;
                    }
                }
                line.wall_s = wall.elapsed().as_secs_f64();
                eprintln!(
                    "{kind} rig {r} rep {rep} Γ {a:.4}: {} ({:.1} s rig, {:.1} s wall){}",
                    if line.positive {
                        "positive"
                    } else {
                        "negative"
                    },
                    line.rig_time_s,
                    line.wall_s,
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

const BOOTSTRAP: usize = 200;

/// [`ml_fit`] on a coarser grid (for the bootstrap).
fn ml_fit_coarse(trials: &[Trial]) -> (f64, f64, f64) {
    fit_on_grid(trials, 0.0005, 20)
}

/// Maximum-likelihood (θ, w, λ) of `λ + (1 − 2λ) logistic((Γ − θ)/w)` on a grid.
fn ml_fit(trials: &[Trial]) -> (f64, f64, f64) {
    fit_on_grid(trials, 0.0002, 40)
}

fn fit_on_grid(trials: &[Trial], theta_step: f64, n_w: usize) -> (f64, f64, f64) {
    let lo = trials
        .iter()
        .map(|t| t.accel_g)
        .fold(f64::INFINITY, f64::min)
        - 0.02;
    let hi = trials
        .iter()
        .map(|t| t.accel_g)
        .fold(f64::NEG_INFINITY, f64::max)
        + 0.02;
    let mut best = (f64::NEG_INFINITY, 0.0, 0.0, 0.0);
    let n_theta = ((hi - lo) / theta_step) as usize;
    for i in 0..=n_theta {
        let theta = lo + i as f64 * theta_step;
        for j in 0..n_w {
            let w = 0.0002 * (100.0f64).powf(j as f64 / (n_w - 1) as f64); // 0.2–20 mg
            for lapse in [0.0, 0.01, 0.02, 0.05] {
                let ll: f64 = trials
                    .iter()
                    .map(|t| {
                        let p = p_positive(t.accel_g, theta, w, lapse).clamp(1e-12, 1.0 - 1e-12);
                        if t.positive { p.ln() } else { (1.0 - p).ln() }
                    })
                    .sum();
                if ll > best.0 {
                    best = (ll, theta, w, lapse);
                }
            }
        }
    }
    (best.1, best.2, best.3)
}

fn summary(lines: &[Line], plan_file: &Path) {
    let scan = load_scan(plan_file, &Limits::lab()).ok();
    let errors = lines.iter().filter(|l| l.error.is_some()).count();
    println!(
        "\n{} trials recorded, {errors} faulted (not counted)",
        lines.len()
    );
    for kind in ["a_l", "a_c"] {
        let ls: Vec<&Line> = lines
            .iter()
            .filter(|l| l.kind == kind && l.error.is_none())
            .collect();
        if ls.is_empty() {
            continue;
        }
        let mut gs: Vec<f64> = ls.iter().map(|l| l.accel_g).collect();
        gs.sort_by(f64::total_cmp);
        gs.dedup();
        println!("\n### {kind} at {} Hz: brute force\n", ls[0].freq_hz);
        println!("| Γ (g) | trials | positive | fraction | mean rig time (s) | mean wall (s) |");
        println!("|---|---|---|---|---|---|");
        for g in &gs {
            let at: Vec<&&Line> = ls.iter().filter(|l| l.accel_g == *g).collect();
            let k = at.iter().filter(|l| l.positive).count();
            let n = at.len();
            println!(
                "| {g:.3} | {n} | {k} | {:.2} | {:.1} | {:.1} |",
                k as f64 / n as f64,
                at.iter().map(|l| l.rig_time_s).sum::<f64>() / n as f64,
                at.iter().map(|l| l.wall_s).sum::<f64>() / n as f64
            );
        }
        let trials: Vec<Trial> = ls
            .iter()
            .map(|l| Trial {
                accel_g: l.accel_g,
                positive: l.positive,
            })
            .collect();
        let (theta, w, lapse) = ml_fit(&trials);
        // Trials of one rig share its quenched snapshots, so they are not independent: the
        // interval of θ comes from resampling whole rigs (percentile bootstrap).
        let rigs: Vec<usize> = {
            let mut r: Vec<usize> = ls.iter().map(|l| l.rig).collect();
            r.sort_unstable();
            r.dedup();
            r
        };
        let mut boot = Vec::new();
        let mut rng = StdRng::seed_from_u64(77);
        for _ in 0..BOOTSTRAP {
            let pick: Vec<usize> = (0..rigs.len())
                .map(|_| rigs[rng.random_range(0..rigs.len())])
                .collect();
            let resampled: Vec<Trial> = pick
                .iter()
                .flat_map(|r| ls.iter().filter(move |l| l.rig == *r))
                .map(|l| Trial {
                    accel_g: l.accel_g,
                    positive: l.positive,
                })
                .collect();
            boot.push(ml_fit_coarse(&resampled).0);
        }
        boot.sort_by(f64::total_cmp);
        let q = |p: f64| boot[((p * BOOTSTRAP as f64) as usize).min(BOOTSTRAP - 1)];
        println!(
            "\nrig bootstrap ({BOOTSTRAP} resamples of the {} rigs): θ 95 % [{:.4}, {:.4}] g",
            rigs.len(),
            q(0.025),
            q(0.975)
        );
        // The scan's own model and prior, given every brute-force trial.
        let range = match (&scan, kind) {
            (Some(s), "a_l") => s.a_l.range_g,
            (Some(s), _) => s.a_c.range_g,
            (None, _) => [0.6, 1.05],
        };
        let psi_cfg = PsiConfig {
            max_trials: usize::MAX,
            ..PsiConfig::over(range)
        };
        let post = PsiSearch::resume(psi_cfg, &trials).map(|p| p.estimate());
        println!(
            "\nmaximum likelihood: θ = {theta:.4} g, w = {:.2} mg, lapse {lapse}",
            w * 1e3
        );
        if let Ok(e) = post {
            println!(
                "Psi posterior from all {} trials: θ = {:.4} g, 95 % [{:.4}, {:.4}]",
                trials.len(),
                e.estimate,
                e.ci95[0],
                e.ci95[1]
            );
        }
        replay(kind, theta, w, lapse, range);
    }
}

type MakeSearch = Box<dyn Fn() -> Box<dyn ThresholdSearch>>;

/// A fresh Psi search over `range_g`, stopping at 0.01 g or `max_trials`.
fn psi(range_g: [f64; 2], max_trials: usize) -> MakeSearch {
    Box::new(move || {
        Box::new(
            PsiSearch::new(PsiConfig {
                max_trials,
                ..PsiConfig::over(range_g)
            })
            .expect("valid Psi settings"),
        )
    })
}

/// A fresh bisection over `range_g` with a majority of `repeats` at each midpoint.
fn bisection(range_g: [f64; 2], repeats: usize) -> MakeSearch {
    Box::new(move || {
        Box::new(
            Bisection::new(BisectionConfig {
                range_g,
                repeats,
                width_g: 0.01,
            })
            .expect("valid bisection settings"),
        )
    })
}

/// Psi and bisection-with-repeats against the fitted curve: trials, coverage, error.
fn replay(kind: &str, theta: f64, w: f64, lapse: f64, range: [f64; 2]) {
    const RUNS: u64 = 200;
    println!(
        "\nreplay on the fitted curve, θ jittered ±0.01 g ({RUNS} seeded runs each; prior range / bracket [{}, {}] g, stop at 0.01 g):\n",
        range[0], range[1]
    );
    println!(
        "| {kind} method | mean trials | converged | 95 % interval coverage | mean abs error (g) | p95 abs error (g) | runs within 0.01 g |"
    );
    println!("|---|---|---|---|---|---|---|");
    // What a first-guess ramp buys: the prior range narrowed to guess ± 0.06 g (the scan's
    // `first_guess.half_width_g`), with the guess 0.02 g off.
    let narrow = [theta + 0.02 - 0.06, theta + 0.02 + 0.06];
    let mut methods: Vec<(String, MakeSearch)> = vec![
        ("Psi, cap 40 trials".into(), psi(range, 40)),
        // The cap of the shipped scan files: the cost of reaching 0.01 g.
        (
            "Psi, cap 100 trials (examples/hysteresis.toml)".into(),
            psi(range, 100),
        ),
        (
            format!(
                "Psi, prior [{:.3}, {:.3}] (first guess θ + 0.02 ± 0.06)",
                narrow[0], narrow[1]
            ),
            psi(narrow, 40),
        ),
    ];
    for k in [1usize, 3, 5, 9, 15, 25, 35, 45, 55, 75] {
        methods.push((format!("bisection, majority of {k}"), bisection(range, k)));
    }
    for (name, make) in &methods {
        let (mut trials, mut covered, mut within, mut converged) = (0usize, 0usize, 0usize, 0usize);
        let mut errs = Vec::new();
        for seed in 0..RUNS {
            // θ jittered by ±0.01 g per run (the same draws for every method), so that no
            // method profits from where the fitted θ happens to sit on bisection's dyadic grid.
            let t = theta + StdRng::seed_from_u64(9000 + seed).random_range(-0.01..0.01);
            let mut o = Oracle::new(t, w, lapse, 5000 + seed);
            let mut s = make();
            let e = run_to_end(&mut s, |a| o.trial(a));
            trials += e.trials;
            converged += usize::from(e.converged);
            covered += usize::from(e.ci95[0] <= t && t <= e.ci95[1]);
            let err = (e.estimate - t).abs();
            within += usize::from(err <= 0.01);
            errs.push(err);
        }
        errs.sort_by(f64::total_cmp);
        let n = RUNS as f64;
        println!(
            "| {name} | {:.1} | {:.3} | {:.3} | {:.4} | {:.4} | {:.3} |",
            trials as f64 / n,
            converged as f64 / n,
            covered as f64 / n,
            errs.iter().sum::<f64>() / n,
            errs[(0.95 * n) as usize - 1],
            within as f64 / n
        );
    }
}

fn main() {
    // `cargo bench` passes `--bench`; any other argument is ignored.
    let file = workspace_path(&env_or("REF_FILE", "examples/hysteresis.toml"));
    let out = workspace_path(&env_or("REF_OUT", "target/threshold_reference.jsonl"));
    let freq_hz: f64 = env_num("REF_FREQ", 80.0);
    let grids = [
        ("a_l", grid(&env_or("REF_AL_GRID", "0.840:0.890:0.005"))),
        ("a_c", grid(&env_or("REF_AC_GRID", "0.940:0.985:0.005"))),
    ];
    let grids: Vec<_> = grids.into_iter().filter(|(_, g)| !g.is_empty()).collect();
    if std::env::var("REF_SUMMARY_ONLY").is_err() {
        let t = Instant::now();
        if let Err(e) = run_trials(&file, freq_hz, &grids, &out) {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
        eprintln!("trials done in {:.0} s wall", t.elapsed().as_secs_f64());
    }
    let lines: Vec<Line> = read_lines::<Line>(&out)
        .into_iter()
        .filter(|l| l.freq_hz == freq_hz)
        .collect();
    summary(&lines, &file);
}
