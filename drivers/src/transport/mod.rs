//! The byte pipes an instrument link runs over: an RS-232 port, a TCP socket (the SCPI "raw
//! socket" of LAN instruments, port 5025 on Keysight generators), a Linux `usbtmc` character
//! device, and a Prologix-style GPIB adapter on either of the first two.
//!
//! A [`Transport`] moves command lines out and reply bytes in; it knows how long its medium takes
//! per byte and to turn a command around, so the link above it can derive a reply timeout from
//! the reply's length. Line splitting, retries, validation and reconnects are the link's
//! ([`crate::serial::link`]), the same over every transport.

pub mod interface;
pub mod prologix;
pub mod serial_port;
pub mod tcp;
pub mod usbtmc;

pub use interface::{FlowControl, Transport, TransportError};
pub use prologix::PrologixTransport;
pub use serial_port::SerialTransport;
pub use tcp::TcpTransport;
pub use usbtmc::UsbtmcTransport;
