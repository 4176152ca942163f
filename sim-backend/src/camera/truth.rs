//! The simulator's ground truth for the gaseous region, from bead positions and moving flags.
//!
//! Defined to be comparable with what the image pipeline measures, without going through
//! images: the gas is the union of disks (one bead diameter across) at the moving beads'
//! centres, taken at one or more instants (the pipeline differences two frames, so moving beads
//! show at both their positions). For a frame pair, "moving" is decided by
//! [`displaced_flags`]: displaced horizontally between the frames by more than a cut, which
//! `shaker sim front` sets to the smallest shift the camera resolves
//! (`SimCamera::resolvable_displacement_m`); the awake flags are not used (see
//! [`displaced_flags`]; [`pair_moving_flags`] keeps the older awake-or-displaced rule for
//! comparison). The region is morphologically closed by a disk of the same radius the pipeline
//! closes with, keeping only connected regions of at least `min_region_m2`. It is rasterised on
//! a fine grid (`grid_m`, 0.25 mm by default, finer than the 0.65 mm camera pixel; only the
//! movers' bounding box is rasterised):
//! dilation is exact (disks of radius r_bead + r_close), erosion uses the exact Euclidean
//! distance transform. The perimeter is measured by the Cauchy–Crofton formula (boundary
//! crossings along rows, columns and both diagonals), an estimator independent of the
//! pipeline's contour tracing, and like the pipeline it leaves out boundary lying within
//! `wall_margin_m` of the wall (the gas meeting the wall is not a front).

use image::{GrayImage, Luma};
use imageproc::distance_transform::euclidean_squared_distance_transform;
use imageproc::region_labelling::{Connectivity, connected_components};

/// How the gaseous region is drawn from bead data; match it to the pipeline's settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GasRegionSpec {
    /// Radius of the closing disk (m).
    pub closing_radius_m: f64,
    /// Connected regions smaller than this are not gas (isolated spontaneous movers), m².
    pub min_region_m2: f64,
    /// Boundary closer than this to the wall does not count as perimeter (m).
    pub wall_margin_m: f64,
    /// Raster cell size (m).
    pub grid_m: f64,
}

impl Default for GasRegionSpec {
    fn default() -> Self {
        Self {
            closing_radius_m: 4.0e-3,
            min_region_m2: 0.5e-4,
            wall_margin_m: 6.0e-3,
            grid_m: 2.5e-4,
        }
    }
}

/// The bead layer at one instant.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot<'a> {
    /// Bead centres in m from the plate centre.
    pub positions_m: &'a [[f64; 3]],
    /// Which beads move (same indexing).
    pub moving: &'a [bool],
}

/// The true gaseous region.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TrueGas {
    pub area_cm2: f64,
    pub perimeter_cm: f64,
    /// Connected regions kept.
    pub regions: usize,
    /// Beads moving in any of the snapshots.
    pub moving_beads: usize,
}

/// Which beads moved during a frame pair: awake (`moving`) at either frame, or displaced
/// horizontally by more than `min_displacement_m` between the two positions.
pub fn pair_moving_flags(
    before: Snapshot<'_>,
    after: Snapshot<'_>,
    min_displacement_m: f64,
) -> Vec<bool> {
    let n = before.positions_m.len().min(after.positions_m.len());
    let lim2 = min_displacement_m * min_displacement_m;
    (0..n)
        .map(|i| {
            let (p, q) = (before.positions_m[i], after.positions_m[i]);
            let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
            before.moving.get(i).copied().unwrap_or(false)
                || after.moving.get(i).copied().unwrap_or(false)
                || d2 > lim2
        })
        .collect()
}

/// Which beads moved during a frame pair, by displacement alone: horizontal displacement
/// between the two positions larger than `min_displacement_m`.
///
/// This is the ground truth's definition of "moving". The simulator's awake flag is not used: a
/// bead riding the plate is awake while it creeps by micrometres, and where the local plate
/// acceleration exceeds g (Γ·(1 + rocking) > 1) whole regions are awake yet motionless, so
/// neither a camera nor the paper's difference images would call them gas.
pub fn displaced_flags(
    before: &[[f64; 3]],
    after: &[[f64; 3]],
    min_displacement_m: f64,
) -> Vec<bool> {
    let lim2 = min_displacement_m * min_displacement_m;
    before
        .iter()
        .zip(after)
        .map(|(p, q)| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) > lim2)
        .collect()
}

/// Area (cm²) of the true gaseous region; see [`true_gas_region`].
pub fn true_gas_area_cm2(
    snapshots: &[Snapshot<'_>],
    bead_diameter_m: f64,
    plate_radius_m: f64,
    spec: &GasRegionSpec,
) -> f64 {
    true_gas_region(snapshots, bead_diameter_m, plate_radius_m, spec).area_cm2
}

/// The true gaseous region (area and front perimeter) over the given snapshots.
pub fn true_gas_region(
    snapshots: &[Snapshot<'_>],
    bead_diameter_m: f64,
    plate_radius_m: f64,
    spec: &GasRegionSpec,
) -> TrueGas {
    let h = spec.grid_m;
    let r_bead = 0.5 * bead_diameter_m;
    let r_close = spec.closing_radius_m.max(0.0);
    let is_moving = |s: &Snapshot<'_>, i: usize| s.moving.get(i).copied().unwrap_or(false);
    let count = snapshots.iter().map(|s| s.moving.len()).max().unwrap_or(0);
    // Raster only the bounding box of the movers, padded so the dilation never clips.
    let pad = r_bead + 2.0 * r_close + 2.0 * h;
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for s in snapshots {
        for (i, p) in s.positions_m.iter().enumerate() {
            if is_moving(s, i) {
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
        }
    }
    if lo[0] > hi[0] {
        return TrueGas {
            area_cm2: 0.0,
            perimeter_cm: 0.0,
            regions: 0,
            moving_beads: 0,
        };
    }
    let origin = [lo[0] - pad, lo[1] - pad];
    let nx = ((hi[0] - lo[0] + 2.0 * pad) / h).ceil() as u32;
    let ny = ((hi[1] - lo[1] + 2.0 * pad) / h).ceil() as u32;
    let to_cell = |x: f64, k: usize| (x - origin[k]) / h;
    let centre = |i: u32, k: usize| (i as f64 + 0.5) * h + origin[k];

    // Dilated set: disks of radius r_bead + r_close at every moving bead, in every snapshot.
    let mut dilated = GrayImage::new(nx, ny);
    let rd = r_bead + r_close;
    let mut moving_beads = 0;
    for i in 0..count {
        let mut any = false;
        for s in snapshots {
            if is_moving(s, i)
                && let Some(p) = s.positions_m.get(i)
            {
                any = true;
                paint_disk(&mut dilated, to_cell(p[0], 0), to_cell(p[1], 1), rd / h);
            }
        }
        moving_beads += any as usize;
    }
    // Erosion: keep cells at distance > r_close from every cell outside the dilated set.
    let mut outside = GrayImage::new(nx, ny);
    for (d, o) in dilated.pixels().zip(outside.pixels_mut()) {
        o.0[0] = if d.0[0] == 0 { 255 } else { 0 };
    }
    let dist2 = euclidean_squared_distance_transform(&outside);
    let lim2 = (r_close / h).powi(2);
    let mut closed = GrayImage::new(nx, ny);
    for (c, d) in closed.pixels_mut().zip(dist2.pixels()) {
        c.0[0] = if d.0[0] > lim2 { 255 } else { 0 };
    }
    // The union of bead disks is contained in its closing, so add it back exactly (the EDT
    // threshold loses a few cells at the rim).
    let mut beads = GrayImage::new(nx, ny);
    for i in 0..count {
        for s in snapshots {
            if is_moving(s, i)
                && let Some(p) = s.positions_m.get(i)
            {
                paint_disk(&mut beads, to_cell(p[0], 0), to_cell(p[1], 1), r_bead / h);
            }
        }
    }
    for (c, b) in closed.pixels_mut().zip(beads.pixels()) {
        c.0[0] |= b.0[0];
    }

    // Keep regions of at least min_region.
    let labels = connected_components(&closed, Connectivity::Eight, Luma([0u8]));
    let mut sizes: Vec<u64> = Vec::new();
    for l in labels.pixels() {
        let l = l.0[0] as usize;
        if l >= sizes.len() {
            sizes.resize(l + 1, 0);
        }
        sizes[l] += 1;
    }
    let min_cells = (spec.min_region_m2 / (h * h)).ceil() as u64;
    let keep: Vec<bool> = sizes
        .iter()
        .enumerate()
        .map(|(l, &s)| l != 0 && s >= min_cells)
        .collect();
    let regions = keep.iter().filter(|&&k| k).count();
    let inside = |x: u32, y: u32| keep[labels.get_pixel(x, y).0[0] as usize];

    let mut cells = 0u64;
    for l in labels.pixels() {
        cells += keep[l.0[0] as usize] as u64;
    }
    // Cauchy–Crofton: P ≈ (π/8) h (N_row + N_col + (N_diag + N_anti)/√2), counting only crossings
    // whose midpoint lies inside the plate at more than wall_margin from the wall.
    let r_front = plate_radius_m - spec.wall_margin_m;
    let counts = |x0: u32, y0: u32, x1: u32, y1: u32| -> u64 {
        if inside(x0, y0) == inside(x1, y1) {
            return 0;
        }
        let mx = 0.5 * (centre(x0, 0) + centre(x1, 0));
        let my = 0.5 * (centre(y0, 1) + centre(y1, 1));
        (mx * mx + my * my < r_front * r_front) as u64
    };
    let (mut n_row, mut n_col, mut n_diag) = (0u64, 0u64, 0u64);
    for y in 0..ny {
        for x in 0..nx {
            if x + 1 < nx {
                n_row += counts(x, y, x + 1, y);
            }
            if y + 1 < ny {
                n_col += counts(x, y, x, y + 1);
                if x + 1 < nx {
                    n_diag += counts(x, y, x + 1, y + 1);
                }
                if x > 0 {
                    n_diag += counts(x, y, x - 1, y + 1);
                }
            }
        }
    }
    let perimeter_m = std::f64::consts::PI / 8.0
        * h
        * (n_row as f64 + n_col as f64 + n_diag as f64 / std::f64::consts::SQRT_2);
    TrueGas {
        area_cm2: cells as f64 * h * h * 1e4,
        perimeter_cm: perimeter_m * 100.0,
        regions,
        moving_beads,
    }
}

/// Sets the cells whose centres lie within `r` (cells) of (`cx`, `cy`) (cell coordinates).
fn paint_disk(img: &mut GrayImage, cx: f64, cy: f64, r: f64) {
    let (w, hgt) = img.dimensions();
    let y0 = (cy - r - 0.5).floor().max(0.0) as u32;
    let y1 = ((cy + r - 0.5).ceil().max(0.0) as u32).min(hgt.saturating_sub(1));
    for y in y0..=y1 {
        let dy = y as f64 + 0.5 - cy;
        let span2 = r * r - dy * dy;
        if span2 < 0.0 {
            continue;
        }
        let span = span2.sqrt();
        let x0 = (cx - span - 0.5).ceil().max(0.0) as u32;
        let x1 = (cx + span - 0.5).floor();
        if x1 < 0.0 {
            continue;
        }
        let x1 = (x1 as u32).min(w.saturating_sub(1));
        for x in x0..=x1 {
            img.put_pixel(x, y, Luma([255]));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: f64 = 1.59e-3;

    /// Moving beads on a square lattice (spacing 1 mm, below the bead diameter) filling a disk
    /// of radius `rad`: the region is that disk grown by r_bead, less the raggedness of the
    /// lattice rim (outermost points lie up to a spacing inside `rad`, a quarter on average).
    #[test]
    fn a_filled_disk_of_movers_has_the_disk_area_and_perimeter() {
        let spec = GasRegionSpec {
            grid_m: 2e-4,
            ..GasRegionSpec::default()
        };
        let rad = 0.03;
        let step = 1e-3;
        let mut pos = Vec::new();
        let k = (rad / step) as i32;
        for i in -k..=k {
            for j in -k..=k {
                let (x, y) = (i as f64 * step, j as f64 * step);
                if x * x + y * y <= rad * rad {
                    pos.push([x, y, D / 2.0]);
                }
            }
        }
        let moving = vec![true; pos.len()];
        let g = true_gas_region(
            &[Snapshot {
                positions_m: &pos,
                moving: &moving,
            }],
            D,
            0.16,
            &spec,
        );
        // A rim error of ±step/4 is ±1.6 % in area; allow 3 %.
        let r_eff = (rad + D / 2.0 - step / 4.0) * 100.0;
        let a = std::f64::consts::PI * r_eff * r_eff;
        assert!((g.area_cm2 / a - 1.0).abs() < 0.03, "{} vs {a}", g.area_cm2);
        let p = 2.0 * std::f64::consts::PI * r_eff;
        assert!(
            (g.perimeter_cm / p - 1.0).abs() < 0.03,
            "{} vs {p}",
            g.perimeter_cm
        );
        assert_eq!(g.regions, 1);
        assert_eq!(g.moving_beads, pos.len());
    }

    #[test]
    fn crofton_perimeter_of_an_exact_disk() {
        // No closing: a single huge "bead" is an exact disk; Crofton should give 2πr to < 1 %.
        let spec = GasRegionSpec {
            closing_radius_m: 0.0,
            min_region_m2: 0.0,
            wall_margin_m: 0.0,
            grid_m: 2e-4,
        };
        let d = 0.04;
        let pos = [[0.01, 0.0, 0.0]];
        let g = true_gas_region(
            &[Snapshot {
                positions_m: &pos,
                moving: &[true],
            }],
            d,
            0.16,
            &spec,
        );
        let p = std::f64::consts::PI * d * 100.0;
        assert!(
            (g.perimeter_cm / p - 1.0).abs() < 0.01,
            "{} vs {p}",
            g.perimeter_cm
        );
        let a = std::f64::consts::PI * (d * 50.0).powi(2);
        assert!((g.area_cm2 / a - 1.0).abs() < 0.01);
    }

    #[test]
    fn a_bead_that_moved_between_frames_counts_even_if_asleep_at_both() {
        let a = [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0]];
        let b = [[0.0, 0.0, 0.0], [0.012, 0.0, 0.0], [0.02, 0.0, 0.0]];
        let flags = pair_moving_flags(
            Snapshot {
                positions_m: &a,
                moving: &[false, false, true],
            },
            Snapshot {
                positions_m: &b,
                moving: &[false, false, false],
            },
            1e-5,
        );
        assert_eq!(flags, vec![false, true, true]);
    }

    #[test]
    fn displacement_alone_decides_who_moved() {
        let a = [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0]];
        let b = [[0.0, 0.0, 1e-3], [0.0102, 0.0, 0.0], [0.02, 1e-4, 0.0]];
        // Vertical motion does not count; 0.2 mm does, 0.1 mm does not at a 0.15 mm cut.
        assert_eq!(displaced_flags(&a, &b, 1.5e-4), vec![false, true, false]);
    }

    #[test]
    fn resting_beads_and_small_specks_are_not_gas() {
        let spec = GasRegionSpec::default();
        let pos = [[0.0, 0.0, 0.0], [0.05, 0.0, 0.0]];
        let none = true_gas_region(
            &[Snapshot {
                positions_m: &pos,
                moving: &[false, false],
            }],
            D,
            0.16,
            &spec,
        );
        assert_eq!(none.area_cm2, 0.0);
        // One lone mover: its disk (0.02 cm²) is below the 0.5 cm² minimum region.
        let one = true_gas_region(
            &[Snapshot {
                positions_m: &pos,
                moving: &[true, false],
            }],
            D,
            0.16,
            &spec,
        );
        assert_eq!(one.area_cm2, 0.0);
        assert_eq!(one.moving_beads, 1);
    }
}
