//! Scene files: the plate, the beads, their materials, the plate's non-idealities (spontaneous
//! perturbations), the quench recipe and which observables a run needs, read from TOML.
//!
//! Every field has a documented default so that a scene file only states what differs. Errors name
//! the field (`toml` reports unknown keys and bad types with their key path and line; range checks
//! here name the dotted field).

use std::path::Path;

use serde::{Deserialize, Serialize};

/// Errors from reading or checking a scene.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("cannot read scene file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("scene {origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("scene {origin}: field `{field}` {message}")]
    Invalid {
        origin: String,
        field: &'static str,
        message: String,
    },
}

/// A whole scene. Lengths carry their unit in the field name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scene {
    /// Default seed of a run (the CLI's `--seed` overrides it; [`crate::layer::Layer::new`] takes
    /// the seed explicitly).
    pub seed: u64,
    pub plate: PlateSpec,
    pub beads: BeadSpec,
    pub materials: Materials,
    pub roughness: Roughness,
    /// Rotating, frictional beads (Walton's contact law); absent: smooth spheres.
    pub friction: Option<Friction>,
    pub quench: QuenchSpec,
    pub engine: EngineSpec,
    pub observables: Observables,
}

/// The plate and its deviations from an ideal rigid, purely sinusoidal piston.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlateSpec {
    /// Radius of the circular wall (cm). Paper: 16 cm.
    pub radius_cm: f64,
    /// Rocking mode: the local vibration amplitude is `(1 + rocking · x/R)` times the mean one,
    /// i.e. it varies linearly across the plate by ±`rocking` at the rim. Default 0.03.
    pub rocking: f64,
    /// Harmonics that [`crate::layer::Layer::set_drive`] adds to the fundamental, relative to its
    /// displacement amplitude. Default: a 2nd harmonic at 0.5 % (2 % in acceleration).
    pub harmonics: Vec<RelativeHarmonic>,
}

/// One harmonic of the drive waveform relative to the fundamental's displacement amplitude.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RelativeHarmonic {
    pub order: u32,
    pub relative_amplitude: f64,
    #[serde(default)]
    pub phase_rad: f64,
}

/// The beads: size and how many.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BeadSpec {
    /// Bead diameter (mm). Paper: 1.59 mm.
    pub diameter_mm: f64,
    /// Fractional coverage: area covered by beads over the area of a hexagonally close-packed
    /// layer (the paper's c; c = 0.5 is ~18,400 beads on the 32 cm plate). Ignored if `count` set.
    pub coverage: f64,
    /// Exact number of beads (overrides `coverage`).
    pub count: Option<usize>,
}

/// Restitution, rolling resistance and the inelastic-collapse guard.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Materials {
    /// Normal restitution of bead–bead collisions (paper: 0.93).
    pub alpha_bead: f64,
    /// Restitution of bead–plate impacts (paper: 0.95).
    pub alpha_plate: f64,
    /// Normal restitution against the circular wall.
    pub alpha_wall: f64,
    /// Fraction of the horizontal velocity kept at a bead–plate impact (surface friction).
    pub plate_tangential_restitution: f64,
    /// Rolling resistance of a bead riding the plate: constant horizontal deceleration in g.
    pub rolling_resistance_g: f64,
    /// TC model (Luding & McNamara): a bead–bead collision within `tc_s` of either bead's previous
    /// collision is elastic. Guards against inelastic collapse.
    pub tc_s: f64,
    /// A bead leaving the plate at a plate-frame speed u whose hop would rise less than this
    /// (u²/(2(g + a_p)), m) is locked onto the plate, and a resting bead that the plate would
    /// lift by less than this is held (it can sleep): a hop at or below the surfaces' own
    /// roughness (steel balls and plates: ~0.05–1 µm; the Hertz compression of a 1.59 mm bead
    /// under its weight is ~1 nm) is contact, not a hard-sphere flight, and far below what a
    /// camera sees as motion. Default 1e-7 m (6e-5 d). Without it (0) the rim, where the local
    /// peak acceleration is just above g, takes off every cycle and lands in a chatter of ~40
    /// nanometre hops (docs/physics.md, "Nanometre hops are contact").
    pub lock_hop_m: f64,
}

/// Surface roughness: resting beads receive small random kicks at a Poisson rate that grows as the
/// local peak plate acceleration approaches g (the contact force nearly vanishes at the top of the
/// cycle, where small bumps and dust lift a bead).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Roughness {
    /// Kick rate per resting bead when the local peak acceleration reaches g (Hz). Default
    /// 0.001 Hz with `width_g` 0.005 and kicks of mean 0.05 m/s: on the small scene at 80 Hz a few
    /// rim beads are kicked per 2-minute window near Γ ≈ 0.94 g and almost none at 0.93 g, which is
    /// where a_c comes out (docs/physics.md). A larger rate or width pulls a_c down onto a_l.
    pub rate_at_1g_hz: f64,
    /// The rate falls by e for every `width_g` that the local peak acceleration lies below 1 g.
    pub width_g: f64,
    /// Mean kick speed (m/s, exponential distribution): upward relative to the plate, plus a
    /// horizontal part of the same mean size in a random direction.
    pub kick_m_per_s: f64,
    /// Surface roughness seen by a bouncing bead: at every bead–plate impact the local surface
    /// normal is tilted from the vertical by a random angle (each horizontal component Gaussian
    /// with this standard deviation, rad). The impact law (α_plate along the local normal,
    /// `plate_tangential_restitution` across it) then turns part of a vertical bounce into
    /// horizontal motion, so bouncing beads wander and collide instead of bouncing in place
    /// forever. 0 = a perfectly flat plate; default 0.05.
    pub tilt_rad: f64,
}

/// Rotating beads with Walton's contact law at every impact (Luding et al., PRE 58, 3416 (1998)):
/// normal restitution as in `[materials]`, Coulomb friction μ and the tangential restitution β0
/// of a sticking contact (−1: smooth, the limit that gives the smooth engine's trajectories; +1:
/// perfectly rough). Measured ranges for small hard spheres: μ ≈ 0.1–0.3, β0 ≈ 0.3–0.45 (Foerster
/// et al., Phys. Fluids 6, 1108 (1994)). The plate's tilt (`roughness.tilt_rad`) stays in force:
/// on a flat plate friction turns no vertical bounce sideways, and a layer driven from rest at
/// 2 g has no bead–bead collision at all (docs/physics.md, "Rotating beads").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Friction {
    /// Coulomb friction coefficient of bead–bead contacts (≥ 0; a very large μ makes every
    /// contact stick).
    pub mu_bead: f64,
    /// Tangential restitution of a sticking bead–bead contact, in [−1, 1].
    pub beta0_bead: f64,
    /// Coulomb friction coefficient of bead–plate contacts (also the rolling beads' sliding
    /// friction on the plate).
    pub mu_plate: f64,
    /// Tangential restitution of a sticking bead–plate contact, in [−1, 1].
    pub beta0_plate: f64,
    /// Bead–wall friction; default: the plate's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mu_wall: Option<f64>,
    /// Bead–wall tangential restitution; default: the plate's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beta0_wall: Option<f64>,
}

impl Friction {
    /// The wall's (μ, β0): its own if given, else the plate's.
    pub fn wall(&self) -> (f64, f64) {
        (
            self.mu_wall.unwrap_or(self.mu_plate),
            self.beta0_wall.unwrap_or(self.beta0_plate),
        )
    }
}

/// The paper's preparation: vibrate ≥ 20 s at ≥ 2 g, switch off, let the layer cool freely.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QuenchSpec {
    pub accel_g: f64,
    pub duration_s: f64,
    /// Drive frequency of the hot phase when no drive was set before (Hz).
    pub freq_hz: f64,
    /// Give up free cooling after this long (a report then says not every bead is asleep).
    pub max_cooling_s: f64,
}

/// Engine switches (for benchmarks: the brute-force baselines).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EngineSpec {
    /// Let resting beads sleep (default true). Off: each resting bead is revisited every drive
    /// period, as a stepper that touches every bead would.
    pub sleeping: bool,
    /// Brute force: bring every bead to the current time at every event (default false).
    pub sync_all_every_event: bool,
}

/// Which observables a run needs; the CLI and the rig compute only these.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Observables {
    pub moving_count: bool,
    pub gas_region: bool,
    pub snapshots: bool,
    pub export_3d: bool,
}

impl Default for Scene {
    fn default() -> Self {
        Self {
            seed: 1,
            plate: PlateSpec::default(),
            beads: BeadSpec::default(),
            materials: Materials::default(),
            roughness: Roughness::default(),
            friction: None,
            quench: QuenchSpec::default(),
            engine: EngineSpec::default(),
            observables: Observables::default(),
        }
    }
}
impl Default for PlateSpec {
    fn default() -> Self {
        Self {
            radius_cm: 16.0,
            rocking: 0.03,
            harmonics: vec![RelativeHarmonic {
                order: 2,
                relative_amplitude: 0.005,
                phase_rad: 0.0,
            }],
        }
    }
}
impl Default for BeadSpec {
    fn default() -> Self {
        Self {
            diameter_mm: 1.59,
            coverage: 0.5,
            count: None,
        }
    }
}
impl Default for Materials {
    fn default() -> Self {
        Self {
            alpha_bead: 0.93,
            alpha_plate: 0.95,
            alpha_wall: 0.9,
            plate_tangential_restitution: 0.98,
            rolling_resistance_g: 0.02,
            tc_s: 1e-5,
            lock_hop_m: 1e-7,
        }
    }
}
impl Default for Roughness {
    fn default() -> Self {
        Self {
            rate_at_1g_hz: 0.001,
            width_g: 0.005,
            kick_m_per_s: 0.05,
            tilt_rad: 0.05,
        }
    }
}
impl Default for QuenchSpec {
    fn default() -> Self {
        Self {
            accel_g: 2.0,
            duration_s: 20.0,
            freq_hz: 80.0,
            max_cooling_s: 120.0,
        }
    }
}
impl Default for EngineSpec {
    fn default() -> Self {
        Self {
            sleeping: true,
            sync_all_every_event: false,
        }
    }
}
impl Default for Observables {
    fn default() -> Self {
        Self {
            moving_count: true,
            gas_region: false,
            snapshots: false,
            export_3d: false,
        }
    }
}

/// Area fraction of a hexagonally close-packed layer of discs, π/(2√3).
pub const HEX_PACKING: f64 = 0.906_899_682_117_108_9;

impl Scene {
    /// Parses and checks a scene from TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, SceneError> {
        Self::parse(text, "<string>")
    }

    /// Reads, parses and checks a scene file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, SceneError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    fn parse(text: &str, origin: &str) -> Result<Self, SceneError> {
        let scene: Scene = toml::from_str(text).map_err(|e| SceneError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        scene.validate(origin)?;
        Ok(scene)
    }

    /// Checks every field's range; the error names the field.
    pub fn validate(&self, origin: &str) -> Result<(), SceneError> {
        let bad = |field: &'static str, message: String| SceneError::Invalid {
            origin: origin.to_string(),
            field,
            message,
        };
        let range = |field: &'static str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(bad(field, format!("= {v} is outside [{lo}, {hi}]")))
            }
        };
        range("plate.radius_cm", self.plate.radius_cm, 0.5, 100.0)?;
        range("plate.rocking", self.plate.rocking, 0.0, 0.5)?;
        for h in &self.plate.harmonics {
            if !(2..=50).contains(&h.order) {
                return Err(bad(
                    "plate.harmonics.order",
                    format!("= {} must be in 2..=50", h.order),
                ));
            }
            range(
                "plate.harmonics.relative_amplitude",
                h.relative_amplitude,
                0.0,
                0.5,
            )?;
            range("plate.harmonics.phase_rad", h.phase_rad, -1e3, 1e3)?;
        }
        range("beads.diameter_mm", self.beads.diameter_mm, 0.05, 20.0)?;
        range("beads.coverage", self.beads.coverage, 0.0, 0.9)?;
        range("materials.alpha_bead", self.materials.alpha_bead, 0.0, 1.0)?;
        range(
            "materials.alpha_plate",
            self.materials.alpha_plate,
            0.0,
            1.0,
        )?;
        range("materials.alpha_wall", self.materials.alpha_wall, 0.0, 1.0)?;
        range(
            "materials.plate_tangential_restitution",
            self.materials.plate_tangential_restitution,
            0.0,
            1.0,
        )?;
        range(
            "materials.rolling_resistance_g",
            self.materials.rolling_resistance_g,
            0.0,
            1.0,
        )?;
        range("materials.tc_s", self.materials.tc_s, 0.0, 1e-2)?;
        range("materials.lock_hop_m", self.materials.lock_hop_m, 0.0, 1e-6)?;
        range(
            "roughness.rate_at_1g_hz",
            self.roughness.rate_at_1g_hz,
            0.0,
            1e4,
        )?;
        range("roughness.width_g", self.roughness.width_g, 1e-6, 10.0)?;
        range(
            "roughness.kick_m_per_s",
            self.roughness.kick_m_per_s,
            0.0,
            10.0,
        )?;
        range("roughness.tilt_rad", self.roughness.tilt_rad, 0.0, 0.5)?;
        if let Some(f) = &self.friction {
            range("friction.mu_bead", f.mu_bead, 0.0, 1e6)?;
            range("friction.beta0_bead", f.beta0_bead, -1.0, 1.0)?;
            range("friction.mu_plate", f.mu_plate, 0.0, 1e6)?;
            range("friction.beta0_plate", f.beta0_plate, -1.0, 1.0)?;
            if let Some(mu) = f.mu_wall {
                range("friction.mu_wall", mu, 0.0, 1e6)?;
            }
            if let Some(b) = f.beta0_wall {
                range("friction.beta0_wall", b, -1.0, 1.0)?;
            }
        }
        range("quench.accel_g", self.quench.accel_g, 0.0, 20.0)?;
        range("quench.duration_s", self.quench.duration_s, 0.0, 1e4)?;
        range("quench.freq_hz", self.quench.freq_hz, 1.0, 1e4)?;
        range("quench.max_cooling_s", self.quench.max_cooling_s, 0.0, 1e5)?;
        let n = self.bead_count();
        let max = (HEX_PACKING * 0.95 * self.plate_area_m2() / self.bead_area_m2()) as usize;
        if n > max {
            return Err(bad(
                "beads.count",
                format!("= {n} beads do not fit on the plate (at most {max})"),
            ));
        }
        // The event calendar packs a partner's index into 29 bits.
        if n >= 1 << 29 {
            return Err(bad(
                "beads.count",
                format!("= {n} is too large (at most {})", (1u32 << 29) - 1),
            ));
        }
        Ok(())
    }

    pub fn bead_diameter_m(&self) -> f64 {
        self.beads.diameter_mm * 1e-3
    }
    pub fn plate_radius_m(&self) -> f64 {
        self.plate.radius_cm * 1e-2
    }
    fn plate_area_m2(&self) -> f64 {
        std::f64::consts::PI * self.plate_radius_m().powi(2)
    }
    fn bead_area_m2(&self) -> f64 {
        std::f64::consts::PI * (0.5 * self.bead_diameter_m()).powi(2)
    }
    /// Number of beads: `count`, or the coverage times a close-packed layer's count.
    pub fn bead_count(&self) -> usize {
        match self.beads.count {
            Some(n) => n,
            None => {
                (self.beads.coverage * HEX_PACKING * self.plate_area_m2() / self.bead_area_m2())
                    .round() as usize
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn friction_table_is_read_and_checked() {
        let text =
            "[friction]\nmu_bead = 0.2\nbeta0_bead = 0.35\nmu_plate = 0.15\nbeta0_plate = 0.4\n";
        let s = Scene::from_toml_str(text).unwrap();
        let f = s.friction.clone().unwrap();
        assert_eq!((f.mu_bead, f.beta0_bead), (0.2, 0.35));
        assert_eq!(f.wall(), (0.15, 0.4));
        assert!(Scene::from_toml_str("").unwrap().friction.is_none());
        let err = Scene::from_toml_str(&text.replace("0.4", "1.4")).unwrap_err();
        assert!(err.to_string().contains("friction.beta0_plate"), "{err}");
        let err = Scene::from_toml_str(&text.replace("mu_bead = 0.2", "mu_bead = -1")).unwrap_err();
        assert!(err.to_string().contains("friction.mu_bead"), "{err}");
        let err = Scene::from_toml_str("[friction]\nmu_bead = 0.2\n").unwrap_err();
        assert!(err.to_string().contains("beta0_bead"), "{err}");
        let err = Scene::from_toml_str(&format!("{text}mu_wal = 0.1\n")).unwrap_err();
        assert!(err.to_string().contains("mu_wal"), "{err}");
    }

    #[test]
    fn paper_numbers_give_about_18400_beads() {
        // 32 cm plate, 1.59 mm beads, c = 0.5: the paper quotes ~18,400.
        let n = Scene::default().bead_count();
        assert!((18_000..=18_800).contains(&n), "{n}");
    }

    #[test]
    fn unknown_field_is_named() {
        let err = Scene::from_toml_str("[materials]\nalpha_bed = 0.9\n").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("alpha_bed"), "{text}");
    }

    #[test]
    fn bad_type_is_named() {
        let err = Scene::from_toml_str("[materials]\nalpha_bead = \"high\"\n").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("alpha_bead"), "{text}");
    }

    #[test]
    fn out_of_range_value_is_named() {
        let err = Scene::from_toml_str("[materials]\nalpha_plate = 1.5\n").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("materials.alpha_plate"), "{text}");
        let err =
            Scene::from_toml_str("[beads]\ncount = 100000\n[plate]\nradius_cm = 3\n").unwrap_err();
        assert!(err.to_string().contains("beads.count"), "{err}");
    }
}
