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

mod calendar;
mod cells;
mod drive;
pub mod scene;

use std::sync::OnceLock;

use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

use crate::G;
use crate::bead::contact::{find_first_root_local, first_root};
use crate::bead::exact::chatter_window;
use crate::plate::{Harmonic, HarmonicPlate};
use calendar::Calendar;
use cells::CellGrid;
use drive::Drive;
pub use scene::{Scene, SceneError};

const FREE: u8 = 0;
const RIDING: u8 = 1;
const ASLEEP: u8 = 2;

const EV_PLATE: u8 = 0;
const EV_TAKEOFF: u8 = 1;
const EV_WALL: u8 = 2;
const EV_CELL: u8 = 3;
const EV_PAIR: u8 = 4;
const EV_ROLL: u8 = 5;
const EV_KICK: u8 = 6;
/// A free bead comes down to the top of the plate's reach: only now is its plate contact searched
/// (see `next_plate_contact`). Bookkeeping, not counted in `events`.
const EV_PLATE_CHECK: u8 = 7;

/// A chatter sequence whose analytic duration 2u/((g + a_p)(1 − α)) is below this fraction of a
/// drive period is summed in one step: the bead locks onto the plate.
const CHATTER_LOCK_PERIODS: f64 = 1e-3;
/// Relative speeds below this (m/s; a hop of ~5e-20 m) lock whatever the restitution.
const LOCK_SPEED_FLOOR: f64 = 1e-9;
/// Minimum normal separation speed after a bead–bead collision (m/s).
const SEPARATION_FLOOR_M_PER_S: f64 = 1e-9;
/// Hop window (drive periods) for sustained contacts, which hard spheres can only represent as
/// ever shorter hops: a free bead that hits a plate-riding bead again within the window leaves
/// it with at least the speed of a hop lasting the window (`separate_from_plate_bead`), and a
/// bead sliding along the wall leaves it on a chord at least that long (`wall`). At 80 Hz the
/// stacked bead's hop is ~1e-7 m high (1e-4 d): negligible energy, a bounded event rate.
const MIN_HOP_PERIODS: f64 = 1e-2;
/// Two riding beads that collide again within this many drive periods are jammed (see
/// `collide`). Far below any free flight between neighbours at gas speeds (1e-4 periods at
/// 80 Hz is 1.25 µs: 0.1 m/s covers 1e-4 d in it).
const JAM_PERIODS: f64 = 1e-4;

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
    kind: u8,
}
/// Default window of the stall guard (events); see [`Layer::try_advance`].
pub const STALL_WINDOW_EVENTS: u64 = 1_000_000;
/// Default limit of the stall guard: events per bead per simulated second over the window.
pub const STALL_EVENTS_PER_BEAD_S: f64 = 1e6;

/// The event engine stopped advancing the clock: `events` events took only `span_s` of
/// simulated time (a collision sequence the engine does not resolve; a bug to report with the
/// scene and seed).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "bead layer stalled at t = {t_s} s: {events} events in {span_s:e} s of simulated time \
     (limit {limit_per_bead_s:e} events per bead per second)"
)]
pub struct StallError {
    /// Simulated time where the layer stopped (s).
    pub t_s: f64,
    pub events: u64,
    /// Simulated time those events covered (s).
    pub span_s: f64,
    pub limit_per_bead_s: f64,
    /// The next few events after the stall was seen (kind, bead, other bead or cell, and the
    /// beads' modes: 0 free, 1 riding, 2 asleep) — what to put in a bug report.
    pub sample: Vec<String>,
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
    mode: Vec<u8>,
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
    /// Events processed, by kind (`EV_*`), stale ones not counted (see [`Layer::event_counts`]).
    kind_events: [u64; 8],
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
            mode: vec![ASLEEP; pos.len()],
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
            kind_events: [0; 8],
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

    // ----- public API -------------------------------------------------------------------------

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

    /// Advances the simulation by `dt_s` seconds of simulated time. If the engine stalls (see
    /// [`Layer::try_advance`]) the layer stops at the stall, the error is logged and kept
    /// ([`Layer::stall`]) and the call returns: it never spins forever.
    pub fn advance(&mut self, dt_s: f64) {
        if let Err(e) = self.try_advance(dt_s) {
            tracing::error!("{e}");
        }
    }

    /// Advances by `dt_s` seconds, or stops with [`StallError`] if the events stop advancing
    /// the clock: more than `max_events_per_bead_s` × beads events per simulated second over a
    /// window of `window_events` events (defaults [`STALL_WINDOW_EVENTS`],
    /// [`STALL_EVENTS_PER_BEAD_S`]; see [`Layer::set_stall_guard`]), which no physical
    /// sequence of this engine reaches (the worst seen, summed chatter at α → 1 and
    /// sustained contacts, stay below 2e5 per bead per second for the bead involved). The
    /// layer is left consistent at the stall time, with the error also kept in
    /// [`Layer::stall`].
    pub fn try_advance(&mut self, dt_s: f64) -> Result<(), StallError> {
        if dt_s.is_nan() || dt_s <= 0.0 {
            return Ok(());
        }
        self.positions_cache = OnceLock::new();
        let t_end = self.now + dt_s;
        let (window_events, per_bead_s) = self.stall_guard;
        let min_span_s = window_events as f64 / (per_bead_s * self.len().max(1) as f64);
        let (mut w_events, mut w_t) = (self.events, self.now);
        while let Some((owner, ev)) = self.calendar.peek() {
            if ev.t > t_end {
                break;
            }
            if owner < self.len() && self.counter[owner] != ev.ci {
                // The bead moved on since it predicted these: all its events are stale.
                self.stale_events += 1;
                self.calendar.drop_owner(owner);
                continue;
            }
            self.calendar.pop(owner);
            // The earliest event left is, nearly always, the next one (what this one predicts
            // lies further ahead): its owner's calendar line and kinematics are fetched while
            // this one is processed.
            if let Some(next) = self.calendar.prefetch_next()
                && next < self.kin.len()
            {
                prefetch(&self.kin[next]);
                prefetch(&self.counter[next]);
                self.cells
                    .prefetch(self.cell_of[next] as usize, self.n_cells);
            }
            self.process(ev);
            if self.events - w_events >= window_events {
                let span_s = ev.t - w_t;
                // A NaN or backward clock is a stall too.
                if span_s.is_nan() || span_s < min_span_s {
                    if ev.t.is_finite() && ev.t > self.now {
                        self.now = ev.t;
                    }
                    let events = self.events - w_events;
                    let sample = self.stall_sample(24);
                    let e = StallError {
                        t_s: self.now,
                        events,
                        span_s,
                        limit_per_bead_s: per_bead_s,
                        sample,
                    };
                    tracing::error!(sample = ?e.sample, "bead layer stall: the next events");
                    self.stall = Some(e.clone());
                    return Err(e);
                }
                (w_events, w_t) = (self.events, ev.t);
            }
        }
        self.now = t_end;
        Ok(())
    }

    /// Processes (and describes) the next `n` events: called once the engine has stalled, to
    /// say which beads and contacts the stuck sequence involves.
    fn stall_sample(&mut self, n: usize) -> Vec<String> {
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            let Some((owner, ev)) = self.calendar.peek() else {
                break;
            };
            self.calendar.pop(owner);
            let (i, j) = (ev.i as usize, ev.j as usize);
            let mode = |k: usize| self.mode.get(k).copied().unwrap_or(u8::MAX);
            let (zi, vi) = if i < self.len() {
                (self.kin[i].pos, self.kin[i].vel)
            } else {
                ([f64::NAN; 3], [f64::NAN; 3])
            };
            if ev.t.is_finite() && ev.t > self.now {
                // The layer stays consistent at `now` = the last event processed.
                self.now = ev.t;
            }
            out.push(format!(
                "t={:.15} kind={} i={} (mode {}, pos {:?}, vel {:?}) j={} (mode {})",
                ev.t,
                ev.kind,
                ev.i,
                mode(i),
                zi,
                vi,
                ev.j,
                if ev.kind == EV_PAIR { mode(j) } else { u8::MAX }
            ));
            self.process(ev);
        }
        out
    }

    /// The last stall of [`Layer::try_advance`] (None if the engine never stalled).
    pub fn stall(&self) -> Option<&StallError> {
        self.stall.as_ref()
    }

    /// Sets the stall guard of [`Layer::try_advance`]: a stall is more than
    /// `max_events_per_bead_s` × beads events per simulated second over `window_events` events.
    pub fn set_stall_guard(&mut self, window_events: u64, max_events_per_bead_s: f64) {
        self.stall_guard = (window_events.max(1), max_events_per_bead_s);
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
        self.mode[i] != ASLEEP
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
            plate: k[EV_PLATE as usize],
            takeoff: k[EV_TAKEOFF as usize],
            wall: k[EV_WALL as usize],
            cell: k[EV_CELL as usize],
            pair: k[EV_PAIR as usize],
            roll: k[EV_ROLL as usize],
            kick: k[EV_KICK as usize],
            plate_check: k[EV_PLATE_CHECK as usize],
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
                ASLEEP => 0,
                RIDING => 1,
                _ => 2,
            };
            c[k] += 1;
        }
        c
    }

    /// Velocity of bead `i` at the current time (m/s).
    pub fn velocity_m_per_s(&self, i: usize) -> [f64; 3] {
        self.vel_at(i, self.now)
    }

    /// Σ (½ v² + g z) over the beads at the current time (J/kg per bead mass; z from the plate's
    /// mean surface): conserved on a still plate when every restitution is 1.
    pub fn specific_energy_sum(&self) -> f64 {
        (0..self.len())
            .map(|i| {
                let p = self.pos_at(i, self.now);
                let v = self.vel_at(i, self.now);
                0.5 * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) + G * p[2]
            })
            .sum()
    }

    /// Largest overlap between two beads at the current time (m; 0 if none). O(N).
    pub fn max_overlap_m(&self) -> f64 {
        let p = self.positions_m();
        let mut worst = 0.0f64;
        for i in 0..p.len() {
            self.for_neighbours(p[i][0], p[i][1], |j| {
                if j > i {
                    let d2 = (0..3).map(|k| (p[i][k] - p[j][k]).powi(2)).sum::<f64>();
                    worst = worst.max(self.diameter_m - d2.sqrt());
                }
            });
        }
        worst
    }

    /// Deepest penetration of a bead into the plate at the current time (m; 0 if none).
    pub fn max_plate_penetration_m(&self) -> f64 {
        let (zp, _) = self.drive.zv(self.now);
        let p = self.positions_m();
        p.iter()
            .map(|q| self.radius_m + self.rock(q[0]) * zp - q[2])
            .fold(0.0, f64::max)
    }

    /// Furthest excursion of a bead centre beyond the wall's reach (m; 0 if none).
    pub fn max_wall_excess_m(&self) -> f64 {
        self.positions_m()
            .iter()
            .map(|q| q[0].hypot(q[1]) - self.wall_radius_m)
            .fold(0.0, f64::max)
    }

    /// Writes the bead centres as an XYZ file (3-D export; mm).
    pub fn write_xyz(&self, mut out: impl std::io::Write) -> std::io::Result<()> {
        writeln!(out, "{}", self.len())?;
        writeln!(
            out,
            "t_s={} bead_diameter_mm={}",
            self.now,
            self.diameter_m * 1e3
        )?;
        for (i, p) in self.positions_m().iter().enumerate() {
            let tag = if self.is_moving(i) { "M" } else { "S" };
            writeln!(
                out,
                "{tag} {:.5} {:.5} {:.5}",
                p[0] * 1e3,
                p[1] * 1e3,
                p[2] * 1e3
            )?;
        }
        Ok(())
    }

    // ----- geometry and kinematics ------------------------------------------------------------

    /// Local amplitude factor of the rocking mode.
    #[inline]
    fn rock(&self, x: f64) -> f64 {
        1.0 + self.scene.plate.rocking * x / self.plate_radius_m
    }

    #[inline]
    fn cell_coords(&self, x: f64, y: f64) -> (usize, usize) {
        let n = self.n_cells as f64;
        let cx = ((x + self.plate_radius_m) / self.cell_w)
            .floor()
            .clamp(0.0, n - 1.0);
        let cy = ((y + self.plate_radius_m) / self.cell_w)
            .floor()
            .clamp(0.0, n - 1.0);
        (cx as usize, cy as usize)
    }
    #[inline]
    fn cell_index(&self, x: f64, y: f64) -> usize {
        let (cx, cy) = self.cell_coords(x, y);
        cy * self.n_cells + cx
    }

    fn for_neighbours(&self, x: f64, y: f64, mut f: impl FnMut(usize)) {
        let (cx, cy) = self.cell_coords(x, y);
        self.for_cells_around(cx, cy, |c| {
            let (a, b) = self.cells.beads(c);
            for &j in a.iter().chain(b) {
                f(j as usize);
            }
        });
    }

    #[inline]
    fn for_cells_around(&self, cx: usize, cy: usize, mut f: impl FnMut(usize)) {
        let n = self.n_cells;
        for yy in cy.saturating_sub(1)..=(cy + 1).min(n - 1) {
            for xx in cx.saturating_sub(1)..=(cx + 1).min(n - 1) {
                f(yy * n + xx);
            }
        }
    }

    /// Position of bead `i` at time `t` (≥ its local time), without changing it.
    #[inline]
    fn pos_at(&self, i: usize, t: f64) -> [f64; 3] {
        let p = self.kin[i].pos;
        let v = self.kin[i].vel;
        let tau = t - self.kin[i].t_loc;
        match self.mode[i] {
            FREE => [
                p[0] + v[0] * tau,
                p[1] + v[1] * tau,
                p[2] + v[2] * tau - 0.5 * G * tau * tau,
            ],
            RIDING => {
                let x = p[0] + v[0] * tau;
                let (zp, _) = self.drive.zv(t);
                [x, p[1] + v[1] * tau, self.radius_m + self.rock(x) * zp]
            }
            _ => {
                let (zp, _) = self.drive.zv(t);
                [p[0], p[1], self.radius_m + self.rock(p[0]) * zp]
            }
        }
    }

    #[inline]
    fn vel_at(&self, i: usize, t: f64) -> [f64; 3] {
        let v = self.kin[i].vel;
        match self.mode[i] {
            FREE => [v[0], v[1], v[2] - G * (t - self.kin[i].t_loc)],
            RIDING => {
                let (zp, vp) = self.drive.zv(t);
                let x = self.kin[i].pos[0] + v[0] * (t - self.kin[i].t_loc);
                [v[0], v[1], self.surface_vz(x, v[0], zp, vp)]
            }
            _ => {
                let (_, vp) = self.drive.zv(t);
                [0.0, 0.0, self.rock(self.kin[i].pos[0]) * vp]
            }
        }
    }

    /// Vertical velocity of the plate surface under a bead at `x` moving at `vx`: d/dt of
    /// s(x)·z_p, including the rocking mode's slope (a riding bead that rolls across a rocking
    /// plate rises and falls with it; without that term a take-off left the bead at the plate's
    /// velocity but not the surface's, and the surface could overtake it by ~1e-9 m).
    #[inline]
    fn surface_vz(&self, x: f64, vx: f64, zp: f64, vp: f64) -> f64 {
        self.rock(x) * vp + self.scene.plate.rocking * vx / self.plate_radius_m * zp
    }

    /// Brings bead `i`'s stored state to time `t`.
    fn sync(&mut self, i: usize, t: f64) {
        if self.mode[i] == FREE {
            let p = self.pos_at(i, t);
            let v = self.vel_at(i, t);
            self.kin[i].pos = p;
            self.kin[i].vel = v;
        } else if self.mode[i] == RIDING {
            let tau = t - self.kin[i].t_loc;
            self.kin[i].pos[0] += self.kin[i].vel[0] * tau;
            self.kin[i].pos[1] += self.kin[i].vel[1] * tau;
        }
        self.kin[i].t_loc = t;
    }

    /// Rolling resistance of a riding bead: the constant deceleration accrued since the last
    /// update is applied as one impulse (the motion between updates is linear).
    fn apply_roll(&mut self, i: usize, t: f64) {
        let mu = self.scene.materials.rolling_resistance_g * G;
        let dv = mu * (t - self.roll_t[i]).max(0.0);
        self.roll_t[i] = t;
        let v = &mut self.kin[i].vel;
        let sp = v[0].hypot(v[1]);
        // A bead that would stop within a nanosecond stops now (the stop time is computed in
        // floating point and may land a rounding short of it).
        if sp <= dv + mu * 1e-9 || sp == 0.0 {
            v[0] = 0.0;
            v[1] = 0.0;
        } else {
            let k = 1.0 - dv / sp;
            v[0] *= k;
            v[1] *= k;
        }
    }

    /// True if riding bead `i` is slower than the speed rolling resistance removes within the
    /// hop window (`MIN_HOP_PERIODS`): it would stop within the window, after rolling at most
    /// v²/(2μ) (< 3e-9 m with the scenes' μ = 0.02 g at 80 Hz), so it is stopped at once.
    fn rolls_to_rest(&self, i: usize) -> bool {
        let mu = self.scene.materials.rolling_resistance_g * G;
        let window = MIN_HOP_PERIODS * self.drive.period_s();
        self.kin[i].vel[0].hypot(self.kin[i].vel[1]) <= mu * window
    }

    /// True if a bead riding at rest at `x` can never be lifted by the plate alone, or only by
    /// less than `materials.lock_hop_m`: `held_s` covers both (and the still plate), see
    /// `Drive::held_amplitude`.
    #[inline]
    fn plate_holds(&self, x: f64) -> bool {
        self.rock(x) <= self.held_s
    }

    fn can_sleep(&self, i: usize) -> bool {
        self.scene.engine.sleeping
            && self.mode[i] == RIDING
            && self.kin[i].vel[0] == 0.0
            && self.kin[i].vel[1] == 0.0
            && self.plate_holds(self.kin[i].pos[0])
    }

    fn wake(&mut self, i: usize) {
        if self.mode[i] == ASLEEP {
            self.mode[i] = RIDING;
            self.moving += 1;
            self.roll_t[i] = self.kin[i].t_loc;
            self.kin[i].vel = [0.0; 3];
        }
    }

    fn fall_asleep(&mut self, i: usize, t: f64) {
        self.mode[i] = ASLEEP;
        self.moving -= 1;
        self.kin[i].vel = [0.0; 3];
        self.kin[i].t_loc = t;
        self.kin[i].horizon = f64::INFINITY;
        self.counter[i] = self.counter[i].wrapping_add(1);
        // Moving neighbours must learn about the now static bead.
        self.predict_pairs(i, t, None);
    }

    // ----- plate changes ----------------------------------------------------------------------

    fn apply_plate(&mut self, plate: HarmonicPlate) {
        let now = self.now;
        self.positions_cache = OnceLock::new();
        // Bring everything to `now` under the old motion.
        for i in 0..self.len() {
            if self.mode[i] != ASLEEP {
                self.sync(i, now);
                if self.mode[i] == RIDING {
                    self.apply_roll(i, now);
                }
            }
        }
        self.drive = Drive::new(plate);
        self.held_s = self.drive.held_amplitude(
            self.scene.materials.lock_hop_m,
            1.0 + self.scene.plate.rocking.abs(),
        );
        // The new waveform may start at a slightly different height: a free bead that would now
        // be inside the plate is put on its surface.
        let (zp, vp) = self.drive.zv(now);
        for i in 0..self.len() {
            if self.mode[i] == FREE {
                let s = self.rock(self.kin[i].pos[0]);
                let floor = self.radius_m + s * zp;
                if self.kin[i].pos[2] < floor {
                    self.kin[i].pos[2] = floor;
                    self.kin[i].vel[2] = self.kin[i].vel[2].max(s * vp);
                }
            } else if self.mode[i] == ASLEEP && !self.plate_holds(self.kin[i].pos[0]) {
                self.kin[i].t_loc = now;
                self.wake(i);
            }
        }
        if !self.scene.engine.sleeping {
            for i in 0..self.len() {
                if self.mode[i] == ASLEEP {
                    self.kin[i].t_loc = now;
                    self.wake(i);
                }
            }
        }
        self.resync();
    }

    /// Rebuilds the event calendar from scratch at `now`.
    fn resync(&mut self) {
        let now = self.now;
        self.calendar.clear();
        for i in 0..self.len() {
            if self.mode[i] == ASLEEP && !self.scene.engine.sleeping {
                self.kin[i].t_loc = now;
                self.wake(i);
            }
            if self.mode[i] != ASLEEP {
                self.sync(i, now);
                self.search_from[i] = f64::NEG_INFINITY;
                self.chatter_exit[i] = f64::NAN;
                self.counter[i] = self.counter[i].wrapping_add(1);
            }
        }
        for i in 0..self.len() {
            if self.mode[i] != ASLEEP {
                self.predict(i, now);
            }
        }
        self.schedule_kicks(now);
    }

    // ----- roughness kicks --------------------------------------------------------------------

    fn kick_rate_hz(&self, x: f64) -> f64 {
        let rough = &self.scene.roughness;
        if self.drive.still || rough.rate_at_1g_hz == 0.0 {
            return 0.0;
        }
        let gamma_local = self.rock(x) * self.drive.max_down_accel / G;
        rough.rate_at_1g_hz * ((gamma_local.min(1.0) - 1.0) / rough.width_g).exp()
    }

    fn schedule_kicks(&mut self, now: f64) {
        self.kick_gen = self.kick_gen.wrapping_add(1);
        let x_max = self.plate_radius_m * self.scene.plate.rocking.signum();
        self.kick_rate_max_hz = self.kick_rate_hz(x_max).max(self.kick_rate_hz(-x_max));
        self.push_next_kick(now);
    }

    fn push_next_kick(&mut self, now: f64) {
        let total = self.kick_rate_max_hz * self.len() as f64;
        if total > 1e-9 {
            let u: f64 = self.rng.random_range(f64::MIN_POSITIVE..1.0);
            let owner = self.len();
            self.calendar.push(
                owner,
                Event {
                    t: now - u.ln() / total,
                    i: u32::MAX,
                    j: 0,
                    ci: self.kick_gen,
                    cj: 0,
                    kind: EV_KICK,
                },
            );
        }
    }

    fn roughness_kick(&mut self, t: f64) {
        self.push_next_kick(t);
        let n = self.len();
        if n == 0 {
            return;
        }
        // Thinning: a uniformly chosen bead accepts with its local rate over the maximum rate.
        let i = self.rng.random_range(0..n);
        let accept: f64 = self.rng.random_range(0.0..1.0);
        if self.mode[i] == FREE
            || accept * self.kick_rate_max_hz >= self.kick_rate_hz(self.kin[i].pos[0])
        {
            return;
        }
        let mean = self.scene.roughness.kick_m_per_s;
        let e1: f64 = self.rng.random_range(f64::MIN_POSITIVE..1.0);
        let e2: f64 = self.rng.random_range(f64::MIN_POSITIVE..1.0);
        let phi = self.rng.random_range(0.0..std::f64::consts::TAU);
        let (up, side) = (-mean * e1.ln(), -mean * e2.ln());
        self.kick(i, t, up, [side * phi.cos(), side * phi.sin()]);
    }

    /// Gives bead `i` an upward speed `up` relative to the plate and adds `horizontal`.
    fn kick(&mut self, i: usize, t: f64, up: f64, horizontal: [f64; 2]) {
        if self.mode[i] == ASLEEP {
            self.kin[i].t_loc = t;
            self.wake(i);
        }
        self.sync(i, t);
        if self.mode[i] == RIDING {
            self.apply_roll(i, t);
            let p = self.pos_at(i, t);
            let v = self.vel_at(i, t);
            self.kin[i].pos = p;
            self.kin[i].vel = [v[0], v[1], v[2] + up];
            self.mode[i] = FREE;
        } else {
            self.kin[i].vel[2] += up;
        }
        self.kin[i].vel[0] += horizontal[0];
        self.kin[i].vel[1] += horizontal[1];
        self.search_from[i] = f64::NEG_INFINITY;
        self.chatter_exit[i] = f64::NAN;
        self.counter[i] = self.counter[i].wrapping_add(1);
        self.predict(i, t);
    }

    // ----- the event loop ---------------------------------------------------------------------

    fn process(&mut self, ev: Event) {
        if ev.kind == EV_KICK {
            if ev.ci == self.kick_gen {
                self.events += 1;
                self.kind_events[EV_KICK as usize] += 1;
                self.roughness_kick(ev.t);
            } else {
                self.stale_events += 1;
            }
            return;
        }
        let i = ev.i as usize;
        if self.counter[i] != ev.ci || (ev.kind == EV_PAIR && self.counter[ev.j as usize] != ev.cj)
        {
            self.stale_events += 1;
            return;
        }
        self.kind_events[ev.kind as usize & 7] += 1;
        if ev.kind == EV_PLATE_CHECK {
            // The trajectory is unchanged and its other predictions already reach the latest
            // possible contact (see `predict`): only the exact contact is added, under the same
            // counter, and the horizon tightened to it.
            let (tp, exact, latest) = self.next_plate_contact(i, ev.t);
            self.kin[i].horizon = latest;
            self.push(tp, i, i, if exact { EV_PLATE } else { EV_PLATE_CHECK });
            return;
        }
        self.events += 1;
        let t = ev.t;
        if self.scene.engine.sync_all_every_event {
            // Brute-force baseline: every bead is brought to the current time at every event.
            for k in 0..self.len() {
                if self.mode[k] != ASLEEP {
                    self.sync(k, t);
                }
            }
        }
        match ev.kind {
            EV_PLATE => self.plate_impact(i, t),
            EV_TAKEOFF => self.takeoff(i, t),
            EV_WALL => self.wall(i, t),
            EV_CELL => self.cross_cell(i, t, ev.j as usize),
            EV_PAIR => self.collide(i, ev.j as usize, t),
            _ => self.roll_update(i, t),
        }
    }

    fn bump_and_predict(&mut self, i: usize, t: f64) {
        self.counter[i] = self.counter[i].wrapping_add(1);
        if self.can_sleep(i) {
            self.fall_asleep(i, t);
        } else {
            self.predict(i, t);
        }
    }

    /// Impact law v' = (1+α) v_p − α v against the local plate; then chatter lock if the
    /// remaining chatter sequence is negligibly short.
    fn plate_impact(&mut self, i: usize, t: f64) {
        self.sync(i, t);
        let s = self.rock(self.kin[i].pos[0]);
        let (zp, vp, ap) = self.drive.zva(t);
        let vpl = self.surface_vz(self.kin[i].pos[0], self.kin[i].vel[0], zp, vp);
        let (zpl, apl) = (s * zp, s * ap);
        let alpha = self.scene.materials.alpha_plate;
        let kt = self.scene.materials.plate_tangential_restitution;
        let u_in = self.kin[i].vel[2] - vpl;
        let tilt = self.scene.roughness.tilt_rad;
        let mut u_out = if u_in < 0.0 && tilt > 0.0 {
            self.rough_impact(i, u_in, alpha, tilt)
        } else if u_in < 0.0 {
            self.kin[i].vel[0] *= kt;
            self.kin[i].vel[1] *= kt;
            -alpha * u_in
        } else {
            u_in
        };
        // The end of a summed chatter stretch (below): the bead leaves as the last hop did.
        if !self.chatter_exit[i].is_nan() {
            u_out = self.chatter_exit[i];
            self.chatter_exit[i] = f64::NAN;
        }
        self.kin[i].pos[2] = self.radius_m + zpl;
        self.search_from[i] = f64::NEG_INFINITY;
        if self.locks(u_out, apl, alpha, self.kin[i].vel[0]) {
            self.mode[i] = RIDING;
            self.roll_t[i] = t;
        } else {
            // Never leave at exactly the plate's speed: with the plate falling away faster than
            // g the gap then opens only quadratically, h'(t) = 0, and the root search returns
            // the same impact at the same time, forever.
            u_out = u_out.max(SEPARATION_FLOOR_M_PER_S);
            let hold = G + apl;
            let window = CHATTER_LOCK_PERIODS * self.drive.period_s();
            if hold > 1e-6 && 2.0 * u_out < hold * window {
                // Hops shorter than the lock window, in a chatter too long to lock (α near 1):
                // the plate's acceleration is constant over the window to the same accuracy
                // the lock assumes, so the K hops that fit in it form the geometric series
                // u_k = α^k u and are taken as one hop of the same duration S_K (apex
                // hold·S_K²/8 < 1e-9 m), landing with the K-th hop's exit speed and the
                // tangential restitution of the K impacts. Unsummed, such chatter costs one event
                // per hop 2u/(g + a_p), unbounded as u → 0 (a hang for α → 1).
                let x = hold * window / (2.0 * u_out);
                let k = if alpha < 1.0 {
                    let arg = 1.0 - x * (1.0 - alpha);
                    // arg > 0 here: otherwise the whole series fits in the window, and `locks`
                    // has locked the bead.
                    (arg.ln() / alpha.ln()).floor().max(1.0)
                } else {
                    x.floor().max(1.0)
                };
                let ak = alpha.powf(k);
                let span = if alpha < 1.0 {
                    2.0 * u_out * (1.0 - ak) / (hold * (1.0 - alpha))
                } else {
                    2.0 * u_out * k / hold
                };
                let kt_rest = kt.powf(k - 1.0);
                self.kin[i].vel[0] *= kt_rest;
                self.kin[i].vel[1] *= kt_rest;
                self.chatter_exit[i] = u_out * ak;
                u_out = 0.5 * hold * span;
            }
            self.kin[i].vel[2] = vpl + u_out;
            if G + apl <= 1e-6 {
                // The plate falls away faster than g: the gap (h = 0, h' = u_out > 0, h'' =
                // −g − a_p ≥ 0) can only open until the plate's acceleration is back above −g.
                // Searching before that finds round-off roots ~1e-10 s apart, for ever (a stall
                // seen in a 40 Hz scan: a bead wedged at the wall during a 2 g quench).
                self.search_from[i] = self.plate_release_end(self.kin[i].pos[0], t);
            }
        }
        self.bump_and_predict(i, t);
    }

    /// True if bead `i` (at `p`, moving at `v` at time `t`) is on the plate: riding it, or free
    /// within one chatter-lock window's hop of its surface — a gap of at most ½·H·S² and a
    /// vertical speed relative to the surface of at most H·S, with S the lock window
    /// (`CHATTER_LOCK_PERIODS`) and H = g + s·a_max the largest relative acceleration: such a
    /// bead is back on the surface (or just left it) within about S, the resolution at which
    /// `locks` treats a bead as resting on the plate — if the plate holds it at all (its
    /// acceleration above −g). Used by the jam rule (`collide`).
    fn on_plate_level(&self, i: usize, p: [f64; 3], v: [f64; 3], t: f64) -> bool {
        match self.mode[i] {
            FREE => {
                if self.drive.still {
                    return false;
                }
                let s = self.rock(p[0]);
                let (zp, vp, ap) = self.drive.zva(t);
                let h = G + s * self.drive.a_max;
                let w = CHATTER_LOCK_PERIODS * self.drive.period_s();
                let gap = p[2] - self.radius_m - s * zp;
                let u = v[2] - self.surface_vz(p[0], v[0], zp, vp);
                // Not while the plate falls away faster than g: nothing then holds a bead on it.
                G + s * ap > 1e-6 && gap <= 0.5 * h * w * w && u.abs() <= h * w
            }
            _ => true,
        }
    }

    /// The first time after `t` at which the local plate acceleration at `x` is back above −g
    /// (`t` itself if the search finds none within two periods).
    fn plate_release_end(&self, x: f64, t: f64) -> f64 {
        let s = self.rock(x);
        let b = s * self.drive.snap_max;
        let drive = &self.drive;
        first_root(
            |tt| {
                let (a, j) = drive.accel_jerk(tt);
                (-(s * a + G), -s * j)
            },
            t,
            t + 2.0 * drive.period_s(),
            b,
        )
        .unwrap_or(t)
    }

    /// The impact law against a locally tilted surface (`roughness.tilt_rad`): the relative
    /// velocity's component along the local normal n is reversed and scaled by α, the rest scaled
    /// by the tangential restitution; the horizontal part of the result is the bead's new
    /// horizontal velocity, while the vertical rebound stays the flat law's −α·u_in (so the tilt
    /// adds a little horizontal energy, ≈ ((1+α)·u_in·tilt)² per impact, which the tangential
    /// restitution and rolling resistance take out again). If the bead does not approach the
    /// tilted surface (a grazing impact), the flat law applies.
    fn rough_impact(&mut self, i: usize, u_in: f64, alpha: f64, tilt: f64) -> f64 {
        let kt = self.scene.materials.plate_tangential_restitution;
        let tx: f64 = tilt * Distribution::<f64>::sample(&StandardNormal, &mut self.rng);
        let ty: f64 = tilt * Distribution::<f64>::sample(&StandardNormal, &mut self.rng);
        let norm = (1.0 + tx * tx + ty * ty).sqrt();
        let n = [tx / norm, ty / norm, 1.0 / norm];
        let u = [self.kin[i].vel[0], self.kin[i].vel[1], u_in];
        let un = u[0] * n[0] + u[1] * n[1] + u[2] * n[2];
        if un >= 0.0 {
            self.kin[i].vel[0] *= kt;
            self.kin[i].vel[1] *= kt;
            return -alpha * u_in;
        }
        let out: [f64; 3] = std::array::from_fn(|k| kt * (u[k] - un * n[k]) - alpha * un * n[k]);
        self.kin[i].vel[0] = out[0];
        self.kin[i].vel[1] = out[1];
        // The vertical rebound keeps the flat law: the tilt only scatters sideways, so the
        // vertical dynamics (locking, chatter, the guaranteed root searches) are the flat plate's.
        -alpha * u_in
    }

    /// Chatter resolution: the impacts of a bead leaving at relative speed u form a geometric
    /// series of total duration 2u/((g + a_p)(1 − α)); if that is a negligible part of a period
    /// (the plate's acceleration constant over it), or if the single-bead model's bound
    /// (`bead::exact`, "Chatter": the local effective gravity G = g + s·a_p changes at most at
    /// the jerk bound, so the whole series provably ends within a window on which G > 0) sums
    /// it, the bead is locked now. `vx` is the bead's horizontal speed along x (the rocking
    /// mode's s(x) changes along its path).
    fn locks(&self, u_out: f64, a_plate: f64, alpha: f64, vx: f64) -> bool {
        let hold = G + a_plate;
        if hold <= 1e-6 {
            return false;
        }
        if u_out < LOCK_SPEED_FLOOR || u_out * u_out <= 2.0 * hold * self.scene.materials.lock_hop_m
        {
            return true;
        }
        if alpha >= 1.0 {
            return false;
        }
        let chatter = 2.0 * u_out / (hold * (1.0 - alpha));
        if chatter < CHATTER_LOCK_PERIODS * self.drive.period_s() {
            return true;
        }
        let rocking = self.scene.plate.rocking.abs();
        let jerk = (1.0 + rocking) * self.drive.jerk_max
            + rocking * vx.abs() / self.plate_radius_m * self.drive.a_max;
        chatter_window(u_out, hold, alpha, jerk).is_some()
    }

    /// The plate's downward acceleration passes g: the riding bead leaves it. It cannot meet the
    /// plate again before the plate's acceleration is back above −g (the gap's second derivative
    /// is positive until then), which is where its plate search starts.
    fn takeoff(&mut self, i: usize, t: f64) {
        self.sync(i, t);
        self.apply_roll(i, t);
        let p = self.pos_at(i, t);
        let v = self.vel_at(i, t);
        self.kin[i].pos = p;
        self.kin[i].vel = v;
        self.mode[i] = FREE;
        self.search_from[i] = self.plate_release_end(p[0], t);
        self.counter[i] = self.counter[i].wrapping_add(1);
        self.predict(i, t);
    }

    fn wall(&mut self, i: usize, t: f64) {
        self.sync(i, t);
        if self.mode[i] == RIDING {
            self.apply_roll(i, t);
        }
        let p = self.kin[i].pos;
        let rr = p[0].hypot(p[1]);
        if rr > 0.0 {
            let n = [p[0] / rr, p[1] / rr];
            let v = self.kin[i].vel;
            let vn = v[0] * n[0] + v[1] * n[1];
            if vn > 0.0 {
                // Leave inward at α·vn, but never slower than the floor: a bead sliding along
                // the curved wall meets it again after a chord of duration 2R·u/v_t², which
                // would shrink geometrically with α (a Zeno sequence; with a rounding-level u the
                // same wall event was found again at the same time, forever). The floor keeps
                // every chord at least a hop window long; its sagitta (~R·(u/v_t)²/2) is far
                // below round-off-level geometry (< 1e-12 m for the scenes here).
                let vt2 = (v[0] * v[0] + v[1] * v[1] - vn * vn).max(0.0);
                let window = MIN_HOP_PERIODS * self.drive.period_s();
                let floor =
                    (window * vt2 / (2.0 * self.wall_radius_m)).max(SEPARATION_FLOOR_M_PER_S);
                let k = vn + (self.scene.materials.alpha_wall * vn).max(floor);
                self.kin[i].vel[0] -= k * n[0];
                self.kin[i].vel[1] -= k * n[1];
            }
            if self.mode[i] == RIDING && self.rolls_to_rest(i) {
                self.kin[i].vel = [0.0; 3]; // see `rolls_to_rest`
            }
            if rr > self.wall_radius_m {
                let f = self.wall_radius_m / rr;
                self.kin[i].pos[0] *= f;
                self.kin[i].pos[1] *= f;
            }
        }
        self.bump_and_predict(i, t);
    }

    fn roll_update(&mut self, i: usize, t: f64) {
        self.sync(i, t);
        if self.mode[i] == RIDING {
            self.apply_roll(i, t);
        }
        self.bump_and_predict(i, t);
    }

    fn cross_cell(&mut self, i: usize, t: f64, new_cell: usize) {
        let old = self.cell_of[i] as usize;
        self.cells.remove(old, i as u32);
        self.cells.insert(new_cell, i as u32);
        self.cell_of[i] = new_cell as u32;
        // The trajectory is unchanged: keep the other predictions, add the new neighbours.
        let n = self.n_cells;
        let (ox, oy) = (old % n, old / n);
        self.predict_cell(i, t);
        self.predict_pairs(i, t, Some((ox, oy)));
    }

    /// Smooth hard spheres: the normal relative velocity is reversed and scaled by α_bead (1 under
    /// the TC rule), the tangential one kept; momentum is conserved between free beads. A bead on
    /// the plate that the impulse pushes down bounces off the plate (impact law) — this is how a
    /// resting bead hit from above is lifted; one pushed up leaves the plate.
    fn collide(&mut self, i: usize, j: usize, t: f64) {
        for k in [i, j] {
            if self.mode[k] == ASLEEP {
                self.kin[k].t_loc = t;
                self.wake(k);
            }
            self.sync(k, t);
            if self.mode[k] == RIDING {
                self.apply_roll(k, t);
            }
        }
        let (pi, pj) = (self.pos_at(i, t), self.pos_at(j, t));
        let (vi, vj) = (self.vel_at(i, t), self.vel_at(j, t));
        let on_plate = [self.mode[i] == RIDING, self.mode[j] == RIDING];
        let mut n = [pi[0] - pj[0], pi[1] - pj[1], pi[2] - pj[2]];
        if on_plate[0] && on_plate[1] {
            n[2] = 0.0; // both ride the plate: the contact is horizontal (see pair prediction)
        }
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if len > 0.0 {
            for c in &mut n {
                *c /= len;
            }
        }
        let tc = self.scene.materials.tc_s;
        let alpha = if t - self.last_coll[i] < tc || t - self.last_coll[j] < tc {
            1.0
        } else {
            self.scene.materials.alpha_bead
        };
        // Normal relative speed after the collision: α times the approach speed, and never less
        // than a separation floor so that a grazing contact cannot be found again at once.
        let sep =
            |vn: f64, a: f64| if vn < 0.0 { -a * vn } else { vn }.max(SEPARATION_FLOOR_M_PER_S);
        let (zp, vp, _) = self.drive.zva(t);
        let vpl = [
            self.surface_vz(pi[0], vi[0], zp, vp),
            self.surface_vz(pj[0], vj[0], zp, vp),
        ];
        let alpha_p = self.scene.materials.alpha_plate;
        let mut new_v = [vi, vj];
        // A bead on the plate pushed below the plate's velocity meets the plate at once (impact
        // law), which can send it back into its partner: the sequence is resolved within the event,
        // repeats being elastic (TC rule: they are closer than t_c).
        for round in 0..8 {
            let vn = (0..3)
                .map(|k| (new_v[0][k] - new_v[1][k]) * n[k])
                .sum::<f64>();
            if round > 0 && vn >= 0.0 {
                break;
            }
            let lambda = 0.5 * (sep(vn, if round == 0 { alpha } else { 1.0 }) - vn);
            for c in 0..3 {
                new_v[0][c] += lambda * n[c];
                new_v[1][c] -= lambda * n[c];
            }
            for k in 0..2 {
                let u = new_v[k][2] - vpl[k];
                if on_plate[k] && u < 0.0 {
                    new_v[k][2] = vpl[k] - alpha_p * u;
                }
            }
        }
        // Still approaching after the rounds (a bead squeezed between its partner and the plate):
        // the plate backs it, its vertical velocity stays, its horizontal inertia (|n_h|² along n)
        // takes part.
        let vn = (0..3)
            .map(|k| (new_v[0][k] - new_v[1][k]) * n[k])
            .sum::<f64>();
        if vn < 0.0 {
            let nh2 = n[0] * n[0] + n[1] * n[1];
            let backed = [on_plate[0] && n[2] < 0.0, on_plate[1] && n[2] > 0.0];
            let w = [
                if backed[0] { nh2 } else { 1.0 },
                if backed[1] { nh2 } else { 1.0 },
            ];
            let lambda = (sep(vn, 1.0) - vn) / (w[0] + w[1]);
            for (idx, sign) in [(0usize, 1.0), (1, -1.0)] {
                let dir = if backed[idx] { [n[0], n[1], 0.0] } else { n };
                for c in 0..3 {
                    new_v[idx][c] += sign * lambda * dir[c];
                }
            }
        }
        // A repeat within the stacking window (see `MIN_HOP_PERIODS`), checked before the
        // times are overwritten.
        let stack_window = MIN_HOP_PERIODS * self.drive.period_s();
        let repeat = t - self.last_coll[i] < stack_window || t - self.last_coll[j] < stack_window;
        let jam_window = JAM_PERIODS * self.drive.period_s();
        let (recent_i, recent_j) = (
            t - self.last_coll[i] < jam_window,
            t - self.last_coll[j] < jam_window,
        );
        // Both were in a collision just now, or the same pair meets again.
        let again_i = recent_i && (recent_j || self.last_partner[i] == j as u32);
        let again_j = recent_j && self.last_partner[j] == i as u32;
        // Repeats first: `on_plate_level` evaluates the plate for a free bead, and most
        // collisions in a gas are not repeats.
        let jammed = (again_i || again_j)
            && self.on_plate_level(i, pi, vi, t)
            && self.on_plate_level(j, pj, vj, t);
        // A free bead meeting a bead on the plate within the jam window of its last collision,
        // with another bead: (free, this partner, that one), checked by `held_between` below.
        let supported = if on_plate[0] != on_plate[1] && !jammed {
            let (f, q) = if on_plate[0] { (j, i) } else { (i, j) };
            let p = self.last_partner[f] as usize;
            (t - self.last_coll[f] < jam_window && p != q && p < self.len() && self.mode[p] != FREE)
                .then_some((f, q, p))
        } else {
            None
        };
        self.last_coll[i] = t;
        self.last_coll[j] = t;
        self.last_partner[i] = j as u32;
        self.last_partner[j] = i as u32;
        for (idx, &b) in [i, j].iter().enumerate() {
            let p = if idx == 0 { pi } else { pj };
            let v = new_v[idx];
            self.search_from[b] = f64::NEG_INFINITY;
            self.chatter_exit[b] = f64::NAN;
            if on_plate[idx] {
                let s = self.rock(p[0]);
                let (zp, vp, ap) = self.drive.zva(t);
                let (vpl, apl) = (self.surface_vz(p[0], v[0], zp, vp), s * ap);
                // Not pushed down (see above): it stays on the plate or leaves it upward.
                let u_out = (v[2] - vpl).max(0.0);
                if self.locks(u_out, apl, self.scene.materials.alpha_plate, v[0]) {
                    self.kin[b].vel = [v[0], v[1], 0.0];
                } else {
                    self.mode[b] = FREE;
                    self.kin[b].pos = p;
                    self.kin[b].vel = [v[0], v[1], vpl + u_out];
                }
            } else {
                self.kin[b].vel = v;
            }
        }
        if jammed {
            // Jammed: two beads on the plate (`on_plate_level`) meet within `JAM_PERIODS` of
            // each one's previous collision (or the same pair again), i.e. they are pressed
            // together inside a cluster or against the wall: hard spheres then resolve a bead
            // sliding into that corner as an endless sequence of collisions at one instant
            // (each removes only the small normal part of the sliding velocity). Plate friction
            // stops such a jam: the pair comes to rest on the plate (its momentum goes to the
            // plate). A free bead in it — one hovering within a lock window's hop of the
            // surface, e.g. nudged up by a neighbour standing a rocking height lower while the
            // plate's acceleration is near −g — is locked onto the plate with it: left free,
            // every contact with a riding neighbour gave it the stacking floor of
            // `separate_from_plate_bead` sideways, and wedged between riding neighbours and
            // the wall it bounced between them ~1e-10 s apart for ever (the stalls of the
            // session-2 scans; `stall_tests`).
            for (idx, &b) in [i, j].iter().enumerate() {
                if self.mode[b] == FREE {
                    self.kin[b].pos = if idx == 0 { pi } else { pj };
                    self.mode[b] = RIDING;
                    self.roll_t[b] = t;
                }
                self.kin[b].vel = [0.0; 3];
            }
        } else {
            if on_plate[0] != on_plate[1] && len > 0.0 {
                self.separate_from_plate_bead(i, j, t, n, repeat, stack_window);
                if let Some((f, q, p)) = supported
                    && self.mode[q] == RIDING
                    && self.held_between(f, [q, p], t, jam_window)
                {
                    self.rest_on_supports(f, [q, p], t, stack_window);
                }
            }
            if self.mode[i] == RIDING
                && self.mode[j] == RIDING
                && self.rolls_to_rest(i)
                && self.rolls_to_rest(j)
            {
                // Both left rolling slower than the hop window's worth of rolling resistance
                // (see `rolls_to_rest`): stopped now. Otherwise a touching cluster of riding
                // beads passes floor-level speeds (SEPARATION_FLOOR_M_PER_S) around at ever
                // shorter intervals — millions of events before rolling resistance has stopped
                // them all.
                self.kin[i].vel = [0.0; 3];
                self.kin[j].vel = [0.0; 3];
            }
        }
        self.bump_and_predict(i, t);
        self.bump_and_predict(j, t);
    }

    /// After a collision between a free bead and a bead on the plate: the riding bead's vertical
    /// velocity was reset to the plate's (or clamped to leave upward), which can leave the pair
    /// approaching or barely separating. The free bead then gets the missing normal speed (the
    /// plate backs its partner). For a repeat within the stacking window — a free bead resting
    /// on a plate-riding one, which hard spheres can only represent as ever shorter hops, the
    /// plate's dissipation making the sequence collapse (a Zeno sequence that never reaches the
    /// end of the step) — the floor is the speed whose hop against the largest relative
    /// acceleration along the normal, (g + s·a_max)·|n_z|, lasts at least the window: the next
    /// contact of the pair is then at least `stack_window` later, whatever the plate does.
    fn separate_from_plate_bead(
        &mut self,
        i: usize,
        j: usize,
        t: f64,
        n: [f64; 3],
        repeat: bool,
        stack_window: f64,
    ) {
        let (vi, vj) = (self.vel_at(i, t), self.vel_at(j, t));
        let vn = (0..3).map(|k| (vi[k] - vj[k]) * n[k]).sum::<f64>();
        let floor = if repeat {
            // Only vertical accelerations differ (g on the free bead, s·a_p on the riding one),
            // so along n the pair's relative acceleration is at most (g + s·a_max)·|n_z|. With
            // |n_z| = 1 assumed, a free bead wedged at plate level between riding neighbours
            // (n nearly horizontal) got ~0.7 mm/s sideways at every contact (140 Hz) and
            // bounced between them and the wall ~1e-10 s per event (a scan stall, session 3).
            let s = self
                .rock(self.kin[i].pos[0])
                .max(self.rock(self.kin[j].pos[0]));
            (0.5 * (G + s * self.drive.a_max) * n[2].abs() * stack_window)
                .max(SEPARATION_FLOOR_M_PER_S)
        } else {
            SEPARATION_FLOOR_M_PER_S
        };
        if vn >= floor {
            return;
        }
        let extra = floor - vn;
        // n points from j to i: i moves along +n, j along −n.
        let (b, sign) = if self.mode[i] == FREE {
            (i, 1.0)
        } else if self.mode[j] == FREE {
            (j, -1.0)
        } else {
            return; // both still on the plate: the contact is left horizontally by the rounds
        };
        for (v, nk) in self.kin[b].vel.iter_mut().zip(n) {
            *v += sign * extra * nk;
        }
    }

    /// True if free bead `f`, just sent off support `s[0]` (a bead on the plate) by the collision
    /// law, is held up by it and by `s[1]` (on the plate too, its partner of a moment ago): its
    /// centre is above both (so they carry it) and it would meet `s[1]` again within the jam
    /// window `jam_window`, as it met `s[0]` after `s[1]`. Such a bead rests in a wedge between
    /// two beads on the plate, and hard spheres can only represent that as collisions back and
    /// forth at ever shorter intervals (see `rest_on_supports`).
    fn held_between(&self, f: usize, s: [usize; 2], t: f64, jam_window: f64) -> bool {
        let pf = self.pos_at(f, t);
        let vf = self.vel_at(f, t);
        let (pq, pp) = (self.pos_at(s[0], t), self.pos_at(s[1], t));
        if pf[2] <= pq[2] || pf[2] <= pp[2] {
            return false;
        }
        let vp = self.vel_at(s[1], t);
        let dr: [f64; 3] = std::array::from_fn(|k| pf[k] - pp[k]);
        let dist = (dr[0] * dr[0] + dr[1] * dr[1] + dr[2] * dr[2]).sqrt();
        if dist == 0.0 {
            return false;
        }
        let approach = -(0..3).map(|k| dr[k] * (vf[k] - vp[k])).sum::<f64>() / dist;
        approach > 0.0 && (dist - self.diameter_m).max(0.0) < approach * jam_window
    }

    /// A free bead `f` held up between two beads on the plate `s` (`held_between`) comes to rest
    /// on them, as a jammed pair comes to rest on the plate (`collide`): its horizontal velocity
    /// loses the parts that run into either support (the nearest velocity, in the plate's frame,
    /// that separates from both; what is left slides along the wedge, which smooth spheres do not
    /// resist), and relative to the plate it leaves upward with the stacking hop floor of
    /// `separate_from_plate_bead` for a vertical normal, ½(g + s·a_max)·window. A vertical relative
    /// velocity u separates it from every support below its centre at the same rate per unit
    /// n_z, so its next contact with any of them is a hop of ≥ the window later, as for a bead
    /// stacked on one riding bead. Before, the stacking floor along the contact normal (nearly
    /// horizontal: a bead 3 µm above plate level between two beads 2d − 7 nm apart has
    /// |n_z| ≈ 2e-3) sent it straight into the other support, which it touched: ~1e6 collisions
    /// in 2e-4 s, the last stall of the 80 Hz scans (`stall_tests`).
    fn rest_on_supports(&mut self, f: usize, s: [usize; 2], t: f64, stack_window: f64) {
        let pf = self.pos_at(f, t);
        let v = self.vel_at(f, t);
        let mut normals = [[0.0; 2]; 2];
        let mut support_vz = f64::NEG_INFINITY;
        let mut rock = self.rock(pf[0]);
        for (a, &b) in normals.iter_mut().zip(&s) {
            let pb = self.pos_at(b, t);
            let h = [pf[0] - pb[0], pf[1] - pb[1]];
            let len = h[0].hypot(h[1]);
            if len > 0.0 {
                *a = [h[0] / len, h[1] / len];
            }
            support_vz = support_vz.max(self.vel_at(b, t)[2]);
            rock = rock.max(self.rock(pb[0]));
        }
        let vh = separating_velocity([v[0], v[1]], normals);
        let hop = 0.5 * (G + rock * self.drive.a_max) * stack_window;
        let u = (v[2] - support_vz).max(hop);
        self.kin[f].vel = [vh[0], vh[1], support_vz + u];
    }

    // ----- prediction -------------------------------------------------------------------------

    fn push(&mut self, t: f64, i: usize, j: usize, kind: u8) {
        let cj = if kind == EV_PAIR { self.counter[j] } else { 0 };
        self.calendar.push(
            i,
            Event {
                t,
                i: i as u32,
                j: j as u32,
                ci: self.counter[i],
                cj,
                kind,
            },
        );
    }

    /// Predicts every event of awake bead `i` from time `t` (its state is at `t`).
    fn predict(&mut self, i: usize, t: f64) {
        debug_assert!(self.mode[i] != ASLEEP);
        let mut horizon = f64::INFINITY;
        let mut own = None;
        if self.mode[i] == FREE {
            // A deferred plate search (a check) leaves the horizon at the latest the bead can
            // meet the plate, so that the check adds only the contact; whatever is predicted
            // past the contact is dropped there with the bead's counter.
            let (tp, exact, latest) = self.next_plate_contact(i, t);
            horizon = latest;
            own = Some((tp, if exact { EV_PLATE } else { EV_PLATE_CHECK }));
        } else {
            let sp = self.kin[i].vel[0].hypot(self.kin[i].vel[1]);
            let period = self.drive.period_s();
            if !self.plate_holds(self.kin[i].pos[0]) {
                match self.next_takeoff(i, t) {
                    Some(tt) => {
                        horizon = tt;
                        own = Some((tt, EV_TAKEOFF));
                    }
                    None => {
                        horizon = t + 2.0 * period;
                        own = Some((horizon, EV_ROLL));
                    }
                }
            }
            let roll_dt = if sp > 0.0 {
                let mu = self.scene.materials.rolling_resistance_g * G;
                let stop = if mu > 0.0 { sp / mu } else { f64::INFINITY };
                Some(stop.min(period))
            } else if !self.scene.engine.sleeping {
                // Brute-force baseline: a resting bead is revisited every period.
                Some(period)
            } else {
                None
            };
            if let Some(dt) = roll_dt
                && t + dt < horizon
            {
                horizon = t + dt;
                own = Some((horizon, EV_ROLL));
            }
        }
        self.kin[i].horizon = horizon;
        if let Some((tt, kind)) = own {
            self.push(tt, i, i, kind);
        }
        // Wall.
        if let Some(tw) = self.wall_time(i, t)
            && tw < horizon
        {
            self.push(tw, i, i, EV_WALL);
        }
        self.predict_cell(i, t);
        self.predict_pairs(i, t, None);
    }

    fn wall_time(&self, i: usize, t: f64) -> Option<f64> {
        let p = self.pos_at(i, t);
        let v = self.kin[i].vel;
        let a = v[0] * v[0] + v[1] * v[1];
        if a == 0.0 {
            return None;
        }
        let b = p[0] * v[0] + p[1] * v[1];
        let c = p[0] * p[0] + p[1] * p[1] - self.wall_radius_m * self.wall_radius_m;
        if c >= 0.0 && b > 0.0 {
            return Some(t);
        }
        // Scaled by |v|² so that b² and a·c cannot underflow for tiny speeds (a bead slowed by
        // many chatter impacts): unscaled, b² → 0 once made (−b + √disc)/a = −b/a < 0, an event
        // in the past, re-found forever.
        let (bs, cs) = (b / a, c / a);
        let disc = (bs * bs - cs).max(0.0);
        let root = disc.sqrt();
        // The larger root, without cancellation: for b > 0 (outward) it is −c/(b + √disc).
        let tau = if bs > 0.0 {
            -cs / (bs + root)
        } else {
            root - bs
        };
        (tau.is_finite() && tau >= 0.0).then_some(t + tau.max(0.0))
    }

    fn predict_cell(&mut self, i: usize, t: f64) {
        let p = self.pos_at(i, t);
        let v = self.kin[i].vel;
        let n = self.n_cells;
        let c = self.cell_of[i] as usize;
        let (cx, cy) = (c % n, c / n);
        let edge = |k: usize| k as f64 * self.cell_w - self.plate_radius_m;
        let mut best = (f64::INFINITY, c);
        if v[0] > 0.0 && cx + 1 < n {
            best = best.min_by_time(((edge(cx + 1) - p[0]) / v[0], c + 1));
        } else if v[0] < 0.0 && cx > 0 {
            best = best.min_by_time(((edge(cx) - p[0]) / v[0], c - 1));
        }
        if v[1] > 0.0 && cy + 1 < n {
            best = best.min_by_time(((edge(cy + 1) - p[1]) / v[1], c + n));
        } else if v[1] < 0.0 && cy > 0 {
            best = best.min_by_time(((edge(cy) - p[1]) / v[1], c - n));
        }
        let tc = t + best.0.max(0.0);
        if best.0.is_finite() && tc < self.kin[i].horizon {
            self.push(tc, i, best.1, EV_CELL);
        }
    }

    /// Pair predictions of `i` with the beads of its 3×3 block (minus the block around `old`, if
    /// given: after a cell crossing only new neighbours need predicting).
    fn predict_pairs(&mut self, i: usize, t: f64, old: Option<(usize, usize)>) {
        let n = self.n_cells;
        let c = self.cell_of[i] as usize;
        let (cx, cy) = (c % n, c / n);
        let mut found = std::mem::take(&mut self.scratch_pairs);
        found.clear();
        // Bead i's side of every pair, once.
        let own = (self.pos_at(i, t), self.vel_at(i, t));
        for yy in cy.saturating_sub(1)..=(cy + 1).min(n - 1) {
            for xx in cx.saturating_sub(1)..=(cx + 1).min(n - 1) {
                if let Some((ox, oy)) = old
                    && xx.abs_diff(ox) <= 1
                    && yy.abs_diff(oy) <= 1
                {
                    continue;
                }
                let (a, b) = self.cells.beads(yy * n + xx);
                for &j in a.iter().chain(b) {
                    let j = j as usize;
                    if j == i || (self.mode[i] == ASLEEP && self.mode[j] == ASLEEP) {
                        continue;
                    }
                    prefetch(&self.kin[j]);
                    found.push((f64::NAN, j));
                }
            }
        }
        // The partners are gathered (and their kinematics fetched) first, so that the cache
        // misses overlap instead of queueing behind each pair's prediction.
        let mut kept = 0;
        for k in 0..found.len() {
            let j = found[k].1;
            if let Some(tp) = self.pair_time(i, j, t, own) {
                found[kept] = (tp, j);
                kept += 1;
            }
        }
        found.truncate(kept);
        for &(tp, j) in &found {
            self.push(tp, i, j, EV_PAIR);
        }
        self.scratch_pairs = found;
    }

    /// Time of the next contact of beads `i` and `j` after `t`, if before both horizons.
    /// `own` is bead i's (position, velocity) at `t`.
    fn pair_time(&self, i: usize, j: usize, t: f64, own: ([f64; 3], [f64; 3])) -> Option<f64> {
        let limit = self.kin[i].horizon.min(self.kin[j].horizon);
        let ((pi, vi), pj, vj) = (own, self.pos_at(j, t), self.vel_at(j, t));
        let d = self.diameter_m;
        let dh = [pi[0] - pj[0], pi[1] - pj[1]];
        let dvh = [vi[0] - vj[0], vi[1] - vj[1]];
        let fi = self.mode[i] == FREE;
        let fj = self.mode[j] == FREE;
        if fi && fj {
            // Gravity cancels: |Δr + Δv τ| = d.
            let dr = [dh[0], dh[1], pi[2] - pj[2]];
            let dv = [dvh[0], dvh[1], vi[2] - vj[2]];
            return quadratic_contact(dr, dv, d)
                .map(|tau| t + tau)
                .filter(|&x| x < limit);
        }
        // Horizontal approach is necessary in every other case; check it on [t, limit].
        let a = dvh[0] * dvh[0] + dvh[1] * dvh[1];
        let b = dh[0] * dvh[0] + dh[1] * dvh[1];
        if !fi && !fj {
            // Both on the plate: their heights differ by at most rocking·|Δx|/R·X (< 1e-7 d for
            // the shipped scenes), so the contact is taken as horizontal; neighbours that met in
            // 3-D can then stand up to (rocking·d·X/R)²/(2d) closer than d (1e-15 m on the small
            // scene at 2 g; ~1e-9 m on the stress tests' 1.2 cm plates).
            return quadratic_contact([dh[0], dh[1], 0.0], [dvh[0], dvh[1], 0.0], d)
                .map(|tau| t + tau)
                .filter(|&x| x < limit);
        }
        let mut span = (limit - t).min(0.1);
        // Contact needs |Δh| ≤ d: the window [τa, τb] of that (analytic).
        let c0 = dh[0] * dh[0] + dh[1] * dh[1] - d * d;
        let (tau_a, tau_b) = if a > 0.0 {
            let disc = b * b - a * c0;
            if disc < 0.0 {
                return None;
            }
            let sq = disc.sqrt();
            ((-b - sq) / a, (-b + sq) / a)
        } else if c0 <= 0.0 {
            (f64::NEG_INFINITY, f64::INFINITY)
        } else {
            return None;
        };
        if tau_b < 0.0 || tau_a > span {
            return None;
        }
        span = span.min(tau_b);
        let t_start = t + tau_a.max(0.0);
        // One free (f), one on the plate (q): F(τ) = |Δh|² + Δz² − d², Δz = z_f(τ) − r − s z_p.
        let (q, sign) = if fi { (j, 1.0) } else { (i, -1.0) };
        let (pf, vf) = if fi { (pi, vi) } else { (pj, vj) };
        // The riding partner's amplitude factor follows its x: s(τ) = s0 + ds·τ.
        let pq = self.pos_at(q, t);
        let s0 = self.rock(pq[0]);
        let ds = self.scene.plate.rocking * self.kin[q].vel[0] / self.plate_radius_m;
        let s = 1.0 + self.scene.plate.rocking.abs(); // bound on s (|x| ≤ R)
        let r = self.radius_m;
        let drive = &self.drive;
        let dz0 = pf[2] - r - s0 * drive.zv(t).0;
        let d1 = vf[2].abs() + G * span + s * drive.v_max + ds.abs() * drive.x_max_m;
        let d0 = dz0.abs() + vf[2].abs() * span + 0.5 * G * span * span + 2.0 * s * drive.x_max_m;
        let d2 = G + s * drive.a_max + 2.0 * ds.abs() * drive.v_max;
        let bound = 2.0 * a + 2.0 * d1 * d1 + 2.0 * d0 * d2;
        let dh0 = [sign * dh[0], sign * dh[1]];
        let dv0 = [sign * dvh[0], sign * dvh[1]];
        let h = |tt: f64| {
            let tau = tt - t;
            let hx = dh0[0] + dv0[0] * tau;
            let hy = dh0[1] + dv0[1] * tau;
            let (zp, vp) = drive.zv(tt);
            let sq = s0 + ds * tau;
            let dz = pf[2] + vf[2] * tau - 0.5 * G * tau * tau - r - sq * zp;
            let dzv = vf[2] - G * tau - ds * zp - sq * vp;
            (
                hx * hx + hy * hy + dz * dz - d * d,
                2.0 * (hx * dv0[0] + hy * dv0[1] + dz * dzv),
            )
        };
        // Nor before the free bead is down within d of the top of the partner's reach.
        let t_start =
            t_start.max(t + self.free_above_time(pf[2], vf[2], r + s * drive.x_max_m + d));
        if t_start > t + span {
            return None;
        }
        first_root_leaving(h, t_start, t + span, bound).filter(|&x| x < limit)
    }

    /// Time (from now) until a free bead at height `z` with vertical speed `vz` is first below
    /// `level` (0 if it is already).
    fn free_above_time(&self, z: f64, vz: f64, level: f64) -> f64 {
        let h = z - level;
        if h <= 0.0 {
            0.0
        } else {
            (vz + (vz * vz + 2.0 * G * h).sqrt()) / G
        }
    }

    /// Next contact of free bead `i` with the plate (always exists: the bead falls), true, and
    /// the contact again; or, if the bead cannot reach the plate for more than a lock window
    /// yet, the time it comes down to the top of the plate's reach, false (`EV_PLATE_CHECK`: the
    /// search is done then) and the latest time the contact can be (the bead is down to the
    /// plate's lowest reach). Three in four flights predicted in a gas end in a collision before
    /// the check (a collision re-predicts the bead), so most searches are never needed.
    fn next_plate_contact(&self, i: usize, t: f64) -> (f64, bool, f64) {
        let p = self.kin[i].pos;
        let v = self.kin[i].vel;
        let tau0 = t - self.kin[i].t_loc;
        let z0 = p[2] + v[2] * tau0 - 0.5 * G * tau0 * tau0;
        let vz0 = v[2] - G * tau0;
        // The local amplitude factor s = 1 + rocking·x/R changes along the flight: s(τ) =
        // s0 + ds·τ (taking s at the start only put beads that fly across a rocking plate up
        // to ~1e-7 m into it).
        let s0 = self.rock(p[0] + v[0] * tau0);
        let ds = self.scene.plate.rocking * v[0] / self.plate_radius_m;
        // |x| ≤ R inside the wall, so s never exceeds this.
        let s_hi = 1.0 + self.scene.plate.rocking.abs();
        let r = self.radius_m;
        let drive = &self.drive;
        // The bead is surely down by the time it reaches the plate's lowest reach.
        let h_low = (z0 - r + s_hi * drive.x_max_m).max(0.0);
        let t_low = t + (vz0 + (vz0 * vz0 + 2.0 * G * h_low).sqrt()) / G;
        if drive.still {
            let h0 = (z0 - r).max(0.0);
            let tp = t + (vz0 + (vz0 * vz0 + 2.0 * G * h0).sqrt()) / G;
            return (tp, true, tp);
        }
        // Nor can it touch before it comes down to the top of the plate's reach (analytic).
        let t_top = t + self.free_above_time(z0, vz0, r + s_hi * drive.x_max_m);
        let start = self.search_from[i].max(t_top);
        if start >= t_low {
            return (t_low, true, t_low);
        }
        // The lock window as the minimum deferral: at the check the bead is at the top of the
        // reach (start − t ≈ 0), so the search is done then, never deferred again.
        if start - t > CHATTER_LOCK_PERIODS * drive.period_s() {
            return (start, false, t_low);
        }
        // (h, h', h''): the local bound h'' ≥ h''(t) − J·S finds a short hop (chatter, where
        // h'' = −(g + s·a_p) is far from the global bound near take-off) in a few evaluations.
        let h = |tt: f64| {
            let tau = tt - t;
            let (zp, vp, ap) = drive.zva(tt);
            let s = s0 + ds * tau;
            (
                z0 + vz0 * tau - 0.5 * G * tau * tau - r - s * zp,
                vz0 - G * tau - ds * zp - s * vp,
                -G - 2.0 * ds * vp - s * ap,
            )
        };
        // h'' = −g − 2 ds·v_p − s·a_p; h''' = −3 ds·a_p − s·j_p.
        let bound = G + s_hi * drive.a_max + 2.0 * ds.abs() * drive.v_max;
        let jerk = s_hi * drive.jerk_max + 3.0 * ds.abs() * drive.a_max;
        // A bead rising out of the reach (a rebound) is searched only until it leaves it; its
        // landing is then a check when it comes back down, like any other flight: the full
        // search took ~7 evaluations, and three in four such flights end in a collision.
        let top = r + s_hi * drive.x_max_m;
        let mut t_end = t_low + 1e-12;
        let mut back_down = None;
        let disc = vz0 * vz0 - 2.0 * G * (top - z0);
        if vz0 > 0.0 && top > z0 && disc > 0.0 {
            let sq = disc.sqrt();
            // Rising through the top at 2(top − z0)/(vz0 + √disc) (free of cancellation),
            // back down through it at (vz0 + √disc)/g.
            let (exit, down) = (t + 2.0 * (top - z0) / (vz0 + sq), t + (vz0 + sq) / G);
            if down - exit > CHATTER_LOCK_PERIODS * drive.period_s() {
                (t_end, back_down) = (exit, Some(down));
            }
        }
        let root = if start < t_end {
            first_root_leaving_local(h, start, t_end, bound, jerk)
        } else {
            None
        };
        match (root, back_down) {
            (Some(tp), _) => (tp, true, tp),
            (None, Some(down)) => (down, false, t_low),
            (None, None) => (t_low, true, t_low),
        }
    }

    /// Next time the local plate's downward acceleration reaches g, within two periods.
    fn next_takeoff(&self, i: usize, t: f64) -> Option<f64> {
        let s = self.rock(self.pos_at(i, t)[0]);
        let drive = &self.drive;
        first_root(
            |tt| {
                let (a, j) = drive.accel_jerk(tt);
                (s * a + G, s * j)
            },
            t,
            t + 2.0 * drive.period_s(),
            s * drive.snap_max,
        )
    }
}

/// [`first_root`] for a gap that may start a rounding below zero while opening (right after a
/// contact): the search then runs on h − h(t0), i.e. the next contact is taken at the same
/// (round-off) depth, so overlaps cannot grow from one contact to the next.
fn first_root_leaving<F: Fn(f64) -> (f64, f64)>(h: F, t0: f64, t_max: f64, b: f64) -> Option<f64> {
    let (v0, d0) = h(t0);
    if v0 < 0.0 && d0 > 0.0 {
        first_root(
            |t| {
                let (v, d) = h(t);
                (v - v0, d)
            },
            t0,
            t_max,
            b,
        )
    } else {
        first_root(h, t0, t_max, b)
    }
}

/// [`first_root_leaving`] with the local bound of [`find_first_root_local`]: `h` returns
/// (h, h', h''), |h''| ≤ `b2`, |h'''| ≤ `b3`.
fn first_root_leaving_local<F: Fn(f64) -> (f64, f64, f64)>(
    h: F,
    t0: f64,
    t_max: f64,
    b2: f64,
    b3: f64,
) -> Option<f64> {
    let (v0, d0, c0) = h(t0);
    if v0 < 0.0 && d0 > 0.0 {
        find_first_root_local(
            |t| {
                let (v, d, c) = h(t);
                (v - v0, d, c)
            },
            t0,
            Some((0.0, d0, c0)),
            t_max,
            b2,
            b3,
        )
    } else {
        find_first_root_local(h, t0, Some((v0, d0, c0)), t_max, b2, b3)
    }
    .map(|r| r.t)
}

/// The horizontal velocity nearest to `v` that does not approach either of two contacts with
/// horizontal unit normals `a` (pointing towards the bead): the projection of `v` onto the cone
/// a₀·w ≥ 0, a₁·w ≥ 0 — `v` itself, its projection onto one contact's tangent line, or 0.
fn separating_velocity(v: [f64; 2], a: [[f64; 2]; 2]) -> [f64; 2] {
    let dot = |x: [f64; 2], y: [f64; 2]| x[0] * y[0] + x[1] * y[1];
    // Rounding of the projections (two nearly opposite normals leave w·a ≈ ±1e-16·|v|); the
    // bead's vertical hop separates it at ≥ hop·n_z, far more than that.
    let tol = -1e-9 * v[0].hypot(v[1]);
    if dot(v, a[0]) >= 0.0 && dot(v, a[1]) >= 0.0 {
        return v;
    }
    let mut best = [0.0; 2];
    let mut best_d2 = dot(v, v);
    for k in 0..2 {
        let c = dot(v, a[k]);
        let w = [v[0] - c * a[k][0], v[1] - c * a[k][1]];
        if c < 0.0 && dot(w, a[1 - k]) >= tol && c * c < best_d2 {
            best = w;
            best_d2 = c * c;
        }
    }
    best
}

trait MinByTime {
    fn min_by_time(self, o: (f64, usize)) -> (f64, usize);
}
impl MinByTime for (f64, usize) {
    fn min_by_time(self, o: (f64, usize)) -> (f64, usize) {
        if o.0 < self.0 { o } else { self }
    }
}

/// First τ ≥ 0 with |dr + dv τ| = d for approaching spheres (overlap by round-off: τ = 0).
#[inline]
fn quadratic_contact(dr: [f64; 3], dv: [f64; 3], d: f64) -> Option<f64> {
    let b = dr[0] * dv[0] + dr[1] * dv[1] + dr[2] * dv[2];
    if b >= 0.0 {
        return None;
    }
    let a = dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2];
    let c = dr[0] * dr[0] + dr[1] * dr[1] + dr[2] * dr[2] - d * d;
    if c <= 0.0 {
        return Some(0.0);
    }
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    // τ = (−b − √disc)/a = c/(−b + √disc), the second form free of cancellation.
    Some(c / (-b + disc.sqrt()))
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

/// Interleaves the bits of `x` and `y` (16 each): the index along a Z-order curve.
fn z_order(x: u32, y: u32) -> u32 {
    fn spread(mut v: u32) -> u32 {
        v &= 0xffff;
        v = (v | (v << 8)) & 0x00ff_00ff;
        v = (v | (v << 4)) & 0x0f0f_0f0f;
        v = (v | (v << 2)) & 0x3333_3333;
        (v | (v << 1)) & 0x5555_5555
    }
    spread(x) | (spread(y) << 1)
}

/// Random positions on a jittered hexagonal lattice inside the wall, no two closer than `d`.
fn place_beads(n: usize, d: f64, big_r: f64, rng: &mut Pcg64Mcg) -> Vec<[f64; 3]> {
    let r = 0.5 * d;
    let mut spacing = d * 1.08;
    loop {
        let jitter = 0.5 * (spacing - d) * 0.999;
        let reach = big_r - r - jitter;
        let row_h = spacing * 3f64.sqrt() * 0.5;
        let rows = (reach / row_h).ceil() as i64;
        let cols = (reach / spacing).ceil() as i64 + 1;
        let mut sites = Vec::new();
        for k in -rows..=rows {
            let y = k as f64 * row_h;
            let off = if k.rem_euclid(2) == 1 {
                0.5 * spacing
            } else {
                0.0
            };
            for m in -cols..=cols {
                let x = m as f64 * spacing + off;
                if x.hypot(y) <= reach {
                    sites.push([x, y]);
                }
            }
        }
        if sites.len() >= n || spacing <= d * 1.0005 {
            let n = n.min(sites.len());
            for k in 0..n {
                let m = rng.random_range(k..sites.len());
                sites.swap(k, m);
            }
            let mut beads: Vec<[f64; 3]> = sites[..n]
                .iter()
                .map(|s| {
                    let rho = jitter * rng.random_range(0.0..1.0f64).sqrt();
                    let phi = rng.random_range(0.0..std::f64::consts::TAU);
                    [s[0] + rho * phi.cos(), s[1] + rho * phi.sin(), r]
                })
                .collect();
            // Numbered along a Z-order curve, so that neighbours on the plate are neighbours in
            // memory (the per-bead arrays are read for every neighbour of every event).
            beads
                .sort_by_key(|p| z_order(((p[0] + big_r) / d) as u32, ((p[1] + big_r) / d) as u32));
            return beads;
        }
        spacing = (spacing * 0.99).max(d * 1.0001);
    }
}

#[cfg(test)]
mod stall_tests;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tilt_tests;
