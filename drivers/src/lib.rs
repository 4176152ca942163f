//! Instrument traits for the shaker rig and their real implementations.
//!
//! In the style of `embedded-hal`, each instrument is a small trait with an associated `Error`
//! type; every such error maps to one shared [`ErrorKind`], so generic code (the control loop,
//! the protocol runner) can react to a timeout differently from a disconnect without knowing which
//! instrument it talks to. The traits are blocking: the daemon runs instrument I/O on its own
//! threads. Implementations over instrument links (RS-232, TCP, USBTMC, GPIB through a Prologix
//! adapter: [`transport`]) live in [`serial`], the GenICam camera in [`genicam`] (feature
//! `genicam`); simulated ones live in the `shaker-sim` crate.

pub mod accel;
pub mod camera;
pub mod drive;
pub mod error;
pub mod genicam;
pub mod perturber;
pub mod serial;
pub mod transport;

pub use accel::{AccelBlock, Accelerometer};
pub use camera::{Camera, Frame, FrameLayoutError};
pub use drive::DriveSource;
pub use error::{Error, ErrorKind};
pub use perturber::{PerturbKick, Perturber};
