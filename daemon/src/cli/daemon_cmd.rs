//! `shaker daemon --config shaker.toml`: runs the service until SIGINT/SIGTERM.

use std::path::PathBuf;

use anyhow::Context;

use crate::service::config::Config;

#[derive(Debug, clap::Args)]
pub struct DaemonArgs {
    /// The configuration file (TOML). Without it the defaults apply: simulated backend, data in
    /// ./shaker-data, socket ./shaker-data/shaker.sock (mode 0600).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Stop (as on SIGTERM: drive to 0, recording closed) when the process PID, which started
    /// this daemon, ends: `shaker scan|front --backend serial` start their daemon so.
    #[arg(long, value_name = "PID", hide = true)]
    pub exit_with_parent: Option<i32>,
}

pub fn run(args: DaemonArgs) -> anyhow::Result<()> {
    if let Some(pid) = args.exit_with_parent {
        rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM))
            .context("asking for SIGTERM when the parent ends")?;
        // The parent may have ended before the request: then it is not our parent any more.
        if rustix::process::getppid().map(|p| p.as_raw_pid()) != Some(pid) {
            anyhow::bail!("the process that started this daemon (pid {pid}) has ended");
        }
    }
    let (config, text) = match &args.config {
        Some(path) => {
            let config = Config::from_file(path)?;
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            (config, text)
        }
        None => (Config::default(), String::new()),
    };
    crate::service::daemon::run_daemon(config, text, crate::jobs::catalog())?;
    Ok(())
}
