//! The best-fit local affine map of every grain's neighbourhood between two frames (Falk &
//! Langer 1998), its non-affine residual D²_min and the deviatoric Biot-stretch increment: the
//! formulas of python/drumrheo/fields/lagrangian_reference.py `affine_step`, grain by grain.
//!
//! With X_n, Y_n the neighbours' positions relative to the grain at the first and the second
//! frame (neighbours taken at the first, `neighbours`), F = (Σ Y Xᵀ)(Σ X Xᵀ)⁻¹ by the closed-form
//! 2×2 inverse, and D²_min = (Σ Y·Y − F : Σ Y Xᵀ) / n, the closed form of Σ|Y − F X|² / n at the
//! optimum. The same products are summed as in the reference, in another order (the reference
//! sums pair by pair into both grains, here each grain sums its own neighbours in cell order),
//! so the two agree to the round-off of the summation order, ~1e-15 relative.
//!
//! Degenerate neighbourhoods are the reference's: fewer than `min_neighbours` neighbours, or
//! det Σ X Xᵀ ≤ 1e-6 (tr Σ X Xᵀ / 2)² (collinear neighbours), give F = 0 and no fit; a fitted F
//! with det F ≤ 0 (an inverted neighbourhood) keeps its F but is no fit either. A grain without
//! a fit has increment 0 and no D²_min.
//!
//! Grains are computed in parallel (rayon) in the cell list's order and scattered back to input
//! order; each grain's sums depend on its own neighbours only, in a fixed order, so the result is
//! the same whatever the number of threads.

use rayon::prelude::*;

use super::neighbours::{within, CellList};

/// One grain's fit between two frames.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GrainFit {
    /// F_xx, F_xy, F_yx, F_yy (0 where Σ X Xᵀ is degenerate)
    pub f: [f64; 4],
    /// Σ|Y − F X|² per neighbour, in the length unit squared (meaningful where `ok`)
    pub d2min: f64,
    pub neighbours: u32,
    pub ok: bool,
}

impl GrainFit {
    /// |dev sym F| = ½ √((F_xx − F_yy)² + (F_xy + F_yx)²) × `factor` (1 study, 2 jop): half the
    /// difference of F's singular values; 0 without a fit.
    #[inline]
    pub fn increment(&self, factor: f64) -> f64 {
        if !self.ok {
            return 0.0;
        }
        let [f_xx, f_xy, f_yx, f_yy] = self.f;
        let a = f_xx - f_yy;
        let b = f_xy + f_yx;
        0.5 * factor * (a * a + b * b).sqrt()
    }
}

/// Buffers reused from one frame pair to the next.
#[derive(Debug, Default)]
pub struct AffineScratch {
    cells: CellList,
    /// positions at both frames in cell order: x0, y0, x1, y1
    sorted: Vec<[f64; 4]>,
    fits: Vec<GrainFit>,
}

/// Grains per rayon task: a frame of the paper drum (8 384 grains) splits into a few tasks per
/// thread, each long enough (~50 µs) to dwarf the scheduling.
const GRAINS_PER_TASK: usize = 1024;

/// The fits of every grain from positions `p0` to `p1` (same grains in the same order), into
/// `out` (input order). Positions must be finite (the caller checks).
pub fn affine_step(
    p0: &[[f64; 2]],
    p1: &[[f64; 2]],
    cutoff: f64,
    min_neighbours: u32,
    scratch: &mut AffineScratch,
    out: &mut Vec<GrainFit>,
) {
    assert_eq!(p0.len(), p1.len(), "both frames hold the same grains");
    let AffineScratch {
        cells,
        sorted,
        fits,
    } = scratch;
    cells.build(p0, cutoff);
    sorted.clear();
    sorted.extend(cells.order.iter().map(|&i| {
        let (a, b) = (p0[i as usize], p1[i as usize]);
        [a[0], a[1], b[0], b[1]]
    }));
    let c2 = cutoff * cutoff;
    let (cells, sorted) = (&*cells, &sorted[..]);
    fits.clear();
    (0..sorted.len())
        .into_par_iter()
        .with_min_len(GRAINS_PER_TASK)
        .map(|k| fit_one(cells, sorted, k, c2, min_neighbours))
        .collect_into_vec(fits);
    out.clear();
    out.resize(p0.len(), GrainFit::default());
    for (fit, &i) in fits.iter().zip(&cells.order) {
        out[i as usize] = *fit;
    }
}

/// Neighbours gathered before their products are summed (a dense packing has ~6 within 1.5 d;
/// more are summed in batches, in the same order).
const BATCH: usize = 32; // a power of two

/// The sums of the fit: Σ X Xᵀ (xx, xy, yy), Σ Y Xᵀ (xx, xy, yx, yy), Σ Y·Y.
#[derive(Default)]
struct Sums {
    a: [f64; 3],
    b: [f64; 4],
    yy: f64,
}

impl Sums {
    /// Adds the products of the neighbours `nb` (sorted positions) of the grain at `me`.
    #[inline(always)]
    fn add(&mut self, s: &[[f64; 4]], me: &[f64; 4], nb: &[u32]) {
        for &j in nb {
            let q = &s[j as usize];
            let (x0, x1) = (q[0] - me[0], q[1] - me[1]);
            let (y0, y1) = (q[2] - me[2], q[3] - me[3]);
            self.a[0] += x0 * x0;
            self.a[1] += x0 * x1;
            self.a[2] += x1 * x1;
            self.b[0] += y0 * x0;
            self.b[1] += y0 * x1;
            self.b[2] += y1 * x0;
            self.b[3] += y1 * x1;
            self.yy += y0 * y0 + y1 * y1;
        }
    }
}

#[inline]
fn fit_one(cells: &CellList, s: &[[f64; 4]], k: usize, c2: f64, min_neighbours: u32) -> GrainFit {
    let me = s[k];
    let at0 = [me[0], me[1]];
    // the candidates that pass the cutoff are gathered without a branch (about one in four
    // passes, which a branch would mispredict), then summed
    let mut nb = [0u32; BATCH];
    let mut m = 0;
    let mut sums = Sums::default();
    let mut n = 0u32;
    for range in cells.candidates(k) {
        let first = range.start;
        for (j, q) in s[range].iter().enumerate() {
            let j = first + j;
            // m < BATCH here; the mask tells the compiler so
            nb[m & (BATCH - 1)] = j as u32;
            m += usize::from(within(&[q[0], q[1]], &at0, c2) & (j != k));
            if m == BATCH {
                sums.add(s, &me, &nb);
                n += BATCH as u32;
                m = 0;
            }
        }
    }
    sums.add(s, &me, &nb[..m]);
    n += m as u32;
    let Sums {
        a: [a_xx, a_xy, a_yy],
        b: [b_xx, b_xy, b_yx, b_yy],
        yy,
    } = sums;
    let det = a_xx * a_yy - a_xy * a_xy;
    let half_trace = 0.5 * (a_xx + a_yy);
    let conditioned = n >= min_neighbours && det > 1e-6 * (half_trace * half_trace);
    if !conditioned {
        return GrainFit {
            neighbours: n,
            ..GrainFit::default()
        };
    }
    let inv = 1.0 / det;
    let f_xx = (b_xx * a_yy - b_xy * a_xy) * inv;
    let f_xy = (b_xy * a_xx - b_xx * a_xy) * inv;
    let f_yx = (b_yx * a_yy - b_yy * a_xy) * inv;
    let f_yy = (b_yy * a_xx - b_yx * a_xy) * inv;
    let rss = yy - (f_xx * b_xx + f_xy * b_xy + f_yx * b_yx + f_yy * b_yy);
    GrainFit {
        f: [f_xx, f_xy, f_yx, f_yy],
        d2min: rss.max(0.0) / f64::from(n),
        neighbours: n,
        ok: f_xx * f_yy - f_xy * f_yx > 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A triangular lattice of spacing 1, `rows` × `cols`.
    fn lattice(rows: usize, cols: usize) -> Vec<[f64; 2]> {
        let h = 3f64.sqrt() / 2.0;
        (0..rows)
            .flat_map(|r| (0..cols).map(move |c| [c as f64 + 0.5 * (r % 2) as f64, r as f64 * h]))
            .collect()
    }

    fn fits(p0: &[[f64; 2]], p1: &[[f64; 2]]) -> Vec<GrainFit> {
        let mut out = Vec::new();
        affine_step(p0, p1, 1.5, 3, &mut AffineScratch::default(), &mut out);
        out
    }

    fn apply(p: &[[f64; 2]], m: [[f64; 2]; 2], t: [f64; 2]) -> Vec<[f64; 2]> {
        p.iter()
            .map(|q| {
                [
                    m[0][0] * q[0] + m[0][1] * q[1] + t[0],
                    m[1][0] * q[0] + m[1][1] * q[1] + t[1],
                ]
            })
            .collect()
    }

    /// A simple shear of amount γ of a lattice: every grain's F is the shear, D²_min is 0 and
    /// the increment is γ/2 (study) or γ (jop), boundary grains included; the interior has six
    /// neighbours at spacing 1 < 1.5 and none at √3 > 1.5.
    #[test]
    fn simple_shear_of_a_lattice_is_recovered_exactly() {
        let p0 = lattice(20, 24);
        let gamma = 0.03;
        let p1 = apply(&p0, [[1.0, gamma], [0.0, 1.0]], [2.0, -1.0]);
        let out = fits(&p0, &p1);
        // two corners of the lattice have two neighbours only: no fit
        assert_eq!(out.iter().filter(|f| !f.ok).count(), 2);
        assert!(out.iter().all(|f| f.ok == (f.neighbours >= 3)));
        let inner = out.iter().filter(|f| f.neighbours == 6).count();
        assert!(inner > 18 * 22 - 1, "{inner}");
        for f in out.iter().filter(|f| f.ok) {
            for (got, want) in f.f.iter().zip([1.0, gamma, 0.0, 1.0]) {
                assert!((got - want).abs() < 1e-12, "{:?}", f.f);
            }
            assert!(f.d2min < 1e-13, "{}", f.d2min);
            assert!((f.increment(1.0) - gamma / 2.0).abs() < 1e-12);
            assert!((f.increment(2.0) - gamma).abs() < 1e-12);
        }
    }

    /// A rigid rotation (any angle) plus a translation deforms nothing: increment 0 to
    /// round-off, D²_min 0; the same with a shear in between gives the shear's increment.
    #[test]
    fn rigid_rotation_gives_no_increment() {
        let p0 = lattice(16, 16);
        for theta in [0.3f64, 1.3, 2.9] {
            let (c, s) = (theta.cos(), theta.sin());
            let p1 = apply(&p0, [[c, -s], [s, c]], [0.5, 7.0]);
            for f in fits(&p0, &p1).iter().filter(|f| f.neighbours >= 3) {
                assert!(f.ok && f.increment(1.0) < 1e-12 && f.d2min < 1e-13, "{f:?}");
            }
            let sheared = apply(&p0, [[1.0, 0.05], [0.0, 1.0]], [0.0, 0.0]);
            let turned = apply(&sheared, [[c, -s], [s, c]], [0.0, 0.0]);
            for f in fits(&p0, &turned).iter().filter(|f| f.ok) {
                assert!((f.increment(1.0) - 0.025).abs() < 1e-12, "{f:?}");
            }
        }
    }

    /// The degenerate-neighbourhood rule: a lone grain, a pair and a collinear row have no fit
    /// (increment 0); a mirrored neighbourhood (det F < 0) keeps F but has no fit.
    #[test]
    fn degenerate_neighbourhoods_have_no_fit() {
        let row: Vec<[f64; 2]> = (0..6).map(|k| [k as f64, 0.0]).collect();
        let moved = apply(&row, [[1.0, 0.1], [0.0, 1.0]], [0.0, 0.0]);
        for f in fits(&row, &moved) {
            assert!(!f.ok && f.f == [0.0; 4] && f.increment(1.0) == 0.0, "{f:?}");
        }
        let p0 = lattice(8, 8);
        let mirror = apply(&p0, [[-1.0, 0.0], [0.0, 1.0]], [0.0, 0.0]);
        for f in fits(&p0, &mirror).iter().filter(|f| f.neighbours >= 3) {
            assert!(!f.ok && (f.f[0] + 1.0).abs() < 1e-12, "{f:?}");
        }
    }

    /// The result does not depend on the number of threads (bit for bit).
    #[test]
    fn independent_of_threads() {
        let p0 = lattice(60, 60);
        let p1: Vec<[f64; 2]> = p0
            .iter()
            .enumerate()
            .map(|(k, q)| {
                let t = k as f64;
                [q[0] + 0.01 * (t * 1.7).sin(), q[1] + 0.01 * (t * 2.3).cos()]
            })
            .collect();
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| fits(&p0, &p1))
        };
        assert_eq!(run(1), run(3));
    }
}
