//! The x–y cell grid's membership lists, flat: a cell is 16 bytes holding its count and up to
//! three beads inline, so the 3×3 block a pair prediction reads is three short runs of memory
//! (a `Vec` per cell cost two dependent cache misses per cell on the paper scene: its header,
//! then its heap buffer). A cell of width ≥ d holds at most four beads resting on the plate and
//! about one on average at the scenes' coverage; the rare fourth and later beads (stacked ones)
//! go to a per-cell overflow list.

const INLINE: usize = 3;

#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(16))]
struct Cell {
    n: u32,
    inline: [u32; INLINE],
}

#[derive(Debug, Clone)]
pub(super) struct CellGrid {
    cells: Vec<Cell>,
    /// Beads past the inline ones, per cell (empty almost everywhere).
    overflow: Vec<Vec<u32>>,
}

impl CellGrid {
    pub(super) fn new(n_cells: usize) -> Self {
        Self {
            cells: vec![Cell::default(); n_cells],
            overflow: vec![Vec::new(); n_cells],
        }
    }

    #[cfg(test)]
    pub(super) fn clear(&mut self) {
        self.cells.fill(Cell::default());
        for o in &mut self.overflow {
            o.clear();
        }
    }

    /// The beads in cell `c`, as two runs (inline, overflow).
    #[inline]
    pub(super) fn beads(&self, c: usize) -> (&[u32], &[u32]) {
        let cell = &self.cells[c];
        let n = cell.n as usize;
        if n <= INLINE {
            (&cell.inline[..n], &[])
        } else {
            (&cell.inline[..], &self.overflow[c])
        }
    }

    /// Calls `f` with every bead of cells `c0..=c1` (one run of a row), cell by cell, each cell's
    /// beads in the order of [`CellGrid::beads`].
    #[inline(always)]
    pub(super) fn for_each_in(&self, c0: usize, c1: usize, mut f: impl FnMut(u32)) {
        for (k, cell) in self.cells[c0..=c1].iter().enumerate() {
            let n = cell.n as usize;
            if n <= INLINE {
                for &b in &cell.inline[..n] {
                    f(b);
                }
            } else {
                for &b in &cell.inline {
                    f(b);
                }
                for &b in &self.overflow[c0 + k] {
                    f(b);
                }
            }
        }
    }

    /// Prefetches the three rows of the 3×3 block around cell `c` (`row` cells a row).
    #[inline]
    pub(super) fn prefetch(&self, c: usize, row: usize) {
        for r in [c.wrapping_sub(row), c, c + row] {
            if let Some(cell) = self.cells.get(r) {
                super::types::prefetch(cell);
            }
        }
    }

    #[inline]
    pub(super) fn insert(&mut self, c: usize, bead: u32) {
        let cell = &mut self.cells[c];
        let n = cell.n as usize;
        if n < INLINE {
            cell.inline[n] = bead;
        } else {
            self.overflow[c].push(bead);
        }
        cell.n += 1;
    }

    /// Removes `bead` from cell `c` (no-op if it is not there); the cell's last bead takes its
    /// place.
    #[inline]
    pub(super) fn remove(&mut self, c: usize, bead: u32) {
        let cell = &mut self.cells[c];
        let n = cell.n as usize;
        let at = match cell.inline[..n.min(INLINE)].iter().position(|&b| b == bead) {
            Some(k) => k,
            None => match self.overflow[c].iter().position(|&b| b == bead) {
                Some(k) => INLINE + k,
                None => return,
            },
        };
        let last = if n > INLINE {
            self.overflow[c].pop().unwrap_or(bead)
        } else {
            cell.inline[n - 1]
        };
        if at < INLINE {
            cell.inline[at] = last;
        } else if at - INLINE < self.overflow[c].len() {
            self.overflow[c][at - INLINE] = last;
        }
        cell.n -= 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Inserts and removes against a plain `Vec` per cell: the same members, in any order.
        #[test]
        fn holds_the_same_beads_as_a_vec_per_cell(
            ops in prop::collection::vec((0usize..3, 0u32..12, any::<bool>()), 1..400)
        ) {
            let mut grid = CellGrid::new(3);
            let mut reference: Vec<Vec<u32>> = vec![Vec::new(); 3];
            for (c, bead, insert) in ops {
                let here = reference[c].contains(&bead);
                if insert && !here {
                    grid.insert(c, bead);
                    reference[c].push(bead);
                } else if !insert {
                    grid.remove(c, bead);
                    reference[c].retain(|&b| b != bead);
                }
                for (c, r) in reference.iter().enumerate() {
                    let (a, b) = grid.beads(c);
                    let mut got: Vec<u32> = a.iter().chain(b).copied().collect();
                    let mut want = r.clone();
                    got.sort_unstable();
                    want.sort_unstable();
                    prop_assert_eq!(got, want);
                }
            }
            grid.clear();
            prop_assert!((0..3).all(|c| grid.beads(c).0.is_empty() && grid.beads(c).1.is_empty()));
        }
    }
}
