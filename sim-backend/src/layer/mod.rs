//! The bead layer: event-driven inelastic hard spheres on the vibrating plate, where resting beads
//! sleep.
//!
//! [`Scene`] (a TOML file) describes the plate, the beads, their materials and the plate's
//! non-idealities; [`Layer`] simulates it. The engine is event-driven molecular dynamics with a
//! local time per bead (Lubachevsky): an event touches only the beads it involves. Events sit in
//! per-bead lists under an 8-ary tournament (`calendar`) and are invalidated lazily through
//! per-bead counters; an x–y cell grid (the layer is a monolayer) limits pair predictions to
//! neighbours, with cell-crossing events. Two free beads meet at a root of a quadratic (gravity
//! cancels), as do beads riding the plate and a bead and the circular wall; a free bead meets the
//! plate, or a plate-riding bead, at the first root of a gap function found by the guaranteed
//! search of [`crate::bead::contact`]. A bead that rides the
//! plate with no horizontal speed where the local plate acceleration never reaches g is *asleep*:
//! it has no events and costs nothing until a moving bead hits it or the drive changes. See
//! `docs/physics.md` ("Bead layer") for the physics and its justification.
//!
//! [`Layer`] is one struct; its methods live in child modules named for what they own:
//!
//! | module | owns |
//! |---|---|
//! | this file | the types, construction and the public API |
//! | `event_loop` | advancing time: pop, check, dispatch; the stall guard |
//! | `kinematics` | positions and velocities between events, rolling, the cell grid's geometry |
//! | `sleep` | sleeping and waking; what a drive change does to both |
//! | `impact` | plate impacts (the law of [`crate::impact`]), chatter lock, take-off, the wall |
//! | `collide` | bead–bead collisions; jams, stacks and wedges |
//! | `predict` | event prediction: plate contact, take-off, rolling, wall, cells, pairs |
//! | `roots` | root searches for gaps that start at a contact |
//! | `kicks` | roughness kicks and the kick of a perturbation |
//! | `placement` | the initial positions |
//! | `diagnostics` | overlap, penetration and energy checks; the XYZ export |
//! | `calendar`, `cells`, `drive`, `scene` | event queue, cell lists, plate motion, scene file |

mod calendar;
mod cells;
mod collide;
mod diagnostics;
mod drive;
mod event_loop;
mod impact;
mod kicks;
mod kinematics;
mod placement;
mod predict;
mod roots;
pub mod scene;
mod sleep;

use std::sync::OnceLock;

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::G;
use crate::plate::{Harmonic, HarmonicPlate};
use calendar::Calendar;
use cells::CellGrid;
use drive::Drive;
pub use event_loop::{STALL_EVENTS_PER_BEAD_S, STALL_WINDOW_EVENTS, StallError};
use placement::place_beads;
pub use scene::{Scene, SceneError};

/// What a bead is doing, which says how its position follows from its stored state ([`Kin`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
enum Mode {
    /// In flight: a parabola from its stored position and velocity.
    Free,
    /// On the plate, moving with it vertically and rolling horizontally.
    Riding,
    /// Riding at rest where the plate cannot lift it: no events until something wakes it.
    Asleep,
}

impl Mode {
    /// The mode's name in diagnostics.
    fn name(self) -> &'static str {
        match self {
            Mode::Free => "free",
            Mode::Riding => "riding",
            Mode::Asleep => "asleep",
        }
    }
}

/// What an event is; the calendar stores it in 3 bits ([`EventKind::from_bits`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
enum EventKind {
    /// A free bead meets the plate.
    Plate = 0,
    /// The plate's downward acceleration passes g under a riding bead.
    Takeoff = 1,
    /// A bead meets the circular wall.
    Wall = 2,
    /// A bead crosses into a neighbouring cell (the partner field holds the cell).
    Cell = 3,
    /// Two beads meet.
    Pair = 4,
    /// A riding bead's rolling update (rolling resistance, or a periodic revisit).
    Roll = 5,
    /// A roughness kick (owned by the kick generator, not a bead).
    Kick = 6,
    /// A free bead comes down to the top of the plate's reach: only now is its plate contact
    /// searched (see `next_plate_contact`). Bookkeeping, not counted in `events`.
    PlateCheck = 7,
}

impl EventKind {
    /// Number of kinds (every 3-bit value is one).
    const COUNT: usize = 8;

    /// The kind whose discriminant is the low 3 bits of `bits` (total: all eight are kinds).
    #[inline]
    fn from_bits(bits: u8) -> Self {
        match bits & 7 {
            0 => EventKind::Plate,
            1 => EventKind::Takeoff,
            2 => EventKind::Wall,
            3 => EventKind::Cell,
            4 => EventKind::Pair,
            5 => EventKind::Roll,
            6 => EventKind::Kick,
            _ => EventKind::PlateCheck,
        }
    }

    /// The kind's name in diagnostics.
    fn name(self) -> &'static str {
        match self {
            EventKind::Plate => "plate",
            EventKind::Takeoff => "takeoff",
            EventKind::Wall => "wall",
            EventKind::Cell => "cell",
            EventKind::Pair => "pair",
            EventKind::Roll => "roll",
            EventKind::Kick => "kick",
            EventKind::PlateCheck => "plate_check",
        }
    }
}

/// A chatter sequence whose analytic duration 2u/((g + a_p)(1 − α)) is below this fraction of a
/// drive period is summed in one step: the bead locks onto the plate.
const CHATTER_LOCK_PERIODS: f64 = 1e-3;
/// Minimum normal separation speed after a bead–bead collision (m/s).
const SEPARATION_FLOOR_M_PER_S: f64 = 1e-9;
/// Hop window (drive periods) for sustained contacts, which hard spheres can only represent as
/// ever shorter hops: a free bead that hits a plate-riding bead again within the window leaves
/// it with at least the speed of a hop lasting the window (`separate_from_plate_bead`), and a
/// bead sliding along the wall leaves it on a chord at least that long (`wall`). At 80 Hz the
/// stacked bead's hop is ~1e-7 m high (1e-4 d): negligible energy, a bounded event rate.
const MIN_HOP_PERIODS: f64 = 1e-2;

/// What a pair prediction reads of a bead, in one cache line.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Kin {
    /// Position and velocity at the bead's local time `t_loc`; a bead on the plate has
    /// z = r + s(x)·z_p(t) and v_z = s(x)·v_p(t) implied.
    pos: [f64; 3],
    vel: [f64; 3],
    t_loc: f64,
    /// Time of the bead's next own trajectory change (plate impact, take-off, rolling update),
    /// or, while its plate search is deferred to a check, the latest time it can meet the
    /// plate: nothing is predicted beyond it, since the bead re-predicts everything there (what
    /// lies between the contact and that bound is dropped with the counter at the contact).
    horizon: f64,
}

/// A predicted event; `ci` (`cj`) is bead `i`'s (`j`'s) counter when it was predicted.
#[derive(Debug, Clone, Copy)]
struct Event {
    t: f64,
    i: u32,
    j: u32,
    ci: u32,
    cj: u32,
    kind: EventKind,
}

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
    scene: Scene,
    radius_m: f64,
    diameter_m: f64,
    plate_radius_m: f64,
    wall_radius_m: f64,
    drive: Drive,
    /// Fundamental (f, Γ) last set by `set_drive` (Γ = 0 when off).
    drive_setting: (f64, f64),
    now: f64,
    // Per-bead state (struct of arrays, but for the kinematics every pair prediction reads,
    // which share one cache line per bead in `kin`).
    kin: Vec<Kin>,
    mode: Vec<Mode>,
    counter: Vec<u32>,
    cell_of: Vec<u32>,
    last_coll: Vec<f64>,
    /// Partner of the bead's last bead–bead collision (u32::MAX: none).
    last_partner: Vec<u32>,
    /// Exit speed (relative to the plate) at the end of a summed chatter stretch; NaN: none
    /// (see `plate_impact`).
    chatter_exit: Vec<f64>,
    roll_t: Vec<f64>,
    /// After a take-off, the plate cannot be met before this time (see `takeoff`).
    search_from: Vec<f64>,
    // Cell grid.
    n_cells: usize,
    cell_w: f64,
    cells: CellGrid,
    calendar: Calendar,
    rng: Pcg64Mcg,
    moving: usize,
    events: u64,
    /// Events processed, by kind (indexed by [`EventKind`]), stale ones not counted (see
    /// [`Layer::event_counts`]).
    kind_events: [u64; EventKind::COUNT],
    /// Calendar entries popped that were stale (a bead's counter had moved on).
    stale_events: u64,
    kick_gen: u32,
    kick_rate_max_hz: f64,
    /// Up to this amplitude factor s(x) the plate holds a resting bead: it cannot lift it, or
    /// only by less than `materials.lock_hop_m` (`Drive::held_amplitude`; ∞ on the still plate
    /// of a new layer).
    held_s: f64,
    positions_cache: OnceLock<Vec<[f64; 3]>>,
    /// (window events, max events per bead per simulated second) of the stall guard.
    stall_guard: (u64, f64),
    stall: Option<StallError>,
    scratch_pairs: Vec<(f64, usize)>,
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
            chatter_exit: vec![f64::NAN; pos.len()],
            roll_t: vec![0.0; pos.len()],
            search_from: vec![f64::NEG_INFINITY; pos.len()],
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

/// Asks the CPU to bring `x`'s cache line in (a hint: no effect on the program's meaning).
#[inline(always)]
pub(super) fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch reads nothing into the program and cannot fault; SSE (which has it)
    // is part of the x86-64 baseline.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
            (x as *const T).cast::<i8>(),
        );
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

#[cfg(test)]
mod stall_tests;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tilt_tests;
