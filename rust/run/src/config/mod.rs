//! `DrumConfig`: the one configuration of a drum campaign, its presets and its validation.
//!
//! Validation happens once, at the boundary (TOML, JSON or a Python dict all pass through
//! [`DrumConfig::validated`]); every error names the field, its value and the allowed range, so
//! the engine itself can assume sane numbers.

use drumrheo_engine::world::Activation;
use drumrheo_engine::EngineParams;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

use crate::error::{Error, Result};

mod validate;

/// A configuration error: one line naming the field, the value and the allowed range.
fn bad(field: &str, value: impl std::fmt::Display, allowed: &str) -> Error {
    Error::bad_field(field, value, allowed)
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DrumSection {
    /// Inner radius of the drum, m.
    pub radius: f64,
    /// Rotation speeds of the campaign, rpm, counter-clockwise positive.
    pub rpm: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GrainsSection {
    /// Number of disks; omit it and give `fill` instead to derive it.
    pub n: Option<u32>,
    /// Fraction of the drum's area covered by the disks (0.3874 is the paper's "half filled").
    pub fill: Option<f64>,
    /// Diameters are uniform in [d_min, d_max], m.
    pub d_min: f64,
    pub d_max: f64,
    /// kg/m³; the 2D mass per unit thickness is ρπr².
    pub density: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactSection {
    pub e_n: f64,
    pub e_n_wall: f64,
    pub e_t: f64,
    pub mu: f64,
    pub mu_wall: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverSection {
    /// Time step h, s.
    pub dt: f64,
    pub theta: f64,
    /// Tolerance of the `Quad` criterion.
    pub tol: f64,
    pub check_every: u32,
    pub max_checks: u32,
    pub relaxation: f64,
    /// Alert distance of the broad phase, in mean diameters.
    pub alert_d: f64,
    /// Re-sort grains spatially every this many steps (0: never).
    pub resort_every: u32,
    /// Engine threads (results do not depend on it).
    pub threads: u32,
    /// A grain faster than this (m/s) stops the run: something blew up.
    pub max_speed: f64,
    /// Which candidates enter the contact problem: `predicted_gap` (g(q̃) ≤ 0, LMGC90's
    /// RST_CLB), `gap_term` (also open candidates, u_n + g/(θh) ≥ 0) or `closing_gap` (only the
    /// open candidates closing within the step); docs/physics.md §2.4.
    pub activation: String,
    /// Chebyshev acceleration of the NLGS sweeps with this Gauss–Seidel spectral radius; 0 for
    /// plain NLGS (docs/physics.md §2.5).
    pub chebyshev_rho: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProtocolSection {
    pub runs: u32,
    pub seed: u64,
    pub n_frames: u32,
    pub transient_turns: f64,
    /// Settling ends when the mean kinetic energy per grain falls below
    /// `settle_ke * m̄ g d̄` (and at least `settle_min_s` have passed).
    pub settle_ke: f64,
    pub settle_min_s: f64,
    pub settle_max_s: f64,
    /// Wall-clock seconds between checkpoints of a running simulation.
    pub checkpoint_s: f64,
    /// Frames per Parquet row group (bounds the recorder's memory).
    pub frames_per_row_group: u32,
    /// Frames per Parquet part file; a checkpoint is taken when a part closes.
    pub frames_per_part: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct DrumConfig {
    /// Name of the preset this config started from, if any (informational).
    pub preset: Option<String>,
    pub drum: DrumSection,
    pub grains: GrainsSection,
    pub contact: ContactSection,
    pub solver: SolverSection,
    pub protocol: ProtocolSection,
}

impl Default for DrumSection {
    fn default() -> Self {
        Self {
            radius: 0.225,
            rpm: vec![2.0, 6.0, 12.0],
        }
    }
}
impl Default for GrainsSection {
    fn default() -> Self {
        Self {
            n: None,
            fill: None,
            d_min: 3.0e-3,
            d_max: 3.6e-3,
            density: 2700.0,
        }
    }
}
impl Default for ContactSection {
    fn default() -> Self {
        Self {
            e_n: 0.46,
            e_n_wall: 0.46,
            e_t: 0.0,
            mu: 0.4,
            mu_wall: 0.95,
        }
    }
}
impl Default for SolverSection {
    fn default() -> Self {
        Self {
            dt: 5.0e-4,
            theta: 0.5,
            tol: 1.666e-4,
            check_every: 50,
            max_checks: 200,
            relaxation: 1.0,
            alert_d: 0.05,
            resort_every: 200,
            threads: 1,
            max_speed: 20.0,
            activation: Activation::default().name().to_string(),
            chebyshev_rho: 0.0,
        }
    }
}
impl Default for ProtocolSection {
    fn default() -> Self {
        Self {
            runs: 20,
            seed: 1,
            n_frames: 400,
            transient_turns: 1.0,
            settle_ke: 1.0e-4,
            settle_min_s: 0.2,
            settle_max_s: 5.0,
            checkpoint_s: 300.0,
            frames_per_row_group: 10,
            frames_per_part: 100,
        }
    }
}

/// More disks than any workstation's memory holds for a run (and than its u32 indices suit):
/// refused at validation instead of dying in the allocator.
pub const MAX_GRAINS: u32 = 10_000_000;

pub const PRESETS: &[(&str, &str)] = &[
    ("paper", include_str!("../presets/paper.toml")),
    ("paper-lite", include_str!("../presets/paper-lite.toml")),
    ("quick", include_str!("../presets/quick.toml")),
];

impl DrumConfig {
    pub fn preset(name: &str) -> Result<Self> {
        let text = PRESETS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| *t)
            .ok_or_else(|| {
                let names: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
                bad(
                    "preset",
                    format!("{name:?}"),
                    &format!("one of {}", names.join(", ")),
                )
            })?;
        let mut config = Self::from_toml(text)?;
        config.preset = Some(name.to_string());
        Ok(config)
    }

    /// Parses TOML (unknown keys are errors: a typo must not silently fall back to a default).
    pub fn from_toml(text: &str) -> Result<Self> {
        let config: Self = toml::from_str(text).map_err(|e| {
            Error::config("config", format!("config: {}", one_line(&e.to_string())))
        })?;
        config.validated()
    }

    pub fn from_json(text: &str) -> Result<Self> {
        let config: Self = serde_json::from_str(text).map_err(|e| {
            Error::config("config", format!("config: {}", one_line(&e.to_string())))
        })?;
        config.validated()
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a config always serialises")
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serialises")
    }

    /// This config's campaign identity ([`campaign_identity`]).
    pub fn campaign_identity(&self) -> serde_json::Value {
        let value = serde_json::to_value(self).expect("a config always serialises");
        campaign_identity(&value)
    }

    pub fn mean_diameter(&self) -> f64 {
        0.5 * (self.grains.d_min + self.grains.d_max)
    }

    /// Mean disk area for diameters uniform in [d_min, d_max]: π/4 · E[d²].
    pub fn mean_disk_area(&self) -> f64 {
        let (a, b) = (self.grains.d_min, self.grains.d_max);
        PI / 4.0 * (a * a + a * b + b * b) / 3.0
    }

    /// The number of disks, given directly or derived from `fill`.
    pub fn n_grains(&self) -> u32 {
        match (self.grains.n, self.grains.fill) {
            (Some(n), _) => n,
            (None, Some(fill)) => {
                let area = PI * self.drum.radius * self.drum.radius;
                (fill * area / self.mean_disk_area()).round().max(1.0) as u32
            }
            (None, None) => 0,
        }
    }

    /// Fraction of the drum's area covered by the disks.
    pub fn fill_fraction(&self) -> f64 {
        let area = PI * self.drum.radius * self.drum.radius;
        self.n_grains() as f64 * self.mean_disk_area() / area
    }

    pub fn omega(rpm: f64) -> f64 {
        rpm * 2.0 * PI / 60.0
    }

    /// Steps between frames at `rpm`, when one turn splits into a whole number of steps per frame.
    pub fn steps_per_frame(&self, rpm: f64) -> Result<u64> {
        let period = 60.0 / rpm.abs();
        let exact = period / (self.protocol.n_frames as f64 * self.solver.dt);
        let rounded = exact.round();
        if rounded < 1.0 || (exact - rounded).abs() > 1e-6 * exact.max(1.0) {
            return Err(Error::config(
                "solver.dt",
                format!(
                    "solver.dt = {}: one turn at {rpm} rpm over protocol.n_frames = {} frames is \
                 {exact:.4} steps per frame; allowed: a whole number (e.g. dt = {:.6e})",
                    self.solver.dt,
                    self.protocol.n_frames,
                    period / (self.protocol.n_frames as f64 * exact.round().max(1.0))
                ),
            ));
        }
        Ok(rounded as u64)
    }

    /// Checks every field; returns the config unchanged when all are in range.
    pub fn validated(self) -> Result<Self> {
        self.validate()?;
        Ok(self)
    }
}

/// Fields of a resolved config that two runs of one campaign may differ in: `drum.rpm` and
/// `protocol.runs` may grow (more speeds, more runs); `solver.threads` and
/// `protocol.checkpoint_s` do not change the records (protocol tests check it bit for bit);
/// `preset` is a name.
pub const NOT_IN_IDENTITY: &[&[&str]] = &[
    &["drum", "rpm"],
    &["protocol", "runs"],
    &["solver", "threads"],
    &["protocol", "checkpoint_s"],
    &["preset"],
];

/// The campaign identity of a resolved config (as JSON): the config without
/// [`NOT_IN_IDENTITY`]. The one definition: Python's `drumrheo.sim.identity` checks
/// `DIR/config.toml` with it (through `_core.campaign_identity`), and a checkpoint stores it to
/// refuse another campaign's run. Missing fields are ignored, so it applies to any JSON object.
pub fn campaign_identity(config: &serde_json::Value) -> serde_json::Value {
    let mut out = config.clone();
    for path in NOT_IN_IDENTITY {
        let (last, parents) = path.split_last().expect("non-empty paths");
        let mut node = Some(&mut out);
        for key in parents {
            node = node.and_then(|n| n.get_mut(*key));
        }
        if let Some(serde_json::Value::Object(map)) = node {
            map.remove(*last);
        }
    }
    out
}

fn one_line(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The numbers the engine's step needs, resolved from a validated config.
pub fn engine_params(c: &DrumConfig) -> EngineParams {
    let d = c.mean_diameter();
    EngineParams {
        dt: c.solver.dt,
        theta: c.solver.theta,
        gravity: 9.81,
        e_n: c.contact.e_n,
        e_n_wall: c.contact.e_n_wall,
        e_t: c.contact.e_t,
        mu: c.contact.mu,
        mu_wall: c.contact.mu_wall,
        tol: c.solver.tol,
        check_every: c.solver.check_every,
        max_checks: c.solver.max_checks,
        relaxation: c.solver.relaxation,
        alert: c.solver.alert_d * d,
        resort_every: c.solver.resort_every,
        threads: c.solver.threads,
        max_speed: c.solver.max_speed,
        mean_diameter: d,
        activation: Activation::from_name(&c.solver.activation).unwrap_or_default(),
        chebyshev_rho: c.solver.chebyshev_rho,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_paper_is_the_reference() {
        let paper = DrumConfig::preset("paper").unwrap();
        assert_eq!(paper.n_grains(), 7183);
        assert!((paper.fill_fraction() * 2.0 - 0.775).abs() < 0.002);
        assert_eq!(paper.steps_per_frame(2.0).unwrap(), 150);
        assert_eq!(paper.steps_per_frame(6.0).unwrap(), 50);
        assert_eq!(paper.steps_per_frame(12.0).unwrap(), 25);
        let quick = DrumConfig::preset("quick").unwrap();
        assert!(quick.n_grains() > 100 && quick.n_grains() < 2000);
    }

    /// paper-lite is the paper campaign with 2 runs per speed, nothing else changed.
    #[test]
    fn paper_lite_is_paper_with_two_runs() {
        let mut lite = DrumConfig::preset("paper-lite").unwrap();
        assert_eq!(lite.protocol.runs, 2);
        lite.protocol.runs = 20;
        lite.preset = Some("paper".into());
        assert_eq!(lite, DrumConfig::preset("paper").unwrap());
    }

    #[test]
    fn bad_fields_name_field_value_and_range() {
        let err = DrumConfig::preset("nope").unwrap_err().to_string();
        assert!(err.contains("preset") && err.contains("paper"), "{err}");
        let mut c = DrumConfig::preset("quick").unwrap();
        c.grains.d_min = -1e-3;
        let err = c.validate().unwrap_err().to_string();
        assert!(
            err.starts_with("grains.d_min = -0.001") && err.contains("> 0"),
            "{err}"
        );
        let mut c = DrumConfig::preset("quick").unwrap();
        c.solver.chebyshev_rho = 0.3;
        let err = c.validate().unwrap_err().to_string();
        assert!(
            err.starts_with("solver.chebyshev_rho = 0.3") && err.contains("[0.5, 1)"),
            "{err}"
        );
        let mut c = DrumConfig::preset("quick").unwrap();
        c.grains.n = None;
        c.grains.fill = Some(1.2);
        let err = c.validate().unwrap_err().to_string();
        assert!(
            err.contains("grains.fill") && err.contains("0 < fill < 1"),
            "{err}"
        );
        let mut c = DrumConfig::preset("quick").unwrap();
        c.contact.mu = f64::NAN;
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("contact.mu = NaN"));
        let mut c = DrumConfig::preset("quick").unwrap();
        c.solver.dt = 0.01;
        assert!(c.validate().unwrap_err().to_string().contains("ΩR·dt"));
        let err = DrumConfig::from_toml("[grains]\nradius = 3")
            .unwrap_err()
            .to_string();
        assert!(err.contains("radius"), "{err}");
    }

    #[test]
    fn toml_and_json_round_trip() {
        let c = DrumConfig::preset("paper").unwrap();
        assert_eq!(DrumConfig::from_toml(&c.to_toml()).unwrap(), c);
        assert_eq!(DrumConfig::from_json(&c.to_json()).unwrap(), c);
    }

    #[test]
    fn campaign_identity_drops_only_the_growable_and_ignored_fields() {
        let c = DrumConfig::preset("quick").unwrap();
        let id = c.campaign_identity();
        assert!(id.get("preset").is_none());
        assert!(id["drum"].get("rpm").is_none() && id["protocol"].get("runs").is_none());
        assert!(id["solver"].get("threads").is_none());
        assert!(id["protocol"].get("checkpoint_s").is_none());
        assert_eq!(id["grains"], serde_json::to_value(&c.grains).unwrap());
        let mut grown = c.clone();
        grown.drum.rpm.push(3.0);
        grown.protocol.runs += 4;
        grown.solver.threads = 2;
        grown.protocol.checkpoint_s = 7.0;
        grown.preset = None;
        assert_eq!(grown.campaign_identity(), id);
        let mut other = c.clone();
        other.contact.mu /= 2.0;
        assert_ne!(other.campaign_identity(), id);
    }
}
