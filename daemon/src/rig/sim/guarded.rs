//! The guarded simulated shaker: the service's guard around the simulated shaker, as the
//! simulated rig's plant. Instrument calls go through the guard (control updates and raw blocks
//! recorded and published, the watchdog fed, Γ watched against the loop's setpoint as the
//! set-point law tells it, abort and e-stop acted on within two updates); the simulator's clock
//! and true plate are read beside it.

use shaker_sim::plate::HarmonicPlate;
use shaker_sim::shaker::{ShakerParams, SimShaker};

use super::plant::SimPlant;
use crate::service::config::{BackendConfig, SimSpeed};
use crate::service::guard::{GuardedShaker, Pacing};
use crate::service::run_ctx::{GuardMaker, JobError};

/// The simulated instruments: the simulated shaker with its default parameters (10 kS/s,
/// 500-sample blocks, i.e. one control update per 50 ms of virtual time).
pub type SimInstruments = SimShaker;

/// Makes guarded simulated shakers for one run (one per rig).
#[derive(Clone)]
pub struct GuardedSimShakers {
    guards: GuardMaker,
    seed: u64,
    pacing: Option<Pacing>,
}

impl GuardedSimShakers {
    /// For a run with seed `run_seed`; refused unless the backend is the simulated one.
    pub fn new(guards: GuardMaker, run_seed: u64) -> Result<Self, JobError> {
        let BackendConfig::Sim(sim) = &guards.config().backend else {
            return Err(JobError::Failed(
                "this protocol runs on the simulated backend only".into(),
            ));
        };
        let seed = sim.seed ^ run_seed;
        let pacing = (sim.speed == SimSpeed::Realtime).then_some(Pacing {
            factor: sim.pace_factor,
        });
        Ok(Self {
            guards,
            seed,
            pacing,
        })
    }

    pub fn guards(&self) -> &GuardMaker {
        &self.guards
    }

    /// A new simulated shaker (the run's seed), behind the guard.
    pub fn make(&self) -> Result<GuardedShaker<SimInstruments>, JobError> {
        let inner = SimShaker::new(ShakerParams::default(), self.seed)
            .map_err(|e| JobError::Failed(e.to_string()))?;
        Ok(self.guards.guard(inner, self.pacing))
    }
}

impl SimPlant for GuardedShaker<SimInstruments> {
    fn time_s(&self) -> f64 {
        self.with_inner(|s| s.time_s())
            .unwrap_or_else(|_| GuardedShaker::time_s(self))
    }
    fn advance(&mut self, dt_s: f64) {
        self.idle(dt_s, |s, dt| {
            s.advance(dt);
            s.time_s()
        });
    }
    fn set_block_len(&mut self, block_len: usize) {
        let _ = self.with_inner(|s| s.set_block_len(block_len));
    }
    fn true_plate(&self) -> HarmonicPlate {
        // A poisoned lock (a panic elsewhere) reads as a still plate; the guard refuses to drive.
        self.with_inner(|s| s.true_plate())
            .unwrap_or_else(|_| HarmonicPlate {
                freq_hz: 80.0,
                harmonics: Vec::new(),
            })
    }
    fn true_fundamental_g(&self) -> f64 {
        self.with_inner(|s| s.true_fundamental_g()).unwrap_or(0.0)
    }
    fn world_begin(&mut self) {
        self.heartbeat().world_begin();
    }
    fn world_end(&mut self) {
        self.heartbeat().world_end();
    }
}
