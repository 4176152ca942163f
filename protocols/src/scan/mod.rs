//! Hysteresis scans over frequency: a_l(f), a_c(f) and the frequency f_t where they meet.
//!
//! Three parts, each importing only the one before it:
//! - [`plan`]: a [`ScanPlan`] (compiled from a [`ScanFile`](crate::file::ScanFile), checked
//!   against the limits by [`load_scan`]) turns each trial into a step list: quench, Γ from
//!   below, (perturb,) observe, drive off.
//! - [`run`]: [`run_scan`] checks every step of every trial against the rig's limits before
//!   anything moves, then runs the a_c and the a_l search of every frequency on worker threads
//!   (k trials a round at once, each on a rig of its own), journals every trial through a
//!   [`ScanObserver`] and resumes from journaled trials; [`run_scan_on`] hands the rounds to a
//!   [`TrialExecutor`] instead (a Slurm cluster).
//! - [`report`]: the result ([`ScanResult`], f_t) as JSON, CSV and an SVG phase diagram in the
//!   style of the paper's Fig. 4 ([`write_outputs`]).

pub mod plan;
pub mod report;
pub mod run;

pub use plan::{PlanError, ScanPlan, TrialKind, check_scan, load_scan};
pub use report::{
    FirstGuess, FrequencyResult, ScanJson, ScanResult, phase_diagram_svg, to_csv,
    transition_frequency, write_outputs,
};
pub use run::{
    Quiet, RigFactory, RoundHooks, SafePoint, ScanError, ScanEvent, ScanObserver, ScanOptions,
    TrialExecutor, TrialRecord, TrialSpec, run_scan, run_scan_on, run_trial_steps,
};
