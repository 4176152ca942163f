//! Trials as Slurm jobs: the executor behind `shaker scan FILE --executor slurm`.
//!
//! The scan itself (searches, rounds, journal) runs where `shaker scan` runs, usually a login
//! node; every trial of a round is submitted at once with `sbatch` as a job of its own whose
//! script runs one job step, `srun shaker scan-trial …`, which simulates that one trial on a
//! fresh rig and writes its [`TrialRecord`] (JSON) into the work directory. The queue is polled
//! with `squeue` (by the scan's unique job name); a job that has left the queue without a
//! record (failed, timed out, cancelled, pre-empted and not requeued) is submitted again, up to
//! `retries` times. Finished trials go to the journal as they come in, so a scan stopped or
//! killed midway resumes (`--journal`) without losing them. When the executor is dropped (an
//! error, a stop) and when the process gets SIGINT or SIGTERM, every job still queued or
//! running is cancelled with `scancel`.
//!
//! Settings: the scan file's `[slurm]` section ([`SlurmSettings`]: partition, time and memory
//! per trial, retries, work directory, command, extra `sbatch` arguments).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use shaker_protocols::file::SlurmSettings;
use shaker_protocols::scan::{
    RoundHooks, ScanError, ScanPlan, TrialExecutor, TrialKind, TrialRecord, TrialSpec,
};
use shaker_protocols::steps::Limits;

/// Jobs of one scan still in the queue: job id → trial tag. Shared with the signal handler.
pub type LiveJobs = Arc<Mutex<HashMap<String, String>>>;

/// Runs trials as Slurm jobs (see the module docs).
pub struct SlurmExecutor {
    settings: SlurmSettings,
    limits: Limits,
    workdir: PathBuf,
    /// The program and the arguments naming the scan; `--spec` and `--out` follow per trial.
    trial_argv: Vec<String>,
    /// Unique to this scan run: `squeue -n` lists exactly its jobs.
    job_name: String,
    live: LiveJobs,
}

fn exec_err(msg: impl Into<String>) -> ScanError {
    ScanError::Executor(msg.into())
}

/// `'…'` for sh, with embedded quotes escaped.
fn sh_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

fn kind_tag(kind: TrialKind) -> &'static str {
    match kind {
        TrialKind::ALTrial => "a_l",
        TrialKind::ACTrial => "a_c",
        TrialKind::UpRamp => "up_ramp",
        TrialKind::DownRamp => "down_ramp",
    }
}

/// Runs a Slurm command, returning its stdout; a clear error names the command and its stderr.
fn slurm_cmd(program: &str, args: &[String]) -> Result<String, ScanError> {
    let out = Command::new(program)
        .args(args)
        .output()
        .map_err(|e| exec_err(format!("cannot run `{program}` (is Slurm installed?): {e}")))?;
    if !out.status.success() {
        return Err(exec_err(format!(
            "`{program} {}` failed ({}): {}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Cancels every job in `live` (best effort) and forgets them.
pub fn cancel_jobs(live: &LiveJobs) {
    let ids: Vec<String> = match live.lock() {
        Ok(mut m) => m.drain().map(|(id, _)| id).collect(),
        Err(_) => return,
    };
    if !ids.is_empty() {
        tracing::warn!(jobs = ids.len(), "cancelling the scan's Slurm jobs");
        let _ = Command::new("scancel").args(&ids).status();
    }
}

impl SlurmExecutor {
    /// `trial_argv`: the command a job runs up to its per-trial arguments, e.g.
    /// `[shaker, scan-trial, FILE, --backend, sim, --seed, 1]`.
    pub fn new(
        settings: SlurmSettings,
        limits: Limits,
        workdir: PathBuf,
        trial_argv: Vec<String>,
        job_name: String,
    ) -> Result<Self, ScanError> {
        std::fs::create_dir_all(&workdir)
            .map_err(|e| exec_err(format!("work directory {}: {e}", workdir.display())))?;
        Ok(Self {
            settings,
            limits,
            workdir,
            trial_argv,
            job_name,
            live: LiveJobs::default(),
        })
    }

    /// The jobs still queued or running (for a signal handler to cancel).
    pub fn live_jobs(&self) -> LiveJobs {
        self.live.clone()
    }

    fn result_path(&self, spec: &TrialSpec) -> PathBuf {
        self.workdir.join(format!(
            "trial-{}hz-{}-{}.json",
            spec.freq_hz,
            kind_tag(spec.kind),
            spec.index
        ))
    }

    /// Submits one trial; returns its job id.
    fn submit(&self, spec: &TrialSpec, attempt: usize) -> Result<String, ScanError> {
        let tag = format!(
            "{}hz-{}-{}-try{attempt}",
            spec.freq_hz,
            kind_tag(spec.kind),
            spec.index
        );
        let result = self.result_path(spec);
        // A record left by an earlier job of this trial would be taken for this job's.
        let _ = std::fs::remove_file(&result);
        let spec_json = serde_json::to_string(spec).map_err(|e| exec_err(e.to_string()))?;
        let mut argv: Vec<String> = self.trial_argv.clone();
        argv.extend([
            "--spec".into(),
            spec_json,
            "--out".into(),
            result.display().to_string(),
        ]);
        let script = self.workdir.join(format!("{tag}.sh"));
        let body = format!(
            "#!/bin/sh\n# One trial of a shaker scan, as one job step.\nexec srun --ntasks=1 {}\n",
            argv.iter()
                .map(|a| sh_quote(a))
                .collect::<Vec<_>>()
                .join(" ")
        );
        std::fs::write(&script, body)
            .map_err(|e| exec_err(format!("{}: {e}", script.display())))?;
        let s = &self.settings;
        let mut args = vec![
            "--parsable".to_string(),
            format!("--job-name={}", self.job_name),
            "--ntasks=1".into(),
            "--cpus-per-task=1".into(),
            format!("--time={}", s.time_per_trial),
            format!("--mem={}", s.mem_per_trial),
            format!(
                "--output={}",
                self.workdir.join(format!("{tag}.log")).display()
            ),
        ];
        if let Some(p) = &s.partition {
            args.push(format!("--partition={p}"));
        }
        args.extend(s.sbatch_args.iter().cloned());
        args.push(script.display().to_string());
        let out = slurm_cmd("sbatch", &args)?;
        // `--parsable` prints "id" or "id;cluster".
        let id = out.trim().split(';').next().unwrap_or("").to_string();
        if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
            return Err(exec_err(format!("sbatch printed no job id: {out:?}")));
        }
        if let Ok(mut m) = self.live.lock() {
            m.insert(id.clone(), tag);
        }
        tracing::info!(job = %id, freq_hz = spec.freq_hz, kind = ?spec.kind, index = spec.index, attempt, "submitted");
        Ok(id)
    }

    /// Ids of this scan's jobs still in the queue (any state).
    fn queued(&self) -> Result<std::collections::HashSet<String>, ScanError> {
        let out = slurm_cmd(
            "squeue",
            &[
                "--noheader".into(),
                format!("--name={}", self.job_name),
                "--format=%A".into(),
            ],
        )?;
        Ok(out.lines().map(|l| l.trim().to_string()).collect())
    }

    fn read_record(&self, spec: &TrialSpec) -> Option<TrialRecord> {
        let text = std::fs::read_to_string(self.result_path(spec)).ok()?;
        let rec: TrialRecord = serde_json::from_str(&text).ok()?;
        // The record must be the trial's own.
        (rec.freq_hz == spec.freq_hz && rec.kind == spec.kind && rec.index == spec.index)
            .then_some(rec)
    }

    fn forget(&self, id: &str) {
        if let Ok(mut m) = self.live.lock() {
            m.remove(id);
        }
    }
}

impl Drop for SlurmExecutor {
    fn drop(&mut self) {
        cancel_jobs(&self.live);
    }
}

impl TrialExecutor for SlurmExecutor {
    fn limits(&self) -> Limits {
        self.limits
    }

    fn run_round(
        &self,
        _plan: &ScanPlan,
        trials: &[TrialSpec],
        hooks: &RoundHooks<'_>,
    ) -> Result<Vec<TrialRecord>, ScanError> {
        let mut out: Vec<Option<TrialRecord>> = vec![None; trials.len()];
        // (position in the round, attempts so far, job id)
        let mut pending: Vec<(usize, usize, String)> = Vec::new();
        let mut stopped = false;
        for (i, t) in trials.iter().enumerate() {
            if !(hooks.go_on)() {
                stopped = true;
                break;
            }
            pending.push((i, 1, self.submit(t, 1)?));
        }
        let poll = Duration::from_secs_f64(self.settings.poll_s.clamp(0.05, 60.0));
        while !pending.is_empty() {
            std::thread::sleep(poll);
            let queued = self.queued()?;
            let mut still = Vec::with_capacity(pending.len());
            for (i, attempts, id) in pending {
                if queued.contains(&id) {
                    still.push((i, attempts, id));
                    continue;
                }
                self.forget(&id);
                let t = &trials[i];
                if let Some(rec) = self.read_record(t) {
                    (hooks.finished)(&rec);
                    out[i] = Some(rec);
                } else if attempts > self.settings.retries {
                    return Err(exec_err(format!(
                        "{} Hz {:?} trial {}: {attempts} jobs ended without a record (last: job {id}; logs in {})",
                        t.freq_hz,
                        t.kind,
                        t.index,
                        self.workdir.display()
                    )));
                } else if stopped || !(hooks.go_on)() {
                    stopped = true;
                } else {
                    tracing::warn!(job = %id, freq_hz = t.freq_hz, kind = ?t.kind, index = t.index, "job ended without a record: submitting again");
                    still.push((i, attempts + 1, self.submit(t, attempts + 1)?));
                }
            }
            pending = still;
        }
        if stopped {
            return Err(ScanError::Stopped);
        }
        out.into_iter()
            .map(|r| r.ok_or_else(|| exec_err("a trial of the round has no record")))
            .collect()
    }
}

/// The work directory of a scan: `[slurm] workdir` (relative to the scan file) or
/// `slurm-<name>` beside it.
pub fn workdir_for(scan_file: &Path, name: &str, settings: &SlurmSettings) -> PathBuf {
    let base = scan_file.parent().unwrap_or(Path::new("."));
    match &settings.workdir {
        Some(w) => base.join(w),
        None => base.join(format!("slurm-{name}")),
    }
}

/// Cancels `live` jobs and exits when the process gets SIGINT or SIGTERM.
pub fn cancel_on_signal(live: LiveJobs) {
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        else {
            return;
        };
        rt.block_on(async {
            use tokio::signal::unix::{SignalKind, signal};
            let (Ok(mut int), Ok(mut term)) = (
                signal(SignalKind::interrupt()),
                signal(SignalKind::terminate()),
            ) else {
                return;
            };
            tokio::select! {
                _ = int.recv() => {}
                _ = term.recv() => {}
            }
            cancel_jobs(&live);
            std::process::exit(130);
        });
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sh_quote_survives_quotes_and_spaces() {
        assert_eq!(sh_quote("a b"), "'a b'");
        assert_eq!(sh_quote("it's"), r"'it'\''s'");
    }
}
