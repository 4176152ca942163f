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

#[derive(Debug, Clone)]
pub(super) struct Calendar {
    /// Events of each owner, unordered (a few to a few tens).
    lists: Vec<Vec<Event>>,
    /// The owner counter (`Event::ci`) the events in `lists[k]` were predicted with.
    generation: Vec<u32>,
    /// Earliest time in `lists[k]` (+∞ if empty), one entry per tree leaf.
    min_t: Vec<f64>,
    /// Index of that event in `lists[k]`.
    min_at: Vec<u32>,
    /// Tournament tree: node `m` holds the leaf (owner) with the earliest time below it; node
    /// `leaves + k` is leaf `k`; the root is node 1.
    tree: Vec<u32>,
    leaves: usize,
}

impl Calendar {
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
            lists: vec![Vec::new(); owners],
            generation: vec![0; owners],
            min_t: vec![f64::INFINITY; leaves],
            min_at: vec![0; leaves],
            tree,
            leaves,
        }
    }

    /// Removes every event.
    pub(super) fn clear(&mut self) {
        for l in &mut self.lists {
            l.clear();
        }
        self.min_t.fill(f64::INFINITY);
        for m in (1..self.leaves).rev() {
            self.tree[m] = self.tree[2 * m];
        }
    }

    /// Adds an event owned by `owner`; `ev.ci` is the owner's current counter. Events of an
    /// older counter still in the list are dropped first (all stale).
    #[inline]
    pub(super) fn push(&mut self, owner: usize, ev: Event) {
        let list = &mut self.lists[owner];
        let old = self.min_t[owner];
        if self.generation[owner] != ev.ci {
            self.generation[owner] = ev.ci;
            list.clear();
        }
        list.push(ev);
        if list.len() == 1 || ev.t.total_cmp(&old).is_lt() {
            self.min_t[owner] = ev.t;
            self.min_at[owner] = (list.len() - 1) as u32;
            self.update(owner, old);
        }
    }

    /// The earliest event and its owner (None if the calendar is empty).
    #[inline]
    pub(super) fn peek(&self) -> Option<(usize, Event)> {
        let k = self.tree[1] as usize;
        let list = self.lists.get(k)?;
        list.get(self.min_at[k] as usize).map(|ev| (k, *ev))
    }

    /// Removes `owner`'s earliest event.
    #[inline]
    pub(super) fn pop(&mut self, owner: usize) {
        let list = &mut self.lists[owner];
        if list.is_empty() {
            return;
        }
        list.swap_remove(self.min_at[owner] as usize);
        let (mut best_t, mut best_at) = (f64::INFINITY, 0u32);
        for (a, ev) in list.iter().enumerate() {
            if ev.t.total_cmp(&best_t).is_lt() || a == 0 {
                (best_t, best_at) = (ev.t, a as u32);
            }
        }
        let old = self.min_t[owner];
        self.min_t[owner] = best_t;
        self.min_at[owner] = best_at;
        self.update(owner, old);
    }

    /// Drops all of `owner`'s events (its counter moved on).
    #[inline]
    pub(super) fn drop_owner(&mut self, owner: usize) {
        self.lists[owner].clear();
        let old = self.min_t[owner];
        self.min_t[owner] = f64::INFINITY;
        self.update(owner, old);
    }

    /// Number of events held (diagnostic; O(owners)).
    #[cfg(test)]
    pub(super) fn len(&self) -> usize {
        self.lists.iter().map(Vec::len).sum()
    }

    /// Restores the tournament after leaf `k`'s time changed from `old`. An earlier time climbs
    /// until a node's winner is earlier still; a later one replays only the nodes `k` was
    /// winning (above them the winners are not `k`, and nothing below got earlier).
    #[inline]
    fn update(&mut self, k: usize, old: f64) {
        let key = self.min_t[k];
        let mut m = (self.leaves + k) >> 1;
        if key.total_cmp(&old).is_le() {
            while m >= 1 {
                let w = self.tree[m] as usize;
                if w != k {
                    if self.min_t[w].total_cmp(&key).is_le() {
                        return;
                    }
                    self.tree[m] = k as u32;
                }
                m >>= 1;
            }
        } else {
            while m >= 1 && self.tree[m] as usize == k {
                let (a, b) = (self.tree[2 * m], self.tree[2 * m + 1]);
                self.tree[m] = if self.min_t[a as usize]
                    .total_cmp(&self.min_t[b as usize])
                    .is_le()
                {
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

    fn ev(t: f64, i: u32, ci: u32) -> Event {
        Event {
            t,
            i,
            j: 0,
            ci,
            cj: 0,
            kind: 0,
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
