//! `[hold]`: a list of Γ set points at one frequency, each approached from below through the
//! control loop, held and measured (the daemon's own calibration protocol). Runs on either
//! backend.

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use shaker_control::ControlConfig;
use shaker_drivers::{Accelerometer, DriveSource};

use super::errors::toml_error;
use crate::rig::instruments::serial_shaker;
use crate::rig::serial::loop_settings;
use crate::rig::setpoint::{LawError, SetpointLaw};
use crate::rig::sim::guarded::GuardedSimShakers;
use crate::service::config::{BackendConfig, SafetyConfig};
use crate::service::guard::{GuardedShaker, Stop};
use crate::service::job::Job;
use crate::service::run_ctx::{JobError, RunCtx};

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

impl HoldProtocol {
    /// Parses a `[hold]` file; errors name the file, the line and the field.
    pub fn parse(text: &str, name: &str) -> Result<Self, String> {
        let f: HoldFile = toml::from_str(text).map_err(|e| toml_error(name, text, &e))?;
        f.hold.validate().map_err(|e| format!("{name}: {e}"))?;
        Ok(f.hold)
    }

    fn check(&self, safety: &SafetyConfig) -> Result<(), String> {
        for (i, g) in self.gamma_g.iter().enumerate() {
            if *g > safety.max_gamma_g {
                return Err(format!(
                    "hold.gamma_g[{i}] = {g} g exceeds the shaker's safe maximum {} g",
                    safety.max_gamma_g
                ));
            }
        }
        Ok(())
    }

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

    /// On the instruments the loop is fed the lock-in's readings, on the simulator the
    /// accelerometer's blocks: the same loop either way ([`SetpointLaw`]).
    fn run_any(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        if let BackendConfig::Serial(cfg) = ctx.config.backend.clone() {
            let mut shaker = serial_shaker(&ctx.guard_maker(), &cfg)?;
            let law = Law {
                base: loop_settings(&cfg),
                update: SetpointLaw::update_lockin,
            };
            return self.run_on(ctx, &mut shaker, &law);
        }
        let mut shaker = GuardedSimShakers::new(ctx.guard_maker(), ctx.seed)?.make()?;
        let law = Law {
            base: ControlConfig::default(),
            update: SetpointLaw::update,
        };
        self.run_on(ctx, &mut shaker, &law)
    }

    fn run_on<S: DriveSource + Accelerometer>(
        &self,
        ctx: &mut RunCtx,
        shaker: &mut GuardedShaker<S>,
        law: &Law<S>,
    ) -> Result<Value, JobError> {
        let total = self.gamma_g.len();
        let start = ctx.finished().len();
        for (i, &gamma) in self.gamma_g.iter().enumerate().skip(start) {
            ctx.safe_point()?;
            ctx.trial_started(i, json!({"freq_hz": self.freq_hz, "gamma_g": gamma}))?;
            let rec = hold_one(ctx, shaker, law, i, self, gamma)?;
            ctx.trial_finished(i, rec, Some(total))?;
        }
        Ok(json!({"kind": "hold", "trials": ctx.finished()}))
    }
}

/// The loop's settings and its entry for the backend's measurements.
struct Law<S> {
    base: ControlConfig,
    update: fn(&mut SetpointLaw, &mut GuardedShaker<S>) -> Result<f64, LawError>,
}

/// Approach Γ from below, hold, measure, switch off.
fn hold_one<S: DriveSource + Accelerometer>(
    ctx: &mut RunCtx,
    sh: &mut GuardedShaker<S>,
    how: &Law<S>,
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
    let mut law = SetpointLaw::with_config(how.base.clone());
    let update = how.update;
    ctx.step("set_gamma", Some(trial));
    let block_s = sh.block_duration_s();
    // The loop ramps its setpoint to Γ at the protocol's rate, approaching from below.
    law.ramp_rate_g_per_s = Some(p.ramp_g_per_s);
    law.set_target(sh, p.freq_hz, gamma)
        .map_err(|e| err(sh, e))?;
    // Until the loop holds the target (bounded: a loop that cannot get there is a failure).
    let mut waited = 0;
    while !law.at_target() {
        update(&mut law, sh).map_err(|e| err(sh, e))?;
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
        update(&mut law, sh).map_err(|e| err(sh, e))?;
    }
    ctx.step("hold", Some(trial));
    let n_hold = (p.hold_s / block_s).ceil().max(1.0) as usize;
    let mut measured = Vec::with_capacity(n_hold);
    for _ in 0..n_hold {
        measured.push(update(&mut law, sh).map_err(|e| err(sh, e))?);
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

impl Job for HoldProtocol {
    fn kind(&self) -> &'static str {
        "hold"
    }
    fn check_limits(&self, safety: &SafetyConfig) -> Result<(), String> {
        self.check(safety)
    }
    fn total_trials(&self) -> Option<usize> {
        Some(self.gamma_g.len())
    }
    fn run(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        self.run_any(ctx)
    }
}
