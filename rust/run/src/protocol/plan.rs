//! What a run will do: its spec (config, speed, run, seed), its phases, and the step counts
//! fixed by the spec (recomputed identically on resume, so not part of a checkpoint).

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use super::position::Position;
use super::SCHEMA_VERSION;
use crate::config::DrumConfig;
use crate::error::Result;
use crate::packing::SettleCriterion;
use crate::records::Table;
use drumrheo_engine::World;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    Settling,
    Transient,
    Recording,
    Done,
}

impl Phase {
    pub fn as_str(self) -> &'static str {
        match self {
            Phase::Settling => "settling",
            Phase::Transient => "transient",
            Phase::Recording => "recording",
            Phase::Done => "done",
        }
    }
}

/// Where one run writes. The caller (Python's `drumrheo.data.paths.run_paths`) owns the dataset
/// layout; the engine only names the parts inside a table's directory ([`RunPaths::part`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RunPaths {
    pub grains_dir: PathBuf,
    pub contacts_dir: PathBuf,
    pub stats_dir: PathBuf,
    /// The checkpoint file (written atomically, via `<name>.tmp`).
    pub checkpoint: PathBuf,
}

impl RunPaths {
    pub fn dir(&self, table: Table) -> &Path {
        match table {
            Table::Grains => &self.grains_dir,
            Table::Contacts => &self.contacts_dir,
            Table::Stats => &self.stats_dir,
        }
    }

    /// `<table dir>/part-<k>.parquet`; readers take parts in the numeric order of `k`.
    pub fn part(&self, table: Table, k: u32) -> PathBuf {
        self.dir(table).join(format!("part-{k}.parquet"))
    }
}

/// k of a `part-<k>.parquet` file name ([`RunPaths::part`]), None for any other name.
pub(super) fn part_index(name: &str) -> Option<u32> {
    name.strip_prefix("part-")?
        .strip_suffix(".parquet")?
        .parse()
        .ok()
}

/// What one run is: the campaign config, the speed, the run index and its seed, and where it
/// writes.
#[derive(Debug, Clone)]
pub struct RunSpec {
    pub config: DrumConfig,
    pub paths: RunPaths,
    /// How messages name the run (`rpm=6/run=0`, Python's `run_label`).
    pub label: String,
    pub rpm: f64,
    pub run: u32,
    /// The run's own seed (already mixed from the campaign's base seed by the caller).
    pub seed: u64,
    /// Engine threads; results do not depend on it, so it is not part of the run's identity.
    pub threads: u32,
    /// Also record the `contacts` table.
    pub contacts: bool,
    /// Wall time between progress reports (a few hundred ms; tests use 0: every step).
    pub progress_interval: Duration,
    /// A checkpoint of another run taken in its transient, started from when this run has no
    /// checkpoint of its own: the same drum, grains, protocol, speed and seed, only `[solver]`
    /// may differ (not `dt`), so the run continues that flow under its own solver settings
    /// (machine::branch). How a numerics study tightens the tolerance without paying for the
    /// costly first avalanche at the tight setting.
    pub branch_from: Option<PathBuf>,
}

/// Numbers fixed by the spec (not part of the checkpoint: recomputed identically on resume).
pub(super) struct Plan {
    pub(super) steps_per_frame: u64,
    pub(super) transient_steps: u64,
    pub(super) n_frames: u32,
    pub(super) frames_per_part: u32,
    pub(super) frames_per_row_group: usize,
    pub(super) settle_min_steps: u64,
    pub(super) settle_max_steps: u64,
    pub(super) omega: f64,
    pub(super) mean_diameter: f64,
    pub(super) checkpoint_every: Duration,
}

impl Plan {
    pub(super) fn new(spec: &RunSpec) -> Result<Self> {
        // The run's speed need not be in the config's list: check it with the same rules.
        let mut c = spec.config.clone();
        c.drum.rpm = vec![spec.rpm];
        c.validate()?;
        let p = &c.protocol;
        let steps_per_frame = c.steps_per_frame(spec.rpm)?;
        let per_turn = p.n_frames as f64 * steps_per_frame as f64;
        let (settle_min_steps, settle_max_steps) = SettleCriterion::step_bounds(&c);
        Ok(Self {
            steps_per_frame,
            transient_steps: (p.transient_turns * per_turn).round() as u64,
            n_frames: p.n_frames,
            frames_per_part: p.frames_per_part,
            frames_per_row_group: p.frames_per_row_group as usize,
            settle_min_steps,
            settle_max_steps,
            omega: DrumConfig::omega(spec.rpm),
            mean_diameter: c.mean_diameter(),
            checkpoint_every: Duration::from_secs_f64(p.checkpoint_s.min(1.0e9)),
        })
    }

    pub(super) fn total_steps(&self, pos: &Position) -> u64 {
        let settle = if pos.phase == Phase::Settling {
            self.settle_max_steps
        } else {
            pos.settle.steps
        };
        run_steps(
            settle,
            self.transient_steps,
            self.n_frames,
            self.steps_per_frame,
        )
    }
}

/// Steps of a whole run: the settle's (its cap while it still runs), the transient's and the
/// recording's. One formula for the progress a run reports and the one read from its checkpoint.
pub(super) fn run_steps(settle: u64, transient: u64, n_frames: u32, steps_per_frame: u64) -> u64 {
    settle + transient + u64::from(n_frames) * steps_per_frame
}

/// The `drumrheo` key-value metadata of every file of a run (docs/dataset.md).
pub fn run_metadata(spec: &RunSpec, world: &World) -> Result<String> {
    let plan = Plan::new(spec)?;
    let c = &spec.config;
    let value = serde_json::json!({
        "schema_version": SCHEMA_VERSION,
        "package_version": crate::VERSION,
        "rpm": spec.rpm,
        "omega": plan.omega,
        "run": spec.run,
        "seed": spec.seed,
        "drum_radius": c.drum.radius,
        "density": c.grains.density,
        "mean_diameter": c.mean_diameter(),
        "gravity": world.params.gravity,
        "dt": c.solver.dt,
        "n_frames": plan.n_frames,
        "n_grains": world.grains.len(),
        "steps_per_frame": plan.steps_per_frame,
        "transient_steps": plan.transient_steps,
        "config": c,
    });
    Ok(value.to_string())
}
