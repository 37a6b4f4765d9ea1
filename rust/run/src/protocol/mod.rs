//! One run of the protocol of docs/physics.md §1, start to finish, streamed to the dataset of
//! docs/dataset.md: settle → transient turns → `n_frames` frames over one turn.
//!
//! The run is a small state machine whose whole position (phase, frame, part, statistics
//! accumulators, the stats rows of the open part, totals) lives in [`Position`], so that a
//! checkpoint = engine snapshot + `Position` resumes to records identical to an uninterrupted run:
//!
//! * **Frames.** With `s = steps_per_frame(rpm)` (a whole number, checked by the config) and the
//!   recording starting at step `s0` (end of the transient), frame `k` is taken at the end of step
//!   `s0 + (k + 1)·s`, so the `n_frames` frames are equally spaced over exactly one turn and every
//!   frame follows at least one step after any checkpoint (a restored world has no last-step
//!   contacts; the contact moment S needs them). The transient lasts
//!   `round(transient_turns · n_frames · s)` steps (whole turns are exact).
//! * **Parts.** Part `p` of `grains` (and `contacts`) holds frames `[p·F, (p+1)·F)` with
//!   `F = frames_per_part`; part `p` of `stats` holds the rows written while that part was open,
//!   part 0 also the settling and transient rows (frame = −1, one every `s` steps of a phase and
//!   one at its end). Boundaries depend on frames only, never on wall-clock time.
//! * **Checkpoints** go to the file the caller names (`RunPaths::checkpoint`; atomic write) at every part
//!   close, when the recording starts, every `checkpoint_s` wall seconds while settling or in the
//!   transient, and when a run is stopped before recording. A part is only ever restarted from its
//!   first frame: during recording the open part's rows are not checkpointed (they can be tens of
//!   MB); choose `frames_per_part` to bound the work a kill can lose. Stats rows are few (one per
//!   frame interval), so the open stats part is buffered in memory and checkpointed with the run.
//! * **Crash safety.** Parquet files are written as `.tmp` and renamed when closed (recorder);
//!   resuming removes stale `.tmp` files and parts the checkpoint does not cover. When the last
//!   part is closed a final checkpoint in phase `done` (no snapshot) keeps the run's summary, so a
//!   kill between the last part and the caller's manifest never repeats the run.
//!
//! Settling is the loop of [`crate::packing::settle`] (same criterion, same step count — a test
//! checks it), unrolled here because it must emit stats rows, checkpoint and stop between steps.
//!
//! Files: [`plan`] (what a run will do), [`position`] (where it is), [`checkpoint`] (the
//! checkpoint file), [`summary`] (what it reports), [`machine`] (the state machine that steps,
//! records and checkpoints), [`cleanup`] (stale files on a fresh start or a resume).

mod checkpoint;
mod cleanup;
mod machine;
mod plan;
mod position;
mod summary;
#[cfg(test)]
mod tests;

pub use checkpoint::{checkpoint_progress, CheckpointProgress};
pub use machine::{run, Control, Progress};
pub use plan::{run_metadata, Phase, RunPaths, RunSpec};
pub use summary::{
    BranchPoint, FilesSummary, PhaseTotals, RunOutcome, RunSummary, SettleSummary, SolverSummary,
    TableTotals, Timings,
};

/// Version of the dataset schema this engine writes (docs/dataset.md `schema_version`).
pub const SCHEMA_VERSION: u32 = 1;
