//! Nonlinear Gauss–Seidel over Signorini–Coulomb contacts with Newton restitution (PHYSICS.md
//! §2.4–2.6), the RST_CLB local law of LMGC90.
//!
//! Why it looks like this: the sweep is the whole cost of an NSCD step (hundreds of sweeps per
//! step in a dense pile), so a contact is one 128-byte record holding everything its update
//! reads (frame, lever arms, inverse masses, Delassus diagonal, constant velocity terms,
//! impulse), bodies are 32-byte velocity records, and the update is branch-light scalar code.
//! The walls are one extra body of zero inverse mass (the last slot), so wall contacts need no
//! special case: writes to it add exactly zero. The global Delassus matrix is never assembled:
//! body velocities are kept current and each contact reads and writes them.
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

/// Runs NLGS sweeps until the `Quad` criterion holds at a check or `max_checks` checks pass.
pub fn solve(
    contacts: &mut [SolverContact],
    bodies: &mut [BodyVel],
    settings: &SolverSettings,
) -> SolveReport {
    if contacts.is_empty() {
        return SolveReport {
            sweeps: 0,
            converged: true,
            criteria: Criteria::default(),
        };
    }
    let every = settings.check_every.max(1);
    let mut sweeps = 0u32;
    let mut last = Criteria::default();
    for _ in 0..settings.max_checks {
        for k in 1..=every {
            sweeps += 1;
            if k == every {
                let sums = sweep::<true>(contacts, bodies, settings.relaxation);
                last = criteria(&sums, contacts.len(), settings.tol);
            } else {
                sweep::<false>(contacts, bodies, settings.relaxation);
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

    #[test]
    fn converged_solution_satisfies_signorini_and_coulomb() {
        let (mut c, mut b) = pile();
        let settings = SolverSettings {
            tol: 1e-8,
            check_every: 5,
            max_checks: 2000,
            relaxation: 1.0,
        };
        let report = solve(&mut c, &mut b, &settings);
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
