//! `shaker sim instruments`.

#[derive(Debug, clap::Args)]
pub struct InstrumentsArgs {}

pub fn run(_args: InstrumentsArgs) -> anyhow::Result<()> {
    anyhow::bail!("`shaker sim instruments` is not implemented yet")
}
