//! Nonlinear Gauss–Seidel over Signorini–Coulomb contacts with Newton restitution
//! (docs/physics.md §2.4–2.6), the RST_CLB local law of LMGC90.
//!
//! Why it looks like this: the sweep is the whole cost of an NSCD step (hundreds of sweeps per
//! step in a dense pile). The world hands over one record per contact holding everything its
//! update reads (frame, lever arms, inverse masses, Delassus diagonal, constant velocity terms,
//! impulse) and 32-byte body velocity records. [`solve`] packs consecutive contacts into blocks
//! of four that share no grain ([`blocks`]) and updates a block's four lanes at once with AVX2
//! ([`avx2`]), two blocks that share no grain at a time, interleaved; [`solve_scalar`] is the
//! portable path ([`scalar`]). Both sweeps call one contact update ([`update`]) and one local
//! law ([`law`]), written over a lane type
//! ([`lanes`]: `f64`, or four f64 in an AVX2 register), so the blocked sweep computes the
//! scalar operations in the same order, no fused multiply-add: it is exactly the sequential
//! Gauss–Seidel sweep of the given order, bit for bit, on any machine. The walls are one extra
//! body of zero inverse mass (the last slot), so wall contacts need no special case: writes to
//! it add exactly zero, whatever their order. The global Delassus matrix is never assembled:
//! body velocities are kept current and each contact reads and writes them.
//!
//! The order is a [`Schedule`] ([`schedule`]): consecutive tasks grouped in phases, the tasks of
//! a phase sharing no movable body. The world makes one task per spatial domain and one per
//! domain boundary (docs/physics.md §2.7); [`parallel`] sweeps the tasks of a phase on several
//! threads at once, with the bits of the sequential sweep of the same schedule.
//!
//! Local velocity of contact α: U = H_αᵀ v + U_wall, with u_n = (v_i − v_j)·n and
//! u_t = (v_i − v_j)·t − r_i ω_i − r_j ω_j. The law acts on Ũ = U⁺ + e U⁻; `u_const` holds
//! e U⁻ + U_wall so that Ũ = H_αᵀ v + u_const.

#[cfg(target_arch = "x86_64")]
mod avx2;
mod blocks;
mod chebyshev;
mod criteria;
mod lanes;
mod law;
mod parallel;
mod scalar;
mod schedule;
mod task_graph;
#[cfg(test)]
mod tests;
mod update;

pub use blocks::Workspace;
pub use criteria::{Criteria, QuadDefinition};
use criteria::{Sums, Sweep};
pub use scalar::reference_sweep;
pub use schedule::Schedule;
use std::ops::Range;

/// One active contact as the solver sees it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C)]
pub struct SolverContact {
    /// Body slots; for wall contacts `j` is the wall body (zero inverse mass).
    pub i: u32,
    pub j: u32,
    pub nx: f64,
    pub ny: f64,
    pub ri: f64,
    pub rj: f64,
    /// Inverse masses of i and j.
    pub mi: f64,
    pub mj: f64,
    /// r/I of i and j: change of ω per unit tangential impulse is −r R_t / I.
    pub ai: f64,
    pub aj: f64,
    /// W_nn; W_tt = 3 W_nn for disks (I = m r²/2) against disks or walls.
    pub w_nn: f64,
    pub inv_w_nn: f64,
    pub mu: f64,
    pub u_const_n: f64,
    pub u_const_t: f64,
    /// Impulses, N·s per unit thickness.
    pub r_n: f64,
    pub r_t: f64,
}

impl SolverContact {
    /// Bodies i and j, each with whether the contact moves it (nonzero inverse mass or
    /// inertia; a wall moves with neither).
    pub(crate) fn bodies_moved(&self) -> [(u32, bool); 2] {
        [
            (self.i, self.mi != 0.0 || self.ai != 0.0),
            (self.j, self.mj != 0.0 || self.aj != 0.0),
        ]
    }
}

/// Body velocity record: vx, vy, ω and one pad so a body is half a cache line.
pub type BodyVel = [f64; 4];

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverSettings {
    pub tol: f64,
    pub check_every: u32,
    pub max_checks: u32,
    pub relaxation: f64,
    pub quad: QuadDefinition,
    /// Chebyshev acceleration with this Gauss–Seidel spectral radius ([`chebyshev`]); `None`:
    /// plain NLGS.
    pub chebyshev: Option<f64>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SolveReport {
    pub sweeps: u32,
    pub converged: bool,
    pub criteria: Criteria,
}

const NOTHING_TO_SOLVE: SolveReport = SolveReport {
    sweeps: 0,
    converged: true,
    criteria: Criteria {
        mean_dv_or: 0.0,
        quad_dv: 0.0,
        quad_dvr: 0.0,
    },
};

/// Below this many contacts a problem is swept on one thread even when a pool is given: the
/// barriers would cost more than the sweep saves (the bits are the same either way).
pub const PARALLEL_MIN_CONTACTS: usize = 256;

/// Runs NLGS sweeps in schedule order until the `Quad` criterion holds at a check or
/// `max_checks` checks pass. On AVX2 machines the contacts go through the blocked sweep, on the
/// threads of `pool` when one is given and the problem is large enough to pay; the result is
/// bit-identical to [`solve_scalar`] of the same schedule either way.
pub fn solve(
    contacts: &mut [SolverContact],
    bodies: &mut [BodyVel],
    schedule: &Schedule,
    settings: &SolverSettings,
    workspace: &mut Workspace,
    pool: Option<&rayon::ThreadPool>,
) -> SolveReport {
    if contacts.is_empty() {
        return NOTHING_TO_SOLVE;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        let pool = pool.filter(|p| goes_parallel(p, contacts.len(), schedule));
        workspace.pack(contacts, bodies, schedule, pool);
        let report = solve_packed(workspace, contacts.len(), schedule, settings, pool);
        workspace.unpack(contacts, bodies);
        return report;
    }
    let _ = (workspace, pool);
    solve_scalar(contacts, bodies, schedule, settings)
}

/// Whether a solve of `n` contacts in `schedule` goes on the threads of `pool`: it has several,
/// the problem is large enough to pay, and some phase has several busy tasks.
fn goes_parallel(pool: &rayon::ThreadPool, n: usize, schedule: &Schedule) -> bool {
    pool.current_num_threads() > 1
        && n >= PARALLEL_MIN_CONTACTS
        && (0..schedule.phases()).any(|ph| schedule.busy_tasks(ph) > 1)
}

/// Raw pointer to the packed blocks or bodies, shared by the threads of a parallel sweep.
#[cfg(target_arch = "x86_64")]
struct Shared<T>(*mut T);

// SAFETY: the threads only dereference it for the disjoint blocks and bodies of their own tasks
// (see `solve_packed`).
#[cfg(target_arch = "x86_64")]
unsafe impl<T> Sync for Shared<T> {}

#[cfg(target_arch = "x86_64")]
impl<T> Shared<T> {
    /// A method, so closures capture the wrapper (which is `Sync`), not its raw field.
    fn get(&self) -> *mut T {
        self.0
    }
}

#[cfg(target_arch = "x86_64")]
fn solve_packed(
    workspace: &mut Workspace,
    n: usize,
    schedule: &Schedule,
    settings: &SolverSettings,
    // The pool of a solve that goes parallel (`goes_parallel`), none for one thread.
    parallel: Option<&rayon::ThreadPool>,
) -> SolveReport {
    let quad = settings.quad;
    let Workspace {
        blocks,
        task_blocks,
        pairs,
        bodies,
        iterates,
        graph,
        ..
    } = workspace;
    let (blocks_len, bodies_len) = (blocks.len(), bodies.len());
    let blocks = Shared(blocks.as_mut_ptr());
    let bodies = Shared(bodies.as_mut_ptr());
    let (task_blocks, pairs, graph) = (&*task_blocks, &*pairs, &*graph);
    let sweep_task = |t: usize, Sweep { check, relaxation }: Sweep| {
        let range = task_blocks[t]..task_blocks[t + 1];
        // SAFETY: AVX2 was detected by the caller and `pack` checked every body index. Task t
        // owns its blocks; tasks swept at the same time share no movable body (`TaskGraph`),
        // and each task reads walls from its own sink.
        unsafe {
            let blocks = std::slice::from_raw_parts_mut(blocks.get().add(range.start), range.len());
            let pairs = &pairs[range];
            if check {
                avx2::sweep::<true>(blocks, pairs, bodies.get(), relaxation, quad)
            } else {
                avx2::sweep::<false>(blocks, pairs, bodies.get(), relaxation, quad)
            }
        }
    };
    let problem = parallel::Problem {
        n,
        settings,
        schedule,
        task_blocks,
        graph,
        sweep_task: &sweep_task,
    };
    let Some(rho) = settings.chebyshev else {
        return match parallel {
            Some(pool) => parallel::iterate(pool, &problem, None),
            None => criteria::iterate(n, settings, |sweep| {
                sweep_in_order(schedule, sweep, &sweep_task)
            }),
        };
    };
    iterates.fit(blocks_len, bodies_len);
    let mut slot = |k: usize| {
        [
            Shared(iterates.r_n[k].as_mut_ptr()),
            Shared(iterates.r_t[k].as_mut_ptr()),
            Shared(iterates.v[k].as_mut_ptr()),
        ]
    };
    let accel = AccelPass {
        blocks: Shared(blocks.get()),
        n_blocks: blocks_len,
        bodies: Shared(bodies.get()),
        n_bodies: bodies_len,
        iterates: [slot(0), slot(1)],
    };
    // SAFETY: AVX2 was detected by the caller. Task t's pass goes over its own blocks and the
    // bodies it moves first, right before its sweep: no other task touches them until it has
    // swept (`TaskGraph`).
    let pass_task = |t: usize, pass: Pass| unsafe {
        accel.run(task_blocks[t]..task_blocks[t + 1], 0..0, pass);
        for bodies in graph.runs(t) {
            accel.run(0..0, bodies.clone(), pass);
        }
    };
    match parallel {
        Some(pool) => parallel::iterate(pool, &problem, Some((rho, &pass_task))),
        // On one thread the pass goes over everything at once, between the sweeps: one
        // stream, measured 1.6 % faster per step than task by task (`lmgc`, 6 pairs run side by
        // side), with the same bits.
        None => chebyshev::iterate(
            n,
            settings,
            rho,
            &mut chebyshev::Closures(
                |sweep| sweep_in_order(schedule, sweep, &sweep_task),
                // SAFETY: as `pass_task`, for all blocks and bodies, no sweep running.
                |slot, omega| unsafe {
                    accel.run(0..blocks_len, 0..bodies_len, Pass { slot, omega });
                },
            ),
        ),
    }
}

/// The Chebyshev pass after a sweep: save the iterate into slot `slot` (`omega` None), or
/// combine it with that slot.
#[derive(Debug, Clone, Copy)]
pub(super) struct Pass {
    pub(super) slot: usize,
    pub(super) omega: Option<f64>,
}

/// The pass over the iterate of the Chebyshev acceleration on the packed data, by parts.
#[cfg(target_arch = "x86_64")]
struct AccelPass {
    blocks: Shared<blocks::ContactBlock>,
    n_blocks: usize,
    bodies: Shared<blocks::AlignedBody>,
    n_bodies: usize,
    iterates: [[Shared<blocks::AlignedBody>; 3]; 2],
}

#[cfg(target_arch = "x86_64")]
impl AccelPass {
    /// The blocks `b` and the bodies `v` of the pass: saves the current iterate into slot
    /// `slot` (`omega` None) or combines it with that slot.
    ///
    /// # Safety
    /// AVX2 must be available; the ranges must be within the blocks and bodies; calls at the
    /// same time must be for disjoint ranges, and nothing else may touch those blocks'
    /// impulses, those bodies or their slot entries meanwhile.
    unsafe fn run(&self, b: Range<usize>, v: Range<usize>, Pass { slot, omega }: Pass) {
        assert!(b.end <= self.n_blocks && v.end <= self.n_bodies);
        let slice = |p: &Shared<blocks::AlignedBody>, r: &Range<usize>| unsafe {
            std::slice::from_raw_parts_mut(p.get().add(r.start), r.len())
        };
        let [rn, rt, pv] = &self.iterates[slot];
        let (rn, rt, pv) = (slice(rn, &b), slice(rt, &b), slice(pv, &v));
        let blocks =
            unsafe { std::slice::from_raw_parts_mut(self.blocks.get().add(b.start), b.len()) };
        let bodies =
            unsafe { std::slice::from_raw_parts_mut(self.bodies.get().add(v.start), v.len()) };
        match omega {
            Some(omega) => unsafe { avx2::combine(blocks, bodies, rn, rt, pv, omega) },
            None => {
                for ((blk, n), t) in blocks.iter().zip(rn.iter_mut()).zip(rt.iter_mut()) {
                    *n = blocks::AlignedBody(blk.r_n);
                    *t = blocks::AlignedBody(blk.r_t);
                }
                pv.copy_from_slice(bodies);
            }
        }
    }
}

/// One sweep of every task in order, with the sweep's sums by [`criteria::sweep_sums`].
fn sweep_in_order(
    schedule: &Schedule,
    sweep: Sweep,
    mut sweep_task: impl FnMut(usize, Sweep) -> Sums,
) -> Sums {
    // `sweep_sums` takes every item in order, so each task is swept once, in task order; only a
    // checking sweep's sums count.
    criteria::sweep_sums((0..schedule.tasks()).map(|t| {
        let s = sweep_task(t, sweep);
        (sweep.check && !schedule.task(t).is_empty(), s)
    }))
}

/// [`solve`] one contact at a time, one task after the other: the portable path, and the
/// yardstick of the blocked one.
pub fn solve_scalar(
    contacts: &mut [SolverContact],
    bodies: &mut [BodyVel],
    schedule: &Schedule,
    settings: &SolverSettings,
) -> SolveReport {
    if contacts.is_empty() {
        return NOTHING_TO_SOLVE;
    }
    assert_eq!(schedule.contacts(), contacts.len(), "schedule and contacts");
    let quad = settings.quad;
    let sweep = |contacts: &mut [SolverContact], bodies: &mut [BodyVel], sweep: Sweep| {
        sweep_in_order(schedule, sweep, |t, Sweep { check, relaxation }| {
            let task = &mut contacts[schedule.task(t)];
            if check {
                scalar::sweep::<true>(task, bodies, relaxation, quad)
            } else {
                scalar::sweep::<false>(task, bodies, relaxation, quad)
            }
        })
    };
    let n = contacts.len();
    match settings.chebyshev {
        Some(rho) => {
            let mut state = ScalarAccel {
                contacts,
                bodies,
                iterates: chebyshev::ScalarIterates::default(),
                sweep,
            };
            chebyshev::iterate(n, settings, rho, &mut state)
        }
        None => criteria::iterate(n, settings, |s| sweep(contacts, bodies, s)),
    }
}

/// The scalar path's state for [`chebyshev::iterate`].
struct ScalarAccel<'a, F> {
    contacts: &'a mut [SolverContact],
    bodies: &'a mut [BodyVel],
    iterates: chebyshev::ScalarIterates,
    sweep: F,
}

impl<F: Fn(&mut [SolverContact], &mut [BodyVel], Sweep) -> Sums> chebyshev::Accelerated
    for ScalarAccel<'_, F>
{
    fn sweep(&mut self, sweep: Sweep) -> Sums {
        (self.sweep)(self.contacts, self.bodies, sweep)
    }
    fn save(&mut self, slot: usize) {
        self.iterates.pass(self.contacts, self.bodies, slot, None);
    }
    fn combine(&mut self, slot: usize, omega: f64) {
        self.iterates
            .pass(self.contacts, self.bodies, slot, Some(omega));
    }
}
