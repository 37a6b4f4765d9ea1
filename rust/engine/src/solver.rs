//! Nonlinear Gauss–Seidel over Signorini–Coulomb contacts with Newton restitution (PHYSICS.md
//! §2.4–2.6), the RST_CLB local law of LMGC90.
//!
//! Why it looks like this: the sweep is the whole cost of an NSCD step (hundreds of sweeps per
//! step in a dense pile). The world hands over one record per contact holding everything its
//! update reads (frame, lever arms, inverse masses, Delassus diagonal, constant velocity terms,
//! impulse) and 32-byte body velocity records. [`solve`] packs consecutive contacts into blocks
//! of four that share no grain and updates a block's four lanes at once with AVX2: the same
//! operations in the same order as the scalar update (no fused multiply-add), so it is exactly
//! the sequential Gauss–Seidel sweep of the given order, bit for bit, on any machine, and
//! [`solve_scalar`] is the portable path. The walls are one extra body of zero inverse mass (the
//! last slot), so wall contacts need no special case: writes to it add exactly zero, whatever
//! their order. The global Delassus matrix is never assembled: body velocities are kept current
//! and each contact reads and writes them.
//!
//! Local velocity of contact α: U = H_αᵀ v + U_wall, with u_n = (v_i − v_j)·n and
//! u_t = (v_i − v_j)·t − r_i ω_i − r_j ω_j. The law acts on Ũ = U⁺ + e U⁻; `u_const` holds
//! e U⁻ + U_wall so that Ũ = H_αᵀ v + u_const.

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
}

/// The `Quad` criteria of the last check (PHYSICS.md §2.6).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Criteria {
    pub mean_dv_or: f64,
    pub quad_dv: f64,
    pub quad_dvr: f64,
}

impl Criteria {
    pub fn converged(&self) -> bool {
        self.mean_dv_or.abs() < 1.0 && self.quad_dv < 1.0 && self.quad_dvr < 1.0
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SolveReport {
    pub sweeps: u32,
    pub converged: bool,
    pub criteria: Criteria,
}

#[derive(Default, Clone, Copy)]
struct Sums {
    wr2: f64,
    wrr: f64,
    du2: f64,
    du2r2: f64,
    rdu: f64,
}

/// Ũ of every contact at the current body velocities.
#[cfg(test)]
fn local_velocities(contacts: &[SolverContact], bodies: &[BodyVel], out: &mut Vec<[f64; 2]>) {
    out.clear();
    out.extend(contacts.iter().map(|c| {
        let (bi, bj) = (bodies[c.i as usize], bodies[c.j as usize]);
        let (dvx, dvy) = (bi[0] - bj[0], bi[1] - bj[1]);
        [
            dvx * c.nx + dvy * c.ny + c.u_const_n,
            -dvx * c.ny + dvy * c.nx - c.ri * bi[2] - c.rj * bj[2] + c.u_const_t,
        ]
    }));
}

/// One sweep in contact order (the caller puts wall contacts first). Alternating forward and
/// backward sweeps (symmetric Gauss–Seidel) was tried on the flowing quick drum: it did not
/// reduce the sweeps per step (943 vs 932 at tol 1e-4), so the plain order stays.
fn sweep<const CHECK: bool>(
    contacts: &mut [SolverContact],
    bodies: &mut [BodyVel],
    relaxation: f64,
) -> Sums {
    let mut s = Sums::default();
    for c in contacts.iter_mut() {
        update::<CHECK>(c, bodies, relaxation, &mut s);
    }
    s
}

#[inline(always)]
fn update<const CHECK: bool>(
    c: &mut SolverContact,
    bodies: &mut [BodyVel],
    relaxation: f64,
    s: &mut Sums,
) {
    {
        let (i, j) = (c.i as usize, c.j as usize);
        let bi = bodies[i];
        let bj = bodies[j];
        let (dvx, dvy) = (bi[0] - bj[0], bi[1] - bj[1]);
        let w_tt = 3.0 * c.w_nn;
        // U_f: the contact's Ũ without its own impulse.
        let uf_n = dvx * c.nx + dvy * c.ny + c.u_const_n - c.w_nn * c.r_n;
        let uf_t =
            -dvx * c.ny + dvy * c.nx - c.ri * bi[2] - c.rj * bj[2] + c.u_const_t - w_tt * c.r_t;
        let (mut rn, mut rt) = (0.0, 0.0);
        if uf_n < 0.0 {
            rn = -uf_n * c.inv_w_nn;
            rt = -uf_t * c.inv_w_nn * (1.0 / 3.0);
            let bound = c.mu * rn;
            if rt.abs() > bound {
                rt = bound.copysign(-uf_t);
            }
        }
        if relaxation != 1.0 {
            rn = relaxation * rn + (1.0 - relaxation) * c.r_n;
            rt = relaxation * rt + (1.0 - relaxation) * c.r_t;
        }
        let (d_n, d_t) = (rn - c.r_n, rt - c.r_t);
        c.r_n = rn;
        c.r_t = rt;
        let px = d_n * c.nx - d_t * c.ny;
        let py = d_n * c.ny + d_t * c.nx;
        let bi = &mut bodies[i];
        bi[0] += c.mi * px;
        bi[1] += c.mi * py;
        bi[2] -= c.ai * d_t;
        let bj = &mut bodies[j];
        bj[0] -= c.mj * px;
        bj[1] -= c.mj * py;
        bj[2] -= c.aj * d_t;
        if CHECK {
            // ΔU = W_αα ΔR_α: how much this solve moved the contact's local velocity, as in
            // LMGC90's `Quad` check (the velocity just before the solve was U_f + W R_old).
            let (du_n, du_t) = (c.w_nn * d_n, w_tt * d_t);
            let (wr_n, wr_t) = (c.w_nn * rn, w_tt * rt);
            let du2 = du_n * du_n + du_t * du_t;
            s.wr2 += wr_n * wr_n + wr_t * wr_t;
            s.wrr += wr_n * rn + wr_t * rt;
            s.du2 += du2;
            s.du2r2 += du2 * (rn * rn + rt * rt);
            s.rdu += rn * du_n + rt * du_t;
        }
    }
}

fn criteria(s: &Sums, n: usize, tol: f64) -> Criteria {
    let n = n as f64;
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

/// Sweeps until the `Quad` criterion holds at a check or `max_checks` checks pass; `sweep(true)`
/// is a checking sweep and returns its sums.
fn iterate(
    n: usize,
    settings: &SolverSettings,
    mut sweep: impl FnMut(bool) -> Sums,
) -> SolveReport {
    let every = settings.check_every.max(1);
    let mut sweeps = 0u32;
    let mut last = Criteria::default();
    for _ in 0..settings.max_checks {
        for k in 1..=every {
            sweeps += 1;
            if k == every {
                last = criteria(&sweep(true), n, settings.tol);
            } else {
                sweep(false);
            }
        }
        if last.converged() {
            return SolveReport {
                sweeps,
                converged: true,
                criteria: last,
            };
        }
    }
    SolveReport {
        sweeps,
        converged: false,
        criteria: last,
    }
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
        let relaxation = settings.relaxation;
        let Workspace {
            blocks,
            bodies: packed,
            ..
        } = workspace;
        // SAFETY: AVX2 was detected just above, and `pack` checked every body index.
        let report = iterate(contacts.len(), settings, |check| unsafe {
            if check {
                avx2::sweep::<true>(blocks, packed, relaxation)
            } else {
                avx2::sweep::<false>(blocks, packed, relaxation)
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
    let relaxation = settings.relaxation;
    iterate(contacts.len(), settings, |check| {
        if check {
            sweep::<true>(contacts, bodies, relaxation)
        } else {
            sweep::<false>(contacts, bodies, relaxation)
        }
    })
}

/// The plain reference path: the same law written straight from PHYSICS.md §2.5 with explicit
/// Delassus blocks and no packed data, one sweep at a time. Tests compare it with [`solve`].
pub fn reference_sweep(contacts: &mut [SolverContact], bodies: &mut [BodyVel], relaxation: f64) {
    for c in contacts.iter_mut() {
        let (i, j) = (c.i as usize, c.j as usize);
        let n = [c.nx, c.ny];
        let t = [-c.ny, c.nx];
        let rel = [bodies[i][0] - bodies[j][0], bodies[i][1] - bodies[j][1]];
        let u_n = rel[0] * n[0] + rel[1] * n[1] + c.u_const_n;
        let u_t =
            rel[0] * t[0] + rel[1] * t[1] - c.ri * bodies[i][2] - c.rj * bodies[j][2] + c.u_const_t;
        let w = [c.w_nn, 3.0 * c.w_nn];
        let uf = [u_n - w[0] * c.r_n, u_t - w[1] * c.r_t];
        let mut r = [0.0, 0.0];
        if uf[0] < 0.0 {
            r[0] = -uf[0] / w[0];
            r[1] = -uf[1] / w[1];
            if r[1].abs() > c.mu * r[0] {
                r[1] = -c.mu * r[0] * uf[1].signum();
            }
        }
        let r = [
            relaxation * r[0] + (1.0 - relaxation) * c.r_n,
            relaxation * r[1] + (1.0 - relaxation) * c.r_t,
        ];
        let d = [r[0] - c.r_n, r[1] - c.r_t];
        c.r_n = r[0];
        c.r_t = r[1];
        let p = [d[0] * n[0] + d[1] * t[0], d[0] * n[1] + d[1] * t[1]];
        for (body, sign, inv_m, a) in [(i, 1.0, c.mi, c.ai), (j, -1.0, c.mj, c.aj)] {
            bodies[body][0] += sign * inv_m * p[0];
            bodies[body][1] += sign * inv_m * p[1];
            bodies[body][2] -= a * d[1];
        }
    }
}

/// Contacts per SIMD block: one 256-bit vector of f64.
const LANES: usize = 4;

/// Body velocity record as the blocked sweep stores it: aligned so a body is one aligned
/// 256-bit load and store.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(32))]
struct AlignedBody([f64; 4]);

/// Four contacts in structure-of-arrays form, one lane each. Lanes of one block never share a
/// movable body, so updating them together is exactly updating them one after the other.
/// Unused lanes point at a sink body of zero velocity and have all fields zero: their update
/// computes zero impulse and adds +0 to the sink, which leaves every bit unchanged.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
struct ContactBlock {
    i: [u32; LANES],
    j: [u32; LANES],
    nx: [f64; LANES],
    ny: [f64; LANES],
    ri: [f64; LANES],
    rj: [f64; LANES],
    mi: [f64; LANES],
    mj: [f64; LANES],
    ai: [f64; LANES],
    aj: [f64; LANES],
    w_nn: [f64; LANES],
    inv_w_nn: [f64; LANES],
    mu: [f64; LANES],
    u_const_n: [f64; LANES],
    u_const_t: [f64; LANES],
    r_n: [f64; LANES],
    r_t: [f64; LANES],
}

impl ContactBlock {
    fn empty(sink: u32) -> Self {
        Self {
            i: [sink; LANES],
            j: [sink; LANES],
            ..Default::default()
        }
    }

    fn set_lane(&mut self, k: usize, c: &SolverContact) {
        self.i[k] = c.i;
        self.j[k] = c.j;
        self.nx[k] = c.nx;
        self.ny[k] = c.ny;
        self.ri[k] = c.ri;
        self.rj[k] = c.rj;
        self.mi[k] = c.mi;
        self.mj[k] = c.mj;
        self.ai[k] = c.ai;
        self.aj[k] = c.aj;
        self.w_nn[k] = c.w_nn;
        self.inv_w_nn[k] = c.inv_w_nn;
        self.mu[k] = c.mu;
        self.u_const_n[k] = c.u_const_n;
        self.u_const_t[k] = c.u_const_t;
        self.r_n[k] = c.r_n;
        self.r_t[k] = c.r_t;
    }
}

/// Reused buffers of the blocked solver, so a step allocates nothing once sizes settle.
#[derive(Debug, Default, Clone)]
pub struct Workspace {
    blocks: Vec<ContactBlock>,
    lanes_used: Vec<u8>,
    bodies: Vec<AlignedBody>,
}

impl Workspace {
    /// Deals `contacts` into blocks in their given order: a contact that shares a movable body
    /// with the open block closes it. Bodies of zero inverse mass and inertia (the walls) are
    /// never written by an update (it adds ±0 to +0), so they may appear in many lanes.
    fn pack(&mut self, contacts: &[SolverContact], bodies: &[BodyVel]) {
        let sink = bodies.len() as u32;
        self.blocks.clear();
        self.lanes_used.clear();
        let mut open = ContactBlock::empty(sink);
        let mut used = 0usize;
        let mut movable = [u32::MAX; 2 * LANES];
        let mut n_movable = 0usize;
        for c in contacts {
            assert!(
                (c.i as usize) < bodies.len() && (c.j as usize) < bodies.len(),
                "contact bodies out of range"
            );
            let moves_i = c.mi != 0.0 || c.ai != 0.0;
            let moves_j = c.mj != 0.0 || c.aj != 0.0;
            let set = &movable[..n_movable];
            let clash = (moves_i && set.contains(&c.i)) || (moves_j && set.contains(&c.j));
            if used == LANES || clash {
                self.blocks.push(open);
                self.lanes_used.push(used as u8);
                open = ContactBlock::empty(sink);
                used = 0;
                n_movable = 0;
            }
            open.set_lane(used, c);
            used += 1;
            for (moves, b) in [(moves_i, c.i), (moves_j, c.j)] {
                if moves {
                    movable[n_movable] = b;
                    n_movable += 1;
                }
            }
        }
        if used > 0 {
            self.blocks.push(open);
            self.lanes_used.push(used as u8);
        }
        self.bodies.clear();
        self.bodies.extend(bodies.iter().map(|&b| AlignedBody(b)));
        self.bodies.push(AlignedBody::default());
    }

    fn unpack(&self, contacts: &mut [SolverContact], bodies: &mut [BodyVel]) {
        let mut k = 0;
        for (block, &used) in self.blocks.iter().zip(&self.lanes_used) {
            for lane in 0..used as usize {
                contacts[k].r_n = block.r_n[lane];
                contacts[k].r_t = block.r_t[lane];
                k += 1;
            }
        }
        for (b, a) in bodies.iter_mut().zip(&self.bodies) {
            *b = a.0;
        }
    }
}

/// The blocked sweep on AVX2: four contact updates at once, each lane computing exactly the
/// operations of [`update`] in the same order (no fused multiply-add), so the result is
/// bit-identical to the scalar sweep of the same contact order on any machine.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{AlignedBody, ContactBlock, Sums, LANES};
    use std::arch::x86_64::*;

    #[inline(always)]
    unsafe fn transpose(r: [__m256d; 4]) -> [__m256d; 4] {
        let t0 = _mm256_unpacklo_pd(r[0], r[1]);
        let t1 = _mm256_unpackhi_pd(r[0], r[1]);
        let t2 = _mm256_unpacklo_pd(r[2], r[3]);
        let t3 = _mm256_unpackhi_pd(r[2], r[3]);
        [
            _mm256_permute2f128_pd::<0x20>(t0, t2),
            _mm256_permute2f128_pd::<0x20>(t1, t3),
            _mm256_permute2f128_pd::<0x31>(t0, t2),
            _mm256_permute2f128_pd::<0x31>(t1, t3),
        ]
    }

    #[inline(always)]
    unsafe fn ld(a: &[f64; LANES]) -> __m256d {
        _mm256_load_pd(a.as_ptr())
    }

    /// # Safety
    /// The CPU must support AVX2, and every body index of `blocks` must be below
    /// `bodies.len()` ([`super::Workspace::pack`] checks it).
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn sweep<const CHECK: bool>(
        blocks: &mut [ContactBlock],
        bodies: &mut [AlignedBody],
        relaxation: f64,
    ) -> Sums {
        let base = bodies.as_mut_ptr() as *mut f64;
        let sign = _mm256_set1_pd(-0.0);
        let zero = _mm256_setzero_pd();
        let three = _mm256_set1_pd(3.0);
        let third = _mm256_set1_pd(1.0 / 3.0);
        let relax = _mm256_set1_pd(relaxation);
        let keep = _mm256_set1_pd(1.0 - relaxation);
        let mut s = Sums::default();
        for b in blocks.iter_mut() {
            let pi = b.i.map(|k| base.add(4 * k as usize));
            let pj = b.j.map(|k| base.add(4 * k as usize));
            let bi = transpose(pi.map(|p| _mm256_load_pd(p)));
            let bj = transpose(pj.map(|p| _mm256_load_pd(p)));
            let (nx, ny) = (ld(&b.nx), ld(&b.ny));
            let (r_n, r_t) = (ld(&b.r_n), ld(&b.r_t));
            let w_nn = ld(&b.w_nn);
            let inv_w_nn = ld(&b.inv_w_nn);
            let dvx = _mm256_sub_pd(bi[0], bj[0]);
            let dvy = _mm256_sub_pd(bi[1], bj[1]);
            let w_tt = _mm256_mul_pd(three, w_nn);
            let uf_n = _mm256_sub_pd(
                _mm256_add_pd(
                    _mm256_add_pd(_mm256_mul_pd(dvx, nx), _mm256_mul_pd(dvy, ny)),
                    ld(&b.u_const_n),
                ),
                _mm256_mul_pd(w_nn, r_n),
            );
            let mut uf_t = _mm256_add_pd(
                _mm256_mul_pd(_mm256_xor_pd(dvx, sign), ny),
                _mm256_mul_pd(dvy, nx),
            );
            uf_t = _mm256_sub_pd(uf_t, _mm256_mul_pd(ld(&b.ri), bi[2]));
            uf_t = _mm256_sub_pd(uf_t, _mm256_mul_pd(ld(&b.rj), bj[2]));
            uf_t = _mm256_add_pd(uf_t, ld(&b.u_const_t));
            uf_t = _mm256_sub_pd(uf_t, _mm256_mul_pd(w_tt, r_t));
            let closing = _mm256_cmp_pd::<_CMP_LT_OQ>(uf_n, zero);
            let neg_uf_t = _mm256_xor_pd(uf_t, sign);
            let mut rn = _mm256_and_pd(closing, _mm256_mul_pd(_mm256_xor_pd(uf_n, sign), inv_w_nn));
            let mut rt = _mm256_and_pd(
                closing,
                _mm256_mul_pd(_mm256_mul_pd(neg_uf_t, inv_w_nn), third),
            );
            let bound = _mm256_mul_pd(ld(&b.mu), rn);
            let slides = _mm256_cmp_pd::<_CMP_GT_OQ>(_mm256_andnot_pd(sign, rt), bound);
            let at_bound =
                _mm256_or_pd(_mm256_andnot_pd(sign, bound), _mm256_and_pd(sign, neg_uf_t));
            rt = _mm256_blendv_pd(rt, at_bound, slides);
            if relaxation != 1.0 {
                rn = _mm256_add_pd(_mm256_mul_pd(relax, rn), _mm256_mul_pd(keep, r_n));
                rt = _mm256_add_pd(_mm256_mul_pd(relax, rt), _mm256_mul_pd(keep, r_t));
            }
            let d_n = _mm256_sub_pd(rn, r_n);
            let d_t = _mm256_sub_pd(rt, r_t);
            _mm256_store_pd(b.r_n.as_mut_ptr(), rn);
            _mm256_store_pd(b.r_t.as_mut_ptr(), rt);
            let px = _mm256_sub_pd(_mm256_mul_pd(d_n, nx), _mm256_mul_pd(d_t, ny));
            let py = _mm256_add_pd(_mm256_mul_pd(d_n, ny), _mm256_mul_pd(d_t, nx));
            let (mi, mj) = (ld(&b.mi), ld(&b.mj));
            let new_i = transpose([
                _mm256_add_pd(bi[0], _mm256_mul_pd(mi, px)),
                _mm256_add_pd(bi[1], _mm256_mul_pd(mi, py)),
                _mm256_sub_pd(bi[2], _mm256_mul_pd(ld(&b.ai), d_t)),
                bi[3],
            ]);
            let new_j = transpose([
                _mm256_sub_pd(bj[0], _mm256_mul_pd(mj, px)),
                _mm256_sub_pd(bj[1], _mm256_mul_pd(mj, py)),
                _mm256_sub_pd(bj[2], _mm256_mul_pd(ld(&b.aj), d_t)),
                bj[3],
            ]);
            // Lanes share no movable body; the walls and the sink they may share come out
            // unchanged, so the store order does not matter.
            for k in 0..LANES {
                _mm256_store_pd(pi[k], new_i[k]);
            }
            for k in 0..LANES {
                _mm256_store_pd(pj[k], new_j[k]);
            }
            if CHECK {
                let du_n = _mm256_mul_pd(w_nn, d_n);
                let du_t = _mm256_mul_pd(w_tt, d_t);
                let wr_n = _mm256_mul_pd(w_nn, rn);
                let wr_t = _mm256_mul_pd(w_tt, rt);
                let du2 = _mm256_add_pd(_mm256_mul_pd(du_n, du_n), _mm256_mul_pd(du_t, du_t));
                let wr2 = _mm256_add_pd(_mm256_mul_pd(wr_n, wr_n), _mm256_mul_pd(wr_t, wr_t));
                let wrr = _mm256_add_pd(_mm256_mul_pd(wr_n, rn), _mm256_mul_pd(wr_t, rt));
                let r2 = _mm256_add_pd(_mm256_mul_pd(rn, rn), _mm256_mul_pd(rt, rt));
                let rdu = _mm256_add_pd(_mm256_mul_pd(rn, du_n), _mm256_mul_pd(rt, du_t));
                // Lane by lane, in contact order: the sums of the scalar sweep, bit for bit.
                let mut t = [[0.0; LANES]; 5];
                for (dst, v) in t
                    .iter_mut()
                    .zip([wr2, wrr, du2, _mm256_mul_pd(du2, r2), rdu])
                {
                    _mm256_storeu_pd(dst.as_mut_ptr(), v);
                }
                #[allow(clippy::needless_range_loop)] // five arrays in lockstep
                for k in 0..LANES {
                    s.wr2 += t[0][k];
                    s.wrr += t[1][k];
                    s.du2 += t[2][k];
                    s.du2r2 += t[3][k];
                    s.rdu += t[4][k];
                }
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pile() -> (Vec<SolverContact>, Vec<BodyVel>) {
        // A column of 20 disks on the wall body (slot 20), all falling at 0.1 m/s, with some
        // sideways motion and spin so friction is exercised.
        let n = 20;
        let m_inv = 1.0 / 0.02;
        let r = 1.5e-3;
        let mut bodies: Vec<BodyVel> = (0..n)
            .map(|k| {
                [
                    0.01 * (k as f64 % 3.0 - 1.0),
                    -0.1,
                    5.0 * (k % 2) as f64,
                    0.0,
                ]
            })
            .collect();
        bodies.push([0.0; 4]);
        let mut contacts = Vec::new();
        let a = r * 2.0 * m_inv / (r * r);
        contacts.push(SolverContact {
            i: 0,
            j: n as u32,
            nx: 0.0,
            ny: 1.0,
            ri: r,
            rj: 0.0,
            mi: m_inv,
            mj: 0.0,
            ai: a,
            aj: 0.0,
            w_nn: m_inv,
            inv_w_nn: 1.0 / m_inv,
            mu: 0.95,
            u_const_n: -0.046,
            u_const_t: 0.0,
            ..Default::default()
        });
        for k in 1..n as u32 {
            let nn = [0.1f64.sin(), 0.1f64.cos()];
            contacts.push(SolverContact {
                i: k,
                j: k - 1,
                nx: nn[0],
                ny: nn[1],
                ri: r,
                rj: r,
                mi: m_inv,
                mj: m_inv,
                ai: a,
                aj: a,
                w_nn: 2.0 * m_inv,
                inv_w_nn: 0.5 / m_inv,
                mu: 0.4,
                ..Default::default()
            });
        }
        (contacts, bodies)
    }

    #[test]
    fn optimised_sweep_matches_reference_to_round_off() {
        let (mut c1, mut b1) = pile();
        let (mut c2, mut b2) = (c1.clone(), b1.clone());
        for _ in 0..50 {
            sweep::<false>(&mut c1, &mut b1, 1.0);
            reference_sweep(&mut c2, &mut b2, 1.0);
        }
        for (a, b) in c1.iter().zip(&c2) {
            assert!(
                (a.r_n - b.r_n).abs() <= 1e-12 * b.r_n.abs().max(1e-9),
                "{a:?} {b:?}"
            );
            assert!(
                (a.r_t - b.r_t).abs() <= 1e-12 * b.r_n.abs().max(1e-9),
                "{a:?} {b:?}"
            );
        }
    }

    /// A random bed: `n` grains, contacts between random pairs (so consecutive ones often share
    /// a body), a third of them against the wall body, closing and opening, sticking and sliding.
    fn random_bed(n: usize, n_contacts: usize, seed: u64) -> (Vec<SolverContact>, Vec<BodyVel>) {
        let mut state = seed;
        let mut uniform = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let wall = n as u32;
        let mut bodies: Vec<BodyVel> = (0..n)
            .map(|_| {
                [
                    uniform() - 0.5,
                    uniform() - 0.5,
                    10.0 * (uniform() - 0.5),
                    0.0,
                ]
            })
            .collect();
        bodies.push([0.0; 4]);
        let (m_inv, r) = (50.0, 1.5e-3);
        let a = 2.0 * m_inv / r;
        let contacts = (0..n_contacts)
            .map(|_| {
                let i = (uniform() * n as f64) as u32;
                let against_wall = uniform() < 0.3;
                let j = if against_wall {
                    wall
                } else {
                    (i + 1 + (uniform() * (n - 1) as f64) as u32) % n as u32
                };
                let angle = std::f64::consts::TAU * uniform();
                let (mj, aj, rj) = if against_wall {
                    (0.0, 0.0, 0.0)
                } else {
                    (m_inv, a, r)
                };
                let w_nn = m_inv + mj;
                SolverContact {
                    i,
                    j,
                    nx: angle.cos(),
                    ny: angle.sin(),
                    ri: r,
                    rj,
                    mi: m_inv,
                    mj,
                    ai: a,
                    aj,
                    w_nn,
                    inv_w_nn: 1.0 / w_nn,
                    mu: 0.1 + 0.8 * uniform(),
                    u_const_n: 0.2 * (uniform() - 0.7),
                    u_const_t: 0.1 * (uniform() - 0.5),
                    r_n: 1e-3 * uniform(),
                    r_t: 1e-4 * (uniform() - 0.5),
                }
            })
            .collect();
        (contacts, bodies)
    }

    #[test]
    fn blocked_solve_is_bit_identical_to_scalar_solve() {
        for (seed, relaxation) in [(1, 1.0), (2, 1.0), (3, 0.7)] {
            let (mut c1, mut b1) = random_bed(300, 700, seed);
            let (mut c2, mut b2) = (c1.clone(), b1.clone());
            let settings = SolverSettings {
                tol: 1e-7,
                check_every: 3,
                max_checks: 40,
                relaxation,
            };
            let mut workspace = Workspace::default();
            let blocked = solve(&mut c1, &mut b1, &settings, &mut workspace);
            let scalar = solve_scalar(&mut c2, &mut b2, &settings);
            assert!(blocked.sweeps > 3, "{blocked:?}");
            assert_eq!(blocked.sweeps, scalar.sweeps);
            for (x, y) in [
                (blocked.criteria.mean_dv_or, scalar.criteria.mean_dv_or),
                (blocked.criteria.quad_dv, scalar.criteria.quad_dv),
                (blocked.criteria.quad_dvr, scalar.criteria.quad_dvr),
            ] {
                assert_eq!(x.to_bits(), y.to_bits());
            }
            for (k, (x, y)) in c1.iter().zip(&c2).enumerate() {
                assert_eq!(x.r_n.to_bits(), y.r_n.to_bits(), "contact {k}");
                assert_eq!(x.r_t.to_bits(), y.r_t.to_bits(), "contact {k}");
            }
            for (k, (x, y)) in b1.iter().zip(&b2).enumerate() {
                assert_eq!(x.map(f64::to_bits), y.map(f64::to_bits), "body {k}");
            }
        }
    }

    #[test]
    fn blocks_keep_contact_order_and_never_share_a_grain() {
        let (contacts, bodies) = random_bed(40, 200, 7);
        let mut workspace = Workspace::default();
        workspace.pack(&contacts, &bodies);
        let wall = 40;
        let mut k = 0;
        for (block, &used) in workspace.blocks.iter().zip(&workspace.lanes_used) {
            let mut seen = Vec::new();
            for lane in 0..used as usize {
                assert_eq!(
                    (block.i[lane], block.j[lane]),
                    (contacts[k].i, contacts[k].j)
                );
                for b in [block.i[lane], block.j[lane]] {
                    assert!(
                        b == wall || !seen.contains(&b),
                        "grain {b} twice in a block"
                    );
                    seen.push(b);
                }
                k += 1;
            }
            for lane in used as usize..LANES {
                assert_eq!((block.i[lane], block.j[lane]), (41, 41));
                assert_eq!(block.w_nn[lane], 0.0);
            }
        }
        assert_eq!(k, contacts.len());
        // Random pairs over 40 grains clash often: the test did exercise closing a block early.
        assert!(workspace.blocks.len() > contacts.len() / LANES);
    }

    #[test]
    fn converged_solution_satisfies_signorini_and_coulomb() {
        let (mut c, mut b) = pile();
        let settings = SolverSettings {
            tol: 1e-8,
            check_every: 5,
            max_checks: 2000,
            relaxation: 1.0,
        };
        let report = solve(&mut c, &mut b, &settings, &mut Workspace::default());
        assert!(report.converged, "{report:?}");
        let mut u = Vec::new();
        local_velocities(&c, &b, &mut u);
        for (k, ct) in c.iter().enumerate() {
            assert!(ct.r_n >= 0.0);
            assert!(ct.r_t.abs() <= ct.mu * ct.r_n * (1.0 + 1e-12));
            // Complementarity Ũ_n R_n = 0, Ũ_n >= 0 (to the solver tolerance).
            assert!(u[k][0] > -1e-6, "contact {k}: {:?}", u[k]);
            assert!((u[k][0] * ct.r_n).abs() < 1e-9);
        }
    }
}
