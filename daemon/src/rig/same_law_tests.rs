//! One law on both backends: for the same demodulated readings, the instrument rig issues the
//! same drive commands as the simulated backend.
//!
//! The simulated side is the daemon's own path for it: [`SetpointLaw::update`] on the guarded
//! simulated shaker, the loop fed accelerometer blocks. Each block is one lock-in window (500
//! samples at 10 kS/s = 4 cycles at 80 Hz), so demodulating each block on its own gives the
//! readings the loop saw. Those readings are then replayed, as a lock-in would deliver them,
//! into the instrument rig ([`SerialRig`] over the guard, the loop fed through
//! `update_demodulated`). Every amplitude command the two send to their instruments must agree
//! bit for bit: one law, not two that happen to be close.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use shaker_control::{ControlConfig, DemodReading, Demodulator};
use shaker_drivers::error::BasicError;
use shaker_drivers::{AccelBlock, Accelerometer, DriveSource, ErrorKind, PerturbKick};
use shaker_protocols::rig::Rig;
use shaker_sim::shaker::{ShakerParams, SimShaker};

use crate::rig::instruments::LabInstruments;
use crate::rig::serial::SerialRig;
use crate::rig::setpoint::{LockInReadings, SetpointLaw};
use crate::service::guard::{GuardLimits, GuardedShaker, RunFlags, Target};
use crate::service::sink::{RecMsg, Sink};
use crate::service::types::Event;
use crate::service::watchdog::Heartbeat;

/// The amplitude commands an instrument received.
type Commands = Arc<Mutex<Vec<f64>>>;

/// The simulated shaker, its amplitude commands and its blocks recorded.
struct Recorded {
    inner: SimShaker,
    commands: Commands,
    blocks: Arc<Mutex<Vec<AccelBlock>>>,
}

impl DriveSource for Recorded {
    type Error = BasicError;
    fn set_frequency_hz(&mut self, f: f64) -> Result<(), BasicError> {
        self.inner.set_frequency_hz(f)
    }
    fn set_amplitude_volts(&mut self, v: f64) -> Result<(), BasicError> {
        self.commands.lock().unwrap().push(v);
        self.inner.set_amplitude_volts(v)
    }
    fn set_output(&mut self, on: bool) -> Result<(), BasicError> {
        self.inner.set_output(on)
    }
    fn max_amplitude_volts(&self) -> f64 {
        self.inner.max_amplitude_volts()
    }
}

impl Accelerometer for Recorded {
    type Error = BasicError;
    fn read_block(&mut self) -> Result<AccelBlock, BasicError> {
        let b = self.inner.read_block()?;
        self.blocks.lock().unwrap().push(b.clone());
        Ok(b)
    }
    fn sample_rate_hz(&self) -> f64 {
        self.inner.sample_rate_hz()
    }
    fn full_scale_g(&self) -> Option<f64> {
        Accelerometer::full_scale_g(&self.inner)
    }
}

/// A lock-in that delivers given readings in turn (each as a block of a pure sine ending at
/// the reading's time, as the serial instruments reconstruct it), whatever the drive.
struct Replay {
    readings: VecDeque<DemodReading>,
    last: Option<DemodReading>,
    commands: Commands,
    max_volts: f64,
}

impl DriveSource for Replay {
    type Error = BasicError;
    fn set_frequency_hz(&mut self, _f: f64) -> Result<(), BasicError> {
        Ok(())
    }
    fn set_amplitude_volts(&mut self, v: f64) -> Result<(), BasicError> {
        self.commands.lock().unwrap().push(v);
        Ok(())
    }
    fn set_output(&mut self, _on: bool) -> Result<(), BasicError> {
        Ok(())
    }
    fn max_amplitude_volts(&self) -> f64 {
        self.max_volts
    }
}

impl Accelerometer for Replay {
    type Error = BasicError;
    fn read_block(&mut self) -> Result<AccelBlock, BasicError> {
        let r = self
            .readings
            .pop_front()
            .ok_or_else(|| BasicError::new(ErrorKind::Timeout, "no more readings"))?;
        self.last = Some(r);
        let (fs, n) = (10_000.0, 500);
        let t0 = r.t_s - n as f64 / fs;
        let w = std::f64::consts::TAU * 80.0;
        Ok(AccelBlock {
            t0_s: t0,
            sample_rate_hz: fs,
            samples_g: (0..n)
                .map(|k| r.amplitude_g * (w * (t0 + k as f64 / fs) + r.phase_rad).cos())
                .collect(),
        })
    }
    fn sample_rate_hz(&self) -> f64 {
        10_000.0
    }
    fn full_scale_g(&self) -> Option<f64> {
        None
    }
}

impl LockInReadings for Replay {
    fn last_reading(&self) -> Option<DemodReading> {
        self.last
    }
}

impl LabInstruments for Replay {
    fn drive_off_confirmed(&mut self) -> Result<(), String> {
        Ok(())
    }
    fn kick(&mut self, _kick: PerturbKick) -> Result<(), (ErrorKind, String)> {
        Ok(())
    }
}

/// The guard a run would put around `inner` (channels kept open by the returned receivers).
fn guarded<S: DriveSource + Accelerometer>(
    inner: S,
) -> (
    GuardedShaker<S>,
    tokio::sync::mpsc::UnboundedReceiver<Event>,
    std::sync::mpsc::Receiver<RecMsg>,
) {
    let (hub, hub_rx) = tokio::sync::mpsc::unbounded_channel();
    let (rec, rec_rx) = std::sync::mpsc::channel();
    let g = GuardedShaker::new(
        inner,
        Arc::new(RunFlags::default()),
        Arc::new(Heartbeat::new(Duration::from_secs(60))),
        Sink::new("same-law".into(), hub, rec),
        Arc::new(Target::default()),
        GuardLimits {
            band_fraction: 0.1,
            band_updates: 3,
            accel_every: 1,
        },
        None,
    );
    (g, hub_rx, rec_rx)
}

#[test]
fn both_backends_issue_the_same_drive_commands_for_the_same_readings() {
    const UPDATES: usize = 120; // 6 s: loop check, the ramp to 0.93 g, and holding
    let control = ControlConfig {
        min_window_s: 0.05,
        ..ControlConfig::default()
    };

    // The instrument rig, to learn the ramp rate it gives its loop.
    let serial_commands = Commands::default();
    let replay = Replay {
        readings: VecDeque::new(),
        last: None,
        commands: serial_commands.clone(),
        max_volts: ShakerParams::default().max_drive_volts,
    };
    let (sh, _h1, _r1) = guarded(replay);
    let mut rig = SerialRig::new(sh, control.clone(), 0.05, 3.0);
    let ramp = rig.loop_ramp_rate_g_per_s();

    // The simulated backend's path: the loop on blocks of the guarded simulated shaker.
    let sim_commands = Commands::default();
    let blocks = Arc::new(Mutex::new(Vec::new()));
    let shaker = Recorded {
        inner: SimShaker::new(ShakerParams::default(), 5).unwrap(),
        commands: sim_commands.clone(),
        blocks: blocks.clone(),
    };
    let (mut sim, _h2, _r2) = guarded(shaker);
    let mut law = SetpointLaw::with_config(control.clone());
    law.ramp_rate_g_per_s = ramp;
    law.set_target(&mut sim, 80.0, 0.93).unwrap();
    for _ in 0..UPDATES {
        law.update(&mut sim).unwrap();
    }
    assert!(law.at_target(), "the simulated loop holds 0.93 g");

    // The readings the loop saw: each block is one window of the lock-in.
    let readings: Vec<DemodReading> = blocks
        .lock()
        .unwrap()
        .iter()
        .map(|b| {
            let mut li = Demodulator::new(80.0, b.sample_rate_hz, control.min_window_s);
            assert_eq!(li.window_len(), b.samples_g.len(), "one window per block");
            let w = li.push(b).unwrap()[0];
            DemodReading {
                t_s: w.t_end_s,
                amplitude_g: w.amplitude_g,
                phase_rad: w.phase_rad,
                thd: Some(w.thd),
                amplitude_sigma_g: Some(w.amplitude_sigma_g),
            }
        })
        .collect();
    assert_eq!(readings.len(), UPDATES);

    // The same readings into the instrument rig.
    rig.instruments()
        .with_inner(|r| r.readings = readings.iter().copied().collect())
        .unwrap();
    rig.set_drive(80.0, 0.93).unwrap();
    for _ in 0..UPDATES {
        rig.update().unwrap();
    }

    let sim = sim_commands.lock().unwrap().clone();
    let serial = serial_commands.lock().unwrap().clone();
    assert!(
        sim.len() > UPDATES && sim.iter().any(|v| *v > 0.5),
        "the loop drove the shaker: {sim:?}"
    );
    assert_eq!(sim.len(), serial.len(), "as many drive commands");
    for (i, (a, b)) in sim.iter().zip(&serial).enumerate() {
        assert_eq!(
            a.to_bits(),
            b.to_bits(),
            "command {i}: sim {a} V, serial {b} V"
        );
    }
}
