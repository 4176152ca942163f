//! The shaker service and its command line.
//!
//! [`control`] holds the constant-amplitude feedback loop (lock-in demodulation, convergence
//! factor, drive limits, warning and abort bands) as a sans-I/O state machine, so the same code
//! runs in virtual time against the simulator and in real time against instruments. [`rig`] joins
//! the loop, the instruments (or the simulator) and the protocols. [`service`] is the tokio daemon:
//! run queue, control API, MCAP recording, journal and watchdog. [`cli`] is the `shaker` command.

pub mod cli;
pub mod control;
pub mod rig;
pub mod script;
pub mod serial_rig;
pub mod service;
