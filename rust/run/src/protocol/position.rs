//! Where a run is: everything besides the engine state that a checkpoint must hold to resume
//! to records identical to an uninterrupted run.

use serde::{Deserialize, Serialize};

use super::checkpoint::Identity;
use super::plan::Phase;
use super::summary::{BranchPoint, PhaseTotals, SettleSummary, TableTotals, Timings};
use crate::records::StatsRow;
use drumrheo_engine::StepStats;

/// Accumulated over the steps since the last stats row.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub(super) struct RowAcc {
    pub(super) steps: u32,
    pub(super) sweeps_sum: u64,
    pub(super) sweeps_max: u32,
    pub(super) unconverged: u32,
    pub(super) max_overlap: f64,
}

impl RowAcc {
    pub(super) fn add(&mut self, s: &StepStats) {
        self.steps += 1;
        self.sweeps_sum += s.sweeps as u64;
        self.sweeps_max = self.sweeps_max.max(s.sweeps);
        self.unconverged += u32::from(!s.converged);
        self.max_overlap = self.max_overlap.max(s.max_overlap);
    }
}

/// Everything about where a run is, besides the engine state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(super) struct Position {
    pub(super) identity: Identity,
    pub(super) phase: Phase,
    /// Settling stops below this mean kinetic energy per grain (J/m), fixed at the start.
    pub(super) settle_threshold: f64,
    pub(super) settle: SettleSummary,
    pub(super) transient_start: u64,
    pub(super) recording_start: u64,
    /// Frames recorded and closed in parts (a multiple of frames_per_part until the end).
    pub(super) frames: u32,
    /// Index of the next part to write.
    pub(super) part: u32,
    pub(super) acc: RowAcc,
    /// Stats rows of the open stats part.
    pub(super) pending_stats: Vec<StatsRow>,
    pub(super) settling: PhaseTotals,
    pub(super) transient: PhaseTotals,
    pub(super) recording: PhaseTotals,
    pub(super) grains: TableTotals,
    pub(super) contacts: TableTotals,
    pub(super) stats: TableTotals,
    pub(super) timings: Timings,
    /// The files' `drumrheo` metadata, fixed when the run started so that a resumed run writes
    /// the same bytes as an uninterrupted one.
    pub(super) metadata: String,
    /// Set when the run started from another run's checkpoint; checkpoints written before
    /// branches existed have none.
    #[serde(default)]
    pub(super) branched_from: Option<BranchPoint>,
}
