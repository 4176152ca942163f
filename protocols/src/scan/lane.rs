//! Where the trials of one unit of work (a frequency, or one threshold of it) run: a [`Lane`]
//! runs a round of trials and reports each one; a [`LaneMaker`] gives each unit a lane of its
//! own. On rigs made here ([`super::local`]) or by a trial executor ([`super::remote`]).

use super::trial::{ScanError, TrialRecord, TrialSpec};

/// Where the trials of one unit of work (a frequency, or one threshold of it) run.
pub(super) trait Lane {
    /// Runs a round's trials (each reported to the observer as it finishes); returns them in
    /// order.
    fn run_round(&mut self, trials: &[TrialSpec]) -> Result<Vec<TrialRecord>, ScanError>;
    /// Rig time this lane's trials have taken so far, s.
    fn rig_time_s(&self) -> f64;
}

pub(super) trait LaneMaker: Sync {
    type Lane: Lane;
    fn lane(&self) -> Self::Lane;
}
