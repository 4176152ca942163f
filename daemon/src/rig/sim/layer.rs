//! What the simulated rig needs from a bead layer, and the bead layer's answer.

use shaker_sim::plate::HarmonicPlate;

/// What the simulated rig needs from a bead layer (implemented by `shaker_sim::layer::Layer`).
pub trait SimLayer: Clone + Send {
    /// Drives the plate with an explicit waveform (times on the layer's own clock).
    fn set_plate_motion(&mut self, plate: HarmonicPlate);
    /// Ideal drive (the scene's own non-idealities); 0 g = off.
    fn set_drive(&mut self, freq_hz: f64, accel_g: f64);
    fn advance(&mut self, dt_s: f64);
    fn time_s(&self) -> f64;
    fn perturb_near(&mut self, x_cm: f64, y_cm: f64, speed_m_per_s: f64);
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn moving_count(&self) -> usize;
    fn bead_diameter_m(&self) -> f64;
    /// Bead centres (m from the plate centre), for the camera; a layer without positions
    /// cannot be filmed.
    fn positions_m(&self) -> &[[f64; 3]] {
        &[]
    }
    /// Plate radius (m), for the camera; 0 = unknown (cannot be filmed).
    fn plate_radius_m(&self) -> f64 {
        0.0
    }
    /// Replaces the layer's random stream (a quench pool reseeds each rig's copy of a shared
    /// gas); a layer without one ignores it.
    fn reseed(&mut self, seed: u64) {
        let _ = seed;
    }
    /// Why the layer can no longer advance (an engine stall), if it cannot.
    fn fault(&self) -> Option<String> {
        None
    }
}

impl SimLayer for shaker_sim::layer::Layer {
    fn set_plate_motion(&mut self, plate: HarmonicPlate) {
        shaker_sim::layer::Layer::set_plate_motion(self, plate)
    }
    fn set_drive(&mut self, freq_hz: f64, accel_g: f64) {
        shaker_sim::layer::Layer::set_drive(self, freq_hz, accel_g)
    }
    fn advance(&mut self, dt_s: f64) {
        shaker_sim::layer::Layer::advance(self, dt_s)
    }
    fn time_s(&self) -> f64 {
        shaker_sim::layer::Layer::time_s(self)
    }
    fn perturb_near(&mut self, x_cm: f64, y_cm: f64, speed_m_per_s: f64) {
        let _ = shaker_sim::layer::Layer::perturb_near(self, x_cm, y_cm, speed_m_per_s);
    }
    fn len(&self) -> usize {
        shaker_sim::layer::Layer::len(self)
    }
    fn moving_count(&self) -> usize {
        shaker_sim::layer::Layer::moving_count(self)
    }
    fn bead_diameter_m(&self) -> f64 {
        shaker_sim::layer::Layer::bead_diameter_m(self)
    }
    fn positions_m(&self) -> &[[f64; 3]] {
        shaker_sim::layer::Layer::positions_m(self)
    }
    fn plate_radius_m(&self) -> f64 {
        shaker_sim::layer::Layer::plate_radius_m(self)
    }
    fn reseed(&mut self, seed: u64) {
        shaker_sim::layer::Layer::reseed(self, seed)
    }
    fn fault(&self) -> Option<String> {
        shaker_sim::layer::Layer::stall(self).map(|e| e.to_string())
    }
}
