//! The constant-amplitude feedback loop (`shaker-control`).
//!
//! [`ControlLoop`] is a sans-I/O state machine in the style of Sandia's Rattlesnake controller:
//! it is fed accelerometer blocks ([`ControlLoop::update`]) or already-demodulated lock-in
//! readings ([`ControlLoop::update_demodulated`], for an SR830 that reports R and θ) and answers
//! with the next drive amplitude and what it measured ([`ControlOutput`]). It never touches an
//! instrument; [`driver`] runs it against any [`DriveSource`](shaker_drivers::DriveSource) +
//! [`Accelerometer`](shaker_drivers::Accelerometer), in virtual time for the simulator, and
//! ([`driver::step_demodulated`]) on a lock-in's own readings for the instruments: one law for
//! both.
//!
//! One update per demodulation window (whole drive cycles, ≥ 50 ms by default; [`demodulator`]):
//! the plant gain K = measured/drive is estimated, filtered with a noise-aware gain (a change
//! larger than `gain_jump_sigmas` standard deviations is taken at once, smaller ones are
//! averaged), and the drive moves a fraction `convergence` of the way to setpoint/K. Because
//! the step is a fraction < 1 of the remaining error, the amplitude approaches the set point
//! monotonically from below and does not overshoot it. Before that, a low-level loop check
//! (small drive) must find K in a plausible band, else the loop refuses; a check drive below the
//! drive source's floor (a generator's smallest amplitude) is not made: the drive stays off until
//! the target allows one. The setpoint ramps to
//! the target at `ramp_rate_g_per_s`; ramping down ends with the drive at 0 and the output off.
//! Limits: drive volts, slew, upward step; warning and abort bands on the relative error, each
//! held for N updates before it counts; abort with drive → 0 on NaN, ADC saturation, stale or
//! missing samples, an instrument error, or a drive limit the target cannot be held within.

//!
//! Where things are: [`config`] (settings and their checks), [`state`] (the states),
//! [`abort`] (why the loop stopped the drive), [`signals`] (a demodulated reading in, the
//! loop's answer out), [`law`] (the update law as plain functions), [`control_loop`] (the state
//! machine), [`demodulator`] (the one demodulator: the loop's windows and a single block's
//! fundamental), [`driver`] (the loop against instruments). The loop on the simulated shaker,
//! with the figures `shaker sim control` reports, is the daemon's (`cli/sim_control/`); this
//! crate uses the simulator only in its tests and benchmark.

pub mod abort;
pub mod config;
pub mod control_loop;
pub mod demodulator;
pub mod driver;
pub mod error;
pub mod law;
pub mod signals;
pub mod state;

pub use abort::AbortReason;
pub use config::ControlConfig;
pub use control_loop::ControlLoop;
pub use demodulator::{Demodulated, Demodulator, StreamFault};
pub use driver::{Instruments, RunOutcome, make_safe, run_for, start, step, step_demodulated};
pub use error::ControlError;
pub use signals::{ControlOutput, DemodReading};
pub use state::LoopState;

#[cfg(test)]
mod tests;
