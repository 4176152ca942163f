//! Progress bars for `shaker scan` and `shaker front` on a terminal (stderr only, so stdout
//! stays the table or the JSON): what runs now, trials done of the expected total, the last
//! outcome, elapsed time and ETA. Nothing is drawn when stderr is not a terminal.

use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use shaker_protocols::scan::{ScanEvent, ScanPlan};
use shaker_protocols::steps::Step;

use crate::jobs::scan_progress::{ExpectedTrials, kind_name};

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

#[derive(Default)]
struct State {
    now: String,
    last: String,
}

/// The scan's bar, fed by the scan's events; the expected total is the daemon's
/// ([`ExpectedTrials`]).
pub struct ScanProgress {
    pb: ProgressBar,
    state: Mutex<(State, ExpectedTrials)>,
}

impl ScanProgress {
    pub fn new(plan: &ScanPlan) -> Self {
        let expected = ExpectedTrials::new(plan);
        let pb = bar(expected.total() as u64, "trials");
        pb.set_message("starting");
        Self {
            pb,
            state: Mutex::new((State::default(), expected)),
        }
    }

    pub fn event(&self, e: &ScanEvent<'_>) {
        let Ok(mut guard) = self.state.lock() else {
            return;
        };
        let (st, expected) = &mut *guard;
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
                expected.trial_done(t);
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
                expected.frequency_done(r);
                st.last = format!(
                    "{} Hz done: a_l {:.3} g, a_c {:.3} g",
                    r.freq_hz, r.a_l.estimate, r.a_c.estimate
                );
            }
            _ => return,
        }
        let len = expected.total().max(self.pb.position() as usize);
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
