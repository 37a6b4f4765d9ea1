//! The checkpoint file: magic, u64 length + JSON position, u64 length + engine snapshot (empty in
//! phase `done`), FNV-1a 64 of everything before it. Written atomically; a damaged file or one
//! of another run is refused.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::plan::{run_steps, Phase, RunSpec};
use super::position::Position;
use crate::config::{campaign_identity, DrumConfig};
use crate::error::{Error, Result};
use crate::packing::SettleCriterion;
use crate::state_file::{self, fnv1a};
use drumrheo_engine::World;

const CHECKPOINT_MAGIC: &[u8; 16] = b"DRUMRHEO-CKPT-01";

/// Who the checkpoint belongs to; a resume refuses a checkpoint of another run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(super) struct Identity {
    /// The config's campaign identity ([`campaign_identity`]): what does not change a run's
    /// records is left out, so a run resumes after its campaign grew (more speeds, more runs),
    /// on another thread count or with another checkpoint interval.
    pub(super) config: serde_json::Value,
    pub(super) rpm: f64,
    pub(super) run: u32,
    pub(super) seed: u64,
    pub(super) contacts: bool,
}

impl Identity {
    /// Whether a stored identity is of the run `wanted` describes. The stored config goes
    /// through [`campaign_identity`] again, so checkpoints written when the identity was a whole
    /// config with those fields blanked (threads 1, no speeds, …) still match.
    pub(super) fn same_run(&self, wanted: &Identity) -> bool {
        Identity {
            config: campaign_identity(&self.config),
            ..self.clone()
        } == *wanted
    }

    /// Whether the stored identity is of the run `wanted` describes but for the `[solver]`
    /// section: what a branch (`RunSpec::branch_from`) may change.
    pub(super) fn same_run_but_solver(&self, wanted: &Identity) -> bool {
        let without_solver = |config: &serde_json::Value| {
            let mut config = campaign_identity(config);
            if let Some(table) = config.as_object_mut() {
                table.remove("solver");
            }
            config
        };
        Identity {
            config: without_solver(&self.config),
            ..self.clone()
        } == Identity {
            config: without_solver(&wanted.config),
            ..wanted.clone()
        }
    }
}

pub(super) fn identity(spec: &RunSpec) -> Identity {
    Identity {
        config: spec.config.campaign_identity(),
        rpm: spec.rpm,
        run: spec.run,
        seed: spec.seed,
        contacts: spec.contacts,
    }
}

/// Checkpoint layout: magic, u64 length + JSON position, u64 length + engine snapshot (empty in
/// phase `done`), FNV-1a 64 of everything before it.
pub(super) fn encode_checkpoint(pos: &Position, world: Option<&World>) -> Vec<u8> {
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

/// The position and engine state in a checkpoint file's `bytes`; a damaged file is refused,
/// naming `path`.
pub(super) fn decode_checkpoint(bytes: &[u8], path: &Path) -> Result<(Position, Option<World>)> {
    decode(bytes, None).map_err(|message| Error::Checkpoint {
        path: path.to_path_buf(),
        message,
    })
}

/// [`decode_checkpoint`] with the engine state continued under `config`'s contact law and
/// solver (`state_file::restore_under`): the start of a branch.
pub(super) fn decode_checkpoint_under(
    bytes: &[u8],
    path: &Path,
    config: &DrumConfig,
) -> Result<(Position, Option<World>)> {
    decode(bytes, Some(config)).map_err(|message| Error::Checkpoint {
        path: path.to_path_buf(),
        message,
    })
}

fn decode(
    bytes: &[u8],
    under: Option<&DrumConfig>,
) -> std::result::Result<(Position, Option<World>), String> {
    let head = CHECKPOINT_MAGIC.len();
    if bytes.len() < head + 24 {
        return Err("not a drumrheo checkpoint (bad magic)".into());
    }
    let json_len = position_len(bytes)? as usize;
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    if fnv1a(body) != u64::from_le_bytes(tail.try_into().expect("8 bytes")) {
        return Err("checksum mismatch: the file is damaged or truncated".into());
    }
    let read_len = |at: usize| -> std::result::Result<usize, String> {
        body.get(at..at + 8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
            .ok_or_else(|| "truncated".to_string())
    };
    let json = body
        .get(head + 8..head + 8 + json_len)
        .ok_or("truncated position")?;
    let pos = parse_position(json)?;
    let at = head + 8 + json_len;
    let state_len = read_len(at)?;
    let state = body
        .get(at + 8..at + 8 + state_len)
        .ok_or("truncated state")?;
    if at + 8 + state_len != body.len() {
        return Err("trailing bytes".into());
    }
    let world = match (state.is_empty(), under) {
        (true, _) => None,
        (false, None) => Some(state_file::restore(state).map_err(|e| e.to_string())?),
        (false, Some(config)) => {
            Some(state_file::restore_under(state, config).map_err(|e| e.to_string())?)
        }
    };
    Ok((pos, world))
}

/// Where a run in flight is, as of its last checkpoint: what `drumrheo info` shows. Read from the
/// checkpoint's position record only (a few kB), not its engine snapshot, and without verifying
/// the checksum (resuming does): a run's progress since that checkpoint is not seen.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckpointProgress {
    pub phase: Phase,
    /// Steps done over all phases.
    pub step: u64,
    /// Settling (as it ended, or its cap while it goes on) + transient + recording steps.
    pub steps_total: u64,
    /// Simulated time, t = step · h (the grains table's `t`).
    pub sim_time_s: f64,
    pub frames: u32,
    pub n_frames: u32,
    /// Wall seconds over every session of the run so far.
    pub wall_s: f64,
    pub sessions: u32,
    /// The remaining steps at the wall rate of the steps done since settling ended (of all steps
    /// while settling); `None` when no step was timed yet or the run is done.
    pub eta_s: Option<f64>,
}

/// The metadata keys a progress needs (the rest of `run_metadata` is ignored).
#[derive(Deserialize)]
struct PlannedRun {
    dt: f64,
    steps_per_frame: u64,
    transient_steps: u64,
    n_frames: u32,
    config: serde_json::Value,
}

/// The progress recorded in the checkpoint at `path`; a file that is not a readable checkpoint
/// is refused, naming it.
pub fn checkpoint_progress(path: &Path) -> Result<CheckpointProgress> {
    let refuse = |message: String| Error::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let pos = read_position(path).map_err(refuse)?;
    let plan: PlannedRun = serde_json::from_str(&pos.metadata)
        .map_err(|e| refuse(format!("bad run metadata: {e}")))?;
    let settle_steps = if pos.phase == Phase::Settling {
        let config = DrumConfig::from_json(&plan.config.to_string())?;
        SettleCriterion::step_bounds(&config).1
    } else {
        pos.settle.steps
    };
    let steps_total = run_steps(
        settle_steps,
        plan.transient_steps,
        plan.n_frames,
        plan.steps_per_frame,
    );
    let step = pos.settling.steps + pos.transient.steps + pos.recording.steps;
    let t = &pos.timings;
    let wall_s = t.settling_s + t.transient_s + t.recording_s + t.checkpoint_s;
    let moving = pos.transient.steps + pos.recording.steps;
    let rate = if moving > 0 {
        Some((t.transient_s + t.recording_s) / moving as f64)
    } else if step > 0 {
        Some(wall_s / step as f64)
    } else {
        None
    };
    Ok(CheckpointProgress {
        phase: pos.phase,
        step,
        steps_total,
        sim_time_s: step as f64 * plan.dt,
        frames: pos.frames,
        n_frames: plan.n_frames,
        wall_s,
        sessions: t.sessions,
        eta_s: rate
            .filter(|_| pos.phase != Phase::Done)
            .map(|r| steps_total.saturating_sub(step) as f64 * r),
    })
}

/// The position record at the head of a checkpoint file, read without the snapshot behind it.
fn read_position(path: &Path) -> std::result::Result<Position, String> {
    use std::io::Read;
    let mut file = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let mut head = [0u8; HEAD_LEN];
    file.read_exact(&mut head)
        .map_err(|_| "not a drumrheo checkpoint (too short)".to_string())?;
    let len = position_len(&head)?;
    let size = file.metadata().map_err(|e| e.to_string())?.len();
    if len > size.saturating_sub(head.len() as u64) {
        return Err("truncated position".into());
    }
    let mut json = vec![0u8; len as usize];
    file.read_exact(&mut json)
        .map_err(|_| "truncated position".to_string())?;
    parse_position(&json)
}

/// The magic and the position record's length (u64 LE): how both readers begin.
const HEAD_LEN: usize = CHECKPOINT_MAGIC.len() + 8;

/// The position record's length, from a checkpoint's first [`HEAD_LEN`] bytes.
fn position_len(head: &[u8]) -> std::result::Result<u64, String> {
    match head.get(..HEAD_LEN) {
        Some(h) if h.starts_with(CHECKPOINT_MAGIC) => Ok(u64::from_le_bytes(
            h[CHECKPOINT_MAGIC.len()..].try_into().expect("8 bytes"),
        )),
        _ => Err("not a drumrheo checkpoint (bad magic)".into()),
    }
}

fn parse_position(json: &[u8]) -> std::result::Result<Position, String> {
    serde_json::from_slice(json).map_err(|e| format!("bad position record: {e}"))
}
