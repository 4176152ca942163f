//! The layer itself: the [`Layer`] struct, its construction and its public API. The engine's other
//! methods live in the sibling modules (see the module table in `layer/mod.rs`).

use std::sync::OnceLock;

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::calendar::Calendar;
use super::cells::CellGrid;
use super::drive::Drive;
use super::laws::Laws;
use super::placement::place_beads;
use super::scene::Scene;
use super::types::{
    EventKind, Kin, Mode, STALL_EVENTS_PER_BEAD_S, STALL_WINDOW_EVENTS, StallError,
};
use crate::G;
use crate::plate::{Harmonic, HarmonicPlate};

/// Work counters of the event engine (see [`Layer::event_counts`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct EventCounts {
    pub plate: u64,
    pub takeoff: u64,
    pub wall: u64,
    pub cell: u64,
    pub pair: u64,
    pub roll: u64,
    pub kick: u64,
    pub plate_check: u64,
    pub stale: u64,
}

/// What [`Layer::quench`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuenchReport {
    /// Simulated time of free cooling until every bead slept (or until the scene's cap).
    pub cooling_s: f64,
    /// True if every bead ended asleep.
    pub all_asleep: bool,
    /// Events processed by the whole quench.
    pub events: u64,
}

/// The bead layer. Cheap to clone (plain vectors), so one quenched state can seed many trials.
#[derive(Debug, Clone)]
pub struct Layer {
    pub(super) scene: Scene,
    pub(super) radius_m: f64,
    pub(super) diameter_m: f64,
    pub(super) plate_radius_m: f64,
    pub(super) wall_radius_m: f64,
    pub(super) drive: Drive,
    /// Fundamental (f, Γ) last set by `set_drive` (Γ = 0 when off).
    pub(super) drive_setting: (f64, f64),
    pub(super) now: f64,
    // Per-bead state (struct of arrays, but for the kinematics every pair prediction reads,
    // which share one cache line per bead in `kin`).
    pub(super) kin: Vec<Kin>,
    pub(super) mode: Vec<Mode>,
    pub(super) counter: Vec<u32>,
    pub(super) cell_of: Vec<u32>,
    pub(super) last_coll: Vec<f64>,
    /// Partner of the bead's last bead–bead collision (u32::MAX: none).
    pub(super) last_partner: Vec<u32>,
    /// Bead–bead collisions of the bead in a row, each within the jam window of the one before
    /// (its `last_coll`), the first not counted (see `JAM_RUN_COLLISIONS`; counted for rotating
    /// beads only).
    pub(super) jam_run: Vec<u32>,
    /// Time the bead last left a wedge with the floors' part capped (`leave_wedge`).
    pub(super) wedge_capped_t: Vec<f64>,
    /// Exit speed (relative to the plate) at the end of a summed chatter stretch; NaN: none
    /// (see `plate_impact`).
    pub(super) chatter_exit: Vec<f64>,
    pub(super) roll_t: Vec<f64>,
    /// After a take-off, the plate cannot be met before this time (see `takeoff`).
    pub(super) search_from: Vec<f64>,
    /// Angular velocity (rad/s; on a rough plate a riding bead's horizontal spin is its rolling
    /// one, see `layer::spin`). Zero and untouched for smooth spheres.
    pub(super) spin: Vec<[f64; 3]>,
    /// Walton's contact law per surface pair (the scene's `[friction]`; None: smooth).
    pub(super) laws: Laws,
    // Cell grid.
    pub(super) n_cells: usize,
    pub(super) cell_w: f64,
    pub(super) cells: CellGrid,
    pub(super) calendar: Calendar,
    pub(super) rng: Pcg64Mcg,
    pub(super) moving: usize,
    pub(super) events: u64,
    /// Events processed, by kind (indexed by [`EventKind`]), stale ones not counted (see
    /// [`Layer::event_counts`]).
    pub(super) kind_events: [u64; EventKind::COUNT],
    /// Calendar entries popped that were stale (a bead's counter had moved on).
    pub(super) stale_events: u64,
    pub(super) kick_gen: u32,
    pub(super) kick_rate_max_hz: f64,
    /// Up to this amplitude factor s(x) the plate holds a resting bead: it cannot lift it, or
    /// only by less than `materials.lock_hop_m` (`Drive::held_amplitude`; ∞ on the still plate
    /// of a new layer).
    pub(super) held_s: f64,
    pub(super) positions_cache: OnceLock<Vec<[f64; 3]>>,
    /// (window events, max events per bead per simulated second) of the stall guard.
    pub(super) stall_guard: (u64, f64),
    pub(super) stall: Option<StallError>,
    pub(super) scratch_pairs: Vec<(f64, u32)>,
}

impl Layer {
    /// Places the scene's beads at rest on the (still) plate, at random on a jittered hexagonal
    /// lattice, and puts them to sleep.
    pub fn new(scene: &Scene, seed: u64) -> Self {
        let d = scene.bead_diameter_m();
        let r = 0.5 * d;
        let big_r = scene.plate_radius_m();
        let n = scene.bead_count();
        let mut place_rng = Pcg64Mcg::seed_from_u64(seed ^ 0x5eed_1a7e_0000_0001);
        let pos = place_beads(n, d, big_r, &mut place_rng);
        // One calendar owner per bead, and one for the roughness kicks.
        let owners = pos.len() + 1;
        let n_cells = ((2.0 * big_r / d).floor() as usize).clamp(1, 4096);
        let cell_w = 2.0 * big_r / n_cells as f64;
        let mut layer = Self {
            scene: scene.clone(),
            radius_m: r,
            diameter_m: d,
            plate_radius_m: big_r,
            wall_radius_m: big_r - r,
            drive: Drive::still(),
            drive_setting: (scene.quench.freq_hz, 0.0),
            now: 0.0,
            kin: pos
                .iter()
                .map(|&pos| Kin {
                    pos,
                    vel: [0.0; 3],
                    t_loc: 0.0,
                    horizon: f64::INFINITY,
                })
                .collect(),
            mode: vec![Mode::Asleep; pos.len()],
            counter: vec![0; pos.len()],
            cell_of: vec![0; pos.len()],
            last_coll: vec![f64::NEG_INFINITY; pos.len()],
            last_partner: vec![u32::MAX; pos.len()],
            wedge_capped_t: vec![f64::NEG_INFINITY; pos.len()],
            jam_run: vec![0; pos.len()],
            chatter_exit: vec![f64::NAN; pos.len()],
            roll_t: vec![0.0; pos.len()],
            search_from: vec![f64::NEG_INFINITY; pos.len()],
            spin: vec![[0.0; 3]; pos.len()],
            laws: Laws::of(scene),
            n_cells,
            cell_w,
            cells: CellGrid::new(n_cells * n_cells),
            calendar: Calendar::new(owners),
            rng: Pcg64Mcg::seed_from_u64(seed),
            moving: 0,
            events: 0,
            kind_events: [0; EventKind::COUNT],
            stale_events: 0,
            kick_gen: 0,
            kick_rate_max_hz: 0.0,
            held_s: f64::INFINITY,
            positions_cache: OnceLock::new(),
            stall_guard: (STALL_WINDOW_EVENTS, STALL_EVENTS_PER_BEAD_S),
            stall: None,
            scratch_pairs: Vec::new(),
        };
        for i in 0..layer.kin.len() {
            let c = layer.cell_index(layer.kin[i].pos[0], layer.kin[i].pos[1]);
            layer.cell_of[i] = c as u32;
            layer.cells.insert(c, i as u32);
            layer.kin[i].pos[2] = r;
        }
        if !scene.engine.sleeping {
            layer.resync();
        }
        layer
    }

    /// Vibrates at `freq_hz` with peak fundamental acceleration `accel_g` (0 = off), adding the
    /// scene's harmonics; the rocking mode applies to every drive.
    pub fn set_drive(&mut self, freq_hz: f64, accel_g: f64) {
        let plate = if accel_g > 0.0 && freq_hz > 0.0 {
            let w = std::f64::consts::TAU * freq_hz;
            let x1 = accel_g * G / (w * w);
            let mut harmonics = vec![Harmonic {
                order: 1,
                amplitude_m: x1,
                phase_rad: 0.0,
            }];
            for h in &self.scene.plate.harmonics {
                harmonics.push(Harmonic {
                    order: h.order,
                    amplitude_m: x1 * h.relative_amplitude,
                    phase_rad: h.phase_rad,
                });
            }
            HarmonicPlate { freq_hz, harmonics }
        } else {
            HarmonicPlate {
                freq_hz,
                harmonics: Vec::new(),
            }
        };
        self.apply_plate(plate);
        self.drive_setting = (freq_hz, accel_g.max(0.0));
    }

    /// Uses an explicit plate waveform (e.g. the simulated shaker's true plate); the scene's
    /// rocking mode still applies, its extra harmonics do not.
    pub fn set_plate_motion(&mut self, plate: HarmonicPlate) {
        let f = plate.freq_hz;
        let fund = plate
            .harmonics
            .iter()
            .filter(|h| h.order == 1)
            .map(|h| h.amplitude_m.abs())
            .sum::<f64>();
        let w = std::f64::consts::TAU * f;
        self.drive_setting = (f, fund * w * w / G);
        self.apply_plate(plate);
    }

    /// Simulated time (s).
    pub fn time_s(&self) -> f64 {
        self.now
    }

    /// The paper's preparation: `quench.duration_s` at `quench.accel_g` (≥ 2 g by default), then
    /// the drive off and free cooling until every bead is asleep (or `quench.max_cooling_s`).
    /// The drive stays off afterwards. Frequency: the last drive's, else `quench.freq_hz`.
    pub fn quench(&mut self) -> QuenchReport {
        let e0 = self.events;
        let f = if self.drive_setting.0 > 0.0 {
            self.drive_setting.0
        } else {
            self.scene.quench.freq_hz
        };
        self.set_drive(f, self.scene.quench.accel_g);
        self.advance(self.scene.quench.duration_s);
        self.set_drive(f, 0.0);
        let t0 = self.now;
        let cap = self.scene.quench.max_cooling_s;
        while self.moving > 0 && self.now - t0 < cap {
            if let Err(e) = self.try_advance(0.05_f64.min(cap - (self.now - t0)).max(1e-6)) {
                // A stall does not move the clock on: stop cooling (the report says not asleep).
                tracing::error!("quench: {e}");
                break;
            }
        }
        QuenchReport {
            cooling_s: self.now - t0,
            all_asleep: self.moving == 0,
            events: self.events - e0,
        }
    }

    /// Replaces the layer's random stream (the roughness tilt of every plate impact, the
    /// spontaneous kicks, a perturbation's direction) by one seeded with `seed`. A reseeded
    /// copy of a layer follows a trajectory of its own from its next draw on: in a gas every
    /// plate impact draws, so two copies of one shaken layer part within a few impacts per bead.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = Pcg64Mcg::seed_from_u64(seed);
    }

    /// Kicks the bead nearest to (x_cm, y_cm) (from the plate centre): `speed_m_per_s` split
    /// equally between upward (relative to the plate) and horizontal in a random direction.
    /// Returns the bead's index (None for an empty layer).
    pub fn perturb_near(&mut self, x_cm: f64, y_cm: f64, speed_m_per_s: f64) -> Option<usize> {
        let (x, y) = (x_cm * 1e-2, y_cm * 1e-2);
        let now = self.now;
        let mut best = None;
        let mut best_d2 = f64::INFINITY;
        for i in 0..self.kin.len() {
            let p = self.pos_at(i, now);
            let d2 = (p[0] - x).powi(2) + (p[1] - y).powi(2);
            if d2 < best_d2 {
                best_d2 = d2;
                best = Some(i);
            }
        }
        let i = best?;
        let c = std::f64::consts::FRAC_1_SQRT_2 * speed_m_per_s.abs();
        let phi = self.rng.random_range(0.0..std::f64::consts::TAU);
        self.positions_cache = OnceLock::new();
        self.kick(i, now, c, [c * phi.cos(), c * phi.sin()]);
        Some(i)
    }

    /// Number of beads.
    pub fn len(&self) -> usize {
        self.kin.len()
    }

    pub fn is_empty(&self) -> bool {
        self.kin.is_empty()
    }

    /// Beads that are not asleep.
    pub fn moving_count(&self) -> usize {
        self.moving
    }

    /// Bead centres at the current time: x, y from the plate centre, z above the plate's mean
    /// surface (m). Computed on first call after each change.
    pub fn positions_m(&self) -> &[[f64; 3]] {
        self.positions_cache.get_or_init(|| {
            (0..self.kin.len())
                .map(|i| self.pos_at(i, self.now))
                .collect()
        })
    }

    /// True unless bead `i` is asleep.
    pub fn is_moving(&self, i: usize) -> bool {
        self.mode[i] != Mode::Asleep
    }

    pub fn bead_diameter_m(&self) -> f64 {
        self.diameter_m
    }

    pub fn plate_radius_m(&self) -> f64 {
        self.plate_radius_m
    }

    /// Events processed so far.
    pub fn events(&self) -> u64 {
        self.events
    }

    /// Diagnostic counts of the engine's work so far: events processed by kind (plate impact,
    /// take-off, wall, cell crossing, pair collision, rolling update, roughness kick, deferred
    /// plate check — the last not counted in [`Layer::events`]) and stale calendar entries
    /// popped and dropped (predictions invalidated before they came due).
    pub fn event_counts(&self) -> EventCounts {
        let k = self.kind_events;
        EventCounts {
            plate: k[EventKind::Plate as usize],
            takeoff: k[EventKind::Takeoff as usize],
            wall: k[EventKind::Wall as usize],
            cell: k[EventKind::Cell as usize],
            pair: k[EventKind::Pair as usize],
            roll: k[EventKind::Roll as usize],
            kick: k[EventKind::Kick as usize],
            plate_check: k[EventKind::PlateCheck as usize],
            stale: self.stale_events,
        }
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The (f, Γ) of the last drive (Γ = 0: off).
    pub fn drive(&self) -> (f64, f64) {
        self.drive_setting
    }

    /// The mean plate motion now in force (without the rocking mode).
    pub fn plate_motion(&self) -> &HarmonicPlate {
        &self.drive.plate
    }

    /// How many beads are asleep, riding the plate awake, and in flight (a diagnostic).
    pub fn mode_counts(&self) -> [usize; 3] {
        let mut c = [0; 3];
        for &m in &self.mode {
            let k = match m {
                Mode::Asleep => 0,
                Mode::Riding => 1,
                Mode::Free => 2,
            };
            c[k] += 1;
        }
        c
    }

    /// Velocity of bead `i` at the current time (m/s).
    pub fn velocity_m_per_s(&self, i: usize) -> [f64; 3] {
        self.vel_at(i, self.now)
    }
}
