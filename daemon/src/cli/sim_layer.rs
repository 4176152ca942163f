//! `shaker sim layer`.

#[derive(Debug, clap::Args)]
pub struct LayerArgs {}

pub fn run(_args: LayerArgs) -> anyhow::Result<()> {
    anyhow::bail!("`shaker sim layer` is not implemented yet")
}
