//! Exact disk–cell overlap areas of the analysis (docs/physics.md §4; the reference is
//! `_overlap_columns` of python/drumrheo/fields/reference.py).
//!
//! A disk of radius r centred in its own square cell of side c (r < c) reaches at most the eight
//! neighbours. With h the distance from the centre to an edge of its cell and u = clip(h/r, 0, 1),
//! the area beyond that edge is the segment r² g(u), g(u) = acos u − u √(1 − u²) (0 for u = 1),
//! and the area beyond two perpendicular edges (a corner) is
//! K = r² [½(g_a + g_b) + u_a u_b − π/4] where u_a² + u_b² < 1, else 0. Only these eight
//! primitives (four segments l, r, d, u; four corners ld, lu, rd, ru) are summed per cell;
//! `overlap_areas` (and sums.py `spread_overlaps`) turn them into the nine areas.
//!
//! Two implementations, bit-identical (a test compares them): `overlap_primitives`, one disk with
//! the formulas as written (the reference, as in reference.py), and `overlap_chunk`, the kernel's,
//! over a chunk of disks. The chunk version uses that a disk reaches the *far* edge of its cell in
//! x or z only when it is wider than half the cell and its centre is near the middle (a few %
//! of grains at c = 1 d): it evaluates g for the two near edges in a loop without branches, which
//! the compiler vectorizes (AVX2 when the CPU has it, SSE2 otherwise: the same IEEE operations,
//! so the same bits), and gives the few disks that reach a far edge to the reference. Branches in
//! the one-disk form (which edges, which acos reduction, which corners) are taken at random by
//! grains and were mispredicted about twice a row; this is what cost most of the overlap.

use crate::simd::avx2_or_baseline;
use std::f64::consts::FRAC_PI_4;

/// acos u for 0 ≤ u < 1: the FreeBSD msun / fdlibm algorithm (e_acos.c, © 1993 Sun
/// Microsystems, freely redistributable; as in the `libm` crate), error < 1 ulp, with both of its
/// argument reductions evaluated and one selected, so that it has no branch and vectorizes.
/// Written out here because the libm call was the largest single cost of the overlap. It may
/// differ from the platform's acos (used by polars) in the last bit, well inside the kernels'
/// agreement tolerance. Returns NaN for u = 1 (callers select g(1) = 0 instead).
#[inline(always)]
fn acos_01(u: f64) -> f64 {
    // the constants by their bit patterns, as e_acos.c gives them (its decimals carry more
    // digits than an f64 holds)
    const PIO2_HI: f64 = std::f64::consts::FRAC_PI_2; // 0x3ff921fb_54442d18
    const PIO2_LO: f64 = f64::from_bits(0x3c91_a626_3314_5c07);
    const PS: [f64; 6] = [
        f64::from_bits(0x3fc5_5555_5555_5555),
        f64::from_bits(0xbfd4_d612_03eb_6f7d),
        f64::from_bits(0x3fc9_c155_0e88_4455),
        f64::from_bits(0xbfa4_8228_b568_8f3b),
        f64::from_bits(0x3f49_efe0_7501_b288),
        f64::from_bits(0x3f02_3de1_0dfd_f709),
    ];
    const QS: [f64; 4] = [
        f64::from_bits(0xc003_3a27_1c8a_2d4b),
        f64::from_bits(0x4000_2ae5_9c59_8ac8),
        f64::from_bits(0xbfe6_066c_1b8d_0159),
        f64::from_bits(0x3fb3_b8c5_b12e_9282),
    ];
    let small = u < 0.5;
    // u < 0.5: acos u = π/2 − (u + u r(u²)); else acos u = 2 asin √z, z = (1 − u)/2
    let t = if small { u * u } else { (1.0 - u) * 0.5 };
    let p = t * (PS[0] + t * (PS[1] + t * (PS[2] + t * (PS[3] + t * (PS[4] + t * PS[5])))));
    let q = 1.0 + t * (QS[0] + t * (QS[1] + t * (QS[2] + t * QS[3])));
    let r = p / q;
    let a_small = PIO2_HI - (u - (PIO2_LO - u * r));
    // √z split into a high part (low word cleared) and a correction, as e_acos.c does
    let s = t.sqrt();
    let df = f64::from_bits(s.to_bits() & 0xffff_ffff_0000_0000);
    let c = (t - df * df) / (s + df);
    let a_large = 2.0 * (df + (r * s + c));
    if small {
        a_small
    } else {
        a_large
    }
}

/// g(u) = acos u − u √(1 − u²) for u = clip(h/r, 0, 1) (`uu` = u²): the segment beyond an edge
/// at distance h is r² g(u). g(1) = 0 exactly (also for NaN u, as `u < 1` is then false).
#[inline(always)]
fn seg_g(u: f64, uu: f64) -> f64 {
    let g = acos_01(u) - u * (1.0 - uu).sqrt();
    if u < 1.0 {
        g
    } else {
        0.0
    }
}

/// The corner primitive from the two edges' u, u² and g (r2 = r²).
#[inline(always)]
fn corner(r2: f64, ua: f64, uua: f64, ga: f64, ub: f64, uub: f64, gb: f64) -> f64 {
    let k = r2 * (0.5 * (ga + gb) + (ua * ub - FRAC_PI_4));
    if uua + uub < 1.0 {
        k
    } else {
        0.0
    }
}

/// Distances from (x, z) to the edges l, r, d, u of cell (ixf, izf) of side `cell`, in the order
/// and with the operations of reference.py.
#[inline(always)]
fn edge_distances(x: f64, z: f64, ixf: f64, izf: f64, cell: f64) -> [f64; 4] {
    [
        x - (ixf - 0.5) * cell,
        (ixf + 0.5) * cell - x,
        z - (izf - 0.5) * cell,
        (izf + 0.5) * cell - z,
    ]
}

/// The eight overlap primitives (segments l, r, d, u; corners ld, lu, rd, ru), in units of the
/// cell coordinates squared, of a disk of radius `r` centred at (x, z) in the cell whose float
/// indices are (ixf, izf) on a grid of side `cell`. Same operations, same order as reference.py.
pub fn overlap_primitives(x: f64, z: f64, r: f64, ixf: f64, izf: f64, cell: f64) -> [f64; 8] {
    primitives(x, z, r, ixf, izf, cell)
}

#[inline(always)]
fn primitives(x: f64, z: f64, r: f64, ixf: f64, izf: f64, cell: f64) -> [f64; 8] {
    let h = edge_distances(x, z, ixf, izf, cell);
    let r2 = r * r;
    let mut u = [0.0; 4];
    let mut uu = [0.0; 4];
    let mut g = [0.0; 4];
    for s in 0..4 {
        u[s] = (h[s] / r).clamp(0.0, 1.0);
        uu[s] = u[s] * u[s];
        g[s] = seg_g(u[s], uu[s]);
    }
    let k = |a: usize, b: usize| corner(r2, u[a], uu[a], g[a], u[b], uu[b], g[b]);
    [
        r2 * g[0],
        r2 * g[1],
        r2 * g[2],
        r2 * g[3],
        k(0, 2),
        k(0, 3),
        k(1, 2),
        k(1, 3),
    ]
}

/// The nine overlap areas (offsets −1, 0, 1 in i and j, index (di + 1) · 3 + (dj + 1)) from the
/// primitives, the way sums.py `spread_overlaps` distributes them. They add up to π r².
pub fn overlap_areas(prim: &[f64; 8], r: f64) -> [f64; 9] {
    let [sl, sr, sd, su, kld, klu, krd, kru] = *prim;
    let own = std::f64::consts::PI * r * r - sl - sr - sd - su + kld + klu + krd + kru;
    [
        kld,
        sl - kld - klu,
        klu,
        sd - kld - krd,
        own,
        su - klu - kru,
        krd,
        sr - krd - kru,
        kru,
    ]
}

/// Inputs of `overlap_chunk`: disk centres and radii in cell coordinates' units, and cells.
pub struct Disks<'a> {
    pub x: &'a [f64],
    pub z: &'a [f64],
    pub r: &'a [f64],
    pub ix: &'a [i32],
    pub iz: &'a [i32],
}

/// The primitives of a chunk, one array per primitive (`overlap_primitives` order), and which
/// disks reach a far edge; reused from chunk to chunk.
#[derive(Debug, Default)]
pub struct ChunkPrimitives {
    pub prim: [Vec<f64>; 8],
    far: Vec<bool>,
    /// the disks that reach a far edge: their rows, inputs and primitives
    far_rows: Vec<usize>,
    far_in: [Vec<f64>; 5],
    far_prim: [Vec<f64>; 8],
}

// `overlap_primitives` of every disk of `d` (cell side `cell`), into `out.prim`.
avx2_or_baseline!(pub fn overlap_chunk(d: &Disks<'_>, cell: f64, out: &mut ChunkPrimitives) = overlap_chunk_generic);

#[inline(always)]
fn overlap_chunk_generic(d: &Disks<'_>, cell: f64, out: &mut ChunkPrimitives) {
    let n = d.x.len();
    let (x, z, r, ix, iz) = (&d.x[..n], &d.z[..n], &d.r[..n], &d.ix[..n], &d.iz[..n]);
    // every value is written below; resizing only when the chunk length changes avoids
    // zero-filling the arrays for every chunk
    for p in &mut out.prim {
        p.resize(n, 0.0);
    }
    out.far.resize(n, false);
    let far = &mut out.far[..n];
    let [sl, sr, sd, su, kld, klu, krd, kru] = &mut out.prim;
    let (sl, sr, sd, su) = (&mut sl[..n], &mut sr[..n], &mut sd[..n], &mut su[..n]);
    let (kld, klu, krd, kru) = (&mut kld[..n], &mut klu[..n], &mut krd[..n], &mut kru[..n]);
    // 1. the near edges' segments and corner (the loop the compiler vectorizes); for a disk
    // that reaches no far edge, the far edges' u would be 1: no segment, no corner with them
    for k in 0..n {
        let h = edge_distances(x[k], z[k], ix[k] as f64, iz[k] as f64, cell);
        let (rk, lo_x, lo_z) = (r[k], h[0] <= h[1], h[2] <= h[3]);
        let (hx, fx) = if lo_x { (h[0], h[1]) } else { (h[1], h[0]) };
        let (hz, fz) = if lo_z { (h[2], h[3]) } else { (h[3], h[2]) };
        let ux = (hx / rk).clamp(0.0, 1.0);
        let uz = (hz / rk).clamp(0.0, 1.0);
        let (uux, uuz) = (ux * ux, uz * uz);
        let (gx, gz) = (seg_g(ux, uux), seg_g(uz, uuz));
        let r2 = rk * rk;
        let (seg_x, seg_z) = (r2 * gx, r2 * gz);
        let kk = corner(r2, ux, uux, gx, uz, uuz, gz);
        sl[k] = if lo_x { seg_x } else { 0.0 };
        sr[k] = if lo_x { 0.0 } else { seg_x };
        sd[k] = if lo_z { seg_z } else { 0.0 };
        su[k] = if lo_z { 0.0 } else { seg_z };
        kld[k] = if lo_x && lo_z { kk } else { 0.0 };
        klu[k] = if lo_x && !lo_z { kk } else { 0.0 };
        krd[k] = if !lo_x && lo_z { kk } else { 0.0 };
        kru[k] = if !lo_x && !lo_z { kk } else { 0.0 };
        // a far edge is in reach exactly when its u = clip(h/r, 0, 1) would be < 1
        far[k] = fx < rk || fz < rk;
    }
    // 2. the disks that reach a far edge: all four edges, the reference's formulas, in a loop
    // over just these disks (gathered), which vectorizes too
    out.far_rows.clear();
    out.far_rows.extend((0..n).filter(|&k| out.far[k]));
    let m = out.far_rows.len();
    for v in out.far_in.iter_mut().chain(&mut out.far_prim) {
        v.resize(m, 0.0);
    }
    {
        let [fx, fz, fr, fi, fj] = &mut out.far_in;
        for (q, &k) in out.far_rows.iter().enumerate() {
            (fx[q], fz[q], fr[q]) = (x[k], z[k], r[k]);
            (fi[q], fj[q]) = (ix[k] as f64, iz[k] as f64);
        }
    }
    let [fx, fz, fr, fi, fj] = &out.far_in;
    let (fx, fz, fr, fi, fj) = (&fx[..m], &fz[..m], &fr[..m], &fi[..m], &fj[..m]);
    let [p0, p1, p2, p3, p4, p5, p6, p7] = &mut out.far_prim;
    let (p0, p1, p2, p3) = (&mut p0[..m], &mut p1[..m], &mut p2[..m], &mut p3[..m]);
    let (p4, p5, p6, p7) = (&mut p4[..m], &mut p5[..m], &mut p6[..m], &mut p7[..m]);
    for q in 0..m {
        let p = primitives(fx[q], fz[q], fr[q], fi[q], fj[q], cell);
        (p0[q], p1[q], p2[q], p3[q]) = (p[0], p[1], p[2], p[3]);
        (p4[q], p5[q], p6[q], p7[q]) = (p[4], p[5], p[6], p[7]);
    }
    for (q, &k) in out.far_rows.iter().enumerate() {
        for (dst, src) in out.prim.iter_mut().zip(&out.far_prim) {
            dst[k] = src[q];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// Σ of the nine overlaps is π r² (docs/physics.md §4: exact overlap areas partition the disk).
    #[test]
    fn overlaps_of_a_straddling_disk_add_up_to_its_area() {
        let cell = 1.0;
        for &(x, z, r) in &[
            (0.3, -0.4, 0.45), // near a corner: all nine cells
            (0.0, 0.0, 0.45),  // inside its own cell
            (0.49, 0.02, 0.3), // across one edge
            (-0.2, 0.45, 0.499),
            (10.37, -3.61, 0.5),
            (0.02, -0.01, 0.9), // reaches all four edges
        ] {
            let ixf = (x / cell + 0.5_f64).floor();
            let izf = (z / cell + 0.5_f64).floor();
            let prim = overlap_primitives(x, z, r, ixf, izf, cell);
            let areas = overlap_areas(&prim, r);
            let total: f64 = areas.iter().sum();
            assert!((total - PI * r * r).abs() < 1e-14, "{x} {z} {r}: {total}");
            assert!(areas.iter().all(|&a| a > -1e-15), "{areas:?}");
        }
    }

    /// A disk centred on a corner of four cells gives each a quarter (symmetry), nothing to the
    /// other five; a disk centred on an edge gives each side half.
    #[test]
    fn overlaps_by_symmetry() {
        let r = 0.4;
        // centre at (0.5, 0.5) - ε: own cell (0, 0), corner at its upper right
        let (x, z) = (0.5 - 1e-12, 0.5 - 1e-12);
        let areas = overlap_areas(&overlap_primitives(x, z, r, 0.0, 0.0, 1.0), r);
        let q = PI * r * r / 4.0;
        for k in [4, 5, 7, 8] {
            assert!((areas[k] - q).abs() < 1e-9, "{k}: {areas:?}");
        }
        for k in [0, 1, 2, 3, 6] {
            assert!(areas[k].abs() < 1e-9, "{k}: {areas:?}");
        }
        let areas = overlap_areas(&overlap_primitives(0.5 - 1e-12, 0.1, r, 0.0, 0.0, 1.0), r);
        assert!((areas[4] - PI * r * r / 2.0).abs() < 1e-9);
        assert!((areas[7] - PI * r * r / 2.0).abs() < 1e-9);
    }

    /// The inlined acos against the platform's, on a dense sample of [0, 1): within 1 ulp.
    #[test]
    fn acos_01_matches_the_platform_acos() {
        let n = 1_000_000;
        let mut worst = 0u64;
        for k in 0..n {
            for u in [
                k as f64 / n as f64,
                (k as f64 + 0.5) / n as f64,
                1.0 - 1e-9 * k as f64,
                1e-300 * k as f64,
            ] {
                if !(0.0..1.0).contains(&u) {
                    continue;
                }
                let (a, b) = (acos_01(u), u.acos());
                worst = worst.max(a.to_bits().abs_diff(b.to_bits()));
            }
        }
        assert!(worst <= 1, "worst {worst} ulp");
        assert_eq!(acos_01(0.0), 0.0_f64.acos());
        assert_eq!(seg_g(1.0, 1.0), 0.0);
        assert_eq!(seg_g(f64::NAN, f64::NAN), 0.0);
    }

    /// The chunk kernel gives the reference's bits, disk by disk: random disks (radii up to
    /// 0.9 cell, so that far edges and all corners occur), centres on edges and corners, and
    /// the dispatching entry point (AVX2 here, if the CPU has it) against the generic loop.
    #[test]
    fn chunk_primitives_are_the_reference_bit_for_bit() {
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut rnd = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for cell in [1.0, 1.5] {
            let n = 5000;
            let (mut x, mut z, mut r) = (vec![], vec![], vec![]);
            for k in 0..n {
                let special = [0.5 * cell, -0.5 * cell, 0.0, 0.25 * cell];
                if k < 16 {
                    x.push(special[k % 4] + 3.0 * cell);
                    z.push(special[k / 4] - 2.0 * cell);
                } else {
                    x.push((rnd() - 0.5) * 40.0);
                    z.push((rnd() - 0.5) * 40.0);
                }
                r.push(cell * (0.3 + 0.6 * rnd()));
            }
            let ix: Vec<i32> = x.iter().map(|v| (v / cell + 0.5).floor() as i32).collect();
            let iz: Vec<i32> = z.iter().map(|v| (v / cell + 0.5).floor() as i32).collect();
            let disks = Disks {
                x: &x,
                z: &z,
                r: &r,
                ix: &ix,
                iz: &iz,
            };
            let mut a = ChunkPrimitives::default();
            overlap_chunk(&disks, cell, &mut a);
            let mut b = ChunkPrimitives::default();
            overlap_chunk_generic(&disks, cell, &mut b);
            let far = a.far.iter().filter(|&&f| f).count();
            assert!(far > 100 && far < n, "{far} disks reach a far edge");
            for k in 0..n {
                let want = overlap_primitives(x[k], z[k], r[k], ix[k] as f64, iz[k] as f64, cell);
                for (s, w) in want.iter().enumerate() {
                    assert_eq!(a.prim[s][k].to_bits(), w.to_bits(), "{k} {s}");
                    assert_eq!(b.prim[s][k].to_bits(), w.to_bits(), "{k} {s}");
                }
            }
        }
    }
}
