//! How far a scan is: trials done of the trials expected, fed by the scan's events. The
//! daemon's scan job ([`super::scan`]) publishes it to `status` and `watch`; the command line's
//! progress bar (`crate::cli::progress`) draws it.
//!
//! Expected in all: a finished search as it ended; an unfinished one at least one more trial
//! than it has, at least what a finished search of its kind took on average (before any has
//! finished: the prior below), and never more than the search's cap (`max_trials`); plus two
//! first-guess ramps per frequency when the file asks for them.

use std::collections::HashMap;

use shaker_protocols::file::Method;
use shaker_protocols::scan::{FrequencyResult, ScanPlan, TrialKind, TrialRecord};

/// Trials a threshold search is expected to take before it has run: a Ψ search to a 0.01 g
/// interval took 18–30 trials on the simulated rig (docs/physics.md), so 25, capped by the
/// file's `max_trials`; a bisection `repeats` per halving of the range down to the width.
fn prior_trials(plan: &ScanPlan, range_g: [f64; 2]) -> usize {
    let s = &plan.search;
    let n = match s.method {
        Method::Psi => 25,
        Method::Bisection => {
            let halvings = ((range_g[1] - range_g[0]) / s.ci95_width_g)
                .log2()
                .ceil()
                .max(1.0);
            s.repeats * halvings as usize
        }
    };
    n.min(s.max_trials).max(1)
}

/// The name of a trial kind for people: `a_l`, `a_c`, `up-ramp`, `down-ramp`.
pub fn kind_name(kind: TrialKind) -> &'static str {
    match kind {
        TrialKind::ALTrial => "a_l",
        TrialKind::ACTrial => "a_c",
        TrialKind::UpRamp => "up-ramp",
        TrialKind::DownRamp => "down-ramp",
    }
}

/// A search: its frequency in mHz and its threshold.
type Search = (u64, TrialKind);

fn search_of(freq_hz: f64, kind: TrialKind) -> Search {
    ((freq_hz * 1000.0).round() as u64, kind)
}

/// Trials done and expected of one scan.
#[derive(Debug, Clone)]
pub struct ExpectedTrials {
    searches: Vec<Search>,
    prior: HashMap<TrialKind, usize>,
    cap: usize,
    ramps: usize,
    /// Trials done per search (ramps included, under their own kinds).
    done: HashMap<Search, usize>,
    /// Searches known to be finished (their count is final).
    finished: HashMap<Search, usize>,
    /// Wall-clock seconds of the finished trials that recorded it.
    wall_s: Vec<f64>,
    total_done: usize,
}

impl ExpectedTrials {
    pub fn new(plan: &ScanPlan) -> Self {
        let mut searches = Vec::new();
        for &f in &plan.frequencies_hz {
            searches.push(search_of(f, TrialKind::ALTrial));
            searches.push(search_of(f, TrialKind::ACTrial));
        }
        let prior = HashMap::from([
            (TrialKind::ALTrial, prior_trials(plan, plan.a_l.range_g)),
            (TrialKind::ACTrial, prior_trials(plan, plan.a_c.range_g)),
        ]);
        let ramps = if plan.first_guess.is_some() {
            2 * plan.frequencies_hz.len()
        } else {
            0
        };
        Self {
            searches,
            prior,
            cap: plan.search.max_trials.max(1),
            ramps,
            done: HashMap::new(),
            finished: HashMap::new(),
            wall_s: Vec::new(),
            total_done: 0,
        }
    }

    /// A trial finished (or was found in the journal).
    pub fn trial_done(&mut self, t: &TrialRecord) {
        *self.done.entry(search_of(t.freq_hz, t.kind)).or_default() += 1;
        self.total_done += 1;
        if let Some(w) = t.wall_s.filter(|w| w.is_finite() && *w >= 0.0) {
            self.wall_s.push(w);
        }
    }

    /// A frequency is done: its two searches' counts are final.
    pub fn frequency_done(&mut self, r: &FrequencyResult) {
        self.finished
            .insert(search_of(r.freq_hz, TrialKind::ALTrial), r.a_l.trials);
        self.finished
            .insert(search_of(r.freq_hz, TrialKind::ACTrial), r.a_c.trials);
    }

    /// Trials finished so far.
    pub fn done(&self) -> usize {
        self.total_done
    }

    /// Trials expected in all (never fewer than are done).
    pub fn total(&self) -> usize {
        let mean = |kind: TrialKind| {
            let v: Vec<usize> = self
                .finished
                .iter()
                .filter(|(k, _)| k.1 == kind)
                .map(|(_, &n)| n)
                .collect();
            if v.is_empty() {
                self.prior[&kind]
            } else {
                v.iter().sum::<usize>().div_ceil(v.len())
            }
        };
        let searches: usize = self
            .searches
            .iter()
            .map(|k| match self.finished.get(k) {
                Some(&n) => n,
                None => {
                    let have = self.done.get(k).copied().unwrap_or(0);
                    (have + 1).max(mean(k.1)).min(self.cap).max(have)
                }
            })
            .sum();
        (searches + self.ramps).max(self.total_done)
    }

    /// Mean wall-clock time of a finished trial, s (none before one has finished).
    pub fn mean_trial_s(&self) -> Option<f64> {
        (!self.wall_s.is_empty())
            .then(|| self.wall_s.iter().sum::<f64>() / self.wall_s.len() as f64)
    }

    /// Time left for the trials expected at the mean pace so far, s.
    pub fn eta_s(&self) -> Option<f64> {
        let left = self.total().saturating_sub(self.total_done);
        self.mean_trial_s().map(|m| m * left as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shaker_protocols::file::parse_scan;

    const SCAN: &str = r#"
name = "t"
frequencies_hz = [40, 80]
[a_l]
range_g = [0.70, 1.05]
perturb = { x_cm = 0.0, y_cm = 0.0, speed_m_per_s = 0.5 }
[a_c]
range_g = [0.80, 1.05]
[search]
method = "psi"
ci95_width_g = 0.05
max_trials = 3
"#;

    fn rec(freq_hz: f64, kind: TrialKind, wall_s: f64) -> TrialRecord {
        TrialRecord {
            freq_hz,
            kind,
            index: 0,
            accel_g: Some(0.9),
            positive: true,
            early: false,
            rig_time_s: 1.0,
            wall_s: Some(wall_s),
            cpu_s: None,
            truth_positive: None,
            trace: None,
        }
    }

    #[test]
    fn the_total_is_capped_by_the_searches_and_the_eta_follows_the_trial_times() {
        let plan = ScanPlan::from_file(&parse_scan(SCAN, std::path::Path::new("t.toml")).unwrap())
            .unwrap();
        let mut e = ExpectedTrials::new(&plan);
        // Four searches, each capped at 3 trials (the Ψ prior of 25 is over the cap).
        assert_eq!((e.done(), e.total()), (0, 12));
        assert_eq!(e.eta_s(), None);
        e.trial_done(&rec(80.0, TrialKind::ACTrial, 2.0));
        e.trial_done(&rec(80.0, TrialKind::ACTrial, 4.0));
        assert_eq!(e.mean_trial_s(), Some(3.0));
        assert_eq!(e.eta_s(), Some(30.0));
        e.trial_done(&rec(80.0, TrialKind::ACTrial, 3.0));
        // At its cap the search expects no more.
        assert_eq!(e.total(), 12);
    }
}
