//! The simulator's quench: snapshots (the first quenches at a frequency simulated in full on
//! fresh layers, shared between the rigs of one factory, later ones restoring them in turn) or a
//! pool (each quench a branch of one continuing gas); see the rig's module docs.

use super::layer::SimLayer;
use super::plant::SimPlant;
use super::{QuenchKey, SimRig};
use shaker_protocols::steps::Quench;

/// The index of a warm-up in the quench cache (no snapshot index reaches it).
const WARM_UP: u64 = u64::MAX;

impl<L: SimLayer, P: SimPlant> SimRig<L, P> {
    /// The quenched layer a quench leaves: the pool's next branch, a new snapshot or a restored
    /// one (see the module docs).
    pub(super) fn quenched_layer(&mut self, q: &Quench) -> L {
        if let Some(every_s) = self.cfg.pool_every_s {
            return self.pool_quench(q, every_s);
        }
        let have = self.snapshots.iter().filter(|(k, _)| k == q).count();
        let layer = if have < self.cfg.snapshots.max(1) {
            let l = self.simulate_quench(q);
            self.snapshots.push((*q, l.clone()));
            l
        } else {
            let mine: Vec<&L> = self
                .snapshots
                .iter()
                .filter(|(k, _)| k == q)
                .map(|(_, l)| l)
                .collect();
            self.stats.snapshot_restores += 1;
            mine[self.next_snapshot % mine.len()].clone()
        };
        self.next_snapshot += 1;
        layer
    }

    /// The pool's next quenched state: the rig's gas run on for `every_s`, a copy of it cooled.
    /// The gas is made at the first quench (or a quench with other settings) from the shared
    /// warm-up, reseeded with the rig's seed so that the rigs of a round part at once.
    fn pool_quench(&mut self, q: &Quench, every_s: f64) -> L {
        let mut gas = match self.pool_gas.take() {
            Some((k, gas)) if k == *q => gas,
            _ => {
                let mut gas = self.warm_up(q);
                gas.reseed(self.seed ^ 0x9001_5eed_0f9a_5e1f);
                gas
            }
        };
        gas.advance(every_s.max(0.0));
        let mut quenched = gas.clone();
        self.pool_gas = Some((*q, gas));
        self.cool(&mut quenched, q);
        self.stats.pool_branches += 1;
        quenched
    }

    /// The quench's gas after its full duration at Γ, from the layer of `warm_seed`, shared by
    /// the rigs of one factory (simulated by the first rig to ask).
    fn warm_up(&mut self, q: &Quench) -> L {
        let key: QuenchKey = (self.warm_seed, quench_bits(q), WARM_UP);
        let make = |rig: &mut Self| {
            let l = rig.shaken(rig.warm_seed, q);
            rig.stats.quenches_simulated += 1;
            l
        };
        self.shared(key, make)
    }

    /// A full quench simulated on a fresh layer (the snapshot maker), or its copy from the
    /// factory's cache if another rig already simulated the same one.
    pub(super) fn simulate_quench(&mut self, q: &Quench) -> L {
        let k = self.snapshots.iter().filter(|(k, _)| k == q).count() as u64;
        let key: QuenchKey = (self.seed, quench_bits(q), k);
        self.shared(key, |rig| rig.simulate_quench_fresh(q, k))
    }

    /// The layer of `key` from the factory's cache, made by `make` if no rig made it yet (a
    /// slot's lock is held while it is made, so a second rig waits for that copy).
    fn shared(&mut self, key: QuenchKey, make: impl FnOnce(&mut Self) -> L) -> L {
        let slot = self
            .quench_cache
            .as_ref()
            .and_then(|c| c.lock().ok().map(|mut m| m.entry(key).or_default().clone()));
        let Some(slot) = slot else {
            return make(self);
        };
        // A poisoned slot (a rig panicked while simulating) is simply not used.
        let Ok(mut held) = slot.lock() else {
            return make(self);
        };
        if let Some(l) = held.as_ref() {
            self.stats.quenches_shared += 1;
            return l.clone();
        }
        let l = make(self);
        *held = Some(l.clone());
        l
    }

    fn simulate_quench_fresh(&mut self, q: &Quench, k: u64) -> L {
        let mut l = self.shaken(self.seed.wrapping_add(1 + k), q);
        self.cool(&mut l, q);
        self.stats.quenches_simulated += 1;
        l
    }

    /// A fresh layer (of `layer_seed`) after the quench's shaking: its duration at its Γ.
    fn shaken(&self, layer_seed: u64, q: &Quench) -> L {
        let mut l = (self.make_layer)(layer_seed.wrapping_mul(0x9e37_79b9));
        l.set_drive(q.freq_hz, q.accel_g);
        l.advance(q.duration_s);
        l
    }

    /// The quench's end: drive off, free cooling until every bead sleeps (or the cap).
    fn cool(&self, l: &mut L, q: &Quench) {
        l.set_drive(q.freq_hz, 0.0);
        let t0 = l.time_s();
        let cap = self.cfg.max_cooling_s.min(q.settle_max_s.max(1.0));
        while l.moving_count() > 0 && l.time_s() - t0 < cap {
            l.advance(0.25);
        }
    }
}

/// A quench's settings as bits (its key in the cache).
fn quench_bits(q: &Quench) -> [u64; 4] {
    [q.freq_hz, q.accel_g, q.duration_s, q.settle_max_s].map(f64::to_bits)
}
