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

use rand::{RngExt, SeedableRng, rngs::StdRng};
use shaker_protocols::search::oracle::Oracle;
use shaker_protocols::search::{
    Bisection, BisectionConfig, EntropyOf, PsiConfig, PsiSearch, ThresholdSearch, run_to_end,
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

fn main() {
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
}
