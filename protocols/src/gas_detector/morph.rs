//! Run-length binary morphology and region labelling for the gas detector.
//!
//! `imageproc` has both (`morphology::close` with `Norm::L2`, `region_labelling`), and the tests
//! below use them as the reference, but on a 512×512 frame its Euclidean closing takes ~33 ms
//! and its labelling ~3 ms (measured with `--release`), far over the 5 ms a frame pair may
//! cost. A thresholded difference image is mostly empty rows and short runs, so working on runs
//! is much cheaper: dilating by the integer disk {dx² + dy² ≤ k²} adds, for each run and each
//! row offset j, the run widened by ⌊√(k² − j²)⌋ (collected in per-row difference arrays);
//! erosion is the dilation of the complement; labels join 8-connected runs of adjacent rows with
//! a union–find. Results are identical to `imageproc`'s (tested).

/// A run of foreground pixels `[x0, x1]` (inclusive) in row `y`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Run {
    pub y: u32,
    pub x0: u32,
    pub x1: u32,
}

/// Foreground (non-zero) runs of a row-major mask, row by row.
pub(crate) fn runs(mask: &[u8], w: usize, h: usize, fg: bool) -> Vec<Run> {
    let mut out = Vec::new();
    for y in 0..h {
        let row = &mask[y * w..(y + 1) * w];
        let mut x = 0;
        while x < w {
            if (row[x] != 0) == fg {
                let x0 = x;
                while x < w && (row[x] != 0) == fg {
                    x += 1;
                }
                out.push(Run {
                    y: y as u32,
                    x0: x0 as u32,
                    x1: (x - 1) as u32,
                });
            } else {
                x += 1;
            }
        }
    }
    out
}

/// Dilation by the integer disk of radius `k`: returns the new mask (0/255).
fn dilate_runs(rs: &[Run], w: usize, h: usize, k: u32) -> Vec<u8> {
    let half: Vec<i64> = (0..=k as i64)
        .map(|j| ((k as i64 * k as i64 - j * j) as f64).sqrt().floor() as i64)
        .collect();
    // Per row, +1 at the start and −1 after the end of every widened run.
    let mut delta = vec![0i32; (w + 1) * h];
    for r in rs {
        for j in -(k as i64)..=k as i64 {
            let y = r.y as i64 + j;
            if y < 0 || y >= h as i64 {
                continue;
            }
            let hw = half[j.unsigned_abs() as usize];
            let a = (r.x0 as i64 - hw).max(0) as usize;
            let b = ((r.x1 as i64 + hw).min(w as i64 - 1) + 1) as usize;
            let base = y as usize * (w + 1);
            delta[base + a] += 1;
            delta[base + b] -= 1;
        }
    }
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        let mut acc = 0i32;
        let d = &delta[y * (w + 1)..(y + 1) * (w + 1)];
        let o = &mut out[y * w..(y + 1) * w];
        for x in 0..w {
            acc += d[x];
            o[x] = if acc > 0 { 255 } else { 0 };
        }
    }
    out
}

/// Morphological closing by the integer Euclidean disk of radius `k` (pixels), as
/// `imageproc::morphology::close(_, Norm::L2, k)`: pixels outside the image count as foreground
/// for the erosion, so regions touching the image edge are not eaten from outside.
pub(crate) fn close_disk(mask: &mut [u8], w: usize, h: usize, k: u32) {
    if k == 0 {
        return;
    }
    let dilated = dilate_runs(&runs(mask, w, h, true), w, h, k);
    let grown_bg = dilate_runs(&runs(&dilated, w, h, false), w, h, k);
    for (m, g) in mask.iter_mut().zip(grown_bg) {
        *m = if g == 0 { 255 } else { 0 };
    }
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[parent[i as usize] as usize];
        parent[i as usize] = p;
        i = p;
    }
    i
}

/// 8-connected regions of the mask: keeps (as 255) only those of at least `min_px` pixels and
/// returns (kept pixel count, kept region count).
pub(crate) fn keep_large_regions(mask: &mut [u8], w: usize, h: usize, min_px: u64) -> (u64, usize) {
    let rs = runs(mask, w, h, true);
    let mut parent: Vec<u32> = (0..rs.len() as u32).collect();
    // Runs of the previous row, as a window into `rs`.
    let (mut prev_lo, mut prev_hi) = (0usize, 0usize);
    let mut i = 0;
    while i < rs.len() {
        let y = rs[i].y;
        let mut j = i;
        while j < rs.len() && rs[j].y == y {
            j += 1;
        }
        if prev_hi > prev_lo && rs[prev_lo].y + 1 == y {
            // Two-pointer sweep over overlapping (8-connected: touching diagonally) runs.
            let mut p = prev_lo;
            for c in i..j {
                let (a, b) = (rs[c].x0 as i64 - 1, rs[c].x1 as i64 + 1);
                while p < prev_hi && (rs[p].x1 as i64) < a {
                    p += 1;
                }
                let mut q = p;
                while q < prev_hi && (rs[q].x0 as i64) <= b {
                    let (ra, rb) = (find(&mut parent, c as u32), find(&mut parent, q as u32));
                    if ra != rb {
                        parent[ra.max(rb) as usize] = ra.min(rb);
                    }
                    q += 1;
                }
            }
        }
        prev_lo = i;
        prev_hi = j;
        i = j;
    }
    let mut size = vec![0u64; rs.len()];
    for (c, r) in rs.iter().enumerate() {
        let root = find(&mut parent, c as u32);
        size[root as usize] += (r.x1 - r.x0 + 1) as u64;
    }
    let mut kept = 0u64;
    let mut regions = 0usize;
    for (c, r) in rs.iter().enumerate() {
        let root = find(&mut parent, c as u32) as usize;
        if root == c && size[c] >= min_px {
            regions += 1;
        }
        if size[root] < min_px {
            let y = r.y as usize * w;
            mask[y + r.x0 as usize..=y + r.x1 as usize].fill(0);
        } else {
            kept += (r.x1 - r.x0 + 1) as u64;
        }
    }
    (kept, regions)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, Luma};
    use imageproc::distance_transform::Norm;
    use imageproc::region_labelling::{Connectivity, connected_components};
    use proptest::prelude::*;

    fn mask_strategy() -> impl Strategy<Value = (usize, usize, Vec<u8>)> {
        (8usize..40, 8usize..40).prop_flat_map(|(w, h)| {
            (
                Just(w),
                Just(h),
                proptest::collection::vec(prop_oneof![4 => Just(0u8), 1 => Just(255u8)], w * h),
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn closing_matches_imageproc((w, h, m) in mask_strategy(), k in 0u32..7) {
            let img = GrayImage::from_raw(w as u32, h as u32, m.clone()).unwrap();
            let reference = imageproc::morphology::close(&img, Norm::L2, k as u8);
            let mut ours = m;
            close_disk(&mut ours, w, h, k);
            prop_assert_eq!(ours, reference.into_raw());
        }

        #[test]
        fn regions_match_imageproc((w, h, m) in mask_strategy(), min_px in 1u64..12) {
            let img = GrayImage::from_raw(w as u32, h as u32, m.clone()).unwrap();
            let labels = connected_components(&img, Connectivity::Eight, Luma([0u8]));
            let mut sizes = std::collections::HashMap::new();
            for l in labels.pixels() {
                if l.0[0] != 0 {
                    *sizes.entry(l.0[0]).or_insert(0u64) += 1;
                }
            }
            let expected: Vec<u8> = labels
                .pixels()
                .map(|l| if l.0[0] != 0 && sizes[&l.0[0]] >= min_px { 255 } else { 0 })
                .collect();
            let mut ours = m;
            let (kept, regions) = keep_large_regions(&mut ours, w, h, min_px);
            prop_assert_eq!(&ours, &expected);
            prop_assert_eq!(kept, expected.iter().filter(|&&p| p != 0).count() as u64);
            prop_assert_eq!(regions, sizes.values().filter(|&&s| s >= min_px).count());
        }
    }
}
