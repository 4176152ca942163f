//! The engine's shared vocabulary: bead modes, event kinds and events, the per-bead kinematics a
//! pair prediction reads, the tolerances of the contact rules, the stall error and the prefetch
//! hint. It imports nothing else of the layer, so every part of the engine can use it.

/// What a bead is doing, which says how its position follows from its stored state ([`Kin`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub(super) enum Mode {
    /// In flight: a parabola from its stored position and velocity.
    Free,
    /// On the plate, moving with it vertically and rolling horizontally.
    Riding,
    /// Riding at rest where the plate cannot lift it: no events until something wakes it.
    Asleep,
}

impl Mode {
    /// The mode's name in diagnostics.
    pub(super) fn name(self) -> &'static str {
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
pub(super) enum EventKind {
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
    pub(super) const COUNT: usize = 8;

    /// The kind whose discriminant is the low 3 bits of `bits` (total: all eight are kinds).
    #[inline]
    pub(super) fn from_bits(bits: u8) -> Self {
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
    pub(super) fn name(self) -> &'static str {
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
pub(super) const CHATTER_LOCK_PERIODS: f64 = 1e-3;
/// Minimum normal separation speed after a bead–bead collision (m/s).
pub(super) const SEPARATION_FLOOR_M_PER_S: f64 = 1e-9;
/// Hop window (drive periods) for sustained contacts, which hard spheres can only represent as
/// ever shorter hops: a free bead that hits a plate-riding bead again within the window leaves
/// it with at least the speed of a hop lasting the window (`separate_from_plate_bead`), and a
/// bead sliding along the wall leaves it on a chord at least that long (`wall`). At 80 Hz the
/// stacked bead's hop is ~1e-7 m high (1e-4 d): negligible energy, a bounded event rate.
pub(super) const MIN_HOP_PERIODS: f64 = 1e-2;

/// What a pair prediction reads of a bead, in one cache line.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
pub(super) struct Kin {
    /// Position and velocity at the bead's local time `t_loc`; a bead on the plate has
    /// z = r + s(x)·z_p(t) and v_z = s(x)·v_p(t) implied.
    pub(super) pos: [f64; 3],
    pub(super) vel: [f64; 3],
    pub(super) t_loc: f64,
    /// Time of the bead's next own trajectory change (plate impact, take-off, rolling update),
    /// or, while its plate search is deferred to a check, the latest time it can meet the
    /// plate: nothing is predicted beyond it, since the bead re-predicts everything there (what
    /// lies between the contact and that bound is dropped with the counter at the contact).
    pub(super) horizon: f64,
}

/// A predicted event; `ci` (`cj`) is bead `i`'s (`j`'s) counter when it was predicted.
#[derive(Debug, Clone, Copy)]
pub(super) struct Event {
    pub(super) t: f64,
    pub(super) i: u32,
    pub(super) j: u32,
    pub(super) ci: u32,
    pub(super) cj: u32,
    pub(super) kind: EventKind,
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
    /// beads' modes, by name) — what to put in a bug report.
    pub sample: Vec<String>,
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
