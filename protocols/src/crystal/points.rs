//! Freezing and evaporation points of the crystalline phase (the open symbols of the paper's
//! Fig. 4), as protocols on any [`Rig`] that can look at the crystal
//! ([`Rig::observe_crystal`]).
//!
//! **Freezing point**: the gas is made at `melt_g` (held `melt_s`), then Γ steps down by
//! `step_g` from `from_g` towards `to_g` (each step a ramp at `rate_g_per_s`, then `hold_s` at
//! the level); at each level the crystal is looked at `looks` times spread over the hold. The
//! freezing point lies between the first level at which every look sees a crystal (crystal
//! fraction ≥ `crystal_fraction`: a crystal has formed and persists) and the level above it.
//! **Evaporation point**: the same down-steps until a crystal has formed, then Γ steps up from
//! there until every look at a level sees none (the crystal has melted); the point lies between
//! that level and the one below. Each is repeated `repeats` times from a fresh gas; the
//! reported interval spans every repeat's bracket, the estimate is the mean of their midpoints.
//! Asked for both, [`crystal_points`] measures them on the same descents (each repeat's freezing
//! bracket, then the up-steps from that crystal): the same brackets in half the rig time.
//!
//! A scan file asks for them with a `[crystal]` table (these settings, plus `points`: which of
//! the two; absent = neither): the scan then runs [`crystal_points`] at every frequency after
//! its thresholds (`crate::scan::run`), and Fig. 4 draws them as open symbols.

use serde::{Deserialize, Serialize};

use crate::rig::{Rig, RigError};
use crate::steps::Observable;

/// Settings of the freezing/evaporation protocols.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CrystalPointSettings {
    /// Γ the gas is made at before each repeat (above a_c), and how long.
    pub melt_g: f64,
    pub melt_s: f64,
    /// The down-steps start here and go no lower than `to_g`.
    pub from_g: f64,
    pub to_g: f64,
    pub step_g: f64,
    pub rate_g_per_s: f64,
    /// Time at each level before and between the looks.
    pub hold_s: f64,
    /// Looks per level that must agree.
    pub looks: usize,
    /// Crystal fraction at or above which the layer holds a crystal.
    pub crystal_fraction: f64,
    pub repeats: usize,
    pub observable: Observable,
    /// Which points a scan measures at each frequency (both unless listed).
    pub points: Vec<CrystalPointKind>,
}

impl Default for CrystalPointSettings {
    fn default() -> Self {
        Self {
            melt_g: 1.05,
            melt_s: 10.0,
            from_g: 0.98,
            to_g: 0.70,
            step_g: 0.01,
            rate_g_per_s: 0.01,
            hold_s: 10.0,
            looks: 3,
            crystal_fraction: 0.02,
            repeats: 2,
            observable: Observable::GroundTruth,
            points: vec![CrystalPointKind::Freezing, CrystalPointKind::Evaporation],
        }
    }
}

impl CrystalPointSettings {
    pub fn validate(&self) -> Result<(), String> {
        let pos = |what: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!(
                    "crystal point setting {what} = {v}: must be positive"
                ))
            }
        };
        pos("melt_g", self.melt_g)?;
        pos("step_g", self.step_g)?;
        pos("rate_g_per_s", self.rate_g_per_s)?;
        pos("hold_s", self.hold_s)?;
        pos("crystal_fraction", self.crystal_fraction)?;
        if !(self.melt_s.is_finite() && self.melt_s >= 0.0) {
            return Err(format!(
                "crystal point setting melt_s = {}: must be ≥ 0",
                self.melt_s
            ));
        }
        if !(self.to_g > 0.0 && self.to_g < self.from_g && self.from_g <= self.melt_g) {
            return Err(format!(
                "crystal point settings need 0 < to_g < from_g ≤ melt_g, got {} < {} ≤ {}",
                self.to_g, self.from_g, self.melt_g
            ));
        }
        if self.looks == 0 || self.repeats == 0 {
            return Err("crystal point settings: looks and repeats must be ≥ 1".into());
        }
        if self.points.is_empty() {
            return Err(
                "crystal point settings: `points` lists none (freezing, evaporation)".into(),
            );
        }
        Ok(())
    }

    fn levels_down(&self) -> Vec<f64> {
        let n = ((self.from_g - self.to_g) / self.step_g + 1e-9).floor() as usize;
        (0..=n)
            .map(|k| self.from_g - k as f64 * self.step_g)
            .collect()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CrystalPointKind {
    Freezing,
    Evaporation,
}

/// A freezing or evaporation point at one frequency.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CrystalPoint {
    pub kind: CrystalPointKind,
    pub freq_hz: f64,
    /// Mean of the repeats' bracket midpoints (g); `None` if no repeat found the point.
    pub estimate_g: Option<f64>,
    /// Span of every repeat's bracket [lower, upper] (g).
    pub interval_g: Option<[f64; 2]>,
    /// Each repeat's bracket; `None` where the repeat never saw the event (no crystal formed
    /// down to `to_g`, or it never melted up to `melt_g`).
    pub brackets_g: Vec<Option<[f64; 2]>>,
    /// Largest crystal fraction any look saw.
    pub max_crystal_fraction: f64,
    /// Why there is no estimate (no repeat found the point in the range searched).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

impl CrystalPointKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Freezing => "freezing",
            Self::Evaporation => "evaporation",
        }
    }
}

/// The points `s.points` asks for at `freq_hz`, in that order (the drive is off at the end).
/// Asked for both, each repeat measures both on the same descent ([`freezing_and_evaporation`]).
pub fn crystal_points<R: Rig + ?Sized>(
    rig: &mut R,
    freq_hz: f64,
    s: &CrystalPointSettings,
) -> Result<Vec<CrystalPoint>, RigError> {
    let wants = |k| s.points.contains(&k);
    if wants(CrystalPointKind::Freezing) && wants(CrystalPointKind::Evaporation) {
        let (f, e) = freezing_and_evaporation(rig, freq_hz, s)?;
        return Ok(s
            .points
            .iter()
            .map(|k| match k {
                CrystalPointKind::Freezing => f.clone(),
                CrystalPointKind::Evaporation => e.clone(),
            })
            .collect());
    }
    s.points
        .iter()
        .map(|k| match k {
            CrystalPointKind::Freezing => freezing_point(rig, freq_hz, s),
            CrystalPointKind::Evaporation => evaporation_point(rig, freq_hz, s),
        })
        .collect()
}

/// One repeat's bracket [lower, upper] (g), `None` where the repeat never saw the event.
type Bracket = Option<[f64; 2]>;

/// Both points from the same descents: each repeat makes the gas and steps down until a
/// crystal forms and persists (the freezing bracket), then steps up from that crystal until it
/// has gone (the evaporation bracket) — what [`freezing_point`] and [`evaporation_point`]
/// measure, in half the ramps. The drive is off at the end.
pub fn freezing_and_evaporation<R: Rig + ?Sized>(
    rig: &mut R,
    freq_hz: f64,
    s: &CrystalPointSettings,
) -> Result<(CrystalPoint, CrystalPoint), RigError> {
    s.validate().map_err(RigError::Simulation)?;
    // The freezing point's largest fraction is the descents'; the evaporation's, everything.
    let (mut seen_down, mut seen_up) = (0.0f64, 0.0f64);
    let (mut frozen, mut melted) = (Vec::new(), Vec::new());
    for _ in 0..s.repeats {
        let r = (|| -> Result<(Bracket, Bracket), RigError> {
            let Some((lo, hi)) = freeze_once(rig, freq_hz, s, &mut seen_down)? else {
                return Ok((None, None));
            };
            Ok((
                Some([lo, hi]),
                melt_once(rig, freq_hz, s, lo, &mut seen_up)?,
            ))
        })();
        let off = rig.drive_off();
        let (f, e) = r?;
        off?;
        frozen.push(f);
        melted.push(e);
    }
    let f = summarise(CrystalPointKind::Freezing, freq_hz, frozen, seen_down, s);
    let e = summarise(
        CrystalPointKind::Evaporation,
        freq_hz,
        melted,
        seen_down.max(seen_up),
        s,
    );
    Ok((f, e))
}

fn looks_at<R: Rig + ?Sized>(
    rig: &mut R,
    s: &CrystalPointSettings,
    max_seen: &mut f64,
) -> Result<(bool, bool), RigError> {
    // (every look saw a crystal, no look saw one)
    let (mut all, mut none) = (true, true);
    let gap = s.hold_s / s.looks as f64;
    for _ in 0..s.looks {
        rig.advance(gap)?;
        let c = rig.observe_crystal(s.observable)?;
        *max_seen = max_seen.max(c.crystal_fraction);
        let has = c.crystal_fraction >= s.crystal_fraction;
        all &= has;
        none &= !has;
    }
    Ok((all, none))
}

/// Makes the gas and steps down until a crystal forms and persists; returns the level and the
/// one above (`None` if none formed down to `to_g`).
fn freeze_once<R: Rig + ?Sized>(
    rig: &mut R,
    freq_hz: f64,
    s: &CrystalPointSettings,
    max_seen: &mut f64,
) -> Result<Option<(f64, f64)>, RigError> {
    rig.set_accel_from_below(freq_hz, s.melt_g, s.rate_g_per_s.max(0.5))?;
    rig.advance(s.melt_s)?;
    let mut above = s.melt_g;
    for level in s.levels_down() {
        rig.ramp(freq_hz, level, s.rate_g_per_s, None, s.observable)?;
        rig.advance(s.hold_s)?;
        let (all, _) = looks_at(rig, s, max_seen)?;
        if all {
            return Ok(Some((level, above)));
        }
        above = level;
    }
    Ok(None)
}

/// From a crystal made at `frozen_at`, steps up until every look at a level sees none; returns
/// that level and the one below (`None` if it never melted up to `melt_g`).
fn melt_once<R: Rig + ?Sized>(
    rig: &mut R,
    freq_hz: f64,
    s: &CrystalPointSettings,
    frozen_at: f64,
    max_seen: &mut f64,
) -> Result<Option<[f64; 2]>, RigError> {
    let mut below = frozen_at;
    let mut level = frozen_at + s.step_g;
    while level <= s.melt_g + 1e-9 {
        rig.ramp(freq_hz, level, s.rate_g_per_s, None, s.observable)?;
        rig.advance(s.hold_s)?;
        let (_, none) = looks_at(rig, s, max_seen)?;
        if none {
            return Ok(Some([below, level]));
        }
        below = level;
        level += s.step_g;
    }
    Ok(None)
}

/// The freezing point at `freq_hz`. The drive is off at the end.
pub fn freezing_point<R: Rig + ?Sized>(
    rig: &mut R,
    freq_hz: f64,
    s: &CrystalPointSettings,
) -> Result<CrystalPoint, RigError> {
    s.validate().map_err(RigError::Simulation)?;
    let mut max_seen = 0.0f64;
    let mut brackets = Vec::new();
    for _ in 0..s.repeats {
        let r = freeze_once(rig, freq_hz, s, &mut max_seen);
        let off = rig.drive_off();
        let r = r?;
        off?;
        brackets.push(r.map(|(lo, hi)| [lo, hi]));
    }
    Ok(summarise(
        CrystalPointKind::Freezing,
        freq_hz,
        brackets,
        max_seen,
        s,
    ))
}

/// The evaporation point at `freq_hz`: freeze, then step up until the crystal has gone.
pub fn evaporation_point<R: Rig + ?Sized>(
    rig: &mut R,
    freq_hz: f64,
    s: &CrystalPointSettings,
) -> Result<CrystalPoint, RigError> {
    s.validate().map_err(RigError::Simulation)?;
    let mut max_seen = 0.0f64;
    let mut brackets = Vec::new();
    for _ in 0..s.repeats {
        let r = (|| -> Result<Option<[f64; 2]>, RigError> {
            let Some((frozen_at, _)) = freeze_once(rig, freq_hz, s, &mut max_seen)? else {
                return Ok(None);
            };
            melt_once(rig, freq_hz, s, frozen_at, &mut max_seen)
        })();
        let off = rig.drive_off();
        let r = r?;
        off?;
        brackets.push(r);
    }
    Ok(summarise(
        CrystalPointKind::Evaporation,
        freq_hz,
        brackets,
        max_seen,
        s,
    ))
}

fn summarise(
    kind: CrystalPointKind,
    freq_hz: f64,
    brackets: Vec<Option<[f64; 2]>>,
    max_crystal_fraction: f64,
    s: &CrystalPointSettings,
) -> CrystalPoint {
    let found: Vec<[f64; 2]> = brackets.iter().flatten().copied().collect();
    let estimate_g = (!found.is_empty())
        .then(|| found.iter().map(|b| 0.5 * (b[0] + b[1])).sum::<f64>() / found.len() as f64);
    let interval_g = (!found.is_empty()).then(|| {
        [
            found.iter().map(|b| b[0]).fold(f64::INFINITY, f64::min),
            found.iter().map(|b| b[1]).fold(f64::NEG_INFINITY, f64::max),
        ]
    });
    let reason = estimate_g.is_none().then(|| match kind {
        CrystalPointKind::Freezing => format!(
            "no crystal (fraction ≥ {}) formed and persisted stepping down from {} to {} g (largest fraction seen {:.3})",
            s.crystal_fraction, s.from_g, s.to_g, max_crystal_fraction
        ),
        CrystalPointKind::Evaporation if max_crystal_fraction < s.crystal_fraction => format!(
            "no crystal to melt: none formed stepping down from {} to {} g (largest fraction seen {:.3})",
            s.from_g, s.to_g, max_crystal_fraction
        ),
        CrystalPointKind::Evaporation => format!(
            "the crystal did not melt stepping up to {} g",
            s.melt_g
        ),
    });
    CrystalPoint {
        kind,
        freq_hz,
        estimate_g,
        interval_g,
        brackets_g: brackets,
        max_crystal_fraction,
        reason,
    }
}

/// A rig with a hysteretic crystal of known freezing and evaporation points, for tests of the
/// protocols and of the scan that calls them: any rig (`inner`) with a crystal laid over it.
#[cfg(test)]
pub(crate) mod fixture {
    use super::*;
    use crate::crystal::CrystalObservation;
    use crate::rig::Observation;
    use crate::steps::{Limits, PerturbKick, Quench};

    /// A layer that, from the gas, freezes below `freeze_g` (after `delay_s` there) into a
    /// crystal holding 30 % of the beads, which melts above `evaporate_g`.
    pub(crate) struct CrystalRig<R: Rig = Bare> {
        pub inner: R,
        pub freeze_g: f64,
        pub evaporate_g: f64,
        pub delay_s: f64,
        below_since: Option<f64>,
        crystal: bool,
    }

    /// A rig that only keeps the drive and the clock.
    #[derive(Default)]
    pub(crate) struct Bare {
        t_s: f64,
        f: f64,
        g: f64,
    }

    impl CrystalRig<Bare> {
        pub(crate) fn new(freeze_g: f64, evaporate_g: f64) -> Self {
            Self::over(
                Bare {
                    f: 80.0,
                    ..Bare::default()
                },
                freeze_g,
                evaporate_g,
            )
        }
    }

    impl<R: Rig> CrystalRig<R> {
        pub(crate) fn over(inner: R, freeze_g: f64, evaporate_g: f64) -> Self {
            Self {
                inner,
                freeze_g,
                evaporate_g,
                delay_s: 3.0,
                below_since: None,
                crystal: false,
            }
        }

        fn drive_changed(&mut self, g: f64) {
            if g > self.evaporate_g {
                self.crystal = false;
            }
            if g >= self.freeze_g {
                self.below_since = None;
            } else if self.below_since.is_none() {
                self.below_since = Some(self.inner.time_s());
            }
        }
    }

    impl Rig for Bare {
        fn limits(&self) -> Limits {
            Limits::lab()
        }
        fn time_s(&self) -> f64 {
            self.t_s
        }
        fn commanded_accel_g(&self) -> f64 {
            self.g
        }
        fn commanded_freq_hz(&self) -> f64 {
            self.f
        }
        fn set_drive(&mut self, f: f64, g: f64) -> Result<(), RigError> {
            self.f = f;
            self.g = g;
            Ok(())
        }
        fn advance(&mut self, dt: f64) -> Result<(), RigError> {
            self.t_s += dt;
            Ok(())
        }
        fn perturb(&mut self, _k: &PerturbKick) -> Result<(), RigError> {
            Ok(())
        }
        fn observe(&mut self, _w: Observable) -> Result<Observation, RigError> {
            Ok(Observation {
                t_s: self.t_s,
                moving_fraction: 1.0,
                gas_area_cm2: None,
                all_asleep: false,
                settled: false,
                gas_cover_fraction: None,
                truth: None,
            })
        }
    }

    impl<R: Rig> Rig for CrystalRig<R> {
        fn limits(&self) -> Limits {
            self.inner.limits()
        }
        fn time_s(&self) -> f64 {
            self.inner.time_s()
        }
        fn commanded_accel_g(&self) -> f64 {
            self.inner.commanded_accel_g()
        }
        fn commanded_freq_hz(&self) -> f64 {
            self.inner.commanded_freq_hz()
        }
        fn set_drive(&mut self, f: f64, g: f64) -> Result<(), RigError> {
            self.inner.set_drive(f, g)?;
            self.drive_changed(g);
            Ok(())
        }
        fn advance(&mut self, dt: f64) -> Result<(), RigError> {
            self.inner.advance(dt)?;
            if let Some(t0) = self.below_since
                && self.inner.commanded_accel_g() > 0.0
                && self.inner.time_s() - t0 >= self.delay_s
            {
                self.crystal = true;
            }
            Ok(())
        }
        fn perturb(&mut self, k: &PerturbKick) -> Result<(), RigError> {
            self.inner.perturb(k)
        }
        fn observe(&mut self, w: Observable) -> Result<Observation, RigError> {
            self.inner.observe(w)
        }
        fn observe_crystal(&mut self, _w: Observable) -> Result<CrystalObservation, RigError> {
            self.advance(0.5)?;
            Ok(CrystalObservation {
                t_s: self.inner.time_s(),
                crystal_fraction: if self.crystal { 0.3 } else { 0.0 },
                ..Default::default()
            })
        }
        fn ramp_step_s(&self) -> f64 {
            self.inner.ramp_step_s()
        }
        fn quench(&mut self, q: &Quench) -> Result<(), RigError> {
            // Shaken above the evaporation point: whatever crystal there was has melted.
            self.inner.quench(q)?;
            self.crystal = false;
            self.below_since = None;
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::fixture::CrystalRig;
    use super::*;

    #[test]
    fn the_freezing_point_brackets_the_layers_own() {
        let s = CrystalPointSettings::default();
        let mut rig = CrystalRig::new(0.853, 0.905);
        let p = freezing_point(&mut rig, 80.0, &s).unwrap();
        let [lo, hi] = p.interval_g.unwrap();
        // Levels 0.98, 0.97, …: the first below 0.853 is 0.85, the one above it 0.86.
        assert!(
            (lo - 0.85).abs() < 1e-9 && (hi - 0.86).abs() < 1e-9,
            "{p:?}"
        );
        assert_eq!(p.brackets_g.len(), 2);
        assert_eq!(rig.commanded_accel_g(), 0.0, "drive off at the end");
    }

    #[test]
    fn the_evaporation_point_brackets_the_layers_own() {
        let s = CrystalPointSettings::default();
        let mut rig = CrystalRig::new(0.853, 0.905);
        let p = evaporation_point(&mut rig, 80.0, &s).unwrap();
        let [lo, hi] = p.interval_g.unwrap();
        assert!(lo <= 0.905 && hi > 0.905 && hi - lo < 0.0101, "{p:?}");
    }

    /// Asked for both points, the protocol measures them on the same descents: the brackets
    /// of the two protocols run apart, in about half the rig time.
    #[test]
    fn both_points_come_from_the_same_descents() {
        let s = CrystalPointSettings::default();
        let mut apart = CrystalRig::new(0.853, 0.905);
        let f = freezing_point(&mut apart, 80.0, &s).unwrap();
        let e = evaporation_point(&mut apart, 80.0, &s).unwrap();
        let mut rig = CrystalRig::new(0.853, 0.905);
        let both = crystal_points(&mut rig, 80.0, &s).unwrap();
        assert_eq!(both.len(), 2);
        assert_eq!(both[0].kind, CrystalPointKind::Freezing);
        assert_eq!(both[0].brackets_g, f.brackets_g);
        assert_eq!(both[1].kind, CrystalPointKind::Evaporation);
        assert_eq!(both[1].brackets_g, e.brackets_g);
        assert_eq!(both[1].estimate_g, e.estimate_g);
        assert!(
            rig.time_s() < 0.6 * apart.time_s(),
            "{} s against {} s",
            rig.time_s(),
            apart.time_s()
        );
        assert_eq!(rig.commanded_accel_g(), 0.0, "drive off at the end");
        // Neither formed: both say why.
        let mut never = CrystalRig::new(0.0, 2.0);
        let s1 = CrystalPointSettings {
            repeats: 1,
            ..CrystalPointSettings::default()
        };
        let both = crystal_points(&mut never, 80.0, &s1).unwrap();
        assert!(
            both[0]
                .reason
                .as_deref()
                .unwrap_or("")
                .contains("no crystal")
        );
        assert!(
            both[1]
                .reason
                .as_deref()
                .unwrap_or("")
                .contains("no crystal to melt")
        );
    }

    #[test]
    fn a_layer_that_never_crystallises_has_no_points() {
        let s = CrystalPointSettings {
            repeats: 1,
            ..CrystalPointSettings::default()
        };
        let mut rig = CrystalRig::new(0.0, 2.0);
        let f = freezing_point(&mut rig, 80.0, &s).unwrap();
        assert_eq!(f.estimate_g, None);
        assert_eq!(f.brackets_g, vec![None]);
        let why = f.reason.unwrap_or_default();
        assert!(why.contains("no crystal") && why.contains("0.7 g"), "{why}");
        let e = evaporation_point(&mut rig, 80.0, &s).unwrap();
        assert_eq!(e.estimate_g, None);
        assert!(e.reason.unwrap_or_default().contains("no crystal to melt"));
    }
}
