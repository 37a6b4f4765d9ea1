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
//! * **Checkpoints** go to `DIR/checkpoints/rpm=<rpm>/run=<run>.ckpt` (atomic write) at every part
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

use std::fs;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, DrumConfig};
use crate::packing::{build_world, SettleCriterion};
use crate::recorder::{
    write_atomic, ContactColumns, GrainColumns, ParquetSink, RecordError, StatsRow, Table,
};
use crate::state_file;
use drumrheo_engine::{ContactRecords, GrainRecords, StepStats, World};

/// Version of the dataset schema this engine writes (docs/dataset.md `schema_version`).
pub const SCHEMA_VERSION: u32 = 1;

const CHECKPOINT_MAGIC: &[u8; 16] = b"DRUMRHEO-CKPT-01";

/// The spelling of a speed in paths and JSON keys, identical to Python's `f"{rpm:g}"`
/// (6 significant digits; `6`, `2.5`, `1e-05`, `1.5e+06`).
pub fn rpm_label(rpm: f64) -> String {
    if rpm.is_nan() {
        return "nan".into();
    }
    if rpm.is_infinite() {
        return if rpm > 0.0 { "inf" } else { "-inf" }.into();
    }
    if rpm == 0.0 {
        return if rpm.is_sign_negative() { "-0" } else { "0" }.into();
    }
    fn strip(s: &str) -> String {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s.to_string()
        }
    }
    let sci = format!("{rpm:.5e}");
    let (mantissa, exp) = sci.split_once('e').expect("Rust's {:e} has an exponent");
    let exp: i32 = exp.parse().expect("an integer exponent");
    if !(-4..6).contains(&exp) {
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{}e{sign}{:02}", strip(mantissa), exp.abs())
    } else {
        let precision = (5 - exp) as usize;
        strip(&format!("{rpm:.precision$}"))
    }
}

/// `rpm=<rpm>/run=<run>`: how a run is named in paths and messages.
pub fn run_label(rpm: f64, run: u32) -> String {
    format!("rpm={}/run={run}", rpm_label(rpm))
}

/// `DIR/<table>/rpm=<rpm>/run=<run>`.
pub fn table_dir(out: &Path, table: Table, rpm: f64, run: u32) -> PathBuf {
    out.join(table.name())
        .join(format!("rpm={}", rpm_label(rpm)))
        .join(format!("run={run}"))
}

/// `DIR/<table>/rpm=<rpm>/run=<run>/part-<k>.parquet`.
pub fn part_path(out: &Path, table: Table, rpm: f64, run: u32, part: u32) -> PathBuf {
    table_dir(out, table, rpm, run).join(format!("part-{part}.parquet"))
}

/// `DIR/checkpoints/rpm=<rpm>/run=<run>.ckpt`.
pub fn checkpoint_path(out: &Path, rpm: f64, run: u32) -> PathBuf {
    out.join("checkpoints")
        .join(format!("rpm={}", rpm_label(rpm)))
        .join(format!("run={run}.ckpt"))
}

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

/// What one run is: the campaign config, the speed, the run index and its seed.
#[derive(Debug, Clone)]
pub struct RunSpec {
    pub config: DrumConfig,
    pub out_dir: PathBuf,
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
}

/// A progress report; the callback answers whether to go on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub phase: Phase,
    /// Steps done in this run (settling included).
    pub step: u64,
    /// Steps the run will take: exact once settled; before, the settling bound is assumed.
    pub total_steps: u64,
    pub frames: u32,
    pub n_frames: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    Continue,
    Stop,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunErrorKind {
    /// The config does not allow this run (e.g. the frame spacing is not a whole step count).
    Config,
    /// The engine stopped (non-finite state, a grain escaping, …).
    Engine,
    /// Reading or writing the dataset failed.
    Io,
    /// A checkpoint is damaged or belongs to another run.
    Checkpoint,
}

/// Why a run failed; the message starts with the run's name (`rpm=6/run=0: …`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct RunError {
    pub kind: RunErrorKind,
    pub message: String,
}

/// Accumulated over the steps since the last stats row.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
struct RowAcc {
    steps: u32,
    sweeps_sum: u64,
    sweeps_max: u32,
    unconverged: u32,
    max_overlap: f64,
}

impl RowAcc {
    fn add(&mut self, s: &StepStats) {
        self.steps += 1;
        self.sweeps_sum += s.sweeps as u64;
        self.sweeps_max = self.sweeps_max.max(s.sweeps);
        self.unconverged += u32::from(!s.converged);
        self.max_overlap = self.max_overlap.max(s.max_overlap);
    }
}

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
    fn add(&mut self, s: &StepStats, d: f64) {
        self.steps += 1;
        self.sweeps_sum += s.sweeps as u64;
        self.sweeps_max = self.sweeps_max.max(s.sweeps);
        self.unconverged_steps += u64::from(!s.converged);
        self.max_overlap_d = self.max_overlap_d.max(s.max_overlap / d);
    }
}

/// A stats row as kept in the checkpoint (the recorder's row borrows a static phase name).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct StatsRec {
    frame: i32,
    step: u64,
    t: f64,
    phase: Phase,
    kinetic_energy: f64,
    active_contacts: u32,
    candidate_contacts: u32,
    sweeps_mean: f64,
    sweeps_max: u32,
    unconverged_steps: u32,
    max_overlap_d: f64,
    wall_torque: f64,
    wall_power: f64,
    surface_angle_deg: f64,
}

impl StatsRec {
    fn row(&self) -> StatsRow {
        StatsRow {
            frame: self.frame,
            step: self.step,
            t: self.t,
            phase: self.phase.as_str(),
            kinetic_energy: self.kinetic_energy,
            active_contacts: self.active_contacts,
            candidate_contacts: self.candidate_contacts,
            sweeps_mean: self.sweeps_mean,
            sweeps_max: self.sweeps_max,
            unconverged_steps: self.unconverged_steps,
            max_overlap_d: self.max_overlap_d,
            wall_torque: self.wall_torque,
            wall_power: self.wall_power,
            surface_angle_deg: self.surface_angle_deg,
        }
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

/// Who the checkpoint belongs to; a resume refuses a checkpoint of another run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Identity {
    config: DrumConfig,
    rpm: f64,
    run: u32,
    seed: u64,
    contacts: bool,
}

/// Everything about where a run is, besides the engine state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Position {
    identity: Identity,
    phase: Phase,
    /// Settling stops below this mean kinetic energy per grain (J/m), fixed at the start.
    settle_threshold: f64,
    settle: SettleSummary,
    transient_start: u64,
    recording_start: u64,
    /// Frames recorded and closed in parts (a multiple of frames_per_part until the end).
    frames: u32,
    /// Index of the next part to write.
    part: u32,
    acc: RowAcc,
    /// Stats rows of the open stats part.
    pending_stats: Vec<StatsRec>,
    settling: PhaseTotals,
    transient: PhaseTotals,
    recording: PhaseTotals,
    grains: TableTotals,
    contacts: TableTotals,
    stats: TableTotals,
    timings: Timings,
    /// The files' `drumrheo` metadata, fixed when the run started so that a resumed run writes
    /// the same bytes as an uninterrupted one.
    metadata: String,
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

/// Numbers fixed by the spec (not part of the checkpoint: recomputed identically on resume).
struct Plan {
    steps_per_frame: u64,
    transient_steps: u64,
    n_frames: u32,
    frames_per_part: u32,
    frames_per_row_group: usize,
    settle_min_steps: u64,
    settle_max_steps: u64,
    omega: f64,
    mean_diameter: f64,
    checkpoint_every: Duration,
    label: String,
}

impl Plan {
    fn new(spec: &RunSpec) -> Result<Self, ConfigError> {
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
            label: run_label(spec.rpm, spec.run),
        })
    }

    fn total_steps(&self, pos: &Position) -> u64 {
        let settle = if pos.phase == Phase::Settling {
            self.settle_max_steps
        } else {
            pos.settle.steps
        };
        settle + self.transient_steps + self.n_frames as u64 * self.steps_per_frame
    }
}

fn identity(spec: &RunSpec) -> Identity {
    // What does not change a run's records is left out, so a run resumes after its campaign
    // grew (more speeds, more runs: the rules of `drumrheo.runner.prepare_output`), on another
    // thread count or with another checkpoint interval.
    let mut config = spec.config.clone();
    config.solver.threads = 1;
    config.drum.rpm = Vec::new();
    config.protocol.runs = 1;
    config.protocol.checkpoint_s = 1.0;
    config.preset = None;
    Identity {
        config,
        rpm: spec.rpm,
        run: spec.run,
        seed: spec.seed,
        contacts: spec.contacts,
    }
}

/// The `drumrheo` key-value metadata of every file of a run (docs/dataset.md).
pub fn run_metadata(spec: &RunSpec, world: &World) -> Result<String, ConfigError> {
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

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Checkpoint layout: magic, u64 length + JSON position, u64 length + engine snapshot (empty in
/// phase `done`), FNV-1a 64 of everything before it.
fn encode_checkpoint(pos: &Position, world: Option<&World>) -> Vec<u8> {
    let json = serde_json::to_vec(pos).expect("a position always serialises");
    let state = world.map(state_file::save).unwrap_or_default();
    let mut out = Vec::with_capacity(40 + json.len() + state.len());
    out.extend_from_slice(CHECKPOINT_MAGIC);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(&(state.len() as u64).to_le_bytes());
    out.extend_from_slice(&state);
    let sum = fnv1a(&out);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

fn decode_checkpoint(bytes: &[u8]) -> Result<(Position, Option<World>), String> {
    let head = CHECKPOINT_MAGIC.len();
    if bytes.len() < head + 24 || &bytes[..head] != CHECKPOINT_MAGIC {
        return Err("not a drumrheo checkpoint (bad magic)".into());
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    if fnv1a(body) != u64::from_le_bytes(tail.try_into().expect("8 bytes")) {
        return Err("checksum mismatch: the file is damaged or truncated".into());
    }
    let read_len = |at: usize| -> Result<usize, String> {
        body.get(at..at + 8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
            .ok_or_else(|| "truncated".to_string())
    };
    let json_len = read_len(head)?;
    let json = body
        .get(head + 8..head + 8 + json_len)
        .ok_or("truncated position")?;
    let pos: Position =
        serde_json::from_slice(json).map_err(|e| format!("bad position record: {e}"))?;
    let at = head + 8 + json_len;
    let state_len = read_len(at)?;
    let state = body
        .get(at + 8..at + 8 + state_len)
        .ok_or("truncated state")?;
    if at + 8 + state_len != body.len() {
        return Err("trailing bytes".into());
    }
    let world = if state.is_empty() {
        None
    } else {
        Some(state_file::restore(state).map_err(|e| e.to_string())?)
    };
    Ok((pos, world))
}

/// The open part files of the recording.
struct Sinks {
    grains: ParquetSink,
    contacts: Option<ParquetSink>,
    rows: u64,
    contact_rows: u64,
}

/// One run: everything a step loop needs, borrowed from nothing.
struct Runner<'a> {
    spec: &'a RunSpec,
    plan: Plan,
    pos: Position,
    world: World,
    metadata: String,
    ckpt_path: PathBuf,
    sinks: Option<Sinks>,
    grain_buf: GrainRecords,
    contact_buf: ContactRecords,
    n_grains: f64,
}

impl Runner<'_> {
    fn err(&self, kind: RunErrorKind, message: impl std::fmt::Display) -> RunError {
        RunError {
            kind,
            message: format!("{}: {message}", self.plan.label),
        }
    }

    fn record_err(&self, e: RecordError) -> RunError {
        self.err(RunErrorKind::Io, e)
    }

    fn write_checkpoint(&mut self, with_state: bool) -> Result<(), RunError> {
        let t0 = Instant::now();
        let bytes = encode_checkpoint(&self.pos, with_state.then_some(&self.world));
        if let Some(dir) = self.ckpt_path.parent() {
            fs::create_dir_all(dir)
                .map_err(|e| self.err(RunErrorKind::Io, format!("{}: {e}", dir.display())))?;
        }
        write_atomic(&self.ckpt_path, &bytes).map_err(|e| {
            self.err(
                RunErrorKind::Io,
                format!("{}: {e}", self.ckpt_path.display()),
            )
        })?;
        self.pos.timings.checkpoint_s += t0.elapsed().as_secs_f64();
        Ok(())
    }

    /// Pushes a stats row of the current step and resets the accumulators.
    fn stats_row(&mut self, frame: i32, phase: Phase) {
        let s = *self.world.stats();
        let acc = std::mem::take(&mut self.pos.acc);
        self.pos.pending_stats.push(StatsRec {
            frame,
            step: self.world.step_count(),
            t: self.world.time(),
            phase,
            kinetic_energy: s.kinetic_energy,
            active_contacts: s.active_contacts,
            candidate_contacts: s.candidate_contacts,
            sweeps_mean: if acc.steps > 0 {
                acc.sweeps_sum as f64 / acc.steps as f64
            } else {
                0.0
            },
            sweeps_max: acc.sweeps_max,
            unconverged_steps: acc.unconverged,
            max_overlap_d: acc.max_overlap / self.plan.mean_diameter,
            wall_torque: s.wall_torque,
            wall_power: s.wall_power,
            surface_angle_deg: self.world.surface_angle_deg(),
        });
    }

    fn step(&mut self) -> Result<(), RunError> {
        let stats = match self.world.step() {
            Ok(s) => *s,
            Err(e) => return Err(self.err(RunErrorKind::Engine, e)),
        };
        self.pos.acc.add(&stats);
        let d = self.plan.mean_diameter;
        match self.pos.phase {
            Phase::Settling => self.pos.settling.add(&stats, d),
            Phase::Transient => self.pos.transient.add(&stats, d),
            _ => self.pos.recording.add(&stats, d),
        }
        Ok(())
    }

    fn open_sinks(&mut self) -> Result<(), RunError> {
        let (out, rpm, run, part) = (
            &self.spec.out_dir,
            self.spec.rpm,
            self.spec.run,
            self.pos.part,
        );
        let rg = self.plan.frames_per_row_group;
        let grains = ParquetSink::create(
            &part_path(out, Table::Grains, rpm, run, part),
            Table::Grains,
            &self.metadata,
            rg,
        )
        .map_err(|e| self.record_err(e))?;
        let contacts = if self.spec.contacts {
            Some(
                ParquetSink::create(
                    &part_path(out, Table::Contacts, rpm, run, part),
                    Table::Contacts,
                    &self.metadata,
                    rg,
                )
                .map_err(|e| self.record_err(e))?,
            )
        } else {
            None
        };
        self.sinks = Some(Sinks {
            grains,
            contacts,
            rows: 0,
            contact_rows: 0,
        });
        Ok(())
    }

    fn write_frame(&mut self, frame: u32) -> Result<(), RunError> {
        if self.sinks.is_none() {
            self.open_sinks()?;
        }
        let t = self.world.time();
        self.world.grain_records(&mut self.grain_buf);
        let g = &self.grain_buf;
        let cols = GrainColumns {
            radius: &g.radius,
            x: &g.x,
            y: &g.y,
            vx: &g.vx,
            vy: &g.vy,
            omega: &g.omega,
            sxx: &g.sxx,
            sxy: &g.sxy,
            syx: &g.syx,
            syy: &g.syy,
            n_contacts: &g.n_contacts,
        };
        let sinks = self.sinks.as_mut().expect("opened above");
        let result = sinks.grains.write_grains(frame, t, &cols);
        sinks.rows += g.radius.len() as u64;
        if let Err(e) = result {
            return Err(self.record_err(e));
        }
        if self.spec.contacts {
            self.world.contact_records(&mut self.contact_buf);
            let c = &self.contact_buf;
            let cols = ContactColumns {
                i: &c.i,
                j: &c.j,
                cx: &c.cx,
                cy: &c.cy,
                nx: &c.nx,
                ny: &c.ny,
                gap: &c.gap,
                rn: &c.f_n,
                rt: &c.f_t,
                status: &c.status,
            };
            let sinks = self.sinks.as_mut().expect("opened above");
            sinks.contact_rows += c.i.len() as u64;
            let sink = sinks.contacts.as_mut().expect("contacts sink when asked");
            if let Err(e) = sink.write_contacts(frame, &cols) {
                return Err(self.record_err(e));
            }
        }
        Ok(())
    }

    /// Closes the open part of every table, then checkpoints (phase `done` after the last).
    fn close_part(&mut self) -> Result<(), RunError> {
        let (out, rpm, run, part) = (
            self.spec.out_dir.clone(),
            self.spec.rpm,
            self.spec.run,
            self.pos.part,
        );
        if let Some(sinks) = self.sinks.take() {
            let bytes = sinks.grains.finish().map_err(|e| self.record_err(e))?;
            self.pos.grains.parts += 1;
            self.pos.grains.rows += sinks.rows;
            self.pos.grains.bytes += bytes;
            if let Some(c) = sinks.contacts {
                let bytes = c.finish().map_err(|e| self.record_err(e))?;
                self.pos.contacts.parts += 1;
                self.pos.contacts.rows += sinks.contact_rows;
                self.pos.contacts.bytes += bytes;
            }
        }
        let rows = self.pos.pending_stats.len();
        let mut stats = ParquetSink::create(
            &part_path(&out, Table::Stats, rpm, run, part),
            Table::Stats,
            &self.metadata,
            rows.max(1),
        )
        .map_err(|e| self.record_err(e))?;
        for rec in &self.pos.pending_stats {
            if let Err(e) = stats.write_stats(&rec.row()) {
                return Err(self.record_err(e));
            }
        }
        let bytes = stats.finish().map_err(|e| self.record_err(e))?;
        self.pos.stats.parts += 1;
        self.pos.stats.rows += rows as u64;
        self.pos.stats.bytes += bytes;
        self.pos.pending_stats.clear();
        self.pos.part += 1;
        if self.pos.frames >= self.plan.n_frames {
            self.pos.phase = Phase::Done;
            self.write_checkpoint(false)
        } else {
            self.write_checkpoint(true)
        }
    }

    fn summary(&self, already_done: bool) -> RunSummary {
        let p = &self.pos;
        let steps = p.settling.steps + p.transient.steps + p.recording.steps;
        let sweeps: u64 = p.settling.sweeps_sum + p.transient.sweeps_sum + p.recording.sweeps_sum;
        RunSummary {
            rpm: self.spec.rpm,
            omega: self.plan.omega,
            run: self.spec.run,
            seed: self.spec.seed,
            n_grains: self.n_grains as u32,
            dt: self.spec.config.solver.dt,
            steps_per_frame: self.plan.steps_per_frame,
            transient_steps: self.plan.transient_steps,
            n_frames: self.plan.n_frames,
            frames: p.frames,
            contacts: self.spec.contacts,
            threads: self.spec.threads,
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
        }
    }

    fn progress(&self) -> Progress {
        Progress {
            phase: self.pos.phase,
            step: self.world.step_count(),
            total_steps: self.plan.total_steps(&self.pos),
            frames: self.pos.frames,
            n_frames: self.plan.n_frames,
        }
    }

    /// Steps until the run is done or the callback says stop.
    fn drive(
        &mut self,
        on_progress: &mut dyn FnMut(&Progress) -> Control,
    ) -> Result<bool, RunError> {
        let mut last_report = Instant::now();
        let mut last_ckpt = Instant::now();
        let mut phase_start = Instant::now();
        if on_progress(&self.progress()) == Control::Stop {
            return Ok(false);
        }
        while self.pos.phase != Phase::Done {
            match self.pos.phase {
                Phase::Settling => {
                    self.step()?;
                    let k = self.world.step_count();
                    let ke = self.world.stats().kinetic_energy / self.n_grains;
                    let settled = k >= self.plan.settle_min_steps && ke < self.pos.settle_threshold;
                    let done = settled || k >= self.plan.settle_max_steps;
                    if done || k.is_multiple_of(self.plan.steps_per_frame) {
                        self.stats_row(-1, Phase::Settling);
                    }
                    if done {
                        self.pos.settle = SettleSummary {
                            steps: k,
                            time: self.world.time(),
                            mean_kinetic_energy: ke,
                            settled,
                        };
                        self.pos.timings.settling_s += phase_start.elapsed().as_secs_f64();
                        phase_start = Instant::now();
                        self.pos.phase = Phase::Transient;
                        self.pos.transient_start = k;
                        self.world.set_drum_omega(self.plan.omega);
                    }
                }
                Phase::Transient => {
                    if self.world.step_count() - self.pos.transient_start
                        < self.plan.transient_steps
                    {
                        self.step()?;
                        let j = self.world.step_count() - self.pos.transient_start;
                        if j == self.plan.transient_steps
                            || j.is_multiple_of(self.plan.steps_per_frame)
                        {
                            self.stats_row(-1, Phase::Transient);
                        }
                    }
                    if self.world.step_count() - self.pos.transient_start
                        >= self.plan.transient_steps
                    {
                        self.pos.timings.transient_s += phase_start.elapsed().as_secs_f64();
                        phase_start = Instant::now();
                        self.pos.phase = Phase::Recording;
                        self.pos.recording_start = self.world.step_count();
                        self.write_checkpoint(true)?;
                        last_ckpt = Instant::now();
                    }
                }
                Phase::Recording => {
                    self.step()?;
                    let j = self.world.step_count() - self.pos.recording_start;
                    if j.is_multiple_of(self.plan.steps_per_frame) {
                        let frame = (j / self.plan.steps_per_frame - 1) as u32;
                        let t0 = Instant::now();
                        self.write_frame(frame)?;
                        self.stats_row(frame as i32, Phase::Recording);
                        self.pos.frames = frame + 1;
                        let f = self.pos.frames;
                        if f.is_multiple_of(self.plan.frames_per_part) || f == self.plan.n_frames {
                            if f == self.plan.n_frames {
                                self.pos.timings.recording_s += phase_start.elapsed().as_secs_f64();
                                phase_start = Instant::now();
                            }
                            self.close_part()?;
                        }
                        self.pos.timings.writing_s += t0.elapsed().as_secs_f64();
                    }
                }
                Phase::Done => unreachable!("loop condition"),
            }
            let pre_recording = matches!(self.pos.phase, Phase::Settling | Phase::Transient);
            if pre_recording && last_ckpt.elapsed() >= self.plan.checkpoint_every {
                self.add_phase_time(&mut phase_start);
                self.write_checkpoint(true)?;
                last_ckpt = Instant::now();
            }
            if self.pos.phase != Phase::Done && last_report.elapsed() >= self.spec.progress_interval
            {
                last_report = Instant::now();
                if on_progress(&self.progress()) == Control::Stop {
                    self.add_phase_time(&mut phase_start);
                    return Ok(false);
                }
            }
        }
        on_progress(&self.progress());
        Ok(true)
    }

    /// Books the wall time since `since` to the current phase (before a checkpoint or a stop).
    fn add_phase_time(&mut self, since: &mut Instant) {
        let dt = since.elapsed().as_secs_f64();
        *since = Instant::now();
        match self.pos.phase {
            Phase::Settling => self.pos.timings.settling_s += dt,
            Phase::Transient => self.pos.timings.transient_s += dt,
            Phase::Recording => self.pos.timings.recording_s += dt,
            Phase::Done => {}
        }
    }
}

/// Removes `.tmp` files of the run and the parts with index >= `keep_below` (all parts when 0).
fn clean_run_files(spec: &RunSpec, keep_below: u32) -> Result<(), RunError> {
    let label = run_label(spec.rpm, spec.run);
    let io = |path: &Path, e: std::io::Error| RunError {
        kind: RunErrorKind::Io,
        message: format!("{label}: {}: {e}", path.display()),
    };
    for table in [Table::Grains, Table::Contacts, Table::Stats] {
        let dir = table_dir(&spec.out_dir, table, spec.rpm, spec.run);
        let entries = match fs::read_dir(&dir) {
            Ok(entries) => entries,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(e) => return Err(io(&dir, e)),
        };
        for entry in entries {
            let entry = entry.map_err(|e| io(&dir, e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let stale_part = name
                .strip_prefix("part-")
                .and_then(|s| s.strip_suffix(".parquet"))
                .and_then(|k| k.parse::<u32>().ok())
                .is_some_and(|k| k >= keep_below);
            if name.ends_with(".tmp") || stale_part {
                fs::remove_file(entry.path()).map_err(|e| io(&entry.path(), e))?;
            }
        }
    }
    let mut ckpt_tmp = checkpoint_path(&spec.out_dir, spec.rpm, spec.run).into_os_string();
    ckpt_tmp.push(".tmp");
    let _ = fs::remove_file(PathBuf::from(ckpt_tmp));
    Ok(())
}

/// Runs (or resumes from its checkpoint) one run of the protocol, writing its parts and
/// checkpoints under `spec.out_dir`. The caller writes the run manifest after a completed run
/// and then removes the checkpoint ([`checkpoint_path`]).
pub fn run(
    spec: &RunSpec,
    mut on_progress: impl FnMut(&Progress) -> Control,
) -> Result<RunOutcome, RunError> {
    let label = run_label(spec.rpm, spec.run);
    let config_err = |e: ConfigError| RunError {
        kind: RunErrorKind::Config,
        message: format!("{label}: {e}"),
    };
    let plan = Plan::new(spec).map_err(config_err)?;
    let ckpt_path = checkpoint_path(&spec.out_dir, spec.rpm, spec.run);
    let wanted = identity(spec);
    let resumed = match fs::read(&ckpt_path) {
        Ok(bytes) => {
            let ckpt_err = |m: String| RunError {
                kind: RunErrorKind::Checkpoint,
                message: format!("{label}: {}: {m}", ckpt_path.display()),
            };
            let (pos, world) = decode_checkpoint(&bytes).map_err(ckpt_err)?;
            if pos.identity != wanted {
                let what = if pos.identity.contacts != wanted.contacts {
                    "was recorded with a different --contacts setting"
                } else {
                    "belongs to another config or seed"
                };
                return Err(ckpt_err(format!(
                    "{what}; rerun with --overwrite to start this run again"
                )));
            }
            Some((pos, world))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => {
            return Err(RunError {
                kind: RunErrorKind::Io,
                message: format!("{label}: {}: {e}", ckpt_path.display()),
            })
        }
    };
    let (pos, world) = match resumed {
        Some((pos, world)) => {
            clean_run_files(spec, pos.part)?;
            let world = match world {
                Some(mut w) => {
                    if w.params.threads != spec.threads {
                        // The thread pool is built with the world: rebuild it from its state.
                        w.params.threads = spec.threads;
                        w = state_file::restore(&state_file::save(&w)).expect("own snapshot");
                    }
                    w
                }
                None => {
                    // Phase `done`: nothing left to step, only the summary to report.
                    let mut c = spec.config.clone();
                    c.solver.threads = 1;
                    build_world(&c, spec.seed).map_err(config_err)?
                }
            };
            (pos, world)
        }
        None => {
            clean_run_files(spec, 0)?;
            let mut c = spec.config.clone();
            c.solver.threads = spec.threads;
            let world = build_world(&c, spec.seed).map_err(config_err)?;
            let settle_threshold = SettleCriterion::new(&world, &spec.config).threshold;
            let pos = Position {
                identity: wanted,
                phase: Phase::Settling,
                settle_threshold,
                settle: SettleSummary::default(),
                transient_start: 0,
                recording_start: 0,
                frames: 0,
                part: 0,
                acc: RowAcc::default(),
                pending_stats: Vec::new(),
                settling: PhaseTotals::default(),
                transient: PhaseTotals::default(),
                recording: PhaseTotals::default(),
                grains: TableTotals::default(),
                contacts: TableTotals::default(),
                stats: TableTotals::default(),
                timings: Timings::default(),
                metadata: run_metadata(spec, &world).map_err(config_err)?,
            };
            (pos, world)
        }
    };
    let metadata = pos.metadata.clone();
    let n_grains = world.grains.len().max(1) as f64;
    let mut runner = Runner {
        spec,
        plan,
        pos,
        world,
        metadata,
        ckpt_path,
        sinks: None,
        grain_buf: GrainRecords::default(),
        contact_buf: ContactRecords::default(),
        n_grains,
    };
    if runner.pos.phase == Phase::Done {
        return Ok(RunOutcome::Completed(Box::new(runner.summary(true))));
    }
    runner.pos.timings.sessions += 1;
    let finished = runner.drive(&mut on_progress)?;
    if finished {
        return Ok(RunOutcome::Completed(Box::new(runner.summary(false))));
    }
    // Stopped: the open part's `.tmp` files go with their sinks; before the recording the
    // current position is worth a checkpoint (it costs milliseconds), during it the last part
    // close is where a resume starts.
    runner.sinks = None;
    if matches!(runner.pos.phase, Phase::Settling | Phase::Transient) {
        runner.write_checkpoint(true)?;
    }
    Ok(RunOutcome::Interrupted {
        phase: runner.pos.phase,
        step: runner.world.step_count(),
        frames: runner.pos.frames,
        summary: Box::new(runner.summary(false)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::packing::settle;

    #[test]
    fn rpm_labels_match_python_g_format() {
        // Expected values printed by Python 3.11: f"{x:g}".
        for (x, s) in [
            (6.0, "6"),
            (2.5, "2.5"),
            (12.0, "12"),
            (-6.0, "-6"),
            (0.1, "0.1"),
            (1.0 / 3.0, "0.333333"),
            (123456.0, "123456"),
            (1234567.0, "1.23457e+06"),
            (0.0001, "0.0001"),
            (0.00001, "1e-05"),
            (2.0000004, "2"),
            (99999.95, "99999.9"),
            (999999.5, "1e+06"),
            (0.0, "0"),
        ] {
            assert_eq!(rpm_label(x), s, "{x}");
        }
    }

    /// A small drum (≈ 60 disks) and a short protocol: a run in well under a second.
    fn small_spec(name: &str) -> RunSpec {
        let mut c = DrumConfig::preset("quick").unwrap();
        c.drum.radius = 0.025;
        c.grains.n = Some(60);
        c.drum.rpm = vec![24.0];
        c.solver.max_checks = 40;
        // One turn at 24 rpm is 2500 steps of 1 ms; 20 frames → 125 steps per frame.
        c.protocol.n_frames = 20;
        c.protocol.frames_per_part = 8;
        c.protocol.frames_per_row_group = 4;
        c.protocol.transient_turns = 0.1;
        c.protocol.settle_min_s = 0.05;
        c.protocol.settle_max_s = 0.3;
        let dir =
            std::env::temp_dir().join(format!("drumrheo-protocol-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        RunSpec {
            config: c.validated().unwrap(),
            out_dir: dir,
            rpm: 24.0,
            run: 0,
            seed: 7,
            threads: 1,
            contacts: true,
            progress_interval: Duration::ZERO,
        }
    }

    fn files_of(dir: &Path) -> Vec<(String, Vec<u8>)> {
        let mut out = Vec::new();
        for table in ["grains", "contacts", "stats"] {
            let d = dir.join(table).join("rpm=24").join("run=0");
            let mut names: Vec<_> = fs::read_dir(&d)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            names.sort();
            for n in names {
                out.push((format!("{table}/{n}"), fs::read(d.join(&n)).unwrap()));
            }
        }
        out
    }

    fn completed(outcome: RunOutcome) -> RunSummary {
        match outcome {
            RunOutcome::Completed(s) => *s,
            other => panic!("not completed: {other:?}"),
        }
    }

    #[test]
    fn run_writes_parts_and_a_done_checkpoint_and_is_deterministic() {
        let a = small_spec("det-a");
        let s = completed(run(&a, |_| Control::Continue).unwrap());
        assert_eq!(s.frames, 20);
        assert_eq!(s.steps_per_frame, 125);
        assert_eq!(s.transient_steps, 250);
        assert_eq!(s.files.grains.parts, 3); // 8 + 8 + 4 frames
        assert_eq!(s.files.grains.rows, 20 * 60);
        assert_eq!(s.files.stats.parts, 3);
        assert_eq!(
            s.steps,
            s.settle.steps + s.transient_steps + 20 * s.steps_per_frame
        );
        // The settling loop is packing::settle's: same number of steps.
        let mut w = build_world(&a.config, a.seed).unwrap();
        let report = settle(&mut w, &a.config, |_| true).unwrap();
        assert_eq!(report.steps, s.settle.steps);
        // A rerun with the `done` checkpoint in place does nothing.
        let again = completed(run(&a, |_| panic!("must not step")).unwrap());
        assert!(again.already_done);
        let b = small_spec("det-b");
        completed(run(&b, |_| Control::Continue).unwrap());
        assert_eq!(files_of(&a.out_dir), files_of(&b.out_dir));
        fs::remove_dir_all(&a.out_dir).unwrap();
        fs::remove_dir_all(&b.out_dir).unwrap();
    }

    #[test]
    fn stopped_runs_resume_to_identical_files() {
        // The config is in every file's metadata: both runs start with the same one.
        let mut reference = small_spec("ref");
        reference.config.protocol.checkpoint_s = 1e-9;
        completed(run(&reference, |_| Control::Continue).unwrap());
        let expected = files_of(&reference.out_dir);
        // Stop once in settling, once in the transient, once mid-part and once right after a
        // part close; resume each time, with checkpoints on every step before the recording.
        let mut spec = small_spec("resume");
        spec.config.protocol.checkpoint_s = 1e-9;
        let stops = [
            (Phase::Settling, 40u64),
            (Phase::Transient, 0),
            (Phase::Recording, 3 * 125 + 17),
            (Phase::Recording, 8 * 125 + 1),
        ];
        for (phase, after) in stops {
            let mut first: Option<u64> = None;
            let outcome = run(&spec, |p| {
                if p.phase != phase {
                    return Control::Continue;
                }
                let start = *first.get_or_insert(p.step);
                if p.step >= start + after {
                    Control::Stop
                } else {
                    Control::Continue
                }
            })
            .unwrap();
            assert!(
                matches!(outcome, RunOutcome::Interrupted { .. }),
                "{outcome:?}"
            );
            // Nothing partial is left that reads as a part.
            let ckpt = checkpoint_path(&spec.out_dir, 24.0, 0);
            assert!(ckpt.exists());
            // The campaign grows while the run waits (more speeds and runs, another checkpoint
            // interval): the run resumes, and its files keep the metadata of its start.
            spec.config.drum.rpm = vec![24.0, 12.0];
            spec.config.protocol.runs = 5;
            spec.config.protocol.checkpoint_s = 2e-9;
        }
        spec.threads = 2; // threads never change results
        let s = completed(run(&spec, |_| Control::Continue).unwrap());
        assert!(s.timings.sessions >= 5, "{:?}", s.timings);
        let got = files_of(&spec.out_dir);
        let names = |v: &[(String, Vec<u8>)]| v.iter().map(|f| f.0.clone()).collect::<Vec<_>>();
        assert_eq!(names(&got), names(&expected));
        for (g, e) in got.iter().zip(&expected) {
            assert!(g.1 == e.1, "{} differs", g.0);
        }
        fs::remove_dir_all(&reference.out_dir).unwrap();
        fs::remove_dir_all(&spec.out_dir).unwrap();
    }

    #[test]
    fn foreign_or_damaged_checkpoints_are_refused() {
        let spec = small_spec("foreign");
        completed(run(&spec, |_| Control::Continue).unwrap());
        let mut other = spec.clone();
        other.seed = 8;
        let err = run(&other, |_| Control::Continue).unwrap_err();
        assert_eq!(err.kind, RunErrorKind::Checkpoint);
        assert!(err.message.starts_with("rpm=24/run=0: "), "{}", err.message);
        let ckpt = checkpoint_path(&spec.out_dir, 24.0, 0);
        let mut bytes = fs::read(&ckpt).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 1;
        fs::write(&ckpt, &bytes).unwrap();
        let err = run(&spec, |_| Control::Continue).unwrap_err();
        assert!(err.message.contains("checksum"), "{}", err.message);
        fs::remove_dir_all(&spec.out_dir).unwrap();
    }

    #[test]
    fn frame_spacing_must_be_whole_steps() {
        let mut spec = small_spec("spacing");
        spec.rpm = 7.0;
        let err = run(&spec, |_| Control::Continue).unwrap_err();
        assert_eq!(err.kind, RunErrorKind::Config);
        assert!(err.message.contains("steps per frame"), "{}", err.message);
    }
}
