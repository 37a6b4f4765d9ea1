//! Which tasks of a schedule wait for which, and which task passes over which body
//! (docs/physics.md §2.5, "Parallel sweep").
//!
//! The bits of a solve are those of its sequential sweep, task after task in schedule order.
//! Two tasks that move a common body must keep that order on it; tasks that share nothing may
//! run at any time relative to each other. So task t may start sweep m once every task before
//! it that shares a body with it has done sweep m, and every task after it that shares one has
//! done sweep m − 1; no barrier between phases. Recording each pair of consecutive movers of a
//! body (and its last mover with its first, which closes the cycle from one sweep to the next)
//! is enough: every access to the body is then ordered after the previous one.
//!
//! The Chebyshev pass of sweep m (`chebyshev`) is element-wise, so on several threads it is cut
//! by task: each task combines its own blocks' impulses, and the bodies it is the first to move,
//! right before its sweep m + 1 (one thread does the whole pass between its sweeps, one
//! stream). At that moment every mover of those bodies has done sweep m and none has started
//! sweep m + 1, so the result is that of the whole pass after the whole sweep, bit for bit, on
//! any number of threads. A body no task moves keeps its value under a combination
//! (ω (x − x) + x = x); any task may pass over it. Walls are read from sinks and never written.

use std::ops::Range;

use super::schedule::Schedule;
use super::SolverContact;

const NONE: u32 = u32::MAX;

/// The dependencies and the pass ownership of one schedule over one contact list.
#[derive(Debug, Default, Clone)]
pub(super) struct TaskGraph {
    /// Task t waits for `before[before_starts[t]..before_starts[t + 1]]` (tasks u < t, same
    /// sweep) and for `after[after_starts[t]..]` (tasks u > t, previous sweep).
    before: Vec<u32>,
    before_starts: Vec<usize>,
    after: Vec<u32>,
    after_starts: Vec<usize>,
    /// Task t passes over `runs[run_starts[t]..run_starts[t + 1]]`, runs of bodies in slot order.
    runs: Vec<Range<usize>>,
    run_starts: Vec<usize>,
    /// Scratch: per body, its first and last mover so far.
    first: Vec<u32>,
    last: Vec<u32>,
    /// Scratch: each task's phase, and the runs with their owner.
    phase_of: Vec<u32>,
    owned: Vec<(u32, Range<usize>)>,
    /// Scratch: tasks × tasks bits, `shares[t · words + u / 64]` bit u % 64 when t and u move a
    /// common body.
    shares: Vec<u64>,
}

impl TaskGraph {
    /// The graph of `schedule` over `contacts` (bodies below `bodies` that have nonzero inverse
    /// mass or inertia move). Panics unless the tasks cover the contacts and no movable body is
    /// moved by two tasks of one phase: the world's schedules promise it, and the phases keep
    /// their meaning (tasks that may run at once).
    pub(super) fn build(&mut self, contacts: &[SolverContact], bodies: usize, schedule: &Schedule) {
        self.walk::<true>(contacts, bodies, schedule);
    }

    /// Only the checks of [`TaskGraph::build`], for a solve on one thread, which needs no
    /// edges or runs (they were 0.4 % of its time on the paper drum): the graph then has none
    /// to read, and its `before`, `after` and `runs` must not be called.
    pub(super) fn check(&mut self, contacts: &[SolverContact], bodies: usize, schedule: &Schedule) {
        self.walk::<false>(contacts, bodies, schedule);
    }

    /// Each body's movers in task order, checking the phases; with `LINK`, the edges and runs.
    fn walk<const LINK: bool>(
        &mut self,
        contacts: &[SolverContact],
        bodies: usize,
        schedule: &Schedule,
    ) {
        assert_eq!(
            schedule.contacts(),
            contacts.len(),
            "the schedule covers {} contacts, the problem has {}",
            schedule.contacts(),
            contacts.len()
        );
        let tasks = schedule.tasks();
        let words = tasks.div_ceil(64);
        self.shares.clear();
        self.shares.resize(tasks * words, 0);
        self.first.clear();
        self.first.resize(bodies, NONE);
        self.last.clear();
        self.last.resize(bodies, NONE);
        self.phase_of.clear();
        for p in 0..schedule.phases() {
            self.phase_of.extend(schedule.phase(p).map(|_| p as u32));
        }
        let phase_of = &self.phase_of;
        let mut link = |a: u32, b: u32| {
            let (a, b) = (a as usize, b as usize);
            self.shares[a * words + b / 64] |= 1 << (b % 64);
            self.shares[b * words + a / 64] |= 1 << (a % 64);
        };
        for t in 0..tasks {
            for c in &contacts[schedule.task(t)] {
                for (b, moves) in c.bodies_moved() {
                    if !moves {
                        continue;
                    }
                    let b = b as usize;
                    assert!(b < bodies, "contact body {b} out of range");
                    let last = self.last[b];
                    if last == t as u32 {
                        continue;
                    }
                    if last == NONE {
                        self.first[b] = t as u32;
                    } else {
                        // Tasks are in phase order, so the last mover is of t's phase if any
                        // earlier one is.
                        assert!(
                            phase_of[last as usize] != phase_of[t],
                            "body {b} is moved by tasks {last} and {t} of phase {}",
                            phase_of[t]
                        );
                        if LINK {
                            link(last, t as u32);
                        }
                    }
                    self.last[b] = t as u32;
                }
            }
        }
        if !LINK {
            for v in [
                &mut self.before_starts,
                &mut self.after_starts,
                &mut self.run_starts,
            ] {
                v.clear();
            }
            return;
        }
        for b in 0..bodies {
            let (first, last) = (self.first[b], self.last[b]);
            if first != NONE && first != last {
                link(first, last);
            }
        }
        self.collect_edges(tasks, words);
        self.collect_runs(tasks);
    }

    fn collect_edges(&mut self, tasks: usize, words: usize) {
        self.before.clear();
        self.after.clear();
        self.before_starts.clear();
        self.after_starts.clear();
        self.before_starts.push(0);
        self.after_starts.push(0);
        for t in 0..tasks {
            let row = &self.shares[t * words..(t + 1) * words];
            for u in (0..tasks).filter(|&u| row[u / 64] >> (u % 64) & 1 == 1) {
                if u < t {
                    self.before.push(u as u32);
                } else {
                    self.after.push(u as u32);
                }
            }
            self.before_starts.push(self.before.len());
            self.after_starts.push(self.after.len());
        }
    }

    /// Each moved body goes to its first mover, as runs of consecutive bodies. A body nobody
    /// moves joins the run before it (or the first run): passing over it is harmless (no task
    /// reads it), and runs stay few (one per task and change of owner, not one per rattler; a
    /// run costs a call).
    fn collect_runs(&mut self, tasks: usize) {
        let owners = &mut self.first;
        let mut carry = owners.iter().copied().find(|&t| t != NONE).unwrap_or(NONE);
        for owner in owners.iter_mut() {
            if *owner == NONE {
                *owner = carry;
            } else {
                carry = *owner;
            }
        }
        self.owned.clear();
        let mut b = 0;
        while b < self.first.len() {
            let (owner, start) = (self.first[b], b);
            while b < self.first.len() && self.first[b] == owner {
                b += 1;
            }
            if owner != NONE {
                self.owned.push((owner, start..b));
            }
        }
        // Starts are distinct, so the unstable sort has one outcome.
        self.owned
            .sort_unstable_by_key(|(owner, run)| (*owner, run.start));
        self.runs.clear();
        self.run_starts.clear();
        self.run_starts.push(0);
        let mut k = 0;
        for t in 0..tasks as u32 {
            while k < self.owned.len() && self.owned[k].0 == t {
                self.runs.push(self.owned[k].1.clone());
                k += 1;
            }
            self.run_starts.push(self.runs.len());
        }
    }

    /// Tasks before t that share a movable body with it: they do a sweep before t does.
    pub(super) fn before(&self, t: usize) -> &[u32] {
        &self.before[self.before_starts[t]..self.before_starts[t + 1]]
    }

    /// Tasks after t that share a movable body with it: t waits for their previous sweep.
    pub(super) fn after(&self, t: usize) -> &[u32] {
        &self.after[self.after_starts[t]..self.after_starts[t + 1]]
    }

    /// The bodies whose Chebyshev pass task t does.
    pub(super) fn runs(&self, t: usize) -> &[Range<usize>] {
        &self.runs[self.run_starts[t]..self.run_starts[t + 1]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn contact(i: u32, j: u32) -> SolverContact {
        SolverContact {
            i,
            j,
            mi: 1.0,
            mj: if j == 9 { 0.0 } else { 1.0 },
            ..Default::default()
        }
    }

    /// Bodies 0–8 and a wall (9). Task 0 moves 0, 1, 2; task 1 moves 5, 6; task 2 (the boundary
    /// 2|5) and task 3 (2|3 and 3|5) follow; the wall links nobody.
    #[test]
    fn tasks_wait_for_the_movers_they_share_and_passes_go_to_first_movers() {
        let contacts = [
            contact(0, 1),
            contact(1, 2),
            contact(0, 9),
            contact(5, 6),
            contact(6, 9),
            contact(2, 5),
            contact(2, 3),
            contact(3, 5),
        ];
        let schedule = Schedule::from_phases([&[3usize, 2][..], &[1][..], &[2][..]]);
        let mut g = TaskGraph::default();
        g.build(&contacts, 10, &schedule);
        // Body 2: movers 0, 2, 3 → 0–2, 2–3 and the cycle 3–0; body 5: 1, 2, 3 likewise.
        assert_eq!(g.before(0), &[] as &[u32]);
        assert_eq!(g.after(0), &[2, 3]);
        assert_eq!(g.before(1), &[] as &[u32]);
        assert_eq!(g.after(1), &[2, 3]);
        assert_eq!(g.before(2), &[0, 1]);
        assert_eq!(g.after(2), &[3]);
        assert_eq!(g.before(3), &[0, 1, 2]);
        assert_eq!(g.after(3), &[] as &[u32]);
        assert_eq!(g.runs(2), &[] as &[Range<usize>]);
        // Body 3 is first moved by task 3; 4, 7, 8 and the wall by nobody: they go with the
        // run before them.
        let one = |r: Range<usize>| vec![r];
        assert_eq!(g.runs(0), one(0..3));
        assert_eq!(g.runs(1), one(5..10));
        assert_eq!(g.runs(3), one(3..5));
    }

    /// Two tasks of one phase that both move body 1.
    fn one_phase_sharing_body_1() -> ([SolverContact; 2], Schedule) {
        let schedule = Schedule::from_phases([&[1usize, 1][..]]);
        ([contact(0, 1), contact(1, 2)], schedule)
    }

    #[test]
    #[should_panic(expected = "body 1 is moved by tasks 0 and 1 of phase 0")]
    fn two_tasks_of_a_phase_may_not_share_a_body() {
        let (contacts, schedule) = one_phase_sharing_body_1();
        TaskGraph::default().build(&contacts, 3, &schedule);
    }

    #[test]
    #[should_panic(expected = "body 1 is moved by tasks 0 and 1 of phase 0")]
    fn the_check_alone_refuses_it_too() {
        let (contacts, schedule) = one_phase_sharing_body_1();
        TaskGraph::default().check(&contacts, 3, &schedule);
    }
}
