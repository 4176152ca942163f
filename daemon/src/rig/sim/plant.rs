//! What the simulated rig needs from its shaker, and the simulated shaker's answer.

use shaker_sim::plate::HarmonicPlate;
use shaker_sim::shaker::SimShaker;

use crate::rig::setpoint::LawPlant;

/// What the simulated rig needs from its shaker beyond what the set-point law holds Γ on (the
/// instrument traits and the Γ its guard watches, [`LawPlant`]): the simulator's clock, idling,
/// the block length and the true plate motion (implemented by [`SimShaker`]; the daemon
/// implements it for its guarded shaker).
pub trait SimPlant: LawPlant {
    /// The simulator's clock, s.
    fn time_s(&self) -> f64;
    /// Lets `dt_s` pass without reading the accelerometer (the drive as it is).
    fn advance(&mut self, dt_s: f64);
    fn set_block_len(&mut self, block_len: usize);
    /// The plate's true motion now (harmonics included).
    fn true_plate(&self) -> HarmonicPlate;
    /// The true fundamental now, g.
    fn true_fundamental_g(&self) -> f64;
    /// The simulated layer is about to be advanced (compute time that is not the control
    /// task's: the shaker's virtual clock stands still meanwhile).
    fn world_begin(&mut self) {}
    /// The layer caught up.
    fn world_end(&mut self) {}
}

/// The bare simulated shaker has no guard to tell.
impl LawPlant for SimShaker {}

impl SimPlant for SimShaker {
    fn time_s(&self) -> f64 {
        SimShaker::time_s(self)
    }
    fn advance(&mut self, dt_s: f64) {
        SimShaker::advance(self, dt_s)
    }
    fn set_block_len(&mut self, block_len: usize) {
        SimShaker::set_block_len(self, block_len)
    }
    fn true_plate(&self) -> HarmonicPlate {
        SimShaker::true_plate(self)
    }
    fn true_fundamental_g(&self) -> f64 {
        SimShaker::true_fundamental_g(self)
    }
}
