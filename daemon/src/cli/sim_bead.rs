//! `shaker sim bead` and `shaker sim energy-curve`.

#[derive(Debug, clap::Args)]
pub struct BeadArgs {}

#[derive(Debug, clap::Args)]
pub struct EnergyCurveArgs {}

pub fn run_bead(_args: BeadArgs) -> anyhow::Result<()> {
    anyhow::bail!("`shaker sim bead` is not implemented yet")
}

pub fn run_energy_curve(_args: EnergyCurveArgs) -> anyhow::Result<()> {
    anyhow::bail!("`shaker sim energy-curve` is not implemented yet")
}
