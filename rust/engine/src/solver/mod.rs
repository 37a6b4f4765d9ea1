//! Nonlinear Gauss–Seidel over Signorini–Coulomb contacts with Newton restitution
//! (docs/physics.md §2.4–2.6), the RST_CLB local law of LMGC90.
//!
//! Why it looks like this: the sweep is the whole cost of an NSCD step (hundreds of sweeps per
//! step in a dense pile). The world hands over one record per contact holding everything its
//! update reads (frame, lever arms, inverse masses, Delassus diagonal, constant velocity terms,
//! impulse) and 32-byte body velocity records. [`solve`] packs consecutive contacts into blocks
//! of four that share no grain ([`blocks`]) and updates a block's four lanes at once with AVX2
//! ([`avx2`]); [`solve_scalar`] is the portable path ([`scalar`]). Both sweeps call one
//! contact update ([`update`]) and one local law ([`law`]), written over a lane type
//! ([`lanes`]: `f64`, or four f64 in an AVX2 register), so the blocked sweep computes the
//! scalar operations in the same order, no fused multiply-add: it is exactly the sequential
//! Gauss–Seidel sweep of the given order, bit for bit, on any machine. The walls are one extra
//! body of zero inverse mass (the last slot), so wall contacts need no special case: writes to
//! it add exactly zero, whatever their order. The global Delassus matrix is never assembled:
//! body velocities are kept current and each contact reads and writes them.
//!
//! Local velocity of contact α: U = H_αᵀ v + U_wall, with u_n = (v_i − v_j)·n and
//! u_t = (v_i − v_j)·t − r_i ω_i − r_j ω_j. The law acts on Ũ = U⁺ + e U⁻; `u_const` holds
//! e U⁻ + U_wall so that Ũ = H_αᵀ v + u_const.

#[cfg(target_arch = "x86_64")]
mod avx2;
mod blocks;
mod criteria;
mod lanes;
mod law;
mod scalar;
#[cfg(test)]
mod tests;
mod update;

pub use blocks::Workspace;
pub use criteria::{Criteria, QuadDefinition};
pub use scalar::reference_sweep;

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

/// Body velocity record: vx, vy, ω and one pad so a body is half a cache line.
pub type BodyVel = [f64; 4];

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverSettings {
    pub tol: f64,
    pub check_every: u32,
    pub max_checks: u32,
    pub relaxation: f64,
    pub quad: QuadDefinition,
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

/// Runs NLGS sweeps in contact order until the `Quad` criterion holds at a check or
/// `max_checks` checks pass. On AVX2 machines the contacts go through the blocked sweep; the
/// result is bit-identical to [`solve_scalar`] either way.
pub fn solve(
    contacts: &mut [SolverContact],
    bodies: &mut [BodyVel],
    settings: &SolverSettings,
    workspace: &mut Workspace,
) -> SolveReport {
    if contacts.is_empty() {
        return NOTHING_TO_SOLVE;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        workspace.pack(contacts, bodies);
        let (relaxation, quad) = (settings.relaxation, settings.quad);
        let Workspace {
            blocks,
            bodies: packed,
            ..
        } = workspace;
        // SAFETY: AVX2 was detected just above, and `pack` checked every body index.
        let report = criteria::iterate(contacts.len(), settings, |check| unsafe {
            if check {
                avx2::sweep::<true>(blocks, packed, relaxation, quad)
            } else {
                avx2::sweep::<false>(blocks, packed, relaxation, quad)
            }
        });
        workspace.unpack(contacts, bodies);
        return report;
    }
    let _ = workspace;
    solve_scalar(contacts, bodies, settings)
}

/// [`solve`] one contact at a time: the portable path, and the yardstick of the blocked one.
pub fn solve_scalar(
    contacts: &mut [SolverContact],
    bodies: &mut [BodyVel],
    settings: &SolverSettings,
) -> SolveReport {
    if contacts.is_empty() {
        return NOTHING_TO_SOLVE;
    }
    let (relaxation, quad) = (settings.relaxation, settings.quad);
    criteria::iterate(contacts.len(), settings, |check| {
        if check {
            scalar::sweep::<true>(contacts, bodies, relaxation, quad)
        } else {
            scalar::sweep::<false>(contacts, bodies, relaxation, quad)
        }
    })
}
