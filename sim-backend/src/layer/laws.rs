//! The contact laws of a scene's surface pairs (its `[friction]` table): what the engine holds
//! and `layer::spin` applies.

use super::scene::Scene;
use crate::impact::Walton;

/// The contact laws of the three surface pairs (None: smooth).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct Laws {
    pub(super) bead: Option<Walton>,
    pub(super) plate: Option<Walton>,
    pub(super) wall: Option<Walton>,
}

impl Laws {
    pub(super) fn of(scene: &Scene) -> Self {
        match &scene.friction {
            None => Self::default(),
            Some(f) => {
                let (mu_w, beta_w) = f.wall();
                Self {
                    bead: Walton::rough(f.mu_bead, f.beta0_bead),
                    plate: Walton::rough(f.mu_plate, f.beta0_plate),
                    wall: Walton::rough(mu_w, beta_w),
                }
            }
        }
    }

    /// True if any surface is rough (spins can change).
    #[inline]
    pub(super) fn any(&self) -> bool {
        self.bead.is_some() || self.plate.is_some() || self.wall.is_some()
    }
}
