//! State files: the bytes of an engine [`Snapshot`]; a restored world continues bit-identically
//! to an uninterrupted one.
//!
//! Layout (little endian): 16-byte magic, u64 length + JSON header (parameters, walls, step,
//! counters), then the grain arrays in slot order and the warm-start cache, then an FNV-1a 64
//! checksum of everything before it, so a truncated or damaged file is refused instead of
//! silently continuing from garbage.
//!
//! Files written before the engine dropped its never-drawn RNG carry an extra `rng` entry in
//! the header; serde skips unknown header fields, so they restore unchanged and the magic stays
//! `DRUMRHEO-STATE-1` (a reader older than that change refuses the new files: "missing field").

use drumrheo_engine::grains::GrainSet;
use drumrheo_engine::walls::{Drum, Segment};
use drumrheo_engine::{EngineParams, Snapshot, World};
use serde::{Deserialize, Serialize};

const MAGIC: &[u8; 16] = b"DRUMRHEO-STATE-1";

use crate::config::engine_params;
use crate::error::{Error, Result};
use crate::DrumConfig;

/// A damaged snapshot: `Error::State`, displayed as `state file: <why>`.
fn damaged(why: impl Into<String>) -> Error {
    Error::State(why.into())
}

#[derive(Serialize, Deserialize)]
struct Header {
    params: EngineParams,
    drum: Option<Drum>,
    segments: Vec<Segment>,
    step: u64,
    unconverged_steps: u64,
    n_grains: u64,
    n_cache: u64,
}

/// FNV-1a 64: the checksum of state files and checkpoints.
pub(crate) fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

pub fn save(world: &World) -> Vec<u8> {
    encode(world.snapshot())
}

pub fn restore(bytes: &[u8]) -> Result<World> {
    decode(bytes).map(World::from_snapshot)
}

/// The saved state continued under `config`'s contact law and solver: the file keeps the
/// settings it was made with, which a benchmark timing another solver from the same flow must
/// not inherit. A config of another number of disks is refused.
pub fn restore_under(bytes: &[u8], config: &DrumConfig) -> Result<World> {
    let mut state = decode(bytes)?;
    let held = state.grains.len();
    if config.n_grains() as usize != held {
        return Err(Error::bad_field(
            "grains.n",
            config.n_grains(),
            &format!("{held}, the number of disks the state holds"),
        ));
    }
    state.params = engine_params(config);
    Ok(World::from_snapshot(state))
}

fn encode(state: Snapshot) -> Vec<u8> {
    let g = &state.grains;
    let header = Header {
        params: state.params,
        drum: state.drum,
        segments: state.segments,
        step: state.step,
        unconverged_steps: state.unconverged_steps,
        n_grains: g.len() as u64,
        n_cache: state.cache.len() as u64,
    };
    let json = serde_json::to_vec(&header).expect("the header always serialises");
    let mut out = Vec::with_capacity(64 + json.len() + g.len() * 84 + state.cache.len() * 24);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    for &id in &g.id {
        out.extend_from_slice(&id.to_le_bytes());
    }
    for v in [
        &g.x,
        &g.y,
        &g.angle,
        &g.vx,
        &g.vy,
        &g.omega,
        &g.radius,
        &g.inv_mass,
        &g.inv_inertia,
    ] {
        for &x in v.iter() {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    for &(k, r_n, r_t) in &state.cache {
        out.extend_from_slice(&k.to_le_bytes());
        out.extend_from_slice(&r_n.to_le_bytes());
        out.extend_from_slice(&r_t.to_le_bytes());
    }
    let sum = fnv1a(&out);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl Reader<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.bytes.len());
        let end = end.ok_or_else(|| damaged("truncated"))?;
        let s = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
    fn f64s(&mut self, n: usize) -> Result<Vec<f64>> {
        let raw = self.take(n.checked_mul(8).ok_or_else(|| damaged("size"))?)?;
        Ok(raw
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8")))
            .collect())
    }
}

fn decode(bytes: &[u8]) -> Result<Snapshot> {
    if bytes.len() < MAGIC.len() + 16 || &bytes[..MAGIC.len()] != MAGIC {
        return Err(damaged("not a drumrheo state file (bad magic)"));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    if fnv1a(body) != u64::from_le_bytes(tail.try_into().expect("8 bytes")) {
        return Err(damaged(
            "checksum mismatch: the file is damaged or truncated",
        ));
    }
    let mut r = Reader {
        bytes: body,
        pos: MAGIC.len(),
    };
    let len = r.u64()? as usize;
    let header: Header =
        serde_json::from_slice(r.take(len)?).map_err(|e| damaged(format!("bad header: {e}")))?;
    let n = header.n_grains as usize;
    let id: Vec<u32> = r
        .take(n.checked_mul(4).ok_or_else(|| damaged("size"))?)?
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes(c.try_into().expect("4")))
        .collect();
    let grains = GrainSet {
        id,
        x: r.f64s(n)?,
        y: r.f64s(n)?,
        angle: r.f64s(n)?,
        vx: r.f64s(n)?,
        vy: r.f64s(n)?,
        omega: r.f64s(n)?,
        radius: r.f64s(n)?,
        inv_mass: r.f64s(n)?,
        inv_inertia: r.f64s(n)?,
    };
    let mut cache = Vec::with_capacity(header.n_cache as usize);
    for _ in 0..header.n_cache {
        let k = r.u64()?;
        let v = r.f64s(2)?;
        cache.push((k, v[0], v[1]));
    }
    if r.pos != body.len() {
        return Err(damaged("trailing bytes"));
    }
    Ok(Snapshot {
        params: header.params,
        drum: header.drum,
        segments: header.segments,
        step: header.step,
        unconverged_steps: header.unconverged_steps,
        grains,
        cache,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_world() -> World {
        let mut g = GrainSet::default();
        g.push(0.0, -0.04, 1.5e-3, 2700.0);
        g.push(3.1e-3, -0.04, 1.6e-3, 2700.0);
        let params = crate::config::engine_params(&crate::DrumConfig::preset("quick").unwrap());
        let mut w = World::new(params, g).with_drum(0.05, 0.3);
        w.advance(20).unwrap();
        w
    }

    /// The bytes a writer from before the RNG's removal produced for the same world: the header
    /// holds one more entry, `rng` (a serialised `Pcg64Mcg`), and the checksum covers it.
    fn with_legacy_rng(bytes: &[u8]) -> Vec<u8> {
        let head = MAGIC.len();
        let len = u64::from_le_bytes(bytes[head..head + 8].try_into().unwrap()) as usize;
        // Spliced as text: a `Pcg64Mcg` state is a u128, which a `serde_json::Value` cannot hold.
        let header = std::str::from_utf8(&bytes[head + 8..head + 8 + len]).unwrap();
        let rng = serde_json::to_string(&crate::seeds::rng_from_seed(7)).unwrap();
        let json = format!("{{\"rng\":{rng},{}", &header[1..]).into_bytes();
        let mut out = bytes[..head].to_vec();
        out.extend_from_slice(&(json.len() as u64).to_le_bytes());
        out.extend_from_slice(&json);
        out.extend_from_slice(&bytes[head + 8 + len..bytes.len() - 8]);
        let sum = fnv1a(&out);
        out.extend_from_slice(&sum.to_le_bytes());
        out
    }

    #[test]
    fn state_files_with_the_legacy_rng_entry_still_restore() {
        let w = small_world();
        let bytes = save(&w);
        let legacy = with_legacy_rng(&bytes);
        assert_ne!(legacy, bytes);
        let restored = restore(&legacy).unwrap();
        assert_eq!(restored.snapshot(), w.snapshot());
        assert_eq!(save(&restored), bytes);
    }
}
