//! The cells of a chunk's rows: floor of their float cell coordinates, in one vectorized pass.

use crate::simd::avx2_or_baseline;

/// The cells of a chunk's rows, floor(vi), floor(vj), and the box they span. Filled by one
/// vectorized pass so that the grid is sized once per chunk instead of growing as rows arrive.
#[derive(Debug, Default)]
pub(super) struct CellIndices {
    pub(super) i: Vec<i32>,
    pub(super) j: Vec<i32>,
    pub(super) imin: i32,
    pub(super) imax: i32,
    pub(super) jmin: i32,
    pub(super) jmax: i32,
}

impl CellIndices {
    /// Cells floor(vi[k]), floor(vj[k]) for every row; Err(k) for the first row whose value is
    /// not finite or beyond ±10⁹ cells.
    pub(super) fn assign(&mut self, vi: &[f64], vj: &[f64]) -> std::result::Result<(), usize> {
        assign_cells(self, vi, vj)
    }
}

#[inline(always)]
fn assign_cells_generic(
    c: &mut CellIndices,
    vi: &[f64],
    vj: &[f64],
) -> std::result::Result<(), usize> {
    c.assign_generic(vi, vj)
}

avx2_or_baseline!(fn assign_cells(c: &mut CellIndices, vi: &[f64], vj: &[f64]) -> std::result::Result<(), usize> = assign_cells_generic);

impl CellIndices {
    #[inline(always)]
    fn assign_generic(&mut self, vi: &[f64], vj: &[f64]) -> std::result::Result<(), usize> {
        let n = vi.len();
        let vj = &vj[..n];
        // every value is written below (no zero-fill unless the length changes)
        self.i.resize(n, 0);
        self.j.resize(n, 0);
        let (ci, cj) = (&mut self.i[..n], &mut self.j[..n]);
        let mut ok = true;
        let (mut imin, mut imax, mut jmin, mut jmax) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
        // floor without a libm call (f64::floor is one unless SSE4.1 is on at compile time) and
        // without branches, so that the loop vectorizes: clamp into ±10⁹ (NaN too: max/min
        // return the other operand), truncate, one down below a negative non-integer. Rows
        // outside ±10⁹ only clear `ok`.
        #[allow(clippy::manual_clamp)] // clamp keeps NaN, which must become a bound here
        let floor = |v: f64| {
            let c = v.max(-1.0e9).min(1.0e9);
            // SAFETY: c is finite and within ±10⁹, so it truncates to an i32.
            let t: i32 = unsafe { c.to_int_unchecked() };
            t - i32::from((t as f64) > c)
        };
        for k in 0..n {
            let (a, b) = (vi[k], vj[k]);
            ok &= a.abs() < 1.0e9 && b.abs() < 1.0e9;
            let (fa, fb) = (floor(a), floor(b));
            ci[k] = fa;
            cj[k] = fb;
            imin = imin.min(fa);
            imax = imax.max(fa);
            jmin = jmin.min(fb);
            jmax = jmax.max(fb);
        }
        (self.imin, self.imax, self.jmin, self.jmax) = (imin, imax, jmin, jmax);
        if ok {
            Ok(())
        } else {
            Err((0..n)
                .find(|&k| !(vi[k].abs() < 1.0e9 && vj[k].abs() < 1.0e9))
                .unwrap_or(0))
        }
    }
}

pub(super) fn stray(x: f64, y: f64) -> String {
    format!("column 'x'/'y': grain centre ({x:e}, {y:e}) m is not finite or out of range")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_are_floors_and_strays_are_found() {
        let vi = [
            -2.5,
            -2.0,
            -1e-300,
            -0.0,
            0.0,
            0.3,
            1.0,
            7.999_999_999,
            -7.000_000_001,
        ];
        let vj = [1e8; 9];
        let mut c = CellIndices::default();
        c.assign(&vi, &vj).unwrap();
        let want: Vec<i32> = vi.iter().map(|v| v.floor() as i32).collect();
        assert_eq!(c.i, want);
        assert_eq!(
            (c.imin, c.imax, c.jmin, c.jmax),
            (-8, 7, 100_000_000, 100_000_000)
        );
        assert_eq!(c.assign(&[0.0, f64::NAN, 2e9], &[0.0; 3]), Err(1));
        assert_eq!(c.assign(&[0.0, 1.0], &[0.0, -2e9]), Err(1));
    }
}
