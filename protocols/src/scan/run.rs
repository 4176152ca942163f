//! Running a scan: the searches of every frequency on worker threads, each trial journaled.
//!
//! [`run_scan`] checks every step of every trial against the rig's limits before anything
//! moves, then for each frequency runs the a_c and the a_l search (each after its optional
//! ramp first guess), on `workers` threads (one rig per frequency, or per search with
//! [`ScanOptions::rig_per_threshold`], made by a [`RigFactory`]; highest frequency first). An
//! observer ([`ScanObserver`]) sees every step start, every trial outcome and every result,
//! and is asked at a safe point before each trial whether to go on (the daemon pauses there: a
//! quench or a perturbation is never replayed). Finished trials handed back in
//! [`ScanOptions::finished`] are not run again: the searches are rebuilt from them.
//!
//! A search runs in rounds of `search.trials_per_round` trials placed from one posterior
//! ([`ThresholdSearch::next_round_g`](crate::search::ThresholdSearch::next_round_g)); a
//! round's trials run at once, each on a rig of its own ([`RigFactory::make_slot`]), or, with
//! [`run_scan_on`], wherever a [`TrialExecutor`] runs them (a Slurm cluster).
//!
//! With a `[crystal]` table, [`run_scan`] then measures the crystal's freezing and evaporation
//! points at every frequency ([`crate::crystal::points::crystal_points`]), each frequency on a
//! rig of its own ([`CRYSTAL_SLOT`]), on the same worker threads; they are not journaled (a
//! resumed scan measures them again). A cluster executor runs trials only, so [`run_scan_on`]
//! refuses a plan that asks for them.
//!
//! This file schedules the units of work (each frequency, or each threshold of each frequency)
//! on the worker threads and gathers their results; `threshold.rs` drives one search,
//! [`super::local`] and [`super::remote`] run its trials.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use super::lane::LaneMaker;
use super::local::{LocalLanes, RigFactory};
use super::observer::SafePoint;
use super::observer::{ScanEvent, ScanObserver};
use super::plan::PlanError;
use super::plan::{ScanPlan, TrialKind};
use super::remote::{RemoteLanes, TrialExecutor};
use super::report::{ScanResult, transition_frequency};
use super::threshold::{UnitResult, Worker, frequency_result};
use super::trial::{ScanError, TrialRecord, first_error};
use crate::crystal::points::{CrystalPoint, CrystalPointSettings, crystal_points};

/// The factory slot of the rig that measures a frequency's crystal points (a seed of its own,
/// apart from the searches' slots).
pub const CRYSTAL_SLOT: usize = 1 << 20;

/// Options of [`run_scan`].
#[derive(Debug, Clone, Default)]
pub struct ScanOptions {
    /// Worker threads; 0 or 1 = sequential. Frequencies run in parallel (and, with
    /// `rig_per_threshold`, the two searches of a frequency too).
    pub workers: usize,
    /// Each threshold search of a frequency on a rig of its own, so that a frequency's a_c and
    /// a_l searches can run in parallel (the simulator: `shaker scan --backend sim`). Off: one
    /// rig per frequency, a_c then a_l on it (one physical rig; the daemon's record stays one
    /// continuous run per frequency). The result for a given setting does not depend on
    /// `workers`.
    pub rig_per_threshold: bool,
    /// Trials already finished (from a journal): not run again.
    pub finished: Vec<TrialRecord>,
}

/// Runs a scan on rigs made here: checks all steps against `factory.limits()` first (refusing
/// with the step named), then measures a_l and a_c at every frequency.
pub fn run_scan<F: RigFactory, O: ScanObserver + ?Sized>(
    plan: &ScanPlan,
    factory: &F,
    observer: &O,
    options: &ScanOptions,
) -> Result<ScanResult, ScanError> {
    plan.check(&factory.limits()).map_err(ScanError::Refused)?;
    let stop = AtomicBool::new(false);
    let lanes = LocalLanes {
        plan,
        factory,
        observer,
        stop: &stop,
    };
    let mut result = run_units(plan, &lanes, observer, options, &stop)?;
    if let Some(c) = &plan.crystal {
        let points = run_crystal_points(plan, c, factory, observer, options, &stop)?;
        // The results are in ascending frequency, the points in the plan's order.
        for (&f, p) in plan.frequencies_hz.iter().zip(points) {
            if let Some(r) = result.results.iter_mut().find(|r| r.freq_hz == f) {
                r.crystal_points = p;
            }
        }
    }
    observer.event(&ScanEvent::Result(&result));
    Ok(result)
}

/// The crystal points of every frequency (in the plan's order), one rig per frequency.
fn run_crystal_points<F: RigFactory, O: ScanObserver + ?Sized>(
    plan: &ScanPlan,
    settings: &CrystalPointSettings,
    factory: &F,
    observer: &O,
    options: &ScanOptions,
    stop: &AtomicBool,
) -> Result<Vec<Vec<CrystalPoint>>, ScanError> {
    let n = plan.frequencies_hz.len();
    let next = AtomicUsize::new(0);
    type Slot = Option<Result<Vec<CrystalPoint>, ScanError>>;
    let slots: Mutex<Vec<Slot>> = Mutex::new((0..n).map(|_| None).collect());
    let work = || {
        loop {
            let i = next.fetch_add(1, Ordering::SeqCst);
            if i >= n || stop.load(Ordering::SeqCst) {
                break;
            }
            let f = plan.frequencies_hz[i];
            let r = if observer.safe_point() == SafePoint::Stop {
                Err(ScanError::Stopped)
            } else {
                factory
                    .make_slot(f, CRYSTAL_SLOT)
                    .and_then(|mut rig| crystal_points(&mut rig, f, settings))
                    .map_err(|error| ScanError::Rig { freq_hz: f, error })
            };
            if r.is_err() {
                stop.store(true, Ordering::SeqCst);
            }
            if let Ok(mut s) = slots.lock() {
                s[i] = Some(r);
            }
        }
    };
    let workers = options.workers.clamp(1, n.max(1));
    if workers == 1 {
        work();
    } else {
        std::thread::scope(|s| {
            for _ in 0..workers {
                s.spawn(work);
            }
        });
    }
    let mut out = Vec::with_capacity(n);
    let mut errors = Vec::new();
    for slot in slots.into_inner().unwrap_or_default() {
        match slot {
            Some(Ok(p)) => out.push(p),
            Some(Err(e)) => errors.push(e),
            None => errors.push(ScanError::Stopped),
        }
    }
    match first_error(errors) {
        Some(e) => Err(e),
        None => Ok(out),
    }
}

/// Runs a scan whose trials `executor` runs (a cluster): the same searches, rounds and journal
/// as [`run_scan`]; each round's trials go to the executor at once.
pub fn run_scan_on<E: TrialExecutor + ?Sized, O: ScanObserver + ?Sized>(
    plan: &ScanPlan,
    executor: &E,
    observer: &O,
    options: &ScanOptions,
) -> Result<ScanResult, ScanError> {
    plan.check(&executor.limits()).map_err(ScanError::Refused)?;
    if plan.crystal.is_some() {
        return Err(ScanError::Refused(PlanError {
            field: Some("crystal".into()),
            message: "the crystal's points run on rigs made here (`shaker scan` without a \
                      cluster executor); a trial executor runs search trials only"
                .into(),
        }));
    }
    let stop = AtomicBool::new(false);
    let lanes = RemoteLanes {
        plan,
        executor,
        observer,
        stop: &stop,
    };
    let result = run_units(plan, &&lanes, observer, options, &stop)?;
    observer.event(&ScanEvent::Result(&result));
    Ok(result)
}

fn run_units<M: LaneMaker, O: ScanObserver + ?Sized>(
    plan: &ScanPlan,
    lanes: &M,
    observer: &O,
    options: &ScanOptions,
    stop: &AtomicBool,
) -> Result<ScanResult, ScanError> {
    let worker = Worker {
        plan,
        finished: &options.finished,
    };
    let n = plan.frequencies_hz.len();
    // Units of work, each on a lane (rigs) of its own: each frequency, or each threshold of
    // each frequency; the costliest first, so that the last units to start are cheap ones and
    // the workers finish together: every a_l search (the most trials, each a minute's
    // window) before any a_c search, and within each the highest frequency first (thresholds
    // nearest 1 g). The order does not change any result: a unit's rigs depend only on the
    // frequency.
    const A_C: &[TrialKind] = &[TrialKind::ACTrial];
    const A_L: &[TrialKind] = &[TrialKind::ALTrial];
    const BOTH: &[TrialKind] = &[TrialKind::ACTrial, TrialKind::ALTrial];
    let mut units: Vec<(usize, &[TrialKind])> = if options.rig_per_threshold {
        (0..n).flat_map(|i| [(i, A_L), (i, A_C)]).collect()
    } else {
        (0..n).map(|i| (i, BOTH)).collect()
    };
    let not_a_l = |u: &(usize, &[TrialKind])| u.1 != A_L;
    units.sort_by(|a, b| {
        not_a_l(a)
            .cmp(&not_a_l(b))
            .then(plan.frequencies_hz[b.0].total_cmp(&plan.frequencies_hz[a.0]))
    });
    let next = AtomicUsize::new(0);
    type Slot = Option<Result<UnitResult, ScanError>>;
    let slots: Mutex<Vec<[Slot; 2]>> = Mutex::new((0..n).map(|_| [None, None]).collect());
    let work = || {
        loop {
            let u = next.fetch_add(1, Ordering::SeqCst);
            if u >= units.len() || stop.load(Ordering::SeqCst) {
                break;
            }
            let (i, kinds) = units[u];
            let mut lane = lanes.lane();
            for &kind in kinds {
                let r = worker.unit(&mut lane, plan.frequencies_hz[i], kind);
                let failed = r.is_err();
                if failed {
                    stop.store(true, Ordering::SeqCst);
                }
                if let Ok(mut s) = slots.lock() {
                    let k = usize::from(kind == TrialKind::ALTrial);
                    s[i][k] = Some(r);
                    if let [Some(Ok(c)), Some(Ok(l))] = &s[i] {
                        let fr = frequency_result(plan.frequencies_hz[i], c, l);
                        observer.event(&ScanEvent::FrequencyDone(&fr));
                    }
                }
                if failed {
                    break;
                }
            }
        }
    };
    let workers = options.workers.clamp(1, units.len());
    if workers == 1 {
        work();
    } else {
        std::thread::scope(|s| {
            for _ in 0..workers {
                s.spawn(work);
            }
        });
    }
    let slots = slots.into_inner().unwrap_or_default();
    let mut results = Vec::with_capacity(n);
    let mut errors = Vec::new();
    for (i, pair) in slots.into_iter().enumerate() {
        let mut done = Vec::with_capacity(2);
        for r in pair.into_iter().flatten() {
            match r {
                Ok(u) => done.push(u),
                // A real fault outranks the "stopped" of the workers it stopped.
                Err(e) => errors.push(e),
            }
        }
        if let [c, l] = &done[..] {
            results.push(frequency_result(plan.frequencies_hz[i], c, l));
        }
    }
    if let Some(e) = first_error(errors) {
        return Err(e);
    }
    if results.len() < n {
        return Err(ScanError::Stopped);
    }
    results.sort_by(|a, b| a.freq_hz.total_cmp(&b.freq_hz));
    Ok(ScanResult {
        name: plan.name.clone(),
        f_t_hz: transition_frequency(&results),
        results,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::file::parse_scan;
    use crate::rig::RigError;
    use crate::rig::synthetic::PsychometricRig;
    use crate::scan::observer::{Quiet, SafePoint};
    use crate::scan::remote::RoundHooks;
    use crate::scan::report::{ScanJson, phase_diagram_svg, to_csv};
    use crate::scan::trial::{TrialSpec, run_trial_steps};
    use crate::steps::Limits;
    use std::path::Path;

    const SCAN: &str = r#"
name = "synthetic"
frequencies_hz = [40, 80, 120, 140]

[a_l]
range_g = [0.70, 1.05]
perturb = { x_cm = 0.0, y_cm = 0.0, speed_m_per_s = 0.5 }

[a_c]
range_g = [0.80, 1.05]
"#;

    struct Synthetic;
    impl RigFactory for Synthetic {
        type Rig = PsychometricRig;
        fn limits(&self) -> Limits {
            Limits::lab()
        }
        fn make(&self, freq_hz: f64) -> Result<PsychometricRig, RigError> {
            Ok(PsychometricRig::paper_like(freq_hz as u64))
        }
        fn rigs_per_search(&self) -> usize {
            usize::MAX
        }
        fn make_slot(&self, freq_hz: f64, slot: usize) -> Result<PsychometricRig, RigError> {
            Ok(PsychometricRig::paper_like(
                freq_hz as u64 + 1000 * slot as u64,
            ))
        }
    }

    /// Runs every trial on a fresh rig seeded by the trial alone, as a cluster job does.
    struct FreshRigPerTrial {
        rounds: AtomicUsize,
    }
    impl TrialExecutor for FreshRigPerTrial {
        fn limits(&self) -> Limits {
            Limits::lab()
        }
        fn run_round(
            &self,
            plan: &ScanPlan,
            trials: &[TrialSpec],
            hooks: &RoundHooks<'_>,
        ) -> Result<Vec<TrialRecord>, ScanError> {
            self.rounds.fetch_add(1, Ordering::SeqCst);
            let mut out = Vec::new();
            for t in trials {
                if !(hooks.go_on)() {
                    return Err(ScanError::Stopped);
                }
                let seed = t.freq_hz as u64 * 7919 + t.index as u64 * 2 + t.kind as u64;
                let mut rig = PsychometricRig::paper_like(seed);
                let rec = run_trial_steps(&mut rig, plan, t, &mut |_, _| {})?;
                (hooks.finished)(&rec);
                out.push(rec);
            }
            Ok(out)
        }
    }

    fn batched_plan(k: usize) -> ScanPlan {
        let mut p = plan();
        p.search.trials_per_round = k;
        p.search.max_trials = 200;
        p
    }

    #[test]
    fn a_batched_scan_finds_the_thresholds_in_rounds_whatever_the_workers() {
        let run = |workers| {
            let opts = ScanOptions {
                workers,
                rig_per_threshold: true,
                ..Default::default()
            };
            run_scan(&batched_plan(8), &Synthetic, &Quiet, &opts).unwrap()
        };
        let r = run(1);
        assert_eq!(r, run(3));
        for x in &r.results {
            let a_l = (0.88 + 0.0015 * (x.freq_hz - 80.0)).min(0.94);
            assert!((x.a_l.estimate - a_l).abs() < 0.01, "{x:?}");
            assert!((x.a_c.estimate - 0.94).abs() < 0.01, "{x:?}");
            // Whole rounds of 8 (the cap of 200 is never reached).
            assert!(x.a_l.converged && x.a_l.trials % 8 == 0, "{x:?}");
        }
    }

    #[test]
    fn an_executor_runs_the_rounds_and_the_journal_resumes_a_stopped_batched_scan() {
        let exec = FreshRigPerTrial {
            rounds: AtomicUsize::new(0),
        };
        let plan = batched_plan(4);
        let full = run_scan_on(&plan, &exec, &Quiet, &ScanOptions::default()).unwrap();
        let trials: usize = full
            .results
            .iter()
            .map(|x| x.a_l.trials + x.a_c.trials)
            .sum();
        assert_eq!(exec.rounds.load(Ordering::SeqCst) * 4, trials);

        // Stop after 6 trials (in the middle of the second round), journal through JSON.
        let stopper = Recorder {
            stop_after: Some(6),
            ..Default::default()
        };
        let e = run_scan_on(&plan, &exec, &stopper, &ScanOptions::default()).unwrap_err();
        assert!(matches!(e, ScanError::Stopped), "{e}");
        let done: Vec<TrialRecord> = stopper
            .trials
            .lock()
            .unwrap()
            .iter()
            .map(|t| serde_json::from_str(&serde_json::to_string(t).unwrap()).unwrap())
            .collect();
        assert_eq!(done.len(), 6);
        let rest = Recorder::default();
        let opts = ScanOptions {
            finished: done.clone(),
            ..Default::default()
        };
        let resumed = run_scan_on(&plan, &exec, &rest, &opts).unwrap();
        // Each trial is a pure function of its spec here, so the resumed scan is the
        // uninterrupted one, and none of the journaled trials ran again.
        assert_eq!(resumed, full);
        let new = rest.trials.lock().unwrap();
        assert_eq!(done.len() + new.len(), trials);
        assert!(new.iter().all(|t| {
            !done
                .iter()
                .any(|d| (d.freq_hz, d.kind, d.index) == (t.freq_hz, t.kind, t.index))
        }));
    }

    #[derive(Default)]
    struct Recorder {
        trials: Mutex<Vec<TrialRecord>>,
        steps: AtomicUsize,
        /// Stop at the safe point after this many trials.
        stop_after: Option<usize>,
    }
    impl ScanObserver for Recorder {
        fn event(&self, e: &ScanEvent<'_>) {
            match e {
                ScanEvent::TrialOutcome(t) => self.trials.lock().unwrap().push((*t).clone()),
                ScanEvent::StepStarted { .. } => {
                    self.steps.fetch_add(1, Ordering::SeqCst);
                }
                _ => {}
            }
        }
        fn safe_point(&self) -> SafePoint {
            match self.stop_after {
                Some(n) if self.trials.lock().unwrap().len() >= n => SafePoint::Stop,
                _ => SafePoint::Continue,
            }
        }
    }

    fn plan() -> ScanPlan {
        ScanPlan::from_file(&parse_scan(SCAN, Path::new("s.toml")).unwrap()).unwrap()
    }

    #[test]
    fn with_a_rig_per_threshold_the_result_does_not_depend_on_the_workers() {
        let run = |workers, rig_per_threshold| {
            let opts = ScanOptions {
                workers,
                rig_per_threshold,
                ..Default::default()
            };
            run_scan(&plan(), &Synthetic, &Quiet, &opts).unwrap()
        };
        let one = run(1, true);
        assert_eq!(one, run(2, true));
        assert_eq!(one, run(3, true));
        // One rig per frequency is a different (equally valid) draw of the trials.
        assert_eq!(run(1, false), run(2, false));
    }

    #[test]
    fn scan_finds_the_synthetic_thresholds_and_f_t() {
        let obs = Recorder::default();
        let opts = ScanOptions {
            workers: 2,
            ..Default::default()
        };
        let r = run_scan(&plan(), &Synthetic, &obs, &opts).unwrap();
        let freqs: Vec<f64> = r.results.iter().map(|x| x.freq_hz).collect();
        assert_eq!(freqs, vec![40.0, 80.0, 120.0, 140.0]);
        // paper_like: a_l = 0.88 + 0.0015 (f − 80), a_c = 0.94: they meet at 120 Hz.
        for x in &r.results {
            // Above a_c an a_l trial melts by itself: the measured a_l cannot exceed a_c.
            let a_l = (0.88 + 0.0015 * (x.freq_hz - 80.0)).min(0.94);
            assert!((x.a_l.estimate - a_l).abs() < 0.01, "{x:?}");
            assert!((x.a_c.estimate - 0.94).abs() < 0.01, "{x:?}");
            assert_eq!(x.a_l.trials, x.a_l.trial_log.len());
        }
        // The intervals (±≈0.005 g each) meet ≈ 0.01 g before the true crossing at 120 Hz.
        let ft = r.f_t_hz.unwrap();
        assert!((100.0..125.0).contains(&ft), "{ft}");
        let n: usize = r.results.iter().map(|x| x.a_l.trials + x.a_c.trials).sum();
        assert_eq!(obs.trials.lock().unwrap().len(), n);
        assert!(obs.steps.load(Ordering::SeqCst) >= 4 * n);

        let json = serde_json::to_value(ScanJson::from(&r)).unwrap();
        let first = &json["results"][0];
        assert_eq!(first["freq_hz"], 40.0);
        assert!(first["a_l"]["estimate"].is_f64());
        assert_eq!(first["a_c"]["ci95"].as_array().unwrap().len(), 2);
        assert!(first["a_c"]["trials"].is_u64());
        assert!(json["f_t_hz"].is_f64());
        let csv = to_csv(&r);
        assert_eq!(csv.lines().count(), 5);
        let svg = phase_diagram_svg(&r, "test").unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("f (Hz)"));
    }

    #[test]
    fn stopped_scan_resumes_without_redoing_finished_trials() {
        let stopper = Recorder {
            stop_after: Some(7),
            ..Default::default()
        };
        let one = ScanOptions::default();
        let e = run_scan(&plan(), &Synthetic, &stopper, &one).unwrap_err();
        assert!(matches!(e, ScanError::Stopped));
        let done = stopper.trials.lock().unwrap().clone();
        assert_eq!(done.len(), 7);
        // What the journal hands back: the records after a trip through JSON lines.
        let done: Vec<TrialRecord> = done
            .iter()
            .map(|t| serde_json::to_string(t).unwrap())
            .map(|l| serde_json::from_str(&l).unwrap())
            .collect();

        // Resume: the remaining trials only; and the result equals an uninterrupted scan's
        // only if the rig draws the same outcomes — so check the bookkeeping instead.
        let rest = Recorder::default();
        let opts = ScanOptions {
            workers: 1,
            finished: done.clone(),
            rig_per_threshold: false,
        };
        let r = run_scan(&plan(), &Synthetic, &rest, &opts).unwrap();
        let total: usize = r.results.iter().map(|x| x.a_l.trials + x.a_c.trials).sum();
        let new = rest.trials.lock().unwrap();
        assert_eq!(total, done.len() + new.len());
        // The first frequency's first trials are exactly the journaled ones.
        let a_c40: Vec<f64> = r.results[0]
            .a_c
            .trial_log
            .iter()
            .map(|t| t.accel_g)
            .collect();
        let journaled: Vec<f64> = done
            .iter()
            .filter(|t| t.kind == TrialKind::ACTrial && t.freq_hz == 40.0)
            .filter_map(|t| t.accel_g)
            .collect();
        assert_eq!(&a_c40[..journaled.len()], &journaled[..]);
        assert!(new.iter().all(|t| {
            !done
                .iter()
                .any(|d| d.freq_hz == t.freq_hz && d.kind == t.kind && d.index == t.index)
        }));
    }

    #[test]
    fn over_limit_scan_is_refused_before_any_rig_exists() {
        struct Weak;
        impl RigFactory for Weak {
            type Rig = PsychometricRig;
            fn limits(&self) -> Limits {
                Limits {
                    max_accel_g: 1.0,
                    ..Limits::lab()
                }
            }
            fn make(&self, _f: f64) -> Result<PsychometricRig, RigError> {
                panic!("no rig may be made for a refused scan")
            }
        }
        let e = run_scan(&plan(), &Weak, &Quiet, &ScanOptions::default()).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("step 1 (quench)"), "{msg}");
        assert!(msg.contains("field `quench.accel_g`"), "{msg}");
    }

    /// A scan asking for the crystal's points measures them per frequency on the rig with a
    /// known hysteretic crystal (`crystal::points::fixture`, laid over the synthetic rig):
    /// freezing at 0.853 + 0.0005 (f − 80) g, evaporation 0.05 g higher, except at 140 Hz,
    /// where the crystal forms only at 0.60 g, below the range searched. The JSON carries each
    /// point with its interval (or the reason it has none) and Fig. 4 draws them.
    #[test]
    fn a_scan_measures_the_crystal_points_per_frequency() {
        use crate::crystal::points::CrystalPointKind;
        use crate::crystal::points::fixture::CrystalRig;
        struct WithCrystal;
        let freeze = |f: f64| {
            if f == 140.0 {
                0.60
            } else {
                0.853 + 0.0005 * (f - 80.0)
            }
        };
        impl RigFactory for WithCrystal {
            type Rig = CrystalRig<PsychometricRig>;
            fn limits(&self) -> Limits {
                Limits::lab()
            }
            fn make(&self, f: f64) -> Result<Self::Rig, RigError> {
                self.make_slot(f, 0)
            }
            fn rigs_per_search(&self) -> usize {
                usize::MAX
            }
            fn make_slot(&self, f: f64, slot: usize) -> Result<Self::Rig, RigError> {
                let g = if f == 140.0 {
                    0.60
                } else {
                    0.853 + 0.0005 * (f - 80.0)
                };
                let inner = PsychometricRig::paper_like(f as u64 + 1000 * slot as u64);
                Ok(CrystalRig::over(inner, g, g + 0.05))
            }
        }
        let text = format!("{SCAN}\n[crystal]\nrepeats = 1\n");
        let plan = ScanPlan::from_file(&parse_scan(&text, Path::new("s.toml")).unwrap()).unwrap();
        let opts = ScanOptions {
            workers: 2,
            ..Default::default()
        };
        let r = run_scan(&plan, &WithCrystal, &Quiet, &opts).unwrap();
        for x in &r.results {
            let f = x.freq_hz;
            assert_eq!(x.crystal_points.len(), 2, "{f} Hz: {x:?}");
            let fr = &x.crystal_points[0];
            let ev = &x.crystal_points[1];
            assert_eq!(
                (fr.kind, ev.kind),
                (CrystalPointKind::Freezing, CrystalPointKind::Evaporation)
            );
            assert!(fr.freq_hz == f && ev.freq_hz == f);
            if f == 140.0 {
                assert_eq!(fr.estimate_g, None);
                assert!(
                    fr.reason.as_deref().unwrap_or("").contains("no crystal"),
                    "{fr:?}"
                );
                assert!(ev.reason.is_some());
                continue;
            }
            // The 0.01 g step brackets each point: freezing in [level, level + 0.01] below the
            // layer's own, evaporation in [level − 0.01, level] above it.
            let [lo, hi] = fr.interval_g.unwrap();
            assert!(
                lo < freeze(f) && freeze(f) <= hi + 1e-9 && hi - lo < 0.0101,
                "{f} Hz {fr:?}"
            );
            let [lo, hi] = ev.interval_g.unwrap();
            let e = freeze(f) + 0.05;
            assert!(
                lo <= e + 1e-9 && e < hi && hi - lo < 0.0101,
                "{f} Hz {ev:?}"
            );
        }
        // The thresholds are those of the scan without crystal points (same rigs' draws).
        let plain = run_scan(&plan_from(SCAN), &WithCrystal, &Quiet, &opts).unwrap();
        for (a, b) in r.results.iter().zip(&plain.results) {
            assert_eq!((&a.a_l, &a.a_c), (&b.a_l, &b.a_c));
            assert!(b.crystal_points.is_empty());
        }
        let json = serde_json::to_value(ScanJson::from(&r)).unwrap();
        let p = &json["results"][0]["crystal_points"][0];
        assert_eq!(p["kind"], "freezing");
        assert_eq!(p["interval_g"].as_array().unwrap().len(), 2);
        assert!(json["results"][3]["crystal_points"][0]["reason"].is_string());
        assert!(
            serde_json::to_value(ScanJson::from(&plain)).unwrap()["results"][0]
                .get("crystal_points")
                .is_none()
        );
        let svg = phase_diagram_svg(&r, "crystal").unwrap();
        assert!(svg.contains("crystal freezing") && svg.contains("crystal evaporation"));
        assert!(
            svg.contains("140 Hz, no freezing point"),
            "the reason is written"
        );
        // Under the plot, not over its axis: a 30 px strip per missing point.
        let missing = r
            .results
            .iter()
            .flat_map(|x| x.crystal_points.iter())
            .filter(|p| p.estimate_g.is_none())
            .count();
        assert!(missing > 0);
        assert!(
            svg.contains(&format!("height=\"{}\"", 480 + 30 * missing)),
            "{}",
            &svg[..200]
        );
        // A cluster executor cannot run them: refused before anything moves.
        let ex = FreshRigPerTrial {
            rounds: AtomicUsize::new(0),
        };
        let e = run_scan_on(&plan, &ex, &Quiet, &opts).unwrap_err();
        assert!(e.to_string().contains("crystal"), "{e}");
        assert_eq!(ex.rounds.load(Ordering::SeqCst), 0);
    }

    fn plan_from(text: &str) -> ScanPlan {
        ScanPlan::from_file(&parse_scan(text, Path::new("s.toml")).unwrap()).unwrap()
    }

    #[test]
    fn ramp_first_guesses_narrow_the_prior() {
        let text = format!("{SCAN}\n[first_guess]\nhalf_width_g = 0.05\n");
        let plan = ScanPlan::from_file(&parse_scan(&text, Path::new("s.toml")).unwrap()).unwrap();
        let plan = ScanPlan {
            frequencies_hz: vec![80.0],
            ..plan
        };
        let r = run_scan(&plan, &Synthetic, &Quiet, &ScanOptions::default()).unwrap();
        let fg = r.results[0].first_guess.clone().unwrap();
        // The up-ramp melts a few hundredths above a_c = 0.94 (melt delay × ramp rate).
        let up = fg.a_c_g.unwrap();
        assert!((0.93..1.0).contains(&up), "{fg:?}");
        assert!((r.results[0].a_c.estimate - 0.94).abs() < 0.01);
    }
}
