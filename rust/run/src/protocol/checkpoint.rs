//! The checkpoint file: magic, u64 length + JSON position, u64 length + engine snapshot (empty in
//! phase `done`), FNV-1a 64 of everything before it. Written atomically; a damaged file or one
//! of another run is refused.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::plan::RunSpec;
use super::position::Position;
use crate::config::campaign_identity;
use crate::error::{Error, Result};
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
    decode(bytes).map_err(|message| Error::Checkpoint {
        path: path.to_path_buf(),
        message,
    })
}

fn decode(bytes: &[u8]) -> std::result::Result<(Position, Option<World>), String> {
    let head = CHECKPOINT_MAGIC.len();
    if bytes.len() < head + 24 || &bytes[..head] != CHECKPOINT_MAGIC {
        return Err("not a drumrheo checkpoint (bad magic)".into());
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    if fnv1a(body) != u64::from_le_bytes(tail.try_into().expect("8 bytes")) {
        return Err("checksum mismatch: the file is damaged or truncated".into());
    }
    let read_len = |at: usize| -> std::result::Result<usize, String> {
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
