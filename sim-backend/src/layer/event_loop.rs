//! The event loop: the next event is popped, checked against its beads' counters (stale ones
//! are dropped) and dispatched to its handler; the stall guard stops a sequence that no longer
//! advances the clock.

use std::sync::OnceLock;

use super::engine::Layer;
use super::types::{Event, EventKind, Mode, StallError, prefetch};

impl Layer {
    /// Advances the simulation by `dt_s` seconds of simulated time. If the engine stalls (see
    /// [`Layer::try_advance`]) the layer stops at the stall, the error is logged and kept
    /// ([`Layer::stall`]) and the call returns: it never spins forever.
    pub fn advance(&mut self, dt_s: f64) {
        if let Err(e) = self.try_advance(dt_s) {
            tracing::error!("{e}");
        }
    }

    /// Advances by `dt_s` seconds, or stops with [`StallError`] if the events stop advancing
    /// the clock: more than `max_events_per_bead_s` × beads events per simulated second over a
    /// window of `window_events` events (defaults [`STALL_WINDOW_EVENTS`],
    /// [`STALL_EVENTS_PER_BEAD_S`]; see [`Layer::set_stall_guard`]), which no physical
    /// sequence of this engine reaches (the worst seen, summed chatter at α → 1 and
    /// sustained contacts, stay below 2e5 per bead per second for the bead involved). The
    /// layer is left consistent at the stall time, with the error also kept in
    /// [`Layer::stall`].
    pub fn try_advance(&mut self, dt_s: f64) -> Result<(), StallError> {
        if dt_s.is_nan() || dt_s <= 0.0 {
            return Ok(());
        }
        self.positions_cache = OnceLock::new();
        let t_end = self.now + dt_s;
        let (window_events, per_bead_s) = self.stall_guard;
        let min_span_s = window_events as f64 / (per_bead_s * self.len().max(1) as f64);
        let (mut w_events, mut w_t) = (self.events, self.now);
        while let Some((owner, ev)) = self.calendar.peek() {
            if ev.t > t_end {
                break;
            }
            if owner < self.len() && self.counter[owner] != ev.ci {
                // The bead moved on since it predicted these: all its events are stale.
                self.stale_events += 1;
                self.calendar.drop_owner(owner);
                continue;
            }
            self.calendar.pop(owner);
            // The earliest event left is, nearly always, the next one (what this one predicts
            // lies further ahead): its owner's calendar line and kinematics are fetched while
            // this one is processed.
            if let Some(next) = self.calendar.prefetch_next()
                && next < self.kin.len()
            {
                prefetch(&self.kin[next]);
                prefetch(&self.counter[next]);
                self.cells
                    .prefetch(self.cell_of[next] as usize, self.n_cells);
            }
            self.process(ev);
            if self.events - w_events >= window_events {
                let span_s = ev.t - w_t;
                // A NaN or backward clock is a stall too.
                if span_s.is_nan() || span_s < min_span_s {
                    if ev.t.is_finite() && ev.t > self.now {
                        self.now = ev.t;
                    }
                    let events = self.events - w_events;
                    let sample = self.stall_sample(24);
                    let e = StallError {
                        t_s: self.now,
                        events,
                        span_s,
                        limit_per_bead_s: per_bead_s,
                        sample,
                    };
                    tracing::error!(sample = ?e.sample, "bead layer stall: the next events");
                    self.stall = Some(e.clone());
                    return Err(e);
                }
                (w_events, w_t) = (self.events, ev.t);
            }
        }
        self.now = t_end;
        Ok(())
    }

    /// Processes (and describes) the next `n` events: called once the engine has stalled, to
    /// say which beads and contacts the stuck sequence involves.
    pub(super) fn stall_sample(&mut self, n: usize) -> Vec<String> {
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            let Some((owner, ev)) = self.calendar.peek() else {
                break;
            };
            self.calendar.pop(owner);
            let (i, j) = (ev.i as usize, ev.j as usize);
            let mode = |k: usize| self.mode.get(k).map_or("none", |m| m.name());
            let (zi, vi) = if i < self.len() {
                (self.kin[i].pos, self.kin[i].vel)
            } else {
                ([f64::NAN; 3], [f64::NAN; 3])
            };
            if ev.t.is_finite() && ev.t > self.now {
                // The layer stays consistent at `now` = the last event processed.
                self.now = ev.t;
            }
            out.push(format!(
                "t={:.15} kind={} i={} (mode {}, pos {:?}, vel {:?}) j={} (mode {})",
                ev.t,
                ev.kind.name(),
                ev.i,
                mode(i),
                zi,
                vi,
                ev.j,
                if ev.kind == EventKind::Pair {
                    mode(j)
                } else {
                    "none"
                }
            ));
            self.process(ev);
        }
        out
    }

    /// The last stall of [`Layer::try_advance`] (None if the engine never stalled).
    pub fn stall(&self) -> Option<&StallError> {
        self.stall.as_ref()
    }

    /// Sets the stall guard of [`Layer::try_advance`]: a stall is more than
    /// `max_events_per_bead_s` × beads events per simulated second over `window_events` events.
    pub fn set_stall_guard(&mut self, window_events: u64, max_events_per_bead_s: f64) {
        self.stall_guard = (window_events.max(1), max_events_per_bead_s);
    }

    pub(super) fn process(&mut self, ev: Event) {
        if ev.kind == EventKind::Kick {
            if ev.ci == self.kick_gen {
                self.events += 1;
                self.kind_events[EventKind::Kick as usize] += 1;
                self.roughness_kick(ev.t);
            } else {
                self.stale_events += 1;
            }
            return;
        }
        let i = ev.i as usize;
        if self.counter[i] != ev.ci
            || (ev.kind == EventKind::Pair && self.counter[ev.j as usize] != ev.cj)
        {
            self.stale_events += 1;
            return;
        }
        self.kind_events[ev.kind as usize] += 1;
        if ev.kind == EventKind::PlateCheck {
            // The trajectory is unchanged and its other predictions already reach the latest
            // possible contact (see `predict`): only the exact contact is added, under the same
            // counter, and the horizon tightened to it.
            let (tp, exact, latest) = self.next_plate_contact(i, ev.t);
            self.kin[i].horizon = latest;
            self.push(
                tp,
                i,
                i,
                if exact {
                    EventKind::Plate
                } else {
                    EventKind::PlateCheck
                },
            );
            return;
        }
        self.events += 1;
        let t = ev.t;
        if self.scene.engine.sync_all_every_event {
            // Brute-force baseline: every bead is brought to the current time at every event.
            for k in 0..self.len() {
                if self.mode[k] != Mode::Asleep {
                    self.sync(k, t);
                }
            }
        }
        match ev.kind {
            EventKind::Plate => self.plate_impact(i, t),
            EventKind::Takeoff => self.takeoff(i, t),
            EventKind::Wall => self.wall(i, t),
            EventKind::Cell => self.cross_cell(i, t, ev.j as usize),
            EventKind::Pair => self.collide(i, ev.j as usize, t),
            EventKind::Roll => self.roll_update(i, t),
            EventKind::Kick | EventKind::PlateCheck => unreachable!("handled above"),
        }
    }

    pub(super) fn bump_and_predict(&mut self, i: usize, t: f64) {
        self.bump_and_predict_but(i, t, usize::MAX);
    }

    /// [`Layer::bump_and_predict`] without the pair with bead `skip` (`usize::MAX`: none).
    fn bump_and_predict_but(&mut self, i: usize, t: f64, skip: usize) {
        self.counter[i] = self.counter[i].wrapping_add(1);
        if self.can_sleep(i) {
            self.fall_asleep(i, t, skip);
        } else {
            self.predict_but(i, t, skip);
        }
    }

    /// [`Layer::bump_and_predict`] of both beads of a collision, `i` then `j`. Bead i does not
    /// predict the pair itself: that event would carry j's counter from before j's bump that
    /// follows, so it would be stale before it could come due; j predicts the pair with both
    /// new counters.
    pub(super) fn bump_and_predict_pair(&mut self, i: usize, j: usize, t: f64) {
        self.bump_and_predict_but(i, t, j);
        self.bump_and_predict(j, t);
    }
}
