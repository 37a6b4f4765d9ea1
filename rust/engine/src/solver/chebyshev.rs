//! Chebyshev semi-iterative acceleration of the NLGS sweeps (docs/physics.md §2.5,
//! "Chebyshev acceleration"; `SolverSettings::chebyshev`).
//!
//! x_{k+1} = ω_{k+1} (GS(x_k) − x_{k−1}) + x_{k−1}, with ω from the Chebyshev recurrence for a
//! Gauss–Seidel spectral radius ρ: ω = 1 for the first `DELAY` sweeps, then 2/(2 − ρ²), then
//! 4/(4 − ρ² ω) (as Wang 2015 does for projective dynamics). x is the impulses and the body
//! velocities together: both are affine in the impulses, so one linear combination keeps them
//! consistent (v = v_free + M⁻¹ H r). A combined impulse may leave its Coulomb cone; it is not
//! projected back: the next sweep's local solve reads the old impulse only to form U_f and
//! returns an impulse in the cone, and every checking sweep is a plain sweep, so what a step
//! returns satisfies the law and the `Quad` criteria of NLGS, same tolerance. (Projecting and
//! correcting the bodies was measured as costly — 0.7 of a sweep — and no faster to converge.)
//!
//! Accelerated, a step is checked at least every 10 sweeps (with the same sweep cap). A check
//! whose worst criterion is more than 1.2 times the best of the step so far (ρ too large for
//! this problem, or the active set changing) restarts the acceleration from plain sweeps with the
//! gap 1 − ρ grown 1.2 times. The plain sweeps after a burst are cheap progress: a burst leaves
//! high-frequency error that inflates the criterion (a restart's 10 plain sweeps took one step of
//! the 2 rpm paper drum from 30 to 3.7 times the tolerance, where the burst that did not restart
//! took its neighbour from 20 to 12). 1.2 and 1.2 rather than the first rule's 1.5 and 1.5:
//! 8 % fewer sweeps over the paper campaign's three speeds (−11, −12, +4 % at 2, 6, 12 rpm, 400
//! steps each) and 6 % fewer at LMGC90's settings (benchmarks/README.md, thirteenth session).
//! A stall restarts too, with the gap grown 1.5 times: `STALL_CHECKS` checks in a row without a
//! new best (the extrapolation can also settle into a cycle a few times above the tolerance: on the
//! quick drum at ρ = 0.98 about 2 steps in 10³ ran to the 10⁴-sweep cap at 3–8·tol where plain
//! NLGS converges in 230 sweeps; 20 checks, not 5 or 10, also kept the drum at LMGC90's settings
//! at 0 of 100 steps at its 10³ cap, against 2–4 without the rule or with a shorter one). A
//! criterion that creeps down by a hair at every check is not a stall here; the cycling rule of
//! `criteria::iterate`, which asks for 1 % of progress, catches it. Below ρ = 1/2 the
//! acceleration stops, so a step falls back to plain NLGS instead of cycling. (Without these
//! rules the paper drum, checked every 50 sweeps, met steps that cycled to the sweep cap;
//! restarting at any rise, the drum at LMGC90's settings lost most of the gain.)
//!
//! Memory traffic is the cost: two iterates are kept, and each combination writes x_{k+1} over
//! x_{k−1} in the same pass that reads it, so an accelerated sweep streams the impulses and
//! bodies once more; a plain sweep copies its result only if a combination will read it. The
//! driver is written once over [`Accelerated`]; the scalar and the blocked path, on one thread
//! or several (each thread its part of the pass), do the same element-wise operations, so they
//! give the same bits.

use super::criteria::{self, Sums, Sweep};
use super::lanes::Lane;
use super::{BodyVel, SolveReport, SolverContact, SolverSettings};

/// Plain sweeps before the acceleration starts, and after each restart.
const DELAY: u32 = 10;
/// The longest run of sweeps between two checks when accelerated.
const MAX_CHECK_EVERY: u32 = 10;
/// A check whose worst criterion exceeds this many times the best of the step so far restarts
/// the acceleration; smaller rises are the ordinary ups and downs of NLGS's criteria.
const RESTART_GROWTH: f64 = 1.2;
/// At a restart after such a rise the gap 1 − ρ grows by this factor...
const RISE_GAP_FACTOR: f64 = 1.2;
/// ...and after a stall by this one.
const STALL_GAP_FACTOR: f64 = 1.5;
/// Accelerated checks in a row that do not lower the step's best worst criterion before the
/// acceleration restarts: a stalled extrapolation.
const STALL_CHECKS: u32 = 20;

/// A solver state the acceleration can drive: a sweep, and two iterate slots.
pub(super) trait Accelerated {
    /// One Gauss–Seidel sweep; a checking sweep returns its `Quad` sums.
    fn sweep(&mut self, sweep: Sweep) -> Sums;
    /// Copies the current iterate into slot `slot` (0 or 1).
    fn save(&mut self, slot: usize);
    /// x ← ω (x − iterate[slot]) + iterate[slot] element by element, then iterate[slot] ← x.
    fn combine(&mut self, slot: usize, omega: f64);
}

/// An [`Accelerated`] state made of two closures: the sweep, and the pass over the iterate
/// (`pass(slot, None)` saves, `pass(slot, Some(ω))` combines).
pub(super) struct Closures<S, P>(pub(super) S, pub(super) P);

impl<S: FnMut(Sweep) -> Sums, P: FnMut(usize, Option<f64>)> Accelerated for Closures<S, P> {
    fn sweep(&mut self, sweep: Sweep) -> Sums {
        (self.0)(sweep)
    }
    fn save(&mut self, slot: usize) {
        (self.1)(slot, None)
    }
    fn combine(&mut self, slot: usize, omega: f64) {
        (self.1)(slot, Some(omega))
    }
}

/// Sweeps `state` until the `Quad` criterion holds at a check or `max_checks` checks pass.
pub(super) fn iterate(
    n: usize,
    settings: &SolverSettings,
    rho: f64,
    state: &mut impl Accelerated,
) -> SolveReport {
    // Slot m % 2 holds x_m once it exists (or is stale if no combination will read it); before
    // sweep m it still holds x_{m−2}.
    let (mut omega, mut k, mut m, mut rho) = (1.0, 0u32, 0usize, rho);
    let mut best_worst = f64::INFINITY;
    let mut since_best = 0u32;
    // Checked at least every MAX_CHECK_EVERY sweeps, with the same sweep cap: a burst of
    // accelerated sweeps that goes wrong is caught before it has undone much.
    let every = settings.check_every.clamp(1, MAX_CHECK_EVERY);
    // Whether sweep `m + 2` combines, as far as is known at sweep m with the acceleration at
    // sweep k of its run: a combination reads the iterate of two sweeps before, so a plain sweep
    // saves its result only then. (A restart in between only makes it plainer.) A save that no
    // combination reads is skipped, 8 of every 10 in the plain sweeps that start a step or
    // follow a restart.
    let combines_two_later = |m: usize, k: u32, rho: f64| {
        rho >= 0.5 && k + 2 > DELAY && !(m + 2).is_multiple_of(every as usize)
    };
    if combines_two_later(0, 0, rho) {
        state.save(0);
    }
    let settings = &SolverSettings {
        check_every: every,
        max_checks: (settings.check_every.max(1) * settings.max_checks).div_ceil(every),
        ..*settings
    };
    criteria::iterate(n, settings, |sweep| {
        let check = sweep.check;
        let sums = state.sweep(sweep);
        k += 1;
        m += 1;
        if check {
            let worst = criteria::criteria(&sums, n, settings).worst();
            since_best = if worst < best_worst {
                0
            } else {
                since_best + 1
            };
            let stalled = since_best >= STALL_CHECKS && rho >= 0.5;
            if worst > RESTART_GROWTH * best_worst || stalled {
                k = 0;
                let gap_factor = if stalled {
                    STALL_GAP_FACTOR
                } else {
                    RISE_GAP_FACTOR
                };
                rho = 1.0 - gap_factor * (1.0 - rho);
                best_worst = worst;
                since_best = 0;
            }
            best_worst = best_worst.min(worst);
        }
        omega = if k <= DELAY || rho < 0.5 {
            1.0
        } else if k == DELAY + 1 {
            2.0 / (2.0 - rho * rho)
        } else {
            4.0 / (4.0 - rho * rho * omega)
        };
        // A checking sweep stays plain, so what is checked is what is returned.
        if omega != 1.0 && !check && m >= 2 {
            state.combine(m % 2, omega);
        } else if combines_two_later(m, k, rho) {
            state.save(m % 2);
        }
        sums
    })
}

/// ω (x − prev) + prev.
#[inline(always)]
pub(super) fn combine_value<L: Lane>(x: L, prev: L, omega: L) -> L {
    omega * (x - prev) + prev
}

/// The scalar path's iterates: (r_n, r_t) per contact and the bodies, in two slots.
#[derive(Debug, Default)]
pub(super) struct ScalarIterates {
    r: [Vec<(f64, f64)>; 2],
    v: [Vec<BodyVel>; 2],
}

impl ScalarIterates {
    /// Saves the current iterate into slot `slot` (`omega` None) or combines it with that slot:
    /// [`Accelerated::save`] and [`Accelerated::combine`] of the scalar path.
    pub(super) fn pass(
        &mut self,
        contacts: &mut [SolverContact],
        bodies: &mut [BodyVel],
        slot: usize,
        omega: Option<f64>,
    ) {
        let (r, v) = (&mut self.r[slot], &mut self.v[slot]);
        let Some(omega) = omega else {
            r.clear();
            r.extend(contacts.iter().map(|c| (c.r_n, c.r_t)));
            v.clear();
            v.extend_from_slice(bodies);
            return;
        };
        for (b, p) in bodies.iter_mut().zip(v.iter_mut()) {
            for k in 0..4 {
                b[k] = combine_value(b[k], p[k], omega);
            }
            *p = *b;
        }
        for (c, p) in contacts.iter_mut().zip(r.iter_mut()) {
            c.r_n = combine_value(c.r_n, p.0, omega);
            c.r_t = combine_value(c.r_t, p.1, omega);
            *p = (c.r_n, c.r_t);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::QuadDefinition;

    /// A stand-in for NLGS whose worst criterion falls by 10 % per plain sweep, and which an
    /// accelerated combination throws back to 3·tol: the cycle the quick drum met, where the
    /// criterion neither converges nor rises.
    struct Cycling {
        worst: f64,
        tol: f64,
    }

    impl Accelerated for Cycling {
        fn sweep(&mut self, _sweep: Sweep) -> Sums {
            self.worst *= 0.9;
            Sums::with_worst(self.worst, self.tol)
        }
        fn save(&mut self, _slot: usize) {}
        fn combine(&mut self, _slot: usize, _omega: f64) {
            self.worst = 3.0;
        }
    }

    #[test]
    fn a_stalled_acceleration_restarts_and_falls_back_to_plain_sweeps() {
        let settings = SolverSettings {
            tol: 1e-3,
            check_every: 10,
            max_checks: 1000,
            relaxation: 1.0,
            quad: QuadDefinition::AfterSolve,
            chebyshev: Some(0.98),
        };
        let mut state = Cycling {
            worst: 50.0,
            tol: settings.tol,
        };
        let report = iterate(1, &settings, 0.98, &mut state);
        // ρ 0.98 reaches 1/2 after 9 restarts of at most DELAY + STALL_CHECKS checks each.
        let bound = 9 * (DELAY + STALL_CHECKS * MAX_CHECK_EVERY) + 100;
        assert!(
            report.converged && report.sweeps < bound,
            "{report:?}, bound {bound}"
        );
    }
}
