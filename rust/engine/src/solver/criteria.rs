//! Convergence: the `Quad` criteria of LMGC90 (docs/physics.md §2.6) and the sweep loop that
//! checks them every `check_every` sweeps.

use super::lanes::Lane;
use super::{SolveReport, SolverSettings};

/// A check makes progress when its worst criterion is below this fraction of the step's best so
/// far: a criterion that creeps down by less than 1 % a check has stalled (the accelerated
/// sweeps of one quick-drum step crept from 4.5 to 4.36·tol over 9 000 sweeps).
const PROGRESS: f64 = 0.99;

/// Whether `worst` makes progress on the step's `best`.
fn progressed(worst: f64, best: f64) -> bool {
    worst < PROGRESS * best
}

/// Sweeps without progress after which a step is taken to cycle: NLGS at
/// relaxation 1 can circle a solution of a frictional problem without reaching it (on the quick
/// drum about one step in 10⁴ stayed at 1–8·tol up to the 10⁴-sweep cap; from the same states,
/// at relaxation 0.36 or 0.2 throughout, all of them converged in 170–890 sweeps, and one did not
/// at 0.6 or 0.9).
const CYCLE_SWEEPS: u32 = 300;
/// A cycling step's relaxation is multiplied by this factor, for the rest of the step…
const RESCUE_FACTOR: f64 = 0.5;
/// … unless that would take it below this.
const RESCUE_FLOOR: f64 = 0.2;

/// What the driver asks of one sweep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Sweep {
    /// A checking sweep returns its `Quad` sums (the others return zeros).
    pub(super) check: bool,
    /// The relaxation of the sweep's local solves (docs/physics.md §2.5).
    pub(super) relaxation: f64,
}

/// The `Quad` criteria of the last check.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Criteria {
    pub mean_dv_or: f64,
    pub quad_dv: f64,
    pub quad_dvr: f64,
}

impl Criteria {
    /// The largest of the three, 1 at the tolerance.
    pub fn worst(&self) -> f64 {
        self.mean_dv_or.abs().max(self.quad_dv).max(self.quad_dvr)
    }

    pub fn converged(&self) -> bool {
        self.mean_dv_or.abs() < 1.0 && self.quad_dv < 1.0 && self.quad_dvr < 1.0
    }
}

/// How the `Quad` sums weigh a contact (docs/physics.md §2.6).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum QuadDefinition {
    /// WR, r after the contact's solve; N = every active contact.
    #[default]
    AfterSolve,
    /// LMGC90's `solve_nlgs` (i_check): r = (r_old + r_new)/2 in DVDVRR and DVoR, WRR and WRWR
    /// the mean of their values before and after the solve, N = the contacts whose mean impulse
    /// is not zero (`Nactif = nb_CDAN − Nvnish`).
    Lmgc90,
}

/// Sums over the contacts of one checking sweep.
#[derive(Default, Clone, Copy)]
pub(super) struct Sums {
    wr2: f64,
    wrr: f64,
    du2: f64,
    du2r2: f64,
    rdu: f64,
    /// Contacts counted in N (only used by [`QuadDefinition::Lmgc90`]).
    counted: f64,
}

impl Sums {
    /// Adds one update's terms lane by lane: lanes are consecutive contacts, so the sums are
    /// those of the scalar sweep, bit for bit, whatever the lane width.
    #[inline(always)]
    pub(super) fn add_in_contact_order<L: Lane>(
        &mut self,
        wr2: L,
        wrr: L,
        du2: L,
        du2r2: L,
        rdu: L,
        counted: L,
    ) {
        let (wr2, wrr, du2) = (wr2.to_array(), wrr.to_array(), du2.to_array());
        let (du2r2, rdu, counted) = (du2r2.to_array(), rdu.to_array(), counted.to_array());
        let lanes = wr2.as_ref().len();
        for k in 0..lanes {
            self.wr2 += wr2.as_ref()[k];
            self.wrr += wrr.as_ref()[k];
            self.du2 += du2.as_ref()[k];
            self.du2r2 += du2r2.as_ref()[k];
            self.rdu += rdu.as_ref()[k];
            self.counted += counted.as_ref()[k];
        }
    }

    fn add(&mut self, other: &Sums) {
        self.wr2 += other.wr2;
        self.wrr += other.wrr;
        self.du2 += other.du2;
        self.du2r2 += other.du2r2;
        self.rdu += other.rdu;
        self.counted += other.counted;
    }
}

#[cfg(test)]
impl Sums {
    /// The sums of one contact whose `Quad` criteria are all `worst` (in units of the
    /// tolerance, with `QuadDefinition::AfterSolve` and n = 1), for tests of the drivers.
    pub(super) fn with_worst(worst: f64, tol: f64) -> Sums {
        let du = worst * tol;
        Sums {
            wr2: 1.0,
            wrr: 1.0,
            du2: du * du,
            du2r2: du * du,
            rdu: 0.0,
            counted: 1.0,
        }
    }
}

/// The sums of a whole checking sweep from its tasks' sums, given in task order as (task has
/// contacts, its sums): the first busy task's sums, then each later busy task's added. Every
/// path (scalar, blocked, parallel) uses this one rule, so the criteria never depend on how
/// the tasks were run; with a single task they are that task's sums, bit for bit.
pub(super) fn sweep_sums(tasks: impl IntoIterator<Item = (bool, Sums)>) -> Sums {
    let mut total: Option<Sums> = None;
    for (_, s) in tasks.into_iter().filter(|(busy, _)| *busy) {
        match total.as_mut() {
            Some(t) => t.add(&s),
            None => total = Some(s),
        }
    }
    total.unwrap_or_default()
}

pub(super) fn criteria(s: &Sums, n: usize, settings: &SolverSettings) -> Criteria {
    let tol = settings.tol;
    let n = match settings.quad {
        QuadDefinition::AfterSolve => n as f64,
        QuadDefinition::Lmgc90 => s.counted.max(1.0),
    };
    if s.wrr <= 0.0 {
        // No impulse anywhere: converged iff nothing moved in the last sweep.
        let v = if s.du2 == 0.0 { 0.0 } else { f64::INFINITY };
        return Criteria {
            mean_dv_or: v,
            quad_dv: v,
            quad_dvr: v,
        };
    }
    let quad_wr = (s.wr2 / n).sqrt();
    let mean_wrr = s.wrr / n;
    Criteria {
        mean_dv_or: s.rdu / (s.wrr * tol),
        quad_dv: (s.du2 / n).sqrt() / (quad_wr * tol),
        quad_dvr: (s.du2r2 / n).sqrt() / (mean_wrr * tol),
    }
}

/// Sweeps `n` contacts until the `Quad` criterion holds at a check or `max_checks` checks pass.
/// The sweeps are at `settings.relaxation` until the step cycles ([`CYCLE_SWEEPS`] without
/// progress), then at [`RESCUE_FACTOR`] times it, and so on down to [`RESCUE_FLOOR`]. The
/// decision reads only the criteria, so every path and thread count makes it alike.
pub(super) fn iterate(
    n: usize,
    settings: &SolverSettings,
    mut sweep: impl FnMut(Sweep) -> Sums,
) -> SolveReport {
    let every = settings.check_every.max(1);
    let cycle_checks = CYCLE_SWEEPS.div_ceil(every);
    let mut sweeps = 0u32;
    let mut last = Criteria::default();
    let mut relaxation = settings.relaxation;
    let (mut best, mut since_best) = (f64::INFINITY, 0u32);
    for _ in 0..settings.max_checks {
        for k in 1..=every {
            sweeps += 1;
            let check = k == every;
            let sums = sweep(Sweep { check, relaxation });
            if check {
                last = criteria(&sums, n, settings);
            }
        }
        if last.converged() {
            return SolveReport {
                sweeps,
                converged: true,
                criteria: last,
            };
        }
        let worst = last.worst();
        since_best = if progressed(worst, best) {
            0
        } else {
            since_best + 1
        };
        best = best.min(worst);
        if since_best >= cycle_checks && relaxation * RESCUE_FACTOR >= RESCUE_FLOOR {
            relaxation *= RESCUE_FACTOR;
            since_best = 0;
        }
    }
    SolveReport {
        sweeps,
        converged: false,
        criteria: last,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(relaxation: f64) -> SolverSettings {
        SolverSettings {
            tol: 1e-3,
            check_every: 10,
            max_checks: 1000,
            relaxation,
            quad: QuadDefinition::AfterSolve,
            chebyshev: None,
        }
    }

    /// A step whose criterion stays at 2·tol at relaxation 1 and falls by 20 % a sweep when
    /// under-relaxed converges a cycle's length after it starts cycling, under-relaxed once.
    #[test]
    fn a_cycling_step_continues_under_relaxed() {
        let s = settings(1.0);
        let (mut worst, mut relaxations) = (2.0, Vec::new());
        let report = iterate(1, &s, |sweep| {
            relaxations.push(sweep.relaxation);
            if sweep.relaxation < 1.0 {
                worst *= 0.8;
            }
            Sums::with_worst(worst, s.tol)
        });
        assert!(report.converged, "{report:?}");
        assert!(report.sweeps <= CYCLE_SWEEPS + 20, "{report:?}");
        let first_rescued = relaxations.iter().position(|&r| r < 1.0).unwrap();
        assert_eq!(first_rescued as u32, CYCLE_SWEEPS + 10);
        assert!(relaxations[first_rescued..]
            .iter()
            .all(|&r| r == RESCUE_FACTOR));
    }

    /// A converging step keeps its relaxation, and a cycling one never goes below the floor.
    #[test]
    fn relaxation_changes_only_when_cycling_and_not_below_the_floor() {
        let s = settings(0.7);
        let mut worst = 50.0;
        let report = iterate(1, &s, |sweep| {
            assert_eq!(sweep.relaxation, 0.7);
            worst *= 0.99;
            Sums::with_worst(worst, s.tol)
        });
        assert!(report.converged, "{report:?}");
        let mut lowest = 1.0f64;
        let report = iterate(1, &s, |sweep| {
            lowest = lowest.min(sweep.relaxation);
            Sums::with_worst(2.0, s.tol)
        });
        assert!(!report.converged && report.sweeps == 10_000, "{report:?}");
        assert!(
            lowest >= RESCUE_FLOOR && lowest * RESCUE_FACTOR < RESCUE_FLOOR,
            "{lowest}"
        );
    }
}
