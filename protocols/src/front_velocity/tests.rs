//! The protocol against a scripted camera rig: a disk of gas whose front velocity is known and
//! depends on Γ, filmed by the simulated camera.

use super::*;
use crate::rig::Observation;
use crate::steps::Observable;
use shaker_sim::camera::synthetic::GrowingDisk;
use shaker_sim::camera::{BeadScene, CameraConfig, SimCamera};

const PLATE_R_M: f64 = 0.053;
const D: f64 = 1.59e-3;

/// β(Γ) of the scripted rig: 0.25 cm/s per 0.1 g above 0.88 g, none below.
fn scripted_beta_m_per_s(accel_g: f64) -> f64 {
    (0.025 * (accel_g - 0.88)).max(0.0)
}

/// A rig whose layer is a [`GrowingDisk`] started by the kick, growing at
/// [`scripted_beta_m_per_s`] of the Γ at the kick; every `drop_every`-th frame goes missing.
struct ScriptedRig {
    t_s: f64,
    freq_hz: f64,
    accel_g: f64,
    max_seen_g: f64,
    disk: Option<GrowingDisk>,
    rest: GrowingDisk,
    camera: SimCamera,
    frames: u64,
    drop_every: Option<u64>,
    quenches: usize,
}

impl ScriptedRig {
    fn new(drop_every: Option<u64>) -> Self {
        Self {
            t_s: 0.0,
            freq_hz: 80.0,
            accel_g: 0.0,
            max_seen_g: 0.0,
            disk: None,
            rest: GrowingDisk::new(PLATE_R_M, D, [0.0, 0.0], 0.0, 0.0, 3),
            camera: SimCamera::new(CameraConfig::default(), PLATE_R_M).unwrap(),
            frames: 0,
            drop_every,
            quenches: 0,
        }
    }
}

impl Rig for ScriptedRig {
    fn limits(&self) -> Limits {
        Limits::lab()
    }
    fn time_s(&self) -> f64 {
        self.t_s
    }
    fn commanded_accel_g(&self) -> f64 {
        self.accel_g
    }
    fn commanded_freq_hz(&self) -> f64 {
        self.freq_hz
    }
    fn set_drive(&mut self, freq_hz: f64, accel_g: f64) -> Result<(), RigError> {
        self.freq_hz = freq_hz;
        self.accel_g = accel_g;
        self.max_seen_g = self.max_seen_g.max(accel_g);
        if accel_g == 0.0 {
            self.disk = None;
        }
        Ok(())
    }
    fn advance(&mut self, dt_s: f64) -> Result<(), RigError> {
        self.t_s += dt_s;
        if let Some(d) = self.disk.as_mut() {
            d.advance(dt_s);
        }
        Ok(())
    }
    fn perturb(&mut self, kick: &PerturbKick) -> Result<(), RigError> {
        let v = scripted_beta_m_per_s(self.accel_g);
        let centre = [kick.x_cm * 1e-2, kick.y_cm * 1e-2];
        self.disk = Some(GrowingDisk::new(PLATE_R_M, D, centre, 0.008, v, 3));
        Ok(())
    }
    fn observe(&mut self, _what: Observable) -> Result<Observation, RigError> {
        Ok(Observation {
            t_s: self.t_s,
            moving_fraction: 0.0,
            gas_area_cm2: None,
            all_asleep: self.disk.is_none(),
            settled: self.disk.is_none(),
            gas_cover_fraction: None,
            truth: None,
        })
    }
    fn quench(&mut self, _q: &Quench) -> Result<(), RigError> {
        self.quenches += 1;
        self.disk = None;
        self.accel_g = 0.0;
        Ok(())
    }
}

impl CameraRig for ScriptedRig {
    fn capture_frame(&mut self) -> Result<Frame, RigError> {
        self.frames += 1;
        if self
            .drop_every
            .is_some_and(|k| self.frames.is_multiple_of(k))
        {
            return Err(RigError::Instrument {
                kind: shaker_drivers::ErrorKind::Timeout,
                message: "frame timeout".into(),
            });
        }
        let scene = self.disk.as_ref().unwrap_or(&self.rest);
        Ok(self
            .camera
            .render(self.t_s, scene.positions_m(), scene.bead_diameter_m()))
    }
    fn frame_rate_hz(&self) -> f64 {
        2.0
    }
    fn plate_radius_mm(&self) -> f64 {
        PLATE_R_M * 1e3
    }
}

const FILE: &str = r#"
name = "test"
points = [
  { freq_hz = 80, accel_g = 0.86 },
  { freq_hz = 80, accel_g = 0.92 },
  { freq_hz = 80, accel_g = 0.96 },
]
observe_s = 16.0
perturb = { x_cm = 0.0, y_cm = 0.0, speed_m_per_s = 0.5 }

[limits]
max_accel_g = 2.5
min_freq_hz = 40.0
max_freq_hz = 140.0

[approach]
rate_g_per_s = 0.5
settle_s = 1.0
"#;

fn file() -> FrontVelocityFile {
    parse_front_velocity(FILE, Path::new("test.toml"), &Limits::lab()).unwrap()
}

/// β rises with Γ as scripted; below the scripted threshold there is no front and no β. The
/// disk's ragged outline makes the measured β a little below the scripted speed (see
/// `sim_front`'s scripted test), so allow 25 %.
#[test]
fn beta_per_point_follows_the_scripted_front() {
    let f = file();
    let mut rig = ScriptedRig::new(None);
    let mut seen = 0;
    let res = run_front_velocity(&mut rig, &f, |_| seen += 1).unwrap();
    assert_eq!(seen, 3);
    assert_eq!(rig.quenches, 3, "every point starts from a quench");
    assert!(rig.max_seen_g <= 0.96 + 1e-12, "Γ approached from below");
    assert_eq!(rig.accel_g, 0.0, "drive off after the protocol");
    assert!(res[0].beta_cm_per_s.is_none(), "{:?}", res[0]);
    assert!(res[0].beta_error.is_some());
    let b1 = res[1].beta_cm_per_s.unwrap();
    let b2 = res[2].beta_cm_per_s.unwrap();
    for (r, b) in [(&res[1], b1), (&res[2], b2)] {
        let want = scripted_beta_m_per_s(r.accel_g) * 100.0;
        let e = r.beta_err_cm_per_s.unwrap();
        assert!(
            (b / want - 1.0).abs() < 0.25,
            "{} g: β {b} ± {e}, scripted {want}",
            r.accel_g
        );
        assert_eq!(r.frames_skipped, 0);
        assert_eq!(r.pairs_measured, 32);
    }
    assert!(b2 > b1 + 2.0 * res[2].beta_err_cm_per_s.unwrap());
}

/// A camera dropping every 7th frame: those frames are skipped (and the pair across the gap is
/// not measured), β is still found.
#[test]
fn missing_frames_are_skipped_not_measured() {
    let mut f = file();
    f.points = vec![FrontPoint {
        freq_hz: 80.0,
        accel_g: 0.96,
        frame_rate_hz: None,
    }];
    let mut rig = ScriptedRig::new(Some(7));
    let res = run_front_velocity(&mut rig, &f, |_| {}).unwrap();
    let r = &res[0];
    assert!(r.frames_skipped >= 4, "{r:?}");
    assert!(r.pairs_measured < 32);
    assert!(r.beta_cm_per_s.is_some(), "{r:?}");
}

#[test]
fn over_limit_points_are_refused_before_anything_moves() {
    let text = FILE.replace("accel_g = 0.96", "accel_g = 3.5");
    let e = parse_front_velocity(&text, Path::new("fv.toml"), &Limits::lab()).unwrap_err();
    assert_eq!(e.field.as_deref(), Some("points[2]"), "{e}");
    assert_eq!(e.line, Some(6), "{e}");
    assert!(e.to_string().contains("fv.toml:6"), "{e}");
    // And at run time, a rig with tighter limits refuses before any quench.
    let mut f = file();
    f.limits.max_accel_g = 0.9;
    let mut rig = ScriptedRig::new(None);
    assert!(matches!(
        run_front_velocity(&mut rig, &f, |_| {}),
        Err(FrontProtocolError::Limit(_))
    ));
    assert_eq!(rig.quenches, 0);
}

/// The shipped examples parse and pass the lab limits.
#[test]
fn the_example_file_is_valid() {
    for text in [
        include_str!("../../../examples/front-velocity.toml"),
        include_str!("../../../examples/front-velocity-band.toml"),
    ] {
        let f = parse_front_velocity(text, Path::new("example.toml"), &Limits::lab()).unwrap();
        assert!(!f.points.is_empty());
        assert!(f.sim.is_some());
    }
}

#[test]
fn bad_files_name_line_and_field() {
    let text = FILE.replace("observe_s = 16.0", "observe_s = \"long\"");
    let e = parse_front_velocity(&text, Path::new("fv.toml"), &Limits::lab()).unwrap_err();
    assert_eq!(e.field.as_deref(), Some("observe_s"), "{e}");
    assert_eq!(e.line, Some(8), "{e}");
    let text = FILE.replace("observe_s = 16.0", "observe_s = -1.0");
    let e = parse_front_velocity(&text, Path::new("fv.toml"), &Limits::lab()).unwrap_err();
    assert_eq!(e.field.as_deref(), Some("observe_s"), "{e}");
    let text = FILE.replace(
        "accel_g = 0.92 }",
        "accel_g = 0.92, frame_rate_hz = 100.0 }",
    );
    let e = parse_front_velocity(&text, Path::new("fv.toml"), &Limits::lab()).unwrap_err();
    assert_eq!(e.field.as_deref(), Some("points[1].frame_rate_hz"), "{e}");
    assert_eq!(e.line, Some(5), "{e}");
    // The scripted camera has a fixed rate: a point asking for another is refused.
    let text = FILE.replace("accel_g = 0.92 }", "accel_g = 0.92, frame_rate_hz = 6.0 }");
    let f = parse_front_velocity(&text, Path::new("fv.toml"), &Limits::lab()).unwrap();
    let mut rig = ScriptedRig::new(None);
    assert!(matches!(
        run_front_velocity(&mut rig, &f, |_| {}),
        Err(FrontProtocolError::Rig(RigError::Unsupported { .. }))
    ));
    let text = format!("{FILE}\n[phase]\nclosing_radius_mm = -2.0\n");
    let e = parse_front_velocity(&text, Path::new("fv.toml"), &Limits::lab()).unwrap_err();
    assert_eq!(e.field.as_deref(), Some("phase"), "{e}");
}
