//! Front-velocity files in the queue (`examples/front-velocity.toml`): the protocols crate's
//! front-velocity protocol ([`shaker_protocols::front_velocity`]) on the instrument rig, filmed by
//! the camera of `[backend.camera]`. Each (f, Γ) point is one trial: journaled and recorded when
//! it is done, with the safe point (pause, abort) between points. Every point ends with the
//! drive off; a fault (a lost camera, an instrument, the guard) switches it off and ends the run
//! with the reason. On the simulated backend the same protocol runs in virtual time with
//! `shaker front --backend sim`.

use std::path::Path;

use serde_json::{Value, json};
use shaker_protocols::front_velocity::{
    FrontProtocolError, FrontVelocityFile, measure_point, parse_front_velocity,
};
use shaker_protocols::rig::Rig;
use shaker_protocols::steps::{Limits, Observable};

use super::errors::rig_job_error;
use super::scan::check_serial_observable;
use crate::rig::instruments::serial_shaker;
use crate::rig::limits::daemon_limits;
use crate::rig::serial::SerialRig;
use crate::service::config::{BackendConfig, SafetyConfig};
use crate::service::job::Job;
use crate::service::run_ctx::{JobError, RunCtx};

/// A parsed front-velocity file.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontProtocol {
    pub file: FrontVelocityFile,
}

impl FrontProtocol {
    /// Parses the file (errors name the file, the line and the field), checked against the
    /// lab's limits; the shaker's are checked by [`Job::check_limits`].
    pub fn parse(text: &str, path: &str) -> Result<Self, String> {
        let file = parse_front_velocity(text, Path::new(path), &Limits::lab())
            .map_err(|e| e.to_string())?;
        Ok(Self { file })
    }

    /// Whether the file can run on `backend`: the instrument rig with its camera (the daemon
    /// runs front-velocity files on the instruments only).
    pub fn check_backend(&self, backend: &BackendConfig) -> Result<(), String> {
        match backend {
            BackendConfig::Serial(cfg) => {
                check_serial_observable(cfg, Observable::PhaseDetector, "front-velocity file")
            }
            BackendConfig::Sim(_) => Err(
                "a front-velocity file runs in the daemon on the instruments ([backend] kind = \
                 \"serial\"); on the simulator run `shaker front FILE --backend sim`"
                    .into(),
            ),
        }
    }

    fn run_points(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        self.check_backend(&ctx.config.backend)
            .map_err(JobError::Failed)?;
        let BackendConfig::Serial(cfg) = ctx.config.backend.clone() else {
            return Err(JobError::Failed("not the serial backend".into()));
        };
        let sh = serial_shaker(&ctx.guard_maker(), &cfg)?;
        let mut rig = SerialRig::for_run(sh, &cfg, ctx.config.safety.max_gamma_g, &ctx.sink)
            .map_err(|e| JobError::Failed(e.to_string()))?;
        let mut points = Vec::with_capacity(self.file.points.len());
        let total = Some(self.file.points.len());
        for (i, p) in self.file.points.iter().enumerate() {
            if let Err(e) = ctx.safe_point() {
                let _ = rig.shutdown();
                return Err(e);
            }
            ctx.trial_started(i, json!({"freq_hz": p.freq_hz, "accel_g": p.accel_g}))?;
            ctx.step("front-velocity point", Some(i));
            // measure_point switches the drive off at the end of the point, whatever happened.
            let result = measure_point(&mut rig, &self.file, p);
            let off = rig.shutdown();
            let r = match (result, off) {
                (Ok(r), Ok(())) => r,
                (Ok(_), Err(off)) => {
                    return Err(JobError::Failed(format!("point {i}: {off}")));
                }
                (Err(FrontProtocolError::Rig(e)), _) => {
                    return Err(rig_job_error(rig.stopped().cloned(), e));
                }
                (Err(e), off) => {
                    let off = off.err().map(|o| format!("; {o}")).unwrap_or_default();
                    return Err(JobError::Failed(format!("point {i}: {e}{off}")));
                }
            };
            let rec = serde_json::to_value(&r)
                .map_err(|e| JobError::Failed(format!("point {i}: its record: {e}")))?;
            points.push(rec.clone());
            ctx.trial_finished(i, rec, total)?;
        }
        Ok(json!({
            "kind": "front",
            "name": self.file.name,
            "points": points,
            "rig_time_s": rig.time_s(),
        }))
    }
}

impl Job for FrontProtocol {
    fn kind(&self) -> &'static str {
        "front"
    }
    fn check_limits(&self, safety: &SafetyConfig) -> Result<(), String> {
        self.file
            .check(&daemon_limits(safety.max_gamma_g))
            .map_err(|e| e.to_string())
    }
    fn total_trials(&self) -> Option<usize> {
        Some(self.file.points.len())
    }
    fn run(&self, ctx: &mut RunCtx) -> Result<Value, JobError> {
        self.run_points(ctx)
    }
}
