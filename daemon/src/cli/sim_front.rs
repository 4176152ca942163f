//! `shaker sim front`.

#[derive(Debug, clap::Args)]
pub struct FrontArgs {}

pub fn run(_args: FrontArgs) -> anyhow::Result<()> {
    anyhow::bail!("`shaker sim front` is not implemented yet")
}
