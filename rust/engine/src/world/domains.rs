//! Spatial domains of the sweep (docs/physics.md §2.7, "Domains"): the grains cut into D bands
//! of consecutive slots and the contacts sorted into one task per domain and one per boundary,
//! so that the solver can sweep the domains on several threads at once ([`crate::solver`]).
//!
//! Slots follow the broad-phase cells row by row, bottom-up, so a band of slots is a horizontal
//! layer of the bed. A contact whose grains are in one domain belongs to that domain's task
//! (walls are fixed, so a wall contact belongs to its grain's domain); one across the boundary
//! between domains b and b + 1 to that boundary's task; one that spans more (possible only if a
//! layer is thinner than a grain, or grains drifted between two re-sorts) to a last task.
//! Phases: all domains; the even boundaries; the odd ones; the last task. Tasks of a phase then
//! move disjoint grains. D depends on the number of grains only (or on
//! `SweepOptions::domains`), never on the thread count, so a run has the same bits on any
//! number of threads.

use super::World;
use crate::solver::Schedule;

/// Grains per domain when D is left to the engine: enough that a task's sweep dwarfs a
/// barrier, few enough that the paper drum (7183 grains) has 16 domains for 16 cores.
pub const GRAINS_PER_DOMAIN: usize = 400;
/// The most domains the engine chooses by itself.
pub const MAX_DOMAINS: usize = 16;

#[derive(Debug, Clone, Copy)]
pub(super) struct Domains {
    count: usize,
    grains: usize,
}

impl Domains {
    pub(super) fn new(grains: usize, fixed: Option<u32>) -> Self {
        let count = match fixed {
            Some(d) => d as usize,
            None => (grains / GRAINS_PER_DOMAIN).min(MAX_DOMAINS),
        };
        Self {
            count: count.clamp(1, grains.max(1)),
            grains,
        }
    }

    pub(super) fn count(&self) -> usize {
        self.count
    }

    /// The domain of a slot: ⌊slot · D / N⌋. A division is slow at two per candidate pair, so
    /// the step looks domains up in a [`Domains::slot_table`] instead.
    #[cfg(test)]
    fn of_slot(&self, slot: u32) -> usize {
        (slot as u64 * self.count as u64 / self.grains as u64) as usize
    }

    /// The first slot of domain d (d ≤ D; for D, the grain count): the least s with
    /// ⌊s · D / N⌋ ≥ d, that is ⌈d · N / D⌉.
    pub(super) fn first_slot(&self, d: usize) -> usize {
        (d as u64 * self.grains as u64).div_ceil(self.count as u64) as usize
    }

    /// The domain of every slot, in `out`.
    pub(super) fn slot_table(&self, out: &mut Vec<u32>) {
        out.clear();
        for d in 0..self.count {
            out.resize(self.first_slot(d + 1), d as u32);
        }
    }

    /// Even boundaries (0, 2, …): the tasks of the second phase.
    fn even_boundaries(&self) -> usize {
        self.count / 2
    }

    /// Tasks: D domains, D − 1 boundaries, one for contacts spanning more than a boundary.
    pub(super) fn tasks(&self) -> usize {
        2 * self.count
    }

    /// The task of a pair whose grains are in domains `a` and `b`.
    fn task_of_pair(&self, a: u32, b: u32) -> usize {
        let (a, b) = (a.min(b) as usize, a.max(b) as usize);
        match b - a {
            0 => a,
            1 if a % 2 == 0 => self.count + a / 2,
            1 => self.count + self.even_boundaries() + a / 2,
            _ => 2 * self.count - 1,
        }
    }

    /// The schedule of tasks with these contact counts (task order).
    pub(super) fn schedule(&self, counts: &[usize]) -> Schedule {
        let d = self.count;
        let e = d + self.even_boundaries();
        Schedule::from_phases([
            &counts[..d],
            &counts[d..e],
            &counts[e..2 * d - 1],
            &counts[2 * d - 1..],
        ])
    }
}

/// Stable counting sort of `items` by `task_of`, into `out`; returns each task's count.
fn sort_by_task<T: Copy>(
    items: &[T],
    tasks: usize,
    task_of: impl Fn(&T) -> usize,
    out: &mut Vec<T>,
) -> Vec<usize> {
    let mut counts = vec![0usize; tasks];
    for it in items {
        counts[task_of(it)] += 1;
    }
    let mut cursor: Vec<usize> = counts
        .iter()
        .scan(0, |start, &c| {
            let s = *start;
            *start += c;
            Some(s)
        })
        .collect();
    out.clear();
    out.extend_from_slice(items);
    for it in items {
        let t = task_of(it);
        out[cursor[t]] = *it;
        cursor[t] += 1;
    }
    counts
}

impl World {
    pub(super) fn domains(&self) -> Domains {
        Domains::new(self.grains.len(), self.sweep.domains)
    }

    /// The number of spatial domains the sweep is cut into.
    pub fn sweep_domains(&self) -> usize {
        self.domains().count()
    }

    /// Sorts the candidate pairs by task (keeping their order within a task) and deals each
    /// task's pairs into the interleaved streams.
    pub(super) fn split_pairs_by_task(&mut self) {
        let domains = self.domains();
        let counts = if domains.count() == 1 {
            vec![self.pairs.len()]
        } else {
            domains.slot_table(&mut self.slot_domain);
            let of = &self.slot_domain;
            let counts = sort_by_task(
                &self.pairs,
                domains.tasks(),
                |&(i, j)| domains.task_of_pair(of[i as usize], of[j as usize]),
                &mut self.pair_scratch,
            );
            std::mem::swap(&mut self.pairs, &mut self.pair_scratch);
            counts
        };
        self.interleave_pairs(&counts);
        self.task_pairs = counts;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contacts_go_to_their_domain_boundary_or_the_last_task() {
        // 4 domains of 10 slots: tasks 0–3 domains, 4–5 boundaries 0|1 and 2|3, 6 boundary
        // 1|2, 7 the rest.
        let d = Domains::new(40, Some(4));
        assert_eq!(d.tasks(), 8);
        let mut of = Vec::new();
        d.slot_table(&mut of);
        let task = |i: usize, j: usize| d.task_of_pair(of[i], of[j]);
        assert_eq!(task(0, 9), 0);
        assert_eq!(task(30, 39), 3);
        assert_eq!(task(9, 10), 4);
        assert_eq!(task(29, 30), 5);
        assert_eq!(task(19, 20), 6);
        assert_eq!(task(5, 25), 7);
        assert_eq!(of[25], 2); // and so are its wall contacts
        let s = d.schedule(&[1, 2, 3, 4, 5, 6, 7, 8]);
        assert_eq!((s.phases(), s.tasks(), s.contacts()), (4, 8, 36));
        assert_eq!(
            (s.phase(0), s.phase(1), s.phase(2), s.phase(3)),
            (0..4, 4..6, 6..7, 7..8)
        );
    }

    #[test]
    fn the_engine_picks_one_domain_per_400_grains_up_to_16() {
        assert_eq!(Domains::new(390, None).count(), 1);
        assert_eq!(Domains::new(1000, None).count(), 2);
        assert_eq!(Domains::new(7183, None).count(), 16);
        assert_eq!(Domains::new(100_000, None).count(), 16);
        assert_eq!(Domains::new(3, Some(8)).count(), 3);
    }

    /// The table and the first slots give ⌊slot · D / N⌋ for every slot.
    #[test]
    fn the_slot_table_is_the_division() {
        let mut of = Vec::new();
        for (n, fixed) in [
            (7183, None),
            (1000, Some(3)),
            (40, Some(7)),
            (5, Some(5)),
            (3, Some(8)),
        ] {
            let d = Domains::new(n, fixed);
            d.slot_table(&mut of);
            assert_eq!(of.len(), n);
            for (s, &domain) in of.iter().enumerate() {
                assert_eq!(domain as usize, d.of_slot(s as u32), "slot {s} of {n}");
            }
            for k in 0..=d.count() {
                let first = d.first_slot(k);
                assert!(first == n || d.of_slot(first as u32) == k);
                assert!(first == 0 || d.of_slot(first as u32 - 1) < k);
            }
        }
    }

    #[test]
    fn sorting_by_task_is_stable() {
        let mut out = Vec::new();
        let counts = sort_by_task(&[5, 2, 7, 4, 1], 2, |&x| x % 2, &mut out);
        assert_eq!(counts, vec![2, 3]);
        assert_eq!(out, vec![2, 4, 5, 7, 1]);
    }
}
