//! What a run reports: settling, solver and file totals, timings. The caller's manifest is
//! built from [`RunSummary`].

use serde::{Deserialize, Serialize};

use super::plan::{Phase, Plan, RunSpec};
use super::position::Position;
use drumrheo_engine::StepStats;

/// Solver totals of one phase.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PhaseTotals {
    pub steps: u64,
    pub sweeps_sum: u64,
    pub sweeps_max: u32,
    pub unconverged_steps: u64,
    /// Largest overlap seen, in mean diameters.
    pub max_overlap_d: f64,
}

impl PhaseTotals {
    pub(super) fn add(&mut self, s: &StepStats, d: f64) {
        self.steps += 1;
        self.sweeps_sum += s.sweeps as u64;
        self.sweeps_max = self.sweeps_max.max(s.sweeps);
        self.unconverged_steps += u64::from(!s.converged);
        self.max_overlap_d = self.max_overlap_d.max(s.max_overlap / d);
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SettleSummary {
    pub steps: u64,
    pub time: f64,
    pub mean_kinetic_energy: f64,
    /// False when `settle_max_s` ran out before the energy criterion was met.
    pub settled: bool,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TableTotals {
    pub parts: u32,
    pub rows: u64,
    pub bytes: u64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    pub settling_s: f64,
    pub transient_s: f64,
    pub recording_s: f64,
    /// Wall seconds spent writing records (inside `recording_s`).
    pub writing_s: f64,
    pub checkpoint_s: f64,
    /// Times the run was started or resumed.
    pub sessions: u32,
}

/// What a finished run reports (the caller's manifest is built from it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub rpm: f64,
    pub omega: f64,
    pub run: u32,
    pub seed: u64,
    pub n_grains: u32,
    pub dt: f64,
    pub steps_per_frame: u64,
    pub transient_steps: u64,
    pub n_frames: u32,
    pub frames: u32,
    pub contacts: bool,
    pub threads: u32,
    pub steps: u64,
    pub settle: SettleSummary,
    pub solver: SolverSummary,
    pub files: FilesSummary,
    pub timings: Timings,
    /// True when this call found the run already finished (checkpoint `done`) and did nothing.
    pub already_done: bool,
    /// Where the run started from another run's checkpoint (`RunSpec::branch_from`), if it did.
    pub branched_from: Option<BranchPoint>,
}

/// The checkpoint a branched run started from (`RunSpec::branch_from`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BranchPoint {
    /// The source checkpoint's path, as given.
    pub checkpoint: String,
    /// The step it was taken at (settling included): the steps before it were the source's.
    pub step: u64,
    /// The source's solver settings; the branch's own are in its config.
    pub solver: serde_json::Value,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolverSummary {
    pub steps: u64,
    pub sweeps_mean: f64,
    pub sweeps_max: u32,
    pub unconverged_steps: u64,
    pub max_overlap_d: f64,
    pub settling: PhaseTotals,
    pub transient: PhaseTotals,
    pub recording: PhaseTotals,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FilesSummary {
    pub grains: TableTotals,
    pub contacts: TableTotals,
    pub stats: TableTotals,
}

#[derive(Debug, Clone, PartialEq)]
pub enum RunOutcome {
    Completed(Box<RunSummary>),
    /// Stopped by the progress callback: partial files removed, the checkpoint kept. The
    /// summary covers the run so far (benchmarks time shortened runs with it).
    Interrupted {
        phase: Phase,
        step: u64,
        frames: u32,
        summary: Box<RunSummary>,
    },
}

/// The summary of a run at position `p`.
pub(super) fn summary(
    spec: &RunSpec,
    plan: &Plan,
    p: &Position,
    n_grains: u32,
    already_done: bool,
) -> RunSummary {
    let steps = p.settling.steps + p.transient.steps + p.recording.steps;
    let sweeps: u64 = p.settling.sweeps_sum + p.transient.sweeps_sum + p.recording.sweeps_sum;
    RunSummary {
        rpm: spec.rpm,
        omega: plan.omega,
        run: spec.run,
        seed: spec.seed,
        n_grains,
        dt: spec.config.solver.dt,
        steps_per_frame: plan.steps_per_frame,
        transient_steps: plan.transient_steps,
        n_frames: plan.n_frames,
        frames: p.frames,
        contacts: spec.contacts,
        threads: spec.threads,
        steps,
        settle: p.settle,
        solver: SolverSummary {
            steps,
            sweeps_mean: if steps > 0 {
                sweeps as f64 / steps as f64
            } else {
                0.0
            },
            sweeps_max: p
                .settling
                .sweeps_max
                .max(p.transient.sweeps_max)
                .max(p.recording.sweeps_max),
            unconverged_steps: p.settling.unconverged_steps
                + p.transient.unconverged_steps
                + p.recording.unconverged_steps,
            max_overlap_d: p
                .settling
                .max_overlap_d
                .max(p.transient.max_overlap_d)
                .max(p.recording.max_overlap_d),
            settling: p.settling,
            transient: p.transient,
            recording: p.recording,
        },
        files: FilesSummary {
            grains: p.grains,
            contacts: p.contacts,
            stats: p.stats,
        },
        timings: p.timings,
        already_done,
        branched_from: p.branched_from.clone(),
    }
}
