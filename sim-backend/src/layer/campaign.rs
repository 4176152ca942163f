//! The stress campaign: layer scenes over the ranges the engine is meant for — coverage,
//! restitution, drive frequency and acceleration, a tilted (rough) plate surface and roughness
//! kicks — each run from several seeds and checked for the four ways an event engine fails.
//!
//! One case ([`run_case`]) is a 1.2 cm plate (6–165 beads) whose beads share one restitution α
//! (bead, plate and wall), driven at (f, Γ) for [`DRIVE_STEPS`] × [`DRIVE_STEP_S`] with one bead
//! kicked at the start (0.3 m/s, so that a layer below 1 g has something moving), then with the
//! drive off for [`COOL_STEPS`] × [`COOL_STEP_S`]. After every step it checks:
//!
//! - **stall**: [`Layer::try_advance`] returned a [`StallError`](super::StallError) under
//!   [`STALL_GUARD`] (2e5 events at more than 1e6 events per bead per simulated second), or the
//!   whole case took more than [`RUNAWAY_EVENTS_PER_BEAD_PERIOD`] events per bead per drive period
//!   (the property bound of `layer::tests::stress`: chatter costs at most one plate event per 1e-3
//!   period, sustained contacts one per 1e-2 period; a Zeno sequence exceeds it by orders of
//!   magnitude);
//! - **non-finite**: a bead position or velocity, or the energy sum, is NaN or infinite;
//! - **overlap**: two beads closer than d by more than 1e-10 m plus the horizontal-contact bound
//!   (rocking·d·X/R)²/(2d) of two riding beads on the rocking plate (X the plate's amplitude; see
//!   `pair_time`), a bead more than 1e-10 m inside the plate, or a centre more than 1e-12 m beyond
//!   the wall's reach (the tolerances of `layer::tests`);
//! - **energy gain**: with the drive off (the plate still), Σ(½v² + g z) over the beads rises
//!   between two checks by more than [`energy_gain_bound`]: what the engine's contact rules may
//!   give by design (see there) plus round-off. Rises above round-off but within that bound are
//!   counted too ([`CaseResult::floor_gain`]), as a diagnostic. With rotating beads the sum
//!   includes the rotational energy ½·q·r²·ω² (`Layer::specific_energy_with_spin_sum`).
//!
//! **Rotating beads** ([`rough_cases`]): the same grid with a `[friction]` table on every
//! scene, (μ, β0) drawn per case from the bracket measured for small hard spheres (μ ∈ [0.1, 0.3],
//! β0 ∈ [0.3, 0.45]; Foerster et al., Phys. Fluids 6, 1108 (1994)) for bead–bead, bead–plate and
//! bead–wall contacts, and one case in [`SMOOTH_LIMIT_SHARE`] with β0 = −1 (the table on, the
//! smooth limit).

use super::engine::Layer;
use super::scene::{Friction, Scene};
use super::types::{MIN_HOP_PERIODS, SEPARATION_FLOOR_M_PER_S};
use crate::G;

/// Stall guard of a case: (window events, events per bead per simulated second).
pub const STALL_GUARD: (u64, f64) = (200_000, 1e6);
/// Events per bead per drive period above which a case is a runaway (see the module doc).
pub const RUNAWAY_EVENTS_PER_BEAD_PERIOD: f64 = 2000.0;
/// Driven phase: steps and step length (s).
pub const DRIVE_STEPS: usize = 10;
pub const DRIVE_STEP_S: f64 = 0.05;
/// Drive-off phase: steps (each an energy check) and step length (s).
pub const COOL_STEPS: usize = 25;
pub const COOL_STEP_S: f64 = 0.02;
/// The plate of every case (cm): small (6–165 beads), so that one case costs ~20 ms.
pub const PLATE_RADIUS_CM: f64 = 1.2;
/// Tilt of the plate's local normal with the tilt on (rad; the shipped scenes' value).
pub const TILT_RAD: f64 = 0.05;
/// Tolerances of plate penetration and of a centre beyond the wall's reach (m; `layer::tests`:
/// contact times are exact to round-off, the wall is a projection); the overlap tolerance adds
/// the rocking plate's horizontal-contact bound to the first.
pub const PENETRATION_TOL_M: f64 = 1e-10;
pub const WALL_TOL_M: f64 = 1e-12;
/// Roughness kicks with the kicks on: a rate (per bead, at 1 g) and width large enough that
/// resting beads are kicked within a case even at 0.3 g (20·e^(−0.7/0.5) ≈ 5 per bead per
/// second), with the shipped scenes' mean kick speed.
pub const KICK_RATE_AT_1G_HZ: f64 = 20.0;
pub const KICK_WIDTH_G: f64 = 0.5;

/// The rough campaign's bracket of μ and β0 (drawn uniformly), and the share of its cases that
/// draw β0 = −1 (rough table, smooth limit) instead.
pub const MU_RANGE: (f64, f64) = (0.1, 0.3);
pub const BETA0_RANGE: (f64, f64) = (0.3, 0.45);
pub const SMOOTH_LIMIT_SHARE: u64 = 5;

/// The campaign's axes.
pub const COVERAGES: [f64; 4] = [0.03, 0.2, 0.5, 0.8];
pub const RESTITUTIONS: [f64; 4] = [0.5, 0.9, 0.99, 0.999];
pub const FREQUENCIES_HZ: [f64; 4] = [20.0, 60.0, 120.0, 200.0];
pub const ACCELS_G: [f64; 4] = [0.3, 0.9, 2.0, 5.0];

/// One scene of the campaign.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CampaignScene {
    pub coverage: f64,
    /// Restitution of bead–bead, plate and wall impacts.
    pub alpha: f64,
    pub freq_hz: f64,
    pub accel_g: f64,
    /// The plate's local normal tilted by [`TILT_RAD`] at every impact.
    pub tilt: bool,
    /// Roughness kicks of resting beads at [`KICK_RATE_AT_1G_HZ`].
    pub kicks: bool,
    /// Rotating beads: (μ, β0) of every contact (bead, plate, wall); None: smooth spheres (no
    /// `[friction]` table).
    pub friction: Option<(f64, f64)>,
}

impl std::fmt::Display for CampaignScene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "coverage {} alpha {} {} Hz {} g tilt {} kicks {}",
            self.coverage,
            self.alpha,
            self.freq_hz,
            self.accel_g,
            if self.tilt { "on" } else { "off" },
            if self.kicks { "on" } else { "off" }
        )?;
        if let Some((mu, beta0)) = self.friction {
            write!(f, " mu {mu} beta0 {beta0}")?;
        }
        Ok(())
    }
}

impl CampaignScene {
    /// The layer scene: the default scene (rocking 0.03, 2nd harmonic 0.5 %) on the campaign's
    /// plate, with this coverage, restitution, tilt and kicks.
    pub fn scene(&self) -> Scene {
        let mut s = Scene::default();
        s.plate.radius_cm = PLATE_RADIUS_CM;
        s.beads.coverage = self.coverage;
        s.materials.alpha_bead = self.alpha;
        s.materials.alpha_plate = self.alpha;
        s.materials.alpha_wall = self.alpha;
        s.roughness.tilt_rad = if self.tilt { TILT_RAD } else { 0.0 };
        if self.kicks {
            s.roughness.rate_at_1g_hz = KICK_RATE_AT_1G_HZ;
            s.roughness.width_g = KICK_WIDTH_G;
        } else {
            s.roughness.rate_at_1g_hz = 0.0;
        }
        s.friction = self.friction.map(|(mu, beta0)| Friction {
            mu_bead: mu,
            beta0_bead: beta0,
            mu_plate: mu,
            beta0_plate: beta0,
            mu_wall: None,
            beta0_wall: None,
        });
        s
    }
}

/// SplitMix64: the rough campaign's draws (a pure function of its input, so a case is named by
/// its scene index and seed).
fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// (μ, β0) of the rough case of grid scene `index` from seed `seed`: μ and β0 uniform in
/// [`MU_RANGE`] and [`BETA0_RANGE`]; one case in [`SMOOTH_LIMIT_SHARE`] has β0 = −1 (the smooth
/// limit of the rough table).
pub fn friction_draw(index: usize, seed: u64) -> (f64, f64) {
    let a = splitmix(((index as u64) << 32) ^ seed);
    let b = splitmix(a);
    let c = splitmix(b);
    let unit = |x: u64| (x >> 11) as f64 / (1u64 << 53) as f64;
    let mu = MU_RANGE.0 + (MU_RANGE.1 - MU_RANGE.0) * unit(a);
    let beta0 = if c.is_multiple_of(SMOOTH_LIMIT_SHARE) {
        -1.0
    } else {
        BETA0_RANGE.0 + (BETA0_RANGE.1 - BETA0_RANGE.0) * unit(b)
    };
    // Three significant digits: a case's Display names its scene exactly.
    let round = |x: f64| (x * 1000.0).round() / 1000.0;
    (round(mu), round(beta0))
}

/// The rough campaign's cases: every `every`-th scene of [`grid`] from seeds 1..=`seeds`, each
/// with its [`friction_draw`].
pub fn rough_cases(seeds: u64, every: usize) -> Vec<(CampaignScene, u64)> {
    grid()
        .into_iter()
        .enumerate()
        .step_by(every.max(1))
        .flat_map(|(k, sc)| {
            (1..=seeds).map(move |seed| {
                (
                    CampaignScene {
                        friction: Some(friction_draw(k, seed)),
                        ..sc
                    },
                    seed,
                )
            })
        })
        .collect()
}

/// Every scene of the campaign: the product of the axes (4 × 4 × 4 × 4 × 2 × 2 = 1024), in a
/// fixed order.
pub fn grid() -> Vec<CampaignScene> {
    let mut out = Vec::with_capacity(1024);
    for &coverage in &COVERAGES {
        for &alpha in &RESTITUTIONS {
            for &freq_hz in &FREQUENCIES_HZ {
                for &accel_g in &ACCELS_G {
                    for tilt in [false, true] {
                        for kicks in [false, true] {
                            out.push(CampaignScene {
                                coverage,
                                alpha,
                                freq_hz,
                                accel_g,
                                tilt,
                                kicks,
                                friction: None,
                            });
                        }
                    }
                }
            }
        }
    }
    out
}

/// What one case found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CaseResult {
    pub beads: usize,
    pub events: u64,
    /// Events per bead per drive period over the whole case.
    pub events_per_bead_period: f64,
    /// The stall error, if the engine stalled (the case stops there).
    pub stall: Option<String>,
    /// More than [`RUNAWAY_EVENTS_PER_BEAD_PERIOD`] events per bead per period.
    pub runaway: bool,
    pub non_finite: bool,
    /// Worst overlap of two beads, its tolerance, worst plate penetration and worst excursion
    /// beyond the wall's reach over the checks (m; failures: ≥ the tolerance, 1e-10, 1e-12).
    pub overlap_m: f64,
    pub overlap_tol_m: f64,
    pub penetration_m: f64,
    pub wall_excess_m: f64,
    /// Largest rise of the energy sum between two drive-off checks beyond [`energy_gain_bound`]
    /// (J/kg; positive: a failure).
    pub energy_excess: f64,
    /// Largest rise between two drive-off checks above round-off, within the bound or not
    /// (J/kg; 0 if the energy never rose).
    pub floor_gain: f64,
}

impl CaseResult {
    pub fn overlapped(&self) -> bool {
        self.overlap_m >= self.overlap_tol_m
            || self.penetration_m >= PENETRATION_TOL_M
            || self.wall_excess_m >= WALL_TOL_M
    }

    pub fn gained_energy(&self) -> bool {
        self.energy_excess > 0.0
    }

    pub fn failed(&self) -> bool {
        self.stall.is_some()
            || self.runaway
            || self.non_finite
            || self.overlapped()
            || self.gained_energy()
    }
}

/// The most the energy sum Σ(½v² + g z) of a layer on a still plate may rise between two checks
/// without a failure (J/kg). On a still plate collisions and impacts only dissipate, but the
/// contact rules set floors on separation speeds, each at most once per bead per contact: the
/// separation floor [`SEPARATION_FLOOR_M_PER_S`], the stacking hop ½·g·window
/// (`separate_from_plate_bead`, `rest_on_supports`; the window is `MIN_HOP_PERIODS` of the still
/// plate's 1e-2 s period: 4.9e-4 m/s) and the wall's inward floor window·v_t²/(2R_w) for a bead
/// sliding along it at v_t. A bead kept hopping by a floor falls back at the floor speed and
/// leaves at it again, so the floors cannot pile up: between checks each bead gains at most
/// ½·v_f² from the largest floor v_f that applies to it. The bound is that sum over the beads
/// at the larger of their speeds at the two checks, plus round-off of the sum (1e-12 relative).
pub fn energy_gain_bound(layer: &Layer, speeds_before: &[f64], energy: f64) -> f64 {
    let window = MIN_HOP_PERIODS * layer.drive.period_s();
    let stack = 0.5 * G * window;
    let floors: f64 = (0..layer.len())
        .map(|i| {
            let v = layer.velocity_m_per_s(i);
            let vh = v[0]
                .hypot(v[1])
                .max(speeds_before.get(i).copied().unwrap_or(0.0));
            let wall = window * vh * vh / (2.0 * layer.wall_radius_m);
            let vf = stack.max(wall).max(SEPARATION_FLOOR_M_PER_S);
            0.5 * vf * vf
        })
        .sum();
    floors + 1e-12 * energy.abs()
}

fn horizontal_speeds(layer: &Layer) -> Vec<f64> {
    (0..layer.len())
        .map(|i| {
            let v = layer.velocity_m_per_s(i);
            v[0].hypot(v[1])
        })
        .collect()
}

/// The energy sum the drive-off check follows: Σ(½v² + g z), with rotating beads plus the
/// rotational energy (J/kg).
fn energy_sum(layer: &Layer, rough: bool) -> f64 {
    if rough {
        layer.specific_energy_with_spin_sum()
    } else {
        layer.specific_energy_sum()
    }
}

/// Runs one case (see the module doc) from layer seed `seed`.
pub fn run_case(sc: &CampaignScene, seed: u64) -> CaseResult {
    let rough = sc.friction.is_some();
    let mut layer = Layer::new(&sc.scene(), seed);
    layer.set_stall_guard(STALL_GUARD.0, STALL_GUARD.1);
    layer.set_drive(sc.freq_hz, sc.accel_g);
    layer.perturb_near(0.0, 0.0, 0.3);
    let x_max: f64 = layer
        .plate_motion()
        .harmonics
        .iter()
        .map(|h| h.amplitude_m.abs())
        .sum();
    let d = layer.bead_diameter_m();
    let rocking = layer.scene().plate.rocking;
    let overlap_tol =
        PENETRATION_TOL_M + (rocking * d * x_max / layer.plate_radius_m()).powi(2) / (2.0 * d);
    let mut r = CaseResult {
        beads: layer.len(),
        overlap_tol_m: overlap_tol,
        energy_excess: f64::NEG_INFINITY,
        ..CaseResult::default()
    };
    let check = |layer: &Layer, r: &mut CaseResult| {
        let finite = layer.positions_m().iter().flatten().all(|c| c.is_finite())
            && (0..layer.len()).all(|i| {
                layer.velocity_m_per_s(i).iter().all(|c| c.is_finite())
                    && layer.spin_rad_per_s(i).iter().all(|c| c.is_finite())
            });
        r.non_finite |= !finite;
        r.overlap_m = r.overlap_m.max(layer.max_overlap_m());
        r.penetration_m = r.penetration_m.max(layer.max_plate_penetration_m());
        r.wall_excess_m = r.wall_excess_m.max(layer.max_wall_excess_m());
    };
    let mut simulated = 0.0;
    let mut stalled = false;
    for _ in 0..DRIVE_STEPS {
        if let Err(e) = layer.try_advance(DRIVE_STEP_S) {
            r.stall = Some(e.to_string());
            stalled = true;
            break;
        }
        simulated += DRIVE_STEP_S;
        check(&layer, &mut r);
    }
    if !stalled {
        // The drive goes off at the end of a step: the energy is measured from the first
        // check on the still plate (switching off lowers the plate's surface under the beads).
        layer.set_drive(sc.freq_hz, 0.0);
        let mut energy = energy_sum(&layer, rough);
        let mut speeds = horizontal_speeds(&layer);
        r.non_finite |= !energy.is_finite();
        for _ in 0..COOL_STEPS {
            if let Err(e) = layer.try_advance(COOL_STEP_S) {
                r.stall = Some(e.to_string());
                break;
            }
            simulated += COOL_STEP_S;
            check(&layer, &mut r);
            let e = energy_sum(&layer, rough);
            r.non_finite |= !e.is_finite();
            let gain = e - energy;
            let bound = energy_gain_bound(&layer, &speeds, energy);
            r.energy_excess = r.energy_excess.max(gain - bound);
            if gain > 1e-12 * energy.abs() {
                r.floor_gain = r.floor_gain.max(gain);
            }
            energy = e;
            speeds = horizontal_speeds(&layer);
        }
    }
    r.events = layer.events();
    r.events_per_bead_period =
        layer.events() as f64 / (layer.len().max(1) as f64 * simulated.max(1e-9) * sc.freq_hz);
    r.runaway = r.stall.is_none() && r.events_per_bead_period > RUNAWAY_EVENTS_PER_BEAD_PERIOD;
    r
}

/// Counts over many cases.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tally {
    pub cases: u64,
    pub events: u64,
    /// Fewest and most beads of a case.
    pub beads: (usize, usize),
    pub stalls: u64,
    pub runaways: u64,
    pub non_finite: u64,
    pub overlaps: u64,
    pub energy_gains: u64,
    /// Cases whose energy rose above round-off between two drive-off checks, within the bound.
    pub floor_gains: u64,
    /// Largest events per bead per period of a case that did not stall.
    pub worst_events_per_bead_period: f64,
    /// Largest overlap, its ratio to the case's tolerance, plate penetration and wall excess
    /// of any case (m).
    pub worst_overlap_m: f64,
    pub worst_overlap_ratio: f64,
    pub worst_penetration_m: f64,
    pub worst_wall_excess_m: f64,
    /// Largest energy rise within the bound (J/kg).
    pub worst_floor_gain: f64,
    /// Largest energy rise beyond the bound (J/kg; negative: within).
    pub worst_energy_excess: f64,
}

impl Tally {
    pub fn new() -> Self {
        Self {
            beads: (usize::MAX, 0),
            worst_energy_excess: f64::NEG_INFINITY,
            ..Self::default()
        }
    }

    pub fn add(&mut self, r: &CaseResult) {
        self.cases += 1;
        self.events += r.events;
        self.beads = (self.beads.0.min(r.beads), self.beads.1.max(r.beads));
        self.stalls += u64::from(r.stall.is_some());
        self.runaways += u64::from(r.runaway);
        self.non_finite += u64::from(r.non_finite);
        self.overlaps += u64::from(r.overlapped());
        self.energy_gains += u64::from(r.gained_energy());
        self.floor_gains += u64::from(!r.gained_energy() && r.floor_gain > 0.0);
        if r.stall.is_none() {
            self.worst_events_per_bead_period = self
                .worst_events_per_bead_period
                .max(r.events_per_bead_period);
        }
        self.worst_overlap_m = self.worst_overlap_m.max(r.overlap_m);
        self.worst_overlap_ratio = self.worst_overlap_ratio.max(r.overlap_m / r.overlap_tol_m);
        self.worst_penetration_m = self.worst_penetration_m.max(r.penetration_m);
        self.worst_wall_excess_m = self.worst_wall_excess_m.max(r.wall_excess_m);
        if !r.gained_energy() {
            self.worst_floor_gain = self.worst_floor_gain.max(r.floor_gain);
        }
        self.worst_energy_excess = self.worst_energy_excess.max(r.energy_excess);
    }

    /// Failures of any kind.
    pub fn failures(&self) -> u64 {
        self.stalls + self.runaways + self.non_finite + self.overlaps + self.energy_gains
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_spans_the_ranges_and_cases_are_reproducible() {
        let g = grid();
        assert_eq!(g.len(), 1024);
        let (lo, hi) = g.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), s| {
            (lo.min(s.coverage), hi.max(s.coverage))
        });
        assert_eq!((lo, hi), (0.03, 0.8));
        let sc = CampaignScene {
            coverage: 0.2,
            alpha: 0.9,
            freq_hz: 60.0,
            accel_g: 2.0,
            tilt: true,
            kicks: true,
            friction: None,
        };
        let (a, b) = (run_case(&sc, 3), run_case(&sc, 3));
        assert_eq!(a, b);
        assert!(a.events > 1000 && !a.failed(), "{a:?}");
    }

    #[test]
    fn the_energy_check_sees_a_kick_on_the_still_plate() {
        // The bound is what the floors may give (~N·½(4.9e-4 m/s)² = 1e-5 J/kg for 90 beads);
        // one bead kicked at 0.01 m/s gains 5e-5 J/kg, far above it: the check can fail.
        let sc = CampaignScene {
            coverage: 0.4,
            alpha: 0.9,
            freq_hz: 60.0,
            accel_g: 0.3,
            tilt: false,
            kicks: false,
            friction: None,
        };
        let mut layer = Layer::new(&sc.scene(), 1);
        layer.set_drive(sc.freq_hz, 0.0);
        layer.try_advance(0.01).unwrap();
        let (e0, speeds) = (layer.specific_energy_sum(), horizontal_speeds(&layer));
        layer.perturb_near(0.0, 0.0, 0.01);
        let gain = layer.specific_energy_sum() - e0;
        let bound = energy_gain_bound(&layer, &speeds, e0);
        assert!((gain - 0.5 * 0.01 * 0.01).abs() < 1e-9, "gain {gain:e}");
        assert!(bound < 0.5 * gain, "bound {bound:e}, gain {gain:e}");
    }

    #[test]
    fn campaign_cases_that_stalled_now_pass() {
        // Found by the whole campaign (seeds 2 and 19): a kicked bead rising at the wall,
        // between it and an asleep bead backed by another, met the wall and the bead at one
        // instant, for ever (200,000 events in 0 s), until the wall became one more support of
        // `leave_wedge`.
        let stalled = [(0.8, 0.5, 20.0, 0.9, 2), (0.8, 0.5, 60.0, 0.3, 19)];
        for (coverage, alpha, freq_hz, accel_g, seed) in stalled {
            let sc = CampaignScene {
                coverage,
                alpha,
                freq_hz,
                accel_g,
                tilt: false,
                kicks: true,
                friction: None,
            };
            let r = run_case(&sc, seed);
            assert!(r.stall.is_none() && !r.failed(), "{sc} seed {seed}: {r:?}");
        }
    }

    #[test]
    fn rough_campaign_cases_that_failed_now_pass() {
        // Found by the rough slice (seed 1): a free bead rising at plate level between two rough
        // beads whose centres straddle its own by nanometres, each backed by an asleep one
        // (stalls at α 0.5; supports slower than their rolling resistance are at rest in
        // `leave_wedge`); a free bead hopping on a rolling one, given the separation floor
        // alone (energy gain with the drive off at α 0.999; the floor is an impulse between
        // the two); a free bead caged at plate level whose capped wedge exits piled up to
        // 1.4 m/s at one instant, and a row of beads in contact at 20 Hz fed at one instant by
        // pushes into backed partners (both found while fixing the first two); seed 2: a free
        // bead rising at plate level under a backed bead's overhang, the push handed to the
        // support at every collision, at one instant (`JAM_RUN_COLLISIONS`).
        let failed = [
            (0.5, 120.0, 0.3, false, true, 1),
            (0.5, 200.0, 0.9, true, true, 1),
            (0.999, 120.0, 5.0, true, true, 1),
            (0.999, 20.0, 0.3, false, false, 1),
            (0.5, 120.0, 0.3, true, true, 1),
            (0.5, 200.0, 0.3, true, true, 1),
            (0.9, 20.0, 0.3, true, true, 2),
        ];
        let cases = rough_cases(2, 1);
        for (alpha, freq_hz, accel_g, tilt, kicks, seed) in failed {
            let (sc, _) = cases
                .iter()
                .find(|(sc, s)| {
                    *s == seed
                        && sc.coverage == 0.8
                        && sc.alpha == alpha
                        && sc.freq_hz == freq_hz
                        && sc.accel_g == accel_g
                        && sc.tilt == tilt
                        && sc.kicks == kicks
                })
                .expect("a scene of the grid");
            let r = run_case(sc, seed);
            assert!(!r.failed(), "{sc} seed {seed}: {r:?}");
        }
    }

    /// The campaign's bounded slice: every scene of the grid from seed 1 (1024 cases, ~20 s
    /// on one core; `.ci/run` runs it). The whole campaign is
    /// `cargo run --release -p shaker-sim --example layer_stress_campaign` (docs/benchmarks.md).
    #[test]
    #[ignore = "the stress campaign's slice (~20 s): .ci/run runs it"]
    fn stress_campaign_slice() {
        let mut tally = Tally::new();
        let mut failed = Vec::new();
        for sc in grid() {
            let r = run_case(&sc, 1);
            if r.failed() {
                failed.push(format!("{sc} seed 1: {r:?}"));
            }
            tally.add(&r);
        }
        eprintln!("{tally:?}");
        assert!(
            failed.is_empty(),
            "{} failed cases:\n{}",
            failed.len(),
            failed.join("\n")
        );
        assert_eq!(tally.cases, 1024);
    }

    #[test]
    fn rough_cases_draw_inside_the_bracket_and_the_smooth_limit() {
        let cases = rough_cases(3, 1);
        assert_eq!(cases.len(), 3 * 1024);
        let mut limit = 0;
        for (sc, _) in &cases {
            let (mu, beta0) = sc.friction.unwrap();
            assert!((MU_RANGE.0..=MU_RANGE.1).contains(&mu), "{sc}");
            if beta0 == -1.0 {
                limit += 1;
            } else {
                assert!((BETA0_RANGE.0..=BETA0_RANGE.1).contains(&beta0), "{sc}");
            }
        }
        // One in five draws β0 = −1: 614 expected, binomial sd 22.
        assert!((520..=710).contains(&limit), "{limit} smooth-limit cases");
        assert_eq!(
            rough_cases(3, 1),
            cases,
            "draws are a function of (scene, seed)"
        );
        assert_eq!(rough_cases(1, 4).len(), 256);
    }

    /// The rough campaign's bounded slice: every scene of the grid from seed 1 with its drawn
    /// friction (1024 cases; `.ci/run` runs it with the smooth slice). The whole campaign is
    /// `cargo run --release -p shaker-sim --example layer_stress_campaign -- SEEDS 1 1 rough`
    /// (docs/benchmarks.md).
    #[test]
    #[ignore = "the rough stress campaign's slice (~20 s): .ci/run runs it"]
    fn rough_stress_campaign_slice() {
        let mut tally = Tally::new();
        let mut failed = Vec::new();
        for (sc, seed) in rough_cases(1, 1) {
            let r = run_case(&sc, seed);
            if r.failed() {
                failed.push(format!("{sc} seed {seed}: {r:?}"));
            }
            tally.add(&r);
        }
        eprintln!("{tally:?}");
        assert!(
            failed.is_empty(),
            "{} failed cases:\n{}",
            failed.len(),
            failed.join("\n")
        );
        assert_eq!(tally.cases, 1024);
    }
}
