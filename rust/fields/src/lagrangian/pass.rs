//! The Lagrangian pass of a run: its grains files streamed frame by frame (one chunk of a row
//! group, the frame being assembled and the previous frame in memory), the affine fit of every
//! consecutive frame pair, δ_L accumulated and reset per grain, and both binned into the cells of
//! the analysis frame. The rules are python/drumrheo/fields/lagrangian.py's docstring; the numpy
//! `run_pass` of lagrangian_reference.py is the same loop, statement for statement.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use super::affine::{affine_step, AffineScratch, GrainFit};
use crate::dense_grid::{DenseGrid, MAX_GRID_CELLS};
use crate::field_sums::KernelError;
use crate::row_group_columns::{Chunk, ColumnSpec, Kind, ProjectedFile};

type Result<T> = std::result::Result<T, KernelError>;

/// What the pass needs besides the files (lengths in mean diameters unless stated).
#[derive(Debug, Clone)]
pub struct LagrangianParams {
    /// the length unit, m
    pub mean_diameter: f64,
    /// the analysis frame's axes in the lab frame (unit vectors)
    pub e_x: [f64; 2],
    pub e_z: [f64; 2],
    /// cell side
    pub cell: f64,
    /// cells −half … half along each axis of the analysis frame
    pub half: i32,
    /// 1 (study) or 2 (jop): the increment is factor × |dev sym F|
    pub factor: f64,
    /// neighbour radius of the fit
    pub cutoff: f64,
    pub min_neighbours: u32,
}

/// One run: its grains files in part order and W, the frame pairs after which δ_L is binned.
#[derive(Debug, Clone)]
pub struct RunJob {
    pub run: i64,
    pub files: Vec<PathBuf>,
    pub window: usize,
}

/// The per-cell sums of a cell: grain-frames with a δ_L and their sum, fits with a D²_min (at
/// the grain's first-frame cell) and their sum.
pub const LAGRANGIAN_SLOTS: [&str; 4] = ["n_l", "s_l", "n_d", "s_d"];

/// The sums of one run over the touched cells, in (ix, iz) order, and the grain-rows read.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSums {
    pub run: i64,
    pub rows: u64,
    pub cells: Vec<(i32, i32, [f64; 4])>,
}

const FRAME: ColumnSpec = ColumnSpec {
    name: "frame",
    kind: Kind::U32,
};
const fn f64_column(name: &'static str) -> ColumnSpec {
    ColumnSpec {
        name,
        kind: Kind::F64,
    }
}
const COLUMNS: [ColumnSpec; 5] = [
    FRAME,
    f64_column("x"),
    f64_column("y"),
    f64_column("vx"),
    f64_column("vy"),
];
const GRAIN: ColumnSpec = ColumnSpec {
    name: "grain",
    kind: Kind::U32,
};

/// The rows of one frame as read (ids −1 where the file has no `grain` column).
#[derive(Debug, Default)]
struct FrameRows {
    frame: u32,
    id: Vec<i64>,
    x: Vec<f64>,
    y: Vec<f64>,
    vx: Vec<f64>,
    vy: Vec<f64>,
}

impl FrameRows {
    fn clear(&mut self) {
        self.id.clear();
        self.x.clear();
        self.y.clear();
        self.vx.clear();
        self.vy.clear();
    }

    fn extend(&mut self, chunk: &Chunk, has_id: bool, rows: std::ops::Range<usize>) {
        match has_id {
            true => {
                let id = &chunk.u32(5)[rows.clone()];
                self.id.extend(id.iter().map(|&i| i64::from(i)));
            }
            false => self.id.extend(rows.clone().map(|_| -1)),
        }
        self.x.extend_from_slice(&chunk.f64(1)[rows.clone()]);
        self.y.extend_from_slice(&chunk.f64(2)[rows.clone()]);
        self.vx.extend_from_slice(&chunk.f64(3)[rows.clone()]);
        self.vy.extend_from_slice(&chunk.f64(4)[rows]);
    }
}

/// A processed frame: ids, positions in d and cells (ix, iz), in id order.
#[derive(Debug, Default)]
struct Frame {
    frame: u32,
    id: Vec<i64>,
    p: Vec<[f64; 2]>,
    cell: Vec<[i32; 2]>,
}

/// The state of a run between frames.
struct RunPass<'a> {
    params: &'a LagrangianParams,
    window: usize,
    /// the run's directory, for messages
    place: String,
    /// additions, n_l, s_l, n_d, s_d per cell (ix, iz), on the box of the cells touched: the
    /// half-drum's ~10⁴ cells stay in cache, where the box of ±half (4× the drum's diameter
    /// squared) would not
    grid: DenseGrid<5>,
    acc: Vec<f64>,
    seen: Vec<bool>,
    was_flowing: Vec<bool>,
    flowing: Vec<bool>,
    prev: Option<Frame>,
    cur: Frame,
    order: Vec<usize>,
    pairs_done: usize,
    rows: u64,
    scratch: AffineScratch,
    fits: Vec<GrainFit>,
}

impl<'a> RunPass<'a> {
    fn new(params: &'a LagrangianParams, job: &RunJob) -> Self {
        let place = job
            .files
            .first()
            .and_then(|f| f.parent())
            .map(|d| d.display().to_string())
            .unwrap_or_default();
        RunPass {
            params,
            window: job.window,
            place,
            grid: DenseGrid::default(),
            acc: Vec::new(),
            seen: Vec::new(),
            was_flowing: Vec::new(),
            flowing: Vec::new(),
            prev: None,
            cur: Frame::default(),
            order: Vec::new(),
            pairs_done: 0,
            rows: 0,
            scratch: AffineScratch::default(),
            fits: Vec::new(),
        }
    }

    /// Positions, cells and the flowing flag of a frame's rows, in id order.
    fn load(&mut self, rows: &FrameRows) -> Result<()> {
        let par = self.params;
        let n = rows.id.len();
        self.order.clear();
        self.order.extend(0..n);
        // the rows come in id order from the recorder; others are put in it (a stable sort:
        // repeated ids keep their row order, and then differ from the previous frame's)
        if n > 0 && rows.id[0] >= 0 && rows.id.windows(2).any(|w| w[1] <= w[0]) {
            self.order.sort_by_key(|&k| rows.id[k]);
        }
        let f = &mut self.cur;
        f.frame = rows.frame;
        f.id.clear();
        f.p.clear();
        f.cell.clear();
        self.flowing.clear();
        let (d, h) = (par.mean_diameter, par.half);
        let (mut lo, mut hi) = ([i32::MAX; 2], [i32::MIN; 2]);
        for &k in &self.order {
            let p = [rows.x[k] / d, rows.y[k] / d];
            if !(p[0].is_finite() && p[1].is_finite()) {
                return Err(KernelError(format!(
                    "{}: frame {}: a non-finite grain position (x, y must be finite)",
                    self.place, rows.frame
                )));
            }
            let xa = p[0] * par.e_x[0] + p[1] * par.e_x[1];
            let za = p[0] * par.e_z[0] + p[1] * par.e_z[1];
            let (ix, iz) = (floor(xa / par.cell + 0.5), floor(za / par.cell + 0.5));
            let h64 = u64::from(h.unsigned_abs());
            if ix.unsigned_abs() > h64 || iz.unsigned_abs() > h64 {
                return Err(KernelError(format!(
                    "{}: grain centres beyond {} d of the drum centre (positions must be \
                     centred on the drum)",
                    self.place,
                    f64::from(h) * par.cell
                )));
            }
            // |ix|, |iz| ≤ half < 2³⁰ (check_params)
            let c = [ix as i32, iz as i32];
            for a in 0..2 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
            f.cell.push(c);
            f.id.push(rows.id[k]);
            f.p.push(p);
            // moving downhill in the lab frame: above the interface z₀
            self.flowing
                .push(rows.vx[k] * par.e_x[0] + rows.vy[k] * par.e_x[1] > 0.0);
        }
        self.rows += n as u64;
        self.grid
            .cover(lo[0], hi[0], lo[1], hi[1])
            .map_err(|e| KernelError(format!("{}: {e}", self.place)))
    }

    /// One frame: the fit of the pair (previous → this), δ_L and the binning.
    fn frame(&mut self, rows: &FrameRows) -> Result<()> {
        self.load(rows)?;
        let n = self.cur.id.len();
        match &self.prev {
            None => {
                self.acc = vec![0.0; n];
                self.seen = vec![false; n];
                self.was_flowing = vec![false; n];
            }
            Some(prev) => {
                if prev.id != self.cur.id {
                    return Err(KernelError(format!(
                        "{}: frames {} and {} hold different grains (the Lagrangian pass \
                         follows every grain)",
                        self.place, prev.frame, self.cur.frame
                    )));
                }
                let par = self.params;
                affine_step(
                    &prev.p,
                    &self.cur.p,
                    par.cutoff,
                    par.min_neighbours,
                    &mut self.scratch,
                    &mut self.fits,
                );
                for ((fit, &[i, j]), (acc, &was)) in self
                    .fits
                    .iter()
                    .zip(&prev.cell)
                    .zip(self.acc.iter_mut().zip(&self.was_flowing))
                {
                    if fit.ok {
                        let k = self.grid.index(i, j);
                        let c = &mut self.grid.cells_mut()[k];
                        c[0] += 1.0;
                        c[3] += 1.0;
                        c[4] += fit.d2min;
                    }
                    // the step in which a grain leaves the flow is mostly flow: not counted
                    if !was {
                        *acc += fit.increment(par.factor);
                    }
                }
                self.pairs_done += 1;
            }
        }
        // in the flow δ_L restarts; only grains seen to leave the flow have a known δ_L
        for k in 0..n {
            if self.flowing[k] {
                self.acc[k] = 0.0;
                self.seen[k] = true;
            }
        }
        std::mem::swap(&mut self.was_flowing, &mut self.flowing);
        if self.prev.is_some() && self.pairs_done >= self.window {
            for k in 0..n {
                if self.seen[k] {
                    let [i, j] = self.cur.cell[k];
                    let at = self.grid.index(i, j);
                    let c = &mut self.grid.cells_mut()[at];
                    c[0] += 1.0;
                    c[1] += 1.0;
                    c[2] += self.acc[k];
                }
            }
        }
        let spent = self.prev.replace(std::mem::take(&mut self.cur));
        self.cur = spent.unwrap_or_default();
        Ok(())
    }

    fn finish(self, run: i64) -> RunSums {
        let cells = self
            .grid
            .touched()
            .map(|(i, j, c)| (i, j, [c[1], c[2], c[3], c[4]]))
            .collect();
        RunSums {
            run,
            rows: self.rows,
            cells,
        }
    }
}

/// ⌊v⌋ for a finite v (saturating beyond ±2⁶³, which the grid check then refuses): exact, as
/// numpy's `floor`, and inline where `f64::floor` is a libm call on the baseline x86-64 target.
#[inline(always)]
fn floor(v: f64) -> i64 {
    let t = v as i64;
    if (t as f64) > v {
        t.saturating_sub(1)
    } else {
        t
    }
}

fn err_at(path: &Path, what: impl std::fmt::Display) -> KernelError {
    KernelError(format!("{}: {what}", path.display()))
}

/// Opens a grains file with the pass' columns, `grain` too when the file has it.
fn open(path: &Path) -> Result<(ProjectedFile, bool)> {
    let pf = ProjectedFile::open(path, &COLUMNS).map_err(|e| err_at(path, e))?;
    let top = pf.meta.file_metadata().schema_descr().root_schema();
    if !top.get_fields().iter().any(|f| f.name() == GRAIN.name) {
        return Ok((pf, false));
    }
    let mut specs = COLUMNS.to_vec();
    specs.push(GRAIN);
    let pf = ProjectedFile::open(path, &specs).map_err(|e| err_at(path, e))?;
    Ok((pf, true))
}

/// The pass over one run; `stop` (Ctrl-C) is looked at between frames.
pub fn run_sums(job: &RunJob, params: &LagrangianParams, stop: &AtomicBool) -> Result<RunSums> {
    let mut pass = RunPass::new(params, job);
    let mut rows = FrameRows::default();
    let mut started = false;
    for path in &job.files {
        let (pf, has_id) = open(path)?;
        let file = File::open(path).map_err(|e| err_at(path, format!("cannot open ({e})")))?;
        for g in 0..pf.num_row_groups() {
            // an error of the pass (not of the reading) is kept whole, not prefixed by the file
            let mut failed: Option<KernelError> = None;
            let read = pf.read_row_group(&file, g, |chunk| {
                let frame = chunk.u32(0);
                let mut s = 0;
                while s < chunk.len() {
                    let f = frame[s];
                    let e = s + frame[s..].iter().take_while(|&&g| g == f).count();
                    if started && f != rows.frame {
                        if f < rows.frame {
                            return Err("frames out of order (the Lagrangian pass needs each \
                                        run's grain rows in nondecreasing frame order)"
                                .into());
                        }
                        if stop.load(Ordering::Relaxed) {
                            failed = Some(KernelError("interrupted".into()));
                            return Err(String::new());
                        }
                        if let Err(e) = pass.frame(&rows) {
                            failed = Some(e);
                            return Err(String::new());
                        }
                        rows.clear();
                    }
                    started = true;
                    rows.frame = f;
                    rows.extend(chunk, has_id, s..e);
                    s = e;
                }
                Ok(())
            });
            if let Some(e) = failed {
                return Err(e);
            }
            read.map_err(|e| err_at(path, e))?;
        }
    }
    if started {
        pass.frame(&rows)?;
    }
    Ok(pass.finish(job.run))
}

/// Checks the parameters: one line naming the one at fault.
pub fn check_params(p: &LagrangianParams) -> Result<()> {
    let positive = |name: &str, v: f64| {
        if v > 0.0 && v.is_finite() {
            Ok(())
        } else {
            Err(KernelError(format!(
                "{name} = {v}: expected a finite value > 0"
            )))
        }
    };
    positive("mean_diameter", p.mean_diameter)?;
    positive("cell", p.cell)?;
    positive("cutoff", p.cutoff)?;
    positive("factor", p.factor)?;
    let cells = (2 * i64::from(p.half) + 1).pow(2);
    if p.half < 0 || cells > MAX_GRID_CELLS as i64 {
        return Err(KernelError(format!(
            "half = {}: expected 0 … {} (cells per axis 2 half + 1)",
            p.half,
            ((MAX_GRID_CELLS as f64).sqrt() as i64 - 1) / 2
        )));
    }
    for (name, e) in [("e_x", p.e_x), ("e_z", p.e_z)] {
        if !(e[0].is_finite() && e[1].is_finite()) {
            return Err(KernelError(format!(
                "{name} = {e:?}: expected finite components"
            )));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> LagrangianParams {
        LagrangianParams {
            mean_diameter: 3.3e-3,
            e_x: [1.0, 0.0],
            e_z: [0.0, 1.0],
            cell: 1.0,
            half: 140,
            factor: 1.0,
            cutoff: 1.5,
            min_neighbours: 3,
        }
    }

    #[test]
    fn bad_parameters_are_named() {
        let mut p = params();
        p.cell = 0.0;
        assert!(check_params(&p).unwrap_err().0.starts_with("cell = 0"));
        let mut p = params();
        p.half = 5000;
        assert!(check_params(&p).unwrap_err().0.starts_with("half = 5000"));
        let mut p = params();
        p.e_z = [f64::NAN, 1.0];
        assert!(check_params(&p).unwrap_err().0.starts_with("e_z"));
        assert!(check_params(&params()).is_ok());
    }

    /// A missing file fails with its path, whichever run it is in; the runs before it are not
    /// reported instead.
    #[test]
    fn a_missing_file_is_named() {
        let job = |run, name: &str| RunJob {
            run,
            files: vec![PathBuf::from(name)],
            window: 1,
        };
        let jobs = [
            job(0, "/nonexistent/a.parquet"),
            job(1, "/nonexistent/b.parquet"),
        ];
        let err = super::super::lagrangian_sums(&jobs, &params(), 2, &mut || true).unwrap_err();
        assert!(
            err.0.starts_with("/nonexistent/a.parquet: cannot open"),
            "{err}"
        );
    }

    #[test]
    fn floor_is_exact() {
        for v in [
            -2.5,
            -2.0,
            -1e-300,
            -0.0,
            0.0,
            0.5,
            1.0 - 1e-16,
            3.0,
            1e15 + 0.5,
        ] {
            assert_eq!(floor(v), v.floor() as i64, "{v}");
        }
        // saturating far out, where the grid check refuses the grain
        assert_eq!(floor(-1e300), i64::MIN);
        assert_eq!(floor(1e300), i64::MAX);
    }
}
