//! The front-velocity protocol: β at a list of (f, Γ) points, measured through the camera.
//!
//! For each point of a [`FrontVelocityFile`] (`examples/front-velocity.toml`) the protocol
//! quenches, brings Γ to the point from below through the loop, lets it settle, kicks the
//! layer, then films it for `observe_s` with the rig's camera ([`CameraRig`]) and hands the
//! frames to the phase detector ([`crate::beta_fit::FrontTracker`], which skips missing and
//! refused frames and never differences across a gap). The area/perimeter series is fitted by
//! [`crate::beta_fit::fit_beta`] (dA/dt = β P, 11-point running average) → β ± its error, or the
//! reason there is no β (the gas died, or filled the plate before enough points fell in the fit
//! range). Every step of every point is checked against the limits before anything moves.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use shaker_drivers::Frame;

use crate::beta_fit::{BetaConfig, FrontSample, FrontTracker, fit_beta};
use crate::file::{ApproachSettings, FileError, QuenchSettings, SimSettings, line_of, span_of};
use crate::gas_detector::{PhaseConfig, PhaseDetector, PhaseError};
use crate::rig::{Rig, RigError};
use crate::steps::{LimitError, Limits, PerturbKick, Quench, Step, check_steps};

/// A rig with a camera looking down on the plate.
pub trait CameraRig: Rig {
    /// A frame of the whole plate now (rig time); `Err` is a frame that did not come.
    fn capture_frame(&mut self) -> Result<Frame, RigError>;
    /// Frames per second the camera delivers.
    fn frame_rate_hz(&self) -> f64;
    /// Plate radius (mm), the plate centred in the image: sets the wall exclusion and the
    /// paper's fit range scaled to the plate.
    fn plate_radius_mm(&self) -> f64;
    /// Switches the camera's frame rate (the paper's slow camera runs at 2 frames/s, its fast
    /// one at 30–60); a camera with a fixed rate refuses.
    fn set_frame_rate_hz(&mut self, _fps: f64) -> Result<(), RigError> {
        Err(RigError::Unsupported {
            what: "changing the camera's frame rate",
        })
    }
}

/// One (f, Γ) point of the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontPoint {
    pub freq_hz: f64,
    pub accel_g: f64,
    /// Camera frame rate for this point (frames/s); unset = the rig's. A fast front needs a
    /// fast camera, so that enough frames fall inside the fit range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame_rate_hz: Option<f64>,
}

/// The β fit's settings; unset fields take the paper's values scaled to the plate.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FitSettings {
    pub window: Option<usize>,
    pub min_area_cm2: Option<f64>,
    pub max_area_cm2: Option<f64>,
}

/// A front-velocity protocol as users write it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontVelocityFile {
    #[serde(default = "default_name")]
    pub name: String,
    pub points: Vec<FrontPoint>,
    #[serde(default = "Limits::lab")]
    pub limits: Limits,
    #[serde(default)]
    pub quench: QuenchSettings,
    #[serde(default)]
    pub approach: ApproachSettings,
    /// The kick that starts the front (after the approach has settled).
    pub perturb: PerturbKick,
    /// How long the camera films after the kick (s).
    #[serde(default = "default_observe_s")]
    pub observe_s: f64,
    #[serde(default)]
    pub fit: FitSettings,
    /// Phase-detector settings (threshold, closing radius, minimum region, bad-frame limits).
    #[serde(default)]
    pub phase: PhaseConfig,
    #[serde(default)]
    pub sim: Option<SimSettings>,
}

fn default_name() -> String {
    "front-velocity".into()
}
fn default_observe_s() -> f64 {
    30.0
}

/// Why the protocol stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrontProtocolError {
    #[error(transparent)]
    File(#[from] FileError),
    #[error(transparent)]
    Limit(#[from] LimitError),
    #[error("rig: {0}")]
    Rig(#[from] RigError),
    #[error("phase detector: {0}")]
    Phase(#[from] PhaseError),
}

/// β at one point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrontPointResult {
    pub freq_hz: f64,
    pub accel_g: f64,
    pub frame_rate_hz: f64,
    /// Front velocity (cm/s), if it could be fitted.
    pub beta_cm_per_s: Option<f64>,
    pub beta_err_cm_per_s: Option<f64>,
    /// Smoothed points inside the fit range.
    pub beta_points: usize,
    /// Why there is no β.
    pub beta_error: Option<String>,
    /// Frame pairs measured and frames skipped (missing or refused).
    pub pairs_measured: usize,
    pub frames_skipped: usize,
    pub max_area_cm2: f64,
    pub final_area_cm2: f64,
    pub fit_range_cm2: [f64; 2],
    /// Rig time at the kick (s).
    pub perturbed_at_s: f64,
    /// Area and perimeter after the kick (t from the kick).
    pub series: Vec<FrontSample>,
}

impl FrontVelocityFile {
    /// The steps of one point up to the end of the observation (for the limit check).
    pub fn steps(&self, p: &FrontPoint) -> Vec<Step> {
        vec![
            Step::Quench(self.quench_at(p.freq_hz)),
            Step::SetAccel {
                freq_hz: p.freq_hz,
                accel_g: p.accel_g,
                approach_rate_g_per_s: self.approach.rate_g_per_s,
            },
            Step::Wait {
                duration_s: self.approach.settle_s,
            },
            Step::Perturb {
                x_cm: self.perturb.x_cm,
                y_cm: self.perturb.y_cm,
                speed_m_per_s: self.perturb.speed_m_per_s,
            },
            Step::Wait {
                duration_s: self.observe_s,
            },
            Step::DriveOff,
        ]
    }

    fn quench_at(&self, freq_hz: f64) -> Quench {
        Quench {
            freq_hz,
            accel_g: self.quench.accel_g,
            duration_s: self.quench.duration_s,
            settle_max_s: self.quench.settle_max_s,
        }
    }

    /// Checks every point's steps against the tighter of the file's and the rig's limits.
    pub fn check(&self, rig_limits: &Limits) -> Result<(), LimitError> {
        let lim = self.limits.tighter(rig_limits);
        for (i, p) in self.points.iter().enumerate() {
            check_steps(
                &self.steps(p),
                &lim,
                &format!("points[{i}] ({} Hz, {} g): ", p.freq_hz, p.accel_g),
            )?;
        }
        Ok(())
    }
}

/// Parses a front-velocity file's text (`file` is used in errors only) and checks it against
/// the rig's limits; errors name the file, the line and the field.
pub fn parse_front_velocity(
    text: &str,
    file: &Path,
    rig_limits: &Limits,
) -> Result<FrontVelocityFile, FileError> {
    let at = |line, field: Option<String>, message: String| FileError {
        file: file.to_path_buf(),
        line,
        field,
        message,
    };
    let de = toml::Deserializer::parse(text).map_err(|e| {
        at(
            e.span().map(|s| line_of(text, s.start)),
            None,
            e.message().into(),
        )
    })?;
    let f: FrontVelocityFile = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let line = e
            .inner()
            .span()
            .map(|s| line_of(text, s.start))
            .or_else(|| span_of(text, &path).map(|s| line_of(text, s.start)));
        at(
            line,
            (path != ".").then_some(path),
            e.inner().message().into(),
        )
    })?;
    if f.points.is_empty() {
        return Err(at(
            span_of(text, "points").map(|s| line_of(text, s.start)),
            Some("points".into()),
            "no (f, Γ) points".into(),
        ));
    }
    for (i, p) in f.points.iter().enumerate() {
        if let Some(fps) = p.frame_rate_hz
            && !(fps.is_finite() && fps > 0.0 && fps <= 60.0)
        {
            let field = format!("points[{i}].frame_rate_hz");
            return Err(at(
                span_of(text, &field).map(|s| line_of(text, s.start)),
                Some(field),
                format!("must be in (0, 60] frames/s, got {fps}"),
            ));
        }
    }
    if !(f.observe_s.is_finite() && f.observe_s > 0.0) {
        return Err(at(
            span_of(text, "observe_s").map(|s| line_of(text, s.start)),
            Some("observe_s".into()),
            format!("must be positive, got {}", f.observe_s),
        ));
    }
    if let Err(e) = PhaseDetector::new(f.phase.clone()) {
        return Err(at(
            span_of(text, "phase").map(|s| line_of(text, s.start)),
            Some("phase".into()),
            e.to_string(),
        ));
    }
    f.check(rig_limits).map_err(|e| {
        let i = e
            .context
            .strip_prefix("points[")
            .and_then(|s| s.split(']').next())
            .unwrap_or("0");
        let field = format!("points[{i}]");
        at(
            span_of(text, &field).map(|s| line_of(text, s.start)),
            Some(field),
            e.to_string(),
        )
    })?;
    Ok(f)
}

/// Reads, parses and checks a front-velocity file. Nothing has moved when this fails.
pub fn load_front_velocity(
    path: &Path,
    rig_limits: &Limits,
) -> Result<FrontVelocityFile, FileError> {
    let text = std::fs::read_to_string(path).map_err(|e| FileError {
        file: path.to_path_buf(),
        line: None,
        field: None,
        message: format!("cannot read: {e}"),
    })?;
    parse_front_velocity(&text, path, rig_limits)
}

/// The scene file of the `[sim]` section, relative to the protocol file.
pub fn sim_scene(file: &FrontVelocityFile, path: &Path) -> Option<PathBuf> {
    let s = file.sim.as_ref()?;
    Some(match path.parent() {
        Some(dir) if s.scene.is_relative() => dir.join(&s.scene),
        _ => s.scene.clone(),
    })
}

/// Measures β at one point (the rig's limits are checked first).
pub fn measure_point<R: CameraRig + ?Sized>(
    rig: &mut R,
    file: &FrontVelocityFile,
    p: &FrontPoint,
) -> Result<FrontPointResult, FrontProtocolError> {
    let lim = file.limits.tighter(&rig.limits());
    check_steps(&file.steps(p), &lim, "front-velocity point: ")?;
    if let Some(fps) = p.frame_rate_hz {
        rig.set_frame_rate_hz(fps)?;
    }
    let fps = rig.frame_rate_hz();
    let plate_r_mm = rig.plate_radius_mm();
    let detector = PhaseDetector::new(PhaseConfig {
        plate_radius_mm: Some(plate_r_mm),
        // A pair further apart than 1.5 frame intervals has a frame missing in between.
        max_dt_s: Some(1.5 / fps),
        ..file.phase.clone()
    })?;
    let res = film_point(rig, file, p, detector, fps, plate_r_mm);
    // Drive off whatever happened.
    let off = rig.drive_off();
    let r = res?;
    off?;
    Ok(r)
}

fn film_point<R: CameraRig + ?Sized>(
    rig: &mut R,
    file: &FrontVelocityFile,
    p: &FrontPoint,
    detector: PhaseDetector,
    fps: f64,
    plate_r_mm: f64,
) -> Result<FrontPointResult, FrontProtocolError> {
    rig.quench(&file.quench_at(p.freq_hz))?;
    rig.set_accel_from_below(p.freq_hz, p.accel_g, file.approach.rate_g_per_s)?;
    rig.advance(file.approach.settle_s)?;
    rig.perturb(&file.perturb)?;
    let t0 = rig.time_s();
    let mut tracker = FrontTracker::new(detector);
    let dt = 1.0 / fps;
    let n = (file.observe_s * fps).round() as usize;
    for i in 0..=n {
        let capture = rig.capture_frame();
        tracker.push(capture);
        if i < n {
            rig.advance(dt)?;
        }
    }
    let series: Vec<FrontSample> = tracker
        .samples()
        .into_iter()
        .map(|s| FrontSample {
            t_s: s.t_s - t0,
            ..s
        })
        .collect();
    let plate_area_cm2 = std::f64::consts::PI * (plate_r_mm / 10.0).powi(2);
    let mut cfg = BetaConfig::for_plate_area(plate_area_cm2);
    if let Some(w) = file.fit.window {
        cfg.window = w;
    }
    if let Some(v) = file.fit.min_area_cm2 {
        cfg.min_area_cm2 = v;
    }
    if let Some(v) = file.fit.max_area_cm2 {
        cfg.max_area_cm2 = v;
    }
    let fit = fit_beta(&series, &cfg);
    Ok(FrontPointResult {
        freq_hz: p.freq_hz,
        accel_g: p.accel_g,
        frame_rate_hz: fps,
        beta_cm_per_s: fit.as_ref().ok().map(|f| f.beta_cm_per_s),
        beta_err_cm_per_s: fit.as_ref().ok().map(|f| f.beta_err_cm_per_s),
        beta_points: fit.as_ref().map(|f| f.points_used).unwrap_or(0),
        beta_error: fit.as_ref().err().map(|e| e.to_string()),
        pairs_measured: tracker.measured().len(),
        frames_skipped: tracker.skipped().len(),
        max_area_cm2: series.iter().map(|s| s.area_cm2).fold(0.0, f64::max),
        final_area_cm2: series.last().map_or(0.0, |s| s.area_cm2),
        fit_range_cm2: [cfg.min_area_cm2, cfg.max_area_cm2],
        perturbed_at_s: t0,
        series,
    })
}

/// Runs every point in order; `on_point` sees each result as it is finished.
pub fn run_front_velocity<R: CameraRig + ?Sized>(
    rig: &mut R,
    file: &FrontVelocityFile,
    mut on_point: impl FnMut(&FrontPointResult),
) -> Result<Vec<FrontPointResult>, FrontProtocolError> {
    file.check(&rig.limits())?;
    let mut out = Vec::with_capacity(file.points.len());
    for p in &file.points {
        let r = measure_point(rig, file, p)?;
        on_point(&r);
        out.push(r);
    }
    Ok(out)
}

pub mod growth;

#[cfg(test)]
mod tests;
