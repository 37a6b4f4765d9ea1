use super::blocks::LANES;
use super::scalar::sweep;
use super::*;

/// Ũ of every contact at the current body velocities.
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

/// The lane-generic scalar sweep against the update spelled out from docs/physics.md: they call
/// the same law and do the same arithmetic, so they agree bit for bit.
#[test]
fn scalar_sweep_is_bit_identical_to_reference_sweep() {
    let beds = [pile(), random_bed(300, 700, 4), random_bed(40, 200, 5)];
    for ((contacts, bodies), relaxation) in beds.into_iter().zip([1.0, 1.0, 0.7]) {
        let (mut c1, mut b1) = (contacts.clone(), bodies.clone());
        let (mut c2, mut b2) = (contacts, bodies);
        for k in 0..50 {
            if k % 2 == 0 {
                sweep::<false>(&mut c1, &mut b1, relaxation, QuadDefinition::AfterSolve);
            } else {
                sweep::<true>(&mut c1, &mut b1, relaxation, QuadDefinition::Lmgc90);
            }
            reference_sweep(&mut c2, &mut b2, relaxation);
        }
        assert_bit_identical(&c1, &b1, &c2, &b2);
    }
}

fn assert_bit_identical(
    c1: &[SolverContact],
    b1: &[BodyVel],
    c2: &[SolverContact],
    b2: &[BodyVel],
) {
    for (k, (x, y)) in c1.iter().zip(c2).enumerate() {
        assert_eq!(x.r_n.to_bits(), y.r_n.to_bits(), "contact {k}");
        assert_eq!(x.r_t.to_bits(), y.r_t.to_bits(), "contact {k}");
    }
    for (k, (x, y)) in b1.iter().zip(b2).enumerate() {
        assert_eq!(x.map(f64::to_bits), y.map(f64::to_bits), "body {k}");
    }
}

/// A random bed: `n` grains, contacts between random pairs (so consecutive ones often share
/// a body), a third of them against the wall body, closing and opening, sticking and sliding.
fn random_bed(n: usize, n_contacts: usize, seed: u64) -> (Vec<SolverContact>, Vec<BodyVel>) {
    random_bed_with_reach(n, n_contacts, seed, n as u32 - 1)
}

/// [`random_bed`] with each grain's partner among the next `reach` slots (wrapping around).
fn random_bed_with_reach(
    n: usize,
    n_contacts: usize,
    seed: u64,
    reach: u32,
) -> (Vec<SolverContact>, Vec<BodyVel>) {
    let mut uniform = crate::test_rng::uniform(seed);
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
                (i + 1 + (uniform() * reach as f64) as u32) % n as u32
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
    let cases = [
        (1, 1.0, QuadDefinition::AfterSolve),
        (2, 1.0, QuadDefinition::Lmgc90),
        (3, 0.7, QuadDefinition::AfterSolve),
    ];
    for (seed, relaxation, quad) in cases {
        let (mut c1, mut b1) = random_bed(300, 700, seed);
        let (mut c2, mut b2) = (c1.clone(), b1.clone());
        let settings = SolverSettings {
            tol: 1e-7,
            check_every: 3,
            max_checks: 40,
            relaxation,
            quad,
            chebyshev: None,
        };
        let mut workspace = Workspace::default();
        let single = Schedule::single(c1.len());
        let blocked = solve(&mut c1, &mut b1, &single, &settings, &mut workspace, None);
        let scalar = solve_scalar(&mut c2, &mut b2, &single, &settings);
        assert!(blocked.sweeps > 3, "{blocked:?}");
        assert_eq!(blocked.sweeps, scalar.sweeps);
        for (x, y) in [
            (blocked.criteria.mean_dv_or, scalar.criteria.mean_dv_or),
            (blocked.criteria.quad_dv, scalar.criteria.quad_dv),
            (blocked.criteria.quad_dvr, scalar.criteria.quad_dvr),
        ] {
            assert_eq!(x.to_bits(), y.to_bits());
        }
        assert_bit_identical(&c1, &b1, &c2, &b2);
    }
}

#[test]
fn blocks_keep_contact_order_and_never_share_a_grain() {
    let (contacts, bodies) = random_bed(40, 200, 7);
    let mut workspace = Workspace::default();
    workspace.pack(&contacts, &bodies, &Schedule::single(contacts.len()), None);
    let wall = 40;
    let mut k = 0;
    for (block, &used) in workspace.blocks.iter().zip(&workspace.lanes_used) {
        let mut seen = Vec::new();
        for lane in 0..used as usize {
            // Walls are read from the task's sink, slot 41.
            let j = if contacts[k].j == wall {
                41
            } else {
                contacts[k].j
            };
            assert_eq!((block.i[lane], block.j[lane]), (contacts[k].i, j));
            for b in [block.i[lane], block.j[lane]] {
                assert!(b == 41 || !seen.contains(&b), "grain {b} twice in a block");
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

/// Blocks paired for the interleaved update are of one task and move disjoint grains; the
/// scheduled bed has both paired and lone blocks, so the bit-identity tests above and below go
/// through both paths of the sweep.
#[test]
fn paired_blocks_are_of_one_task_and_share_no_grain() {
    let (contacts, bodies, schedule) = scheduled_bed(3);
    let mut workspace = Workspace::default();
    workspace.pack(&contacts, &bodies, &schedule, None);
    let (blocks, pairs) = (&workspace.blocks, &workspace.pairs);
    assert_eq!(pairs.len(), blocks.len());
    let moved = |k: usize| -> Vec<u32> {
        let b = &blocks[k];
        b.i.iter()
            .chain(&b.j)
            .copied()
            .filter(|&g| (g as usize) < bodies.len())
            .collect()
    };
    let task_of = |k: usize| workspace.task_blocks.partition_point(|&start| start <= k);
    for k in (0..blocks.len()).filter(|&k| pairs[k]) {
        assert_eq!(task_of(k), task_of(k + 1), "block {k} paired across tasks");
        let next = moved(k + 1);
        assert!(moved(k).iter().all(|g| !next.contains(g)), "block {k}");
    }
    let paired = pairs.iter().filter(|&&p| p).count();
    let clashing = (0..blocks.len() - 1)
        .filter(|&k| !pairs[k] && task_of(k) == task_of(k + 1))
        .count();
    assert!(
        paired > 0 && clashing > 0,
        "{paired}, {clashing} of {}",
        blocks.len()
    );
}

/// The `Quad` sums of one checking sweep by hand (docs/physics.md §2.6), both definitions: grain
/// 0 on the wall, warm-started at r_n = 0.1 and solved to 0.5 (W_nn = 2, ΔU_n = 0.8); grain 1
/// touching the wall but separating, so it carries no impulse and LMGC90 leaves it out of N.
#[test]
fn quad_criteria_match_a_hand_computation() {
    let wall_contact = |i: u32, u_const_n: f64, r_n: f64| SolverContact {
        i,
        j: 2,
        ny: 1.0,
        mi: 2.0,
        w_nn: 2.0,
        inv_w_nn: 0.5,
        mu: 0.5,
        u_const_n,
        r_n,
        ..Default::default()
    };
    let run = |quad| {
        let mut c = vec![wall_contact(0, -1.0, 0.1), wall_contact(1, 1.0, 0.0)];
        // Body 0 already carries the warm-start impulse: v = W r_old n.
        let mut b: Vec<BodyVel> = vec![[0.0, 0.2, 0.0, 0.0], [0.0; 4], [0.0; 4]];
        let settings = SolverSettings {
            tol: 1.0,
            check_every: 1,
            max_checks: 1,
            relaxation: 1.0,
            quad,
            chebyshev: None,
        };
        let report = solve_scalar(&mut c, &mut b, &Schedule::single(2), &settings);
        assert_eq!((c[0].r_n, c[1].r_n), (0.5, 0.0));
        report.criteria
    };
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12 * b.abs().max(1.0);
    // r after the solve, N = 2: QuadWR = √(1/2), MeanWRR = 0.5/2.
    let after = run(QuadDefinition::AfterSolve);
    assert!(close(after.quad_dv, 0.8), "{after:?}");
    assert!(
        close(after.quad_dvr, (0.16f64 / 2.0).sqrt() / 0.25),
        "{after:?}"
    );
    assert!(close(after.mean_dv_or, 0.8), "{after:?}");
    // LMGC90: r̄ = 0.3, WRWR = (1 + 0.04)/2, WRR = (0.5 + 0.02)/2, N = 1.
    let lmgc = run(QuadDefinition::Lmgc90);
    assert!(close(lmgc.quad_dv, 0.8 / 0.52f64.sqrt()), "{lmgc:?}");
    assert!(close(lmgc.quad_dvr, 0.24 / 0.26), "{lmgc:?}");
    assert!(close(lmgc.mean_dv_or, 0.24 / 0.26), "{lmgc:?}");
}

#[test]
fn converged_solution_satisfies_signorini_and_coulomb() {
    for quad in [QuadDefinition::AfterSolve, QuadDefinition::Lmgc90] {
        converged_solution_satisfies_signorini_and_coulomb_with(quad);
    }
}

fn converged_solution_satisfies_signorini_and_coulomb_with(quad: QuadDefinition) {
    let (report, c, b) = solve_pile(quad, None);
    assert!(report.converged, "{report:?}");
    assert_signorini_coulomb(&c, &b);
}

/// The pile solved to 1e-8.
fn solve_pile(
    quad: QuadDefinition,
    chebyshev: Option<f64>,
) -> (SolveReport, Vec<SolverContact>, Vec<BodyVel>) {
    let (mut c, mut b) = pile();
    let settings = SolverSettings {
        tol: 1e-8,
        check_every: 5,
        max_checks: 2000,
        relaxation: 1.0,
        quad,
        chebyshev,
    };
    let single = Schedule::single(c.len());
    let report = solve(
        &mut c,
        &mut b,
        &single,
        &settings,
        &mut Workspace::default(),
        None,
    );
    (report, c, b)
}

/// Signorini and Coulomb hold at every contact, to the solver tolerance.
fn assert_signorini_coulomb(c: &[SolverContact], b: &[BodyVel]) {
    let mut u = Vec::new();
    local_velocities(c, b, &mut u);
    for (k, ct) in c.iter().enumerate() {
        assert!(ct.r_n >= 0.0);
        assert!(ct.r_t.abs() <= ct.mu * ct.r_n * (1.0 + 1e-12));
        // Complementarity Ũ_n R_n = 0, Ũ_n >= 0 (to the solver tolerance).
        assert!(u[k][0] > -1e-6, "contact {k}: {:?}", u[k]);
        assert!((u[k][0] * ct.r_n).abs() < 1e-9);
    }
}

/// A bed of 300 grains whose contacts reach 4 slots ahead, sorted as the world sorts them into 4
/// domains of 75 slots: the domains' tasks, the even boundaries (0|1, 2|3), the odd one (1|2),
/// and a last task for the contacts that wrap from slot 299 to slots 0–3.
fn scheduled_bed(seed: u64) -> (Vec<SolverContact>, Vec<BodyVel>, Schedule) {
    let n = 300;
    let (contacts, bodies) = random_bed_with_reach(n, 900, seed, 4);
    let domain = |b: u32| b as usize * 4 / n;
    let task = |c: &SolverContact| {
        if c.j as usize == n {
            return domain(c.i);
        }
        let (a, b) = (domain(c.i).min(domain(c.j)), domain(c.i).max(domain(c.j)));
        match b - a {
            0 => a,
            1 if a % 2 == 0 => 4 + a / 2,
            1 => 6,
            _ => 7,
        }
    };
    let mut counts = [0usize; 8];
    for c in &contacts {
        counts[task(c)] += 1;
    }
    let mut sorted = contacts.clone();
    sorted.sort_by_key(task);
    assert!(
        counts.iter().all(|&k| k > 0),
        "every task is exercised: {counts:?}"
    );
    let schedule =
        Schedule::from_phases([&counts[..4], &counts[4..6], &counts[6..7], &counts[7..]]);
    (sorted, bodies, schedule)
}

fn pools(threads: &[usize]) -> Vec<rayon::ThreadPool> {
    threads
        .iter()
        .map(|&t| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
        })
        .collect()
}

/// A schedule of tasks gives the same bits on the scalar path, the blocked path on one thread,
/// and the blocked path on 2, 3 and 5 threads (5 on this machine's 2 cores: threads are
/// descheduled mid-sweep and the others take over their tasks, several sweeps ahead); and it is
/// in effect (another order, other bits).
#[test]
fn scheduled_solve_is_bit_identical_on_any_thread_count() {
    let pools = pools(&[2, 3, 5]);
    for (seed, check_every, quad) in [
        (1, 1, QuadDefinition::AfterSolve),
        (2, 3, QuadDefinition::Lmgc90),
    ] {
        let (contacts, bodies, schedule) = scheduled_bed(seed);
        assert!(contacts.len() >= PARALLEL_MIN_CONTACTS);
        let settings = SolverSettings {
            tol: 1e-7,
            check_every,
            max_checks: 60,
            relaxation: 1.0,
            quad,
            chebyshev: None,
        };
        let (mut c0, mut b0) = (contacts.clone(), bodies.clone());
        let scalar = solve_scalar(&mut c0, &mut b0, &schedule, &settings);
        assert!(scalar.sweeps > 3, "{scalar:?}");
        let runs = [None, Some(&pools[0]), Some(&pools[1])]
            .into_iter()
            .chain(std::iter::repeat_n(Some(&pools[2]), 10));
        for pool in runs {
            let (mut c, mut b) = (contacts.clone(), bodies.clone());
            let mut workspace = Workspace::default();
            let report = solve(&mut c, &mut b, &schedule, &settings, &mut workspace, pool);
            assert_eq!(report.sweeps, scalar.sweeps, "{pool:?}");
            assert_eq!(report.converged, scalar.converged);
            for (x, y) in [
                (report.criteria.mean_dv_or, scalar.criteria.mean_dv_or),
                (report.criteria.quad_dv, scalar.criteria.quad_dv),
                (report.criteria.quad_dvr, scalar.criteria.quad_dvr),
            ] {
                assert_eq!(x.to_bits(), y.to_bits(), "{pool:?}");
            }
            assert_bit_identical(&c, &b, &c0, &b0);
        }
        // The bed in its generated order, swept as one task.
        let (mut c1, mut b1) = random_bed_with_reach(300, 900, seed, 4);
        let one_task = Schedule::single(c1.len());
        solve_scalar(&mut c1, &mut b1, &one_task, &settings);
        assert!(b1.iter().zip(&b0).any(|(x, y)| x != y));
    }
}

#[test]
#[should_panic(expected = "is moved by tasks 0 and 1 of phase 0")]
fn a_schedule_whose_tasks_share_a_grain_is_refused() {
    let (mut contacts, mut bodies) = random_bed_with_reach(40, 20, 3, 2);
    contacts.retain(|c| c.j != 40);
    contacts[1].i = contacts[0].i;
    let sizes = [1, contacts.len() - 1];
    let schedule = Schedule::from_phases([&sizes[..]]);
    let settings = SolverSettings {
        tol: 1e-7,
        check_every: 1,
        max_checks: 1,
        relaxation: 1.0,
        quad: QuadDefinition::AfterSolve,
        chebyshev: None,
    };
    solve(
        &mut contacts,
        &mut bodies,
        &schedule,
        &settings,
        &mut Workspace::default(),
        None,
    );
}

/// The accelerated sweeps give the same bits on the scalar path and on the blocked path on one
/// thread or several (each task passes over its part of the iterate before its next sweep;
/// 5 threads on 2 cores, repeated, as above).
#[test]
fn chebyshev_blocked_solve_is_bit_identical_to_chebyshev_scalar_solve() {
    let pools = pools(&[2, 5]);
    for (seed, check_every, rho) in [(1, 3, 0.95), (2, 10, 0.99)] {
        let (contacts, bodies, schedule) = scheduled_bed(seed);
        let settings = SolverSettings {
            tol: 1e-7,
            check_every,
            max_checks: 60,
            relaxation: 1.0,
            quad: QuadDefinition::AfterSolve,
            chebyshev: Some(rho),
        };
        let (mut c0, mut b0) = (contacts.clone(), bodies.clone());
        let scalar = solve_scalar(&mut c0, &mut b0, &schedule, &settings);
        assert!(scalar.sweeps > 2 * check_every, "{scalar:?}");
        let runs = [None, Some(&pools[0])]
            .into_iter()
            .chain(std::iter::repeat_n(Some(&pools[1]), 10));
        for pool in runs {
            let (mut c, mut b) = (contacts.clone(), bodies.clone());
            let report = solve(
                &mut c,
                &mut b,
                &schedule,
                &settings,
                &mut Workspace::default(),
                pool,
            );
            assert_eq!(report.sweeps, scalar.sweeps);
            assert_eq!(
                report.criteria.quad_dv.to_bits(),
                scalar.criteria.quad_dv.to_bits()
            );
            assert_bit_identical(&c, &b, &c0, &b0);
        }
    }
}

/// Accelerated, the pile converges to a solution of the same law in fewer sweeps than plain
/// NLGS.
#[test]
fn chebyshev_converges_to_signorini_and_coulomb_in_fewer_sweeps() {
    let (plain, _, _) = solve_pile(QuadDefinition::AfterSolve, None);
    let (fast, c, b) = solve_pile(QuadDefinition::AfterSolve, Some(0.95));
    assert!(plain.converged && fast.converged, "{plain:?} {fast:?}");
    assert!(
        fast.sweeps < plain.sweeps,
        "{} vs {} sweeps",
        fast.sweeps,
        plain.sweeps
    );
    assert_signorini_coulomb(&c, &b);
}
