//! The event calendar: one short event list per owner (a bead, or the roughness kicks), and a
//! tournament tree over the owners' earliest times.
//!
//! A bead's predictions all carry its counter; when the counter moves on, every event the bead
//! owns is stale at once, so its list is dropped whole (on the next push, or when it reaches the
//! top) instead of each entry being popped from one global heap. The tree holds one leaf per
//! owner, so its size is the bead count, not the (several times larger, mostly stale) number of
//! predictions: on the paper scene the global binary heap it replaces spent 46 % of the run in
//! `pop` (docs/benchmarks.md, session 5).

use super::Event;

/// Events kept in the owner's own cache line; the rare further ones (≈1 % of the beads hold
/// five or more in the paper-scene gas, where the mean is two) go to an overflow list.
const INLINE: usize = 4;
/// `Event::kind` is stored in the top bits of the partner word.
const KIND_SHIFT: u32 = 29;
const PARTNER_MASK: u32 = (1 << KIND_SHIFT) - 1;

/// The key of an empty leaf (+∞).
const NEVER: i64 = order_key(f64::INFINITY);

/// A time as an integer with the order of `f64::total_cmp` (the same transform).
#[inline]
const fn order_key(t: f64) -> i64 {
    let b = t.to_bits() as i64;
    b ^ (((b >> 63) as u64) >> 1) as i64
}

/// An event as its owner stores it: the owner and its counter are implied.
#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    t: f64,
    /// Partner (bead or cell) in the low 29 bits, kind in the top 3.
    partner_kind: u32,
    cj: u32,
}

#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(64))]
struct List {
    slot: [Slot; INLINE],
}

#[derive(Debug, Clone, Copy, Default)]
struct Head {
    /// The owner counter (`Event::ci`) its events were predicted with.
    generation: u32,
    len: u32,
    /// Index of the earliest event.
    min_at: u32,
}

#[derive(Debug, Clone)]
pub(super) struct Calendar {
    lists: Vec<List>,
    heads: Vec<Head>,
    /// Events past the inline ones, per owner (empty almost everywhere).
    overflow: Vec<Vec<Slot>>,
    /// Earliest time of each owner's events (+∞ if none) as an [`order_key`], one entry per tree
    /// leaf: integer compares let the tournament select without branches.
    min_t: Vec<i64>,
    /// Tournament tree: node `m` holds the leaf (owner) with the earliest time below it; node
    /// `leaves + k` is leaf `k`; the root is node 1.
    tree: Vec<u32>,
    leaves: usize,
}

impl Calendar {
    /// A calendar for `owners` owners (at most 2²⁹ partners, beads or cells).
    pub(super) fn new(owners: usize) -> Self {
        let leaves = owners.max(1).next_power_of_two();
        let mut tree = vec![0u32; 2 * leaves];
        for k in 0..leaves {
            tree[leaves + k] = k as u32;
        }
        for m in (1..leaves).rev() {
            tree[m] = tree[2 * m];
        }
        Self {
            lists: vec![List::default(); owners],
            heads: vec![Head::default(); owners],
            overflow: vec![Vec::new(); owners],
            min_t: vec![NEVER; leaves],
            tree,
            leaves,
        }
    }

    /// Removes every event.
    pub(super) fn clear(&mut self) {
        for (h, o) in self.heads.iter_mut().zip(&mut self.overflow) {
            h.len = 0;
            o.clear();
        }
        self.min_t.fill(NEVER);
        for m in (1..self.leaves).rev() {
            self.tree[m] = self.tree[2 * m];
        }
    }

    #[inline]
    fn slot(&self, owner: usize, at: usize) -> &Slot {
        if at < INLINE {
            &self.lists[owner].slot[at]
        } else {
            &self.overflow[owner][at - INLINE]
        }
    }

    /// Adds an event owned by `owner`; `ev.ci` is the owner's current counter. Events of an
    /// older counter still held are dropped first (all stale).
    #[inline]
    pub(super) fn push(&mut self, owner: usize, ev: Event) {
        debug_assert!(ev.j <= PARTNER_MASK && ev.kind < 8);
        let old = self.min_t[owner];
        let head = &mut self.heads[owner];
        if head.generation != ev.ci {
            head.generation = ev.ci;
            if head.len as usize > INLINE {
                self.overflow[owner].clear();
            }
            head.len = 0;
        }
        let at = head.len as usize;
        let slot = Slot {
            t: ev.t,
            partner_kind: (ev.j & PARTNER_MASK) | (u32::from(ev.kind) << KIND_SHIFT),
            cj: ev.cj,
        };
        if at < INLINE {
            self.lists[owner].slot[at] = slot;
        } else {
            self.overflow[owner].push(slot);
        }
        head.len += 1;
        let key = order_key(ev.t);
        if at == 0 || key < old {
            head.min_at = at as u32;
            self.min_t[owner] = key;
            self.update(owner, old);
        }
    }

    /// The earliest event and its owner (None if the calendar is empty).
    #[inline]
    pub(super) fn peek(&self) -> Option<(usize, Event)> {
        let k = self.tree[1] as usize;
        let head = self.heads.get(k)?;
        if head.len == 0 {
            return None;
        }
        let s = self.slot(k, head.min_at as usize);
        Some((
            k,
            Event {
                t: s.t,
                i: k as u32,
                j: s.partner_kind & PARTNER_MASK,
                ci: head.generation,
                cj: s.cj,
                kind: (s.partner_kind >> KIND_SHIFT) as u8,
            },
        ))
    }

    /// Prefetches the current earliest event's calendar entries and returns its owner.
    #[inline]
    pub(super) fn prefetch_next(&self) -> Option<usize> {
        let k = self.tree[1] as usize;
        let head = self.heads.get(k)?;
        super::prefetch(head);
        super::prefetch(&self.lists[k]);
        Some(k)
    }

    /// Removes `owner`'s earliest event.
    #[inline]
    pub(super) fn pop(&mut self, owner: usize) {
        let head = self.heads[owner];
        let n = head.len as usize;
        if n == 0 {
            return;
        }
        // The last event takes the removed one's place.
        let last = *self.slot(owner, n - 1);
        let at = head.min_at as usize;
        if at < INLINE {
            self.lists[owner].slot[at] = last;
        } else {
            self.overflow[owner][at - INLINE] = last;
        }
        if n > INLINE {
            self.overflow[owner].pop();
        }
        let n = n - 1;
        let (mut best_t, mut best_at) = (NEVER, 0usize);
        for a in 0..n {
            let t = order_key(self.slot(owner, a).t);
            if a == 0 || t < best_t {
                (best_t, best_at) = (t, a);
            }
        }
        let h = &mut self.heads[owner];
        h.len = n as u32;
        h.min_at = best_at as u32;
        let old = self.min_t[owner];
        self.min_t[owner] = best_t;
        self.update(owner, old);
    }

    /// Drops all of `owner`'s events (its counter moved on).
    #[inline]
    pub(super) fn drop_owner(&mut self, owner: usize) {
        if self.heads[owner].len as usize > INLINE {
            self.overflow[owner].clear();
        }
        self.heads[owner].len = 0;
        let old = self.min_t[owner];
        self.min_t[owner] = NEVER;
        self.update(owner, old);
    }

    /// Number of events held (diagnostic; O(owners)).
    #[cfg(test)]
    pub(super) fn len(&self) -> usize {
        self.heads.iter().map(|h| h.len as usize).sum()
    }

    /// Restores the tournament after leaf `k`'s time changed from `old`. An earlier time climbs
    /// until a node's winner is earlier still; a later one replays only the nodes `k` was
    /// winning (above them the winners are not `k`, and nothing below got earlier).
    #[inline]
    fn update(&mut self, k: usize, old: i64) {
        let key = self.min_t[k];
        let mut m = (self.leaves + k) >> 1;
        if key <= old {
            while m >= 1 {
                let w = self.tree[m] as usize;
                if w != k {
                    if self.min_t[w] <= key {
                        return;
                    }
                    self.tree[m] = k as u32;
                }
                m >>= 1;
            }
        } else {
            while m >= 1 && self.tree[m] as usize == k {
                let (a, b) = (self.tree[2 * m], self.tree[2 * m + 1]);
                self.tree[m] = if self.min_t[a as usize] <= self.min_t[b as usize] {
                    a
                } else {
                    b
                };
                m >>= 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// An event whose partner, partner counter and kind are derived from its time, so that a
    /// popped event can be checked field by field.
    fn ev(t: f64, i: u32, ci: u32) -> Event {
        Event {
            t,
            i,
            j: (t.to_bits() >> 20) as u32 & PARTNER_MASK,
            ci,
            cj: t.to_bits() as u32,
            kind: (t.to_bits() >> 8) as u8 & 7,
        }
    }

    proptest! {
        /// Against a plain sorted reference: pops come out in time order, a push with a newer
        /// counter drops the owner's older events, and a dropped owner's events never come out.
        #[test]
        fn pops_in_time_order_and_drops_older_generations(
            ops in prop::collection::vec((0usize..7, 0.0f64..100.0, 0u8..10), 1..300)
        ) {
            let owners = 7;
            let mut cal = Calendar::new(owners);
            let mut reference: Vec<Vec<(f64, u32)>> = vec![Vec::new(); owners];
            let mut gens = vec![0u32; owners];
            for (owner, t, op) in ops {
                match op {
                    // Bump the counter (the next push drops the list).
                    0 => gens[owner] += 1,
                    1 => {
                        cal.drop_owner(owner);
                        reference[owner].clear();
                    }
                    2 => {
                        if let Some((k, e)) = cal.peek() {
                            let earliest = reference
                                .iter()
                                .flatten()
                                .map(|x| x.0)
                                .fold(f64::INFINITY, f64::min);
                            prop_assert_eq!(e.t, earliest);
                            let pushed_gen = reference[k].iter().find(|x| x.0 == e.t).unwrap().1;
                            let want = ev(e.t, k as u32, pushed_gen);
                            prop_assert_eq!(
                                (e.i, e.j, e.ci, e.cj, e.kind),
                                (want.i, want.j, want.ci, want.cj, want.kind)
                            );
                            cal.pop(k);
                            let r = &mut reference[k];
                            let at = r.iter().position(|x| x.0 == e.t).unwrap();
                            r.remove(at);
                        } else {
                            prop_assert!(reference.iter().all(Vec::is_empty));
                        }
                    }
                    _ => {
                        let r = &mut reference[owner];
                        if r.first().is_some_and(|x| x.1 != gens[owner]) {
                            r.clear();
                        }
                        r.push((t, gens[owner]));
                        cal.push(owner, ev(t, owner as u32, gens[owner]));
                    }
                }
                prop_assert_eq!(cal.len(), reference.iter().map(Vec::len).sum::<usize>());
            }
            // Drain: strictly in time order.
            let mut last = f64::NEG_INFINITY;
            while let Some((k, e)) = cal.peek() {
                prop_assert!(e.t >= last);
                last = e.t;
                cal.pop(k);
            }
            prop_assert_eq!(cal.len(), 0);
        }
    }

    #[test]
    fn clear_empties_every_owner() {
        let mut cal = Calendar::new(3);
        cal.push(0, ev(1.0, 0, 0));
        cal.push(2, ev(0.5, 2, 0));
        assert_eq!(cal.peek().map(|(k, e)| (k, e.t)), Some((2, 0.5)));
        cal.clear();
        assert!(cal.peek().is_none());
        assert_eq!(cal.len(), 0);
    }
}
