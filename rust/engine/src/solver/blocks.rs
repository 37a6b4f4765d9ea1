//! Blocking for the 4-lane sweep: each task's contacts, in solver order, dealt into blocks of
//! four that share no movable body (docs/physics.md §2.5), stored structure-of-arrays so a field
//! of a block is one aligned 256-bit load.

use super::schedule::Schedule;
use super::task_graph::TaskGraph;
use super::{BodyVel, SolverContact};

/// Contacts per block: one 256-bit vector of f64.
pub(super) const LANES: usize = 4;

/// Body velocity record as the blocked sweep stores it: aligned so a body is one aligned
/// 256-bit load and store.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(32))]
pub(super) struct AlignedBody(pub(super) [f64; 4]);

/// Four contacts in structure-of-arrays form, one lane each. Lanes of one block never share a
/// movable body, so updating them together is exactly updating them one after the other.
/// Unused lanes point at a sink body of zero velocity and have all fields zero: their update
/// computes zero impulse and adds +0 to the sink, which leaves every bit unchanged.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
pub(super) struct ContactBlock {
    pub(super) i: [u32; LANES],
    pub(super) j: [u32; LANES],
    pub(super) nx: [f64; LANES],
    pub(super) ny: [f64; LANES],
    pub(super) ri: [f64; LANES],
    pub(super) rj: [f64; LANES],
    pub(super) mi: [f64; LANES],
    pub(super) mj: [f64; LANES],
    pub(super) ai: [f64; LANES],
    pub(super) aj: [f64; LANES],
    pub(super) w_nn: [f64; LANES],
    pub(super) inv_w_nn: [f64; LANES],
    pub(super) mu: [f64; LANES],
    pub(super) u_const_n: [f64; LANES],
    pub(super) u_const_t: [f64; LANES],
    pub(super) r_n: [f64; LANES],
    pub(super) r_t: [f64; LANES],
}

impl ContactBlock {
    fn empty(sink: u32) -> Self {
        Self {
            i: [sink; LANES],
            j: [sink; LANES],
            ..Default::default()
        }
    }

    /// Lane k holds contact `c`, reading bodies `i` and `j` (its own, or a sink for a wall).
    fn set_lane(&mut self, k: usize, c: &SolverContact, i: u32, j: u32) {
        self.i[k] = i;
        self.j[k] = j;
        self.nx[k] = c.nx;
        self.ny[k] = c.ny;
        self.ri[k] = c.ri;
        self.rj[k] = c.rj;
        self.mi[k] = c.mi;
        self.mj[k] = c.mj;
        self.ai[k] = c.ai;
        self.aj[k] = c.aj;
        self.w_nn[k] = c.w_nn;
        self.inv_w_nn[k] = c.inv_w_nn;
        self.mu[k] = c.mu;
        self.u_const_n[k] = c.u_const_n;
        self.u_const_t[k] = c.u_const_t;
        self.r_n[k] = c.r_n;
        self.r_t[k] = c.r_t;
    }
}

/// Reused buffers of the blocked solver, so a step allocates nothing once sizes settle.
#[derive(Debug, Default, Clone)]
pub struct Workspace {
    pub(super) blocks: Vec<ContactBlock>,
    pub(super) lanes_used: Vec<u8>,
    /// `pairs[k]`: blocks k and k + 1 are of one task and move disjoint bodies, so the sweep may
    /// update them together (`avx2::sweep`).
    pub(super) pairs: Vec<bool>,
    /// Task t of the schedule is `blocks[task_blocks[t]..task_blocks[t + 1]]`.
    pub(super) task_blocks: Vec<usize>,
    /// The bodies, then one zero sink per task, each followed by an unused record.
    pub(super) bodies: Vec<AlignedBody>,
    /// The Chebyshev acceleration's two iterates (`solver.chebyshev_rho`).
    pub(super) iterates: PackedIterates,
    /// Who waits for whom, and who passes over which body ([`TaskGraph`]).
    pub(super) graph: TaskGraph,
}

/// The two iterate slots of the Chebyshev acceleration on the packed data: the impulse lanes of
/// every block, and the bodies.
#[derive(Debug, Default, Clone)]
pub(super) struct PackedIterates {
    pub(super) r_n: [Vec<AlignedBody>; 2],
    pub(super) r_t: [Vec<AlignedBody>; 2],
    pub(super) v: [Vec<AlignedBody>; 2],
}

impl PackedIterates {
    /// Slots for this many blocks and bodies; a slot is written before it is read.
    pub(super) fn fit(&mut self, blocks: usize, bodies: usize) {
        for slot in 0..2 {
            self.r_n[slot].resize(blocks, AlignedBody::default());
            self.r_t[slot].resize(blocks, AlignedBody::default());
            self.v[slot].resize(bodies, AlignedBody::default());
        }
    }
}

impl Workspace {
    /// Deals each task's contacts into blocks in their given order: a contact that shares a
    /// movable body with the open block closes it. Bodies of zero inverse mass and inertia (the
    /// walls) must be at rest (their motion is in `u_const`): an update never changes them, so
    /// every lane of task t reads them from the task's own zero sink, slot `bodies.len() + 2t`,
    /// which is also where unused lanes point. Tasks that run at once then write disjoint
    /// memory, and their sinks lie a cache line apart (two records of 32 bytes): every partly
    /// filled block writes +0 to its sink, and sinks sharing lines made the solve of the paper
    /// drum on 2 threads 18 % slower (benchmarks/README.md, fourteenth session). Panics if the
    /// schedule does not fit the contacts or lets two tasks of a phase move one body.
    ///
    /// `pool` is given when the solve goes parallel: the task graph is then built on another of
    /// its threads meanwhile (it reads only the contacts: 0.17 ms of the paper drum's step, 1 %
    /// of it on 2 threads); without, only its checks run.
    pub(super) fn pack(
        &mut self,
        contacts: &[SolverContact],
        bodies: &[BodyVel],
        schedule: &Schedule,
        pool: Option<&rayon::ThreadPool>,
    ) {
        let mut graph = std::mem::take(&mut self.graph);
        match pool {
            Some(pool) => {
                pool.join(
                    || graph.build(contacts, bodies.len(), schedule),
                    || self.pack_blocks(contacts, bodies, schedule),
                );
            }
            None => {
                graph.check(contacts, bodies.len(), schedule);
                self.pack_blocks(contacts, bodies, schedule);
            }
        }
        self.graph = graph;
    }

    fn pack_blocks(&mut self, contacts: &[SolverContact], bodies: &[BodyVel], schedule: &Schedule) {
        self.blocks.clear();
        self.lanes_used.clear();
        self.pairs.clear();
        self.task_blocks.clear();
        self.task_blocks.push(0);
        for t in 0..schedule.tasks() {
            let sink = (bodies.len() + 2 * t) as u32;
            let first = self.blocks.len();
            self.pack_task(&contacts[schedule.task(t)], bodies, sink);
            self.pair_blocks(first, bodies.len());
            self.task_blocks.push(self.blocks.len());
        }
        self.bodies.clear();
        self.bodies.extend(bodies.iter().map(|&b| AlignedBody(b)));
        self.bodies
            .extend((0..2 * schedule.tasks()).map(|_| AlignedBody::default()));
    }

    fn pack_task(&mut self, contacts: &[SolverContact], bodies: &[BodyVel], sink: u32) {
        // The open block is filled where it lies in `blocks` (a block is 512 bytes: building it
        // aside and pushing it copied every block once more).
        self.blocks.push(ContactBlock::empty(sink));
        let mut used = 0usize;
        let mut movable = [u32::MAX; 2 * LANES];
        let mut n_movable = 0usize;
        let slot = |b: u32, moves: bool| {
            assert!((b as usize) < bodies.len(), "contact body {b} out of range");
            if moves {
                return b;
            }
            assert!(
                bodies[b as usize].iter().all(|v| v.to_bits() == 0),
                "immovable body {b} must be at rest: a wall's motion goes in u_const"
            );
            sink
        };
        for c in contacts {
            let [(_, moves_i), (_, moves_j)] = c.bodies_moved();
            let (i, j) = (slot(c.i, moves_i), slot(c.j, moves_j));
            let set = &movable[..n_movable];
            let clash = (moves_i && set.contains(&i)) || (moves_j && set.contains(&j));
            if used == LANES || clash {
                self.lanes_used.push(used as u8);
                self.blocks.push(ContactBlock::empty(sink));
                used = 0;
                n_movable = 0;
            }
            let open = self.blocks.last_mut().expect("an open block");
            open.set_lane(used, c, i, j);
            used += 1;
            for (moves, b) in [(moves_i, i), (moves_j, j)] {
                if moves {
                    movable[n_movable] = b;
                    n_movable += 1;
                }
            }
        }
        if used > 0 {
            self.lanes_used.push(used as u8);
        } else {
            self.blocks.pop();
        }
    }

    /// `pairs` of the blocks from `first` on (one task's): a block pairs with the next unless
    /// they share a movable body (index below `movable`; sinks are above).
    fn pair_blocks(&mut self, first: usize, movable: usize) {
        let moved = |b: &ContactBlock| {
            b.i.into_iter()
                .chain(b.j)
                .filter(move |&k| (k as usize) < movable)
        };
        let task = &self.blocks[first..];
        self.pairs.extend(
            task.windows(2)
                .map(|w| !moved(&w[0]).any(|k| moved(&w[1]).any(|m| m == k))),
        );
        if !task.is_empty() {
            self.pairs.push(false);
        }
    }

    pub(super) fn unpack(&self, contacts: &mut [SolverContact], bodies: &mut [BodyVel]) {
        let mut k = 0;
        for (block, &used) in self.blocks.iter().zip(&self.lanes_used) {
            for lane in 0..used as usize {
                contacts[k].r_n = block.r_n[lane];
                contacts[k].r_t = block.r_t[lane];
                k += 1;
            }
        }
        for (b, a) in bodies.iter_mut().zip(&self.bodies) {
            *b = a.0;
        }
    }
}
