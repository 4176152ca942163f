//! Trials vs accuracy: the Psi search against bisection with repeats, on a synthetic
//! psychometric oracle whose threshold is known exactly.
//!
//!     cargo bench -p shaker-protocols --bench threshold_search
//!
//! For each oracle (logistic width w, lapse 1 %), `RUNS` seeded runs, each with its own
//! threshold drawn uniformly in [0.85, 0.95] g, prior range / bracket [0.80, 1.00] g. Prints a
//! markdown table: mean trials, coverage of the reported 95 % interval (fraction of runs whose
//! interval holds the truth), mean and 95th-percentile |error|, and the fraction of runs with
//! |error| ≤ 0.01 g.
//!
//! Second table: the Psi search in rounds of k trials from one posterior (k = 1 is the
//! sequential search) on the replay oracle, i.e. the psychometric curves measured on the
//! simulator by `cargo bench -p shaker-daemon --bench threshold_reference` (a_l: θ = 0.870 g,
//! w = 9.85 mg, λ = 0.02; a_c: θ = 0.9618 g, w = 3.02 mg, λ = 0), θ jittered by ±0.01 g per run,
//! prior [0.60, 1.05] g, stop at a 0.01 g interval or at the cap: mean trials and rounds, the
//! fraction of runs that reached 0.01 g, and the coverage. `THRESHOLD_SEARCH_PART=rounds` runs
//! only this table, `THRESHOLD_SEARCH_RUNS` [200] sets its runs per row and `THRESHOLD_SEARCH_K`
//! [1,2,8,32] its k values.

use rand::{RngExt, SeedableRng, rngs::StdRng};
use shaker_protocols::search::oracle::Oracle;
use shaker_protocols::search::{
    Bisection, BisectionConfig, EntropyOf, PsiConfig, PsiSearch, ThresholdSearch,
    run_rounds_to_end, run_to_end,
};

const RUNS: u64 = 200;

struct Row {
    method: String,
    trials: f64,
    coverage: f64,
    mean_err: f64,
    p95_err: f64,
    within_10mg: f64,
}

fn evaluate(method: &str, width_g: f64, make: &dyn Fn() -> Box<dyn ThresholdSearch>) -> Row {
    let mut trials = 0usize;
    let mut covered = 0usize;
    let mut within = 0usize;
    let mut errs = Vec::new();
    for seed in 0..RUNS {
        let mut r = StdRng::seed_from_u64(1000 + seed);
        let theta = r.random_range(0.85..0.95);
        let mut o = Oracle::new(theta, width_g, 0.01, seed);
        let mut s = make();
        let e = run_to_end(&mut s, |a| o.trial(a));
        trials += e.trials;
        if e.ci95[0] <= theta && theta <= e.ci95[1] {
            covered += 1;
        }
        let err = (e.estimate - theta).abs();
        if err <= 0.01 {
            within += 1;
        }
        errs.push(err);
    }
    errs.sort_by(f64::total_cmp);
    let n = RUNS as f64;
    Row {
        method: method.to_string(),
        trials: trials as f64 / n,
        coverage: covered as f64 / n,
        mean_err: errs.iter().sum::<f64>() / n,
        p95_err: errs[(0.95 * n) as usize - 1],
        within_10mg: within as f64 / n,
    }
}

/// Psi in rounds of `k` on a replay oracle (θ0 ± 0.01 g, width, lapse), `runs` seeded runs.
fn rounds_row(name: &str, theta0: f64, width_g: f64, lapse: f64, k: usize, cap: usize, runs: u64) {
    let (mut trials, mut rounds, mut reached, mut covered, mut err) = (0, 0, 0, 0, 0.0);
    for seed in 0..runs {
        let mut r = StdRng::seed_from_u64(5000 + seed);
        let theta = theta0 + r.random_range(-0.01..0.01);
        let mut o = Oracle::new(theta, width_g, lapse, 7000 + seed);
        let mut s = PsiSearch::new(PsiConfig {
            max_trials: cap,
            ..PsiConfig::over([0.60, 1.05])
        })
        .unwrap();
        let (e, n_rounds) = run_rounds_to_end(&mut s, k, |a| o.trial(a));
        trials += e.trials;
        rounds += n_rounds;
        reached += usize::from(e.converged);
        covered += usize::from(e.ci95[0] <= theta && theta <= e.ci95[1]);
        err += (e.estimate - theta).abs();
    }
    let n = runs as f64;
    println!(
        "| {name} | {k} | {cap} | {:.1} | {:.1} | {:.3} | {:.3} | {:.4} |",
        trials as f64 / n,
        rounds as f64 / n,
        reached as f64 / n,
        covered as f64 / n,
        err / n
    );
}

fn rounds_table() {
    let runs: u64 = std::env::var("THRESHOLD_SEARCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(RUNS);
    let ks: Vec<usize> = std::env::var("THRESHOLD_SEARCH_K")
        .ok()
        .map(|v| v.split(',').filter_map(|k| k.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![1, 2, 8, 32]);
    println!(
        "| replay oracle | trials per round k | trial cap | mean trials | mean rounds | reached 0.01 g | 95 % interval coverage | mean abs error (g) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (name, theta, w, lapse) in [
        ("a_l (w = 9.85 mg)", 0.8700, 0.00985, 0.02),
        ("a_c (w = 3.02 mg)", 0.9618, 0.00302, 0.0),
    ] {
        for &k in &ks {
            for cap in [100usize, 400] {
                rounds_row(name, theta, w, lapse, k, cap, runs);
            }
        }
    }
}

fn main() {
    if std::env::var("THRESHOLD_SEARCH_PART").as_deref() == Ok("rounds") {
        rounds_table();
        return;
    }
    let range = [0.80, 1.00];
    println!(
        "| oracle width w (g) | method | mean trials | 95 % interval coverage | mean abs error (g) | p95 abs error (g) | runs with abs error ≤ 0.01 g |"
    );
    println!("|---|---|---|---|---|---|---|");
    for width in [0.0005, 0.002, 0.005] {
        let mut rows = vec![
            evaluate("Psi (θ-marginal entropy)", width, &|| {
                Box::new(PsiSearch::new(PsiConfig::over(range)).unwrap())
            }),
            evaluate("Psi (joint entropy, QUEST+)", width, &|| {
                Box::new(
                    PsiSearch::new(PsiConfig {
                        entropy_of: EntropyOf::Joint,
                        ..PsiConfig::over(range)
                    })
                    .unwrap(),
                )
            }),
        ];
        for k in [1usize, 3, 5, 7, 9, 11, 15] {
            rows.push(evaluate(
                &format!("bisection, majority of {k}"),
                width,
                &|| {
                    Box::new(
                        Bisection::new(BisectionConfig {
                            range_g: range,
                            repeats: k,
                            width_g: 0.01,
                        })
                        .unwrap(),
                    )
                },
            ));
        }
        for r in rows {
            println!(
                "| {width} | {} | {:.1} | {:.3} | {:.4} | {:.4} | {:.3} |",
                r.method, r.trials, r.coverage, r.mean_err, r.p95_err, r.within_10mg
            );
        }
    }
    println!();
    rounds_table();
}
