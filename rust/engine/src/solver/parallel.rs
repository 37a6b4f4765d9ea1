//! One contact problem on several threads (docs/physics.md §2.5, "Parallel sweep").
//!
//! Every thread of the pool runs the same iteration loop (the same sweeps, checks and
//! Chebyshev decisions) over its own share of the tasks. A task starts its next sweep as soon as
//! the tasks it shares bodies with have gone far enough ([`TaskGraph`]), as one counter per task
//! records: no barrier between phases, so a thread done with its region of the bed goes on with
//! its next sweep while the other finishes the seam, and the Chebyshev pass is done task by task
//! right before the task's next sweep. A thread none of whose tasks may go takes over a task of
//! another thread that may (the last of that thread's share first, so the owner keeps the ones
//! it is about to sweep), so a slower core or a costlier region does not hold the others up;
//! each (task, sweep) is claimed once, by compare-and-swap, and who sweeps it does not change the
//! bits. Only a checking sweep joins all threads: each waits for every task, then adds the
//! per-task `Quad` sums with the same rule in task order ([`sweep_sums`]), so all take the same
//! decision. The result is bit-identical to the sequential sweep of the same schedule, whatever
//! the number of threads.
//!
//! Why spinning: a task of the paper drum takes ~5–20 µs; a wait that sleeps at once (futex
//! wake-up, tens of µs) would cost more than the work, one that spins costs well under a µs.
//! After a while (≈ 0.1–0.3 ms) a waiting thread yields its core instead, so that on a machine
//! with more runnable threads than cores the one that is late gets to run. The loop this one
//! replaced (three or four barriers a sweep and one around each pass) kept each thread of the
//! paper drum waiting 10 % of its time; without the taking over, waiting for the seams cost as
//! much (benchmarks/README.md, fourteenth session).

use std::cell::{Cell, UnsafeCell};
use std::sync::atomic::{AtomicU32, Ordering};

use super::chebyshev;
use super::criteria::{self, sweep_sums, Sums, Sweep};
use super::schedule::Schedule;
use super::task_graph::TaskGraph;
use super::{Pass, SolveReport, SolverSettings};

/// Spins before a waiting thread starts yielding its core.
const SPINS_BEFORE_YIELD: u32 = 1 << 12;

/// Waits by spinning, then by yielding.
#[derive(Default)]
struct Backoff(u32);

impl Backoff {
    fn snooze(&mut self) {
        if self.0 < SPINS_BEFORE_YIELD {
            self.0 += 1;
            std::hint::spin_loop();
        } else {
            std::thread::yield_now();
        }
    }
}

/// Where task t stands in this solve: the last sweep a thread has claimed it for, and the last
/// it has done (release on store after the sweep's writes, acquire on load before touching what
/// it wrote). One per cache line, so that two tasks' counters do not share one.
#[repr(align(64))]
#[derive(Default)]
struct TaskState {
    claimed: AtomicU32,
    done: AtomicU32,
}

/// A counter alone on its cache line.
#[repr(align(64))]
#[derive(Default)]
struct Counter(AtomicU32);

/// Per-task `Quad` sums of a checking sweep, two sets used alternately: a thread may still be
/// reading one check's sums when a faster one writes the next check's, never two checks later (no
/// thread passes a check before all have read the previous one; without that, threads that
/// take over the tasks of a descheduled one could run on through several checks).
struct SharedSums(Vec<[UnsafeCell<Sums>; 2]>);

// SAFETY: slot (t, set) is written only by the thread that owns task t, during a checking
// sweep, and read by all threads only after every task's counter shows that sweep; see
// `SharedSums`.
unsafe impl Sync for SharedSums {}

impl SharedSums {
    /// A method, so closures capture the wrapper (which is `Sync`), not its field.
    fn slot(&self, task: usize, set: usize) -> *mut Sums {
        self.0[task][set].get()
    }
}

/// Which tasks each thread sweeps, per phase: the phase's tasks in task order cut into one
/// contiguous run per thread, of about equal work (block count), each task going to the thread
/// whose share holds its middle (an empty task, which may still pass over bodies, goes where it
/// stands). Contiguous because the world orders tasks in space: a thread keeps the same region
/// of the bed, and the grains it moves in its cache, from sweep to sweep and phase to phase (a
/// share by size alone was measured 15 % slower on 2 threads with 16 domains,
/// benchmarks/README.md). Only the speed depends on it.
fn shares(schedule: &Schedule, work: &dyn Fn(usize) -> usize, threads: usize) -> Vec<Vec<usize>> {
    let mut out = vec![Vec::new(); threads];
    for p in 0..schedule.phases() {
        let total: usize = schedule.phase(p).map(work).sum();
        let mut before = 0usize;
        for t in schedule.phase(p) {
            let w = work(t);
            let middle = 2 * before + w;
            let thread = (middle * threads / (2 * total).max(1)).min(threads - 1);
            out[thread].push(t);
            before += w;
        }
    }
    out
}

/// The Chebyshev acceleration of a parallel solve: ρ, and task t's part of a pass,
/// `pass_task(t, pass)` (see `TaskGraph`).
pub(super) type Acceleration<'a> = (f64, &'a (dyn Fn(usize, Pass) + Sync));

/// One contact problem as the parallel loop sees it. `sweep_task(t, sweep)` sweeps task t and
/// returns its sums; it is called at the same time only for tasks that share no movable body
/// (`graph`). `task_blocks[t]..task_blocks[t + 1]` are task t's blocks: their count is its
/// cost, for the sharing.
pub(super) struct Problem<'a> {
    pub(super) n: usize,
    pub(super) settings: &'a SolverSettings,
    pub(super) schedule: &'a Schedule,
    pub(super) task_blocks: &'a [usize],
    pub(super) graph: &'a TaskGraph,
    pub(super) sweep_task: &'a (dyn Fn(usize, Sweep) -> Sums + Sync),
}

/// [`criteria::iterate`] (or [`chebyshev::iterate`] with `accel`) with every sweep spread over
/// the threads of `pool`.
pub(super) fn iterate(
    pool: &rayon::ThreadPool,
    problem: &Problem<'_>,
    accel: Option<Acceleration<'_>>,
) -> SolveReport {
    let Problem {
        n,
        settings,
        schedule,
        task_blocks,
        graph,
        sweep_task,
    } = *problem;
    let threads = pool.current_num_threads();
    let tasks = schedule.tasks();
    let work = |t: usize| task_blocks[t + 1] - task_blocks[t];
    let shares = shares(schedule, &work, threads);
    let state: Vec<TaskState> = (0..tasks).map(|_| TaskState::default()).collect();
    let done = |t: u32| state[t as usize].done.load(Ordering::Acquire);
    // Task t may start sweep s once it has done sweep s − 1 (whoever swept it), its
    // predecessors have done sweep s and its successors sweep s − 1.
    let ready = |t: usize, s: u32| {
        done(t as u32) + 1 >= s
            && graph.before(t).iter().all(|&u| done(u) >= s)
            && graph.after(t).iter().all(|&u| done(u) + 1 >= s)
    };
    // The one thread that wins the claim of (t, s) sweeps it.
    let claim = |t: usize, s: u32| {
        ready(t, s)
            && state[t]
                .claimed
                .compare_exchange(s - 1, s, Ordering::AcqRel, Ordering::Relaxed)
                .is_ok()
    };
    let sums = SharedSums(
        (0..tasks)
            .map(|_| {
                [
                    UnsafeCell::new(Sums::default()),
                    UnsafeCell::new(Sums::default()),
                ]
            })
            .collect(),
    );
    // Checks each thread has read the sums of.
    let checks_read: Vec<Counter> = (0..threads).map(|_| Counter::default()).collect();
    let reports = pool.broadcast(|ctx| {
        let me = ctx.index();
        let mine = &shares[me];
        // What a thief needs to sweep another thread's task at a sweep it has passed: each
        // sweep since the last check (which all threads passed together), with the pass before
        // it; `history[k]` is sweep m − len + 1 + k. Checks passed so far: their parity is the
        // set of sums the next check writes.
        let mut history: Vec<(Sweep, Option<Pass>)> = Vec::new();
        let (mut m, mut checks) = (0u32, 0u32);
        let pending: Cell<Option<Pass>> = Cell::new(None);
        let run = |t: usize, s: u32, (sweep, pass): (Sweep, Option<Pass>), set: usize| {
            if let (Some(pass), Some((_, pass_task))) = (pass, accel) {
                pass_task(t, pass);
            }
            let sums_t = sweep_task(t, sweep);
            if sweep.check {
                // SAFETY: the claim gave (t, s) to this thread alone (see `SharedSums`).
                unsafe { *sums.slot(t, set) = sums_t };
            }
            state[t].done.store(s, Ordering::Release);
        };
        // Sweeps a task another thread has not started, latest of its share first, at a sweep
        // this thread knows; false if none is ready.
        let steal = |m: u32, history: &[(Sweep, Option<Pass>)], set: usize| {
            let first = m + 1 - history.len() as u32;
            for other in (1..threads).map(|k| (me + k) % threads) {
                for &t in shares[other].iter().rev() {
                    let s = state[t].claimed.load(Ordering::Relaxed) + 1;
                    if s <= m && claim(t, s) {
                        run(t, s, history[(s - first) as usize], set);
                        return true;
                    }
                }
            }
            false
        };
        let sweep = |sweep: Sweep| {
            m += 1;
            history.push((sweep, pending.take()));
            let set = (checks % 2) as usize;
            let mut backoff = Backoff::default();
            loop {
                // The first of its own tasks that may go, in task order; done once all are
                // claimed for this sweep, by it or by a thief.
                let mut all_claimed = true;
                let mut picked = None;
                for &t in mine {
                    if state[t].claimed.load(Ordering::Relaxed) >= m {
                        continue;
                    }
                    all_claimed = false;
                    if claim(t, m) {
                        picked = Some(t);
                        break;
                    }
                }
                if let Some(t) = picked {
                    run(t, m, history[history.len() - 1], set);
                    backoff = Backoff::default();
                } else if all_claimed {
                    break;
                } else if steal(m, &history, set) {
                    backoff = Backoff::default();
                } else {
                    backoff.snooze();
                }
            }
            if !sweep.check {
                return Sums::default();
            }
            // Every task done with this sweep, and every thread done reading the previous
            // check's sums (the next check writes their set).
            checks += 1;
            let mut backoff = Backoff::default();
            while !(0..tasks as u32).all(|t| done(t) >= m)
                || !checks_read
                    .iter()
                    .all(|c| c.0.load(Ordering::Acquire) + 1 >= checks)
            {
                if steal(m, &history, set) {
                    backoff = Backoff::default();
                } else {
                    backoff.snooze();
                }
            }
            let total = sweep_sums((0..tasks).map(|t| {
                // SAFETY: written before task t's counter reached m, read after; nobody
                // writes set `set` again before this thread has passed the next check.
                (!schedule.task(t).is_empty(), unsafe { *sums.slot(t, set) })
            }));
            checks_read[me].0.store(checks, Ordering::Release);
            history.clear();
            total
        };
        match accel {
            None => criteria::iterate(n, settings, sweep),
            Some((rho, _)) => chebyshev::iterate(
                n,
                settings,
                rho,
                &mut chebyshev::Closures(sweep, |slot, omega| {
                    pending.set(Some(Pass { slot, omega }))
                }),
            ),
        }
    });
    reports[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_balance_the_work_and_cover_each_task_once() {
        let schedule = Schedule::from_phases([&[10usize, 30, 20, 0, 40][..], &[5, 5][..]]);
        let work = |t: usize| schedule.task(t).len();
        let shares = shares(&schedule, &work, 2);
        // Phase 0: 100 blocks, middles at 5, 25, 50, 60 (the empty task, where it stands) and 80
        // of them; a middle at exactly half goes to the second thread. Phase 1: 10 blocks,
        // middles at 2.5 and 7.5.
        assert_eq!(shares[0], vec![0, 1, 5]);
        assert_eq!(shares[1], vec![2, 3, 4, 6]);
    }
}
