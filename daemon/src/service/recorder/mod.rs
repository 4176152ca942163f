//! The recorder: one MCAP file per run attempt, written on its own thread.
//!
//! **No run without its recording.** The control thread opens the file before anything moves and
//! waits for the answer: a file that cannot be created fails the run with the drive never on. A
//! write or flush that fails mid-run (disk full, a file-size limit, the file removed or replaced
//! under the daemon) is reported to the run's flags, and the guard stops the drive at the next
//! control update as it does for a sensor fault; the journal (a separate file) keeps the trials.
//!
//! **Files that open anywhere.** Chunked and compressed (zstd by default); the open chunk is
//! closed and flushed every `flush_ms`, so after a SIGKILL every chunk but the one being written is
//! intact. A file without its summary and footer (killed daemon, full disk) is repaired by
//! [`repair`] as `mcap recover` does: every record of the complete chunks is copied into a new file
//! that gets a summary and a footer, which then replaces the torn one. The daemon does this at
//! start for every recording of its history.
//!
//! **One time base per run.** Log times are nanoseconds since the Unix epoch: an attempt starts at
//! the wall clock (or just after the previous attempt's last message, whichever is later) and runs
//! on the rig's clock from there. Each new instrument clock (a scan makes one simulated shaker per
//! frequency, each starting at 0) continues from the last time logged, so log times never go back
//! within a run, across its frequencies or across its attempts.
//!
//! **Schemas.** Camera frames are `foxglove.RawImage` and the simulated layer
//! `foxglove.SceneUpdate`, JSON-encoded under Foxglove's published JSON schemas (the files in
//! `daemon/schemas/foxglove/`, as the npm package `@foxglove/schemas` 2.1.0 ships them; CI checks
//! them against that package and validates every message). The daemon's own JSON channels have
//! schemas with their required fields. Raw accelerometer blocks (`shaker.AccelBlock`) are protobuf:
//! the ADC codes as 16-bit integers (every sample, bit-exact), see [`super::topics::AccelBlockProto`]. The topics and their schemas are [`super::topics`]'s.
//!
//! Provenance (config, protocol text, seed, shaker version) is a metadata record written first.
//! The MCAP writing is the `mcap` crate's own writer rather than the Foxglove SDK's sink: the SDK
//! logs fire-and-forget, and here a failed write must stop the drive.

mod clock;
mod error;
mod recording;
mod repair;
mod worker;

#[cfg(test)]
mod tests;

pub use self::clock::{Clock, unix_now_ns};
pub use self::error::RecorderError;
pub use self::recording::{Recording, base64};
pub use self::repair::{Repaired, check_runs_dir, end_log_ns, repair};
pub use self::worker::run;
