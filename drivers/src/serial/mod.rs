//! Real instruments over serial ports: the SR830 lock-in amplifier, a SCPI function generator
//! (Agilent/Keysight 33220A class) and a serial bead perturber.
//!
//! Each driver sits on a [`link::SerialLink`], which writes one command line, reads one reply line
//! within a timeout, retries a bounded number of times, validates the reply with a pure parser
//! from [`parse`] (so garbage or a line that lost bytes is rejected rather than believed), and
//! reopens the port after a disconnect. Settings are verified by reading them back, all through
//! one loop (`verify::set_verified`). All failures are [`SerialError`]s, which map to the shared
//! [`ErrorKind`](crate::ErrorKind) so the control loop can react to the kind. The lock-in reading
//! interface the loop uses is [`lockin`].

pub mod error;
pub mod fgen;
pub mod link;
pub mod lockin;
pub mod parse;
pub mod perturber;
pub mod sr830;
mod verify;

pub use error::SerialError;
pub use fgen::{FunctionGenerator, FunctionGeneratorConfig};
pub use link::{FlowControl, Link, LinkConfig, LinkKind, LinkStats, SerialLink};
pub use lockin::{LockIn, LockInReading};
pub use perturber::{SerialPerturber, SerialPerturberConfig};
pub use sr830::{Sr830, Sr830Config};
