//! Progress bars for `shaker scan` and `shaker front` on a terminal (stderr only, so stdout
//! stays the table or the JSON): what runs now, trials done of the expected total, the last
//! outcome, elapsed time and ETA. Nothing is drawn when stderr is not a terminal.

use std::collections::HashMap;
use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use shaker_protocols::file::Method;
use shaker_protocols::scan::{ScanEvent, ScanPlan, TrialKind};
use shaker_protocols::steps::Step;

/// A bar on stderr if it is a terminal, else a hidden one (every call is then a no-op).
fn bar(len: u64, unit: &str) -> ProgressBar {
    let target = if std::io::stderr().is_terminal() {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    };
    let pb = ProgressBar::with_draw_target(Some(len), target);
    let template = format!(
        "[{{elapsed_precise}}] {{bar:28.cyan/blue}} {{pos}}/{{len}} {unit} · ETA {{eta}} · {{msg}}"
    );
    if let Ok(style) = ProgressStyle::with_template(&template) {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.enable_steady_tick(Duration::from_millis(500));
    pb
}

fn kind_name(kind: TrialKind) -> &'static str {
    match kind {
        TrialKind::ALTrial => "a_l",
        TrialKind::ACTrial => "a_c",
        TrialKind::UpRamp => "up-ramp",
        TrialKind::DownRamp => "down-ramp",
    }
}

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

#[derive(Default)]
struct State {
    /// Trials done per (frequency in mHz, threshold).
    done: HashMap<(u64, TrialKind), usize>,
    /// Searches known to be finished (their count is final).
    finished: HashMap<(u64, TrialKind), usize>,
    now: String,
    last: String,
}

/// The scan's bar, fed by the scan's events.
pub struct ScanProgress {
    pb: ProgressBar,
    state: Mutex<State>,
    searches: Vec<(u64, TrialKind)>,
    prior: HashMap<TrialKind, usize>,
    ramps: usize,
}

impl ScanProgress {
    pub fn new(plan: &ScanPlan) -> Self {
        let mut searches = Vec::new();
        for &f in &plan.frequencies_hz {
            let key = (f * 1000.0).round() as u64;
            searches.push((key, TrialKind::ALTrial));
            searches.push((key, TrialKind::ACTrial));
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
        let s = Self {
            pb: bar(0, "trials"),
            state: Mutex::new(State::default()),
            searches,
            prior,
            ramps,
        };
        s.pb.set_length(s.expected(&State::default()) as u64);
        s.pb.set_message("starting");
        s
    }

    /// Trials expected in all: finished searches as they ended, the others at least one more
    /// than they have, and at least what a finished search of their kind took on average.
    fn expected(&self, st: &State) -> usize {
        let mean = |kind: TrialKind| {
            let v: Vec<usize> = st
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
            .map(|k| match st.finished.get(k) {
                Some(&n) => n,
                None => {
                    let have = st.done.get(k).copied().unwrap_or(0);
                    (have + 1).max(mean(k.1))
                }
            })
            .sum();
        searches + self.ramps
    }

    pub fn event(&self, e: &ScanEvent<'_>) {
        let Ok(mut st) = self.state.lock() else {
            return;
        };
        match e {
            ScanEvent::StepStarted {
                freq_hz,
                kind,
                index,
                step,
                ..
            } => {
                if let Step::SetAccel { accel_g, .. } = step {
                    st.now = format!(
                        "{freq_hz} Hz {} trial {} at Γ = {accel_g:.3} g",
                        kind_name(*kind),
                        index + 1
                    );
                }
            }
            ScanEvent::TrialOutcome(t) => {
                let key = ((t.freq_hz * 1000.0).round() as u64, t.kind);
                *st.done.entry(key).or_default() += 1;
                let verdict = if t.positive { "positive" } else { "negative" };
                let truth = match t.truth_positive {
                    Some(p) if p != t.positive => " (truth disagrees)",
                    _ => "",
                };
                st.last = match t.accel_g {
                    Some(a) => format!(
                        "{} Hz {} {a:.3} g {verdict}{truth}",
                        t.freq_hz,
                        kind_name(t.kind)
                    ),
                    None => format!("{} Hz {} saw nothing", t.freq_hz, kind_name(t.kind)),
                };
                self.pb.inc(1);
            }
            ScanEvent::FrequencyDone(r) => {
                let f = (r.freq_hz * 1000.0).round() as u64;
                st.finished.insert((f, TrialKind::ALTrial), r.a_l.trials);
                st.finished.insert((f, TrialKind::ACTrial), r.a_c.trials);
                st.last = format!(
                    "{} Hz done: a_l {:.3} g, a_c {:.3} g",
                    r.freq_hz, r.a_l.estimate, r.a_c.estimate
                );
            }
            _ => return,
        }
        let len = self.expected(&st).max(self.pb.position() as usize);
        self.pb.set_length(len as u64);
        self.pb
            .set_message(format!("now: {} · last: {}", st.now, st.last));
    }

    /// Removes the bar (before the table is printed).
    pub fn finish(&self) {
        self.pb.finish_and_clear();
    }
}

/// The front-velocity protocol's bar: points done of the file's points.
pub struct PointProgress {
    pb: ProgressBar,
}

impl PointProgress {
    pub fn new(points: usize) -> Self {
        let pb = bar(points as u64, "points");
        pb.set_message("starting");
        Self { pb }
    }

    /// The point now being measured.
    pub fn now(&self, what: &str, last: &str) {
        self.pb.set_message(format!("now: {what} · last: {last}"));
    }

    pub fn inc(&self) {
        self.pb.inc(1);
    }

    pub fn finish(&self) {
        self.pb.finish_and_clear();
    }
}
