//! The compiled accumulate kernel of the analysis: the row-level work of both passes of
//! `drumrheo.fields` (the surface pass and the field-sums pass), reading the grains Parquet files
//! itself and returning additive sums per cell. The polars expressions of `fields.py` stay the
//! reference implementation; this module computes, row for row, the same formulas in the same
//! floating-point order, so the two agree to the round-off of the summation order.
//!
//! Why a kernel: polars pays ~1.5 ns per elementwise pass over a column, and the exact
//! disk–cell overlap needs some forty of them, plus a hash group-by; here a row is one loop
//! iteration that adds into a dense cell grid (~2 acos a row: an edge farther than the radius
//! gives a zero segment without one).
//!
//! Work items are (file, row group) pairs. Each item decodes only the columns it needs
//! (projection) into its own partial sums on a dense grid covering the cells it touched; the
//! partials are merged into the result sequentially, in item index order. Items are computed in
//! parallel (rayon) in windows of a few per thread, so memory holds a window of partial grids
//! (cells, not rows), and the result is bit-identical whatever the number of threads: every item
//! starts from zero and the merge order is fixed.
//!
//! Validation of the files (the `drumrheo` metadata, column names and types) happens in Python
//! (`drumrheo.dataset`) before this runs; the checks here are a second line that names the file
//! and the column, never a panic.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, UInt32Type};
use arrow_array::{Array, ArrowPrimitiveType, PrimitiveArray, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
};
use parquet::arrow::ProjectionMask;
use rayon::prelude::*;

/// A failure of the kernel, naming the file (and the column when one is at fault).
#[derive(Debug, Clone, PartialEq)]
pub struct KernelError(pub String);

impl fmt::Display for KernelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for KernelError {}

type Result<T> = std::result::Result<T, KernelError>;

fn err_at(path: &Path, what: impl fmt::Display) -> KernelError {
    KernelError(format!("{}: {what}", path.display()))
}

/// One grains file and the run it belongs to (from its hive partition).
#[derive(Debug, Clone)]
pub struct GrainsFile {
    pub path: PathBuf,
    pub run: i64,
}

// --- the dense cell grid ------------------------------------------------------------------------

/// Largest number of cells one grid may span (a guard against a stray grain far away, which would
/// otherwise make the dense box huge); the paper drum needs ~10⁴.
pub const MAX_GRID_CELLS: usize = 1 << 22;
/// Cells added around the box when it grows, so that it grows a few times only.
const GROW_MARGIN: i32 = 8;

/// Sums of N slots per cell (i, j) on a dense box that grows to the cells touched; slot 0 is the
/// number of rows (a cell with slot 0 = 0 was never touched).
#[derive(Debug, Clone)]
pub struct CellGrid<const N: usize> {
    i0: i32,
    j0: i32,
    ni: usize,
    nj: usize,
    cells: Vec<[f64; N]>,
}

impl<const N: usize> Default for CellGrid<N> {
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

impl<const N: usize> CellGrid<N> {
    /// The slots of cell (i, j), growing the box if needed.
    #[inline]
    fn at(&mut self, i: i32, j: i32) -> std::result::Result<&mut [f64; N], String> {
        let a = (i as i64 - self.i0 as i64) as u64;
        let b = (j as i64 - self.j0 as i64) as u64;
        if a >= self.ni as u64 || b >= self.nj as u64 {
            self.grow(i, i, j, j)?;
            return self.at(i, j);
        }
        Ok(&mut self.cells[a as usize * self.nj + b as usize])
    }

    fn grow(
        &mut self,
        imin: i32,
        imax: i32,
        jmin: i32,
        jmax: i32,
    ) -> std::result::Result<(), String> {
        let (mut lo_i, mut hi_i, mut lo_j, mut hi_j) =
            (imin as i64, imax as i64, jmin as i64, jmax as i64);
        if self.ni > 0 {
            let (oi1, oj1) = (
                self.i0 as i64 + self.ni as i64 - 1,
                self.j0 as i64 + self.nj as i64 - 1,
            );
            let m = GROW_MARGIN as i64;
            lo_i = if lo_i < self.i0 as i64 {
                lo_i - m
            } else {
                self.i0 as i64
            };
            hi_i = if hi_i > oi1 { hi_i + m } else { oi1 };
            lo_j = if lo_j < self.j0 as i64 {
                lo_j - m
            } else {
                self.j0 as i64
            };
            hi_j = if hi_j > oj1 { hi_j + m } else { oj1 };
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
        let mut cells = vec![[0.0; N]; ni * nj];
        for a in 0..self.ni {
            let i = self.i0 as i64 + a as i64;
            let row = (i - lo_i) as usize * nj + (self.j0 as i64 - lo_j) as usize;
            cells[row..row + self.nj].copy_from_slice(&self.cells[a * self.nj..(a + 1) * self.nj]);
        }
        self.i0 = lo_i as i32;
        self.j0 = lo_j as i32;
        self.ni = ni;
        self.nj = nj;
        self.cells = cells;
        Ok(())
    }

    /// Merges `other` into self: `combine(mine, theirs)` for every touched cell of `other`.
    fn merge(
        &mut self,
        other: &CellGrid<N>,
        combine: impl Fn(&mut [f64; N], &[f64; N]),
    ) -> std::result::Result<(), String> {
        if other.ni == 0 {
            return Ok(());
        }
        let (i1, j1) = (
            other.i0 + (other.ni - 1) as i32,
            other.j0 + (other.nj - 1) as i32,
        );
        for (i, j) in [(other.i0, other.j0), (i1, j1)] {
            self.at(i, j)?;
        }
        for a in 0..other.ni {
            for b in 0..other.nj {
                let theirs = &other.cells[a * other.nj + b];
                if theirs[0] > 0.0 {
                    let mine = self.at(other.i0 + a as i32, other.j0 + b as i32)?;
                    combine(mine, theirs);
                }
            }
        }
        Ok(())
    }

    /// The touched cells, (i, j, slots), i-major.
    pub fn touched(&self) -> impl Iterator<Item = (i32, i32, &[f64; N])> + '_ {
        self.cells.iter().enumerate().filter_map(move |(k, s)| {
            (s[0] > 0.0).then(|| {
                (
                    self.i0 + (k / self.nj) as i32,
                    self.j0 + (k % self.nj) as i32,
                    s,
                )
            })
        })
    }
}

fn add_slots<const N: usize>(mine: &mut [f64; N], theirs: &[f64; N]) {
    for (m, t) in mine.iter_mut().zip(theirs) {
        *m += *t;
    }
}

// --- exact disk–cell overlap ------------------------------------------------------------------

/// g(u) = acos u − u √(1 − u²) for u = clip(h/r, 0, 1): the segment beyond an edge at distance
/// h is r² g(u) (fields.py `_overlap_columns`). g(1) = 0 exactly, so no acos is needed there.
#[inline]
fn seg_g(u: f64, uu: f64) -> f64 {
    if u < 1.0 {
        u.acos() - u * (1.0 - uu).sqrt()
    } else {
        0.0
    }
}

/// The eight overlap primitives (segments l, r, d, u; corners ld, lu, rd, ru), in units of the
/// cell coordinates squared, of a disk of radius `r` centred at (x, z) in the cell whose float
/// indices are (ixf, izf) on a grid of side `cell`. Same operations, same order as fields.py.
#[inline]
pub fn overlap_primitives(x: f64, z: f64, r: f64, ixf: f64, izf: f64, cell: f64) -> [f64; 8] {
    let h = [
        x - (ixf - 0.5) * cell,
        (ixf + 0.5) * cell - x,
        z - (izf - 0.5) * cell,
        (izf + 0.5) * cell - z,
    ];
    let r2 = r * r;
    let mut u = [0.0; 4];
    let mut uu = [0.0; 4];
    let mut g = [0.0; 4];
    for s in 0..4 {
        u[s] = (h[s] / r).clamp(0.0, 1.0);
        uu[s] = u[s] * u[s];
        g[s] = seg_g(u[s], uu[s]);
    }
    let corner = |a: usize, b: usize| {
        if uu[a] + uu[b] < 1.0 {
            r2 * (0.5 * (g[a] + g[b]) + (u[a] * u[b] - std::f64::consts::FRAC_PI_4))
        } else {
            0.0
        }
    };
    [
        r2 * g[0],
        r2 * g[1],
        r2 * g[2],
        r2 * g[3],
        corner(0, 2),
        corner(0, 3),
        corner(1, 2),
        corner(1, 3),
    ]
}

/// The nine overlap areas (offsets −1, 0, 1 in i and j, index (di + 1) · 3 + (dj + 1)) from the
/// primitives, the way fields.py `spread_overlaps` distributes them. They add up to π r².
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

// --- reading --------------------------------------------------------------------------------

struct OpenFile {
    meta: ArrowReaderMetadata,
    mask: ProjectionMask,
}

/// Footer of one file, with the projection to `columns` (each checked for presence and type).
fn open(path: &Path, columns: &[(&str, DataType)]) -> Result<OpenFile> {
    let file = File::open(path).map_err(|e| err_at(path, format!("cannot open ({e})")))?;
    let meta = ArrowReaderMetadata::load(&file, ArrowReaderOptions::new())
        .map_err(|e| err_at(path, format!("not a readable Parquet file ({e})")))?;
    let schema = meta.schema().clone();
    let mut roots = Vec::with_capacity(columns.len());
    for (name, ty) in columns {
        let k = schema.index_of(name).map_err(|_| {
            err_at(
                path,
                format!("no column '{name}' (a grains table needs it)"),
            )
        })?;
        let got = schema.field(k).data_type();
        if got != ty {
            return Err(err_at(
                path,
                format!("column '{name}' has type {got}, expected {ty}"),
            ));
        }
        roots.push(k);
    }
    let mask = ProjectionMask::roots(meta.parquet_schema(), roots);
    Ok(OpenFile { meta, mask })
}

/// Decodes one row group (projected) and hands each batch to `f`.
fn read_row_group(
    path: &Path,
    of: &OpenFile,
    row_group: usize,
    mut f: impl FnMut(&RecordBatch) -> Result<()>,
) -> Result<()> {
    let file = File::open(path).map_err(|e| err_at(path, format!("cannot open ({e})")))?;
    let rows = of.meta.metadata().row_group(row_group).num_rows().max(1) as usize;
    let reader = ParquetRecordBatchReaderBuilder::new_with_metadata(file, of.meta.clone())
        .with_projection(of.mask.clone())
        .with_row_groups(vec![row_group])
        .with_batch_size(rows.min(1 << 20))
        .build()
        .map_err(|e| err_at(path, format!("row group {row_group}: {e}")))?;
    for batch in reader {
        let batch = batch.map_err(|e| err_at(path, format!("row group {row_group}: {e}")))?;
        f(&batch)?;
    }
    Ok(())
}

fn column<'a, T: ArrowPrimitiveType>(
    path: &Path,
    batch: &'a RecordBatch,
    name: &str,
) -> Result<&'a [T::Native]> {
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| err_at(path, format!("no column '{name}'")))?;
    let arr: &PrimitiveArray<T> = col.as_primitive_opt::<T>().ok_or_else(|| {
        err_at(
            path,
            format!("column '{name}' has type {}", col.data_type()),
        )
    })?;
    if arr.null_count() > 0 {
        return Err(err_at(
            path,
            format!("column '{name}' has {} null value(s)", arr.null_count()),
        ));
    }
    Ok(arr.values())
}

/// (file index, row group) of every row group of every file, in file order.
fn work_items(opened: &[OpenFile]) -> Vec<(usize, usize)> {
    opened
        .iter()
        .enumerate()
        .flat_map(|(k, of)| (0..of.meta.metadata().num_row_groups()).map(move |g| (k, g)))
        .collect()
}

/// Runs `work` over `items` on `threads` threads (0: all cores), in windows, and merges each
/// result in item order with `merge`; `keep_going` is asked between windows (Ctrl-C).
fn for_each_in_order<T: Send>(
    items: &[(usize, usize)],
    threads: usize,
    work: impl Fn((usize, usize)) -> Result<T> + Sync,
    mut merge: impl FnMut(T) -> Result<()>,
    keep_going: &mut dyn FnMut() -> bool,
) -> Result<()> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| KernelError(format!("cannot start the thread pool ({e})")))?;
    let window = 4 * pool.current_num_threads().max(1);
    for chunk in items.chunks(window) {
        let parts: Vec<Result<T>> = pool.install(|| chunk.par_iter().map(|&it| work(it)).collect());
        for part in parts {
            merge(part?)?;
        }
        if !keep_going() {
            return Err(KernelError("interrupted".into()));
        }
    }
    Ok(())
}

// --- the surface pass -------------------------------------------------------------------------

/// Slots of the surface grid: rows, Σ r², Σ r² x, Σ r² y, max r (m; lab cells of side d).
pub const SURFACE_SLOTS: usize = 5;

/// The surface pass of one speed: distinct frames per run and the lab grid of side d.
#[derive(Debug, Clone, Default)]
pub struct SurfaceSums {
    pub frames: BTreeMap<i64, usize>,
    pub grid: CellGrid<SURFACE_SLOTS>,
}

struct SurfacePart {
    run: i64,
    frames: Vec<u32>,
    grid: CellGrid<SURFACE_SLOTS>,
}

fn surface_item(path: &Path, run: i64, of: &OpenFile, rg: usize, d: f64) -> Result<SurfacePart> {
    let mut part = SurfacePart {
        run,
        frames: Vec::new(),
        grid: CellGrid::default(),
    };
    read_row_group(path, of, rg, |batch| {
        let frame = column::<UInt32Type>(path, batch, "frame")?;
        let radius = column::<Float32Type>(path, batch, "radius")?;
        let x = column::<Float64Type>(path, batch, "x")?;
        let y = column::<Float64Type>(path, batch, "y")?;
        let mut last = None;
        for &f in frame {
            if last != Some(f) {
                part.frames.push(f);
                last = Some(f);
            }
        }
        for k in 0..x.len() {
            let (xk, yk) = (x[k], y[k]);
            let jx = cell_index(xk / d, path, xk, yk)?;
            let jy = cell_index(yk / d, path, xk, yk)?;
            let rf = radius[k];
            let r = rf as f64;
            let r2 = r * r;
            let s = part.grid.at(jx, jy).map_err(|e| err_at(path, e))?;
            s[0] += 1.0;
            s[1] += r2;
            s[2] += r2 * xk;
            s[3] += r2 * yk;
            s[4] = s[4].max(rf as f64);
        }
        Ok(())
    })?;
    part.frames.sort_unstable();
    part.frames.dedup();
    Ok(part)
}

/// floor(v + 0.5) as a cell index, or an error naming the grain's position.
#[inline]
fn cell_index(v: f64, path: &Path, x: f64, y: f64) -> Result<i32> {
    let f = (v + 0.5).floor();
    if f.abs() < 1.0e9 {
        Ok(f as i32)
    } else {
        Err(err_at(
            path,
            format!("column 'x'/'y': grain centre ({x}, {y}) is not finite or out of range"),
        ))
    }
}

/// The surface pass (fields.py `_surface_pass`): columns frame, radius, x, y.
pub fn surface_sums(
    files: &[GrainsFile],
    mean_diameter: f64,
    threads: usize,
    keep_going: &mut dyn FnMut() -> bool,
) -> Result<SurfaceSums> {
    let columns = [
        ("frame", DataType::UInt32),
        ("radius", DataType::Float32),
        ("x", DataType::Float64),
        ("y", DataType::Float64),
    ];
    let opened = open_all(files, &columns, threads)?;
    let items = work_items(&opened);
    let mut out = SurfaceSums::default();
    let mut frames: BTreeMap<i64, BTreeSet<u32>> = BTreeMap::new();
    for f in files {
        frames.entry(f.run).or_default();
    }
    for_each_in_order(
        &items,
        threads,
        |(k, rg)| surface_item(&files[k].path, files[k].run, &opened[k], rg, mean_diameter),
        |part| {
            frames.entry(part.run).or_default().extend(part.frames);
            out.grid
                .merge(&part.grid, |m, t| {
                    for s in 0..4 {
                        m[s] += t[s];
                    }
                    m[4] = m[4].max(t[4]);
                })
                .map_err(KernelError)
        },
        keep_going,
    )?;
    out.frames = frames.into_iter().map(|(r, s)| (r, s.len())).collect();
    Ok(out)
}

fn open_all(
    files: &[GrainsFile],
    columns: &[(&str, DataType)],
    threads: usize,
) -> Result<Vec<OpenFile>> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| KernelError(format!("cannot start the thread pool ({e})")))?;
    pool.install(|| files.par_iter().map(|f| open(&f.path, columns)).collect())
}

// --- the field pass ---------------------------------------------------------------------------

/// Slots of the field grid, the raw sums of fields.py (`_RAW_COLUMNS` then `OVERLAP_COLUMNS`).
pub const FIELD_SLOTS: [&str; 21] = [
    "n", "r2", "r2_wx", "r2_wy", "r2_vx", "r2_vy", "r2_wx_wx", "r2_wx_wy", "r2_wy_wy", "sxx",
    "sxy", "syx", "syy", "seg_l", "seg_r", "seg_d", "seg_u", "k_ld", "k_lu", "k_rd", "k_ru",
];
pub const N_FIELD: usize = FIELD_SLOTS.len();

/// What the field pass of one speed needs (fields.py `field_sums_query`).
#[derive(Debug, Clone, Copy)]
pub struct FieldParams {
    /// m
    pub mean_diameter: f64,
    /// rad/s, counter-clockwise positive
    pub omega: f64,
    /// the analysis frame's unit vectors in lab components
    pub e_x: [f64; 2],
    pub e_z: [f64; 2],
    /// cell side in mean diameters
    pub cell: f64,
    /// exact disk–cell overlaps (else the eight overlap slots stay zero)
    pub exact: bool,
}

/// Raw sums per (run, ix, iz).
pub type FieldSums = BTreeMap<i64, CellGrid<N_FIELD>>;

fn field_item(path: &Path, of: &OpenFile, rg: usize, p: &FieldParams) -> Result<CellGrid<N_FIELD>> {
    let mut grid = CellGrid::default();
    let (d, om, cell) = (p.mean_diameter, p.omega, p.cell);
    let ([ex0, ex1], [ez0, ez1]) = (p.e_x, p.e_z);
    read_row_group(path, of, rg, |batch| {
        let radius = column::<Float32Type>(path, batch, "radius")?;
        let x = column::<Float64Type>(path, batch, "x")?;
        let y = column::<Float64Type>(path, batch, "y")?;
        let vx = column::<Float64Type>(path, batch, "vx")?;
        let vy = column::<Float64Type>(path, batch, "vy")?;
        let sxx = column::<Float64Type>(path, batch, "sxx")?;
        let sxy = column::<Float64Type>(path, batch, "sxy")?;
        let syx = column::<Float64Type>(path, batch, "syx")?;
        let syy = column::<Float64Type>(path, batch, "syy")?;
        let n = x.len();
        for k in 0..n {
            let (xk, yk, vxk, vyk) = (x[k], y[k], vx[k], vy[k]);
            let r = radius[k] as f64;
            let x_d = (xk * ex0 + yk * ex1) / d;
            let z_d = (xk * ez0 + yk * ez1) / d;
            let ixf = (x_d / cell + 0.5).floor();
            let izf = (z_d / cell + 0.5).floor();
            if !(ixf.abs() < 1.0e9 && izf.abs() < 1.0e9) {
                return Err(err_at(
                    path,
                    format!(
                        "column 'x'/'y': grain centre ({xk}, {yk}) is not finite or out of range"
                    ),
                ));
            }
            let r2 = r * r;
            // drum frame: v − Ω ẑ × x = (vx + Ω y, vy − Ω x)
            let wx = vxk + om * yk;
            let wy = vyk - om * xk;
            let r2_wx = r2 * wx;
            let r2_wy = r2 * wy;
            let s = grid
                .at(ixf as i32, izf as i32)
                .map_err(|e| err_at(path, e))?;
            s[0] += 1.0;
            s[1] += r2;
            s[2] += r2_wx;
            s[3] += r2_wy;
            s[4] += r2 * vxk;
            s[5] += r2 * vyk;
            s[6] += r2_wx * wx;
            s[7] += r2_wx * wy;
            s[8] += r2_wy * wy;
            s[9] += sxx[k];
            s[10] += sxy[k];
            s[11] += syx[k];
            s[12] += syy[k];
            if p.exact {
                let prim = overlap_primitives(x_d, z_d, r / d, ixf, izf, cell);
                for (a, v) in s[13..].iter_mut().zip(prim) {
                    *a += v;
                }
            }
        }
        Ok(())
    })?;
    Ok(grid)
}

/// The field pass (fields.py `field_sums_query`): columns radius, x, y, vx, vy, sxx, sxy, syx,
/// syy; raw sums per run and cell.
pub fn field_sums(
    files: &[GrainsFile],
    params: &FieldParams,
    threads: usize,
    keep_going: &mut dyn FnMut() -> bool,
) -> Result<FieldSums> {
    if !(params.cell > 0.0 && params.cell.is_finite()) {
        return Err(KernelError(format!("cell = {}: expected > 0", params.cell)));
    }
    if !(params.mean_diameter > 0.0 && params.mean_diameter.is_finite()) {
        return Err(KernelError(format!(
            "mean_diameter = {}: expected > 0",
            params.mean_diameter
        )));
    }
    let columns = [
        ("radius", DataType::Float32),
        ("x", DataType::Float64),
        ("y", DataType::Float64),
        ("vx", DataType::Float64),
        ("vy", DataType::Float64),
        ("sxx", DataType::Float64),
        ("sxy", DataType::Float64),
        ("syx", DataType::Float64),
        ("syy", DataType::Float64),
    ];
    let opened = open_all(files, &columns, threads)?;
    let items = work_items(&opened);
    let mut out = FieldSums::new();
    for_each_in_order(
        &items,
        threads,
        |(k, rg)| {
            Ok((
                files[k].run,
                field_item(&files[k].path, &opened[k], rg, params)?,
            ))
        },
        |(run, grid)| {
            out.entry(run)
                .or_default()
                .merge(&grid, add_slots)
                .map_err(KernelError)
        },
        keep_going,
    )?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// Σ of the nine overlaps is π r² (PHYSICS.md §4: exact overlap areas partition the disk).
    #[test]
    fn overlaps_of_a_straddling_disk_add_up_to_its_area() {
        let cell = 1.0;
        for &(x, z, r) in &[
            (0.3, -0.4, 0.45), // near a corner: all nine cells
            (0.0, 0.0, 0.45),  // inside its own cell
            (0.49, 0.02, 0.3), // across one edge
            (-0.2, 0.45, 0.499),
            (10.37, -3.61, 0.5),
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

    #[test]
    fn grid_grows_and_merges_in_place() {
        let mut a = CellGrid::<2>::default();
        a.at(0, 0).unwrap()[0] += 1.0;
        a.at(-30, 40).unwrap()[0] += 1.0;
        a.at(-30, 40).unwrap()[1] += 2.5;
        let mut b = CellGrid::<2>::default();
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
}
