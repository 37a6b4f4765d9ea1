//! Broad phase: a uniform cell grid, rebuilt every step by counting sort, and a list of the
//! pairs within the alert distance plus a skin ([`NeighbourList`]) that spares the grid search
//! on most steps.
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

    /// The cells of (x, y) and its neighbours, row by row: each row's are consecutive.
    fn rows_near(&self, x: f64, y: f64) -> impl Iterator<Item = std::ops::Range<usize>> + '_ {
        let (cx, cy) = self.cell_coords(x, y);
        let (first, last) = (cx.saturating_sub(1), (cx + 1).min(self.nx - 1));
        (cy.saturating_sub(1)..=(cy + 1).min(self.ny - 1))
            .map(move |gy| gy * self.nx + first..gy * self.nx + last + 1)
    }

    /// The slots of the consecutive `cells`.
    fn slots_in(&self, cells: std::ops::Range<usize>) -> &[u32] {
        &self.slots[self.cell_start[cells.start] as usize..self.cell_start[cells.end] as usize]
    }

    /// The slots of the cell of (x, y) and of its neighbours, cell by cell.
    fn cells_near(&self, x: f64, y: f64) -> impl Iterator<Item = &[u32]> + '_ {
        self.rows_near(x, y)
            .flat_map(move |row| row.map(move |c| self.slots_in(c..c + 1)))
    }

    /// The same slots as [`CellGrid::cells_near`], a row of cells at a time (fewer, longer
    /// slices, for a caller that does not need them cell by cell).
    fn slots_near(&self, x: f64, y: f64) -> impl Iterator<Item = &[u32]> + '_ {
        self.rows_near(x, y).map(move |row| self.slots_in(row))
    }

    /// Pairs (i, j), i < j, whose gap is below `alert`, sorted by (i, j). `parallel` (call
    /// inside the pool) splits the grains into chunks; the output does not depend on it.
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
            for cell in self.cells_near(x[i], y[i]) {
                // A cell's slots ascend (`build` places them in slot order), so the partners
                // j > i are its tail: below and left of i, most cells have none.
                for &j in cell.iter().rev().take_while(|&&j| j as usize > i) {
                    if within(x, y, radius, alert, i, j as usize) {
                        acc.push((i as u32, j));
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

/// Skin of the [`NeighbourList`], in grain diameters (of the largest grain): its pairs reach
/// `alert + skin`. With 0.4 and a rebuild once a third of the grains have escaped, the paper
/// drum rebuilds 1–6 times in 100 steps at 2–12 rpm; with 0.2 and one in 16, 17–50 times.
pub const SKIN_DIAMETERS: f64 = 0.4;

/// A grain that has moved this fraction of the skin since the list was built has escaped it:
/// two grains that each moved less than half the skin (less a margin far above rounding) cannot
/// have come from beyond `alert + skin` to within `alert`.
const ESCAPE_AT: f64 = 0.45;

/// The list is rebuilt once more than one grain in this many has escaped it: an escaped grain
/// costs a search of its 9 cells, a rebuild a search of all.
const REBUILD_ESCAPED_PER: usize = 3;

/// The pairs within `alert + skin` of the positions it was built from, and those positions. Its
/// `candidate_pairs` are exactly [`CellGrid::candidate_pairs`]' for the same positions (the same
/// test on the same numbers, in the same (i, j) order), found by filtering the list, plus a grid
/// search around the grains that have moved too far since it was built (a flowing drum always
/// has some: a rebuild whenever any grain moved a tenth of a diameter came every step or two).
/// A full search cost ~7 % of a step of the slowly rolling paper drum; the detection stage went
/// from 1.5 to 0.8 ms a step there (benchmarks/README.md, fourteenth session).
#[derive(Debug, Default, Clone)]
pub struct NeighbourList {
    grid: CellGrid,
    pairs: Vec<(u32, u32)>,
    x: Vec<f64>,
    y: Vec<f64>,
    radius: Vec<f64>,
    alert: f64,
    skin: f64,
    /// The angle `turned` at the build.
    turned: f64,
    rebuilds: u64,
    /// Scratch: the grains that escaped, a flag per grain, and the pairs found around them.
    escaped: Vec<u32>,
    is_escaped: Vec<bool>,
    found: Vec<(u32, u32)>,
}

/// The candidate test, i < j: the grid search and the neighbour list both call it, so they
/// decide every pair on the same operations.
#[inline(always)]
fn within(x: &[f64], y: &[f64], radius: &[f64], alert: f64, i: usize, j: usize) -> bool {
    let (dx, dy) = (x[i] - x[j], y[i] - y[j]);
    let reach = radius[i] + radius[j] + alert;
    dx * dx + dy * dy < reach * reach
}

/// Escaped grains a thread searches around at a time.
const SEARCH_CHUNK: usize = 256;

/// Pairs of the list a thread filters at a time.
const MERGE_CHUNK: usize = 2048;

/// The pairs of `list` between grains that did not escape (`escaped` false) and that are
/// `within` alert, merged with `found` (sorted, and disjoint from them) into `out`, in order.
#[allow(clippy::too_many_arguments)]
fn merge_within(
    list: &[(u32, u32)],
    found: &[(u32, u32)],
    escaped: &[bool],
    x: &[f64],
    y: &[f64],
    radius: &[f64],
    alert: f64,
    out: &mut Vec<(u32, u32)>,
) {
    let mut found = found.iter().copied().peekable();
    for &(i, j) in list {
        if escaped[i as usize] || escaped[j as usize] {
            continue;
        }
        if within(x, y, radius, alert, i as usize, j as usize) {
            while let Some(f) = found.next_if(|&f| f < (i, j)) {
                out.push(f);
            }
            out.push((i, j));
        }
    }
    out.extend(found);
}

impl NeighbourList {
    /// Times the list was built by a full grid search.
    pub fn rebuilds(&self) -> u64 {
        self.rebuilds
    }

    /// Pairs (i, j), i < j, whose gap is below `alert`, sorted by (i, j), into `out`. `grid`
    /// holds these positions with cells of at least 2 r_max + alert; `skin` is the list's
    /// margin; `parallel` as for [`CellGrid::candidate_pairs`] (call inside the pool).
    ///
    /// `turned` is an angle (rad) by which the bed has turned about the origin, as a drum's
    /// axis turns it: a grain has moved as far as it is from its position at the build turned
    /// by the angle since. Distances do not change under a rotation, so the list holds whatever
    /// the angle (a wrong one only makes more grains escape); with the drum's, only the flowing
    /// layer does, not the whole turning bed.
    #[allow(clippy::too_many_arguments)]
    pub fn candidate_pairs(
        &mut self,
        grid: &CellGrid,
        x: &[f64],
        y: &[f64],
        radius: &[f64],
        max_radius: f64,
        alert: f64,
        skin: f64,
        turned: f64,
        parallel: bool,
        out: &mut Vec<(u32, u32)>,
    ) {
        if !self.find_escaped(x, y, radius, alert, skin, turned) {
            self.grid.build(x, y, 2.0 * max_radius + alert + skin);
            self.grid
                .candidate_pairs(x, y, radius, alert + skin, parallel, &mut self.pairs);
            self.x.clear();
            self.x.extend_from_slice(x);
            self.y.clear();
            self.y.extend_from_slice(y);
            self.radius.clear();
            self.radius.extend_from_slice(radius);
            (self.alert, self.skin, self.turned) = (alert, skin, turned);
            self.rebuilds += 1;
            self.escaped.clear();
        }
        // The escaped grains' pairs, from this step's grid; a pair of two escaped grains is
        // taken from its lower end.
        let flag = &mut self.is_escaped;
        flag.clear();
        flag.resize(x.len(), false);
        for &e in &self.escaped {
            flag[e as usize] = true;
        }
        let flag = &*flag;
        let search = |escaped: &[u32], found: &mut Vec<(u32, u32)>| {
            for &e in escaped {
                let e = e as usize;
                for &j in grid.slots_near(x[e], y[e]).flatten() {
                    let j = j as usize;
                    if j != e && !(flag[j] && j < e) {
                        let (i, j) = (e.min(j), e.max(j));
                        if within(x, y, radius, alert, i, j) {
                            found.push((i as u32, j as u32));
                        }
                    }
                }
            }
        };
        self.found.clear();
        if parallel && self.escaped.len() >= 2 * SEARCH_CHUNK {
            let pieces: Vec<Vec<(u32, u32)>> = self
                .escaped
                .par_chunks(SEARCH_CHUNK)
                .map(|chunk| {
                    let mut piece = Vec::with_capacity(3 * chunk.len());
                    search(chunk, &mut piece);
                    piece
                })
                .collect();
            for piece in pieces {
                self.found.extend_from_slice(&piece);
            }
        } else {
            search(&self.escaped, &mut self.found);
        }
        self.found.sort_unstable();
        let merge = |list: &[(u32, u32)], found: &[(u32, u32)], out: &mut Vec<(u32, u32)>| {
            merge_within(list, found, flag, x, y, radius, alert, out)
        };
        out.clear();
        if !parallel || self.pairs.len() < 2 * MERGE_CHUNK {
            merge(&self.pairs, &self.found, out);
            return;
        }
        // Chunks of the list, each with the found pairs that sort among its own: the pieces
        // follow one another in (i, j) order, so their concatenation is the serial merge.
        let (list, found) = (&self.pairs, &self.found);
        let pieces: Vec<Vec<(u32, u32)>> = list
            .par_chunks(MERGE_CHUNK)
            .enumerate()
            .map(|(k, chunk)| {
                let below = |p: &(u32, u32)| found.partition_point(|f| f < p);
                let start = if k == 0 { 0 } else { below(&chunk[0]) };
                let end = list.get((k + 1) * MERGE_CHUNK).map_or(found.len(), below);
                let mut piece = Vec::with_capacity(chunk.len());
                merge(chunk, &found[start..end], &mut piece);
                piece
            })
            .collect();
        for piece in pieces {
            out.extend_from_slice(&piece);
        }
    }

    /// Fills `escaped` with the grains that moved too far since the list was built; false if
    /// the list cannot serve: other grains, radii or alert, another skin, too many escaped, or
    /// positions that are not finite (then the full search does what it would have done).
    fn find_escaped(
        &mut self,
        x: &[f64],
        y: &[f64],
        radius: &[f64],
        alert: f64,
        skin: f64,
        turned: f64,
    ) -> bool {
        if x.len() != self.x.len()
            || self.alert != alert
            || self.skin != skin
            || radius != self.radius.as_slice()
        {
            return false;
        }
        let limit = (ESCAPE_AT * skin).powi(2);
        let (sin, cos) = (turned - self.turned).sin_cos();
        self.escaped.clear();
        for (k, ((x, y), (x0, y0))) in x.iter().zip(y).zip(self.x.iter().zip(&self.y)).enumerate() {
            let (dx, dy) = (x - (cos * x0 - sin * y0), y - (sin * x0 + cos * y0));
            let moved = dx * dx + dy * dy;
            if !moved.is_finite() {
                return false;
            }
            if moved > limit {
                self.escaped.push(k as u32);
            }
        }
        self.escaped.len() * REBUILD_ESCAPED_PER <= x.len()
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

    /// Over steps of a rigid turn of the bed about the origin, small random motion and a few
    /// grains jumping far, and a change of radius, the list gives exactly the grid search's
    /// pairs, told the turn or not; told it, it is rebuilt only now and then.
    #[test]
    fn the_neighbour_list_gives_the_grid_search_pairs() {
        let (mut x, mut y, mut r) = (Vec::new(), Vec::new(), Vec::new());
        let mut rnd = crate::test_rng::uniform(777);
        // Enough grains that the list is filtered in several chunks on the parallel path.
        for k in 0..4000 {
            x.push((k % 80) as f64 * 1.0e-3 + rnd() * 0.3e-3);
            y.push((k / 80) as f64 * 1.0e-3 + rnd() * 0.3e-3);
            r.push(0.45e-3 + 0.05e-3 * rnd());
        }
        let (alert, max_r) = (0.05e-3, 0.5e-3);
        let list_pairs = |list: &mut NeighbourList,
                          grid: &CellGrid,
                          [x, y, r]: [&[f64]; 3],
                          turned: f64,
                          parallel: bool| {
            let skin = SKIN_DIAMETERS * 2.0 * max_r;
            let mut out = Vec::new();
            list.candidate_pairs(
                grid, x, y, r, max_r, alert, skin, turned, parallel, &mut out,
            );
            out
        };
        // 5 mrad a step moves the far grains 0.3 mm, more than the 0.18 mm that escapes.
        let turn = 5.0e-3f64;
        let mut grid = CellGrid::default();
        let (mut told, mut untold) = (NeighbourList::default(), NeighbourList::default());
        let mut searched = Vec::new();
        let (mut escaped_steps, mut searched_in_chunks) = (0, 0);
        for step in 0..60 {
            let (sin, cos) = turn.sin_cos();
            for k in 0..x.len() {
                (x[k], y[k]) = (cos * x[k] - sin * y[k], sin * x[k] + cos * y[k]);
                x[k] += (rnd() - 0.5) * 0.02e-3;
                y[k] += (rnd() - 0.5) * 0.02e-3;
            }
            // Some grains fly: more than half the skin in one step.
            for _ in 0..40 {
                let k = (rnd() * x.len() as f64) as usize;
                x[k] += 0.3e-3 * (rnd() - 0.5);
                y[k] -= 0.4e-3;
            }
            if step == 50 {
                r[7] *= 1.1;
            }
            grid.build(&x, &y, 2.0 * max_r + alert);
            grid.candidate_pairs(&x, &y, &r, alert, false, &mut searched);
            let turned = turn * (step + 1) as f64;
            for (list, turned) in [(&mut told, turned), (&mut untold, 0.0)] {
                let listed = list_pairs(list, &grid, [&x, &y, &r], turned, step % 2 == 0);
                assert_eq!(listed, searched, "step {step}");
            }
            escaped_steps += usize::from(!told.escaped.is_empty());
            searched_in_chunks +=
                usize::from(step % 2 == 0 && told.escaped.len() >= 2 * SEARCH_CHUNK);
        }
        assert!(searched.len() > 1000, "{}", searched.len());
        assert!(told.pairs.len() > 4 * MERGE_CHUNK, "{}", told.pairs.len());
        assert!(escaped_steps > 30, "{escaped_steps}");
        assert!(searched_in_chunks > 5, "{searched_in_chunks}");
        assert!((3..20).contains(&told.rebuilds()), "{}", told.rebuilds());
        assert!(untold.rebuilds() > 40, "{}", untold.rebuilds());
        // Positions that are not finite: the full search, whose pairs skip the grain.
        x[3] = f64::NAN;
        grid.build(&x, &y, 2.0 * max_r + alert);
        grid.candidate_pairs(&x, &y, &r, alert, false, &mut searched);
        let before = told.rebuilds();
        let listed = list_pairs(&mut told, &grid, [&x, &y, &r], 0.12, false);
        assert_eq!((listed == searched, told.rebuilds()), (true, before + 1));
    }
}
