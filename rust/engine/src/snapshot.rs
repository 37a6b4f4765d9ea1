//! The full state of a [`World`] as plain data: what a restored world needs to continue
//! bit-identically to an uninterrupted one (parameters, walls, step and counters, the grains in
//! slot order and the warm-start cache). Scratch buffers and the last step's contacts are not
//! state: the next step rebuilds them. The byte layout of a state file is `drumrheo-run`'s, so
//! the engine stays free of I/O.

use crate::grains::GrainSet;
use crate::walls::{Drum, Segment};
use crate::world::{EngineParams, World};

#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub params: EngineParams,
    pub drum: Option<Drum>,
    pub segments: Vec<Segment>,
    pub step: u64,
    pub unconverged_steps: u64,
    /// In slot order, which is part of the state: the sweep order follows it.
    pub grains: GrainSet,
    /// Impulses (R_n, R_t) of the last step by (slot_i << 32 | partner code), sorted.
    pub cache: Vec<(u64, f64, f64)>,
}

impl World {
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            params: self.params.clone(),
            drum: self.drum,
            segments: self.segments.clone(),
            step: self.step,
            unconverged_steps: self.unconverged_steps,
            grains: self.grains.clone(),
            cache: self.cache.clone(),
        }
    }

    pub fn from_snapshot(s: Snapshot) -> World {
        let mut world = World::new(s.params, s.grains);
        world.drum = s.drum;
        world.segments = s.segments;
        world.step = s.step;
        world.unconverged_steps = s.unconverged_steps;
        world.cache = s.cache;
        world
    }
}
