//! Renumbering: the engine's bead numbers follow the beads' cells along a Z-order curve, redone
//! as the gas mixes them, so that the neighbours an event reads (their kinematics, counters and
//! calendar lines) sit near each other in memory. Outside the layer a bead keeps its original
//! number (`Layer::new`'s order): every public method that takes or returns a bead index, and
//! every per-bead list it returns, speaks in those (see `bead_id`, `bead_slot`).

use super::engine::Layer;
use super::placement::z_order;

/// Layers with fewer beads are never renumbered: their state fits the L2 cache anyway (the
/// small scene's 2,015 beads are ~0.5 MB), and tests that set a bead's state by its engine
/// number keep it.
pub(super) const RENUMBER_MIN_BEADS: usize = 8192;
/// Events per bead between renumberings.
pub(super) const RENUMBER_EVENTS_PER_BEAD: u64 = 50;

/// `v` reordered so that element `k` is the old `v[order[k]]`.
fn permuted<T: Copy>(v: &[T], order: &[u32]) -> Vec<T> {
    order.iter().map(|&o| v[o as usize]).collect()
}

impl Layer {
    /// The event count at which the layer is renumbered next (never for small layers).
    pub(super) fn next_renumber_at(&self) -> u64 {
        if self.len() >= RENUMBER_MIN_BEADS {
            self.events + RENUMBER_EVENTS_PER_BEAD * self.len() as u64
        } else {
            u64::MAX
        }
    }

    /// Renumbers the beads along the Z-order of their cells (within a cell, in their current
    /// order). Nothing physical changes: every per-bead array, the cell lists, the calendar
    /// (owners and pair partners) and the original-number maps are permuted alike.
    pub(super) fn renumber(&mut self) {
        let n = self.len();
        let nc = self.n_cells;
        let mut order: Vec<u32> = (0..n as u32).collect();
        let key = |i: u32| {
            let c = self.cell_of[i as usize] as usize;
            z_order((c % nc) as u32, (c / nc) as u32)
        };
        order.sort_by_key(|&i| (key(i), i));
        let mut new_of = vec![0u32; n];
        for (k, &o) in order.iter().enumerate() {
            new_of[o as usize] = k as u32;
        }
        self.kin = permuted(&self.kin, &order);
        self.mode = permuted(&self.mode, &order);
        self.counter = permuted(&self.counter, &order);
        self.cell_of = permuted(&self.cell_of, &order);
        self.last_coll = permuted(&self.last_coll, &order);
        self.last_partner = order
            .iter()
            .map(|&o| match self.last_partner[o as usize] {
                u32::MAX => u32::MAX,
                p => new_of[p as usize],
            })
            .collect();
        self.chatter_exit = permuted(&self.chatter_exit, &order);
        self.roll_t = permuted(&self.roll_t, &order);
        self.search_from = permuted(&self.search_from, &order);
        self.spin = permuted(&self.spin, &order);
        self.bead_id = permuted(&self.bead_id, &order);
        for (k, &id) in self.bead_id.iter().enumerate() {
            self.bead_slot[id as usize] = k as u32;
        }
        self.cells.rename(&new_of);
        self.calendar.renumber(&order, &new_of);
        self.renumbered += 1;
    }
}
