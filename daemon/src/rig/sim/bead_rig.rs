//! The bead layer on the guarded simulated shaker: the rig a run gets on the simulated backend
//! with `[backend] layer = "beads"` (the default). Every observation is recorded with the true
//! gas region (`/camera/phase`); one through the camera (`observable = "phase_detector"`) also
//! carries the crystal seen in the same two frames (`crystal`: fraction, region count, area,
//! largest region, mean |ψ6| and fraction at rest). The rig's own loop aborting, or a drive it
//! refused, is recorded as a safety action.

use serde_json::{Value, json};
use shaker_protocols::rig::{CrystalObservation, Observation, Rig, RigError};
use shaker_protocols::steps::{Limits, Observable, PerturbKick, Quench};
use shaker_sim::camera::{GasRegionSpec, Snapshot, true_gas_region};
use shaker_sim::layer::Layer;

use super::SimRig;
use super::guarded::SimInstruments;
use crate::service::guard::GuardedShaker;
use crate::service::sink::{RecItem, Sink};
use crate::service::types::Event;

/// The bead layer on the guarded simulated shaker (see the module docs).
pub struct BeadRig {
    rig: SimRig<Layer, GuardedShaker<SimInstruments>>,
    sink: Sink,
    gas: GasRegionSpec,
}

impl BeadRig {
    pub fn new(rig: SimRig<Layer, GuardedShaker<SimInstruments>>, sink: Sink) -> Self {
        Self {
            rig,
            sink,
            gas: GasRegionSpec::default(),
        }
    }

    pub fn layer(&self) -> &Layer {
        self.rig.layer()
    }

    /// Maps the simulated rig's error: a stop by the guard is an abort with the guard's
    /// reason; the rig's own loop aborting (band, saturation, missing samples) is recorded as
    /// a safety action here, as the set-point law records it.
    fn fault(&mut self, e: RigError) -> RigError {
        if let Some(stop) = self.rig.plant().stopped() {
            return RigError::Aborted(stop.reason());
        }
        if let RigError::Interlock(reason) = &e {
            let sh = self.rig.plant_mut();
            sh.target().set_gamma_g(0.0);
            sh.publish_drive_state(0.0);
            let update = sh.updates();
            // The loop's own abort, or a drive the rig refused (limits): both switch off.
            let kind = if reason.starts_with("control loop aborted") {
                "loop_abort"
            } else {
                "interlock"
            };
            self.sink.event(Event::Safety {
                uid: Some(self.sink.uid().to_owned()),
                kind: kind.into(),
                reason: reason.clone(),
                update: Some(update),
                estop: None,
            });
        }
        e
    }
}

impl Rig for BeadRig {
    fn limits(&self) -> Limits {
        self.rig.limits()
    }
    fn time_s(&self) -> f64 {
        self.rig.time_s()
    }
    fn commanded_accel_g(&self) -> f64 {
        self.rig.commanded_accel_g()
    }
    fn commanded_freq_hz(&self) -> f64 {
        self.rig.commanded_freq_hz()
    }
    fn set_drive(&mut self, freq_hz: f64, accel_g: f64) -> Result<(), RigError> {
        self.rig
            .set_drive(freq_hz, accel_g)
            .map_err(|e| self.fault(e))
    }
    fn advance(&mut self, dt_s: f64) -> Result<(), RigError> {
        self.rig.advance(dt_s).map_err(|e| self.fault(e))
    }
    fn perturb(&mut self, kick: &PerturbKick) -> Result<(), RigError> {
        publish_kick(&self.sink, kick);
        self.rig.perturb(kick).map_err(|e| self.fault(e))
    }
    fn observe(&mut self, what: Observable) -> Result<Observation, RigError> {
        let (o, crystal) = match what {
            Observable::PhaseDetector => {
                let (o, c) = self
                    .rig
                    .observe_phase_and_crystal()
                    .map_err(|e| self.fault(e))?;
                (o, Some(c))
            }
            Observable::GroundTruth => (self.rig.observe(what).map_err(|e| self.fault(e))?, None),
        };
        let layer = self.rig.layer();
        let moving: Vec<bool> = (0..layer.len()).map(|i| layer.is_moving(i)).collect();
        let truth = true_gas_region(
            &[Snapshot {
                positions_m: layer.positions_m(),
                moving: &moving,
            }],
            layer.bead_diameter_m(),
            layer.plate_radius_m(),
            &self.gas,
        );
        let mut value = serde_json::to_value(o).unwrap_or(Value::Null);
        if let Value::Object(m) = &mut value {
            m.insert(
                "true_gas".into(),
                serde_json::to_value(truth).unwrap_or(Value::Null),
            );
            m.insert("moving_beads".into(), json!(layer.moving_count()));
            m.insert("beads".into(), json!(layer.len()));
            if let Some(c) = crystal {
                m.insert("crystal".into(), crystal_json(&c));
            }
        }
        self.sink.record(RecItem::Phase { t_s: o.t_s, value });
        Ok(o)
    }
    fn observe_crystal(&mut self, what: Observable) -> Result<CrystalObservation, RigError> {
        self.rig.observe_crystal(what).map_err(|e| self.fault(e))
    }
    fn ramp_step_s(&self) -> f64 {
        self.rig.ramp_step_s()
    }
    fn quench(&mut self, q: &Quench) -> Result<(), RigError> {
        self.rig.quench(q).map_err(|e| self.fault(e))
    }
    fn hold_until_at_target(&mut self, max_s: f64) -> Result<(), RigError> {
        self.rig
            .hold_until_at_target(max_s)
            .map_err(|e| self.fault(e))
    }
}

/// The crystal as `/camera/phase` carries it (`shaker.PhaseMeasurement`'s `value.crystal`; the
/// observation's time is the message's).
pub fn crystal_json(c: &CrystalObservation) -> Value {
    json!({
        "crystal_fraction": c.crystal_fraction,
        "regions": c.regions,
        "area_cm2": c.area_cm2,
        "largest_region_beads": c.largest_region_beads,
        "mean_abs_psi6": c.mean_abs_psi6,
        "at_rest_fraction": c.at_rest_fraction,
    })
}

/// Publishes a kick as a step event (before it is given).
pub fn publish_kick(sink: &Sink, kick: &PerturbKick) {
    sink.event(Event::Step {
        uid: sink.uid().to_owned(),
        step: format!(
            "kick at ({:.1}, {:.1}) cm, {:.2} m/s",
            kick.x_cm, kick.y_cm, kick.speed_m_per_s
        ),
        trial: None,
    });
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::time::Duration;

    use shaker_sim::shaker::{ShakerParams, SimShaker};

    use super::*;
    use crate::rig::sim::config::SimRigConfig;
    use crate::service::guard::{GuardLimits, RunFlags, Target};
    use crate::service::sink::RecMsg;
    use crate::service::topics::shaker_schema;
    use crate::service::watchdog::Heartbeat;

    /// The `/camera/phase` values recorded so far.
    fn phases(rx: &std::sync::mpsc::Receiver<RecMsg>) -> Vec<Value> {
        rx.try_iter()
            .filter_map(|m| match m {
                RecMsg::Item(RecItem::Phase { value, .. }) => Some(value),
                _ => None,
            })
            .collect()
    }

    /// Through the camera the phase message carries the crystal of the same two frames, its
    /// fields as the channel's schema requires them; through the truth it carries none. The
    /// layer (the small scene's beads on a 3.5 cm plate, placed at rest, drive off) does not
    /// move, so the camera sees (nearly) every bead at rest, and a second look through
    /// `observe_crystal` finds the same crystal to within the sensor noise.
    #[test]
    fn the_phase_message_carries_the_crystal_when_the_camera_looks() {
        let small = include_str!("../../../../scenes/small.toml");
        assert!(small.contains("radius_cm = 5.3"));
        let text = small.replace("radius_cm = 5.3", "radius_cm = 3.5");
        let scene = Layer::new(&shaker_sim::layer::Scene::from_toml_str(&text).unwrap(), 1);
        let (hub, _hub_rx) = tokio::sync::mpsc::unbounded_channel();
        let (rec, rec_rx) = std::sync::mpsc::channel();
        let sink = Sink::new("crystal".into(), hub, rec);
        let guarded = GuardedShaker::new(
            SimShaker::new(ShakerParams::default(), 1).unwrap(),
            Arc::new(RunFlags::default()),
            Arc::new(Heartbeat::new(Duration::from_secs(60))),
            sink.clone(),
            Arc::new(Target::default()),
            GuardLimits {
                band_fraction: 0.1,
                band_updates: 3,
                accel_every: 1,
            },
            None,
        );
        let sim = SimRig::with_plant(guarded, move |_| scene.clone(), SimRigConfig::default(), 1)
            .unwrap();
        let mut rig = BeadRig::new(sim, sink);

        rig.observe(Observable::GroundTruth).unwrap();
        let v = phases(&rec_rx);
        assert_eq!(v.len(), 1);
        assert!(v[0].get("crystal").is_none(), "{}", v[0]);

        rig.observe(Observable::PhaseDetector).unwrap();
        let v = phases(&rec_rx);
        assert_eq!(v.len(), 1);
        let c = &v[0]["crystal"];
        let schema = shaker_schema("shaker.PhaseMeasurement");
        let spec = &schema["properties"]["value"]["properties"]["crystal"];
        let fields = spec["properties"].as_object().unwrap();
        for k in spec["required"].as_array().unwrap() {
            let k = k.as_str().unwrap();
            let x = &c[k];
            let ty = fields[k]["type"].as_str().unwrap();
            let ok = match ty {
                "integer" => x.is_u64(),
                _ => x.as_f64().is_some_and(|f| {
                    f >= fields[k]["minimum"].as_f64().unwrap_or(f64::NEG_INFINITY)
                        && f <= fields[k]["maximum"].as_f64().unwrap_or(f64::INFINITY)
                }),
            };
            assert!(ok, "{k} = {x} is not a valid {ty}: {c}");
        }
        assert_eq!(c.as_object().unwrap().len(), fields.len(), "{c}");
        let at_rest = c["at_rest_fraction"].as_f64().unwrap();
        assert!(at_rest > 0.95, "a still layer: {c}");
        let again = rig.observe_crystal(Observable::PhaseDetector).unwrap();
        let f = c["crystal_fraction"].as_f64().unwrap();
        assert!(
            (again.crystal_fraction - f).abs() < 0.02,
            "{again:?} vs {c}"
        );
        eprintln!("recorded crystal {c}; again {again:?}");
    }
}
