//! Full state save/restore: a restored world continues bit-identically to an uninterrupted one.
//!
//! Layout (little endian): 16-byte magic, u64 length + JSON header (parameters, walls, step,
//! counters, RNG), then the grain arrays in slot order and the warm-start cache, then an
//! FNV-1a 64 checksum of everything before it, so a truncated or damaged file is refused
//! instead of silently continuing from garbage.

use serde::{Deserialize, Serialize};

use crate::grains::GrainSet;
use crate::walls::{Drum, Segment};
use crate::world::{EngineParams, World};

const MAGIC: &[u8; 16] = b"DRUMRHEO-STATE-1";

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("state file: {0}")]
pub struct SnapshotError(pub String);

#[derive(Serialize, Deserialize)]
struct Header {
    params: EngineParams,
    drum: Option<Drum>,
    segments: Vec<Segment>,
    step: u64,
    unconverged_steps: u64,
    rng: rand_pcg::Pcg64Mcg,
    n_grains: u64,
    n_cache: u64,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

pub fn save(world: &World) -> Vec<u8> {
    let g = &world.grains;
    let header = Header {
        params: world.params.clone(),
        drum: world.drum,
        segments: world.segments.clone(),
        step: world.step,
        unconverged_steps: world.unconverged_steps,
        rng: world.rng.clone(),
        n_grains: g.len() as u64,
        n_cache: world.cache.len() as u64,
    };
    let json = serde_json::to_vec(&header).expect("the header always serialises");
    let mut out = Vec::with_capacity(64 + json.len() + g.len() * 84 + world.cache.len() * 24);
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
    for &(k, r_n, r_t) in &world.cache {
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
    fn take(&mut self, n: usize) -> Result<&[u8], SnapshotError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.bytes.len());
        let end = end.ok_or_else(|| SnapshotError("truncated".into()))?;
        let s = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u64(&mut self) -> Result<u64, SnapshotError> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
    fn f64s(&mut self, n: usize) -> Result<Vec<f64>, SnapshotError> {
        let raw = self.take(
            n.checked_mul(8)
                .ok_or_else(|| SnapshotError("size".into()))?,
        )?;
        Ok(raw
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8")))
            .collect())
    }
}

pub fn restore(bytes: &[u8]) -> Result<World, SnapshotError> {
    if bytes.len() < MAGIC.len() + 16 || &bytes[..MAGIC.len()] != MAGIC {
        return Err(SnapshotError(
            "not a drumrheo state file (bad magic)".into(),
        ));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    if fnv1a(body) != u64::from_le_bytes(tail.try_into().expect("8 bytes")) {
        return Err(SnapshotError(
            "checksum mismatch: the file is damaged or truncated".into(),
        ));
    }
    let mut r = Reader {
        bytes: body,
        pos: MAGIC.len(),
    };
    let len = r.u64()? as usize;
    let header: Header = serde_json::from_slice(r.take(len)?)
        .map_err(|e| SnapshotError(format!("bad header: {e}")))?;
    let n = header.n_grains as usize;
    let id: Vec<u32> = r
        .take(
            n.checked_mul(4)
                .ok_or_else(|| SnapshotError("size".into()))?,
        )?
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
        return Err(SnapshotError("trailing bytes".into()));
    }
    let mut world = World::new(header.params, grains, 0);
    world.drum = header.drum;
    world.segments = header.segments;
    world.step = header.step;
    world.unconverged_steps = header.unconverged_steps;
    world.rng = header.rng;
    world.cache = cache;
    Ok(world)
}
