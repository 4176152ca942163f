//! `shaker daemon`.

#[derive(Debug, clap::Args)]
pub struct DaemonArgs {}

pub fn run(_args: DaemonArgs) -> anyhow::Result<()> {
    anyhow::bail!("`shaker daemon` is not implemented yet")
}
