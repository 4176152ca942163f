//! `shaker scan`: runs a hysteresis scan file and reports a_l(f), a_c(f) and f_t.
//!
//! `--backend sim` runs in virtual time on the simulated rig (control loop + simulated
//! shaker + bead layer, [`crate::rig::sim`]); `--backend synthetic` on a psychometric stand-in
//! with known thresholds (no physics; for trying files and pipelines quickly). `--journal FILE`
//! appends every finished trial as a JSON line and, when the file already holds trials, resumes
//! the scan without redoing them. On a terminal a progress bar on stderr shows the trial running,
//! trials done of the expected total, the last outcome, elapsed time and ETA. Without `--json`
//! the scan ends with the table (the ground truth's thresholds and disagreements beside the
//! camera's when the camera decided on the simulator) and the paths of the files written to
//! `--out` (default `results/<scan name>/`).
//!
//! `--backend serial --config CFG` runs the file on the instruments of CFG (`[backend] kind =
//! "serial"`, with the camera of `[backend.camera]`) through the daemon's own scan job
//! ([`lab`]: a `shaker daemon` on a private data dir `lab-N` under the output dir, which keeps
//! the run's MCAP recording and trial journal); the file and CFG are checked first (limits, the
//! camera the phase detector needs), and the output is the same as on the simulator.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::Context;
use shaker_protocols::file::ScanFile;
use shaker_protocols::rig::RigError;
use shaker_protocols::rig::synthetic::PsychometricRig;
use shaker_protocols::scan::{
    RigFactory, ScanEvent, ScanJson, ScanObserver, ScanOptions, ScanPlan, ScanResult, TrialRecord,
    TrialSpec, load_scan, run_scan, run_scan_on, run_trial_steps, write_outputs,
};

use crate::jobs::scan::ScanProtocol;
use crate::jobs::slurm::SlurmExecutor;
use crate::service::types::Event;
use shaker_protocols::steps::Limits;

use super::progress::ScanProgress;
use crate::service::trials_file::{self, TrialsFile};

pub mod lab;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// The simulated rig: loop + simulated shaker + bead layer.
    Sim,
    /// A psychometric stand-in with known thresholds (no physics).
    Synthetic,
    /// The instruments of `--config` (`[backend] kind = "serial"`), through the daemon's job.
    Serial,
}

impl Backend {
    fn name(self) -> &'static str {
        match self {
            Backend::Sim => "sim",
            Backend::Synthetic => "synthetic",
            Backend::Serial => "serial",
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct ScanArgs {
    /// The scan file (TOML), e.g. examples/hysteresis.toml.
    pub file: PathBuf,
    #[arg(long, value_enum, default_value = "sim")]
    pub backend: Backend,
    /// Seed of every random thing in the simulation.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print the result as one JSON document on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write scan.json, scan.csv and fig4-phase-diagram.svg into this directory (without
    /// `--json`, default `results/<scan name>/`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker threads: the a_c and a_l searches of every frequency run in parallel, each on a
    /// rig of its own (results do not depend on the count); default: the available cores.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Scene file for `--backend sim` (overrides the scan file's `[sim] scene`).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Append finished trials here (JSON lines); resume from the trials it already holds.
    #[arg(long)]
    pub journal: Option<PathBuf>,
    /// Where trials run: worker threads here, or one Slurm job per trial (settings in the
    /// file's `[slurm]` section; see `shaker_daemon::jobs::slurm`).
    #[arg(long, value_enum, default_value = "local")]
    pub executor: Executor,
    /// Turn the calibrated early decisions off: every trial runs until the lab's definition
    /// (or the standing stops: gas, all at rest) decides it.
    #[arg(long)]
    pub no_early_decisions: bool,
    /// Trials each search places per round (overrides the file's `[search] trials_per_round`):
    /// 1, the sequential search, needs the fewest trials on a few cores; rounds of k suit a
    /// cluster. A journal resumes with the value it was made with.
    #[arg(long, value_name = "K")]
    pub trials_per_round: Option<usize>,
    /// The daemon's config file for `--backend serial`: the instruments' links and the camera
    /// (`[backend] kind = "serial"`, `[backend.camera]`), the safety limits.
    #[arg(long, value_name = "CFG")]
    pub config: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Executor {
    /// Worker threads in this process.
    Local,
    /// One Slurm job (one job step) per trial, submitted with sbatch.
    Slurm,
}

/// `shaker scan-trial`: one trial of a scan, as a Slurm job step runs it (internal).
#[derive(Debug, clap::Args)]
pub struct ScanTrialArgs {
    pub file: PathBuf,
    #[arg(long, value_enum, default_value = "sim")]
    pub backend: Backend,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long)]
    pub scene: Option<PathBuf>,
    #[arg(long)]
    pub no_early_decisions: bool,
    /// The trial (a `TrialSpec` as JSON).
    #[arg(long)]
    pub spec: String,
    /// Write the trial's record (JSON) here (atomically: written whole or not at all).
    #[arg(long)]
    pub out: PathBuf,
}

/// Logs progress to stderr, draws the bar and appends trials to the journal.
struct CliObserver {
    journal: Option<Mutex<TrialsFile>>,
    error: Mutex<Option<String>>,
    progress: ScanProgress,
}

impl ScanObserver for CliObserver {
    fn event(&self, e: &ScanEvent<'_>) {
        self.progress.event(e);
        match e {
            ScanEvent::TrialOutcome(t) => {
                tracing::info!(
                    freq_hz = t.freq_hz,
                    kind = ?t.kind,
                    index = t.index,
                    accel_g = ?t.accel_g,
                    positive = t.positive,
                    truth_positive = ?t.truth_positive,
                    rig_time_s = t.rig_time_s,
                    "trial"
                );
                if let Some(j) = &self.journal {
                    let res = match (serde_json::to_value(t), j.lock()) {
                        (Ok(v), Ok(mut f)) => f.append(&v),
                        (Err(e), _) => Err(e.to_string()),
                        (_, Err(_)) => Err("journal unavailable".into()),
                    };
                    if let (Err(err), Ok(mut slot)) = (res, self.error.lock()) {
                        slot.get_or_insert(err);
                    }
                }
            }
            ScanEvent::FrequencyDone(r) => tracing::info!(
                freq_hz = r.freq_hz,
                a_l = r.a_l.estimate,
                a_c = r.a_c.estimate,
                "frequency done"
            ),
            _ => {}
        }
    }
}

/// The trials a `--journal` file holds (none if it does not exist yet), read as the daemon
/// reads a run's trial journal (the same format).
fn read_journal(path: &Path) -> anyhow::Result<Vec<TrialRecord>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    Ok(trials_file::read(path)?)
}

struct Synthetic;
impl RigFactory for Synthetic {
    type Rig = PsychometricRig;
    fn limits(&self) -> Limits {
        Limits::lab()
    }
    fn make(&self, freq_hz: f64) -> Result<PsychometricRig, RigError> {
        Ok(PsychometricRig::paper_like(freq_hz.round() as u64))
    }
    fn rigs_per_search(&self) -> usize {
        usize::MAX
    }
    fn make_slot(&self, freq_hz: f64, slot: usize) -> Result<PsychometricRig, RigError> {
        Ok(PsychometricRig::paper_like(
            freq_hz.round() as u64 + 1_000 * slot as u64,
        ))
    }
}

/// The scene of `--backend sim`: `--scene`, else the file's `[sim] scene`.
fn scene_of(file: &Path, scene: Option<&PathBuf>, parsed: &ScanFile) -> anyhow::Result<PathBuf> {
    match (scene, &parsed.sim) {
        (Some(s), _) => Ok(s.clone()),
        (None, Some(sim)) => Ok(file.parent().unwrap_or(Path::new(".")).join(&sim.scene)),
        (None, None) => anyhow::bail!(
            "{}: no `[sim] scene` in the file and no --scene given",
            file.display()
        ),
    }
}

/// Runs one trial on a fresh rig whose seed depends on the trial alone (slot 1 + 4·index +
/// kind), so a trial's outcome does not depend on which job or node ran it.
fn one_trial<F: RigFactory>(
    plan: &ScanPlan,
    factory: &F,
    spec: &TrialSpec,
) -> anyhow::Result<TrialRecord> {
    let slot = 1 + 4 * spec.index + spec.kind as usize;
    let mut rig = factory.make_slot(spec.freq_hz, slot)?;
    Ok(run_trial_steps(&mut rig, plan, spec, &mut |_, _| {})?)
}

pub fn run_trial(args: ScanTrialArgs) -> anyhow::Result<()> {
    let file = load_scan(&args.file, &Limits::lab())?;
    let mut plan = ScanPlan::from_file(&file)?;
    if args.no_early_decisions {
        plan = plan.without_early_decisions();
    }
    let spec: TrialSpec = serde_json::from_str(&args.spec).context("--spec")?;
    let rec = match args.backend {
        Backend::Serial => anyhow::bail!("scan-trial runs on the simulated backends only"),
        Backend::Synthetic => one_trial(&plan, &Synthetic, &spec)?,
        Backend::Sim => {
            let scene = scene_of(&args.file, args.scene.as_ref(), &file)?;
            let snapshots = file.sim.as_ref().map_or(2, |s| s.snapshots);
            let pool = file.sim.as_ref().and_then(|s| s.pool_every_s);
            let factory =
                crate::rig::sim::factory::layer_factory(&scene, snapshots, pool, args.seed)?;
            one_trial(&plan, &factory, &spec)?
        }
    };
    let text = serde_json::to_string(&rec)?;
    let tmp = args.out.with_extension("json.tmp");
    std::fs::write(&tmp, &text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &args.out).with_context(|| format!("writing {}", args.out.display()))?;
    println!("{text}");
    Ok(())
}

/// The Slurm executor for this scan: jobs run `shaker scan-trial` with the same file, backend,
/// seed and scene.
fn slurm_executor(args: &ScanArgs, file: &ScanFile) -> anyhow::Result<SlurmExecutor> {
    let settings = file.slurm.clone().unwrap_or_default();
    let abs = |p: &Path| std::fs::canonicalize(p).with_context(|| format!("{}", p.display()));
    let scan_file = abs(&args.file)?;
    let mut argv: Vec<String> = match &settings.command {
        Some(c) if !c.is_empty() => c.clone(),
        _ => vec![std::env::current_exe()?.display().to_string()],
    };
    argv.extend([
        "scan-trial".to_string(),
        scan_file.display().to_string(),
        "--backend".into(),
        args.backend.name().into(),
        "--seed".into(),
        args.seed.to_string(),
    ]);
    if let Some(s) = &args.scene {
        argv.extend(["--scene".into(), abs(s)?.display().to_string()]);
    }
    if args.no_early_decisions {
        argv.push("--no-early-decisions".into());
    }
    let workdir = crate::jobs::slurm::workdir_for(&scan_file, &file.name, &settings);
    let job_name = format!("shaker-{}-{}", file.name, std::process::id());
    Ok(SlurmExecutor::new(
        settings,
        Limits::lab(),
        workdir,
        argv,
        job_name,
    )?)
}

fn run_with<F: RigFactory>(
    plan: &ScanPlan,
    factory: &F,
    observer: &CliObserver,
    opts: &ScanOptions,
) -> anyhow::Result<ScanResult> {
    Ok(run_scan(plan, factory, observer, opts)?)
}

pub fn run(args: ScanArgs) -> anyhow::Result<()> {
    let wall = Instant::now();
    if args.backend == Backend::Serial {
        return run_serial(&args, wall);
    }
    if args.config.is_some() {
        anyhow::bail!(
            "--config is the instruments' config: it goes with --backend serial (the simulated \
             backends take their scene from the file's [sim] section or --scene)"
        );
    }
    // File errors already name file:line and field; limits are checked against the lab's
    // here and against the chosen rig's in run_scan, before anything moves.
    let mut file = load_scan(&args.file, &Limits::lab())?;
    if let Some(k) = args.trials_per_round {
        anyhow::ensure!(k >= 1, "--trials-per-round must be ≥ 1, got {k}");
        file.search.trials_per_round = k;
    }
    let mut plan = ScanPlan::from_file(&file)?;
    if args.no_early_decisions {
        plan = plan.without_early_decisions();
    }
    let finished = match &args.journal {
        Some(p) => read_journal(p)?,
        None => Vec::new(),
    };
    // The journal is rewritten with the trials it holds (a torn last line from a crash is
    // dropped, not appended to), then appended as the daemon's trial journals are.
    let journal = match &args.journal {
        Some(p) => {
            let held = finished
                .iter()
                .map(serde_json::to_value)
                .collect::<Result<Vec<_>, _>>()?;
            Some(Mutex::new(
                TrialsFile::start(p, &held).map_err(anyhow::Error::msg)?,
            ))
        }
        None => None,
    };
    let observer = CliObserver {
        journal,
        error: Mutex::new(None),
        progress: ScanProgress::new(&plan),
    };
    let workers = args.workers.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    // A rig per threshold search: the a_c and a_l searches of a frequency run in parallel.
    let opts = ScanOptions {
        workers,
        finished,
        rig_per_threshold: true,
    };
    let result = match (args.executor, args.backend) {
        (_, Backend::Serial) => anyhow::bail!("--backend serial runs through the daemon"),
        (Executor::Slurm, _) => {
            let exec = slurm_executor(&args, &file)?;
            crate::jobs::slurm::cancel_on_signal(exec.live_jobs());
            run_scan_on(&plan, &exec, &observer, &opts)?
        }
        (Executor::Local, Backend::Synthetic) => run_with(&plan, &Synthetic, &observer, &opts)?,
        (Executor::Local, Backend::Sim) => {
            let scene = scene_of(&args.file, args.scene.as_ref(), &file)?;
            let snapshots = file.sim.as_ref().map_or(2, |s| s.snapshots);
            let pool = file.sim.as_ref().and_then(|s| s.pool_every_s);
            let factory =
                crate::rig::sim::factory::layer_factory(&scene, snapshots, pool, args.seed)?;
            run_with(&plan, &factory, &observer, &opts)?
        }
    };
    observer.progress.finish();
    if let Ok(Some(e)) = observer.error.lock().map(|e| e.clone()) {
        anyhow::bail!("journal write failed: {e}");
    }
    report(&args, &result, wall, Vec::new())
}

/// The output dir: `--out`, else `results/<scan name>/` unless only JSON is asked for.
fn out_dir(args: &ScanArgs, name: &str) -> Option<PathBuf> {
    match (&args.out, args.json) {
        (Some(dir), _) => Some(dir.clone()),
        (None, false) => Some(Path::new("results").join(name)),
        (None, true) => None,
    }
}

/// `--backend serial`: the file on the instruments of `--config`, through the daemon's scan job.
fn run_serial(args: &ScanArgs, wall: Instant) -> anyhow::Result<()> {
    let not_here = |flag: &str, why: &str| -> anyhow::Result<()> {
        anyhow::bail!("{flag} does not go with --backend serial: {why}")
    };
    if args.journal.is_some() {
        not_here(
            "--journal",
            "the daemon journals every trial in its data dir (runs/<run>.trials.jsonl); resume an \
             interrupted run there with `shaker submit --resume RUN`",
        )?;
    }
    if args.executor == Executor::Slurm {
        not_here("--executor slurm", "the trials run on the one rig")?;
    }
    if args.scene.is_some() {
        not_here("--scene", "the instruments film the real layer")?;
    }
    if args.workers.is_some() {
        not_here(
            "--workers",
            "the trials run one after another on the one rig",
        )?;
    }
    if args.trials_per_round.is_some() {
        not_here(
            "--trials-per-round",
            "the daemon runs the file as written (set the file's [search] instead)",
        )?;
    }
    if args.no_early_decisions {
        not_here(
            "--no-early-decisions",
            "the daemon runs the file as written (set the file's [early] instead)",
        )?;
    }
    let (cfg_path, config) = lab::serial_config(args.config.as_deref())?;
    // The daemon's own parse and checks, before it is started: nothing moves if they fail.
    let text = std::fs::read_to_string(&args.file)
        .with_context(|| format!("cannot read {}", args.file.display()))?;
    let name = args.file.display().to_string();
    let job = ScanProtocol::parse(&text, &name).map_err(anyhow::Error::msg)?;
    job.check(config.safety.max_gamma_g)
        .map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
    job.check_backend(&config.backend)
        .map_err(|e| anyhow::anyhow!("{}: {e}", cfg_path.display()))?;
    let out = out_dir(args, &job.plan.name);
    let parent = out
        .clone()
        .unwrap_or_else(|| Path::new("results").join(&job.plan.name));
    let progress = ScanProgress::new(&job.plan);
    let run = lab::run_on_instruments(&cfg_path, &args.file, args.seed, &parent, |e| {
        if let Event::TrialFinished { record, .. } = e
            && let Ok(t) = serde_json::from_value::<TrialRecord>(record.clone())
        {
            tracing::info!(
                freq_hz = t.freq_hz,
                kind = ?t.kind,
                index = t.index,
                accel_g = ?t.accel_g,
                positive = t.positive,
                "trial"
            );
            progress.event(&ScanEvent::TrialOutcome(&t));
        }
    });
    progress.finish();
    let run = run?;
    let recording = run.recording.clone();
    let results = run.completed()?;
    let result: ScanResult =
        serde_json::from_value(results.clone()).context("the daemon's scan result")?;
    let written: Vec<PathBuf> = recording.iter().map(PathBuf::from).collect();
    if args.json {
        for p in &written {
            eprintln!("recording: {}", p.display());
        }
    }
    report(args, &result, wall, written)
}

/// Writes the outputs and prints the table (or the JSON) of a finished scan; `recorded` are
/// files written elsewhere (the instruments' recording), listed after the outputs.
fn report(
    args: &ScanArgs,
    result: &ScanResult,
    wall: Instant,
    recorded: Vec<PathBuf>,
) -> anyhow::Result<()> {
    let out = out_dir(args, &result.name);
    let mut written = Vec::new();
    if let Some(dir) = &out {
        written = write_outputs(result, dir)
            .with_context(|| format!("writing results to {}", dir.display()))?;
        for p in &written {
            tracing::info!(path = %p.display(), "wrote");
        }
    }
    written.extend(recorded);
    if args.json {
        let mut v = serde_json::to_value(ScanJson::from(result))?;
        if let Some(o) = v.as_object_mut() {
            o.insert("seed".into(), args.seed.into());
            o.insert("wall_time_s".into(), wall.elapsed().as_secs_f64().into());
        }
        super::output::print_json(&v)?;
    } else {
        print!("{}", table(result));
        println!("  wall time {:.1} s", wall.elapsed().as_secs_f64());
        for p in &written {
            println!("  wrote {}", p.display());
        }
    }
    Ok(())
}

/// The result as a table: a_l and a_c with their 95 % intervals and trial counts per frequency,
/// and, when a simulated camera decided, the ground truth's thresholds from the same trials and
/// how many of its verdicts differed.
fn table(result: &ScanResult) -> String {
    use std::fmt::Write as _;
    let mut t = String::new();
    let _ = writeln!(t, "{}: {} frequencies", result.name, result.results.len());
    let _ = writeln!(
        t,
        "  f (Hz)   a_l (g) [95 %]            n    a_c (g) [95 %]            n"
    );
    let conv = |c: bool| if c { ' ' } else { '*' };
    for r in &result.results {
        let _ = writeln!(
            t,
            "  {:6.1}   {:.4} [{:.4}, {:.4}]{} {:3}    {:.4} [{:.4}, {:.4}]{} {:3}",
            r.freq_hz,
            r.a_l.estimate,
            r.a_l.ci95[0],
            r.a_l.ci95[1],
            conv(r.a_l.converged),
            r.a_l.trials,
            r.a_c.estimate,
            r.a_c.ci95[0],
            r.a_c.ci95[1],
            conv(r.a_c.converged),
            r.a_c.trials
        );
    }
    if result
        .results
        .iter()
        .any(|r| !(r.a_l.converged && r.a_c.converged))
    {
        let _ = writeln!(t, "  * not converged (the search stopped at its trial cap)");
    }
    if result
        .results
        .iter()
        .any(|r| r.a_l_truth.is_some() || r.a_c_truth.is_some())
    {
        let _ = writeln!(
            t,
            "  decided by the camera; the ground truth on the same trials (disagreeing trials):"
        );
        for r in &result.results {
            let cell = |c: &Option<shaker_protocols::truth_check::TruthComparison>| match c {
                Some(c) => format!(
                    "{:.4} [{:.4}, {:.4}]  {:2}/{:<3}",
                    c.truth_estimate.estimate,
                    c.truth_estimate.ci95[0],
                    c.truth_estimate.ci95[1],
                    c.disagreements,
                    c.trials
                ),
                None => format!("{:<32}", "-"),
            };
            let _ = writeln!(
                t,
                "  {:6.1}   {}    {}",
                r.freq_hz,
                cell(&r.a_l_truth),
                cell(&r.a_c_truth)
            );
        }
    }
    match result.f_t_hz {
        Some(f) => {
            let _ = writeln!(t, "  f_t ≈ {f:.1} Hz");
        }
        None => {
            let _ = writeln!(t, "  f_t: not bracketed");
        }
    }
    t
}
