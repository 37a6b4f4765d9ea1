//! The contacts of one step: the candidate pairs put in sweep order, the local frames, gaps,
//! Delassus diagonals and constant terms of the active ones with their warm-start impulses
//! from the last step's cache (docs/physics.md §2.4–2.6), and the step's impulses stored back
//! into the cache. A child of `world` so that it works on the world's own arrays.

use super::{key, World};
use crate::contact_set::ContactSet;
use crate::settings::{Activation, SweepOrder};
use crate::solver::{Schedule, SolverContact};
use crate::walls::Partner;
use rayon::prelude::*;

/// Below this many candidate pairs the contacts are made on one thread even with a pool.
const PARALLEL_MIN_PAIRS: usize = 2048;

/// The contacts one thread makes for a run of tasks (`prepare_contacts`).
#[derive(Debug, Default, Clone)]
pub(super) struct ContactBatch {
    contacts: Vec<SolverContact>,
    set: ContactSet,
    /// Active contacts per task of the run.
    task_sizes: Vec<usize>,
    wall_candidates: u32,
    /// Wall candidates of one grain (scratch).
    walls: Vec<(Partner, f64, [f64; 2], f64)>,
}

impl ContactBatch {
    fn clear(&mut self) {
        self.contacts.clear();
        self.set.clear();
        self.task_sizes.clear();
        self.wall_candidates = 0;
    }

    /// Appends `other`'s contacts after these.
    fn append(&mut self, other: &ContactBatch) {
        self.contacts.extend_from_slice(&other.contacts);
        self.set.extend(&other.set);
        self.task_sizes.extend_from_slice(&other.task_sizes);
        self.wall_candidates += other.wall_candidates;
    }
}

/// Whether an open candidate (g̃ > 0) with normal velocity u⁻_n at the step's start enters the
/// step.
fn open_enters(activation: Activation, theta_h: f64, gap: f64, u_minus_n: f64) -> bool {
    match activation {
        Activation::PredictedGap => false,
        Activation::GapTerm => true,
        Activation::ClosingGap => gap + 2.0 * theta_h * u_minus_n < 0.0,
    }
}

impl World {
    pub(super) fn order_pairs(&mut self) {
        match self.sweep.order {
            SweepOrder::BottomUp => {}
            SweepOrder::TopDown => self.pairs.reverse(),
            SweepOrder::Shuffled => {
                let mut z = self.step.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5851_F42D_4C95_7F2D;
                for k in (1..self.pairs.len()).rev() {
                    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
                    let mut x = z;
                    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                    x ^= x >> 31;
                    self.pairs.swap(k, (x % (k as u64 + 1)) as usize);
                }
            }
        }
    }

    /// Deals the pairs of each task (consecutive, `counts` of them per task, each (i, j)-sorted)
    /// into `SWEEP_STREAMS` interleaved streams: pair k of the sweep comes from a different part
    /// of the task's region than pair k − 1, so consecutive contact updates rarely share a body.
    /// The solver packs consecutive contacts into 4-lane blocks that share no grain, so blocks
    /// fill up, and with 16 streams block b + 1 comes from other streams than block b: the CPU
    /// overlaps them instead of waiting for the previous block's velocity writes. Each stream
    /// keeps the bottom-up spatial order. The order depends on the scene only (not on threads).
    /// 16 streams because fewer were measurably slower per contact update and more were no
    /// faster, with the sweeps per step and the surface statistics unchanged (measured: see
    /// benchmarks/README.md, "Sweep order").
    pub(super) fn interleave_pairs(&mut self, counts: &[usize]) {
        let streams = self.sweep.streams.max(1) as usize;
        if streams == 1 {
            return;
        }
        self.pair_scratch.clear();
        let mut start = 0;
        for &count in counts {
            let task = &self.pairs[start..start + count];
            let len = count.div_ceil(streams);
            for k in 0..len {
                for s in 0..streams {
                    if let Some(&p) = task.get(s * len + k) {
                        self.pair_scratch.push(p);
                    }
                }
            }
            start += count;
        }
        std::mem::swap(&mut self.pairs, &mut self.pair_scratch);
    }

    /// Fills `cache_start` from the key-sorted cache (keys lead with the grain's slot), unless
    /// `store_impulses` left it filled for this cache and grain count. A grain has a handful
    /// of entries, so a lookup scans them instead of binary-searching the whole cache: that
    /// search, a cache miss at most of its ~14 probes, was a fifth of the step's time outside
    /// the solver (perf, paper preset).
    fn index_cache(&mut self) {
        if self.cache_start.len() == self.grains.len() + 1 {
            return;
        }
        let n = self.grains.len();
        self.cache_start.clear();
        let mut k = 0usize;
        for i in 0..=n as u64 {
            while k < self.cache.len() && self.cache[k].0 >> 32 < i {
                k += 1;
            }
            self.cache_start.push(k as u32);
        }
    }

    /// The last step's impulses of the contact with key `k` (of a grain slot below the grain
    /// count), zero if it had none; keys are unique.
    fn warm_impulse(&self, k: u64) -> (f64, f64) {
        if !self.sweep.warm_start {
            return (0.0, 0.0);
        }
        let i = (k >> 32) as usize;
        let entries = self.cache_start[i] as usize..self.cache_start[i + 1] as usize;
        self.cache[entries]
            .iter()
            .find(|e| e.0 == k)
            .map_or((0.0, 0.0), |e| (e.1, e.2))
    }

    /// Local frames, gaps, Delassus diagonals and constant velocity terms of the active
    /// contacts; wall contacts first (docs/physics.md §2.5), then grain pairs in sweep order.
    ///
    /// A contact closed at q̃ (g̃ ≤ 0) gets Newton restitution, e U⁻ in its constant term. With
    /// [`Activation::GapTerm`] an open candidate (0 < g̃ < alert) enters too, with g̃/(θh) in
    /// place of the restitution term: x_{k+1} = q̃ + θh v_{k+1}, so Ũ_n = u_n + g̃/(θh) ≥ 0 is
    /// g(q_{k+1}) ≥ 0 to first order, and the law needs no other change. With
    /// [`Activation::ClosingGap`] only the open candidates with g̃ + 2θh U⁻_n < 0 do.
    ///
    /// Made in task order (docs/physics.md §2.7): each domain's wall contacts (in slot order,
    /// reversed top-down) before its pairs (after them with `walls_last`), then the
    /// boundaries' pairs, so the contacts need no sort into tasks afterwards (that sort and the
    /// permutation of every column were 40 % of this stage). With a pool, each thread makes the
    /// contacts of a run of consecutive tasks and the runs are joined in order: the same
    /// contacts in the same order (on the paper drum this stage was 4 % of a 2-thread step).
    pub(super) fn prepare_contacts(&mut self) {
        self.index_cache();
        let domains = self.domains();
        let tasks = if domains.count() == 1 {
            1
        } else {
            domains.tasks()
        };
        let d = domains.count();
        // Domain t's grains; none for a boundary's task (t ≥ D: first_slot(D) is N).
        let own = |t: usize| domains.first_slot(t.min(d))..domains.first_slot((t + 1).min(d));
        let mut first_pair = Vec::with_capacity(tasks + 1);
        first_pair.push(0usize);
        for t in 0..tasks {
            first_pair.push(first_pair[t] + self.task_pairs[t]);
        }
        let threads = match &self.pool {
            Some(pool) if self.pairs.len() >= PARALLEL_MIN_PAIRS => pool.current_num_threads(),
            _ => 1,
        };
        // Runs of tasks of about equal work (a candidate pair or a grain's wall test each).
        let work = |t: usize| self.task_pairs[t] + own(t).len();
        let total: usize = (0..tasks).map(work).sum();
        let mut runs = vec![0usize];
        let mut done = 0;
        for t in 0..tasks {
            done += work(t);
            if runs.len() < threads && done * threads >= total * runs.len() {
                runs.push(t + 1);
            }
        }
        if *runs.last().unwrap() != tasks {
            runs.push(tasks);
        }
        let mut batches = std::mem::take(&mut self.batches);
        batches.resize_with(runs.len() - 1, ContactBatch::default);
        batches[0].contacts = std::mem::take(&mut self.solver_contacts);
        batches[0].set = std::mem::take(&mut self.contacts);
        let world = &*self;
        let make = |batch: &mut ContactBatch, tasks: std::ops::Range<usize>| {
            batch.clear();
            for t in tasks {
                let before = batch.contacts.len();
                let pairs = first_pair[t]..first_pair[t + 1];
                if !world.sweep.walls_last {
                    world.push_wall_contacts(own(t), batch);
                }
                world.push_pair_contacts(pairs, batch);
                if world.sweep.walls_last {
                    world.push_wall_contacts(own(t), batch);
                }
                batch.task_sizes.push(batch.contacts.len() - before);
            }
        };
        match &self.pool {
            Some(pool) if batches.len() > 1 => pool.install(|| {
                batches
                    .par_iter_mut()
                    .zip(runs.par_windows(2))
                    .for_each(|(batch, run)| make(batch, run[0]..run[1]))
            }),
            _ => make(&mut batches[0], 0..tasks),
        }
        let (joined, rest) = batches.split_first_mut().expect("one run at least");
        for batch in rest {
            joined.append(batch);
        }
        self.solver_contacts = std::mem::take(&mut joined.contacts);
        self.contacts = std::mem::take(&mut joined.set);
        self.schedule = if tasks == 1 {
            Schedule::single(self.solver_contacts.len())
        } else {
            domains.schedule(&joined.task_sizes)
        };
        self.stats.candidate_contacts = self.pairs.len() as u32 + joined.wall_candidates;
        self.batches = batches;
    }

    /// The wall contacts of the grains in `grains` (ascending slots, walked backwards
    /// top-down), into `out`, counting their wall candidates.
    fn push_wall_contacts(&self, grains: std::ops::Range<usize>, out: &mut ContactBatch) {
        let wall_body = self.grains.len() as u32;
        let p = &self.params;
        let g = &self.grains;
        let theta_h = p.theta * p.dt;
        let top_down = self.sweep.order == SweepOrder::TopDown;
        let walls = &mut out.walls;
        for k in 0..grains.len() {
            let i = if top_down {
                grains.end - 1 - k
            } else {
                grains.start + k
            };
            let (xi, yi, ri) = (self.x_pred[i], self.y_pred[i], g.radius[i]);
            walls.clear();
            if let Some(drum) = &self.drum {
                let dist = (xi * xi + yi * yi).sqrt();
                let gap = drum.radius - dist - ri;
                if gap < p.alert && dist > 0.0 {
                    // n points from the wall into the grain; the wall moves at Ω ẑ × c.
                    let nrm = [-xi / dist, -yi / dist];
                    let wall_ut = drum.omega * (dist + ri);
                    walls.push((Partner::Drum, gap, nrm, wall_ut));
                }
            }
            for (k, s) in self.segments.iter().enumerate() {
                let c = s.closest_point([xi, yi]);
                let (dx, dy) = (xi - c[0], yi - c[1]);
                let dist = (dx * dx + dy * dy).sqrt();
                let gap = dist - ri;
                if gap < p.alert && dist > 0.0 {
                    walls.push((Partner::Segment(k as u32), gap, [dx / dist, dy / dist], 0.0));
                }
            }
            out.wall_candidates += walls.len() as u32;
            for &(partner, gap, nrm, wall_ut) in walls.iter() {
                let open = gap > 0.0;
                let v = self.v_begin[i];
                let u_minus_n = v[0] * nrm[0] + v[1] * nrm[1];
                if open && !open_enters(p.activation, theta_h, gap, u_minus_n) {
                    continue;
                }
                let mi = g.inv_mass[i];
                let u_minus_t = -v[0] * nrm[1] + v[1] * nrm[0] - ri * v[2] + wall_ut;
                let (r_n, r_t) = self.warm_impulse(key(i as u32, partner));
                let (u_const_n, u_const_t) = if open {
                    (gap / theta_h, wall_ut)
                } else {
                    (p.e_n_wall * u_minus_n, wall_ut + p.e_t * u_minus_t)
                };
                out.contacts.push(SolverContact {
                    i: i as u32,
                    j: wall_body,
                    nx: nrm[0],
                    ny: nrm[1],
                    ri,
                    rj: 0.0,
                    mi,
                    mj: 0.0,
                    ai: ri * g.inv_inertia[i],
                    aj: 0.0,
                    w_nn: mi,
                    inv_w_nn: 1.0 / mi,
                    mu: p.mu_wall,
                    u_const_n,
                    u_const_t,
                    r_n,
                    r_t,
                });
                out.set.push(
                    i as u32,
                    partner,
                    [xi - ri * nrm[0], yi - ri * nrm[1]],
                    nrm,
                    gap,
                );
            }
        }
    }

    /// The contacts of the candidate pairs `self.pairs[pairs]` that enter the step, into `out`.
    fn push_pair_contacts(&self, pairs: std::ops::Range<usize>, out: &mut ContactBatch) {
        let p = &self.params;
        let g = &self.grains;
        let theta_h = p.theta * p.dt;
        for &(i, j) in &self.pairs[pairs] {
            let (iu, ju) = (i as usize, j as usize);
            let (dx, dy) = (
                self.x_pred[iu] - self.x_pred[ju],
                self.y_pred[iu] - self.y_pred[ju],
            );
            let dist = (dx * dx + dy * dy).sqrt();
            let (ri, rj) = (g.radius[iu], g.radius[ju]);
            let gap = dist - ri - rj;
            let open = gap > 0.0;
            if dist == 0.0 || (open && p.activation == Activation::PredictedGap) {
                continue;
            }
            let nrm = [dx / dist, dy / dist];
            let (vi, vj) = (self.v_begin[iu], self.v_begin[ju]);
            let (dvx, dvy) = (vi[0] - vj[0], vi[1] - vj[1]);
            let u_minus_n = dvx * nrm[0] + dvy * nrm[1];
            if open && !open_enters(p.activation, theta_h, gap, u_minus_n) {
                continue;
            }
            let u_minus_t = -dvx * nrm[1] + dvy * nrm[0] - ri * vi[2] - rj * vj[2];
            let (mi, mj) = (g.inv_mass[iu], g.inv_mass[ju]);
            let w_nn = mi + mj;
            let (r_n, r_t) = self.warm_impulse(key(i, Partner::Grain(j)));
            let (u_const_n, u_const_t) = if open {
                (gap / theta_h, 0.0)
            } else {
                (p.e_n * u_minus_n, p.e_t * u_minus_t)
            };
            out.contacts.push(SolverContact {
                i,
                j,
                nx: nrm[0],
                ny: nrm[1],
                ri,
                rj,
                mi,
                mj,
                ai: ri * g.inv_inertia[iu],
                aj: rj * g.inv_inertia[ju],
                w_nn,
                inv_w_nn: 1.0 / w_nn,
                mu: p.mu,
                u_const_n,
                u_const_t,
                r_n,
                r_t,
            });
            let point = [self.x_pred[iu] - ri * nrm[0], self.y_pred[iu] - ri * nrm[1]];
            out.set.push(i, Partner::Grain(j), point, nrm, gap);
        }
    }

    pub(super) fn warm_start(&mut self) {
        for c in &self.solver_contacts {
            let px = c.r_n * c.nx - c.r_t * c.ny;
            let py = c.r_n * c.ny + c.r_t * c.nx;
            let bi = &mut self.bodies[c.i as usize];
            bi[0] += c.mi * px;
            bi[1] += c.mi * py;
            bi[2] -= c.ai * c.r_t;
            let bj = &mut self.bodies[c.j as usize];
            bj[0] -= c.mj * px;
            bj[1] -= c.mj * py;
            bj[2] -= c.aj * c.r_t;
        }
    }

    pub(super) fn store_impulses(&mut self) {
        // Key order in linear time (a sort of the whole cache was 2 % of a step): a counting
        // sort on the grain slot, which leads the key, then each grain's handful of entries by
        // key. Keys are unique, so this is the order any sort gives.
        let slots = &self.contacts.slot_i;
        let ends = &mut self.cache_scratch;
        ends.clear();
        ends.resize(self.grains.len() + 1, 0);
        for &i in slots {
            ends[i as usize + 1] += 1;
        }
        for i in 1..ends.len() {
            ends[i] += ends[i - 1];
        }
        self.new_cache.clear();
        self.new_cache.resize(slots.len(), (0, 0.0, 0.0));
        for (k, c) in self.solver_contacts.iter().enumerate() {
            let i = slots[k] as usize;
            self.new_cache[ends[i] as usize] =
                (key(slots[k], self.contacts.partner[k]), c.r_n, c.r_t);
            ends[i] += 1;
        }
        // ends[i] is now where grain i's entries end.
        let mut begin = 0;
        for &end in &ends[..ends.len() - 1] {
            self.new_cache[begin..end as usize].sort_unstable_by_key(|e| e.0);
            begin = end as usize;
        }
        std::mem::swap(&mut self.cache, &mut self.new_cache);
        // The index of the new cache is these bucket ends (`index_cache`).
        self.cache_start.clear();
        self.cache_start.push(0);
        self.cache_start.extend_from_slice(&ends[..ends.len() - 1]);
        self.contacts.r_n.clear();
        self.contacts.r_t.clear();
        self.contacts
            .r_n
            .extend(self.solver_contacts.iter().map(|c| c.r_n));
        self.contacts
            .r_t
            .extend(self.solver_contacts.iter().map(|c| c.r_t));
    }
}
