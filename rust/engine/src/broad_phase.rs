//! Broad phase: a uniform cell grid, rebuilt every step by counting sort.
//!
//! The cell side is at least 2 r_max + alert, so every pair closer than the alert distance sits
//! in the same or a neighbouring cell. Candidate pairs come out sorted by (i, j) slot (the world
//! then deals them into interleaved sweep streams), whatever the number of threads: each
//! grain's partners are found independently and the per-grain lists are concatenated in slot
//! order.

use rayon::prelude::*;

#[derive(Debug, Default, Clone)]
pub struct CellGrid {
    origin: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
    /// cell_start[c]..cell_start[c+1] indexes `slots` for cell c (CSR).
    cell_start: Vec<u32>,
    slots: Vec<u32>,
    cell_of: Vec<u32>,
    /// Scratch insertion cursors (kept so a rebuild does not allocate).
    cursor: Vec<u32>,
}

/// Above this many cells per grain the grid is coarsened: a few escaped grains must not make
/// the grid (and the step) explode before the health check reports them.
const MAX_CELLS_PER_GRAIN: usize = 16;

impl CellGrid {
    pub fn cell_side(&self) -> f64 {
        self.cell
    }

    /// Row-major cell index of each slot from the last build (used for spatial re-sorting).
    pub fn cell_of(&self) -> &[u32] {
        &self.cell_of
    }

    pub fn build(&mut self, x: &[f64], y: &[f64], min_cell: f64) {
        let n = x.len();
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for i in 0..n {
            x0 = x0.min(x[i]);
            x1 = x1.max(x[i]);
            y0 = y0.min(y[i]);
            y1 = y1.max(y[i]);
        }
        if n == 0 || !(x1 - x0).is_finite() || !(y1 - y0).is_finite() {
            (x0, y0, x1, y1) = (0.0, 0.0, 0.0, 0.0);
        }
        let mut cell = min_cell;
        let cap = (MAX_CELLS_PER_GRAIN * n).max(64);
        loop {
            let nx = ((x1 - x0) / cell).floor() as usize + 1;
            let ny = ((y1 - y0) / cell).floor() as usize + 1;
            if nx.saturating_mul(ny) <= cap {
                self.nx = nx;
                self.ny = ny;
                break;
            }
            cell *= 2.0;
        }
        self.origin = [x0, y0];
        self.cell = cell;
        let n_cells = self.nx * self.ny;
        self.cell_start.clear();
        self.cell_start.resize(n_cells + 1, 0);
        self.cell_of.clear();
        self.cell_of.reserve(n);
        for i in 0..n {
            let c = self.cell_index(x[i], y[i]);
            self.cell_of.push(c as u32);
            self.cell_start[c + 1] += 1;
        }
        for c in 0..n_cells {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        self.slots.clear();
        self.slots.resize(n, 0);
        self.cursor.clear();
        self.cursor.extend_from_slice(&self.cell_start);
        for i in 0..n {
            let c = self.cell_of[i] as usize;
            self.slots[self.cursor[c] as usize] = i as u32;
            self.cursor[c] += 1;
        }
    }

    fn cell_coords(&self, x: f64, y: f64) -> (usize, usize) {
        // `as usize` truncates towards zero and saturates (negative and NaN to 0): floor
        // clamped at 0, without a call to libm's floor (not inlined below SSE4.1).
        let cx = (((x - self.origin[0]) / self.cell) as usize).min(self.nx - 1);
        let cy = (((y - self.origin[1]) / self.cell) as usize).min(self.ny - 1);
        (cx, cy)
    }

    fn cell_index(&self, x: f64, y: f64) -> usize {
        let (cx, cy) = self.cell_coords(x, y);
        cy * self.nx + cx
    }

    /// Pairs (i, j), i < j, whose gap is below `alert`, sorted by (i, j). `threads > 1` splits
    /// the grains into chunks; the output does not depend on it.
    pub fn candidate_pairs(
        &self,
        x: &[f64],
        y: &[f64],
        radius: &[f64],
        alert: f64,
        parallel: bool,
        out: &mut Vec<(u32, u32)>,
    ) {
        let n = x.len();
        let partners_of = |i: usize, acc: &mut Vec<(u32, u32)>| {
            let start = acc.len();
            let (cx, cy) = self.cell_coords(x[i], y[i]);
            for gy in cy.saturating_sub(1)..=(cy + 1).min(self.ny - 1) {
                for gx in cx.saturating_sub(1)..=(cx + 1).min(self.nx - 1) {
                    let c = gy * self.nx + gx;
                    // A cell's slots ascend (`build` places them in slot order), so the
                    // partners j > i are its tail: below and left of i, most cells have none.
                    let cell =
                        &self.slots[self.cell_start[c] as usize..self.cell_start[c + 1] as usize];
                    for &j in cell.iter().rev().take_while(|&&j| j as usize > i) {
                        let j = j as usize;
                        let (dx, dy) = (x[i] - x[j], y[i] - y[j]);
                        let reach = radius[i] + radius[j] + alert;
                        if dx * dx + dy * dy < reach * reach {
                            acc.push((i as u32, j as u32));
                        }
                    }
                }
            }
            acc[start..].sort_unstable();
        };
        out.clear();
        if parallel && n > 512 {
            let chunks: Vec<Vec<(u32, u32)>> = (0..n)
                .into_par_iter()
                .chunks(256)
                .map(|chunk| {
                    let mut acc = Vec::with_capacity(chunk.len() * 3);
                    for i in chunk {
                        partners_of(i, &mut acc);
                    }
                    acc
                })
                .collect();
            for c in chunks {
                out.extend_from_slice(&c);
            }
        } else {
            for i in 0..n {
                partners_of(i, out);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_finds_exactly_the_brute_force_pairs() {
        // A jittered lattice with a few far outliers; compare with the O(n²) answer.
        let mut x = Vec::new();
        let mut y = Vec::new();
        let mut r = Vec::new();
        let mut rnd = crate::test_rng::uniform(12345);
        for k in 0..3000 {
            x.push((k % 60) as f64 * 1.0e-3 + rnd() * 0.6e-3);
            y.push((k / 60) as f64 * 1.0e-3 + rnd() * 0.6e-3);
            r.push(0.45e-3 + 0.15e-3 * rnd());
        }
        x.push(5.0);
        y.push(-3.0);
        r.push(0.5e-3);
        let alert = 0.05e-3;
        let mut grid = CellGrid::default();
        grid.build(&x, &y, 2.0 * 0.6e-3 + alert);
        let mut serial = Vec::new();
        let mut parallel = Vec::new();
        grid.candidate_pairs(&x, &y, &r, alert, false, &mut serial);
        grid.candidate_pairs(&x, &y, &r, alert, true, &mut parallel);
        let mut brute = Vec::new();
        for i in 0..x.len() {
            for j in i + 1..x.len() {
                let d = ((x[i] - x[j]).powi(2) + (y[i] - y[j]).powi(2)).sqrt();
                if d < r[i] + r[j] + alert {
                    brute.push((i as u32, j as u32));
                }
            }
        }
        assert!(brute.len() > 2000, "{}", brute.len());
        assert_eq!(serial, brute);
        assert_eq!(parallel, brute);
    }
}
