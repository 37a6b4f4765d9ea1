//! The dense cell grid the analysis kernel adds into: N f64 slots per cell (i, j) on a box that
//! grows to the cells touched. Slot 0 counts rows, so a cell whose slot 0 is 0 was never touched.
//!
//! Dense rather than hashed: a row's cell is then an index computation and its slots are
//! contiguous, and a grid covering one work item's cells (~10⁴ for the paper drum, ~1.6 MB at 21
//! slots) stays in the core's L2 cache. A box can be reset and reused, keeping its allocation, so
//! that a work item does not pay for fresh (zeroed, page-faulted) memory.

/// Largest number of cells one grid may span (a guard against a stray grain far away, which would
/// otherwise make the dense box huge); the paper drum needs ~10⁴.
pub const MAX_GRID_CELLS: usize = 1 << 22;
/// Cells added around the box when it grows, so that it grows a few times only.
const GROW_MARGIN: i64 = 8;

#[derive(Debug, Clone)]
pub struct DenseGrid<const N: usize> {
    i0: i32,
    j0: i32,
    ni: usize,
    nj: usize,
    cells: Vec<[f64; N]>,
}

impl<const N: usize> Default for DenseGrid<N> {
    fn default() -> Self {
        Self {
            i0: 0,
            j0: 0,
            ni: 0,
            nj: 0,
            cells: Vec::new(),
        }
    }
}

impl<const N: usize> DenseGrid<N> {
    /// Zeroes every slot, keeping the box and the allocation: the next work item, which
    /// usually touches the same cells, then neither grows the box nor touches fresh memory.
    pub fn reset(&mut self) {
        self.cells.fill([0.0; N]);
    }

    /// The slots of cell (i, j), growing the box if needed.
    #[inline]
    pub fn at(&mut self, i: i32, j: i32) -> Result<&mut [f64; N], String> {
        if !self.contains(i, j) {
            self.grow(i, i, j, j)?;
        }
        let k = self.index(i, j);
        Ok(&mut self.cells[k])
    }

    #[inline]
    fn contains(&self, i: i32, j: i32) -> bool {
        let a = (i as i64 - self.i0 as i64) as u64;
        let b = (j as i64 - self.j0 as i64) as u64;
        a < self.ni as u64 && b < self.nj as u64
    }

    /// Index of cell (i, j) in `cells_mut()`; (i, j) must be inside the box (see `cover`).
    #[inline(always)]
    pub fn index(&self, i: i32, j: i32) -> usize {
        (i - self.i0) as usize * self.nj + (j - self.j0) as usize
    }

    /// Asks the CPU to bring cell (i, j)'s slots into its cache, (i, j) inside the box. The
    /// row kernels visit cells at random (grains in id order are spread over the bed), so a
    /// cell's slots are usually far from the core; asking a few rows ahead hides that wait.
    #[inline(always)]
    pub fn prefetch(&self, i: i32, j: i32) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
            let size = std::mem::size_of::<[f64; N]>();
            let first = self
                .cells
                .as_ptr()
                .wrapping_add(self.index(i, j))
                .cast::<i8>();
            // the cache lines the slots touch (a cell need not start on a line)
            for offset in (0..size).step_by(64).chain([size - 1]) {
                // SAFETY: a prefetch only hints the cache; it never faults, whatever the address
                unsafe { _mm_prefetch::<_MM_HINT_T0>(first.wrapping_add(offset)) };
            }
        }
    }

    /// The slots of every cell of the box, i-major (see `index`).
    pub fn cells_mut(&mut self) -> &mut [[f64; N]] {
        &mut self.cells
    }

    /// Grows the box to cover cells imin..=imax × jmin..=jmax at once (no-op if it does).
    pub fn cover(&mut self, imin: i32, imax: i32, jmin: i32, jmax: i32) -> Result<(), String> {
        if imin > imax || jmin > jmax || self.contains(imin, jmin) && self.contains(imax, jmax) {
            return Ok(());
        }
        self.grow(imin, imax, jmin, jmax)
    }

    fn grow(&mut self, imin: i32, imax: i32, jmin: i32, jmax: i32) -> Result<(), String> {
        let (mut lo_i, mut hi_i, mut lo_j, mut hi_j) =
            (imin as i64, imax as i64, jmin as i64, jmax as i64);
        let empty = self.ni == 0;
        if !empty {
            let (oi0, oj0) = (self.i0 as i64, self.j0 as i64);
            let (oi1, oj1) = (oi0 + self.ni as i64 - 1, oj0 + self.nj as i64 - 1);
            lo_i = if lo_i < oi0 { lo_i - GROW_MARGIN } else { oi0 };
            hi_i = if hi_i > oi1 { hi_i + GROW_MARGIN } else { oi1 };
            lo_j = if lo_j < oj0 { lo_j - GROW_MARGIN } else { oj0 };
            hi_j = if hi_j > oj1 { hi_j + GROW_MARGIN } else { oj1 };
        }
        lo_i = lo_i.max(i32::MIN as i64);
        lo_j = lo_j.max(i32::MIN as i64);
        hi_i = hi_i.min(i32::MAX as i64);
        hi_j = hi_j.min(i32::MAX as i64);
        let (ni, nj) = ((hi_i - lo_i + 1) as u64, (hi_j - lo_j + 1) as u64);
        if ni.saturating_mul(nj) > MAX_GRID_CELLS as u64 {
            return Err(format!(
                "grain centres span cells {lo_i}..={hi_i} × {lo_j}..={hi_j}, more than \
                 {MAX_GRID_CELLS} cells"
            ));
        }
        let (ni, nj) = (ni as usize, nj as usize);
        if empty {
            self.cells.clear();
            self.cells.resize(ni * nj, [0.0; N]);
        } else {
            let mut cells = vec![[0.0; N]; ni * nj];
            for a in 0..self.ni {
                let i = self.i0 as i64 + a as i64;
                let row = (i - lo_i) as usize * nj + (self.j0 as i64 - lo_j) as usize;
                cells[row..row + self.nj]
                    .copy_from_slice(&self.cells[a * self.nj..(a + 1) * self.nj]);
            }
            self.cells = cells;
        }
        self.i0 = lo_i as i32;
        self.j0 = lo_j as i32;
        self.ni = ni;
        self.nj = nj;
        Ok(())
    }

    /// Merges `other` into self: `combine(mine, theirs)` for every touched cell of `other`.
    pub fn merge(
        &mut self,
        other: &DenseGrid<N>,
        combine: impl Fn(&mut [f64; N], &[f64; N]),
    ) -> Result<(), String> {
        if other.ni == 0 {
            return Ok(());
        }
        let (i1, j1) = (
            other.i0 + (other.ni - 1) as i32,
            other.j0 + (other.nj - 1) as i32,
        );
        self.cover(other.i0, i1, other.j0, j1)?;
        for a in 0..other.ni {
            let row = self.index(other.i0 + a as i32, other.j0);
            let mine = &mut self.cells[row..row + other.nj];
            let theirs = &other.cells[a * other.nj..(a + 1) * other.nj];
            for (m, t) in mine.iter_mut().zip(theirs) {
                if t[0] > 0.0 {
                    combine(m, t);
                }
            }
        }
        Ok(())
    }

    /// The touched cells, (i, j, slots), i-major.
    pub fn touched(&self) -> impl Iterator<Item = (i32, i32, &[f64; N])> + '_ {
        self.cells
            .iter()
            .enumerate()
            .filter(|(_, s)| s[0] > 0.0)
            .map(move |(k, s)| {
                (
                    self.i0 + (k / self.nj) as i32,
                    self.j0 + (k % self.nj) as i32,
                    s,
                )
            })
    }
}

/// Slot-wise sum, the merge of additive grids.
pub fn add_slots<const N: usize>(mine: &mut [f64; N], theirs: &[f64; N]) {
    for (m, t) in mine.iter_mut().zip(theirs) {
        *m += *t;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_grows_and_merges_in_place() {
        let mut a = DenseGrid::<2>::default();
        a.at(0, 0).unwrap()[0] += 1.0;
        a.at(-30, 40).unwrap()[0] += 1.0;
        a.at(-30, 40).unwrap()[1] += 2.5;
        let mut b = DenseGrid::<2>::default();
        b.at(100, -7).unwrap()[0] += 1.0;
        b.at(-30, 40).unwrap()[0] += 1.0;
        a.merge(&b, add_slots).unwrap();
        let cells: Vec<_> = a.touched().map(|(i, j, s)| (i, j, *s)).collect();
        assert_eq!(
            cells,
            vec![
                (-30, 40, [2.0, 2.5]),
                (0, 0, [1.0, 0.0]),
                (100, -7, [1.0, 0.0])
            ]
        );
        assert!(a.at(5_000_000, -5_000_000).is_err());
    }

    #[test]
    fn a_reset_grid_is_empty_and_keeps_its_box() {
        let mut a = DenseGrid::<3>::default();
        a.cover(-5, 5, 0, 9).unwrap();
        let k = a.index(2, 3);
        a.cells_mut()[k] = [1.0, 2.0, 3.0];
        let ptr = a.cells.as_ptr();
        a.reset();
        assert_eq!(a.touched().count(), 0);
        a.cover(0, 3, 0, 3).unwrap();
        assert_eq!((a.cells.as_ptr(), a.index(2, 3)), (ptr, k));
        assert!(a.cells.iter().all(|s| *s == [0.0; 3]));
        a.at(2, 3).unwrap()[0] = 1.0;
        let cells: Vec<_> = a.touched().map(|(i, j, s)| (i, j, *s)).collect();
        assert_eq!(cells, vec![(2, 3, [1.0, 0.0, 0.0])]);
    }
}
