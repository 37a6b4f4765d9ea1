//! One contact problem on several threads (docs/physics.md §2.5, "Parallel sweep").
//!
//! Every thread of the pool runs the same sweep loop in lockstep. In each phase of the
//! [`Schedule`] a thread sweeps its share of the phase's tasks, takes over the tasks a slower
//! thread has not started yet ([`Cursor`]), then waits at a barrier for the others; tasks of a
//! phase share no movable body, so nothing a thread writes is read or written by another before
//! the barrier. A checking sweep leaves each task's `Quad` sums in a shared
//! slot; after the sweep's last barrier every thread adds them with the same rule in task order
//! ([`sweep_sums`]) and so takes the same decision to stop. The result is bit-identical to the
//! sequential sweep of the same schedule, whatever the number of threads.
//!
//! Why a spinning barrier: a sweep of the paper drum takes ~0.1–0.2 ms and has up to four
//! phases; a barrier that sleeps at once (futex wake-up, tens of µs) would cost more than the
//! work, one that spins costs well under a µs. After a while (≈ 0.1–0.3 ms of spinning) it
//! sleeps on a condition variable instead, so that on a machine with more runnable threads than
//! cores the waiting threads give their core to the one that is late.

use std::cell::UnsafeCell;
use std::ops::Range;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex};

use super::chebyshev;
use super::criteria::{self, sweep_sums, Sums, Sweep};
use super::schedule::Schedule;
use super::{SolveReport, SolverSettings};

/// Spins before a waiting thread goes to sleep.
const SPINS_BEFORE_SLEEP: u32 = 1 << 12;

/// A barrier for a fixed number of threads that spins, then sleeps.
struct SpinBarrier {
    threads: usize,
    arrived: AtomicUsize,
    generation: AtomicUsize,
    /// Threads asleep in `wait`; read and written under `lock`.
    sleepers: AtomicUsize,
    lock: Mutex<()>,
    woken: Condvar,
}

impl SpinBarrier {
    fn new(threads: usize) -> Self {
        Self {
            threads,
            arrived: AtomicUsize::new(0),
            generation: AtomicUsize::new(0),
            sleepers: AtomicUsize::new(0),
            lock: Mutex::new(()),
            woken: Condvar::new(),
        }
    }

    /// Returns once all threads have called it; everything any thread wrote before its call is
    /// visible to every thread after.
    fn wait(&self) {
        let generation = self.generation.load(Ordering::Acquire);
        if self.arrived.fetch_add(1, Ordering::AcqRel) + 1 == self.threads {
            self.arrived.store(0, Ordering::Relaxed);
            // Under the lock, so a thread about to sleep either sees the new generation or is
            // already counted and gets the notification.
            let _guard = self.lock.lock().unwrap_or_else(|e| e.into_inner());
            self.generation
                .store(generation.wrapping_add(1), Ordering::Release);
            if self.sleepers.load(Ordering::Relaxed) > 0 {
                self.woken.notify_all();
            }
            return;
        }
        for _ in 0..SPINS_BEFORE_SLEEP {
            if self.generation.load(Ordering::Acquire) != generation {
                return;
            }
            std::hint::spin_loop();
        }
        let mut guard = self.lock.lock().unwrap_or_else(|e| e.into_inner());
        self.sleepers.fetch_add(1, Ordering::Relaxed);
        while self.generation.load(Ordering::Acquire) == generation {
            guard = self.woken.wait(guard).unwrap_or_else(|e| e.into_inner());
        }
        self.sleepers.fetch_sub(1, Ordering::Relaxed);
    }
}

/// Per-task `Quad` sums of a checking sweep, two sets used alternately: a thread may still be
/// reading one check's sums when a faster one writes the next check's (with `check_every` = 1),
/// never two checks later (a barrier lies between).
struct SharedSums(Vec<[UnsafeCell<Sums>; 2]>);

// SAFETY: slot (t, set) is written only by the one thread that sweeps task t in a checking sweep
// (its `Cursor` hands each task out once), and read by all threads only after that sweep's last
// barrier; see `SharedSums`.
unsafe impl Sync for SharedSums {}

impl SharedSums {
    /// A method, so closures capture the wrapper (which is `Sync`), not its field.
    fn slot(&self, task: usize, set: usize) -> *mut Sums {
        self.0[task][set].get()
    }
}

/// Where a thread stands in its share of one phase: its owner takes the share's tasks from the
/// front, a thread that has run out of its own takes them from the back, one compare-and-swap
/// each (front in the high 32 bits, back in the low). So a thread that is late (a slower core, a
/// region that misses the cache more) hands its last tasks to the other: who sweeps a task does
/// not change the bits, since tasks of a phase move disjoint bodies. Aligned to a cache line so
/// that two threads' cursors do not share one.
#[repr(align(64))]
struct Cursor(AtomicU64);

impl Cursor {
    fn new(len: usize) -> Self {
        Self(AtomicU64::new(len as u64))
    }

    /// Sets the share back to all `len` tasks; only while no other thread reads it.
    fn reset(&self, len: usize) {
        self.0.store(len as u64, Ordering::Relaxed);
    }

    /// The next task index from the front (`from_back` false) or the back, if any is left.
    fn take(&self, from_back: bool) -> Option<usize> {
        let mut now = self.0.load(Ordering::Relaxed);
        loop {
            let (front, back) = (now >> 32, now & u64::from(u32::MAX));
            if front >= back {
                return None;
            }
            let (next, taken) = if from_back {
                (now - 1, back - 1)
            } else {
                (now + (1 << 32), front)
            };
            match self
                .0
                .compare_exchange_weak(now, next, Ordering::AcqRel, Ordering::Relaxed)
            {
                Ok(_) => return Some(taken as usize),
                Err(seen) => now = seen,
            }
        }
    }
}

/// Which tasks each thread sweeps first (its share), per phase: the phase's tasks in task order
/// cut into one contiguous run per thread, of about equal work (block count), each task going to
/// the thread whose share holds its middle. Contiguous because the world orders tasks in space:
/// a thread keeps the same region of the bed, and the grains it moves in its cache, from sweep
/// to sweep and phase to phase (a share by size alone was measured 15 % slower on 2 threads
/// with 16 domains, benchmarks/README.md). Only the speed depends on it.
fn shares(schedule: &Schedule, work: &dyn Fn(usize) -> usize, threads: usize) -> Vec<Vec<usize>> {
    let mut out = vec![Vec::new(); schedule.phases() * threads];
    for p in 0..schedule.phases() {
        let total: usize = schedule.phase(p).map(work).sum();
        let mut before = 0usize;
        for t in schedule.phase(p) {
            let w = work(t);
            if w > 0 {
                let middle = 2 * before + w;
                let thread = (middle * threads / (2 * total)).min(threads - 1);
                out[p * threads + thread].push(t);
            }
            before += w;
        }
    }
    out
}

/// The Chebyshev acceleration of a parallel solve: ρ, and the pass over the iterate,
/// `pass(blocks, bodies, slot, omega)` over those ranges of blocks and bodies (element-wise, so
/// how the pass is cut does not change the bits; see `chebyshev::Accelerated`).
pub(super) type Acceleration<'a> = (
    f64,
    &'a (dyn Fn(Range<usize>, Range<usize>, usize, Option<f64>) + Sync),
);

/// One contact problem as the parallel loop sees it. `sweep_task(t, sweep)` sweeps task t and
/// returns its sums; it is called at the same time only for tasks of one phase.
/// `task_blocks[t]..task_blocks[t + 1]` are task t's blocks: their count is its cost, for the
/// sharing, and the blocks are what the acceleration's pass goes over. `bodies` is the number of
/// bodies.
pub(super) struct Problem<'a> {
    pub(super) n: usize,
    pub(super) settings: &'a SolverSettings,
    pub(super) schedule: &'a Schedule,
    pub(super) task_blocks: &'a [usize],
    pub(super) bodies: usize,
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
        bodies,
        sweep_task,
    } = *problem;
    let threads = pool.current_num_threads();
    let work = |t: usize| task_blocks[t + 1] - task_blocks[t];
    let shares = shares(schedule, &work, threads);
    // Each thread passes over the blocks of its own shares, which it swept last unless another
    // thread took them over (so they are likely in its cache), and over one contiguous part of
    // the bodies: bodies are in slot order, and its shares hold about its part of the slots.
    let pass_ranges: Vec<Vec<Range<usize>>> = (0..threads * usize::from(accel.is_some()))
        .map(|me| {
            let mut tasks: Vec<usize> = (0..schedule.phases())
                .flat_map(|p| shares[p * threads + me].iter().copied())
                .collect();
            tasks.sort_unstable();
            let mut ranges: Vec<Range<usize>> = Vec::new();
            for t in tasks {
                let r = task_blocks[t]..task_blocks[t + 1];
                match ranges.last_mut() {
                    Some(last) if last.end == r.start => last.end = r.end,
                    _ => ranges.push(r),
                }
            }
            ranges
        })
        .collect();
    let busy_phases: Vec<usize> = (0..schedule.phases())
        .filter(|&p| schedule.busy_tasks(p) > 0)
        .collect();
    let sums = SharedSums(
        (0..schedule.tasks())
            .map(|_| {
                [
                    UnsafeCell::new(Sums::default()),
                    UnsafeCell::new(Sums::default()),
                ]
            })
            .collect(),
    );
    let cursors: Vec<Cursor> = shares
        .iter()
        .map(|share| Cursor::new(share.len()))
        .collect();
    let barrier = SpinBarrier::new(threads);
    let reports = pool.broadcast(|ctx| {
        let me = ctx.index();
        let mut set = 0usize;
        let sweep = |sweep: Sweep| {
            let check = sweep.check;
            for &p in &busy_phases {
                // Its own share first, then what the others have not started, from their end.
                for (owner, from_back) in (0..threads).map(|k| ((me + k) % threads, k > 0)) {
                    let (share, cursor) =
                        (&shares[p * threads + owner], &cursors[p * threads + owner]);
                    while let Some(k) = cursor.take(from_back) {
                        let t = share[k];
                        let s = sweep_task(t, sweep);
                        if check {
                            // SAFETY: the cursor gave task t to this thread alone (see
                            // `SharedSums`).
                            unsafe { *sums.slot(t, set) = s };
                        }
                    }
                }
                barrier.wait();
                // Nobody takes from this phase's cursors again before the next sweep's phase p,
                // which lies beyond at least one more barrier.
                cursors[p * threads + me].reset(shares[p * threads + me].len());
            }
            if !check {
                return Sums::default();
            }
            let total = sweep_sums((0..schedule.tasks()).map(|t| {
                // SAFETY: written before the barrier just passed; nobody writes set `set` again
                // before this thread reaches the next checking sweep's barriers.
                (!schedule.task(t).is_empty(), unsafe { *sums.slot(t, set) })
            }));
            set ^= 1;
            total
        };
        match accel {
            None => criteria::iterate(n, settings, sweep),
            Some((rho, pass)) => {
                // Each thread passes over its part of the iterate; the barrier keeps the pass
                // apart from the sweeps on either side.
                let my_bodies = bodies * me / threads..bodies * (me + 1) / threads;
                let pass = |slot: usize, omega: Option<f64>| {
                    for r in &pass_ranges[me] {
                        pass(r.clone(), 0..0, slot, omega);
                    }
                    pass(0..0, my_bodies.clone(), slot, omega);
                    barrier.wait();
                };
                chebyshev::iterate(n, settings, rho, &mut chebyshev::Closures(sweep, pass))
            }
        }
    });
    reports[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn barrier_orders_writes_across_threads() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let barrier = SpinBarrier::new(3);
        let cells: Vec<AtomicUsize> = (0..3).map(|_| AtomicUsize::new(0)).collect();
        let seen = pool.broadcast(|ctx| {
            let mut seen = Vec::new();
            for round in 1..=200usize {
                cells[ctx.index()].store(round, Ordering::Relaxed);
                barrier.wait();
                // Every thread has written this round before anyone gets past the barrier.
                seen.push(cells.iter().all(|c| c.load(Ordering::Relaxed) >= round));
                barrier.wait();
            }
            seen.iter().all(|&ok| ok)
        });
        assert_eq!(seen, vec![true; 3]);
    }

    /// A thread late by far more than the spinning budget: the others sleep and are woken.
    #[test]
    fn barrier_wakes_threads_that_went_to_sleep() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let barrier = SpinBarrier::new(3);
        let late_writes = AtomicUsize::new(0);
        let seen = pool.broadcast(|ctx| {
            let mut seen = Vec::new();
            for round in 1..=5usize {
                if ctx.index() == 0 {
                    std::thread::sleep(std::time::Duration::from_millis(20));
                    late_writes.store(round, Ordering::Relaxed);
                }
                barrier.wait();
                seen.push(late_writes.load(Ordering::Relaxed) == round);
                barrier.wait();
            }
            seen.iter().all(|&ok| ok)
        });
        assert_eq!(seen, vec![true; 3]);
        assert_eq!(barrier.sleepers.load(Ordering::Relaxed), 0);
    }

    /// An owner taking from the front and two thieves from the back get every task exactly once.
    #[test]
    fn a_cursor_hands_out_each_task_once() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let len = 1000;
        let cursor = Cursor::new(len);
        let taken = pool.broadcast(|ctx| {
            let mut mine = Vec::new();
            while let Some(k) = cursor.take(ctx.index() > 0) {
                mine.push(k);
            }
            mine
        });
        let mut all: Vec<usize> = taken.concat();
        all.sort_unstable();
        assert_eq!(all, (0..len).collect::<Vec<_>>());
        // The owner's tasks are a run from the front, each thief's a run down from the back.
        assert!(taken[0].windows(2).all(|w| w[1] > w[0]));
        assert!(taken[1..].iter().all(|t| t.windows(2).all(|w| w[1] < w[0])));
        cursor.reset(3);
        assert_eq!(
            [false, true, true, false].map(|b| cursor.take(b)),
            [Some(0), Some(2), Some(1), None]
        );
    }

    #[test]
    fn shares_balance_the_work_and_cover_each_busy_task_once() {
        let schedule = Schedule::from_phases([&[10usize, 30, 20, 0, 40][..], &[5, 5][..]]);
        let work = |t: usize| schedule.task(t).len();
        let shares = shares(&schedule, &work, 2);
        // Phase 0: 100 blocks, middles at 5, 25, 50, 80 of them (the empty task goes nowhere);
        // a middle at exactly half goes to the second thread.
        assert_eq!(shares[0], vec![0, 1]);
        assert_eq!(shares[1], vec![2, 4]);
        assert_eq!(shares[2], vec![5]);
        assert_eq!(shares[3], vec![6]);
    }
}
