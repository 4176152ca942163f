//! The simulated rigs of a scan (`shaker scan --backend sim`).

use std::sync::Arc;

use shaker_protocols::rig::RigError;
use shaker_protocols::scan::RigFactory;
use shaker_protocols::steps::Limits;

use super::config::SimRigConfig;
use super::layer::SimLayer;
use super::{LayerMaker, QuenchCache, SimRig};

/// Makes [`SimRig`]s; a rig's seed depends on the scan seed and the frequency only, so results
/// do not depend on which worker ran what. Rigs of one factory share their simulated quenches
/// (a quench depends only on the seed and its settings): the a_l and a_c rigs of a frequency
/// quench once between them.
pub struct SimRigFactory<L: SimLayer> {
    make_layer: LayerMaker<L>,
    quench_cache: QuenchCache<L>,
    pub cfg: SimRigConfig,
    pub seed: u64,
}

impl<L: SimLayer> SimRigFactory<L> {
    pub fn new(
        make_layer: impl Fn(u64) -> L + Send + Sync + 'static,
        cfg: SimRigConfig,
        seed: u64,
    ) -> Self {
        Self {
            make_layer: Arc::new(make_layer),
            quench_cache: Arc::default(),
            cfg,
            seed,
        }
    }
}

impl<L: SimLayer + 'static> RigFactory for SimRigFactory<L> {
    type Rig = SimRig<L>;

    fn limits(&self) -> Limits {
        self.cfg.limits
    }

    fn make(&self, freq_hz: f64) -> Result<SimRig<L>, RigError> {
        self.make_slot(freq_hz, 0)
    }

    /// Simulated rigs are free: every slot of a round gets one.
    fn rigs_per_search(&self) -> usize {
        usize::MAX
    }

    /// Slot s ≥ 1: a rig with a seed of its own (its own quenched snapshots, noise and
    /// perturbation jitter), so the trials of a round are independent draws.
    fn make_slot(&self, freq_hz: f64, slot: usize) -> Result<SimRig<L>, RigError> {
        let seed = self.slot_seed(freq_hz, slot);
        let mut rig = SimRig::with_maker(self.make_layer.clone(), self.cfg.clone(), seed)?;
        rig.quench_cache = Some(self.quench_cache.clone());
        // A pool's warm-up is shared by every rig of the frequency: slot 0's.
        rig.warm_seed = self.slot_seed(freq_hz, 0);
        Ok(rig)
    }
}

impl<L: SimLayer> SimRigFactory<L> {
    /// The seed of a frequency's rig of slot `slot`.
    fn slot_seed(&self, freq_hz: f64, slot: usize) -> u64 {
        self.seed
            .wrapping_mul(1_000_003)
            .wrapping_add((freq_hz * 1000.0).round() as u64)
            .wrapping_add((slot as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15))
    }
}

/// The scan backend `sim`: rigs on the bead layer of `scene_path`, quenching from `snapshots`
/// snapshots per frequency or, with `pool_every_s`, from a pool (see [`SimRigConfig`]).
pub fn layer_factory(
    scene_path: &std::path::Path,
    snapshots: usize,
    pool_every_s: Option<f64>,
    seed: u64,
) -> Result<SimRigFactory<shaker_sim::layer::Layer>, RigError> {
    let scene = shaker_sim::layer::Scene::from_file(scene_path)
        .map_err(|e| RigError::Simulation(format!("{}: {e}", scene_path.display())))?;
    if let Some(every) = pool_every_s
        && !(every.is_finite() && every > 0.0 && every <= 600.0)
    {
        return Err(RigError::Simulation(format!(
            "[sim] pool_every_s = {every}: must be in (0, 600] s"
        )));
    }
    let cfg = SimRigConfig {
        snapshots,
        pool_every_s,
        ..SimRigConfig::default()
    };
    Ok(SimRigFactory::new(
        move |s| shaker_sim::layer::Layer::new(&scene, s),
        cfg,
        seed,
    ))
}
