//! The gas detector (the phase detector of `observable = "phase_detector"`): the gaseous region
//! from the absolute difference of two camera frames.
//!
//! As in the paper: the absolute difference of two frames (0.5 s apart at 2 frames/s) leaves a
//! white spot at the old and the new position of every moving bead, while resting beads and the
//! background cancel. [`PhaseDetector::detect`] thresholds the difference, closes it
//! morphologically with a Euclidean disk (run-length kernels in `morph`, checked against
//! `imageproc`, which is ~10× slower here) (so the spots of neighbouring movers merge into one
//! continuous region, the paper's "continuous white region"), keeps connected regions above a
//! minimum size (lone spontaneous movers are not a gas), and measures the kept region's area and
//! its perimeter: the length of all its borders (outer and around resting islands) traced with
//! `imageproc`'s contour follower and measured with the Vossepoel–Smeulders chain-code
//! estimator, leaving out border within a margin of the plate's wall (where the gas meets the
//! wall there is no front). Frames that cannot give an honest area — wrong or mismatched size or
//! scale, time not increasing, a gap longer than allowed, all black, saturated — are refused with
//! a [`PhaseError`] naming the frame, never measured; with [`PhaseConfig::frame_size_px`] set,
//! so is a frame of another size than the camera's (a crop would silently lose area).

mod morph;

use image::GrayImage;
use imageproc::contours::find_contours;
use shaker_drivers::{Frame, FrameLayoutError};

/// Settings of the detector.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhaseConfig {
    /// A difference pixel brighter than this (DN) is a moving-bead spot. Sensor noise of σ DN
    /// per frame is σ√2 in the difference; the default (40) is ~10σ for σ = 3.
    pub diff_threshold_dn: u8,
    /// Radius of the closing disk (mm); rounded to whole pixels.
    pub closing_radius_mm: f64,
    /// Connected regions smaller than this (cm²) are not gas.
    pub min_region_cm2: f64,
    /// Plate radius (mm), the plate centred in the image; `None` = no wall exclusion.
    pub plate_radius_mm: Option<f64>,
    /// Border within this distance of the wall (mm) is not counted as front perimeter.
    pub wall_margin_mm: f64,
    /// A frame whose brightest pixel is below this (DN) is "all black" (light off, lens cap).
    pub dark_max_dn: u8,
    /// A frame with more than this fraction of pixels at 255 is saturated (overexposed: the
    /// highlights of neighbouring beads merge and the difference loses them).
    pub saturated_fraction_max: f64,
    /// The pair's time gap must not exceed this (s); `None` = any positive gap.
    pub max_dt_s: Option<f64>,
    /// The camera's frame size [width, height] (px); a frame of another size (a crop, a
    /// binning change) is refused, since its area would silently miss part of the plate.
    /// `None` = any size (both frames of a pair must still match).
    pub frame_size_px: Option<[u32; 2]>,
}

impl Default for PhaseConfig {
    fn default() -> Self {
        Self {
            diff_threshold_dn: 40,
            closing_radius_mm: 4.0,
            min_region_cm2: 0.5,
            plate_radius_mm: None,
            wall_margin_mm: 6.0,
            dark_max_dn: 30,
            saturated_fraction_max: 0.05,
            max_dt_s: None,
            frame_size_px: None,
        }
    }
}

/// The gaseous region found in one frame pair.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GasRegion {
    /// Time of the later frame (s).
    pub t_s: f64,
    /// Time between the two frames (s).
    pub dt_s: f64,
    pub area_cm2: f64,
    pub perimeter_cm: f64,
    /// Estimate of the fraction of beads that moved between the frames: of the bead-highlight
    /// pixels of both frames (brighter than background + threshold), the share that is also a
    /// difference spot. A resting bead's highlights cancel; a bead that moved by more than a
    /// highlight's size turns all of its highlights of both frames into spots. Unlike the gas
    /// area it is not inflated by the closing, so a few bouncing beads amid resting ones read
    /// as the few per cent they are. It is biased low in a gas (~0.77 on the small scene:
    /// there a highlight often lands where another bead's was), so "the layer is gas" is read
    /// from the area, "some beads still move" from this.
    pub moving_fraction: f64,
    /// Connected gas regions kept.
    pub regions: usize,
}

/// Intermediate images of one detection, for writing out (`--frames`).
#[derive(Debug, Clone)]
pub struct PhaseImages {
    /// |a − b|.
    pub difference: GrayImage,
    /// The kept gaseous region (255) on black.
    pub gas: GrayImage,
}

/// Why a frame pair was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PhaseError {
    #[error("bad frame layout: {0}")]
    Layout(#[from] FrameLayoutError),
    #[error("frame sizes differ: {w0}×{h0} at t = {t0_s} s, {w1}×{h1} at t = {t1_s} s")]
    SizeMismatch {
        t0_s: f64,
        w0: u32,
        h0: u32,
        t1_s: f64,
        w1: u32,
        h1: u32,
    },
    #[error("frame scales differ: {s0} mm/px at t = {t0_s} s, {s1} mm/px at t = {t1_s} s")]
    ScaleMismatch {
        t0_s: f64,
        s0: f64,
        t1_s: f64,
        s1: f64,
    },
    #[error("frame times do not increase: {t0_s} s then {t1_s} s")]
    TimeOrder { t0_s: f64, t1_s: f64 },
    #[error(
        "frames {t0_s} s and {t1_s} s are {dt_s} s apart, more than {max_dt_s} s (missing frame?)"
    )]
    Gap {
        t0_s: f64,
        t1_s: f64,
        dt_s: f64,
        max_dt_s: f64,
    },
    #[error("frame at t = {t_s} s is all black (brightest pixel {max_dn} DN < {limit_dn} DN)")]
    AllBlack { t_s: f64, max_dn: u8, limit_dn: u8 },
    #[error("frame at t = {t_s} s is saturated ({percent:.1} % of pixels at 255)")]
    Saturated { t_s: f64, percent: f64 },
    #[error("frame at t = {t_s} s is {w}×{h} pixels, the camera's frames are {ew}×{eh}")]
    WrongSize {
        t_s: f64,
        w: u32,
        h: u32,
        ew: u32,
        eh: u32,
    },
    #[error("phase detector setting {field} = {value} is invalid")]
    Config { field: &'static str, value: f64 },
}

/// Finds the gaseous region in frame pairs.
#[derive(Debug, Clone)]
pub struct PhaseDetector {
    cfg: PhaseConfig,
}

impl PhaseDetector {
    pub fn new(cfg: PhaseConfig) -> Result<Self, PhaseError> {
        let nonneg = |field, value: f64| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(PhaseError::Config { field, value })
            }
        };
        nonneg("closing_radius_mm", cfg.closing_radius_mm)?;
        nonneg("min_region_cm2", cfg.min_region_cm2)?;
        nonneg("wall_margin_mm", cfg.wall_margin_mm)?;
        nonneg("saturated_fraction_max", cfg.saturated_fraction_max)?;
        if let Some(r) = cfg.plate_radius_mm
            && !(r.is_finite() && r > 0.0)
        {
            return Err(PhaseError::Config {
                field: "plate_radius_mm",
                value: r,
            });
        }
        if let Some(dt) = cfg.max_dt_s
            && !(dt.is_finite() && dt > 0.0)
        {
            return Err(PhaseError::Config {
                field: "max_dt_s",
                value: dt,
            });
        }
        Ok(Self { cfg })
    }

    pub fn config(&self) -> &PhaseConfig {
        &self.cfg
    }

    /// The closing radius in whole pixels at a given scale (what is actually applied).
    pub fn closing_radius_px(&self, mm_per_px: f64) -> u8 {
        (self.cfg.closing_radius_mm / mm_per_px)
            .round()
            .clamp(0.0, 255.0) as u8
    }

    /// The gaseous region between frames `a` (earlier) and `b` (later).
    pub fn detect(&self, a: &Frame, b: &Frame) -> Result<GasRegion, PhaseError> {
        self.run(a, b).map(|(g, _, _)| g)
    }

    /// As [`Self::detect`], also returning the difference and gas images.
    pub fn detect_with_images(
        &self,
        a: &Frame,
        b: &Frame,
    ) -> Result<(GasRegion, PhaseImages), PhaseError> {
        let (g, diff, gas) = self.run(a, b)?;
        let difference =
            GrayImage::from_raw(a.width, a.height, diff).ok_or(PhaseError::Config {
                field: "image size",
                value: a.width as f64,
            })?;
        Ok((g, PhaseImages { difference, gas }))
    }

    /// Checks one frame's content: a frame that is all black or saturated gives no honest area.
    pub fn check_frame(&self, f: &Frame) -> Result<FrameStats, PhaseError> {
        f.check_layout()?;
        if let Some([ew, eh]) = self.cfg.frame_size_px
            && (f.width, f.height) != (ew, eh)
        {
            return Err(PhaseError::WrongSize {
                t_s: f.t_s,
                w: f.width,
                h: f.height,
                ew,
                eh,
            });
        }
        let mut hist = [0u64; 256];
        for &p in &f.pixels {
            hist[p as usize] += 1;
        }
        let max_dn = (0..256).rev().find(|&v| hist[v] > 0).unwrap_or(0) as u8;
        if max_dn < self.cfg.dark_max_dn {
            return Err(PhaseError::AllBlack {
                t_s: f.t_s,
                max_dn,
                limit_dn: self.cfg.dark_max_dn,
            });
        }
        let n = f.pixels.len() as f64;
        let sat = hist[255] as f64 / n;
        if sat > self.cfg.saturated_fraction_max {
            return Err(PhaseError::Saturated {
                t_s: f.t_s,
                percent: 100.0 * sat,
            });
        }
        // The median is the background (plate or outside): beads cover well under half the image.
        let mut acc = 0u64;
        let median = (0..256)
            .find(|&v| {
                acc += hist[v];
                acc as f64 >= n / 2.0
            })
            .unwrap_or(0);
        let bright_limit = median + self.cfg.diff_threshold_dn as usize;
        let bright_px = hist.iter().skip(bright_limit + 1).sum();
        Ok(FrameStats {
            max_dn,
            median_dn: median as u8,
            bright_px,
        })
    }

    fn run(&self, a: &Frame, b: &Frame) -> Result<(GasRegion, Vec<u8>, GrayImage), PhaseError> {
        let sa = self.check_frame(a)?;
        let sb = self.check_frame(b)?;
        if (a.width, a.height) != (b.width, b.height) {
            return Err(PhaseError::SizeMismatch {
                t0_s: a.t_s,
                w0: a.width,
                h0: a.height,
                t1_s: b.t_s,
                w1: b.width,
                h1: b.height,
            });
        }
        if ((a.mm_per_px - b.mm_per_px) / a.mm_per_px).abs() > 1e-9 {
            return Err(PhaseError::ScaleMismatch {
                t0_s: a.t_s,
                s0: a.mm_per_px,
                t1_s: b.t_s,
                s1: b.mm_per_px,
            });
        }
        let dt_s = b.t_s - a.t_s;
        if dt_s <= 0.0 {
            return Err(PhaseError::TimeOrder {
                t0_s: a.t_s,
                t1_s: b.t_s,
            });
        }
        if let Some(max_dt_s) = self.cfg.max_dt_s
            && dt_s > max_dt_s
        {
            return Err(PhaseError::Gap {
                t0_s: a.t_s,
                t1_s: b.t_s,
                dt_s,
                max_dt_s,
            });
        }
        let (w, h) = (a.width, a.height);
        let thr = self.cfg.diff_threshold_dn;
        // Highlight levels of each frame: its background plus the threshold.
        let (hl_a, hl_b) = (
            sa.median_dn as u16 + thr as u16,
            sb.median_dn as u16 + thr as u16,
        );
        let n = a.pixels.len();
        let mut diff = Vec::with_capacity(n);
        let mut mask_px = Vec::with_capacity(n);
        let (mut highlights, mut moved_highlights) = (0u64, 0u64);
        for (&p, &q) in a.pixels.iter().zip(&b.pixels) {
            let d = p.abs_diff(q);
            let on = d > thr;
            let lit = (p as u16 > hl_a) as u64 + (q as u16 > hl_b) as u64;
            highlights += lit;
            moved_highlights += lit * on as u64;
            diff.push(d);
            mask_px.push(if on { 255 } else { 0 });
        }
        let (wu, hu) = (w as usize, h as usize);
        let k = self.closing_radius_px(a.mm_per_px);
        morph::close_disk(&mut mask_px, wu, hu, k as u32);
        let px_cm2 = a.pixel_area_cm2();
        let min_px = (self.cfg.min_region_cm2 / px_cm2).ceil() as u64;
        let (kept_px, regions) = morph::keep_large_regions(&mut mask_px, wu, hu, min_px);
        let mask = GrayImage::from_raw(w, h, mask_px).ok_or(PhaseError::Config {
            field: "image size",
            value: w as f64,
        })?;
        let perimeter_px = self.perimeter_px(&mask, a.mm_per_px);
        let moving_fraction = if highlights > 0 {
            moved_highlights as f64 / highlights as f64
        } else {
            0.0
        };
        let region = GasRegion {
            t_s: b.t_s,
            dt_s,
            area_cm2: kept_px as f64 * px_cm2,
            perimeter_cm: perimeter_px * a.mm_per_px / 10.0,
            moving_fraction,
            regions,
        };
        Ok((region, diff, mask))
    }

    /// Front length (px) of all borders of the mask, excluding steps near the wall.
    fn perimeter_px(&self, mask: &GrayImage, mm_per_px: f64) -> f64 {
        let (cx, cy) = (mask.width() as f64 / 2.0, mask.height() as f64 / 2.0);
        let r_front = self
            .cfg
            .plate_radius_mm
            .map(|r| (r - self.cfg.wall_margin_mm) / mm_per_px);
        let mut total = 0.0;
        for c in find_contours::<i32>(mask) {
            let pts = &c.points;
            if pts.len() < 2 {
                continue;
            }
            // Vossepoel & Smeulders (1982): 0.980 per even step, 1.406 per odd (diagonal) step,
            // −0.091 per corner (change of direction); unbiased for straight lines at any angle.
            let mut prev_dir: Option<(i32, i32)> = None;
            for i in 0..pts.len() {
                let p = pts[i];
                let q = pts[(i + 1) % pts.len()];
                let dir = (q.x - p.x, q.y - p.y);
                if dir == (0, 0) {
                    continue;
                }
                let counted = match r_front {
                    Some(r) => {
                        let mx = 0.5 * (p.x + q.x) as f64 + 0.5 - cx;
                        let my = 0.5 * (p.y + q.y) as f64 + 0.5 - cy;
                        mx * mx + my * my < r * r
                    }
                    None => true,
                };
                if counted {
                    total += if dir.0 != 0 && dir.1 != 0 {
                        1.406
                    } else {
                        0.980
                    };
                    if prev_dir.is_some_and(|d| d != dir) {
                        total -= 0.091;
                    }
                }
                prev_dir = Some(dir);
            }
        }
        total
    }
}

/// What [`PhaseDetector::check_frame`] saw in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameStats {
    pub max_dn: u8,
    /// Background level.
    pub median_dn: u8,
    /// Pixels brighter than background + threshold (bead highlights).
    pub bright_px: u64,
}

#[cfg(test)]
mod tests;
