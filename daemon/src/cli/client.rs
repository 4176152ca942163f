//! `shaker submit|status|queue|pause|resume|abort|estop|history|watch`.

/// Commands that talk to a running daemon over its control socket.
#[derive(Debug, clap::Subcommand)]
pub enum ClientCommand {
    /// Show the daemon state.
    Status,
}

pub fn run(_cmd: ClientCommand) -> anyhow::Result<()> {
    anyhow::bail!("the daemon client is not implemented yet")
}
