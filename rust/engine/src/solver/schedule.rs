//! The sweep order as phases of tasks (docs/physics.md §2.5, "Parallel sweep").
//!
//! A [`Schedule`] cuts the contact list into consecutive tasks and groups consecutive tasks into
//! phases. Tasks of one phase share no movable body, so they may be swept at the same time: their
//! updates touch disjoint memory, and the result is that of sweeping them one after the other in
//! any order. A sweep is the phases in order; the `Quad` sums of a checking sweep are each task's
//! sums (in contact order) added in task order. So the bits depend on the schedule only, never on
//! how many threads carry it out. [`Schedule::single`] (one task) is the plain sequential sweep.

use std::ops::Range;

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schedule {
    /// Task t is `contacts[task_starts[t]..task_starts[t + 1]]`.
    task_starts: Vec<usize>,
    /// Phase p is tasks `phase_starts[p]..phase_starts[p + 1]`.
    phase_starts: Vec<usize>,
}

impl Default for Schedule {
    fn default() -> Self {
        Self::single(0)
    }
}

impl Schedule {
    /// One task of `n` contacts: the plain sweep in contact order.
    pub fn single(n: usize) -> Self {
        Self {
            task_starts: vec![0, n],
            phase_starts: vec![0, 1],
        }
    }

    /// Phases in sweep order, each given by the contact counts of its tasks in task order.
    pub fn from_phases<'a>(phases: impl IntoIterator<Item = &'a [usize]>) -> Self {
        let mut task_starts = vec![0];
        let mut phase_starts = vec![0];
        for phase in phases {
            for &size in phase {
                task_starts.push(task_starts[task_starts.len() - 1] + size);
            }
            phase_starts.push(task_starts.len() - 1);
        }
        Self {
            task_starts,
            phase_starts,
        }
    }

    /// Contacts covered by all tasks.
    pub fn contacts(&self) -> usize {
        self.task_starts[self.task_starts.len() - 1]
    }

    pub fn tasks(&self) -> usize {
        self.task_starts.len() - 1
    }

    pub fn task(&self, t: usize) -> Range<usize> {
        self.task_starts[t]..self.task_starts[t + 1]
    }

    pub fn phases(&self) -> usize {
        self.phase_starts.len() - 1
    }

    /// The task indices of phase `p`.
    pub fn phase(&self, p: usize) -> Range<usize> {
        self.phase_starts[p]..self.phase_starts[p + 1]
    }

    /// Tasks of phase `p` that hold at least one contact.
    pub(super) fn busy_tasks(&self, p: usize) -> usize {
        self.phase(p).filter(|&t| !self.task(t).is_empty()).count()
    }
}
