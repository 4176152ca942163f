//! Scans in the queue: the protocols crate's scan runner on a rig the service drives.
//!
//! A scan runs on the rigs of [`super::sim_rig`]: by default the simulated bead layer on the
//! guarded simulated shaker ([`super::sim_rig::BeadRig`]); with `[backend] layer = "synthetic"`
//! [`ShakerRig`], where Γ is held by the control loop ([`super::law`]) on the guarded simulated
//! shaker and the layer's response comes from a layer model behind the protocols crate's [`Rig`]
//! trait (the synthetic psychometric layer, `shaker_protocols::rig::synthetic`, whose thresholds
//! are known). Either way every control update, every accelerometer block and every safety action
//! of a scan is real and recorded. The scan's observer journals every finished trial before the
//! scan moves on and implements the safe point: pauses land there, aborts stop there.

use std::sync::Mutex;

use serde_json::{Value, json};
use shaker_protocols::file::parse_scan;
use shaker_protocols::rig::{Observation, Rig, RigError};
use shaker_protocols::scan::{
    RigFactory, SafePoint, ScanError, ScanEvent, ScanJson, ScanObserver, ScanOptions, ScanPlan,
    TrialRecord, run_scan,
};
use shaker_protocols::steps::{Limits, Observable, PerturbKick};

use super::guard::GuardedShaker;
use super::job::{JobError, RunCtx, SimInstruments};
use super::law::{LawError, SetpointLaw};
use super::sim_rig::{BackendRig, SimRigs};
use super::sink::{RecItem, Sink};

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

    /// The rig's limits: the lab's, tightened by the daemon's safe maximum Γ.
    pub fn rig_limits(max_gamma_g: f64) -> Limits {
        let mut l = Limits::lab();
        l.max_accel_g = l.max_accel_g.min(max_gamma_g);
        l
    }

    pub fn check(&self, max_gamma_g: f64) -> Result<(), String> {
        self.plan
            .check(&Self::rig_limits(max_gamma_g))
            .map_err(|e| e.to_string())
    }

    pub fn run(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        let finished: Vec<TrialRecord> = ctx
            .finished()
            .iter()
            .map(|v| serde_json::from_value(v.clone()))
            .collect::<Result<_, _>>()
            .map_err(|e| JobError::Failed(format!("journaled trial unreadable: {e}")))?;
        let factory = Factory {
            rigs: SimRigs::new(ctx)?,
        };
        let base = finished.len();
        let observer = Observer {
            ctx: Mutex::new(Progress {
                ctx,
                next_trial: base,
                failed: None,
            }),
        };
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
            Err(ScanError::Rig { source, .. }) => {
                Err(match (factory.rigs.maker().stopped(), source) {
                    (Some(stop), _) => JobError::Stopped(stop),
                    (None, RigError::Interlock(m)) => {
                        JobError::Stopped(super::guard::Stop::Interlock(m))
                    }
                    (None, source) => JobError::Failed(source.to_string()),
                })
            }
            Err(ScanError::Stopped) => Err(JobError::Failed("scan stopped".into())),
            Err(e) => Err(JobError::Failed(e.to_string())),
        }
    }
}

struct Factory {
    rigs: SimRigs,
}

impl RigFactory for Factory {
    type Rig = BackendRig;
    fn limits(&self) -> Limits {
        self.rigs.limits()
    }
    fn make(&self, freq_hz: f64) -> Result<Self::Rig, RigError> {
        // Seeds depend on the frequency only (as the CLI's `SimRigFactory`).
        self.rigs.make((freq_hz * 1000.0).round() as u64, None)
    }
}

struct Progress<'a> {
    ctx: &'a mut RunCtx,
    next_trial: usize,
    failed: Option<JobError>,
}

struct Observer<'a> {
    ctx: Mutex<Progress<'a>>,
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
            }
            ScanEvent::TrialOutcome(rec) => {
                let v = serde_json::to_value(rec).unwrap_or(Value::Null);
                match p.ctx.trial_finished(n, v, None) {
                    Ok(()) => p.next_trial += 1,
                    Err(e) => {
                        p.failed.get_or_insert(e);
                    }
                }
            }
            ScanEvent::FrequencyDone(fr) => {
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

/// Γ held by the service's law on the guarded shaker; the layer's response from `L`.
pub struct ShakerRig<L> {
    sh: GuardedShaker<SimInstruments>,
    law: SetpointLaw,
    layer: L,
    limits: Limits,
    sink: Sink,
    freq_hz: f64,
}

impl<L: Rig> ShakerRig<L> {
    pub fn new(sh: GuardedShaker<SimInstruments>, layer: L, limits: Limits, sink: Sink) -> Self {
        Self {
            sh,
            law: SetpointLaw::default(),
            layer,
            limits,
            sink,
            freq_hz: 80.0,
        }
    }

    fn law_err(&self, e: LawError) -> RigError {
        match self.sh.stopped() {
            Some(s) => RigError::Aborted(s.reason()),
            None => match e {
                LawError::Loop(m) => RigError::Simulation(m),
                LawError::Aborted(m) => RigError::Interlock(m),
            },
        }
    }
}

impl<L: Rig> Rig for ShakerRig<L> {
    fn limits(&self) -> Limits {
        self.limits
    }
    fn time_s(&self) -> f64 {
        self.sh.with_inner(|s| s.time_s()).unwrap_or(0.0)
    }
    fn commanded_accel_g(&self) -> f64 {
        self.law.target_g()
    }
    fn commanded_freq_hz(&self) -> f64 {
        self.freq_hz
    }
    fn set_drive(&mut self, freq_hz: f64, accel_g: f64) -> Result<(), RigError> {
        let l = self.limits;
        let ok = accel_g.is_finite()
            && (0.0..=l.max_accel_g).contains(&accel_g)
            && (l.min_freq_hz..=l.max_freq_hz).contains(&freq_hz);
        if !ok {
            return Err(RigError::Interlock(format!(
                "refused drive {accel_g} g at {freq_hz} Hz (limits {} g, {}–{} Hz)",
                l.max_accel_g, l.min_freq_hz, l.max_freq_hz
            )));
        }
        self.law
            .set_target(&mut self.sh, freq_hz, accel_g)
            .map_err(|e| self.law_err(e))?;
        self.freq_hz = freq_hz;
        self.layer.set_drive(freq_hz, accel_g)
    }
    fn advance(&mut self, dt_s: f64) -> Result<(), RigError> {
        let block_s = self.sh.block_duration_s();
        let n = (dt_s / block_s).round().max(1.0) as usize;
        for _ in 0..n {
            self.law.update(&mut self.sh).map_err(|e| self.law_err(e))?;
        }
        self.layer.advance(n as f64 * block_s)
    }
    fn perturb(&mut self, kick: &PerturbKick) -> Result<(), RigError> {
        self.sink.event(super::types::Event::Step {
            uid: self.sink.uid().to_owned(),
            step: format!(
                "kick at ({:.1}, {:.1}) cm, {:.2} m/s",
                kick.x_cm, kick.y_cm, kick.speed_m_per_s
            ),
            trial: None,
        });
        self.layer.perturb(kick)
    }
    fn observe(&mut self, what: Observable) -> Result<Observation, RigError> {
        let mut o = self.layer.observe(what)?;
        o.t_s = self.time_s();
        self.sink.record(RecItem::Phase {
            t_s: o.t_s,
            value: serde_json::to_value(o).unwrap_or(Value::Null),
        });
        Ok(o)
    }
    fn ramp_step_s(&self) -> f64 {
        self.layer.ramp_step_s()
    }
}
