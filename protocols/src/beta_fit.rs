//! Front velocity β: dA/dt against the perimeter P(A) of the gaseous region.
//!
//! The paper finds dA/dt = β(a, f)·P(A) for areas between ~50 and 400 cm² (of 804), with both
//! dA/dt and P smoothed by a running average over 11 points, and describes A(t) after the
//! initial transient by a power law. This module holds both fits — [`fit_beta`] and
//! [`fit_growth_law`] — and a [`FrontTracker`] that turns a stream of camera frames (some of
//! them missing or bad) into the area/perimeter series they need, never differencing across a
//! missing or refused frame.

use shaker_drivers::Frame;

use crate::gas_detector::{GasRegion, PhaseDetector};

/// One point of a front measurement.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrontSample {
    pub t_s: f64,
    pub area_cm2: f64,
    pub perimeter_cm: f64,
}

impl From<&GasRegion> for FrontSample {
    fn from(g: &GasRegion) -> Self {
        Self {
            t_s: g.t_s,
            area_cm2: g.area_cm2,
            perimeter_cm: g.perimeter_cm,
        }
    }
}

/// Settings of the β fit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BetaConfig {
    /// Running-average window (points), odd; the paper uses 11.
    pub window: usize,
    /// Only smoothed points with area in [min_area_cm2, max_area_cm2] enter the fit (the paper:
    /// ~50–400 cm² of its 804 cm² plate, after the dense front has formed and before the wall
    /// limits growth).
    pub min_area_cm2: f64,
    pub max_area_cm2: f64,
}

impl BetaConfig {
    /// The paper's window and area range, scaled to a plate of the given area.
    pub fn for_plate_area(plate_area_cm2: f64) -> Self {
        Self {
            window: 11,
            min_area_cm2: plate_area_cm2 * 50.0 / 804.0,
            max_area_cm2: plate_area_cm2 * 400.0 / 804.0,
        }
    }
}

/// A smoothed point of the dA/dt-against-P relation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RatePoint {
    pub t_s: f64,
    pub area_cm2: f64,
    pub perimeter_cm: f64,
    pub dadt_cm2_per_s: f64,
    /// Whether the point is inside the fit's area range.
    pub fitted: bool,
}

/// The front velocity from a run.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BetaFit {
    /// Slope of dA/dt = β P through the origin (cm/s).
    pub beta_cm_per_s: f64,
    /// Standard error of the slope, inflated by √window for the correlation the running average
    /// puts between neighbouring points (cm/s).
    pub beta_err_cm_per_s: f64,
    /// Points inside the area range.
    pub points_used: usize,
    /// All smoothed points (for plotting).
    pub points: Vec<RatePoint>,
}

/// Power-law growth A = A₁ (t − t₀)^n.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GrowthLaw {
    pub exponent: f64,
    pub exponent_err: f64,
    /// A at t − t₀ = 1 s (cm²).
    pub prefactor_cm2: f64,
    pub t0_s: f64,
    pub points_used: usize,
}

/// Why a fit could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("running-average window {0} must be odd and at least 1")]
    Window(usize),
    #[error("sample {index} (t = {t_s} s) is not finite")]
    NonFinite { index: usize, t_s: f64 },
    #[error("sample times must increase: sample {index} at t = {t_s} s")]
    TimeOrder { index: usize, t_s: f64 },
    #[error(
        "too few points in the area range {min_area_cm2}–{max_area_cm2} cm²: {got}, need {needed}"
    )]
    TooFewPoints {
        got: usize,
        needed: usize,
        min_area_cm2: f64,
        max_area_cm2: f64,
    },
    #[error("the perimeter is zero at every fitted point")]
    NoPerimeter,
}

/// Centred running average over `window` points; only full windows (length n − window + 1).
pub fn running_average(xs: &[f64], window: usize) -> Vec<f64> {
    if window == 0 || xs.len() < window {
        return Vec::new();
    }
    xs.windows(window)
        .map(|w| w.iter().sum::<f64>() / window as f64)
        .collect()
}

fn check_samples(samples: &[FrontSample]) -> Result<(), FitError> {
    for (index, s) in samples.iter().enumerate() {
        if !(s.t_s.is_finite() && s.area_cm2.is_finite() && s.perimeter_cm.is_finite()) {
            return Err(FitError::NonFinite { index, t_s: s.t_s });
        }
        if index > 0 && s.t_s <= samples[index - 1].t_s {
            return Err(FitError::TimeOrder { index, t_s: s.t_s });
        }
    }
    Ok(())
}

/// Fits dA/dt = β P(A): dA/dt by central differences of A (actual sample times, so gaps from
/// missing frames are handled), dA/dt, P and A smoothed by the running average, and β the
/// least-squares slope through the origin of the smoothed points whose area is in range.
pub fn fit_beta(samples: &[FrontSample], cfg: &BetaConfig) -> Result<BetaFit, FitError> {
    let w = cfg.window;
    if w == 0 || w.is_multiple_of(2) {
        return Err(FitError::Window(w));
    }
    check_samples(samples)?;
    let too_few = |got| FitError::TooFewPoints {
        got,
        needed: 3,
        min_area_cm2: cfg.min_area_cm2,
        max_area_cm2: cfg.max_area_cm2,
    };
    if samples.len() < w + 2 {
        return Err(too_few(0));
    }
    let inner = &samples[1..samples.len() - 1];
    let dadt: Vec<f64> = samples
        .windows(3)
        .map(|s| (s[2].area_cm2 - s[0].area_cm2) / (s[2].t_s - s[0].t_s))
        .collect();
    let pick = |f: fn(&FrontSample) -> f64| inner.iter().map(f).collect::<Vec<_>>();
    let t = running_average(&pick(|s| s.t_s), w);
    let a = running_average(&pick(|s| s.area_cm2), w);
    let p = running_average(&pick(|s| s.perimeter_cm), w);
    let r = running_average(&dadt, w);
    let points: Vec<RatePoint> = (0..t.len())
        .map(|i| RatePoint {
            t_s: t[i],
            area_cm2: a[i],
            perimeter_cm: p[i],
            dadt_cm2_per_s: r[i],
            fitted: a[i] >= cfg.min_area_cm2 && a[i] <= cfg.max_area_cm2,
        })
        .collect();
    let used: Vec<&RatePoint> = points.iter().filter(|q| q.fitted).collect();
    let m = used.len();
    if m < 3 {
        return Err(too_few(m));
    }
    let sxx: f64 = used.iter().map(|q| q.perimeter_cm * q.perimeter_cm).sum();
    if sxx <= 0.0 {
        return Err(FitError::NoPerimeter);
    }
    let sxy: f64 = used.iter().map(|q| q.perimeter_cm * q.dadt_cm2_per_s).sum();
    let beta = sxy / sxx;
    let ssr: f64 = used
        .iter()
        .map(|q| (q.dadt_cm2_per_s - beta * q.perimeter_cm).powi(2))
        .sum();
    // Neighbouring smoothed points share window−1 of their window samples, so only about
    // m/window of them are independent: inflate the textbook error by √window (at most √m).
    let inflate = (w.min(m) as f64).sqrt();
    let err = (ssr / (m - 1) as f64 / sxx).sqrt() * inflate;
    Ok(BetaFit {
        beta_cm_per_s: beta,
        beta_err_cm_per_s: err,
        points_used: m,
        points,
    })
}

/// Fits A = A₁ (t − t₀)^n by least squares on log A against log(t − t₀), over samples with
/// t > t₀ and area in [min_area_cm2, max_area_cm2].
pub fn fit_growth_law(
    samples: &[FrontSample],
    t0_s: f64,
    min_area_cm2: f64,
    max_area_cm2: f64,
) -> Result<GrowthLaw, FitError> {
    check_samples(samples)?;
    let pts: Vec<(f64, f64)> = samples
        .iter()
        .filter(|s| {
            s.t_s > t0_s
                && s.area_cm2 > 0.0
                && s.area_cm2 >= min_area_cm2
                && s.area_cm2 <= max_area_cm2
        })
        .map(|s| ((s.t_s - t0_s).ln(), s.area_cm2.ln()))
        .collect();
    let m = pts.len();
    if m < 3 {
        return Err(FitError::TooFewPoints {
            got: m,
            needed: 3,
            min_area_cm2,
            max_area_cm2,
        });
    }
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / m as f64;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / m as f64;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    if sxx <= 0.0 {
        return Err(FitError::TooFewPoints {
            got: 1,
            needed: 3,
            min_area_cm2,
            max_area_cm2,
        });
    }
    let n = sxy / sxx;
    let c = my - n * mx;
    let ssr: f64 = pts.iter().map(|p| (p.1 - c - n * p.0).powi(2)).sum();
    let err = if m > 2 {
        (ssr / (m - 2) as f64 / sxx).sqrt()
    } else {
        f64::NAN
    };
    Ok(GrowthLaw {
        exponent: n,
        exponent_err: err,
        prefactor_cm2: c.exp(),
        t0_s,
        points_used: m,
    })
}

/// What became of one frame offered to a [`FrontTracker`].
#[derive(Debug, Clone, PartialEq)]
pub enum FrameOutcome {
    /// The frame and its predecessor gave a measurement.
    Measured(GasRegion),
    /// The first good frame (or the first after a gap): kept as the reference for the next.
    Reference,
    /// The frame was missing or refused; no area is reported for it, and the next good frame
    /// starts a new pair.
    Skipped(String),
}

/// Pairs consecutive frames into gas-region measurements, skipping missing and bad frames.
#[derive(Debug)]
pub struct FrontTracker {
    detector: PhaseDetector,
    prev: Option<Frame>,
    measured: Vec<GasRegion>,
    skipped: Vec<String>,
}

impl FrontTracker {
    pub fn new(detector: PhaseDetector) -> Self {
        Self {
            detector,
            prev: None,
            measured: Vec::new(),
            skipped: Vec::new(),
        }
    }

    pub fn detector(&self) -> &PhaseDetector {
        &self.detector
    }

    /// Offers the next capture (an `Err` is a frame the camera did not deliver).
    pub fn push<E: std::fmt::Display>(&mut self, capture: Result<Frame, E>) -> FrameOutcome {
        let frame = match capture {
            Ok(f) => f,
            Err(e) => {
                self.prev = None;
                return self.skip(format!("missing frame: {e}"));
            }
        };
        if let Err(e) = self.detector.check_frame(&frame) {
            self.prev = None;
            return self.skip(e.to_string());
        }
        let Some(prev) = self.prev.replace(frame) else {
            return FrameOutcome::Reference;
        };
        let Some(cur) = self.prev.as_ref() else {
            return FrameOutcome::Reference;
        };
        match self.detector.detect(&prev, cur) {
            Ok(g) => {
                self.measured.push(g);
                FrameOutcome::Measured(g)
            }
            Err(e) => self.skip(e.to_string()),
        }
    }

    fn skip(&mut self, why: String) -> FrameOutcome {
        self.skipped.push(why.clone());
        FrameOutcome::Skipped(why)
    }

    /// All measurements so far, in order.
    pub fn measured(&self) -> &[GasRegion] {
        &self.measured
    }

    /// Reasons for every skipped frame, in order.
    pub fn skipped(&self) -> &[String] {
        &self.skipped
    }

    /// The measurements as fit input.
    pub fn samples(&self) -> Vec<FrontSample> {
        self.measured.iter().map(FrontSample::from).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, Normal};

    /// A circular front growing at constant speed: A = π r², P = 2π r, so dA/dt = β P exactly.
    fn circle(
        beta: f64,
        r0: f64,
        dt: f64,
        n: usize,
        noise_rel: f64,
        seed: u64,
    ) -> Vec<FrontSample> {
        let mut rng = StdRng::seed_from_u64(seed);
        let nd = Normal::new(0.0, 1.0).unwrap();
        (0..n)
            .map(|i| {
                let t = i as f64 * dt;
                let r = r0 + beta * t;
                let e: f64 = nd.sample(&mut rng);
                let f: f64 = nd.sample(&mut rng);
                FrontSample {
                    t_s: t,
                    area_cm2: std::f64::consts::PI * r * r * (1.0 + noise_rel * e),
                    perimeter_cm: 2.0 * std::f64::consts::PI * r * (1.0 + noise_rel * f),
                }
            })
            .collect()
    }

    const WIDE: BetaConfig = BetaConfig {
        window: 11,
        min_area_cm2: 0.0,
        max_area_cm2: 1e9,
    };

    #[test]
    fn running_average_of_a_line_is_the_line() {
        let xs: Vec<f64> = (0..20).map(|i| 2.0 * i as f64 + 1.0).collect();
        let r = running_average(&xs, 11);
        assert_eq!(r.len(), 10);
        for (i, v) in r.iter().enumerate() {
            assert!((v - xs[i + 5]).abs() < 1e-12);
        }
        assert!(running_average(&xs, 21).is_empty());
    }

    #[test]
    fn exact_circle_gives_beta() {
        // Central differences of a quadratic A(t) are exact, and the running average of a line
        // is the line: β comes back to round-off, with zero error.
        let s = circle(0.3, 1.0, 0.5, 60, 0.0, 0);
        let fit = fit_beta(&s, &WIDE).unwrap();
        assert!((fit.beta_cm_per_s - 0.3).abs() < 1e-9, "{fit:?}");
        assert!(fit.beta_err_cm_per_s < 1e-9);
        assert_eq!(fit.points_used, 60 - 2 - 10);
        let g = fit_growth_law(&circle(0.3, 0.0, 0.5, 60, 0.0, 0), 0.0, 0.0, 1e9).unwrap();
        assert!((g.exponent - 2.0).abs() < 1e-9);
        assert!((g.prefactor_cm2 - std::f64::consts::PI * 0.09).abs() < 1e-9);
    }

    #[test]
    fn the_error_bar_covers_beta_about_as_often_as_it_should() {
        // With 2 % noise on A and P, the 2-σ interval should contain the true β in roughly 95 %
        // of runs; the √window inflation makes it conservative, so demand ≥ 85 % (and < 100 %
        // of runs within 0.2σ, i.e. the error is not absurdly large).
        let mut hits = 0;
        let mut tight = 0;
        let runs = 200;
        for seed in 0..runs {
            let s = circle(0.3, 2.0, 0.5, 80, 0.02, seed);
            let fit = fit_beta(&s, &WIDE).unwrap();
            let z = (fit.beta_cm_per_s - 0.3).abs() / fit.beta_err_cm_per_s;
            hits += (z < 2.0) as usize;
            tight += (z < 0.2) as usize;
        }
        assert!(hits as f64 >= 0.85 * runs as f64, "coverage {hits}/{runs}");
        assert!(
            tight < runs as usize / 2,
            "error bar too wide: {tight}/{runs} within 0.2σ"
        );
    }

    #[test]
    fn the_area_range_selects_points() {
        let s = circle(0.3, 1.0, 0.5, 60, 0.0, 0);
        let cfg = BetaConfig {
            window: 11,
            min_area_cm2: 20.0,
            max_area_cm2: 100.0,
        };
        let fit = fit_beta(&s, &cfg).unwrap();
        assert!(
            fit.points
                .iter()
                .filter(|p| p.fitted)
                .all(|p| p.area_cm2 >= 20.0)
        );
        assert!(fit.points_used < fit.points.len());
        let none = BetaConfig {
            min_area_cm2: 1e6,
            ..cfg
        };
        assert!(matches!(
            fit_beta(&s, &none),
            Err(FitError::TooFewPoints { got: 0, .. })
        ));
        let scaled = BetaConfig::for_plate_area(804.0);
        assert_eq!((scaled.min_area_cm2, scaled.max_area_cm2), (50.0, 400.0));
    }

    #[test]
    fn bad_series_are_refused() {
        let mut s = circle(0.3, 1.0, 0.5, 30, 0.0, 0);
        assert!(matches!(
            fit_beta(&s, &BetaConfig { window: 10, ..WIDE }),
            Err(FitError::Window(10))
        ));
        s[5].t_s = s[4].t_s;
        assert!(matches!(
            fit_beta(&s, &WIDE),
            Err(FitError::TimeOrder { index: 5, .. })
        ));
        s[5].t_s = 2.5;
        s[7].area_cm2 = f64::NAN;
        assert!(matches!(
            fit_beta(&s, &WIDE),
            Err(FitError::NonFinite { index: 7, .. })
        ));
        assert!(fit_beta(&s[..8], &WIDE).is_err());
    }

    #[test]
    fn the_tracker_never_differences_across_a_missing_or_bad_frame() {
        use crate::gas_detector::PhaseConfig;
        use shaker_sim::camera::synthetic::{amorphous_layer, displace_disk};
        use shaker_sim::camera::{CameraConfig, SimCamera};
        let (d, rp) = (1.59e-3, 0.053);
        let pos = amorphous_layer(0.5, rp, d, 1);
        let mut cam = SimCamera::new(CameraConfig::default(), rp).unwrap();
        let det = PhaseDetector::new(PhaseConfig::default()).unwrap();
        let mut tr = FrontTracker::new(det);
        let frame = |cam: &mut SimCamera, i: usize| {
            let (p, _) = displace_disk(&pos, [0.0, 0.0], 0.02, 3e-3 * (i % 2) as f64, rp, i as u64);
            cam.render(0.5 * i as f64, &p, d)
        };
        let ok = |f: Frame| Ok::<_, String>(f);
        assert_eq!(tr.push(ok(frame(&mut cam, 0))), FrameOutcome::Reference);
        assert!(matches!(
            tr.push(ok(frame(&mut cam, 1))),
            FrameOutcome::Measured(_)
        ));
        assert!(matches!(
            tr.push(Err::<Frame, _>("camera timeout".to_string())),
            FrameOutcome::Skipped(s) if s.contains("missing frame")
        ));
        // After the gap the next frame is only a reference: no pair spans the gap.
        assert_eq!(tr.push(ok(frame(&mut cam, 3))), FrameOutcome::Reference);
        let mut black = frame(&mut cam, 4);
        black.pixels.fill(0);
        assert!(matches!(
            tr.push(ok(black)),
            FrameOutcome::Skipped(s) if s.contains("all black")
        ));
        assert_eq!(tr.push(ok(frame(&mut cam, 5))), FrameOutcome::Reference);
        assert!(matches!(
            tr.push(ok(frame(&mut cam, 6))),
            FrameOutcome::Measured(_)
        ));
        assert_eq!(tr.measured().len(), 2);
        assert_eq!(tr.skipped().len(), 2);
        let ts: Vec<f64> = tr.samples().iter().map(|s| s.t_s).collect();
        assert_eq!(ts, vec![0.5, 3.0]);
        assert!(
            tr.measured()
                .iter()
                .all(|g| (g.dt_s - 0.5).abs() < 1e-12 && g.area_cm2 > 10.0)
        );
    }

    #[test]
    fn missing_samples_are_bridged_by_their_times() {
        // Drop every 7th sample (missing frames): β is still exact since the differences use
        // the actual times and A is quadratic.
        let s: Vec<FrontSample> = circle(0.3, 1.0, 0.5, 80, 0.0, 0)
            .into_iter()
            .enumerate()
            .filter(|(i, _)| i % 7 != 3)
            .map(|(_, s)| s)
            .collect();
        let fit = fit_beta(&s, &WIDE).unwrap();
        // The running average of unevenly spaced points pairs P and dA/dt at slightly
        // different effective times: allow 1 %.
        assert!((fit.beta_cm_per_s / 0.3 - 1.0).abs() < 0.01, "{fit:?}");
    }
}
