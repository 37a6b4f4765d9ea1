//! Cell-list neighbour search: every pair of points within a cutoff, found from the 3 × 3 block
//! of square cells around each point.
//!
//! The pair rule is the one scipy's `cKDTree.query_pairs(r)` applies (the reference
//! implementation, python/drumrheo/fields/lagrangian_reference.py): with `dx`, `dy` the f64
//! differences of the two points' coordinates, the pair is in when `dx*dx + dy*dy <= r*r`,
//! evaluated in that order without fused multiply-adds; a pair exactly at the cutoff is in. The
//! cells only choose the candidates: their side is a little more than the cutoff, so that the
//! rounding of a point's cell index can never put a pair within the cutoff two cells apart, and
//! the rule above alone decides.

/// Points sorted by cell (counting sort, stable: within a cell, in input order).
#[derive(Debug, Default)]
pub struct CellList {
    /// input index of each sorted point
    pub order: Vec<u32>,
    /// cell of each sorted point
    cell: Vec<u32>,
    /// sorted points of cell `c`: `start[c] .. start[c + 1]`
    start: Vec<u32>,
    /// scratch of the sort: the cell of each input point, the next free slot of each cell
    cell_in: Vec<u32>,
    next: Vec<u32>,
    nx: usize,
    ny: usize,
}

/// Most cells per point: a stray point far from the others widens the cells instead of
/// allocating a huge grid (wider cells give the same pairs, only more candidates).
const MAX_CELLS_PER_POINT: f64 = 4.0;

impl CellList {
    /// Sorts `p` into cells of side a little over `cutoff`. The points must be finite.
    pub fn build(&mut self, p: &[[f64; 2]], cutoff: f64) {
        let n = p.len();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for q in p {
            for a in 0..2 {
                lo[a] = lo[a].min(q[a]);
                hi[a] = hi[a].max(q[a]);
            }
        }
        if n == 0 {
            (lo, hi) = ([0.0; 2], [0.0; 2]);
        }
        let (wx, wy) = (hi[0] - lo[0], hi[1] - lo[1]);
        // 1e-9 relative is far above the rounding of (x - lo) / side, far below any spacing
        let mut side = cutoff * (1.0 + 1e-9);
        let budget = MAX_CELLS_PER_POINT * n.max(1) as f64;
        if (wx / side + 1.0) * (wy / side + 1.0) > budget {
            side = side.max(((wx + side) * (wy + side) / budget).sqrt());
        }
        let inv = 1.0 / side;
        self.nx = (wx * inv) as usize + 1;
        self.ny = (wy * inv) as usize + 1;
        let cells = self.nx * self.ny;
        self.start.clear();
        self.start.resize(cells + 1, 0);
        self.cell.clear();
        self.cell.resize(n, 0);
        self.order.clear();
        self.order.resize(n, 0);
        let (nx, ny) = (self.nx, self.ny);
        let cell_of = |q: &[f64; 2]| {
            let cx = (((q[0] - lo[0]) * inv) as usize).min(nx - 1);
            let cy = (((q[1] - lo[1]) * inv) as usize).min(ny - 1);
            (cy * nx + cx) as u32
        };
        self.cell_in.clear();
        self.cell_in.extend(p.iter().map(cell_of));
        for &c in &self.cell_in {
            self.start[c as usize + 1] += 1;
        }
        for c in 0..cells {
            self.start[c + 1] += self.start[c];
        }
        self.next.clear();
        self.next.extend_from_slice(&self.start[..cells]);
        for (i, &c) in self.cell_in.iter().enumerate() {
            let k = self.next[c as usize] as usize;
            self.next[c as usize] += 1;
            self.order[k] = i as u32;
            self.cell[k] = c;
        }
    }

    pub fn len(&self) -> usize {
        self.order.len()
    }

    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// The sorted positions of the candidates of sorted point `k`: the (up to) three ranges of
    /// the cell rows above, at and below its own, each three cells wide (itself included).
    #[inline]
    pub fn candidates(&self, k: usize) -> impl Iterator<Item = std::ops::Range<usize>> + '_ {
        let c = self.cell[k] as usize;
        let (cx, cy) = (c % self.nx, c / self.nx);
        let (x0, x1) = (cx.saturating_sub(1), (cx + 1).min(self.nx - 1));
        let (y0, y1) = (cy.saturating_sub(1), (cy + 1).min(self.ny - 1));
        (y0..=y1).map(move |y| {
            let row = y * self.nx;
            self.start[row + x0] as usize..self.start[row + x1 + 1] as usize
        })
    }
}

/// Whether two points are neighbours under the rule of the module doc (`c2 = cutoff * cutoff`).
#[inline(always)]
pub fn within(a: &[f64; 2], b: &[f64; 2], c2: f64) -> bool {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    dx * dx + dy * dy <= c2
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every pair the cell list finds is a pair of the brute-force search and none is missed,
    /// on points at spacings straddling the cutoff, a pair exactly at it and a stray far point.
    #[test]
    fn finds_the_pairs_of_the_brute_force_search() {
        let mut p: Vec<[f64; 2]> = (0..400)
            .map(|k| {
                let t = k as f64;
                [
                    (t * 0.754877666).fract() * 12.0,
                    (t * 0.569840291).fract() * 9.0,
                ]
            })
            .collect();
        // exactly 1.5 apart: 1.5² = 2.25 is exact, so the pair is at the cutoff and is in
        p.push([20.0, 20.0]);
        p.push([21.5, 20.0]);
        p.push([1e6, -1e6]);
        let cutoff = 1.5;
        let c2 = cutoff * cutoff;
        let mut cl = CellList::default();
        cl.build(&p, cutoff);
        let mut found = Vec::new();
        for k in 0..cl.len() {
            for r in cl.candidates(k) {
                for j in r {
                    let (a, b) = (cl.order[k] as usize, cl.order[j] as usize);
                    if a < b && within(&p[a], &p[b], c2) {
                        found.push((a, b));
                    }
                }
            }
        }
        found.sort_unstable();
        let mut brute = Vec::new();
        for a in 0..p.len() {
            for b in a + 1..p.len() {
                if within(&p[a], &p[b], c2) {
                    brute.push((a, b));
                }
            }
        }
        assert!(brute.len() > 300, "{}", brute.len());
        assert!(brute.contains(&(400, 401)));
        assert_eq!(found, brute);
    }
}
