//! Probe: a_l trials on the simulated rig, watched by the camera and the ground truth at once.
//!
//!   cargo run --release -p shaker-daemon --example al_trial_probe -- GAMMA TRIALS [FRAMES_DIR]
use shaker_daemon::rig::sim::factory::layer_factory;
use shaker_protocols::front_velocity::CameraRig;
use shaker_protocols::gas_detector::{PhaseConfig, PhaseDetector};
use shaker_protocols::rig::Rig;
use shaker_protocols::scan::RigFactory;
use shaker_protocols::steps::{Observable, PerturbKick, Quench};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let gamma: f64 = args[1].parse().unwrap();
    let trials: usize = args[2].parse().unwrap();
    let seed: u64 = args.get(4).map(|s| s.parse().unwrap()).unwrap_or(1);
    let frames = args
        .get(3)
        .filter(|s| *s != "-")
        .map(std::path::PathBuf::from);
    let f = layer_factory(std::path::Path::new("scenes/small.toml"), 16, None, seed).unwrap();
    let mut rig = f.make(80.0).unwrap();
    for trial in 0..trials {
        rig.quench(&Quench {
            freq_hz: 80.0,
            accel_g: 2.0,
            duration_s: 25.0,
            settle_max_s: 30.0,
        })
        .unwrap();
        rig.set_accel_from_below(80.0, gamma, 0.5).unwrap();
        rig.advance(2.0).unwrap();
        rig.perturb(&PerturbKick {
            x_cm: 0.0,
            y_cm: 0.0,
            speed_m_per_s: 0.5,
        })
        .unwrap();
        let t0 = rig.time_s();
        let r_mm = rig.plate_radius_mm();
        let det = PhaseDetector::new(PhaseConfig {
            plate_radius_mm: Some(r_mm),
            ..PhaseConfig::default()
        })
        .unwrap();
        let plate_cm2 = std::f64::consts::PI * (r_mm / 10.0).powi(2);
        let mut truth_dead_at = None;
        let mut cam_dead_at = None;
        let mut k = 0;
        while rig.time_s() - t0 < 60.0 {
            rig.advance(0.5).unwrap();
            let truth = rig.observe(Observable::GroundTruth).unwrap();
            let a = rig.capture_frame().unwrap();
            let pa = rig.layer().positions_m().to_vec();
            let awake_a: Vec<usize> = (0..pa.len())
                .filter(|&i| shaker_sim::layer::Layer::is_moving(rig.layer(), i))
                .collect();
            rig.advance(0.5).unwrap();
            let b = rig.capture_frame().unwrap();
            let pb = rig.layer().positions_m().to_vec();
            let (g, imgs) = det.detect_with_images(&a, &b).unwrap();
            let med = |f: &shaker_drivers::Frame| {
                let mut v = f.pixels.clone();
                v.sort_unstable();
                v[v.len() / 2] as i32
            };
            let (ma, mb) = (med(&a), med(&b));
            let (mut bright, mut moved_hl) = (0u64, 0u64);
            for ((&p, &q), &dd) in a.pixels.iter().zip(&b.pixels).zip(imgs.difference.as_raw()) {
                for (v, m) in [(p as i32, ma), (q as i32, mb)] {
                    if v > m + 40 {
                        bright += 1;
                        if dd > 40 {
                            moved_hl += 1;
                        }
                    }
                }
            }
            let hl_frac = moved_hl as f64 / bright.max(1) as f64;
            let d = rig.layer().bead_diameter_m();
            let moved: Vec<(f64, f64)> = pa
                .iter()
                .zip(&pb)
                .filter_map(|(p, q)| {
                    let s = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
                    (s > 0.07 * d).then(|| (s / d, (q[0] * q[0] + q[1] * q[1]).sqrt() * 100.0))
                })
                .collect();
            let rim = moved.iter().filter(|m| m.1 > r_mm / 10.0 - 0.5).count();
            let awake_r: Vec<f64> = awake_a
                .iter()
                .map(|&i| (pa[i][0].powi(2) + pa[i][1].powi(2)).sqrt() * 100.0)
                .collect();
            let awake_rim = awake_r.iter().filter(|&&r| r > r_mm / 10.0 - 0.5).count();
            let t = rig.time_s() - t0;
            if truth.all_asleep && truth_dead_at.is_none() {
                truth_dead_at = Some(t);
            }
            if g.area_cm2 == 0.0 && cam_dead_at.is_none() {
                cam_dead_at = Some(t);
            }
            println!(
                "G {gamma:.3} trial {trial} t {t:5.1}  truth awake {:4} (rim {awake_rim:3}) frac {:.4} | moved>0.07d {:4} (rim {rim:3}) max {:.2}d | cam area {:6.2} cm² ({:.4} of plate) regions {} mf {:.3} hl {:.3}",
                awake_a.len(),
                truth.moving_fraction,
                moved.len(),
                moved.iter().map(|m| m.0).fold(0.0, f64::max),
                g.area_cm2,
                g.area_cm2 / plate_cm2,
                g.regions,
                g.moving_fraction,
                hl_frac,
            );
            if let Some(dir) = &frames
                && (k % 20 == 0 || (t > 58.0))
            {
                std::fs::create_dir_all(dir).unwrap();
                let save = |name: &str, f: &shaker_drivers::Frame| {
                    image::GrayImage::from_raw(f.width, f.height, f.pixels.clone())
                        .unwrap()
                        .save(dir.join(format!("{name}_g{gamma:.3}_t{trial}_{k:03}.png")))
                        .unwrap()
                };
                save("frame", &b);
                imgs.difference
                    .save(dir.join(format!("diff_g{gamma:.3}_t{trial}_{k:03}.png")))
                    .unwrap();
                imgs.gas
                    .save(dir.join(format!("gas_g{gamma:.3}_t{trial}_{k:03}.png")))
                    .unwrap();
            }
            k += 1;
        }
        println!(
            "G {gamma:.3} trial {trial} SUMMARY truth_dead_at {truth_dead_at:?} cam_dead_at {cam_dead_at:?}"
        );
        rig.drive_off().unwrap();
    }
}
