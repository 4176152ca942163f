//! The `shaker` command line: simulator commands, scans, the daemon and its client.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub mod api;
pub mod camera;
pub mod client;
pub mod daemon_cmd;
pub mod front;
pub mod growth;
pub mod output;
pub mod plot;
pub mod progress;
pub mod scan;
pub mod sim_bead;
pub mod sim_control;
pub mod sim_crystal;
pub mod sim_front;
pub mod sim_instruments;
pub mod sim_layer;
pub mod token;

/// shaker: runs a vibrated-granular-layer experiment, or its simulator.
#[derive(Debug, Parser)]
#[command(name = "shaker", version, about, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run parts of the experiment against the built-in simulator, in virtual time.
    #[command(subcommand)]
    Sim(SimCommand),
    /// Run a hysteresis scan (a protocol file) and report a_l(f), a_c(f).
    Scan(scan::ScanArgs),
    /// Run one trial of a scan and write its record (what a Slurm job step of `scan --executor
    /// slurm` runs).
    #[command(hide = true)]
    ScanTrial(scan::ScanTrialArgs),
    /// Measure the front velocity β at (f, Γ) points from a protocol file, through the camera.
    Front(front::FrontProtocolArgs),
    /// Growth laws of the gas region (A(t) power law, dA/dt vs P, β(Γ) fits) from `shaker front --json` outputs.
    Growth(growth::GrowthArgs),
    /// Run the shaker service.
    Daemon(daemon_cmd::DaemonArgs),
    /// The rig's GenICam camera: snapshots for focusing and lighting, scale calibration.
    #[command(subcommand)]
    Camera(camera::CameraCommand),
    /// The daemon's API tokens (the credential on its TCP listener): show or rotate.
    #[command(subcommand)]
    Token(token::TokenCommand),
    /// The daemon's control API: `shaker api schema` prints its JSON Schema (docs/api.md).
    #[command(subcommand)]
    Api(api::ApiCommand),
    #[command(flatten)]
    Client(client::ClientCommand),
}

#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Hold a target acceleration with the feedback loop on the simulated shaker.
    Control(sim_control::ControlArgs),
    /// Simulate the paper's single bouncing bead.
    Bead(sim_bead::BeadArgs),
    /// Mean bead energy against perturbation rate (the paper's Fig. 7).
    EnergyCurve(sim_bead::EnergyCurveArgs),
    /// Simulate the bead layer.
    Layer(sim_layer::LayerArgs),
    /// Measure the front velocity from simulated camera frames.
    Front(sim_front::FrontArgs),
    /// Ramp Γ along a path and watch the crystalline phase (ψ6 of beads at rest).
    Crystal(sim_crystal::CrystalArgs),
    /// Average camera frames of the layer at Γ (the paper's Fig. 8).
    Average(sim_crystal::AverageArgs),
    /// Run emulated serial instruments on pseudo-terminals.
    Instruments(sim_instruments::InstrumentsArgs),
}

/// Parses the command line, runs the command and maps errors to a non-zero exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    init_tracing();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Sim(sim) => match sim {
            SimCommand::Control(a) => sim_control::run(a),
            SimCommand::Bead(a) => sim_bead::run_bead(a),
            SimCommand::EnergyCurve(a) => sim_bead::run_energy_curve(a),
            SimCommand::Layer(a) => sim_layer::run(a),
            SimCommand::Front(a) => sim_front::run(a),
            SimCommand::Crystal(a) => sim_crystal::run(a),
            SimCommand::Average(a) => sim_crystal::run_average(a),
            SimCommand::Instruments(a) => sim_instruments::run(a),
        },
        Command::Scan(a) => scan::run(a),
        Command::ScanTrial(a) => scan::run_trial(a),
        Command::Front(a) => front::run(a),
        Command::Growth(a) => growth::run(a),
        Command::Daemon(a) => daemon_cmd::run(a),
        Command::Camera(c) => camera::run(c),
        Command::Token(c) => token::run(c),
        Command::Api(c) => api::run(c),
        Command::Client(c) => client::run(c),
    }
}

/// Logs go to stderr so that `--json` output on stdout stays machine-readable.
/// `RUST_LOG` overrides the default level (warn).
fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}
