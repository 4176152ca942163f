//! `shaker sim control`.

#[derive(Debug, clap::Args)]
pub struct ControlArgs {}

pub fn run(_args: ControlArgs) -> anyhow::Result<()> {
    anyhow::bail!("`shaker sim control` is not implemented yet")
}
