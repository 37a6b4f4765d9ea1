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

    /// Grows the box to cover cells imin..=imax × jmin..=jmax at once (no-op if it does).
    fn cover(
        &mut self,
        imin: i32,
        imax: i32,
        jmin: i32,
        jmax: i32,
    ) -> std::result::Result<(), String> {
        let inside = self.ni > 0
            && imin >= self.i0
            && jmin >= self.j0
            && (imax as i64) < self.i0 as i64 + self.ni as i64
            && (jmax as i64) < self.j0 as i64 + self.nj as i64;
        if inside || imin > imax || jmin > jmax {
            return Ok(());
        }
        self.grow(imin, imax, jmin, jmax)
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

fn add_slots<const N: usize>(mine: &mut [f64; N], theirs: &[f64; N]) {
    for (m, t) in mine.iter_mut().zip(theirs) {
        *m += *t;
    }
}

/// floor(v) for |v| < 2⁵³ without a libm call (f64::floor is one unless SSE4.1 is enabled at
/// compile time): truncation, then one down for negative non-integers. Same value as floor.
#[inline(always)]
fn floor_fast(v: f64) -> f64 {
    let t = v as i64 as f64;
    if t > v {
        t - 1.0
    } else {
        t
    }
}

/// Cell indices of rows, checked, and the box they span (filled by a first pass over a batch so
/// that the grid is sized once per work item instead of growing as rows arrive).
#[derive(Default)]
struct CellIndices {
    ij: Vec<(i32, i32)>,
    imin: i32,
    imax: i32,
    jmin: i32,
    jmax: i32,
}

impl CellIndices {
    fn clear(&mut self) {
        self.ij.clear();
        (self.imin, self.imax, self.jmin, self.jmax) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
    }

    /// Adds the cell floor(vi), floor(vj); false if either is not finite or out of range.
    #[inline(always)]
    fn push(&mut self, vi: f64, vj: f64) -> bool {
        if !(vi.abs() < 1.0e9 && vj.abs() < 1.0e9) {
            return false;
        }
        let (i, j) = (floor_fast(vi) as i32, floor_fast(vj) as i32);
        self.imin = self.imin.min(i);
        self.imax = self.imax.max(i);
        self.jmin = self.jmin.min(j);
        self.jmax = self.jmax.max(j);
        self.ij.push((i, j));
        true
    }
}

fn stray(path: &Path, x: f64, y: f64) -> KernelError {
    err_at(
        path,
        format!("column 'x'/'y': grain centre ({x}, {y}) is not finite or out of range"),
    )
}

// --- exact disk–cell overlap ------------------------------------------------------------------

/// acos u for 0 ≤ u < 1: the FreeBSD msun / fdlibm algorithm (e_acos.c, © 1993 Sun
/// Microsystems, freely redistributable; as in the `libm` crate), error < 1 ulp. Inlined here
/// because the libm call was the largest single cost of the overlap (~17 ns, two a row); this
/// one is a rational function and at most one sqrt. It may differ from the platform's acos (used
/// by polars) in the last bit, well inside the kernels' agreement tolerance.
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
    let r = |z: f64| {
        let p = z * (PS[0] + z * (PS[1] + z * (PS[2] + z * (PS[3] + z * (PS[4] + z * PS[5])))));
        let q = 1.0 + z * (QS[0] + z * (QS[1] + z * (QS[2] + z * QS[3])));
        p / q
    };
    if u < 0.5 {
        if u <= f64::from_bits(0x3c60_0000_0000_0000) {
            return PIO2_HI + f64::from_bits(0x3870_0000_0000_0000);
        }
        PIO2_HI - (u - (PIO2_LO - u * r(u * u)))
    } else {
        // acos u = 2 asin √((1 − u)/2), with s split into a high part and a correction
        let z = (1.0 - u) * 0.5;
        let s = z.sqrt();
        let df = f64::from_bits(s.to_bits() & 0xffff_ffff_0000_0000);
        let c = (z - df * df) / (s + df);
        let w = r(z) * s + c;
        2.0 * (df + w)
    }
}

/// g(u) = acos u − u √(1 − u²) for u = clip(h/r, 0, 1): the segment beyond an edge at distance
/// h is r² g(u) (fields.py `_overlap_columns`). g(1) = 0 exactly, so no acos is needed there.
#[inline]
fn seg_g(u: f64, uu: f64) -> f64 {
    if u < 1.0 {
        acos_01(u) - u * (1.0 - uu).sqrt()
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

/// Thread time spent in a pass, summed over work items (ns): decoding Parquet (reading,
/// decompressing, decoding into arrays) and the row kernel (everything else in an item).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PassTiming {
    pub decode_ns: u64,
    pub kernel_ns: u64,
    pub items: u64,
}

impl PassTiming {
    fn add(&mut self, o: PassTiming) {
        self.decode_ns += o.decode_ns;
        self.kernel_ns += o.kernel_ns;
        self.items += o.items;
    }
}

/// Decodes one row group (projected) and hands each batch to `f`; returns the timing.
fn read_row_group(
    path: &Path,
    of: &OpenFile,
    row_group: usize,
    mut f: impl FnMut(&RecordBatch) -> Result<()>,
) -> Result<PassTiming> {
    let start = std::time::Instant::now();
    let mut kernel = std::time::Duration::ZERO;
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
        let t = std::time::Instant::now();
        f(&batch)?;
        kernel += t.elapsed();
    }
    let total = start.elapsed();
    Ok(PassTiming {
        decode_ns: (total - kernel).as_nanos() as u64,
        kernel_ns: kernel.as_nanos() as u64,
        items: 1,
    })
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
    pub timing: PassTiming,
}

struct SurfacePart {
    run: i64,
    frames: Vec<u32>,
    grid: CellGrid<SURFACE_SLOTS>,
    timing: PassTiming,
}

fn surface_item(path: &Path, run: i64, of: &OpenFile, rg: usize, d: f64) -> Result<SurfacePart> {
    let mut part = SurfacePart {
        run,
        frames: Vec::new(),
        grid: CellGrid::default(),
        timing: PassTiming::default(),
    };
    let mut cells = CellIndices::default();
    part.timing = read_row_group(path, of, rg, |batch| {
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
        cells.clear();
        for k in 0..x.len() {
            // fields.py: floor(x / d + 0.5)
            if !cells.push(x[k] / d + 0.5, y[k] / d + 0.5) {
                return Err(stray(path, x[k], y[k]));
            }
        }
        part.grid
            .cover(cells.imin, cells.imax, cells.jmin, cells.jmax)
            .map_err(|e| err_at(path, e))?;
        for (k, &(jx, jy)) in cells.ij.iter().enumerate() {
            let (xk, yk) = (x[k], y[k]);
            let rf = radius[k];
            let r = rf as f64;
            let r2 = r * r;
            let s = part.grid.at(jx, jy).map_err(|e| err_at(path, e))?;
            s[0] += 1.0;
            s[1] += r2;
            s[2] += r2 * xk;
            s[3] += r2 * yk;
            s[4] = s[4].max(r);
        }
        Ok(())
    })?;
    part.frames.sort_unstable();
    part.frames.dedup();
    Ok(part)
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
            out.timing.add(part.timing);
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

/// Raw sums per (run, ix, iz), and the pass's timing.
#[derive(Debug, Clone, Default)]
pub struct FieldSums {
    pub runs: BTreeMap<i64, CellGrid<N_FIELD>>,
    pub timing: PassTiming,
}

fn field_item(
    path: &Path,
    of: &OpenFile,
    rg: usize,
    p: &FieldParams,
) -> Result<(CellGrid<N_FIELD>, PassTiming)> {
    let mut grid = CellGrid::default();
    let (d, om, cell) = (p.mean_diameter, p.omega, p.cell);
    let ([ex0, ex1], [ez0, ez1]) = (p.e_x, p.e_z);
    let mut cells = CellIndices::default();
    let timing = read_row_group(path, of, rg, |batch| {
        let radius = column::<Float32Type>(path, batch, "radius")?;
        let x = column::<Float64Type>(path, batch, "x")?;
        let y = column::<Float64Type>(path, batch, "y")?;
        let vx = column::<Float64Type>(path, batch, "vx")?;
        let vy = column::<Float64Type>(path, batch, "vy")?;
        let sxx = column::<Float64Type>(path, batch, "sxx")?;
        let sxy = column::<Float64Type>(path, batch, "sxy")?;
        let syx = column::<Float64Type>(path, batch, "syx")?;
        let syy = column::<Float64Type>(path, batch, "syy")?;
        // rotation into the analysis frame (lengths in d) and cell assignment, as fields.py:
        // x_d = (x e_x0 + y e_x1) / d, ix = floor(x_d / cell + 0.5)
        let rotate = |k: usize| ((x[k] * ex0 + y[k] * ex1) / d, (x[k] * ez0 + y[k] * ez1) / d);
        cells.clear();
        for k in 0..x.len() {
            let (x_d, z_d) = rotate(k);
            if !cells.push(x_d / cell + 0.5, z_d / cell + 0.5) {
                return Err(stray(path, x[k], y[k]));
            }
        }
        grid.cover(cells.imin, cells.imax, cells.jmin, cells.jmax)
            .map_err(|e| err_at(path, e))?;
        for (k, &(ix, iz)) in cells.ij.iter().enumerate() {
            let (xk, yk, vxk, vyk) = (x[k], y[k], vx[k], vy[k]);
            let r = radius[k] as f64;
            let r2 = r * r;
            // drum frame: v − Ω ẑ × x = (vx + Ω y, vy − Ω x)
            let wx = vxk + om * yk;
            let wy = vyk - om * xk;
            let r2_wx = r2 * wx;
            let r2_wy = r2 * wy;
            let s = grid.at(ix, iz).map_err(|e| err_at(path, e))?;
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
                let (x_d, z_d) = rotate(k);
                let prim = overlap_primitives(x_d, z_d, r / d, ix as f64, iz as f64, cell);
                for (a, v) in s[13..].iter_mut().zip(prim) {
                    *a += v;
                }
            }
        }
        Ok(())
    })?;
    Ok((grid, timing))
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
    let mut out = FieldSums::default();
    for_each_in_order(
        &items,
        threads,
        |(k, rg)| {
            Ok((
                files[k].run,
                field_item(&files[k].path, &opened[k], rg, params)?,
            ))
        },
        |(run, (grid, timing))| {
            out.timing.add(timing);
            out.runs
                .entry(run)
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
    }

    #[test]
    fn floor_fast_is_floor() {
        for v in [
            -2.5,
            -2.0,
            -1e-300,
            -0.0,
            0.0,
            0.3,
            1.0,
            7.999_999_999,
            -7.000_000_001,
            1e15,
        ] {
            assert_eq!(floor_fast(v), v.floor(), "{v}");
        }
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
