//! Hysteresis scans over frequency: a_l(f), a_c(f) and the frequency f_t where they meet.
//!
//! The parts, each importing only parts listed after it (and the `lane` traits):
//! - [`run`]: [`run_scan`] checks every step of every trial against the rig's limits before
//!   anything moves, then schedules the units of work (each frequency, or each threshold of it)
//!   on worker threads; [`run_scan_on`] does the same with the rounds handed to a
//!   [`TrialExecutor`] (a Slurm cluster).
//! - `threshold`: one threshold at one frequency: the ramp first guess, the search in rounds of
//!   k trials from one posterior, resumed from journaled trials.
//! - [`local`] ([`RigFactory`]: trials on rigs made here, a round's rigs on threads of their
//!   own) and [`remote`] ([`TrialExecutor`], [`RoundHooks`]): where a round's trials run, both
//!   behind the `lane` traits.
//! - [`observer`]: what a watcher sees ([`ScanEvent`]) and the safe point between trials
//!   ([`ScanObserver`]): the daemon journals, reports progress and pauses there.
//! - [`trial`]: one trial: [`TrialSpec`] → [`run_trial_steps`] → [`TrialRecord`] (the journal's
//!   line), and [`ScanError`].
//! - [`plan`]: a [`ScanPlan`] (compiled from a [`ScanFile`](crate::file::ScanFile), checked
//!   against the limits by [`load_scan`]) turns each trial into a step list: quench, Γ from
//!   below, (perturb,) observe, drive off.
//! - [`report`]: the result ([`ScanResult`], f_t) as JSON, CSV and an SVG phase diagram in the
//!   style of the paper's Fig. 4 ([`write_outputs`]).

mod lane;
pub mod local;
pub mod observer;
pub mod plan;
pub mod remote;
pub mod report;
pub mod run;
mod threshold;
pub mod trial;

pub use local::RigFactory;
pub use observer::{Quiet, SafePoint, ScanEvent, ScanObserver};
pub use plan::{PlanError, ScanPlan, TrialKind, check_scan, load_scan};
pub use remote::{RoundHooks, TrialExecutor};
pub use report::{
    FirstGuess, FrequencyResult, ScanJson, ScanResult, phase_diagram_svg, to_csv,
    transition_frequency, write_outputs,
};
pub use run::{ScanOptions, run_scan, run_scan_on};
pub use trial::{ScanError, TrialRecord, TrialSpec, run_trial_steps};
