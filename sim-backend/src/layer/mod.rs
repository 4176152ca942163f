//! The bead layer: event-driven inelastic hard spheres on the vibrating plate, where resting beads
//! sleep.
//!
//! [`Scene`] (a TOML file) describes the plate, the beads, their materials and the plate's
//! non-idealities; [`Layer`] simulates it. The engine is event-driven molecular dynamics with a
//! local time per bead (Lubachevsky): an event touches only the beads it involves. Events sit in
//! per-bead lists under a tournament (`calendar`) and are invalidated lazily through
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
//! | `engine` | the struct, its construction and the public API |
//! | `types` | bead modes, event kinds, per-bead kinematics, tolerances, the stall error |
//! | `event_loop` | advancing time: pop, check, dispatch; the stall guard |
//! | `kinematics` | positions and velocities between events, rolling, the cell grid's geometry |
//! | `sleep` | sleeping and waking; what a drive change does to both |
//! | `impact` | plate impacts (the law of [`crate::impact`]), chatter lock, take-off, the wall |
//! | `collide` | bead–bead collisions; jams, stacks and wedges |
//! | `spin`, `laws` | the beads' spins: Walton's contact law at impacts, rolling on the plate; the scene's laws |
//! | `predict` | event prediction: plate contact, take-off, rolling, wall, cells, pairs |
//! | `roots` | root searches for gaps that start at a contact |
//! | `kicks` | roughness kicks and the kick of a perturbation |
//! | `placement` | the initial positions |
//! | `diagnostics` | overlap, penetration and energy checks; the XYZ export |
//! | `campaign` | the stress campaign: scenes over the engine's ranges, checked for stalls, NaN, overlaps and energy gain |
//! | `calendar`, `cells`, `drive`, `scene` | event queue, cell lists, plate motion, scene file |

mod calendar;
pub mod campaign;
mod cells;
mod collide;
mod diagnostics;
mod drive;
mod engine;
mod event_loop;
mod impact;
mod kicks;
mod kinematics;
mod laws;
mod placement;
mod predict;
mod roots;
pub mod scene;
mod sleep;
mod spin;
mod types;

pub use engine::{EventCounts, Layer, QuenchReport};
pub use scene::{Scene, SceneError};
pub use types::{STALL_EVENTS_PER_BEAD_S, STALL_WINDOW_EVENTS, StallError};

// What the test modules (`use super::*`) reach besides the public API.
#[cfg(test)]
use {
    crate::G,
    crate::plate::{Harmonic, HarmonicPlate},
    drive::Drive,
    rand::{RngExt, SeedableRng},
    rand_pcg::Pcg64Mcg,
    types::{EventKind, Mode},
};

#[cfg(test)]
mod friction_tests;
#[cfg(test)]
mod stall_tests;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tilt_tests;
