//! The simulated camera: renders the layer as the rig sees it, only when a frame is asked for.
//!
//! [`SimCamera`] looks straight down on the whole plate (512×512 pixels by default, the scale
//! chosen so the plate fills the image with a small margin: 0.65 mm/px on the paper's 32 cm
//! plate). Beads are lit from four sides, as in the paper's rig, so each bead shows four bright
//! highlights near its rim on a dark, anodised plate; the optics blur them with a Gaussian point
//! spread function, and the sensor adds Gaussian read noise from a seeded generator and clips to
//! 8 bits. Nothing is rendered until [`SimCamera::render`] (or [`Camera::capture`] on a
//! [`LayerCamera`]) asks for a frame, so a run that needs no images pays nothing.
//!
//! The simulator's ground truth for the gaseous region, which the image pipeline is checked
//! against, lives in [`truth`].

pub mod synthetic;
pub mod truth;

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;
use shaker_drivers::{Camera, Frame, error::BasicError};

pub use truth::{
    GasRegionSpec, Snapshot, TrueGas, displaced_flags, pair_moving_flags, true_gas_area_cm2,
    true_gas_region,
};

/// Settings of the simulated camera.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub width_px: u32,
    pub height_px: u32,
    /// Image scale; `None` fits the plate's diameter plus [`Self::margin_fraction`] into the
    /// smaller image side.
    pub mm_per_px: Option<f64>,
    /// Extra field of view around the plate when the scale is fitted (fraction of the diameter).
    pub margin_fraction: f64,
    /// Frames per second: the paper's slow camera runs at 2, its fast one at 30–60.
    pub frame_rate_hz: f64,
    /// Standard deviation of the sensor's read noise in digital numbers (DN).
    pub noise_dn: f64,
    /// Brightness of the plate inside the wall (DN).
    pub plate_dn: f64,
    /// Brightness outside the plate (DN).
    pub outside_dn: f64,
    /// Peak brightness of one bead's highlights as a perfectly sharp camera would see them (DN).
    pub highlight_dn: f64,
    /// Standard deviation of the optics' point spread function in pixels.
    pub psf_px: f64,
    /// Seed of the sensor noise.
    pub seed: u64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width_px: 512,
            height_px: 512,
            mm_per_px: None,
            margin_fraction: 0.04,
            frame_rate_hz: 2.0,
            noise_dn: 3.0,
            plate_dn: 14.0,
            outside_dn: 4.0,
            highlight_dn: 210.0,
            psf_px: 0.6,
            seed: 0,
        }
    }
}

/// A camera setting that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraConfigError {
    #[error("camera frame_rate_hz = {0}: must be in (0, 60] frames/s")]
    FrameRate(f64),
    #[error("camera image size {0}×{1}: both sides must be 16..=4096 pixels")]
    Size(u32, u32),
    #[error("camera mm_per_px = {0}: must be positive and finite")]
    Scale(f64),
    #[error("camera {field} = {value}: must be non-negative and finite")]
    Level { field: &'static str, value: f64 },
    #[error("plate radius {0} m: must be positive and finite")]
    PlateRadius(f64),
}

/// The simulated camera over one plate.
#[derive(Debug)]
pub struct SimCamera {
    cfg: CameraConfig,
    plate_radius_m: f64,
    mm_per_px: f64,
    /// The sensor's read noise: a fast generator (every pixel of every frame draws once).
    rng: Pcg64Mcg,
    /// Background (plate and outside) without noise, computed once.
    background: Vec<f32>,
    frames_rendered: u64,
}

impl SimCamera {
    /// A camera looking at a plate of the given radius (m), centred in the image.
    pub fn new(cfg: CameraConfig, plate_radius_m: f64) -> Result<Self, CameraConfigError> {
        if !(cfg.frame_rate_hz > 0.0 && cfg.frame_rate_hz <= 60.0) {
            return Err(CameraConfigError::FrameRate(cfg.frame_rate_hz));
        }
        let side_ok = |s: u32| (16..=4096).contains(&s);
        if !side_ok(cfg.width_px) || !side_ok(cfg.height_px) {
            return Err(CameraConfigError::Size(cfg.width_px, cfg.height_px));
        }
        if !(plate_radius_m.is_finite() && plate_radius_m > 0.0) {
            return Err(CameraConfigError::PlateRadius(plate_radius_m));
        }
        for (field, value) in [
            ("noise_dn", cfg.noise_dn),
            ("plate_dn", cfg.plate_dn),
            ("outside_dn", cfg.outside_dn),
            ("highlight_dn", cfg.highlight_dn),
            ("psf_px", cfg.psf_px),
            ("margin_fraction", cfg.margin_fraction),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(CameraConfigError::Level { field, value });
            }
        }
        let mm_per_px = match cfg.mm_per_px {
            Some(s) if s.is_finite() && s > 0.0 => s,
            Some(s) => return Err(CameraConfigError::Scale(s)),
            None => {
                let side = cfg.width_px.min(cfg.height_px) as f64;
                2.0 * plate_radius_m * 1e3 * (1.0 + cfg.margin_fraction) / side
            }
        };
        let (w, h) = (cfg.width_px as usize, cfg.height_px as usize);
        let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
        let r_px = plate_radius_m * 1e3 / mm_per_px;
        let mut background = Vec::with_capacity(w * h);
        for row in 0..h {
            for col in 0..w {
                let dx = col as f64 + 0.5 - cx;
                let dy = row as f64 + 0.5 - cy;
                let inside = dx * dx + dy * dy <= r_px * r_px;
                background.push(if inside { cfg.plate_dn } else { cfg.outside_dn } as f32);
            }
        }
        let rng = Pcg64Mcg::seed_from_u64(cfg.seed);
        Ok(Self {
            cfg,
            plate_radius_m,
            mm_per_px,
            rng,
            background,
            frames_rendered: 0,
        })
    }

    pub fn config(&self) -> &CameraConfig {
        &self.cfg
    }

    /// Image scale in millimetres per pixel.
    pub fn mm_per_px(&self) -> f64 {
        self.mm_per_px
    }

    pub fn plate_radius_m(&self) -> f64 {
        self.plate_radius_m
    }

    /// Frames rendered so far (a run that asks for none renders none).
    pub fn frames_rendered(&self) -> u64 {
        self.frames_rendered
    }

    /// Pixel coordinates (column, row; continuous, pixel centres at +0.5) of a point on the plate
    /// given in metres from the plate centre (y up in the image means row decreasing).
    pub fn to_px(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        let s = self.mm_per_px * 1e-3;
        (
            self.cfg.width_px as f64 / 2.0 + x_m / s,
            self.cfg.height_px as f64 / 2.0 - y_m / s,
        )
    }

    /// The smallest horizontal displacement of one bead (m) whose noiseless difference image
    /// has a pixel brighter than `threshold_dn`: what this camera can resolve at all.
    ///
    /// Found by bisection on renders of a single bead (no noise) at the image centre, moved
    /// along a row and along a diagonal (the smaller of the two is taken, since beads move in
    /// every direction). It depends on the scale: a bead 7 px across (small plate at 512 px)
    /// shows a shift of ~0.07 diameters, one 2.4 px across (the paper's 0.65 mm/px) ~0.2.
    pub fn resolvable_displacement_m(&self, bead_diameter_m: f64, threshold_dn: u8) -> f64 {
        let quiet = CameraConfig {
            width_px: 64,
            height_px: 64,
            mm_per_px: Some(self.mm_per_px),
            noise_dn: 0.0,
            ..self.cfg.clone()
        };
        // A plate large enough to cover the patch, so the background is uniform.
        let Ok(mut cam) = SimCamera::new(quiet, 1.0) else {
            return f64::NAN;
        };
        let z = 0.5 * bead_diameter_m;
        let base = cam.render(0.0, &[[0.0, 0.0, z]], bead_diameter_m);
        let mut peak_diff = |dx: f64, dy: f64| -> u8 {
            let moved = cam.render(0.0, &[[dx, dy, z]], bead_diameter_m);
            base.pixels
                .iter()
                .zip(&moved.pixels)
                .map(|(&p, &q)| p.abs_diff(q))
                .max()
                .unwrap_or(0)
        };
        let mut best = bead_diameter_m;
        for (ux, uy) in [
            (1.0, 0.0),
            (
                std::f64::consts::FRAC_1_SQRT_2,
                std::f64::consts::FRAC_1_SQRT_2,
            ),
        ] {
            let (mut lo, mut hi) = (0.0, bead_diameter_m);
            if peak_diff(hi * ux, hi * uy) <= threshold_dn {
                continue;
            }
            for _ in 0..30 {
                let mid = 0.5 * (lo + hi);
                if peak_diff(mid * ux, mid * uy) > threshold_dn {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            best = best.min(hi);
        }
        best
    }

    /// Renders one frame at time `t_s` from bead centres (m, from the plate centre).
    pub fn render(&mut self, t_s: f64, positions_m: &[[f64; 3]], bead_diameter_m: f64) -> Frame {
        let (w, h) = (self.cfg.width_px as usize, self.cfg.height_px as usize);
        let mut acc = self.background.clone();
        let r_px = 0.5 * bead_diameter_m * 1e3 / self.mm_per_px;
        // Four side lights give four highlights on the bead, about a third of a radius in from
        // its outline; each highlight is a small Gaussian blurred further by the optics.
        let offset = 0.55 * r_px;
        let sigma_h = 0.3 * r_px;
        let sigma = (sigma_h * sigma_h + self.cfg.psf_px * self.cfg.psf_px).sqrt();
        // Flux is conserved by the blur: the peak drops as the spot widens.
        let peak = if sigma > 0.0 {
            (self.cfg.highlight_dn * sigma_h * sigma_h / (sigma * sigma)) as f32
        } else {
            0.0
        };
        let reach = (offset + 3.0 * sigma).ceil() as isize + 1;
        let n = (2 * reach + 1) as usize;
        let inv2s2 = if sigma > 0.0 {
            1.0 / (2.0 * sigma * sigma)
        } else {
            0.0
        };
        let g = |d: f64| (-d * d * inv2s2).exp() as f32;
        let (mut gx0, mut gxs) = (vec![0f32; n], vec![0f32; n]);
        let (mut gy0, mut gys) = (vec![0f32; n], vec![0f32; n]);
        for p in positions_m {
            let (u, v) = self.to_px(p[0], p[1]);
            let (c0, r0) = (u.floor() as isize - reach, v.floor() as isize - reach);
            // Separable: highlights at (±o, 0) and (0, ±o) relative to the centre.
            for k in 0..n {
                let dx = (c0 + k as isize) as f64 + 0.5 - u;
                gx0[k] = g(dx);
                gxs[k] = g(dx - offset) + g(dx + offset);
                let dy = (r0 + k as isize) as f64 + 0.5 - v;
                gy0[k] = g(dy);
                gys[k] = g(dy - offset) + g(dy + offset);
            }
            for j in 0..n {
                let row = r0 + j as isize;
                if row < 0 || row >= h as isize {
                    continue;
                }
                let base = row as usize * w;
                for k in 0..n {
                    let col = c0 + k as isize;
                    if col < 0 || col >= w as isize {
                        continue;
                    }
                    acc[base + col as usize] += peak * (gxs[k] * gy0[j] + gx0[k] * gys[j]);
                }
            }
        }
        let noise = self.cfg.noise_dn as f32;
        let pixels = acc
            .into_iter()
            .map(|a| {
                let z: f32 = StandardNormal.sample(&mut self.rng);
                // Rounded to the nearest DN by truncating v + ½ once clipped to [0, 255] (a
                // conversion instruction, where `round` is a library call).
                (a + noise * z + 0.5).clamp(0.0, 255.0) as u8
            })
            .collect();
        self.frames_rendered += 1;
        Frame {
            t_s,
            width: self.cfg.width_px,
            height: self.cfg.height_px,
            mm_per_px: self.mm_per_px,
            pixels,
        }
    }
}

/// What a camera watches: a bead layer that can be advanced in time.
///
/// [`crate::layer::Layer`] implements it; tests can use a scripted scene.
pub trait BeadScene {
    fn time_s(&self) -> f64;
    /// Advances the scene by `dt_s` of simulated time.
    fn advance(&mut self, dt_s: f64);
    /// Bead centres in m from the plate centre (z above the plate's mean surface).
    fn positions_m(&self) -> &[[f64; 3]];
    /// Whether bead `i` moves (is awake), for the ground truth.
    fn is_moving(&self, i: usize) -> bool;
    fn bead_diameter_m(&self) -> f64;
    fn plate_radius_m(&self) -> f64;
    /// Moving flags of all beads.
    fn moving_flags(&self) -> Vec<bool> {
        (0..self.positions_m().len())
            .map(|i| self.is_moving(i))
            .collect()
    }
}

/// A [`SimCamera`] with the scene it watches: each [`Camera::capture`] advances the scene by one
/// frame interval and renders it.
pub struct LayerCamera<S: BeadScene> {
    pub camera: SimCamera,
    pub scene: S,
}

impl<S: BeadScene> LayerCamera<S> {
    pub fn new(camera: SimCamera, scene: S) -> Self {
        Self { camera, scene }
    }
}

impl<S: BeadScene> Camera for LayerCamera<S> {
    type Error = BasicError;

    fn capture(&mut self) -> Result<Frame, BasicError> {
        self.scene.advance(1.0 / self.camera.cfg.frame_rate_hz);
        let d = self.scene.bead_diameter_m();
        Ok(self
            .camera
            .render(self.scene.time_s(), self.scene.positions_m(), d))
    }

    fn frame_rate_hz(&self) -> f64 {
        self.camera.cfg.frame_rate_hz
    }
}

impl BeadScene for crate::layer::Layer {
    fn time_s(&self) -> f64 {
        crate::layer::Layer::time_s(self)
    }
    fn advance(&mut self, dt_s: f64) {
        crate::layer::Layer::advance(self, dt_s)
    }
    fn positions_m(&self) -> &[[f64; 3]] {
        crate::layer::Layer::positions_m(self)
    }
    fn is_moving(&self, i: usize) -> bool {
        crate::layer::Layer::is_moving(self, i)
    }
    fn bead_diameter_m(&self) -> f64 {
        crate::layer::Layer::bead_diameter_m(self)
    }
    fn plate_radius_m(&self) -> f64 {
        crate::layer::Layer::plate_radius_m(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: f64 = 1.59e-3;
    const R: f64 = 0.16;

    #[test]
    fn default_scale_fits_the_paper_plate() {
        let cam = SimCamera::new(CameraConfig::default(), R).unwrap();
        // 320 mm × 1.04 over 512 px.
        assert!((cam.mm_per_px() - 0.65).abs() < 1e-12);
        assert_eq!(cam.config().frame_rate_hz, 2.0);
    }

    #[test]
    fn the_resolvable_displacement_shrinks_with_finer_pixels() {
        let paper = SimCamera::new(CameraConfig::default(), R).unwrap();
        let small = SimCamera::new(CameraConfig::default(), 0.053).unwrap();
        let (dp, ds) = (
            paper.resolvable_displacement_m(D, 40),
            small.resolvable_displacement_m(D, 40),
        );
        // Finer pixels (0.22 vs 0.65 mm) resolve a smaller shift; both well under a diameter
        // and above nothing (the threshold is 40 DN of highlights peaking at ~60–160 DN).
        assert!(ds < dp, "{ds} vs {dp}");
        assert!(ds > 0.01 * D && dp < 0.5 * D, "{ds} {dp}");
        // A higher threshold needs a larger shift.
        assert!(small.resolvable_displacement_m(D, 80) > ds);
    }

    #[test]
    fn bad_settings_are_refused() {
        let mut cfg = CameraConfig {
            frame_rate_hz: 120.0,
            ..CameraConfig::default()
        };
        assert!(matches!(
            SimCamera::new(cfg.clone(), R),
            Err(CameraConfigError::FrameRate(_))
        ));
        cfg.frame_rate_hz = 30.0;
        assert!(SimCamera::new(cfg.clone(), R).is_ok());
        cfg.mm_per_px = Some(-1.0);
        assert!(matches!(
            SimCamera::new(cfg, R),
            Err(CameraConfigError::Scale(_))
        ));
        assert!(matches!(
            SimCamera::new(CameraConfig::default(), 0.0),
            Err(CameraConfigError::PlateRadius(_))
        ));
    }

    #[test]
    fn a_bead_is_a_bright_spot_on_a_dark_plate() {
        let cfg = CameraConfig {
            noise_dn: 0.0,
            ..CameraConfig::default()
        };
        let mut cam = SimCamera::new(cfg.clone(), R).unwrap();
        let f = cam.render(0.0, &[[0.01, -0.02, D / 2.0]], D);
        assert_eq!(f.pixels.len(), 512 * 512);
        let (u, v) = cam.to_px(0.01, -0.02);
        let at = |c: f64, r: f64| f.pixels[r as usize * 512 + c as usize];
        assert!(at(u, v) > 120, "bead centre {}", at(u, v));
        assert_eq!(at(u + 10.0, v), cfg.plate_dn as u8);
        assert_eq!(at(2.0, 2.0), cfg.outside_dn as u8);
        // Total flux above the plate level matches four highlights of the configured peak
        // (2π σ_h² each), to within the clipping of the kernel at 3σ.
        let r_px = 0.5 * D * 1e3 / cam.mm_per_px();
        let sigma_h = 0.3 * r_px;
        let expected = 4.0 * cfg.highlight_dn * 2.0 * std::f64::consts::PI * sigma_h * sigma_h;
        let flux: f64 = f
            .pixels
            .iter()
            .map(|&p| (p as f64 - cfg.plate_dn).max(0.0))
            .sum();
        assert!((flux / expected - 1.0).abs() < 0.05, "{flux} vs {expected}");
    }

    #[test]
    fn noise_is_seeded_and_renders_are_counted() {
        let pos = [[0.0, 0.0, D / 2.0]];
        let mut a = SimCamera::new(CameraConfig::default(), R).unwrap();
        let mut b = SimCamera::new(CameraConfig::default(), R).unwrap();
        assert_eq!(a.frames_rendered(), 0);
        let fa = a.render(0.0, &pos, D);
        assert_eq!(fa, b.render(0.0, &pos, D));
        assert_ne!(fa.pixels, a.render(0.5, &pos, D).pixels);
        assert_eq!(a.frames_rendered(), 2);
        let sd = {
            let bg: Vec<f64> = fa.pixels[..512 * 5].iter().map(|&p| p as f64).collect();
            let m = bg.iter().sum::<f64>() / bg.len() as f64;
            (bg.iter().map(|p| (p - m).powi(2)).sum::<f64>() / bg.len() as f64).sqrt()
        };
        // Outside the plate (4 DN) the clip at 0 trims the noise only slightly.
        assert!((sd - 3.0).abs() < 0.4, "noise sd {sd}");
    }
}
