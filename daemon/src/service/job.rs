//! What runs in the queue: protocol files parsed into jobs, and the context a job runs in.
//!
//! A job sees the service only through [`RunCtx`]: instruments wrapped by the guard, a safe point
//! to call between trials (where pauses land and aborts are taken), and `trial_started` /
//! `trial_finished`, which journal each trial (fsync) before the job moves on, so a restarted
//! daemon hands the finished trials back and the job redoes none of them.
//!
//! Protocol kinds: scans (the protocols crate's scan files, run by [`super::scan_job`]) and
//! `hold` (a list of Γ set points, each approached from below, held and measured: the daemon's
//! own calibration protocol).

use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use shaker_drivers::{Accelerometer, DriveSource};

use super::config::{BackendConfig, Config, SafetyConfig, SimSpeed};
use super::guard::{GuardLimits, GuardedShaker, Pacing, RunFlags, Stop, Target};
use super::journal::{Journal, Record};
use super::law::{LawError, SetpointLaw};
use super::sink::Sink;
use super::types::Event;
use super::watchdog::Heartbeat;

/// Why a job did not complete.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JobError {
    /// The service stopped it (abort, e-stop, shutdown, watchdog, interlock).
    #[error("{}", .0.reason())]
    Stopped(Stop),
    #[error("{0}")]
    Failed(String),
}

/// A parsed protocol file.
#[derive(Debug, Clone, PartialEq)]
pub enum Protocol {
    Hold(HoldProtocol),
    /// `[steps]`: quench / set Γ / wait / perturb on the serial instrument rig.
    Steps(crate::serial_rig::StepsProtocol),
    /// A hysteresis scan file (the protocols crate's format, e.g. examples/hysteresis.toml).
    Scan(Box<super::scan_job::ScanProtocol>),
    /// A protocol script (`.rhai`, branch `script`).
    Script(Box<crate::script::ScriptProtocol>),
}

/// `[hold]`: hold each Γ in turn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HoldProtocol {
    pub freq_hz: f64,
    /// The set points, g, one trial each.
    pub gamma_g: Vec<f64>,
    /// How long each set point is held and measured, s.
    pub hold_s: f64,
    /// Approach rate from below, g/s.
    #[serde(default = "default_ramp")]
    pub ramp_g_per_s: f64,
    /// Time allowed to settle before measuring, s.
    #[serde(default = "default_settle")]
    pub settle_s: f64,
}

fn default_ramp() -> f64 {
    2.0
}
fn default_settle() -> f64 {
    0.5
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct HoldFile {
    hold: HoldProtocol,
}

impl Protocol {
    /// Parses a protocol file's text. Errors name the file, the line and the field.
    pub fn parse(text: &str, path: Option<&str>) -> Result<Self, String> {
        let name = path.unwrap_or("<submitted>");
        if crate::script::is_script(path) {
            return crate::script::ScriptProtocol::parse(text, name)
                .map(|p| Protocol::Script(Box::new(p)));
        }
        let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            format!("{name}:{}: {}", line_of(text, &e), e.message())
        })?;
        if table.contains_key("hold") {
            let f: HoldFile = toml::from_str(text)
                .map_err(|e| format!("{name}:{}: {}", line_of(text, &e), e.message()))?;
            f.hold.validate().map_err(|e| format!("{name}: {e}"))?;
            return Ok(Protocol::Hold(f.hold));
        }
        if table.contains_key("steps") {
            #[derive(Deserialize)]
            #[serde(deny_unknown_fields)]
            struct StepsFile {
                steps: crate::serial_rig::StepsProtocol,
            }
            let f: StepsFile = toml::from_str(text)
                .map_err(|e| format!("{name}:{}: {}", line_of(text, &e), e.message()))?;
            return Ok(Protocol::Steps(f.steps));
        }
        if table.contains_key("frequencies_hz") {
            return super::scan_job::ScanProtocol::parse(text, name)
                .map(|p| Protocol::Scan(Box::new(p)));
        }
        Err(format!(
            "{name}: unknown protocol: expected a scan file (`frequencies_hz`, ...) or a [hold] \
             table (keys found: {})",
            table.keys().cloned().collect::<Vec<_>>().join(", ")
        ))
    }

    pub fn kind(&self) -> &'static str {
        match self {
            Protocol::Hold(_) => "hold",
            Protocol::Steps(_) => "steps",
            Protocol::Scan(_) => "scan",
            Protocol::Script(_) => "script",
        }
    }

    /// Checks the protocol against the shaker's limits before anything moves.
    pub fn check_limits(&self, safety: &SafetyConfig) -> Result<(), String> {
        match self {
            Protocol::Hold(h) => {
                for (i, g) in h.gamma_g.iter().enumerate() {
                    if *g > safety.max_gamma_g {
                        return Err(format!(
                            "hold.gamma_g[{i}] = {g} g exceeds the shaker's safe maximum {} g",
                            safety.max_gamma_g
                        ));
                    }
                }
                Ok(())
            }
            Protocol::Steps(s) => s.check_limits(safety.max_gamma_g),
            Protocol::Scan(p) => p.check(safety.max_gamma_g),
            Protocol::Script(p) => p.check(safety.max_gamma_g),
        }
    }

    /// Number of trials, if known in advance.
    pub fn total_trials(&self) -> Option<usize> {
        match self {
            Protocol::Hold(h) => Some(h.gamma_g.len()),
            Protocol::Steps(s) => Some(s.trials),
            Protocol::Scan(_) | Protocol::Script(_) => None,
        }
    }

    /// Runs (or resumes) the job; returns its results.
    pub fn run(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        match self {
            Protocol::Hold(h) => h.run(ctx),
            Protocol::Steps(s) => s.run(ctx),
            Protocol::Scan(p) => p.run(ctx),
            Protocol::Script(p) => p.run(ctx),
        }
    }
}

fn line_of(text: &str, e: &toml::de::Error) -> usize {
    e.span()
        .map(|s| {
            text.as_bytes()[..s.start.min(text.len())]
                .iter()
                .filter(|&&b| b == b'\n')
                .count()
                + 1
        })
        .unwrap_or(0)
}

impl HoldProtocol {
    fn validate(&self) -> Result<(), String> {
        if !(self.freq_hz.is_finite() && (10.0..=500.0).contains(&self.freq_hz)) {
            return Err(format!(
                "hold.freq_hz = {} Hz is outside 10–500 Hz",
                self.freq_hz
            ));
        }
        if self.gamma_g.is_empty() {
            return Err("hold.gamma_g is empty".into());
        }
        for (i, g) in self.gamma_g.iter().enumerate() {
            if !(g.is_finite() && *g > 0.0) {
                return Err(format!("hold.gamma_g[{i}] = {g}: must be > 0"));
            }
        }
        for (field, v) in [
            ("hold.hold_s", self.hold_s),
            ("hold.ramp_g_per_s", self.ramp_g_per_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{field} = {v}: must be > 0"));
            }
        }
        if !(self.settle_s.is_finite() && self.settle_s >= 0.0) {
            return Err(format!("hold.settle_s = {}: must be ≥ 0", self.settle_s));
        }
        Ok(())
    }

    fn run(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        if let BackendConfig::Serial(cfg) = ctx.config.backend.clone() {
            let mut shaker = crate::serial_rig::serial_shaker(ctx, &cfg)?;
            return self.run_on(ctx, &mut shaker);
        }
        let mut shaker = ctx.sim_shaker()?;
        self.run_on(ctx, &mut shaker)
    }

    fn run_on<S: DriveSource + Accelerometer>(
        &self,
        ctx: &mut RunCtx,
        shaker: &mut GuardedShaker<S>,
    ) -> Result<Value, JobError> {
        let total = self.gamma_g.len();
        let start = ctx.finished().len();
        for (i, &gamma) in self.gamma_g.iter().enumerate().skip(start) {
            ctx.safe_point()?;
            ctx.trial_started(i, json!({"freq_hz": self.freq_hz, "gamma_g": gamma}))?;
            let rec = hold_one(ctx, shaker, i, self, gamma)?;
            ctx.trial_finished(i, rec, Some(total))?;
        }
        Ok(json!({"kind": "hold", "trials": ctx.finished()}))
    }
}

/// Approach Γ from below, hold, measure, switch off.
fn hold_one<S: DriveSource + Accelerometer>(
    ctx: &mut RunCtx,
    sh: &mut GuardedShaker<S>,
    trial: usize,
    p: &HoldProtocol,
    gamma: f64,
) -> Result<Value, JobError> {
    let err = |sh: &GuardedShaker<S>, e: LawError| match (sh.stopped(), e) {
        (Some(s), _) => JobError::Stopped(s.clone()),
        // The loop's own abort (band, NaN, saturation, missing samples) is an interlock.
        (None, LawError::Aborted(r)) => {
            JobError::Stopped(Stop::Interlock(format!("control loop aborted: {r}")))
        }
        (None, e) => JobError::Failed(e.to_string()),
    };
    let mut law = SetpointLaw::default();
    ctx.step("set_gamma", Some(trial));
    let block_s = sh.block_duration_s();
    // The loop ramps its setpoint to Γ at the protocol's rate, approaching from below.
    law.ramp_rate_g_per_s = Some(p.ramp_g_per_s);
    law.set_target(sh, p.freq_hz, gamma)
        .map_err(|e| err(sh, e))?;
    // Until the loop holds the target (bounded: a loop that cannot get there is a failure).
    let mut waited = 0;
    while !law.at_target() {
        law.update(sh).map_err(|e| err(sh, e))?;
        waited += 1;
        if waited as f64 * block_s > 20.0 + gamma / p.ramp_g_per_s {
            law.set_target(sh, p.freq_hz, 0.0).map_err(|e| err(sh, e))?;
            return Err(JobError::Failed(format!(
                "trial {trial}: the loop did not settle at {gamma} g within 20 s"
            )));
        }
    }
    ctx.step("settle", Some(trial));
    for _ in 0..(p.settle_s / block_s).ceil() as usize {
        law.update(sh).map_err(|e| err(sh, e))?;
    }
    ctx.step("hold", Some(trial));
    let n_hold = (p.hold_s / block_s).ceil().max(1.0) as usize;
    let mut measured = Vec::with_capacity(n_hold);
    for _ in 0..n_hold {
        measured.push(law.update(sh).map_err(|e| err(sh, e))?);
    }
    ctx.step("drive_off", Some(trial));
    law.set_target(sh, p.freq_hz, 0.0).map_err(|e| err(sh, e))?;
    let n = measured.len() as f64;
    let mean = measured.iter().sum::<f64>() / n;
    let rms = (measured.iter().map(|a| (a - gamma).powi(2)).sum::<f64>() / n).sqrt();
    Ok(json!({
        "trial": trial, "freq_hz": p.freq_hz, "gamma_target_g": gamma,
        "gamma_mean_g": mean, "gamma_rms_error_pct": 100.0 * rms / gamma,
        "updates": measured.len(),
    }))
}

/// The context a job runs in (on the control thread).
pub struct RunCtx {
    pub uid: String,
    pub attempt: u32,
    pub seed: u64,
    pub config: Arc<Config>,
    pub sink: Sink,
    pub flags: Arc<RunFlags>,
    pub heartbeat: Arc<Heartbeat>,
    pub journal: Arc<Mutex<Journal>>,
    pub target: Arc<Target>,
    last_stop: Arc<Mutex<Option<Stop>>>,
    finished: Vec<Value>,
}

impl RunCtx {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        uid: String,
        attempt: u32,
        seed: u64,
        config: Arc<Config>,
        sink: Sink,
        flags: Arc<RunFlags>,
        heartbeat: Arc<Heartbeat>,
        journal: Arc<Mutex<Journal>>,
        finished: Vec<Value>,
    ) -> Self {
        Self {
            uid,
            attempt,
            seed,
            config,
            sink,
            flags,
            heartbeat,
            journal,
            target: Arc::new(Target::default()),
            last_stop: Arc::new(Mutex::new(None)),
            finished,
        }
    }

    /// Trials finished so far (earlier attempts first), in order.
    pub fn finished(&self) -> &[Value] {
        &self.finished
    }

    /// The simulated shaker for this run, wrapped by the guard, with the watchdog armed on it.
    pub fn sim_shaker(&mut self) -> Result<GuardedShaker<SimInstruments>, JobError> {
        self.sim_maker().make()
    }

    /// Something that makes guarded simulated shakers for this run (one per scan rig).
    pub fn sim_maker(&self) -> SimMaker {
        SimMaker {
            config: self.config.clone(),
            seed: self.seed,
            flags: self.flags.clone(),
            heartbeat: self.heartbeat.clone(),
            sink: self.sink.clone(),
            target: self.target.clone(),
            last_stop: self.last_stop.clone(),
        }
    }

    /// Publishes the current step.
    pub fn step(&self, step: &str, trial: Option<usize>) {
        self.sink.event(Event::Step {
            uid: self.uid.clone(),
            step: step.into(),
            trial,
        });
    }

    fn journal(&self, rec: &Record) -> Result<(), JobError> {
        self.journal
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .append(rec)
            .map_err(|e| JobError::Failed(e.to_string()))
    }

    /// A safe point between trials: stops here on abort/e-stop/shutdown, waits here while
    /// paused (drive off).
    pub fn safe_point(&mut self) -> Result<(), JobError> {
        let check = |f: &RunFlags| -> Option<Stop> {
            if f.shutdown.load(std::sync::atomic::Ordering::SeqCst) {
                Some(Stop::Shutdown)
            } else if f.estop.load(std::sync::atomic::Ordering::SeqCst) {
                Some(Stop::Estop)
            } else {
                f.abort_reason().map(Stop::Abort)
            }
        };
        if let Some(s) = check(&self.flags) {
            return Err(JobError::Stopped(s));
        }
        if self.flags.pause.load(std::sync::atomic::Ordering::SeqCst) {
            self.heartbeat.kill_now();
            self.sink.event(Event::Paused {
                uid: self.uid.clone(),
                after_trials: self.finished.len(),
            });
            while self.flags.pause.load(std::sync::atomic::Ordering::SeqCst) {
                if let Some(s) = check(&self.flags) {
                    return Err(JobError::Stopped(s));
                }
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            self.sink.event(Event::Resumed {
                uid: self.uid.clone(),
            });
        }
        Ok(())
    }

    /// A trial begins (journaled, so a crash names the trial it interrupted).
    pub fn trial_started(&mut self, trial: usize, spec: Value) -> Result<(), JobError> {
        self.journal(&Record::TrialStart {
            uid: self.uid.clone(),
            trial,
        })?;
        self.sink.event(Event::TrialStarted {
            uid: self.uid.clone(),
            trial,
            spec,
        });
        Ok(())
    }

    /// A trial finished: journaled (on disk before this returns), recorded and published.
    pub fn trial_finished(
        &mut self,
        trial: usize,
        record: Value,
        total: Option<usize>,
    ) -> Result<(), JobError> {
        self.journal(&Record::Trial {
            uid: self.uid.clone(),
            trial,
            record: record.clone(),
        })?;
        self.finished.push(record.clone());
        self.sink.record(super::sink::RecItem::Trial {
            trial,
            record: record.clone(),
        });
        self.sink.event(Event::TrialFinished {
            uid: self.uid.clone(),
            trial,
            record,
            total,
        });
        Ok(())
    }
}

/// Makes guarded simulated shakers for one run.
#[derive(Clone)]
pub struct SimMaker {
    config: Arc<Config>,
    seed: u64,
    flags: Arc<RunFlags>,
    heartbeat: Arc<Heartbeat>,
    sink: Sink,
    target: Arc<Target>,
    last_stop: Arc<Mutex<Option<Stop>>>,
}

impl SimMaker {
    pub fn sink(&self) -> &Sink {
        &self.sink
    }

    /// Why a shaker made here stopped its drive, if one did.
    pub fn stopped(&self) -> Option<Stop> {
        self.last_stop.lock().ok().and_then(|s| s.clone())
    }

    pub fn make(&self) -> Result<GuardedShaker<SimInstruments>, JobError> {
        let BackendConfig::Sim(sim) = &self.config.backend else {
            return Err(JobError::Failed(
                "this protocol runs on the simulated backend only".into(),
            ));
        };
        let inner = sim_instruments(sim.seed ^ self.seed)?;
        let pacing = (sim.speed == SimSpeed::Realtime).then_some(Pacing {
            factor: sim.pace_factor,
        });
        let g = GuardedShaker::new(
            inner,
            self.flags.clone(),
            self.heartbeat.clone(),
            self.sink.clone(),
            self.target.clone(),
            GuardLimits {
                band_fraction: self.config.safety.gamma_band_fraction,
                band_updates: self.config.safety.gamma_band_updates,
                accel_every: self.config.recorder.accel_every,
            },
            pacing,
        );
        self.heartbeat.arm(Some(g.kill_switch()));
        Ok(g.with_stop_note(self.last_stop.clone()))
    }
}

/// The simulated instruments: the control branch's simulated shaker (default parameters: 10 kS/s,
/// 500-sample blocks, i.e. one control update per 50 ms of virtual time).
pub type SimInstruments = shaker_sim::shaker::SimShaker;

fn sim_instruments(seed: u64) -> Result<SimInstruments, JobError> {
    shaker_sim::shaker::SimShaker::new(shaker_sim::shaker::ShakerParams::default(), seed)
        .map_err(|e| JobError::Failed(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hold_files_parse_and_errors_name_line_and_field() {
        let p = Protocol::parse(
            "[hold]\nfreq_hz = 80.0\ngamma_g = [0.5, 0.9]\nhold_s = 1.0\n",
            Some("h.toml"),
        )
        .unwrap();
        assert_eq!(p.total_trials(), Some(2));
        let e = Protocol::parse(
            "[hold]\nfreq_hz = 80.0\ngamma_g = [0.5]\nhold_s = 1.0\nhodl = 2\n",
            Some("h.toml"),
        )
        .unwrap_err();
        assert!(e.contains("h.toml:5") && e.contains("hodl"), "{e}");
        let e = Protocol::parse(
            "[hold]\nfreq_hz = 80.0\ngamma_g = [0.5, -1]\nhold_s = 1.0\n",
            Some("h.toml"),
        )
        .unwrap_err();
        assert!(e.contains("gamma_g[1]"), "{e}");
        assert!(Protocol::parse("x = 1", None).is_err());
        let p = Protocol::parse(
            "[hold]\nfreq_hz = 80.0\ngamma_g = [0.5, 4.0]\nhold_s = 1.0\n",
            None,
        )
        .unwrap();
        let e = p.check_limits(&SafetyConfig::default()).unwrap_err();
        assert!(
            e.contains("gamma_g[1]") && e.contains("safe maximum"),
            "{e}"
        );
    }
}
