//! Scan files in the queue: the protocols crate's scan runner on the rigs of the simulated
//! backend ([`crate::rig::sim::backend`]) or on the instruments ([`crate::rig::serial`], with the
//! camera of `[backend.camera]`: the same scan file, its trials decided by the phase detector on
//! the camera's frames). The scan's observer journals every finished trial before the scan moves
//! on, publishes where the scan stands (frequency, threshold, Γ, trials done of those expected,
//! ETA from the trials' times: [`super::scan_progress`]) and implements the safe point: pauses
//! land there, aborts stop there. An aborted scan resumes from its trial journal.

use std::sync::Mutex;

use serde_json::{Value, json};
use shaker_protocols::file::parse_scan;
use shaker_protocols::rig::RigError;
use shaker_protocols::scan::{
    RigFactory, SafePoint, ScanError, ScanEvent, ScanJson, ScanObserver, ScanOptions, ScanPlan,
    TrialKind, TrialRecord, run_scan,
};
use shaker_protocols::steps::{Limits, Observable, Step};

use super::errors::rig_job_error;
use super::scan_progress::{ExpectedTrials, kind_name};
use crate::rig::instruments::serial_shaker;
use crate::rig::limits::daemon_limits;
use crate::rig::serial::SerialRig;
use crate::rig::sim::backend::{BackendRig, SimRigs};
use crate::service::config::{BackendConfig, SafetyConfig};
use crate::service::job::Job;
use crate::service::run_ctx::GuardMaker;
use crate::service::run_ctx::{JobError, RunCtx};
use crate::service::serial_config::SerialBackendConfig;
use crate::service::sink::RecItem;
use crate::service::sink::Sink;
use crate::service::types::{Progress, TrialRow};

/// A parsed scan file.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanProtocol {
    pub plan: ScanPlan,
}

impl ScanProtocol {
    pub fn parse(text: &str, path: &str) -> Result<Self, String> {
        let file = parse_scan(text, std::path::Path::new(path)).map_err(|e| e.to_string())?;
        let plan = ScanPlan::from_file(&file).map_err(|e| format!("{path}: {e}"))?;
        Ok(Self { plan })
    }

    pub fn check(&self, max_gamma_g: f64) -> Result<(), String> {
        self.plan
            .check(&daemon_limits(max_gamma_g))
            .map_err(|e| e.to_string())
    }

    fn run_scan(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        let finished: Vec<TrialRecord> = ctx
            .finished()
            .iter()
            .map(|v| serde_json::from_value(v.clone()))
            .collect::<Result<_, _>>()
            .map_err(|e| JobError::Failed(format!("journaled trial unreadable: {e}")))?;
        let factory = match &ctx.config.backend {
            BackendConfig::Serial(cfg) => {
                Factory::Serial(Box::new(SerialRigs::new(ctx, cfg, self.plan.observable)?))
            }
            BackendConfig::Sim(_) => Factory::Sim(Box::new(SimRigs::new(ctx)?)),
        };
        let base = finished.len();
        let mut expected = ExpectedTrials::new(&self.plan);
        for t in &finished {
            expected.trial_done(t);
        }
        let decided_by = match self.plan.observable {
            Observable::GroundTruth => "truth",
            _ => "camera",
        };
        let observer = Observer {
            ctx: Mutex::new(Tracker {
                ctx,
                next_trial: base,
                failed: None,
                expected,
                now: Progress::default(),
                decided_by,
            }),
        };
        if let Ok(t) = observer.ctx.lock() {
            let rows = finished
                .iter()
                .enumerate()
                .map(|(i, r)| t.row(i, r))
                .collect();
            t.publish_with(rows);
        }
        // One rig per frequency: the daemon's record is one continuous run per frequency.
        let options = ScanOptions {
            workers: 1,
            finished,
            rig_per_threshold: false,
        };
        let result = run_scan(&self.plan, &factory, &observer, &options);
        let progress = observer.ctx.into_inner().unwrap_or_else(|p| p.into_inner());
        if let Some(e) = progress.failed {
            return Err(e);
        }
        match result {
            Ok(r) => Ok(serde_json::to_value(ScanJson::from(&r)).unwrap_or(Value::Null)),
            Err(ScanError::Rig { error, .. }) => Err(rig_job_error(factory.stopped(), error)),
            Err(ScanError::Stopped) => Err(JobError::Failed("scan stopped".into())),
            Err(e) => Err(JobError::Failed(e.to_string())),
        }
    }
}

enum Factory {
    Sim(Box<SimRigs>),
    Serial(Box<SerialRigs>),
}

impl Factory {
    /// Why a guard of this run stopped its drive, if one did.
    fn stopped(&self) -> Option<crate::service::guard::Stop> {
        match self {
            Factory::Sim(r) => r.shakers().guards().stopped(),
            Factory::Serial(r) => r.guards.stopped(),
        }
    }
}

impl RigFactory for Factory {
    type Rig = BackendRig;
    fn limits(&self) -> Limits {
        match self {
            Factory::Sim(r) => r.limits(),
            Factory::Serial(r) => daemon_limits(r.max_gamma_g),
        }
    }
    fn make(&self, freq_hz: f64) -> Result<Self::Rig, RigError> {
        match self {
            // Seeds depend on the frequency only (as the CLI's `SimRigFactory`).
            Factory::Sim(r) => r.make((freq_hz * 1000.0).round() as u64, None),
            Factory::Serial(r) => r.make(),
        }
    }
}

/// The instrument rigs of a scan: the instruments and the camera opened per frequency, held by
/// the control crate's loop as in `[steps]` runs.
struct SerialRigs {
    guards: GuardMaker,
    cfg: SerialBackendConfig,
    sink: Sink,
    max_gamma_g: f64,
}

impl SerialRigs {
    /// Refuses, before anything moves, a scan the instruments cannot decide: its trials need the
    /// camera (`[backend.camera]`) and the phase detector.
    fn new(
        ctx: &RunCtx,
        cfg: &SerialBackendConfig,
        observable: Observable,
    ) -> Result<Self, JobError> {
        check_serial_observable(cfg, observable, "scan").map_err(JobError::Failed)?;
        Ok(Self {
            guards: ctx.guard_maker(),
            cfg: cfg.clone(),
            sink: ctx.sink.clone(),
            max_gamma_g: ctx.config.safety.max_gamma_g,
        })
    }

    fn make(&self) -> Result<BackendRig, RigError> {
        let failed = |e: JobError| RigError::Instrument {
            kind: shaker_drivers::ErrorKind::Disconnected,
            message: e.to_string(),
        };
        let sh = serial_shaker(&self.guards, &self.cfg).map_err(failed)?;
        let rig = SerialRig::for_run(sh, &self.cfg, self.max_gamma_g, &self.sink)?;
        Ok(Box::new(rig))
    }
}

/// Whether the instrument rig of `cfg` can see what a protocol (`what`: "scan", "front-velocity
/// file") observes: the layer through the camera of `[backend.camera]` and the phase detector,
/// with a build that has the camera driver. The daemon's jobs refuse with this before anything
/// is opened; `shaker scan|front --backend serial` before the daemon is started.
pub fn check_serial_observable(
    cfg: &SerialBackendConfig,
    observable: Observable,
    what: &str,
) -> Result<(), String> {
    if observable != Observable::PhaseDetector {
        return Err(format!(
            "observable = \"{}\": on the instruments a {what} sees the layer through the camera \
             only (observable = \"phase_detector\"); the ground truth is the simulator's",
            observable_name(observable)
        ));
    }
    if cfg.camera.is_none() {
        return Err(format!(
            "a {what} on the serial backend needs [backend.camera]: its observable \
             \"phase_detector\" judges the camera's frames (see docs/camera.md)"
        ));
    }
    if !cfg!(feature = "genicam") {
        return Err(format!(
            "a {what} on the serial backend films the plate with the [backend.camera] GenICam \
             camera, and this shaker is built without it: rebuild with `--features genicam` \
             (needs Debian's libaravis-dev)"
        ));
    }
    Ok(())
}

/// An observable as scan files spell it.
fn observable_name(o: Observable) -> &'static str {
    match o {
        Observable::GroundTruth => "ground_truth",
        Observable::PhaseDetector => "phase_detector",
    }
}

impl ScanProtocol {
    /// Whether this scan can run on `backend` (the instrument rig needs the camera): checked by
    /// the job before anything moves and by `shaker scan --backend serial` before it starts the
    /// daemon.
    pub fn check_backend(&self, backend: &BackendConfig) -> Result<(), String> {
        match backend {
            BackendConfig::Serial(cfg) => {
                check_serial_observable(cfg, self.plan.observable, "scan")
            }
            BackendConfig::Sim(_) => Ok(()),
        }
    }
}

struct Tracker<'a> {
    ctx: &'a mut RunCtx,
    next_trial: usize,
    failed: Option<JobError>,
    expected: ExpectedTrials,
    /// The running trial (frequency, threshold, Γ).
    now: Progress,
    decided_by: &'static str,
}

impl Tracker<'_> {
    /// Publishes where the scan stands.
    fn publish(&self) {
        self.publish_with(Vec::new());
    }

    /// [`Tracker::publish`], with the trials of earlier attempts as rows.
    fn publish_with(&self, resumed_rows: Vec<TrialRow>) {
        self.ctx.progress(Progress {
            trials_done: self.expected.done(),
            trials_total: Some(self.expected.total()),
            mean_trial_s: self.expected.mean_trial_s(),
            eta_s: self.expected.eta_s(),
            resumed_rows,
            ..self.now.clone()
        });
    }

    /// A finished trial as a table row.
    fn row(&self, trial: usize, t: &TrialRecord) -> TrialRow {
        let ramp = matches!(t.kind, TrialKind::UpRamp | TrialKind::DownRamp);
        let mut outcome = match (ramp, t.positive) {
            (true, true) => "crossed",
            (true, false) => "no event",
            (false, true) => "positive",
            (false, false) => "negative",
        }
        .to_string();
        if t.early {
            outcome.push_str(", early");
        }
        TrialRow {
            trial,
            freq_hz: Some(t.freq_hz),
            threshold: Some(kind_name(t.kind).into()),
            gamma_g: t.accel_g,
            outcome,
            decided_by: (!ramp).then(|| self.decided_by.into()),
            truth_disagrees: t.truth_positive.is_some_and(|p| p != t.positive),
            duration_s: t.wall_s,
        }
    }
}

/// Resumed trials must be this scan's: each a trial record of one of its frequencies.
fn check_journaled(plan: &ScanPlan, finished: &[Value]) -> Result<(), String> {
    for (i, v) in finished.iter().enumerate() {
        let t: TrialRecord = serde_json::from_value(v.clone())
            .map_err(|e| format!("trial {i}: not a scan's trial record: {e}"))?;
        if !plan
            .frequencies_hz
            .iter()
            .any(|&f| (f - t.freq_hz).abs() < 1e-9)
        {
            return Err(format!(
                "trial {i}: {} Hz is not one of the scan's frequencies",
                t.freq_hz
            ));
        }
    }
    Ok(())
}

struct Observer<'a> {
    ctx: Mutex<Tracker<'a>>,
}

impl ScanObserver for Observer<'_> {
    fn event(&self, event: &ScanEvent<'_>) {
        let mut p = self.ctx.lock().unwrap_or_else(|e| e.into_inner());
        let n = p.next_trial;
        match event {
            ScanEvent::StepStarted {
                freq_hz,
                kind,
                index,
                step_index,
                step,
            } => {
                if *step_index == 0
                    && let Err(e) = p
                        .ctx
                        .trial_started(n, json!({"freq_hz": freq_hz, "kind": kind, "index": index}))
                {
                    p.failed.get_or_insert(e);
                }
                p.ctx.step(step.name(), Some(n));
                if *step_index == 0 {
                    p.now = Progress {
                        freq_hz: Some(*freq_hz),
                        threshold: Some(kind_name(*kind).into()),
                        trial: Some(n),
                        ..Progress::default()
                    };
                }
                if let Step::SetAccel { accel_g, .. } = step {
                    p.now.gamma_g = Some(*accel_g);
                }
                if *step_index == 0 || matches!(step, Step::SetAccel { .. }) {
                    p.publish();
                }
            }
            ScanEvent::TrialOutcome(rec) => {
                let v = serde_json::to_value(rec).unwrap_or(Value::Null);
                p.expected.trial_done(rec);
                let row = p.row(n, rec);
                let total = Some(p.expected.total());
                match p.ctx.trial_finished_as(n, v, total, Some(row)) {
                    Ok(()) => p.next_trial += 1,
                    Err(e) => {
                        p.failed.get_or_insert(e);
                    }
                }
                p.publish();
            }
            ScanEvent::FrequencyDone(fr) => {
                p.expected.frequency_done(fr);
                p.publish();
                let v = serde_json::to_value(fr).unwrap_or(Value::Null);
                p.ctx
                    .sink
                    .record(RecItem::ScanResult(json!({"frequency_done": v})));
            }
            ScanEvent::Result(_) => {}
        }
    }

    fn safe_point(&self) -> SafePoint {
        let mut p = self.ctx.lock().unwrap_or_else(|e| e.into_inner());
        if p.failed.is_some() {
            return SafePoint::Stop;
        }
        match p.ctx.safe_point() {
            Ok(()) => SafePoint::Continue,
            Err(e) => {
                p.failed = Some(e);
                SafePoint::Stop
            }
        }
    }
}

impl Job for ScanProtocol {
    fn kind(&self) -> &'static str {
        "scan"
    }
    fn check_limits(&self, safety: &SafetyConfig) -> Result<(), String> {
        self.check(safety.max_gamma_g)
    }
    fn resumable(&self) -> bool {
        true
    }
    fn check_resume(&self, finished: &[Value]) -> Result<(), String> {
        check_journaled(&self.plan, finished)
    }
    fn run(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        self.run_scan(ctx)
    }
}
