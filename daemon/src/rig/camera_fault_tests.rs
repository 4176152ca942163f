//! Camera faults mid-trial on the instrument rig, with the drive on: lights off (black frames),
//! saturation, missed frames, a frame in another pixel format, a scale that no longer fits the
//! frame (`GenicamError::Dark`, `Saturated`, `Timeout`, `FramePixelFormat`, `Config`, as the
//! camera driver reports them) and pictures that lag the clock, delivered by a scripted frame
//! source to the rig's own camera path ([`LabCamera`] → the rig's looks). The fake GigE Vision
//! camera cannot be made to do these while the rig acquires from it (docs/reliability.md), so the
//! driver's detection is its own tests' and the rig's reaction is shown here: the drive switched
//! off first (on the instruments themselves), the error naming the camera and the fault, the
//! frames before it recorded.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use shaker_control::{ControlConfig, DemodReading};
use shaker_drivers::error::BasicError;
use shaker_drivers::genicam::{GenicamError, check_scale};
use shaker_drivers::{AccelBlock, Accelerometer, DriveSource, ErrorKind, Frame, PerturbKick};
use shaker_protocols::rig::{Rig, RigError};
use shaker_protocols::steps::Observable;

use crate::rig::instruments::LabInstruments;
use crate::rig::lab_camera::{FrameSource, LabCamera};
use crate::rig::serial::SerialRig;
use crate::rig::setpoint::LockInReadings;
use crate::service::guard::{GuardLimits, GuardedShaker, RunFlags, Target};
use crate::service::sink::{RecItem, RecMsg, Sink};
use crate::service::watchdog::Heartbeat;

const UPDATE_S: f64 = 0.02;
const GAIN_G_PER_V: f64 = 2.0;

/// What the instruments were last told.
#[derive(Debug, Default)]
struct DriveState {
    on: bool,
    volts: f64,
    freq_hz: f64,
}

/// A shaker that answers the drive at once (Γ = gain × volts), read as a lock-in reads it.
struct Plant {
    st: Arc<Mutex<DriveState>>,
    opened: Instant,
    last: Option<DemodReading>,
}

impl DriveSource for Plant {
    type Error = BasicError;
    fn set_frequency_hz(&mut self, f: f64) -> Result<(), BasicError> {
        self.st.lock().unwrap().freq_hz = f;
        Ok(())
    }
    fn set_amplitude_volts(&mut self, v: f64) -> Result<(), BasicError> {
        self.st.lock().unwrap().volts = v;
        Ok(())
    }
    fn set_output(&mut self, on: bool) -> Result<(), BasicError> {
        self.st.lock().unwrap().on = on;
        Ok(())
    }
    fn max_amplitude_volts(&self) -> f64 {
        5.0
    }
}

impl Accelerometer for Plant {
    type Error = BasicError;
    fn read_block(&mut self) -> Result<AccelBlock, BasicError> {
        std::thread::sleep(Duration::from_secs_f64(UPDATE_S));
        let (a, f) = {
            let s = self.st.lock().unwrap();
            let a = if s.on { GAIN_G_PER_V * s.volts } else { 0.0 };
            (a, if s.freq_hz > 0.0 { s.freq_hz } else { 80.0 })
        };
        let (fs, n) = (10_000.0, 250);
        let t_end = self.opened.elapsed().as_secs_f64();
        let t0 = t_end - n as f64 / fs;
        self.last = Some(DemodReading {
            t_s: t_end,
            amplitude_g: a,
            phase_rad: 0.0,
            thd: None,
            amplitude_sigma_g: None,
        });
        let w = std::f64::consts::TAU * f;
        Ok(AccelBlock {
            t0_s: t0,
            sample_rate_hz: fs,
            samples_g: (0..n)
                .map(|k| a * (w * (t0 + k as f64 / fs)).cos())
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

impl LockInReadings for Plant {
    fn last_reading(&self) -> Option<DemodReading> {
        self.last
    }
}

impl LabInstruments for Plant {
    fn drive_off_confirmed(&mut self) -> Result<(), String> {
        let mut s = self.st.lock().unwrap();
        s.on = false;
        s.volts = 0.0;
        Ok(())
    }
    fn kick(&mut self, _kick: PerturbKick) -> Result<(), (ErrorKind, String)> {
        Ok(())
    }
}

/// A camera that delivers still frames of beads on the instruments' clock, or the failures it
/// is told to.
struct Scripted {
    epoch: Instant,
    next: Arc<Mutex<VecDeque<GenicamError>>>,
    /// How far behind the clock the pictures are, s (a camera showing the past).
    lag_s: Arc<Mutex<f64>>,
}

impl FrameSource for Scripted {
    fn capture(&mut self) -> Result<Frame, GenicamError> {
        // Frames at once (as from the queue), or, showing the past, at the camera's 10 frames/s.
        let lagging = *self.lag_s.lock().unwrap() > 0.0;
        std::thread::sleep(Duration::from_millis(if lagging { 100 } else { 5 }));
        if let Some(e) = self.next.lock().unwrap().pop_front() {
            return Err(e);
        }
        let (w, h) = (200u32, 200u32);
        Ok(Frame {
            t_s: self.epoch.elapsed().as_secs_f64() - *self.lag_s.lock().unwrap(),
            width: w,
            height: h,
            mm_per_px: 1.0,
            pixels: (0..h)
                .flat_map(|y| (0..w).map(move |x| (x, y)))
                .map(|(x, y)| if x % 6 < 3 && y % 6 < 3 { 220 } else { 60 })
                .collect(),
        })
    }
}

struct Bench {
    rig: SerialRig<Plant>,
    drive: Arc<Mutex<DriveState>>,
    faults: Arc<Mutex<VecDeque<GenicamError>>>,
    lag_s: Arc<Mutex<f64>>,
    /// The camera's sink: what the rig recorded.
    rec: std::sync::mpsc::Receiver<RecMsg>,
    _guard_rec: std::sync::mpsc::Receiver<RecMsg>,
    _hubs: Vec<tokio::sync::mpsc::UnboundedReceiver<crate::service::types::Event>>,
}

impl Bench {
    /// The rig holding 0.5 g at 80 Hz, the drive on, filmed by the scripted camera.
    fn holding() -> Self {
        let drive = Arc::new(Mutex::new(DriveState::default()));
        let opened = Instant::now();
        let plant = Plant {
            st: drive.clone(),
            opened,
            last: None,
        };
        let (hub, hub_rx) = tokio::sync::mpsc::unbounded_channel();
        let (grec, guard_rec) = std::sync::mpsc::channel();
        let sh = GuardedShaker::new(
            plant,
            Arc::new(RunFlags::default()),
            Arc::new(Heartbeat::new(Duration::from_secs(60))),
            Sink::new("camera-faults".into(), hub, grec),
            Arc::new(Target::default()),
            GuardLimits {
                band_fraction: 0.1,
                band_updates: 3,
                accel_every: 1,
            },
            None,
        );
        let (hub2, hub2_rx) = tokio::sync::mpsc::unbounded_channel();
        let (crec, rec) = std::sync::mpsc::channel();
        let faults = Arc::new(Mutex::new(VecDeque::new()));
        let lag_s = Arc::new(Mutex::new(0.0));
        let cam = LabCamera::from_source(
            Box::new(Scripted {
                epoch: opened,
                next: faults.clone(),
                lag_s: lag_s.clone(),
            }),
            10.0,
            100.0,
        );
        let control = ControlConfig {
            min_window_s: UPDATE_S,
            ..ControlConfig::default()
        };
        let mut rig = SerialRig::new(sh, control, UPDATE_S, 3.0)
            .with_lab_camera(cam, &Sink::new("camera-faults".into(), hub2, crec), opened)
            .unwrap();
        rig.set_accel_from_below(80.0, 0.5, 5.0).unwrap();
        rig.advance(1.0).unwrap();
        {
            let d = drive.lock().unwrap();
            assert!(d.on && d.volts > 0.1, "not driven: {d:?}");
        }
        // A look with the drive on: two fresh frames, a still layer.
        let o = rig.observe(Observable::PhaseDetector).unwrap();
        assert_eq!(o.gas_area_cm2, Some(0.0));
        Self {
            rig,
            drive,
            faults,
            lag_s,
            rec,
            _guard_rec: guard_rec,
            _hubs: vec![hub_rx, hub2_rx],
        }
    }

    fn frames_recorded(&self) -> usize {
        self.rec
            .try_iter()
            .filter(|m| matches!(m, RecMsg::Item(RecItem::Frame(_))))
            .count()
    }

    /// The next look fails with `faults`; returns its message after checking the drive is off.
    fn look_fails(&mut self, faults: Vec<GenicamError>) -> (ErrorKind, String) {
        self.faults.lock().unwrap().extend(faults);
        let e = self.rig.observe(Observable::PhaseDetector).unwrap_err();
        let d = self.drive.lock().unwrap();
        assert!(!d.on && d.volts == 0.0, "drive not at 0 after {e}: {d:?}");
        match e {
            RigError::Instrument { kind, message } => (kind, message),
            other => panic!("not an instrument error: {other}"),
        }
    }
}

#[test]
fn lights_off_mid_trial_switches_the_drive_off_and_names_the_dark_frame() {
    let mut b = Bench::holding();
    let (kind, m) = b.look_fails(vec![GenicamError::Dark {
        device: "192.168.10.20".into(),
        t_s: 1.5,
        p999_dn: 0,
        limit_dn: 8,
    }]);
    assert_eq!(kind, ErrorKind::InvalidReply);
    assert!(
        m.starts_with("camera frame unusable: camera 192.168.10.20: frame at t = 1.500 s is dark"),
        "{m}"
    );
    assert!(
        m.contains("lights off") && m.ends_with("drive switched off"),
        "{m}"
    );
    // The check frame and the look's two frames before the fault are recorded.
    assert_eq!(b.frames_recorded(), 3);
}

#[test]
fn saturated_frames_mid_trial_switch_the_drive_off() {
    let mut b = Bench::holding();
    let (kind, m) = b.look_fails(vec![GenicamError::Saturated {
        device: "192.168.10.20".into(),
        t_s: 1.5,
        fraction: 0.9,
        limit: 0.25,
    }]);
    assert_eq!(kind, ErrorKind::InvalidReply);
    assert!(
        m.contains("camera 192.168.10.20") && m.contains("saturated (90.0 % of pixels at 255"),
        "{m}"
    );
    assert!(m.ends_with("drive switched off"), "{m}");
    assert_eq!(b.frames_recorded(), 3);
}

#[test]
fn one_missed_frame_is_replaced_and_two_in_a_row_switch_the_drive_off() {
    let timeout = || GenicamError::Timeout {
        device: "192.168.10.20".into(),
        waited_s: 0.5,
    };
    let mut b = Bench::holding();
    // One miss: the next frame takes its place; the drive stays on.
    b.faults.lock().unwrap().push_back(timeout());
    b.rig.observe(Observable::PhaseDetector).unwrap();
    assert_eq!(b.rig.camera_frames().map(|(_, missed)| missed), Some(1));
    assert!(b.drive.lock().unwrap().on);
    // Two in a row: a frame timeout.
    let (kind, m) = b.look_fails(vec![timeout(), timeout()]);
    assert_eq!(kind, ErrorKind::Timeout);
    assert!(
        m.starts_with(
            "camera frames missed: camera 192.168.10.20: no frame within 0.50 s (frame missed; \
             the camera still answers)"
        ),
        "{m}"
    );
    assert!(m.ends_with("drive switched off"), "{m}");
    assert_eq!(b.frames_recorded(), 5);
}

#[test]
fn a_frame_in_another_format_or_at_an_implausible_scale_mid_trial_switches_the_drive_off() {
    let scale = check_scale(6.5, 106.0, 512, 512).unwrap_err();
    for (fault, kind, says) in [
        (
            GenicamError::FramePixelFormat {
                device: "192.168.10.20".into(),
                frame_id: 7,
                got: "BayerRG8".into(),
            },
            ErrorKind::InvalidReply,
            "camera 192.168.10.20: frame 7 arrived as BayerRG8, not Mono8",
        ),
        (
            GenicamError::from(scale),
            ErrorKind::OutOfRange,
            "[backend.camera] mm_per_px = 6.5",
        ),
    ] {
        let mut b = Bench::holding();
        let (k, m) = b.look_fails(vec![fault]);
        assert_eq!(k, kind, "{m}");
        assert!(
            m.starts_with("camera frame unusable: ")
                && m.contains(says)
                && m.ends_with("drive switched off"),
            "{m}"
        );
        assert_eq!(b.frames_recorded(), 3);
    }
}

#[test]
fn frames_that_lag_the_clock_are_refused_within_two_frame_intervals_with_the_drive_off() {
    let mut b = Bench::holding();
    // The camera's pictures fall 3 s behind (an emulated layer that cannot keep up): every frame
    // is stale, not only the few a queue holds.
    *b.lag_s.lock().unwrap() = 3.0;
    let t0 = Instant::now();
    let (kind, m) = b.look_fails(vec![]);
    let took_s = t0.elapsed().as_secs_f64();
    assert_eq!(kind, ErrorKind::Timeout);
    assert!(
        m.starts_with("camera frames lag the instruments' clock: for ")
            && m.contains("the plate 3.0")
            && m.ends_with("drive switched off"),
        "{m}"
    );
    // Two frame intervals (0.2 s at 10 frames/s) and the frame in hand, not 16 frames (1.6 s).
    assert!(took_s < 0.5, "{took_s} s");
}
