//! The shaker service and its command line.
//!
//! The crate reads in one direction: [`cli`] (the `shaker` command) starts the [`service`] (the
//! tokio daemon: queue, control API, MCAP recording, journal, watchdog), which runs jobs it
//! knows only through its `Job` trait; [`jobs`] are the concrete protocols (hold, steps, scan
//! with its Slurm executor, script) and run on [`rig`]s (the simulated rigs and the instrument
//! rig), which hold Γ through the control loop of the `shaker-control` crate.
//! docs/architecture.md draws the graph.

pub mod cli;
pub mod jobs;
pub mod rig;
pub mod service;
