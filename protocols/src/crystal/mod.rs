//! The crystalline phase: local bond-orientational order ψ6 and crystalline regions.
//!
//! For bead j with neighbours k (centres closer than a cutoff in the plate's plane),
//! ψ6(j) = (1/N_j) Σ_k exp(6iθ_jk), θ_jk the angle of the bond j→k. |ψ6| = 1 for a bead whose
//! neighbours sit at multiples of 60° (a hexagonal patch), 0 for a square lattice (four bonds at
//! 90°: Σ exp(6i·kπ/2) = 0), and for N independent uniform bond angles E|ψ6|² = 1/N, so
//! |ψ6| is small in a disordered layer (E|ψ6| ≈ √(π/(4N)); [`random_mean_abs_psi6`]).
//!
//! **Neighbour rule.** Centres within `cutoff_d` bead diameters (default 1.35 d: beyond the
//! contact shell at 1 d and well inside the second hexagonal shell at √3 d ≈ 1.73 d, at the
//! first minimum of a dense hard-disk layer's g(r)). A bead with fewer than
//! `min_neighbours` (default 4) has no defined local order and is never crystalline.
//!
//! **Crystalline region.** A bead is crystalline if it is at rest, has ≥ `min_neighbours`
//! neighbours and |ψ6| ≥ `threshold` (default 0.7; a bead of a random layer with 4–6 neighbours
//! has E|ψ6| ≈ 0.36–0.44 and rarely exceeds 0.7, a hexagonal patch with thermal disorder keeps
//! |ψ6| > 0.8). Two crystalline neighbours belong to the same region if their lattices point the
//! same way, cos(arg ψ6_j − arg ψ6_k) ≥ `coherence` (0.5: orientations within 10°). A region is
//! kept if it has ≥ `min_region_beads` beads (default 7: a bead and its six neighbours). Its area
//! is the beads' Voronoi area in a hexagonal packing at the region's mean bond length b,
//! N·(√3/2)·b², so a close-packed region of N beads has the area they cover on the plate.
//!
//! The same functions run on the simulator's bead centres (ground truth) and on centres found
//! in camera frames ([`centres`]).

pub mod centres;
pub mod draw;
pub mod neighbours;
pub mod points;

pub use neighbours::neighbours;

#[cfg(test)]
mod tests;

use serde::{Deserialize, Serialize};

/// Settings of the crystal detector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CrystalConfig {
    /// Neighbours: centres closer than this many bead diameters.
    pub cutoff_d: f64,
    /// A bead needs at least this many neighbours for its ψ6 to count.
    pub min_neighbours: usize,
    /// |ψ6| at or above this is locally hexagonal.
    pub threshold: f64,
    /// Neighbouring crystalline beads are one region if cos(Δ arg ψ6) ≥ this.
    pub coherence: f64,
    /// Regions with fewer beads are not a crystal.
    pub min_region_beads: usize,
    /// A bead is at rest if it moved less than this many diameters between the two looks.
    pub rest_d: f64,
}

impl Default for CrystalConfig {
    fn default() -> Self {
        Self {
            cutoff_d: 1.35,
            min_neighbours: 4,
            threshold: 0.7,
            coherence: 0.5,
            min_region_beads: 7,
            rest_d: 0.1,
        }
    }
}

/// A setting that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("crystal detector setting {field} = {value}: {why}")]
pub struct CrystalConfigError {
    pub field: &'static str,
    pub value: f64,
    pub why: &'static str,
}

impl CrystalConfig {
    pub fn validate(&self) -> Result<(), CrystalConfigError> {
        let bad = |field, value, why| Err(CrystalConfigError { field, value, why });
        if !(self.cutoff_d.is_finite() && self.cutoff_d > 1.0 && self.cutoff_d < 1.732) {
            return bad(
                "cutoff_d",
                self.cutoff_d,
                "must lie between the contact distance 1 and the second shell √3",
            );
        }
        if !(self.threshold.is_finite() && self.threshold > 0.0 && self.threshold <= 1.0) {
            return bad("threshold", self.threshold, "must lie in (0, 1]");
        }
        if !(self.coherence.is_finite() && (-1.0..=1.0).contains(&self.coherence)) {
            return bad("coherence", self.coherence, "must lie in [-1, 1]");
        }
        if self.min_neighbours < 2 {
            return bad(
                "min_neighbours",
                self.min_neighbours as f64,
                "must be at least 2",
            );
        }
        if self.min_region_beads == 0 {
            return bad("min_region_beads", 0.0, "must be at least 1");
        }
        if !(self.rest_d.is_finite() && self.rest_d > 0.0) {
            return bad("rest_d", self.rest_d, "must be positive");
        }
        Ok(())
    }
}

/// Local order of one bead.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Psi6 {
    pub re: f64,
    pub im: f64,
    pub neighbours: usize,
}

impl Psi6 {
    pub fn abs(&self) -> f64 {
        self.re.hypot(self.im)
    }
}

/// ψ6 of every point over the given neighbour lists.
pub fn psi6_with(points: &[[f64; 2]], nbrs: &[Vec<usize>]) -> Vec<Psi6> {
    points
        .iter()
        .zip(nbrs)
        .map(|(p, nb)| {
            if nb.is_empty() {
                return Psi6::default();
            }
            let (mut re, mut im) = (0.0, 0.0);
            for &k in nb {
                let theta = (points[k][1] - p[1]).atan2(points[k][0] - p[0]);
                re += (6.0 * theta).cos();
                im += (6.0 * theta).sin();
            }
            let n = nb.len() as f64;
            Psi6 {
                re: re / n,
                im: im / n,
                neighbours: nb.len(),
            }
        })
        .collect()
}

/// ψ6 of every point, neighbours within `cutoff`.
pub fn psi6(points: &[[f64; 2]], cutoff: f64) -> Vec<Psi6> {
    psi6_with(points, &neighbours(points, cutoff))
}

/// E|ψ6| for `n` independent bond angles uniform on the circle. |ψ6|·n is the distance
/// covered by a 2-D random walk of n unit steps, so E|ψ6|² = 1/n exactly and, for large n,
/// E|ψ6| → √(π/(4n)) (Rayleigh). Exact for n = 1 (1) and n = 2 (2/π); from n = 3 on the
/// asymptotic form with its first correction, √(π/(4n))·(1 + 1/(16n)), which is within 0.5 %
/// of a Monte-Carlo estimate of the walk for every n ≥ 3 (tested).
pub fn random_mean_abs_psi6(n: usize) -> f64 {
    match n {
        0 => 0.0,
        1 => 1.0,
        2 => 2.0 / std::f64::consts::PI,
        _ => {
            let n = n as f64;
            (std::f64::consts::PI / (4.0 * n)).sqrt() * (1.0 + 1.0 / (16.0 * n))
        }
    }
}

/// One crystalline region.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CrystalRegion {
    pub beads: usize,
    pub area_cm2: f64,
    /// Mean |ψ6| of its beads.
    pub mean_abs_psi6: f64,
    /// Centroid (cm from the plate centre).
    pub centre_cm: [f64; 2],
}

/// What the crystal detector found in one look at the layer.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CrystalSummary {
    /// Beads (or centres found) looked at.
    pub beads: usize,
    /// Of them, at rest.
    pub at_rest: usize,
    /// Mean |ψ6| over beads at rest with ≥ `min_neighbours` neighbours (0 if none).
    pub mean_abs_psi6_at_rest: f64,
    /// Beads in kept crystalline regions.
    pub crystal_beads: usize,
    /// Their fraction of all beads.
    pub crystal_fraction: f64,
    /// Number of kept regions.
    pub regions: usize,
    /// Total area of the kept regions.
    pub area_cm2: f64,
    /// Beads in the largest region.
    pub largest_region_beads: usize,
    /// Every kept region, largest first.
    pub region_list: Vec<CrystalRegion>,
}

/// Finds crystalline regions among `points_m` (centres in m from the plate centre),
/// `at_rest[i]` saying whether bead i is at rest. Returns the summary and, per bead, whether it
/// belongs to a kept region.
pub fn crystal_regions(
    points_m: &[[f64; 2]],
    at_rest: &[bool],
    bead_diameter_m: f64,
    cfg: &CrystalConfig,
) -> (CrystalSummary, Vec<bool>) {
    let n = points_m.len();
    let nbrs = neighbours(points_m, cfg.cutoff_d * bead_diameter_m);
    let psi = psi6_with(points_m, &nbrs);
    let rest = |i: usize| at_rest.get(i).copied().unwrap_or(false);
    let ordered: Vec<bool> = (0..n)
        .map(|i| rest(i) && psi[i].neighbours >= cfg.min_neighbours)
        .collect();
    let crystalline: Vec<bool> = (0..n)
        .map(|i| ordered[i] && psi[i].abs() >= cfg.threshold)
        .collect();
    let (mut sum, mut cnt) = (0.0, 0usize);
    for i in 0..n {
        if ordered[i] {
            sum += psi[i].abs();
            cnt += 1;
        }
    }
    // Connected components of crystalline beads with coherent orientations.
    let coherent = |j: usize, k: usize| {
        let (a, b) = (psi[j], psi[k]);
        let dot = a.re * b.re + a.im * b.im;
        dot >= cfg.coherence * a.abs() * b.abs()
    };
    let mut label = vec![usize::MAX; n];
    let mut member = vec![false; n];
    let mut regions = Vec::new();
    let mut stack = Vec::new();
    for s in 0..n {
        if !crystalline[s] || label[s] != usize::MAX {
            continue;
        }
        let id = s;
        label[s] = id;
        stack.push(s);
        let mut beads = Vec::new();
        while let Some(j) = stack.pop() {
            beads.push(j);
            for &k in &nbrs[j] {
                if crystalline[k] && label[k] == usize::MAX && coherent(j, k) {
                    label[k] = id;
                    stack.push(k);
                }
            }
        }
        if beads.len() < cfg.min_region_beads {
            continue;
        }
        let (mut bond_sum, mut bonds) = (0.0, 0usize);
        let (mut ps, mut cx, mut cy) = (0.0, 0.0, 0.0);
        for &j in &beads {
            member[j] = true;
            ps += psi[j].abs();
            cx += points_m[j][0];
            cy += points_m[j][1];
            for &k in &nbrs[j] {
                bond_sum +=
                    (points_m[k][0] - points_m[j][0]).hypot(points_m[k][1] - points_m[j][1]);
                bonds += 1;
            }
        }
        let m = beads.len() as f64;
        let b = if bonds > 0 {
            bond_sum / bonds as f64
        } else {
            bead_diameter_m
        };
        regions.push(CrystalRegion {
            beads: beads.len(),
            area_cm2: m * 0.75_f64.sqrt() * b * b * 1e4,
            mean_abs_psi6: ps / m,
            centre_cm: [cx / m * 100.0, cy / m * 100.0],
        });
    }
    regions.sort_by_key(|r| std::cmp::Reverse(r.beads));
    let crystal_beads = regions.iter().map(|r| r.beads).sum();
    let summary = CrystalSummary {
        beads: n,
        at_rest: (0..n).filter(|&i| rest(i)).count(),
        mean_abs_psi6_at_rest: if cnt > 0 { sum / cnt as f64 } else { 0.0 },
        crystal_beads,
        crystal_fraction: if n > 0 {
            crystal_beads as f64 / n as f64
        } else {
            0.0
        },
        regions: regions.len(),
        area_cm2: regions.iter().map(|r| r.area_cm2).sum(),
        largest_region_beads: regions.first().map(|r| r.beads).unwrap_or(0),
        region_list: regions,
    };
    (summary, member)
}

/// Which beads are at rest between two looks: displaced in the plane by less than `rest_m`.
pub fn at_rest_between(before_m: &[[f64; 3]], after_m: &[[f64; 3]], rest_m: f64) -> Vec<bool> {
    before_m
        .iter()
        .zip(after_m)
        .map(|(a, b)| (b[0] - a[0]).hypot(b[1] - a[1]) < rest_m)
        .collect()
}

/// The crystal detector on the simulator's bead centres: beads at rest are those displaced by
/// less than `rest_d` diameters between `before_m` and `after_m` (two looks at the layer, e.g.
/// two frames), ψ6 on the later positions.
pub fn crystal_from_truth(
    before_m: &[[f64; 3]],
    after_m: &[[f64; 3]],
    bead_diameter_m: f64,
    cfg: &CrystalConfig,
) -> (CrystalSummary, Vec<bool>) {
    let rest = at_rest_between(before_m, after_m, cfg.rest_d * bead_diameter_m);
    let xy: Vec<[f64; 2]> = after_m.iter().map(|p| [p[0], p[1]]).collect();
    crystal_regions(&xy, &rest, bead_diameter_m, cfg)
}

/// The crystal detector on camera frames: bead centres found in both frames by `finder`; a
/// centre of `b` is at rest if `a` has one within `rest_d` diameters of it; ψ6 over `b`'s
/// centres. Returns the summary and the centres of `b` (m from the plate centre).
pub fn crystal_from_frames(
    finder: &centres::CentreFinder,
    a: &shaker_drivers::Frame,
    b: &shaker_drivers::Frame,
    cfg: &CrystalConfig,
) -> Result<(CrystalSummary, Vec<[f64; 2]>), centres::CentreError> {
    let d = finder.config().bead_diameter_mm * 1e-3;
    let ca = finder.find(a)?;
    let cb = finder.find(b)?;
    let rest = rest_flags(&ca, &cb, cfg.rest_d * d);
    let (sum, _) = crystal_regions(&cb, &rest, d, cfg);
    Ok((sum, cb))
}

/// For each point of `after`, whether `before` has a point within `tol`.
pub fn rest_flags(before: &[[f64; 2]], after: &[[f64; 2]], tol: f64) -> Vec<bool> {
    let mut all: Vec<[f64; 2]> = after.to_vec();
    all.extend_from_slice(before);
    let na = after.len();
    let nb = neighbours(&all, tol);
    (0..na).map(|i| nb[i].iter().any(|&j| j >= na)).collect()
}

pub use crate::rig::CrystalObservation;

impl CrystalObservation {
    pub fn from_summary(t_s: f64, s: &CrystalSummary) -> Self {
        Self {
            t_s,
            crystal_fraction: s.crystal_fraction,
            regions: s.regions,
            area_cm2: s.area_cm2,
            largest_region_beads: s.largest_region_beads,
            mean_abs_psi6: s.mean_abs_psi6_at_rest,
            at_rest_fraction: if s.beads > 0 {
                s.at_rest as f64 / s.beads as f64
            } else {
                0.0
            },
        }
    }
}
