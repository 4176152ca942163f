//! `shaker scan`.

#[derive(Debug, clap::Args)]
pub struct ScanArgs {}

pub fn run(_args: ScanArgs) -> anyhow::Result<()> {
    anyhow::bail!("`shaker scan` is not implemented yet")
}
