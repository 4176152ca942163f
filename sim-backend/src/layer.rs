//! The bead layer: event-driven inelastic hard spheres on the vibrating plate, where resting beads sleep.
