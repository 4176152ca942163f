//! The rig a protocol runs against: set Γ (from below, through the loop), ramp, quench,
//! perturb, advance time, observe the moving fraction or gas area.
//!
//! [`Rig`] is what a protocol needs and no more: the daemon implements it on real instruments
//! or on the simulator (`shaker_daemon::rig`). The ramp, the approach from below and the quench
//! have default implementations in terms of [`Rig::set_drive`] and [`Rig::advance`]; a rig may
//! override them (the simulator replaces the quench by a copy of a quenched snapshot).
//! [`synthetic::PsychometricRig`] is a cheap stand-in with known thresholds, for testing
//! searches, scans and the daemon's queue without the bead layer.

use shaker_drivers::ErrorKind;

use crate::steps::{LimitError, Limits, Observable, PerturbKick, Quench, RampWatch};

/// Longest wait for the loop to hold Γ at the end of an approach from below, s (rig time): the
/// instruments' loop gets there in ~2 s, the simulator's in a few 50 ms windows.
pub const AT_TARGET_MAX_S: f64 = 10.0;

/// Why a rig refused or failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigError {
    #[error("limit: {0}")]
    Limit(#[from] LimitError),
    #[error("{what} is not available on this rig")]
    Unsupported { what: &'static str },
    #[error("interlock: {0}")]
    Interlock(String),
    #[error("instrument ({kind}): {message}")]
    Instrument { kind: ErrorKind, message: String },
    #[error("simulation: {0}")]
    Simulation(String),
    #[error("aborted: {0}")]
    Aborted(String),
}

/// One look at the layer.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Observation {
    /// Rig time, s.
    pub t_s: f64,
    /// Fraction of beads moving (ground truth) or of the plate area that is gas (camera).
    pub moving_fraction: f64,
    /// Area of the gaseous region, if the rig measures it.
    pub gas_area_cm2: Option<f64>,
    /// Every bead is at rest: an excitation started by a perturbation has died out. (The
    /// simulator knows this exactly; a camera-based rig reports a zero moving fraction.)
    pub all_asleep: bool,
    /// At rest and nothing can start it moving without a kick from outside (no spontaneous
    /// perturbations at this drive). A physical rig never knows this and says `false`.
    pub settled: bool,
    /// Fraction of the plate the gaseous region covers (camera rigs): whether the layer "has
    /// turned to gas" is read from this, whether "some beads still move" from
    /// `moving_fraction`. `None`: the rig has one measure only ([`Self::gas_cover`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gas_cover_fraction: Option<f64>,
    /// The simulator's ground truth at the same moment, when a simulated rig films the layer:
    /// recorded beside the camera's decision, never used for it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<TrueState>,
}

impl Observation {
    /// How much of the layer is gas: the gas region's share of the plate if measured, else the
    /// moving fraction. The "turned to gas" (≥ 90 %) tests read this.
    pub fn gas_cover(&self) -> f64 {
        self.gas_cover_fraction.unwrap_or(self.moving_fraction)
    }

    /// The ground-truth reading as an observation of its own (`None` without one).
    pub fn truth_observation(&self) -> Option<Observation> {
        self.truth.map(|t| Observation {
            t_s: self.t_s,
            moving_fraction: t.moving_fraction,
            gas_area_cm2: None,
            all_asleep: t.all_asleep,
            settled: t.settled,
            gas_cover_fraction: None,
            truth: None,
        })
    }
}

/// The simulator's own knowledge of the layer at one moment (its awake flags).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrueState {
    /// Awake beads over all beads.
    pub moving_fraction: f64,
    pub all_asleep: bool,
    pub settled: bool,
}

/// One look at the crystalline phase (`crate::crystal`), as protocols and scripts see it.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct CrystalObservation {
    /// Rig time, s.
    pub t_s: f64,
    /// Fraction of the beads (or of the centres found) in crystalline regions.
    pub crystal_fraction: f64,
    pub regions: usize,
    pub area_cm2: f64,
    pub largest_region_beads: usize,
    /// Mean |ψ6| of the beads at rest with enough neighbours.
    pub mean_abs_psi6: f64,
    /// Fraction of the beads at rest.
    pub at_rest_fraction: f64,
}

/// What a protocol needs from a rig. All times are rig time (virtual on the simulator).
pub trait Rig {
    /// The shaker's limits (Γ, frequency range, ramp rate, perturber).
    fn limits(&self) -> Limits;
    /// Current rig time, s.
    fn time_s(&self) -> f64;
    /// The Γ currently commanded (0 = off).
    fn commanded_accel_g(&self) -> f64;
    /// The frequency currently commanded.
    fn commanded_freq_hz(&self) -> f64;
    /// Sets the loop's target now (0 g = off). Callers ramp; this does not.
    fn set_drive(&mut self, freq_hz: f64, accel_g: f64) -> Result<(), RigError>;
    /// Lets `dt_s` of rig time pass at the current drive.
    fn advance(&mut self, dt_s: f64) -> Result<(), RigError>;
    /// Kicks the bead(s) nearest a point.
    fn perturb(&mut self, kick: &PerturbKick) -> Result<(), RigError>;
    /// Looks at the layer.
    fn observe(&mut self, what: Observable) -> Result<Observation, RigError>;

    /// Looks at the crystalline phase (ψ6 regions of beads at rest, `crate::crystal`): from
    /// the bead centres (ground truth) or from two camera frames (phase detector). Takes one
    /// frame interval of rig time, since "at rest" needs two looks.
    fn observe_crystal(&mut self, _what: Observable) -> Result<CrystalObservation, RigError> {
        Err(RigError::Unsupported {
            what: "crystal detection",
        })
    }

    /// Time between target updates on ramps, s.
    fn ramp_step_s(&self) -> f64 {
        0.1
    }

    /// Drive to 0 at once.
    fn drive_off(&mut self) -> Result<(), RigError> {
        let f = self.commanded_freq_hz();
        self.set_drive(f, 0.0)
    }

    /// Vibrates at `q.accel_g` for `q.duration_s`, switches off abruptly and waits (at most
    /// `q.settle_max_s`) for the layer to come to rest.
    fn quench(&mut self, q: &Quench) -> Result<(), RigError> {
        self.set_drive(q.freq_hz, q.accel_g)?;
        self.advance(q.duration_s)?;
        self.drive_off()?;
        let t0 = self.time_s();
        while self.time_s() - t0 < q.settle_max_s {
            self.advance(0.5_f64.min(q.settle_max_s - (self.time_s() - t0)))?;
            if self.observe(Observable::GroundTruth)?.all_asleep {
                break;
            }
        }
        Ok(())
    }

    /// Brings Γ to `accel_g` from below: from the current Γ if it is lower (at the same
    /// frequency), else from 0, ramping at `rate_g_per_s`, and returns once the plate is at Γ
    /// ([`Rig::hold_until_at_target`], at most [`AT_TARGET_MAX_S`] after the ramp). What comes
    /// next — a trial's observation window, the wait before a perturbation — then starts with
    /// the plate at Γ on every rig, however long its loop takes to get there (one lock-in
    /// reading per ~0.13 s on the instruments, one 50 ms window on the simulator).
    fn set_accel_from_below(
        &mut self,
        freq_hz: f64,
        accel_g: f64,
        rate_g_per_s: f64,
    ) -> Result<(), RigError> {
        let same_freq = (self.commanded_freq_hz() - freq_hz).abs() < 1e-9;
        if !same_freq || self.commanded_accel_g() > accel_g {
            self.set_drive(freq_hz, 0.0)?;
        }
        self.ramp(
            freq_hz,
            accel_g,
            rate_g_per_s,
            None,
            Observable::GroundTruth,
        )?;
        self.hold_until_at_target(AT_TARGET_MAX_S)
    }

    /// Holds the drive until the feedback loop holds Γ at the commanded target — its setpoint
    /// there and the measured amplitude inside its settle band (`settle_band_pct`, the loop's
    /// `Holding` state) — for at most `max_s` of rig time; a loop that does not get there in
    /// that time is a fault (drive off, the error says how far it was). A rig without a loop
    /// (a stand-in whose layer answers the commanded Γ) is at the target at once, and so is
    /// any rig with the drive off.
    fn hold_until_at_target(&mut self, _max_s: f64) -> Result<(), RigError> {
        Ok(())
    }

    /// Ramps Γ linearly to `to_g`. With `watch`, observes after every update and stops at the
    /// first crossing, returning the Γ commanded then (`None` if the ramp ended without one).
    fn ramp(
        &mut self,
        freq_hz: f64,
        to_g: f64,
        rate_g_per_s: f64,
        watch: Option<&RampWatch>,
        what: Observable,
    ) -> Result<Option<f64>, RigError> {
        let dt = self.ramp_step_s();
        let from = self.commanded_accel_g();
        let n = (((to_g - from).abs() / (rate_g_per_s * dt)).ceil() as usize).max(1);
        for i in 1..=n {
            let a = from + (to_g - from) * (i as f64 / n as f64);
            self.set_drive(freq_hz, a)?;
            self.advance(dt)?;
            if let Some(w) = watch {
                let obs = self.observe(what)?;
                let crossed = match *w {
                    RampWatch::Melt { fraction } => obs.gas_cover() >= fraction,
                    RampWatch::Freeze { fraction } => obs.moving_fraction <= fraction,
                };
                if crossed {
                    return Ok(Some(a));
                }
            }
        }
        Ok(None)
    }
}

/// A boxed rig is a rig (the daemon chooses its rig at run time). Every method forwards, the
/// provided ones too, so a rig's own quench or ramp is kept.
impl<R: Rig + ?Sized> Rig for Box<R> {
    fn limits(&self) -> Limits {
        (**self).limits()
    }
    fn time_s(&self) -> f64 {
        (**self).time_s()
    }
    fn commanded_accel_g(&self) -> f64 {
        (**self).commanded_accel_g()
    }
    fn commanded_freq_hz(&self) -> f64 {
        (**self).commanded_freq_hz()
    }
    fn set_drive(&mut self, freq_hz: f64, accel_g: f64) -> Result<(), RigError> {
        (**self).set_drive(freq_hz, accel_g)
    }
    fn advance(&mut self, dt_s: f64) -> Result<(), RigError> {
        (**self).advance(dt_s)
    }
    fn perturb(&mut self, kick: &PerturbKick) -> Result<(), RigError> {
        (**self).perturb(kick)
    }
    fn observe(&mut self, what: Observable) -> Result<Observation, RigError> {
        (**self).observe(what)
    }
    fn ramp_step_s(&self) -> f64 {
        (**self).ramp_step_s()
    }
    fn drive_off(&mut self) -> Result<(), RigError> {
        (**self).drive_off()
    }
    fn quench(&mut self, q: &Quench) -> Result<(), RigError> {
        (**self).quench(q)
    }
    fn set_accel_from_below(
        &mut self,
        freq_hz: f64,
        accel_g: f64,
        rate_g_per_s: f64,
    ) -> Result<(), RigError> {
        (**self).set_accel_from_below(freq_hz, accel_g, rate_g_per_s)
    }
    fn ramp(
        &mut self,
        freq_hz: f64,
        to_g: f64,
        rate_g_per_s: f64,
        watch: Option<&RampWatch>,
        what: Observable,
    ) -> Result<Option<f64>, RigError> {
        (**self).ramp(freq_hz, to_g, rate_g_per_s, watch, what)
    }
    fn hold_until_at_target(&mut self, max_s: f64) -> Result<(), RigError> {
        (**self).hold_until_at_target(max_s)
    }
}

pub mod synthetic {
    //! A synthetic rig with known thresholds: each trial's outcome is drawn from a logistic
    //! psychometric function around a_l(f) (after a perturbation) or a_c(f) (spontaneous),
    //! with a seeded generator. No bead physics: it exists to test the search, the scan and
    //! the daemon's queue quickly, against answers known exactly.

    use rand::{RngExt, SeedableRng, rngs::StdRng};

    use super::*;

    /// A threshold that is linear in frequency: `at_80_hz_g + per_hz_g * (f − 80)`.
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub struct LinearThreshold {
        pub at_80_hz_g: f64,
        pub per_hz_g: f64,
    }

    impl LinearThreshold {
        pub fn at(&self, freq_hz: f64) -> f64 {
            self.at_80_hz_g + self.per_hz_g * (freq_hz - 80.0)
        }
    }

    /// The synthetic rig.
    #[derive(Debug)]
    pub struct PsychometricRig {
        pub a_l: LinearThreshold,
        pub a_c: LinearThreshold,
        /// Logistic width of both transitions, g.
        pub width_g: f64,
        /// Probability that an outcome is flipped (a lapse).
        pub lapse: f64,
        /// Time the gas takes to form after its cause, s.
        pub melt_delay_s: f64,
        rng: StdRng,
        t_s: f64,
        freq_hz: f64,
        accel_g: f64,
        /// Time at which the layer turns to gas, once decided.
        melt_at_s: Option<f64>,
        gas: bool,
    }

    impl PsychometricRig {
        /// Thresholds resembling the paper's Fig. 4 (band closing near 120 Hz).
        pub fn paper_like(seed: u64) -> Self {
            Self::new(
                LinearThreshold {
                    at_80_hz_g: 0.88,
                    per_hz_g: 0.0015,
                },
                LinearThreshold {
                    at_80_hz_g: 0.94,
                    per_hz_g: 0.0,
                },
                0.002,
                0.01,
                seed,
            )
        }

        pub fn new(
            a_l: LinearThreshold,
            a_c: LinearThreshold,
            width_g: f64,
            lapse: f64,
            seed: u64,
        ) -> Self {
            Self {
                a_l,
                a_c,
                width_g,
                lapse,
                melt_delay_s: 5.0,
                rng: StdRng::seed_from_u64(seed),
                t_s: 0.0,
                freq_hz: 80.0,
                accel_g: 0.0,
                melt_at_s: None,
                gas: false,
            }
        }

        fn draw(&mut self, threshold_g: f64) -> bool {
            let p = 1.0 / (1.0 + (-(self.accel_g - threshold_g) / self.width_g).exp());
            let yes = self.rng.random::<f64>() < p;
            if self.rng.random::<f64>() < self.lapse {
                !yes
            } else {
                yes
            }
        }
    }

    impl Rig for PsychometricRig {
        fn limits(&self) -> Limits {
            Limits::lab()
        }
        fn time_s(&self) -> f64 {
            self.t_s
        }
        fn commanded_accel_g(&self) -> f64 {
            self.accel_g
        }
        fn commanded_freq_hz(&self) -> f64 {
            self.freq_hz
        }
        fn set_drive(&mut self, freq_hz: f64, accel_g: f64) -> Result<(), RigError> {
            let lim = self.limits();
            if accel_g > lim.max_accel_g || freq_hz < lim.min_freq_hz || freq_hz > lim.max_freq_hz {
                return Err(RigError::Interlock(format!(
                    "refused drive {accel_g} g at {freq_hz} Hz"
                )));
            }
            if accel_g != self.accel_g && self.melt_at_s == Some(f64::INFINITY) {
                // A new Γ: the spontaneous melt is drawn afresh.
                self.melt_at_s = None;
            }
            self.freq_hz = freq_hz;
            self.accel_g = accel_g;
            if accel_g >= 1.5 {
                self.gas = true;
                self.melt_at_s = None;
            } else if accel_g < 0.5 {
                self.gas = false;
                self.melt_at_s = None;
            }
            Ok(())
        }
        fn advance(&mut self, dt_s: f64) -> Result<(), RigError> {
            // A spontaneous melt is drawn once per Γ held, when time first passes at it.
            if !self.gas && self.melt_at_s.is_none() && self.accel_g >= 0.5 {
                let a_c = self.a_c.at(self.freq_hz);
                if self.draw(a_c) {
                    let delay = self.melt_delay_s * (1.0 + self.rng.random::<f64>());
                    self.melt_at_s = Some(self.t_s + delay);
                } else {
                    self.melt_at_s = Some(f64::INFINITY);
                }
            }
            self.t_s += dt_s;
            if self.melt_at_s.is_some_and(|t| self.t_s >= t) {
                self.gas = true;
            }
            Ok(())
        }
        fn perturb(&mut self, _kick: &PerturbKick) -> Result<(), RigError> {
            if !self.gas {
                let a_l = self.a_l.at(self.freq_hz);
                if self.draw(a_l) {
                    self.melt_at_s = Some(self.t_s + self.melt_delay_s);
                }
            }
            Ok(())
        }
        fn observe(&mut self, _what: Observable) -> Result<Observation, RigError> {
            let moving = if self.gas { 1.0 } else { 0.0 };
            Ok(Observation {
                t_s: self.t_s,
                moving_fraction: moving,
                gas_area_cm2: None,
                // A layer at rest that nothing will wake (no melt scheduled).
                all_asleep: !self.gas && self.melt_at_s.is_none_or(|t| t.is_infinite()),
                settled: !self.gas && self.melt_at_s.is_none_or(|t| t.is_infinite()),
                gas_cover_fraction: None,
                truth: None,
            })
        }
        fn ramp_step_s(&self) -> f64 {
            0.5
        }
        fn quench(&mut self, q: &Quench) -> Result<(), RigError> {
            self.set_drive(q.freq_hz, q.accel_g)?;
            self.t_s += q.duration_s + 5.0;
            self.accel_g = 0.0;
            self.gas = false;
            self.melt_at_s = None;
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::synthetic::PsychometricRig;
    use super::*;

    #[test]
    fn watched_up_ramp_stops_at_the_melt() {
        let mut rig = PsychometricRig::paper_like(5);
        rig.lapse = 0.0;
        rig.width_g = 1e-4;
        rig.quench(&Quench::paper(80.0)).unwrap();
        rig.set_accel_from_below(80.0, 0.85, 0.5).unwrap();
        let crossing = rig
            .ramp(
                80.0,
                1.0,
                0.002,
                Some(&RampWatch::Melt { fraction: 0.9 }),
                Observable::GroundTruth,
            )
            .unwrap()
            .unwrap();
        // Melt is drawn at the first held Γ above a_c = 0.94 and appears ≤ 10 s later, i.e.
        // ≤ 0.02 g further up the ramp.
        assert!((0.94..0.965).contains(&crossing), "{crossing}");
    }
}
