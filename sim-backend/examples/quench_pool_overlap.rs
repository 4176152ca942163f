//! How far apart the quenched states of a pool are: branches of one gas at the quench's Γ, each
//! cooled as a quench cools (drive off, free cooling until every bead sleeps), compared by the
//! overlap of their resting positions.
//!
//! Run: `cargo run --release -p shaker-sim --example quench_pool_overlap -- [scene.toml] [seed]
//! [gaps_s]` (defaults scenes/small.toml, 1, `0.01,0.02,0.05,0.1,0.2,0.5,1,2`). Prints one JSON
//! object.
//!
//! The reference state is the gas after the scene's `quench.duration_s`, cooled. For each gap Δ:
//! - `later`: the same gas run on for Δ, cooled (successive members of one pool);
//! - `reseeded`: a copy of the reference gas with its random stream reseeded, run on for Δ and
//!   cooled, against the gas itself run on for Δ and cooled (two rigs' pools from one warm-up).
//!
//! Overlaps, both between two states of the same beads:
//! - `site`: the fraction of beads of one state with a bead of the other within 0.3 d — 1 for
//!   equal states; for unrelated states at coverage c it is the chance that a disc of radius
//!   0.3 d around a point holds a bead centre, c·(2·0.3)² = 0.36 c (0.18 at c = 0.5) for
//!   uncorrelated centres (less for hard discs, which cannot stand closer than d);
//! - `identity`: the fraction of beads within 0.3 d of their own position in the other state;
//! - `density`: the correlation coefficient of the bead counts in cells of 5 d wholly inside
//!   the plate (the coarse density field; 0 for unrelated states, up to sampling noise).
//!
//! Two independent quenches (the scene seeded with `seed` and `seed + 1`) give the baseline of
//! unrelated states.

use shaker_sim::layer::{Layer, Scene};

/// Within this fraction of a diameter two centres count as the same site.
const SAME_SITE_D: f64 = 0.3;
/// Side of the cells of the coarse density field, in diameters.
const DENSITY_CELL_D: f64 = 5.0;

/// The layer cooled as a quench cools it (drive off, until every bead sleeps or the cap).
fn cooled(gas: &Layer, freq_hz: f64, max_cooling_s: f64) -> Layer {
    let mut l = gas.clone();
    l.set_drive(freq_hz, 0.0);
    let t0 = l.time_s();
    while l.moving_count() > 0 && l.time_s() - t0 < max_cooling_s {
        l.advance(0.05);
    }
    l
}

/// Fraction of `b`'s centres with a centre of `a` within `r` (x–y), by a cell grid of width r.
fn site_overlap(a: &[[f64; 3]], b: &[[f64; 3]], r: f64) -> f64 {
    use std::collections::HashMap;
    let key = |p: &[f64; 3]| ((p[0] / r).floor() as i64, (p[1] / r).floor() as i64);
    let mut grid: HashMap<(i64, i64), Vec<[f64; 3]>> = HashMap::new();
    for p in a {
        grid.entry(key(p)).or_default().push(*p);
    }
    let hit = |p: &[f64; 3]| {
        let (cx, cy) = key(p);
        (cx - 1..=cx + 1).any(|x| {
            (cy - 1..=cy + 1).any(|y| {
                grid.get(&(x, y)).is_some_and(|v| {
                    v.iter()
                        .any(|q| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) <= r * r)
                })
            })
        })
    };
    b.iter().filter(|p| hit(p)).count() as f64 / b.len().max(1) as f64
}

/// Pearson correlation of the bead counts of two states in square cells of side `side` that lie
/// wholly within `inside` of the plate centre (the coarse density field away from the rim:
/// large-scale structure that bead-scale overlaps do not see; cells cut by the rim would
/// correlate any two states through the plate's outline alone).
fn density_correlation(a: &[[f64; 3]], b: &[[f64; 3]], side: f64, inside: f64) -> f64 {
    use std::collections::HashMap;
    let count = |s: &[[f64; 3]]| {
        let mut m: HashMap<(i64, i64), f64> = HashMap::new();
        for p in s {
            *m.entry(((p[0] / side).floor() as i64, (p[1] / side).floor() as i64))
                .or_default() += 1.0;
        }
        m
    };
    let (ca, cb) = (count(a), count(b));
    let within = |&(x, y): &(i64, i64)| {
        let far = |k: i64| (k as f64 * side).abs().max(((k + 1) as f64 * side).abs());
        far(x).hypot(far(y)) <= inside
    };
    let keys: std::collections::BTreeSet<_> =
        ca.keys().chain(cb.keys()).copied().filter(within).collect();
    let n = keys.len() as f64;
    let pairs: Vec<(f64, f64)> = keys
        .iter()
        .map(|k| {
            (
                ca.get(k).copied().unwrap_or(0.0),
                cb.get(k).copied().unwrap_or(0.0),
            )
        })
        .collect();
    let (ma, mb) = (
        pairs.iter().map(|p| p.0).sum::<f64>() / n,
        pairs.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let cov: f64 = pairs.iter().map(|p| (p.0 - ma) * (p.1 - mb)).sum();
    let va: f64 = pairs.iter().map(|p| (p.0 - ma).powi(2)).sum();
    let vb: f64 = pairs.iter().map(|p| (p.1 - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

/// Fraction of beads within `r` (x–y) of their own position in the other state.
fn identity_overlap(a: &[[f64; 3]], b: &[[f64; 3]], r: f64) -> f64 {
    let n = a.len().min(b.len());
    let same = (0..n)
        .filter(|&i| (a[i][0] - b[i][0]).powi(2) + (a[i][1] - b[i][1]).powi(2) <= r * r)
        .count();
    same as f64 / n.max(1) as f64
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).cloned().unwrap_or_else(|| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes/small.toml").to_string()
    });
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let gaps: Vec<f64> = args
        .get(3)
        .map_or("0.01,0.02,0.05,0.1,0.2,0.5,1,2", String::as_str)
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let scene = Scene::from_file(&path)?;
    let q = scene.quench.clone();
    let r = SAME_SITE_D * scene.bead_diameter_m();

    let warm = |seed: u64| {
        let mut l = Layer::new(&scene, seed);
        l.set_drive(q.freq_hz, q.accel_g);
        l.advance(q.duration_s);
        l
    };
    let gas = warm(seed);
    let reference = cooled(&gas, q.freq_hz, q.max_cooling_s);
    let ref_pos = reference.positions_m().to_vec();
    let other = cooled(&warm(seed + 1), q.freq_hz, q.max_cooling_s);
    let side = DENSITY_CELL_D * scene.bead_diameter_m();
    let inside = reference.plate_radius_m() - scene.bead_diameter_m();
    let baseline = (
        site_overlap(&ref_pos, other.positions_m(), r),
        identity_overlap(&ref_pos, other.positions_m(), r),
        density_correlation(&ref_pos, other.positions_m(), side, inside),
    );

    let mut rows = Vec::new();
    let mut later_gas = gas.clone();
    let mut reseeded_gas = gas.clone();
    reseeded_gas.reseed(seed ^ 0x9e37_79b9_7f4a_7c15);
    let mut done = 0.0;
    for &gap in &gaps {
        later_gas.advance(gap - done);
        reseeded_gas.advance(gap - done);
        done = gap;
        let later = cooled(&later_gas, q.freq_hz, q.max_cooling_s);
        let sibling = cooled(&reseeded_gas, q.freq_hz, q.max_cooling_s);
        let lp = later.positions_m();
        rows.push(format!(
            "{{\"gap_s\": {gap}, \"later_site\": {:.4}, \"later_identity\": {:.4}, \
             \"later_density\": {:.4}, \"reseeded_site\": {:.4}, \"reseeded_identity\": {:.4}, \
             \"reseeded_density\": {:.4}, \"later_asleep\": {}}}",
            site_overlap(&ref_pos, lp, r),
            identity_overlap(&ref_pos, lp, r),
            density_correlation(&ref_pos, lp, side, inside),
            site_overlap(lp, sibling.positions_m(), r),
            identity_overlap(lp, sibling.positions_m(), r),
            density_correlation(lp, sibling.positions_m(), side, inside),
            later.moving_count() == 0,
        ));
    }
    println!(
        "{{\"scene\": \"{path}\", \"beads\": {}, \"seed\": {seed}, \"same_site_d\": {SAME_SITE_D}, \
         \"independent_site\": {:.4}, \"independent_identity\": {:.4}, \"independent_density\": {:.4}, \
         \"density_cell_d\": {DENSITY_CELL_D}, \"reference_asleep\": {}, \"gaps\": [{}]}}",
        reference.len(),
        baseline.0,
        baseline.1,
        baseline.2,
        reference.moving_count() == 0,
        rows.join(", ")
    );
    Ok(())
}
