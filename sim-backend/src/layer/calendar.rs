//! The event calendar: one short event list per owner (a bead, or the roughness kicks), and a
//! tournament over the owners' earliest times (groups of eight owners under a 4-ary tree).
//!
//! A bead's predictions all carry its counter; when the counter moves on, every event the bead
//! owns is stale at once, so its list is dropped whole (on the next push, or when it reaches the
//! top) instead of each entry being popped from one global heap. The tournament holds one entry
//! per owner, so its size is the bead count, not the (several times larger, mostly stale) number
//! of predictions: on the paper scene the global binary heap it replaces spent 46 % of the run in
//! `pop`.

use super::types::{Event, EventKind};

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
    /// The owners' earliest times, and the earliest of all.
    tournament: Tournament,
}

impl Calendar {
    /// A calendar for `owners` owners (at most 2²⁹ partners, beads or cells).
    pub(super) fn new(owners: usize) -> Self {
        Self {
            lists: vec![List::default(); owners],
            heads: vec![Head::default(); owners],
            overflow: vec![Vec::new(); owners],
            tournament: Tournament::new(owners),
        }
    }

    /// Removes every event.
    pub(super) fn clear(&mut self) {
        for (h, o) in self.heads.iter_mut().zip(&mut self.overflow) {
            h.len = 0;
            o.clear();
        }
        self.tournament.clear();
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
        debug_assert!(ev.j <= PARTNER_MASK);
        let old = self.tournament.key(owner);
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
            partner_kind: (ev.j & PARTNER_MASK) | (u32::from(ev.kind as u8) << KIND_SHIFT),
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
            self.tournament.set(owner, key);
        }
    }

    /// The earliest event and its owner (None if the calendar is empty).
    #[inline]
    pub(super) fn peek(&self) -> Option<(usize, Event)> {
        let k = self.tournament.winner();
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
                kind: EventKind::from_bits((s.partner_kind >> KIND_SHIFT) as u8),
            },
        ))
    }

    /// Prefetches the current earliest event's calendar entries and returns its owner.
    #[inline]
    pub(super) fn prefetch_next(&self) -> Option<usize> {
        let k = self.tournament.winner();
        let head = self.heads.get(k)?;
        super::types::prefetch(head);
        super::types::prefetch(&self.lists[k]);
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
        if self.tournament.winner() == owner {
            self.tournament.set_winner(owner, best_t);
        } else {
            self.tournament.set(owner, best_t);
        }
    }

    /// Drops all of `owner`'s events (its counter moved on).
    #[inline]
    pub(super) fn drop_owner(&mut self, owner: usize) {
        if self.heads[owner].len as usize > INLINE {
            self.overflow[owner].clear();
        }
        self.heads[owner].len = 0;
        self.tournament.set(owner, NEVER);
    }

    /// Number of events held (diagnostic; O(owners)).
    #[cfg(test)]
    pub(super) fn len(&self) -> usize {
        self.heads.iter().map(|h| h.len as usize).sum()
    }
}

/// `W` entries (key, index) of one tournament level: the children of one node above (two
/// adjacent cache lines).
#[derive(Debug, Clone, Copy)]
#[repr(C, align(128))]
struct Group {
    key: [i64; W],
    index: [u32; W],
}

const W: usize = 8;
// `Group::min` is written out for eight entries.
const _: () = assert!(W == 8);

impl Group {
    const EMPTY: Group = Group {
        key: [NEVER; W],
        index: [0; W],
    };

    /// The earliest entry (the lowest slot among equal keys), without branches.
    #[inline]
    fn min(&self) -> (i64, u32) {
        let pick = |a: (i64, u32), b: (i64, u32)| if b.0 < a.0 { b } else { a };
        let e = |s: usize| (self.key[s], self.index[s]);
        let a = pick(pick(e(0), e(1)), pick(e(2), e(3)));
        let b = pick(pick(e(4), e(5)), pick(e(6), e(7)));
        pick(a, b)
    }
}

/// `a` before `b`: the earlier key, the lower owner among equal keys. Within a group the
/// indices rise with the slot (see `Tournament::clear`), so this is the order of `Group::min`.
#[inline]
fn before(a: (i64, u32), b: (i64, u32)) -> bool {
    a.0 < b.0 || (a.0 == b.0 && a.1 < b.1)
}

/// `Q` entries (key, index) of a level above the owners' groups: the minima of `Q` nodes below
/// (one cache line).
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Quad {
    key: [i64; Q],
    index: [u32; Q],
}

const Q: usize = 4;
// `Quad::min` is written out for four entries.
const _: () = assert!(Q == 4);

impl Quad {
    const EMPTY: Quad = Quad {
        key: [NEVER; Q],
        index: [0; Q],
    };

    /// The earliest entry (the lowest slot among equal keys), without branches.
    #[inline]
    fn min(&self) -> (i64, u32) {
        let pick = |a: (i64, u32), b: (i64, u32)| if b.0 < a.0 { b } else { a };
        let e = |s: usize| (self.key[s], self.index[s]);
        pick(pick(e(0), e(1)), pick(e(2), e(3)))
    }
}

/// Quad levels enough for 8·4¹⁵ owners (more than the 2²⁹ partners an event can name).
const MAX_DEPTH: usize = 15;

/// A tournament over owners' keys: the owners in groups of `W` (two adjacent cache lines each),
/// and above them a 4-ary tree of the groups' minima, one cache line a node, whose root's
/// minimum (the earliest owner of all) is kept apart.
///
/// A change of an owner's key rescans a node only when the entry that changed was the node's
/// minimum and does not come out earlier (an entry that comes out earlier than the minimum is
/// the new one; one that was not the minimum and comes out later leaves it as it is), and climbs
/// until a node's minimum comes out unchanged: a key that moves earlier (most pushes) costs one
/// comparison a level. A popped winner's next key is later, so it rescans its group (8 entries)
/// and one node of 4 at each level above (6 on the paper scene's 18,368 owners); the 8-ary tree
/// of groups this replaces rescanned 8 entries at each of its 5 levels, 1.6× the instructions
/// per pop, and a binary tree above the groups (11–12 levels) took 1.3×. (Over single owners
/// the 8-ary tree measured faster in time than 4-ary, 16-ary and binary trees, whose leaves are
/// scattered lines.)
#[derive(Debug, Clone)]
struct Tournament {
    groups: Vec<Group>,
    /// The levels above the groups, one after the other, the lowest first: the entry of node
    /// `n` of the level below (a group for the lowest) is slot `n % Q` of node `n / Q`.
    quads: Vec<Quad>,
    /// Where each quad level starts in `quads` (`depth` of them; the last has one node).
    base: [usize; MAX_DEPTH],
    depth: usize,
    /// The root's minimum: (key, owner) of the earliest owner.
    top: (i64, u32),
}

impl Tournament {
    fn new(owners: usize) -> Self {
        let mut base = [0; MAX_DEPTH];
        let (mut depth, mut total) = (0, 0);
        let mut n = owners.max(1).div_ceil(W);
        while n > 1 {
            assert!(depth < MAX_DEPTH, "calendar: too many owners ({owners})");
            n = n.div_ceil(Q);
            base[depth] = total;
            depth += 1;
            total += n;
        }
        let mut t = Self {
            groups: vec![Group::EMPTY; owners.max(1).div_ceil(W)],
            quads: vec![Quad::EMPTY; total],
            base,
            depth,
            top: (NEVER, 0),
        };
        t.clear();
        t
    }

    fn clear(&mut self) {
        // Every key +∞. An entry's index is the owner winning it: with every key +∞, the lowest
        // owner below it — for a slot past the last node below (a partial level), the first
        // owner it would cover, so that the indices rise with the slot in every node and the
        // lowest slot among equal keys is the lowest owner.
        let index = |owner: usize| u32::try_from(owner).unwrap_or(u32::MAX);
        for (g, group) in self.groups.iter_mut().enumerate() {
            group.key = [NEVER; W];
            group.index = std::array::from_fn(|s| index(W * g + s));
        }
        let mut span = W; // owners below one entry of this level
        for l in 0..self.depth {
            let end = if l + 1 < self.depth {
                self.base[l + 1]
            } else {
                self.quads.len()
            };
            for (q, quad) in self.quads[self.base[l]..end].iter_mut().enumerate() {
                quad.key = [NEVER; Q];
                quad.index = std::array::from_fn(|s| index((Q * q + s).saturating_mul(span)));
            }
            span = span.saturating_mul(Q);
        }
        self.top = (NEVER, 0);
    }

    /// Owner `k`'s key.
    #[inline]
    fn key(&self, k: usize) -> i64 {
        self.groups[k / W].key[k % W]
    }

    /// The owner with the earliest key (the lowest among equal keys).
    #[inline]
    fn winner(&self) -> usize {
        self.top.1 as usize
    }

    /// The minimum of node `n` of level `l` (0: the groups; l ≥ 1: quad level l − 1).
    #[inline]
    fn node_min(&self, l: usize, n: usize) -> (i64, u32) {
        if l == 0 {
            self.groups[n].min()
        } else {
            self.quads[self.base[l - 1] + n].min()
        }
    }

    /// Sets owner `k`'s key and replays the levels above it until a node's minimum is what the
    /// level above already holds.
    #[inline]
    fn set(&mut self, k: usize, key: i64) {
        let leaf = &mut self.groups[k / W].key[k % W];
        // The changed entry of node `n` of level `l`, before and after.
        let mut old = (*leaf, k as u32);
        let mut new = (key, k as u32);
        *leaf = key;
        let mut n = k / W;
        for l in 0..self.depth {
            let (up, s) = (self.base[l] + n / Q, n % Q);
            let held = (self.quads[up].key[s], self.quads[up].index[s]);
            let min = if before(new, held) {
                new
            } else if held == old {
                self.node_min(l, n)
            } else {
                return;
            };
            if min == held {
                return;
            }
            self.quads[up].key[s] = min.0;
            self.quads[up].index[s] = min.1;
            (old, new) = (held, min);
            n /= Q;
        }
        let held = self.top;
        if before(new, held) {
            self.top = new;
        } else if held == old {
            self.top = self.node_min(self.depth, n);
        }
    }

    /// [`Tournament::set`] for the winner `k` (its pop): every node on its path has it as its
    /// minimum, so each is rescanned, without the checks.
    #[inline]
    fn set_winner(&mut self, k: usize, key: i64) {
        debug_assert_eq!(self.winner(), k);
        let mut n = k / W;
        self.groups[n].key[k % W] = key;
        let mut m = self.groups[n].min();
        for l in 0..self.depth {
            let quad = &mut self.quads[self.base[l] + n / Q];
            quad.key[n % Q] = m.0;
            quad.index[n % Q] = m.1;
            m = quad.min();
            n /= Q;
        }
        self.top = m;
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
            kind: EventKind::from_bits((t.to_bits() >> 8) as u8),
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

    proptest! {
        /// The winner is the owner with the smallest key, the lowest owner among equal keys,
        /// for any owner count (full and partial groups, one to four levels).
        #[test]
        fn tournament_winner_is_the_lowest_smallest_key(
            owners in 1usize..300,
            sets in prop::collection::vec((0usize..300, 0i64..20), 1..400)
        ) {
            let mut t = Tournament::new(owners);
            let mut keys = vec![NEVER; owners];
            for (k, key) in sets {
                let k = k % owners;
                let key = if key == 0 { NEVER } else { key };
                t.set(k, key);
                keys[k] = key;
                let want = (0..owners).min_by_key(|&o| (keys[o], o)).unwrap();
                prop_assert_eq!(t.winner(), want);
                prop_assert_eq!(t.key(k), key);
            }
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
