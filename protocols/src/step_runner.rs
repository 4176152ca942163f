//! The step runner: runs a checked list of [`Step`]s against a [`Rig`] and applies the trial
//! outcome rules ([`OutcomeRule`]) to its observations. Observation stops as soon as the outcome
//! is decided, because trials are what a scan spends its time on.

use crate::rig::{Observation, Rig, RigError};
use crate::steps::{
    Executed, Observable, ObservationTrace, OutcomeRule, PerturbKick, Step, Verdict,
};

/// Appends `obs`, taken `elapsed_s` into the observation, to `trace` (fractions to 1e-6, the time
/// to 1 ms). Here, not in steps.rs: steps.rs names no rig type (rig.rs imports steps.rs).
fn record(trace: &mut ObservationTrace, elapsed_s: f64, obs: &Observation) {
    let micro = |x: f64| (x * 1e6).round() / 1e6;
    trace.elapsed_s.push((elapsed_s * 1e3).round() / 1e3);
    trace.moving_fraction.push(micro(obs.moving_fraction));
    if let Some(c) = obs.gas_cover_fraction {
        trace.gas_cover.push(micro(c));
    }
    trace.all_asleep.push(obs.all_asleep);
    if let Some(t) = obs.truth_observation() {
        trace.truth_moving_fraction.push(micro(t.moving_fraction));
    }
}

/// Runs `steps` (already checked) against `rig`.
///
/// The drive is left as the last step set it; callers end trials with [`Step::DriveOff`] or
/// a quench.
pub fn execute<R: Rig + ?Sized>(rig: &mut R, steps: &[Step]) -> Result<Executed, RigError> {
    execute_with(rig, steps, &mut |_, _| {})
}

/// [`execute`], calling `on_step(index, step)` (0-based) as each step starts.
pub fn execute_with<R: Rig + ?Sized>(
    rig: &mut R,
    steps: &[Step],
    on_step: &mut dyn FnMut(usize, &Step),
) -> Result<Executed, RigError> {
    let t_start = rig.time_s();
    let mut out = Executed::default();
    let mut freq_hz = rig.commanded_freq_hz();
    for (index, step) in steps.iter().enumerate() {
        on_step(index, step);
        match step {
            Step::Quench(q) => {
                rig.quench(q)?;
                freq_hz = q.freq_hz;
            }
            Step::SetAccel {
                freq_hz: f,
                accel_g,
                approach_rate_g_per_s,
            } => {
                rig.set_accel_from_below(*f, *accel_g, *approach_rate_g_per_s)?;
                freq_hz = *f;
            }
            Step::Ramp {
                to_g,
                rate_g_per_s,
                watch,
                observable,
            } => {
                out.ramp_watched |= watch.is_some();
                let crossing = rig.ramp(
                    freq_hz,
                    *to_g,
                    *rate_g_per_s,
                    watch.as_ref(),
                    observable.unwrap_or_default(),
                )?;
                if watch.is_some() {
                    out.ramp_crossing_g = crossing;
                }
            }
            Step::Wait { duration_s } => rig.advance(*duration_s)?,
            Step::Perturb {
                x_cm,
                y_cm,
                speed_m_per_s,
            } => rig.perturb(&PerturbKick {
                x_cm: *x_cm,
                y_cm: *y_cm,
                speed_m_per_s: *speed_m_per_s,
            })?,
            Step::Observe {
                observable,
                rule,
                sample_every_s,
            } => {
                let (verdict, trace) = observe(rig, *observable, rule, *sample_every_s)?;
                out.verdict = Some(verdict);
                out.trace = Some(trace);
            }
            Step::DriveOff => rig.drive_off()?,
        }
    }
    out.duration_s = rig.time_s() - t_start;
    Ok(out)
}

/// Watches the layer until `rule` decides. Early stops: a layer at ≥ `gas_fraction` is gas,
/// hence positive; after a perturbation a layer fully at rest is negative (the excitation
/// died); without one, only a layer that nothing can wake is negative early. When the
/// observation carries the ground truth beside the camera's reading, the truth is decided by
/// the same rule from the same samples and watching goes on (to the window's end at most)
/// until both have decided; the trial's verdict is the camera's.
fn observe<R: Rig + ?Sized>(
    rig: &mut R,
    what: Observable,
    rule: &OutcomeRule,
    sample_every_s: f64,
) -> Result<(Verdict, ObservationTrace), RigError> {
    let t0 = rig.time_s();
    let mut trace = ObservationTrace::default();
    let window_s = match *rule {
        OutcomeRule::GasPersists { persist_s, .. } => persist_s,
        OutcomeRule::SpontaneousMelt { window_s, .. } => window_s,
    };
    let mut decided: Option<Verdict> = None;
    let mut truth: Option<bool> = None;
    loop {
        let elapsed = rig.time_s() - t0;
        let step = sample_every_s.min(window_s - elapsed);
        if step > 1e-9 {
            rig.advance(step)?;
        }
        let obs = rig.observe(what)?;
        let elapsed = rig.time_s() - t0;
        record(&mut trace, elapsed, &obs);
        if decided.is_none()
            && let Some((positive, early)) = decide(rule, &obs, elapsed, window_s)
        {
            trace.decided_index = trace.len() - 1;
            decided = Some(Verdict {
                positive,
                early,
                decided_at_s: obs.t_s,
                moving_fraction: obs.moving_fraction,
                truth_positive: None,
            });
        }
        let true_obs = obs.truth_observation();
        if truth.is_none()
            && let Some(t) = &true_obs
        {
            truth = decide(rule, t, elapsed, window_s).map(|(p, _)| p);
        }
        if let Some(mut v) = decided
            && (truth.is_some() || true_obs.is_none() || elapsed >= window_s - 1e-9)
        {
            v.truth_positive = truth;
            return Ok((v, trace));
        }
    }
}

/// The outcome `rule` gives for one observation `elapsed_s` into a `window_s` window, if it
/// decides: (positive, early).
fn decide(
    rule: &OutcomeRule,
    obs: &Observation,
    elapsed_s: f64,
    window_s: f64,
) -> Option<(bool, bool)> {
    let early = elapsed_s < window_s - 1e-9;
    let gas_fraction = match *rule {
        OutcomeRule::GasPersists { gas_fraction, .. }
        | OutcomeRule::SpontaneousMelt { gas_fraction, .. } => gas_fraction,
    };
    // "Turned to gas" is read from the gas region's share of the plate where it is measured.
    if obs.gas_cover() >= gas_fraction {
        return Some((true, early));
    }
    // After a kick, a layer fully at rest means its excitation died: negative. Without
    // one, rest decides only if nothing can wake it (spontaneous kicks may come later).
    let dead = match rule {
        OutcomeRule::GasPersists { .. } => obs.all_asleep,
        OutcomeRule::SpontaneousMelt { .. } => obs.settled,
    };
    if dead {
        return Some((false, early));
    }
    // The calibrated early decision: a front this large has won (see `FrontWon`).
    let front_won = match *rule {
        OutcomeRule::GasPersists { front_won, .. }
        | OutcomeRule::SpontaneousMelt { front_won, .. } => front_won,
    };
    if early && front_won.is_some_and(|w| w.decides(obs.moving_fraction, elapsed_s, window_s)) {
        return Some((true, true));
    }
    if !early {
        // "A gaseous region still exists" is a fraction of the beads, as in the truth (a few
        // bouncing beads amid resting ones are not a gas, however large the closed region
        // drawn around them).
        let positive = match *rule {
            OutcomeRule::GasPersists {
                min_gas_fraction, ..
            } => obs.moving_fraction >= min_gas_fraction,
            OutcomeRule::SpontaneousMelt { .. } => false,
        };
        return Some((positive, false));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::synthetic::PsychometricRig;
    use crate::steps::{FrontWon, Limits, Quench};

    fn a_l_trial(accel_g: f64) -> Vec<Step> {
        vec![
            Step::Quench(Quench::paper(80.0)),
            Step::SetAccel {
                freq_hz: 80.0,
                accel_g,
                approach_rate_g_per_s: 0.5,
            },
            Step::Perturb {
                x_cm: 0.0,
                y_cm: 0.0,
                speed_m_per_s: 0.5,
            },
            Step::Observe {
                observable: Observable::GroundTruth,
                rule: OutcomeRule::paper_a_l(),
                sample_every_s: 0.5,
            },
            Step::DriveOff,
        ]
    }

    #[test]
    fn far_above_and_below_threshold_trials_decide_early() {
        let mut rig = PsychometricRig::paper_like(3);
        // 80 Hz: a_l = 0.88, a_c = 0.94. At 0.80 g nothing can melt: settled at once.
        let low = execute(&mut rig, &a_l_trial(0.80)).unwrap();
        let v = low.verdict.unwrap();
        assert!(!v.positive && v.early);
        // At 0.91 g the kick starts a gas that takes over within the melt delay.
        let high = execute(&mut rig, &a_l_trial(0.91)).unwrap();
        let v = high.verdict.unwrap();
        assert!(v.positive && v.early, "{v:?}");
        assert_eq!(rig.commanded_accel_g(), 0.0, "drive off at the end");
    }

    #[test]
    fn the_trace_holds_every_sample_up_to_the_deciding_one() {
        let mut rig = PsychometricRig::paper_like(3);
        let ex = execute(&mut rig, &a_l_trial(0.91)).unwrap();
        let (v, trace) = (ex.verdict.unwrap(), ex.trace.unwrap());
        // The truth decides: its verdict comes at the last sample, every 0.5 s from 0.5 s on.
        assert!(!trace.is_empty());
        assert_eq!(trace.decided_index, trace.len() - 1);
        for (i, t) in trace.elapsed_s.iter().enumerate() {
            assert!(
                (t - 0.5 * (i + 1) as f64).abs() < 1e-3,
                "sample {i} at {t} s"
            );
        }
        assert_eq!(trace.moving_fraction.len(), trace.len());
        assert_eq!(trace.all_asleep.len(), trace.len());
        let last = trace.moving_fraction[trace.decided_index];
        assert!((last - v.moving_fraction).abs() <= 1e-6, "{last} vs {v:?}");
        // No camera: no cover and no truth beside it.
        assert!(trace.gas_cover.is_empty() && trace.truth_moving_fraction.is_empty());
    }

    /// A layer whose kicked front grows as 1 % · e^(t/5 s) (capped at 1).
    struct GrowingFront {
        t_s: f64,
        kicked_at: Option<f64>,
    }
    impl Rig for GrowingFront {
        fn limits(&self) -> Limits {
            Limits::lab()
        }
        fn time_s(&self) -> f64 {
            self.t_s
        }
        fn commanded_accel_g(&self) -> f64 {
            0.9
        }
        fn commanded_freq_hz(&self) -> f64 {
            80.0
        }
        fn set_drive(&mut self, _f: f64, _a: f64) -> Result<(), RigError> {
            Ok(())
        }
        fn advance(&mut self, dt_s: f64) -> Result<(), RigError> {
            self.t_s += dt_s;
            Ok(())
        }
        fn perturb(&mut self, _k: &PerturbKick) -> Result<(), RigError> {
            self.kicked_at = Some(self.t_s);
            Ok(())
        }
        fn observe(&mut self, _w: Observable) -> Result<Observation, RigError> {
            let f = self
                .kicked_at
                .map_or(0.0, |k| (0.01 * ((self.t_s - k) / 5.0).exp()).min(1.0));
            Ok(Observation {
                t_s: self.t_s,
                moving_fraction: f,
                gas_area_cm2: None,
                all_asleep: f == 0.0,
                settled: false,
                gas_cover_fraction: None,
                truth: None,
            })
        }
        fn ramp_step_s(&self) -> f64 {
            0.5
        }
        fn quench(&mut self, _q: &Quench) -> Result<(), RigError> {
            Ok(())
        }
    }

    #[test]
    fn a_front_past_the_calibrated_size_decides_the_trial_early() {
        let observe = |front_won| {
            let mut rig = GrowingFront {
                t_s: 0.0,
                kicked_at: None,
            };
            let steps = [
                Step::Perturb {
                    x_cm: 0.0,
                    y_cm: 0.0,
                    speed_m_per_s: 0.5,
                },
                Step::Observe {
                    observable: Observable::GroundTruth,
                    rule: OutcomeRule::GasPersists {
                        persist_s: 60.0,
                        gas_fraction: 0.9,
                        min_gas_fraction: 0.05,
                        front_won,
                    },
                    sample_every_s: 0.5,
                },
            ];
            execute(&mut rig, &steps).unwrap().verdict.unwrap()
        };
        // Without the rule: decided at ≥ 90 % moving, t = 5 s · ln 90 = 22.5 s.
        let off = observe(None);
        assert!(
            off.positive && off.early && (off.decided_at_s - 22.5).abs() < 1e-9,
            "{off:?}"
        );
        // With it at 5 %: t = 5 s · ln 5 = 8.05 s, the next sample is 8.5 s.
        let won = FrontWon {
            moving_fraction: 0.05,
            growth_s: 0.0,
        };
        let on = observe(Some(won));
        assert!(
            on.positive && on.early && (on.decided_at_s - 8.5).abs() < 1e-9,
            "{on:?}"
        );
        // A front that passes the size too late (less than `growth_s` before the end) is
        // left to the standing rules.
        let late = observe(Some(FrontWon {
            growth_s: 55.0,
            ..won
        }));
        assert_eq!(late.decided_at_s, off.decided_at_s, "{late:?}");
        // The rule round-trips through the step's JSON.
        let text = serde_json::to_string(&OutcomeRule::GasPersists {
            persist_s: 60.0,
            gas_fraction: 0.9,
            min_gas_fraction: 0.05,
            front_won: Some(won),
        })
        .unwrap();
        assert!(text.contains("front_won"), "{text}");
        let back: OutcomeRule = serde_json::from_str(&text).unwrap();
        assert!(matches!(back, OutcomeRule::GasPersists { front_won: Some(w), .. } if w == won));
    }
}
