//! The blocked sweep on AVX2: four contact updates at once, one per lane of [`F64x4`], through
//! the same [`update`] as the scalar sweep, so the result is bit-identical to the scalar sweep
//! of the same contact order on any machine.

use super::blocks::{AlignedBody, ContactBlock, LANES};
use super::chebyshev::combine_value;
use super::criteria::{QuadDefinition, Sums};
use super::lanes::{F64x4, F64x4x2, Lane};
use super::update::{update, BodyLanes, ContactLanes};

/// One sweep of `blocks` (a task's), reading and writing the body records at `bodies`. Where
/// `pairs[k]` holds, blocks k and k + 1 move disjoint bodies and are updated together, their
/// instructions interleaved ([`F64x4x2`]): the same operations on the same values as one after
/// the other, so the same bits.
///
/// # Safety
/// The CPU must support AVX2; `bodies` must point to an array holding every body index of
/// `blocks` ([`super::Workspace::pack`] checks the indices), and no other thread may access the
/// records these blocks touch during the call (tasks of one phase touch disjoint records).
/// `pairs` is as long as `blocks`, its last entry false, and `pairs[k]` only where blocks k and
/// k + 1 share no movable body.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn sweep<const CHECK: bool>(
    blocks: &mut [ContactBlock],
    pairs: &[bool],
    bodies: *mut AlignedBody,
    relaxation: f64,
    quad: QuadDefinition,
) -> Sums {
    assert!(pairs.len() == blocks.len() && pairs.last() != Some(&true));
    let mut sums = Sums::default();
    let mut k = 0;
    while k < blocks.len() {
        if pairs[k] {
            let (a, b) = blocks[k..].split_at_mut(1);
            let (a, b) = (&mut a[0], &mut b[0]);
            unsafe { update_pair::<CHECK>(a, b, bodies, relaxation, quad, &mut sums) };
            k += 2;
        } else {
            let b = &mut blocks[k];
            unsafe { update_block::<CHECK>(b, bodies, relaxation, quad, &mut sums) };
            k += 1;
        }
    }
    sums
}

/// The body records of a block's lanes. Raw pointers: a wall or the sink may sit in several
/// lanes, so the lanes' bodies cannot all be borrowed `&mut` at once; the movable ones are
/// distinct (`pack`), so no lane's write changes what another lane read.
#[inline(always)]
fn records(indices: [u32; LANES], bodies: *mut AlignedBody) -> [*mut AlignedBody; LANES] {
    indices.map(|k| unsafe { bodies.add(k as usize) })
}

/// # Safety
/// As [`sweep`], for one block.
#[inline(always)]
unsafe fn update_block<const CHECK: bool>(
    b: &mut ContactBlock,
    bodies: *mut AlignedBody,
    relaxation: f64,
    quad: QuadDefinition,
    sums: &mut Sums,
) {
    let (pi, pj) = (records(b.i, bodies), records(b.j, bodies));
    let mut bi = unsafe { gather(pi) };
    let mut bj = unsafe { gather(pj) };
    let (r_n, r_t) =
        update::<F64x4, CHECK>(&contact_lanes(b), &mut bi, &mut bj, relaxation, quad, sums);
    r_n.store(&mut b.r_n);
    r_t.store(&mut b.r_t);
    // Walls and the sink, which lanes may share, come out unchanged: the store order does not
    // matter.
    unsafe { scatter(bi, pi) };
    unsafe { scatter(bj, pj) };
}

/// # Safety
/// As [`sweep`], for two blocks that share no movable body.
#[inline(always)]
unsafe fn update_pair<const CHECK: bool>(
    a: &mut ContactBlock,
    b: &mut ContactBlock,
    bodies: *mut AlignedBody,
    relaxation: f64,
    quad: QuadDefinition,
    sums: &mut Sums,
) {
    let (ai, aj) = (records(a.i, bodies), records(a.j, bodies));
    let (bi, bj) = (records(b.i, bodies), records(b.j, bodies));
    // Every load before any store: the blocks share at most a sink, which keeps its value.
    let mut vi = unsafe { pair(gather(ai), gather(bi)) };
    let mut vj = unsafe { pair(gather(aj), gather(bj)) };
    let (ca, cb) = (contact_lanes(a), contact_lanes(b));
    let c = ContactLanes {
        nx: F64x4x2(ca.nx, cb.nx),
        ny: F64x4x2(ca.ny, cb.ny),
        ri: F64x4x2(ca.ri, cb.ri),
        rj: F64x4x2(ca.rj, cb.rj),
        mi: F64x4x2(ca.mi, cb.mi),
        mj: F64x4x2(ca.mj, cb.mj),
        ai: F64x4x2(ca.ai, cb.ai),
        aj: F64x4x2(ca.aj, cb.aj),
        w_nn: F64x4x2(ca.w_nn, cb.w_nn),
        inv_w_nn: F64x4x2(ca.inv_w_nn, cb.inv_w_nn),
        mu: F64x4x2(ca.mu, cb.mu),
        u_const_n: F64x4x2(ca.u_const_n, cb.u_const_n),
        u_const_t: F64x4x2(ca.u_const_t, cb.u_const_t),
        r_n: F64x4x2(ca.r_n, cb.r_n),
        r_t: F64x4x2(ca.r_t, cb.r_t),
    };
    let (r_n, r_t) = update::<F64x4x2, CHECK>(&c, &mut vi, &mut vj, relaxation, quad, sums);
    r_n.0.store(&mut a.r_n);
    r_t.0.store(&mut a.r_t);
    r_n.1.store(&mut b.r_n);
    r_t.1.store(&mut b.r_t);
    let [vi_a, vi_b] = split(vi);
    let [vj_a, vj_b] = split(vj);
    unsafe {
        scatter(vi_a, ai);
        scatter(vj_a, aj);
        scatter(vi_b, bi);
        scatter(vj_b, bj);
    }
}

#[inline(always)]
fn pair(a: BodyLanes<F64x4>, b: BodyLanes<F64x4>) -> BodyLanes<F64x4x2> {
    BodyLanes {
        vx: F64x4x2(a.vx, b.vx),
        vy: F64x4x2(a.vy, b.vy),
        omega: F64x4x2(a.omega, b.omega),
        pad: F64x4x2(a.pad, b.pad),
    }
}

#[inline(always)]
fn split(v: BodyLanes<F64x4x2>) -> [BodyLanes<F64x4>; 2] {
    [
        BodyLanes {
            vx: v.vx.0,
            vy: v.vy.0,
            omega: v.omega.0,
            pad: v.pad.0,
        },
        BodyLanes {
            vx: v.vx.1,
            vy: v.vy.1,
            omega: v.omega.1,
            pad: v.pad.1,
        },
    ]
}

/// The Chebyshev combination of the packed blocks and bodies with the previous iterate, which
/// it then replaces with the new one: x ← ω (x − prev) + prev, prev ← x, element by element as
/// `chebyshev::ScalarIterates::pass` does.
///
/// # Safety
/// The CPU must support AVX2.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn combine(
    blocks: &mut [ContactBlock],
    bodies: &mut [AlignedBody],
    prev_rn: &mut [AlignedBody],
    prev_rt: &mut [AlignedBody],
    prev_v: &mut [AlignedBody],
    omega: f64,
) {
    let omega = F64x4::splat(omega);
    for (v, p) in bodies.iter_mut().zip(prev_v.iter_mut()) {
        let new = combine_value(F64x4::load(&v.0), F64x4::load(&p.0), omega);
        new.store(&mut v.0);
        new.store(&mut p.0);
    }
    for ((b, pn), pt) in blocks
        .iter_mut()
        .zip(prev_rn.iter_mut())
        .zip(prev_rt.iter_mut())
    {
        let r_n = combine_value(F64x4::load(&b.r_n), F64x4::load(&pn.0), omega);
        let r_t = combine_value(F64x4::load(&b.r_t), F64x4::load(&pt.0), omega);
        r_n.store(&mut b.r_n);
        r_n.store(&mut pn.0);
        r_t.store(&mut b.r_t);
        r_t.store(&mut pt.0);
    }
}

/// Four body records → the (vx, vy, ω, pad) lanes of four contacts.
///
/// # Safety
/// The records must be valid for reads.
#[inline(always)]
unsafe fn gather(records: [*mut AlignedBody; LANES]) -> BodyLanes<F64x4> {
    // Spelled out rather than `records.map(..)`: `array::map` is compiled without AVX2, and the
    // loads must inline into the sweep.
    let [r0, r1, r2, r3] = records;
    let [vx, vy, omega, pad] = F64x4::transpose([
        F64x4::load(unsafe { &(*r0).0 }),
        F64x4::load(unsafe { &(*r1).0 }),
        F64x4::load(unsafe { &(*r2).0 }),
        F64x4::load(unsafe { &(*r3).0 }),
    ]);
    BodyLanes { vx, vy, omega, pad }
}

/// The lanes of four contacts' bodies → the four body records.
///
/// # Safety
/// The records must be valid for writes, and not borrowed.
#[inline(always)]
unsafe fn scatter(b: BodyLanes<F64x4>, records: [*mut AlignedBody; LANES]) {
    let rows = F64x4::transpose([b.vx, b.vy, b.omega, b.pad]);
    for k in 0..LANES {
        unsafe { rows[k].store(&mut (*records[k]).0) };
    }
}

#[inline(always)]
fn contact_lanes(b: &ContactBlock) -> ContactLanes<F64x4> {
    ContactLanes {
        nx: F64x4::load(&b.nx),
        ny: F64x4::load(&b.ny),
        ri: F64x4::load(&b.ri),
        rj: F64x4::load(&b.rj),
        mi: F64x4::load(&b.mi),
        mj: F64x4::load(&b.mj),
        ai: F64x4::load(&b.ai),
        aj: F64x4::load(&b.aj),
        w_nn: F64x4::load(&b.w_nn),
        inv_w_nn: F64x4::load(&b.inv_w_nn),
        mu: F64x4::load(&b.mu),
        u_const_n: F64x4::load(&b.u_const_n),
        u_const_t: F64x4::load(&b.u_const_t),
        r_n: F64x4::load(&b.r_n),
        r_t: F64x4::load(&b.r_t),
    }
}
