//! Bead centres from a camera frame.
//!
//! Each bead lit from four sides shows four highlights around its centre (the paper's rig and
//! the simulated camera). Blurring the frame with a Gaussian of σ = `smooth_r` bead radii merges
//! the four spots into one peak at the centre: spots at distance o from the centre, each of
//! width s after the blur, have a single maximum there when s > o/√2 (the curvature of the sum
//! at the centre is ∝ o²/s² − 2), and the highlights sit at ~0.55 r, so σ = 0.5 r is enough
//! whatever the optics. A centre is a local maximum of the blurred frame over a window of
//! ±`window_r` radii that stands at least `min_peak_dn` above the plate's background (the
//! frame's lower quartile inside the plate); its sub-pixel position comes from a three-point
//! Gaussian (log-parabola) fit along each axis. Centres closer than `min_separation_d`
//! diameters are one bead (the brighter kept).
//!
//! Coordinates follow the camera: metres from the plate centre (the image centre), x to the
//! right, y up (row decreasing).

use serde::{Deserialize, Serialize};
use shaker_drivers::Frame;

/// Settings of the centre finder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CentreConfig {
    /// Bead diameter (mm): the finder's only knowledge of the beads.
    pub bead_diameter_mm: f64,
    /// Plate radius (mm), the plate centred in the image; `None` = the whole frame.
    pub plate_radius_mm: Option<f64>,
    /// Blur σ in bead radii.
    pub smooth_r: f64,
    /// Half-width of the local-maximum window in bead radii.
    pub window_r: f64,
    /// A peak must stand this far above the background after the blur (DN).
    pub min_peak_dn: f64,
    /// Peaks closer than this (diameters) are the same bead.
    pub min_separation_d: f64,
}

impl Default for CentreConfig {
    fn default() -> Self {
        Self {
            bead_diameter_mm: 1.59,
            plate_radius_mm: None,
            smooth_r: 0.5,
            window_r: 0.6,
            min_peak_dn: 20.0,
            min_separation_d: 0.6,
        }
    }
}

/// A frame the finder cannot use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CentreError {
    #[error("bad frame layout: {0}")]
    Layout(#[from] shaker_drivers::FrameLayoutError),
    #[error("centre finder setting {field} = {value} is invalid")]
    Config { field: &'static str, value: f64 },
}

/// Finds bead centres in frames.
#[derive(Debug, Clone)]
pub struct CentreFinder {
    cfg: CentreConfig,
}

impl CentreFinder {
    pub fn new(cfg: CentreConfig) -> Result<Self, CentreError> {
        for (field, value) in [
            ("bead_diameter_mm", cfg.bead_diameter_mm),
            ("smooth_r", cfg.smooth_r),
            ("window_r", cfg.window_r),
            ("min_separation_d", cfg.min_separation_d),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(CentreError::Config { field, value });
            }
        }
        if !(cfg.min_peak_dn.is_finite() && cfg.min_peak_dn >= 0.0) {
            return Err(CentreError::Config {
                field: "min_peak_dn",
                value: cfg.min_peak_dn,
            });
        }
        if let Some(r) = cfg.plate_radius_mm
            && !(r.is_finite() && r > 0.0)
        {
            return Err(CentreError::Config {
                field: "plate_radius_mm",
                value: r,
            });
        }
        Ok(Self { cfg })
    }

    pub fn config(&self) -> &CentreConfig {
        &self.cfg
    }

    /// Bead centres (m from the plate centre) in one frame.
    pub fn find(&self, f: &Frame) -> Result<Vec<[f64; 2]>, CentreError> {
        f.check_layout()?;
        let (w, h) = (f.width as usize, f.height as usize);
        let r_px = 0.5 * self.cfg.bead_diameter_mm / f.mm_per_px;
        let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
        let plate_px = self.cfg.plate_radius_mm.map(|r| r / f.mm_per_px);
        let inside = |col: usize, row: usize| match plate_px {
            Some(rp) => {
                let (dx, dy) = (col as f64 + 0.5 - cx, row as f64 + 0.5 - cy);
                dx * dx + dy * dy <= rp * rp
            }
            None => true,
        };
        // Background: the lower quartile of the plate's pixels (beads cover at most ~60 % of
        // it and their highlights less).
        let mut hist = [0usize; 256];
        let mut count = 0usize;
        for row in 0..h {
            for col in 0..w {
                if inside(col, row) {
                    hist[f.pixels[row * w + col] as usize] += 1;
                    count += 1;
                }
            }
        }
        let mut acc = 0usize;
        let mut bg = 0.0;
        for (v, &c) in hist.iter().enumerate() {
            acc += c;
            if acc * 4 >= count {
                bg = v as f64;
                break;
            }
        }
        let blurred = gaussian_blur(&f.pixels, w, h, (self.cfg.smooth_r * r_px).max(0.5));
        let win = ((self.cfg.window_r * r_px).round() as isize).max(1);
        let s = f.mm_per_px * 1e-3;
        let mut peaks: Vec<(f32, f64, f64)> = Vec::new();
        let min_v = (bg + self.cfg.min_peak_dn) as f32;
        for row in 1..h.saturating_sub(1) {
            for col in 1..w.saturating_sub(1) {
                let v = blurred[row * w + col];
                if v < min_v || !inside(col, row) {
                    continue;
                }
                let mut is_max = true;
                'win: for dr in -win..=win {
                    for dc in -win..=win {
                        if dr == 0 && dc == 0 {
                            continue;
                        }
                        let (rr, cc) = (row as isize + dr, col as isize + dc);
                        if rr < 0 || cc < 0 || rr >= h as isize || cc >= w as isize {
                            continue;
                        }
                        let u = blurred[rr as usize * w + cc as usize];
                        // Ties go to the first pixel in raster order.
                        let earlier = dr < 0 || (dr == 0 && dc < 0);
                        if u > v || (u == v && earlier) {
                            is_max = false;
                            break 'win;
                        }
                    }
                }
                if !is_max {
                    continue;
                }
                let at = |rr: usize, cc: usize| (blurred[rr * w + cc] as f64 - bg).max(1e-3);
                let sub = |a: f64, b: f64, c: f64| {
                    let (la, lb, lc) = (a.ln(), b.ln(), c.ln());
                    let den = la - 2.0 * lb + lc;
                    if den < 0.0 {
                        (0.5 * (la - lc) / den).clamp(-0.5, 0.5)
                    } else {
                        0.0
                    }
                };
                let du = sub(at(row, col - 1), at(row, col), at(row, col + 1));
                let dv = sub(at(row - 1, col), at(row, col), at(row + 1, col));
                let (u, vv) = (col as f64 + 0.5 + du, row as f64 + 0.5 + dv);
                peaks.push((v, (u - cx) * s, (cy - vv) * s));
            }
        }
        // Merge peaks closer than the separation: brightest first.
        peaks.sort_by(|a, b| b.0.total_cmp(&a.0));
        let sep = self.cfg.min_separation_d * self.cfg.bead_diameter_mm * 1e-3;
        let kept = {
            let pts: Vec<[f64; 2]> = peaks.iter().map(|p| [p.1, p.2]).collect();
            let nb = super::neighbours::neighbours(&pts, sep);
            let mut gone = vec![false; pts.len()];
            let mut kept = Vec::with_capacity(pts.len());
            for i in 0..pts.len() {
                if gone[i] {
                    continue;
                }
                kept.push(pts[i]);
                for &j in &nb[i] {
                    if j > i {
                        gone[j] = true;
                    }
                }
            }
            kept
        };
        Ok(kept)
    }
}

/// Separable Gaussian blur (kernel to 3σ, edges clamped).
fn gaussian_blur(px: &[u8], w: usize, h: usize, sigma: f64) -> Vec<f32> {
    let reach = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = (-reach..=reach)
        .map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let norm: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / norm).collect();
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    let mut tmp = vec![0f32; w * h];
    for row in 0..h {
        for col in 0..w {
            let mut a = 0f32;
            for (k, &g) in kernel.iter().enumerate() {
                let c = clamp(col as isize + k as isize - reach, w);
                a += g * px[row * w + c] as f32;
            }
            tmp[row * w + col] = a;
        }
    }
    let mut out = vec![0f32; w * h];
    for row in 0..h {
        for col in 0..w {
            let mut a = 0f32;
            for (k, &g) in kernel.iter().enumerate() {
                let r = clamp(row as isize + k as isize - reach, h);
                a += g * tmp[r * w + col];
            }
            out[row * w + col] = a;
        }
    }
    out
}

/// How found centres compare with true ones.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CentreMatch {
    /// True centres with a found one within the tolerance.
    pub matched: usize,
    pub truth: usize,
    pub found: usize,
    /// Found centres with no true one within the tolerance.
    pub spurious: usize,
    /// RMS and largest distance of the matched pairs (m).
    pub rms_error_m: f64,
    pub max_error_m: f64,
}

impl CentreMatch {
    pub fn detection_rate(&self) -> f64 {
        self.matched as f64 / self.truth.max(1) as f64
    }
}

/// Matches found centres to true ones greedily by distance (each used once), within `tol_m`.
pub fn match_centres(truth: &[[f64; 2]], found: &[[f64; 2]], tol_m: f64) -> CentreMatch {
    let mut all: Vec<[f64; 2]> = truth.to_vec();
    all.extend_from_slice(found);
    let nb = super::neighbours::neighbours(&all, tol_m);
    let nt = truth.len();
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, list) in nb.iter().enumerate().take(nt) {
        for &j in list {
            if j >= nt {
                let d = (all[j][0] - all[i][0]).hypot(all[j][1] - all[i][1]);
                pairs.push((d, i, j - nt));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut ut, mut uf) = (vec![false; nt], vec![false; found.len()]);
    let (mut matched, mut ss, mut mx) = (0usize, 0.0, 0.0f64);
    for (d, i, j) in pairs {
        if ut[i] || uf[j] {
            continue;
        }
        ut[i] = true;
        uf[j] = true;
        matched += 1;
        ss += d * d;
        mx = mx.max(d);
    }
    CentreMatch {
        matched,
        truth: nt,
        found: found.len(),
        spurious: found.len() - matched,
        rms_error_m: if matched > 0 {
            (ss / matched as f64).sqrt()
        } else {
            0.0
        },
        max_error_m: mx,
    }
}
