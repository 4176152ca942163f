//! `[backend] kind = "serial"`: the instrument backend's settings (which instrument drives the
//! amplifier, the update interval, the SR830, generator and perturber links).
//!
//! ```toml
//! # shaker.toml: point the daemon at the instruments (or at `shaker sim instruments`' links)
//! [safety]
//! watchdog_ms = 5000          # above attempts × timeout + off_retry_s
//! [backend]
//! kind = "serial"
//! drive = "fgen"              # or "sr830_sine"
//! update_interval_s = 0.1
//! [backend.sr830]
//! accel_v_per_g = 0.1
//! time_constant_s = 0.01
//! [backend.sr830.link]        # RS-232; or kind = "prologix" with path/address + gpib_address
//! path = "/dev/ttyUSB0"       # timeout_ms, retries, reconnect_ms, baud_rate optional
//! [backend.fgen.link]         # the 33220A has LAN, USB and GPIB, no RS-232
//! kind = "tcp"
//! address = "192.168.1.20:5025"
//! [backend.perturber.link]    # omit the table for no perturber
//! path = "/dev/ttyUSB1"
//! [backend.control]           # the loop's limits on this rig (shaker_control::ControlConfig)
//! plausible_gain_g_per_volt = [0.2, 10.0]
//! max_drive_volts = 4.0
//! ```
//!
//! Link kinds and their keys: `shaker_drivers::serial::link`; wiring and front-panel checks:
//! docs/instruments.md.

use serde::{Deserialize, Serialize};
use shaker_control::ControlConfig;
use shaker_drivers::serial::{FunctionGeneratorConfig, SerialPerturberConfig, Sr830Config};

/// Which instrument drives the power amplifier.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum DriveChoice {
    /// The function generator (`OUTP OFF` is a true 0 V).
    #[default]
    Fgen,
    /// The SR830's sine output (its minimum is 4 mV rms: see `shaker_drivers::serial::sr830`).
    Sr830Sine,
}

/// `[backend] kind = "serial"`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SerialBackendConfig {
    pub drive: DriveChoice,
    /// Time between control updates, s; at least ~5 lock-in time constants so each reading
    /// reflects the drive of the previous update.
    pub update_interval_s: f64,
    pub sr830: Sr830Config,
    pub fgen: FunctionGeneratorConfig,
    /// No perturber: `perturb` steps are refused.
    pub perturber: Option<SerialPerturberConfig>,
    /// The control loop's settings (`[backend.control]`: limits, ramp, bands, loop check; see
    /// `shaker_control::ControlConfig`). Its frequency and target are set per drive and its
    /// window is the update interval.
    pub control: ControlConfig,
    /// How long to keep trying to switch the drive off after a fault, s.
    pub off_retry_s: f64,
    /// `[backend.camera]`: the GenICam camera filming the plate (see docs/camera.md); none: the
    /// rig cannot observe the layer.
    pub camera: Option<shaker_drivers::genicam::CameraBackendConfig>,
}

impl Default for SerialBackendConfig {
    fn default() -> Self {
        Self {
            drive: DriveChoice::Fgen,
            update_interval_s: 0.1,
            sr830: Sr830Config {
                time_constant_s: 0.01,
                ..Sr830Config::default()
            },
            fgen: FunctionGeneratorConfig::default(),
            perturber: None,
            control: ControlConfig::default(),
            off_retry_s: 3.0,
            camera: None,
        }
    }
}

impl SerialBackendConfig {
    /// Checks the numbers before anything is opened; errors name the field.
    pub fn validate(&self) -> Result<(), String> {
        if let Some(shaker_drivers::genicam::CameraBackendConfig::Genicam(c)) = &self.camera {
            c.validate().map_err(|e| e.to_string())?;
        }
        let tc = self.sr830.time_constant_s;
        if !(self.update_interval_s.is_finite() && self.update_interval_s >= 3.0 * tc) {
            return Err(format!(
                "backend.update_interval_s = {} s: must be ≥ 3 lock-in time constants ({} s)",
                self.update_interval_s,
                3.0 * tc
            ));
        }
        let mut control = self.control.clone();
        control.min_window_s = self.update_interval_s;
        control
            .validate()
            .map_err(|e| format!("backend.control: {e}"))?;
        if !(self.off_retry_s >= 0.0 && self.off_retry_s.is_finite()) {
            return Err(format!(
                "backend.off_retry_s = {}: must be ≥ 0",
                self.off_retry_s
            ));
        }
        self.sr830.link.validate("backend.sr830.link")?;
        if self.drive == DriveChoice::Fgen {
            self.fgen.link.validate("backend.fgen.link")?;
        }
        if let Some(p) = &self.perturber {
            p.link.validate("backend.perturber.link")?;
        }
        Ok(())
    }
}
