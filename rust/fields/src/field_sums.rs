//! The compiled accumulate kernel of the analysis: the row-level work of both passes of
//! `drumrheo.fields` (the surface pass and the field-sums pass), reading the grains Parquet files
//! itself and returning additive sums per cell. The polars expressions of `fields.py` stay the
//! reference implementation; this module computes, row for row, the same formulas, so the two
//! agree to the round-off of the summation order (tests/test_field_kernels.py).
//!
//! Why a kernel: polars pays ~1.5 ns per elementwise pass over a column, and the exact
//! disk–cell overlap needs some forty of them, plus a hash group-by, ~435 ns of CPU a grain-row
//! in all; here a chunk of rows takes a few loops over contiguous columns and adds into a dense
//! cell grid (`dense_grid`), the overlaps computed by `overlap`, the Parquet pages decoded by
//! `row_group_columns`.
//!
//! Work items are (file, row group) pairs. Each item decodes only the columns it needs
//! (projection), chunk by chunk, into its own partial sums on a dense grid covering the cells it
//! touched; the partials are merged into the result sequentially, in item index order. Items are
//! computed in parallel (rayon) in windows of a few per thread, so memory holds a window of
//! partial grids (cells, not rows), and the result is bit-identical whatever the number of
//! threads: every item starts from zero and the merge order is fixed. Partial grids are reused
//! (reset, not reallocated) from item to item.
//!
//! A chunk is processed in passes over its columns: cell indices (and the rotation into the
//! analysis frame) for every row, then the overlaps, then the additions into the grid. The
//! first two are loops without branches that the compiler vectorizes; only the additions, which
//! scatter into cells, are a row at a time.
//!
//! Validation of the files (the `drumrheo` metadata, column names and types) happens in Python
//! (`drumrheo.dataset`) before this runs; the checks here are a second line that names the file
//! and the column, never a panic.

use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use rayon::prelude::*;

use crate::dense_grid::add_slots;
pub use crate::dense_grid::DenseGrid;
use crate::overlap::{overlap_chunk, ChunkPrimitives, Disks};
use crate::row_group_columns::{Chunk, ColumnSpec, Decoder, Kind, ProjectedFile};
use crate::simd::avx2_or_baseline;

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

// --- cell assignment ----------------------------------------------------------------------------

/// The cells of a chunk's rows, floor(vi), floor(vj), and the box they span. Filled by one
/// vectorized pass so that the grid is sized once per chunk instead of growing as rows arrive.
#[derive(Debug, Default)]
struct CellIndices {
    i: Vec<i32>,
    j: Vec<i32>,
    imin: i32,
    imax: i32,
    jmin: i32,
    jmax: i32,
}

impl CellIndices {
    /// Cells floor(vi[k]), floor(vj[k]) for every row; Err(k) for the first row whose value is
    /// not finite or beyond ±10⁹ cells.
    fn assign(&mut self, vi: &[f64], vj: &[f64]) -> std::result::Result<(), usize> {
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

fn stray(x: f64, y: f64) -> String {
    format!("column 'x'/'y': grain centre ({x:e}, {y:e}) m is not finite or out of range")
}

// --- reading --------------------------------------------------------------------------------

/// Which decoder reads the row groups (`row_group_columns`): its own page decoder where it knows
/// every encoding (the default) or arrow-rs' reader everywhere (the reference, for tests and
/// benchmarks).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DecoderChoice {
    #[default]
    Auto,
    Arrow,
}

/// CPU time of the calling thread (ns): the kernel's timings are CPU time, so that they mean the
/// same on a shared machine, where wall time includes waiting for a core.
fn thread_cpu_ns() -> u64 {
    #[cfg(unix)]
    {
        let mut t = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: clock_gettime writes one timespec through a valid pointer.
        let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
        if rc == 0 {
            return t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64;
        }
    }
    0
}

/// CPU time spent in a pass, summed over work items and threads (ns): reading and decoding
/// Parquet (reading, decompressing, decoding into columns) and the row kernel; work items, and
/// how many of them went through the arrow reader.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PassTiming {
    pub decode_ns: u64,
    pub kernel_ns: u64,
    pub items: u64,
    pub arrow_items: u64,
}

impl PassTiming {
    fn add(&mut self, o: PassTiming) {
        self.decode_ns += o.decode_ns;
        self.kernel_ns += o.kernel_ns;
        self.items += o.items;
        self.arrow_items += o.arrow_items;
    }
}

/// Reads one row group in chunks and hands each to `f`; returns the timing.
fn read_item(
    path: &Path,
    pf: &ProjectedFile,
    row_group: usize,
    choice: DecoderChoice,
    mut f: impl FnMut(&Chunk) -> std::result::Result<(), String>,
) -> Result<PassTiming> {
    let start = thread_cpu_ns();
    let mut kernel = 0;
    let file = File::open(path).map_err(|e| err_at(path, format!("cannot open ({e})")))?;
    let decoder = match choice {
        DecoderChoice::Auto => pf.decoder_of(row_group),
        DecoderChoice::Arrow => Decoder::Arrow,
    };
    pf.read_row_group(&file, row_group, decoder, |chunk| {
        let t = thread_cpu_ns();
        let r = f(chunk);
        kernel += thread_cpu_ns() - t;
        r
    })
    .map_err(|e| err_at(path, e))?;
    let total = thread_cpu_ns() - start;
    Ok(PassTiming {
        decode_ns: total.saturating_sub(kernel),
        kernel_ns: kernel,
        items: 1,
        arrow_items: u64::from(decoder == Decoder::Arrow),
    })
}

fn open_all(
    files: &[GrainsFile],
    specs: &[ColumnSpec],
    threads: usize,
) -> Result<Vec<ProjectedFile>> {
    pool(threads)?.install(|| {
        files
            .par_iter()
            .map(|f| ProjectedFile::open(&f.path, specs).map_err(|e| err_at(&f.path, e)))
            .collect()
    })
}

fn pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| KernelError(format!("cannot start the thread pool ({e})")))
}

/// (file index, row group) of every row group of every file, in file order.
fn work_items(opened: &[ProjectedFile]) -> Vec<(usize, usize)> {
    opened
        .iter()
        .enumerate()
        .flat_map(|(k, pf)| (0..pf.num_row_groups()).map(move |g| (k, g)))
        .collect()
}

/// Partial grids handed back after their merge, for the next work items to reuse.
struct GridPool<const N: usize>(Mutex<Vec<DenseGrid<N>>>);

impl<const N: usize> GridPool<N> {
    fn new() -> Self {
        GridPool(Mutex::new(Vec::new()))
    }

    /// An empty grid (a reset one if any is back).
    fn take(&self) -> DenseGrid<N> {
        let mut grid = self
            .0
            .lock()
            .map(|mut v| v.pop())
            .ok()
            .flatten()
            .unwrap_or_default();
        grid.reset();
        grid
    }

    fn give(&self, grid: DenseGrid<N>) {
        if let Ok(mut v) = self.0.lock() {
            v.push(grid);
        }
    }
}

/// Runs `work` over `items` on `threads` threads (0: all cores) and merges each result in item
/// order with `merge`, on the calling thread while the pool computes the next items; at most
/// a few items per thread are in flight (computed, not yet merged), which bounds memory.
/// `keep_going` is asked every few items (Ctrl-C). The first error in item order is returned.
fn for_each_in_order<T: Send>(
    items: &[(usize, usize)],
    threads: usize,
    work: impl Fn((usize, usize)) -> Result<T> + Sync,
    mut merge: impl FnMut(T) -> Result<()>,
    keep_going: &mut dyn FnMut() -> bool,
) -> Result<()> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let pool = pool(threads)?;
    let ahead = 4 * pool.current_num_threads().max(1);
    let stop = AtomicBool::new(false);
    let (tx, rx) = std::sync::mpsc::channel::<(usize, Result<T>)>();
    pool.in_place_scope(|scope| {
        let (work, stop) = (&work, &stop);
        let spawn = |k: usize| {
            let (tx, item) = (tx.clone(), items[k]);
            scope.spawn(move |_| {
                // after a failure or an interrupt the remaining items are skipped; a panic
                // (a bug, here or in a dependency) becomes an error instead of a hang, as the
                // merge waits for every item's message
                let r = if stop.load(Ordering::Relaxed) {
                    Err(KernelError("skipped".into()))
                } else {
                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| work(item)))
                        .unwrap_or_else(|p| {
                            let what = p
                                .downcast_ref::<&str>()
                                .map(|s| s.to_string())
                                .or_else(|| p.downcast_ref::<String>().cloned())
                                .unwrap_or_default();
                            Err(KernelError(format!(
                                "internal error in the kernel ({what})"
                            )))
                        })
                };
                // the receiver outlives the scope, so this cannot fail
                let _ = tx.send((k, r));
            });
        };
        let mut next = items.len().min(ahead);
        (0..next).for_each(spawn);
        let mut early: BTreeMap<usize, Result<T>> = BTreeMap::new();
        let mut in_order = || -> Result<()> {
            for k in 0..items.len() {
                let part = loop {
                    if let Some(r) = early.remove(&k) {
                        break r;
                    }
                    match rx.recv() {
                        Ok((j, r)) => {
                            early.insert(j, r);
                        }
                        Err(_) => return Err(KernelError("a worker thread died".into())),
                    }
                };
                if next < items.len() {
                    spawn(next);
                    next += 1;
                }
                merge(part?)?;
                if k % ahead == ahead - 1 && !keep_going() {
                    return Err(KernelError("interrupted".into()));
                }
            }
            Ok(())
        };
        let r = in_order();
        // the scope waits for the items in flight: let them return at once
        stop.store(true, Ordering::Relaxed);
        r
    })
}

// --- the surface pass -------------------------------------------------------------------------

/// Slots of the surface grid: rows, Σ r², Σ r² x, Σ r² y, max r (m; lab cells of side d).
pub const SURFACE_SLOTS: usize = 5;

/// The surface pass of one speed: distinct frames per run and the lab grid of side d.
#[derive(Debug, Clone, Default)]
pub struct SurfaceSums {
    pub frames: BTreeMap<i64, usize>,
    pub grid: DenseGrid<SURFACE_SLOTS>,
    pub timing: PassTiming,
}

/// One chunk of rows of the surface pass (lab frame, SI units).
pub struct SurfaceRows<'a> {
    pub frame: &'a [u32],
    pub radius: &'a [f32],
    pub x: &'a [f64],
    pub y: &'a [f64],
}

/// Reused buffers of the surface kernel.
#[derive(Debug, Default)]
pub struct SurfaceScratch {
    vi: Vec<f64>,
    vj: Vec<f64>,
    cells: CellIndices,
}

/// Adds a chunk to the lab grid of side `d` (fields.py `_surface_pass`) and its distinct frames
/// (consecutive repeats dropped) to `frames`.
pub fn add_surface_rows(
    grid: &mut DenseGrid<SURFACE_SLOTS>,
    frames: &mut Vec<u32>,
    rows: &SurfaceRows<'_>,
    d: f64,
    scratch: &mut SurfaceScratch,
) -> std::result::Result<(), String> {
    let n = rows.x.len();
    let (radius, x, y) = (&rows.radius[..n], &rows.x[..n], &rows.y[..n]);
    let mut last = frames.last().copied();
    for &f in rows.frame {
        if last != Some(f) {
            frames.push(f);
            last = Some(f);
        }
    }
    // fields.py: floor(x / d + 0.5)
    scratch.vi.resize(n, 0.0);
    scratch.vj.resize(n, 0.0);
    lab_cells(x, y, d, &mut scratch.vi, &mut scratch.vj);
    let cells = &mut scratch.cells;
    cells
        .assign(&scratch.vi, &scratch.vj)
        .map_err(|k| stray(x[k], y[k]))?;
    grid.cover(cells.imin, cells.imax, cells.jmin, cells.jmax)?;
    let (ci, cj) = (&cells.i[..n], &cells.j[..n]);
    for k in 0..n {
        let c = grid.index(ci[k], cj[k]);
        let s = &mut grid.cells_mut()[c];
        let r = radius[k] as f64;
        let r2 = r * r;
        s[0] += 1.0;
        s[1] += r2;
        s[2] += r2 * x[k];
        s[3] += r2 * y[k];
        s[4] = s[4].max(r);
    }
    Ok(())
}

#[inline(always)]
fn lab_cells_generic(x: &[f64], y: &[f64], d: f64, vi: &mut [f64], vj: &mut [f64]) {
    let n = x.len();
    let (y, vi, vj) = (&y[..n], &mut vi[..n], &mut vj[..n]);
    for k in 0..n {
        vi[k] = x[k] / d + 0.5;
        vj[k] = y[k] / d + 0.5;
    }
}

avx2_or_baseline!(fn lab_cells(x: &[f64], y: &[f64], d: f64, vi: &mut [f64], vj: &mut [f64]) = lab_cells_generic);

/// Columns of the surface pass, in the order the kernel reads them.
const SURFACE_COLUMNS: [ColumnSpec; 4] = [
    ColumnSpec {
        name: "frame",
        kind: Kind::U32,
    },
    ColumnSpec {
        name: "radius",
        kind: Kind::F32,
    },
    ColumnSpec {
        name: "x",
        kind: Kind::F64,
    },
    ColumnSpec {
        name: "y",
        kind: Kind::F64,
    },
];

thread_local! {
    static SURFACE_SCRATCH: RefCell<SurfaceScratch> = RefCell::default();
    static FIELD_SCRATCH: RefCell<FieldScratch> = RefCell::default();
}

struct SurfacePart {
    run: i64,
    frames: Vec<u32>,
    grid: DenseGrid<SURFACE_SLOTS>,
    timing: PassTiming,
}

fn surface_item(
    file: &GrainsFile,
    pf: &ProjectedFile,
    rg: usize,
    d: f64,
    choice: DecoderChoice,
    mut grid: DenseGrid<SURFACE_SLOTS>,
) -> Result<SurfacePart> {
    let mut frames = Vec::new();
    let timing = SURFACE_SCRATCH.with_borrow_mut(|scratch| {
        read_item(&file.path, pf, rg, choice, |chunk| {
            let rows = SurfaceRows {
                frame: chunk.u32(0),
                radius: chunk.f32(1),
                x: chunk.f64(2),
                y: chunk.f64(3),
            };
            add_surface_rows(&mut grid, &mut frames, &rows, d, scratch)
        })
    })?;
    frames.sort_unstable();
    frames.dedup();
    Ok(SurfacePart {
        run: file.run,
        frames,
        grid,
        timing,
    })
}

fn check_positive(name: &str, v: f64) -> Result<()> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(KernelError(format!("{name} = {v}: expected > 0")))
    }
}

/// The surface pass (fields.py `_surface_pass`): columns frame, radius, x, y.
pub fn surface_sums(
    files: &[GrainsFile],
    mean_diameter: f64,
    threads: usize,
    choice: DecoderChoice,
    keep_going: &mut dyn FnMut() -> bool,
) -> Result<SurfaceSums> {
    check_positive("mean_diameter", mean_diameter)?;
    let opened = open_all(files, &SURFACE_COLUMNS, threads)?;
    let items = work_items(&opened);
    let mut out = SurfaceSums::default();
    let mut frames: BTreeMap<i64, BTreeSet<u32>> = BTreeMap::new();
    for f in files {
        frames.entry(f.run).or_default();
    }
    let grids = GridPool::new();
    for_each_in_order(
        &items,
        threads,
        |(k, rg)| {
            surface_item(
                &files[k],
                &opened[k],
                rg,
                mean_diameter,
                choice,
                grids.take(),
            )
        },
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
                .map_err(KernelError)?;
            grids.give(part.grid);
            Ok(())
        },
        keep_going,
    )?;
    out.frames = frames.into_iter().map(|(r, s)| (r, s.len())).collect();
    Ok(out)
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
    pub runs: BTreeMap<i64, DenseGrid<N_FIELD>>,
    pub timing: PassTiming,
}

/// One chunk of rows of the field pass (lab frame, SI units).
pub struct FieldRows<'a> {
    pub radius: &'a [f32],
    pub x: &'a [f64],
    pub y: &'a [f64],
    pub vx: &'a [f64],
    pub vy: &'a [f64],
    pub sxx: &'a [f64],
    pub sxy: &'a [f64],
    pub syx: &'a [f64],
    pub syy: &'a [f64],
}

/// Reused buffers of the field kernel.
#[derive(Debug, Default)]
pub struct FieldScratch {
    x_d: Vec<f64>,
    z_d: Vec<f64>,
    r_d: Vec<f64>,
    vi: Vec<f64>,
    vj: Vec<f64>,
    cells: CellIndices,
    overlaps: ChunkPrimitives,
}

/// Adds a chunk to the per-cell raw sums (fields.py `field_sums_query`): rotation into the
/// analysis frame (lengths in d), cell assignment, drum-frame velocity, the sums and (if
/// `p.exact`) the overlap primitives.
pub fn add_field_rows(
    grid: &mut DenseGrid<N_FIELD>,
    rows: &FieldRows<'_>,
    p: &FieldParams,
    scratch: &mut FieldScratch,
) -> std::result::Result<(), String> {
    let n = rows.x.len();
    let (om, cell) = (p.omega, p.cell);
    let (x, y, radius) = (&rows.x[..n], &rows.y[..n], &rows.radius[..n]);
    let (vx, vy) = (&rows.vx[..n], &rows.vy[..n]);
    let (sxx, sxy, syx, syy) = (
        &rows.sxx[..n],
        &rows.sxy[..n],
        &rows.syx[..n],
        &rows.syy[..n],
    );
    let s = scratch;
    for v in [&mut s.x_d, &mut s.z_d, &mut s.r_d, &mut s.vi, &mut s.vj] {
        // every value is written below (no zero-fill unless the length changes)
        v.resize(n, 0.0);
    }
    analysis_frame(rows, p, s);
    s.cells
        .assign(&s.vi, &s.vj)
        .map_err(|k| stray(x[k], y[k]))?;
    let cells = &s.cells;
    grid.cover(cells.imin, cells.imax, cells.jmin, cells.jmax)?;
    let (ci, cj) = (&cells.i[..n], &cells.j[..n]);
    if p.exact {
        let disks = Disks {
            x: &s.x_d,
            z: &s.z_d,
            r: &s.r_d,
            ix: ci,
            iz: cj,
        };
        overlap_chunk(&disks, cell, &mut s.overlaps);
    }
    let rows = Sums {
        radius,
        x,
        y,
        vx,
        vy,
        s: [sxx, sxy, syx, syy],
        om,
    };
    if p.exact {
        scatter::<true>(grid, ci, cj, &rows, &s.overlaps.prim);
    } else {
        scatter::<false>(grid, ci, cj, &rows, &s.overlaps.prim);
    }
    Ok(())
}

/// Positions and radii in the analysis frame (lengths in d), and the cells' float coordinates,
/// as fields.py: x_d = (x e_x0 + y e_x1) / d, ix = floor(x_d / cell + 0.5), r_d = r / d.
#[inline(always)]
fn analysis_frame_generic(rows: &FieldRows<'_>, p: &FieldParams, s: &mut FieldScratch) {
    let n = rows.x.len();
    let (d, cell) = (p.mean_diameter, p.cell);
    let ([ex0, ex1], [ez0, ez1]) = (p.e_x, p.e_z);
    let (x, y, radius) = (&rows.x[..n], &rows.y[..n], &rows.radius[..n]);
    let (x_d, z_d, r_d) = (&mut s.x_d[..n], &mut s.z_d[..n], &mut s.r_d[..n]);
    let (vi, vj) = (&mut s.vi[..n], &mut s.vj[..n]);
    for k in 0..n {
        x_d[k] = (x[k] * ex0 + y[k] * ex1) / d;
        z_d[k] = (x[k] * ez0 + y[k] * ez1) / d;
        vi[k] = x_d[k] / cell + 0.5;
        vj[k] = z_d[k] / cell + 0.5;
        r_d[k] = radius[k] as f64 / d;
    }
}

avx2_or_baseline!(fn analysis_frame(rows: &FieldRows<'_>, p: &FieldParams, s: &mut FieldScratch) = analysis_frame_generic);

/// What `scatter` adds, a row at a time.
struct Sums<'a> {
    radius: &'a [f32],
    x: &'a [f64],
    y: &'a [f64],
    vx: &'a [f64],
    vy: &'a [f64],
    s: [&'a [f64]; 4],
    om: f64,
}

/// Adds every row's sums (and, if EXACT, its overlap primitives) into its cell, in one visit
/// of the cell: the additions scatter at random into a grid of ~1.6 MB, which costs more than
/// the arithmetic.
fn scatter<const EXACT: bool>(
    grid: &mut DenseGrid<N_FIELD>,
    ci: &[i32],
    cj: &[i32],
    rows: &Sums<'_>,
    prim: &[Vec<f64>; 8],
) {
    let n = ci.len();
    let (cj, radius, x, y) = (&cj[..n], &rows.radius[..n], &rows.x[..n], &rows.y[..n]);
    let (vx, vy, om) = (&rows.vx[..n], &rows.vy[..n], rows.om);
    let [sxx, sxy, syx, syy] = rows.s.map(|c| &c[..n]);
    for k in 0..n {
        let c = grid.index(ci[k], cj[k]);
        let sl = &mut grid.cells_mut()[c];
        let (xk, yk, vxk, vyk) = (x[k], y[k], vx[k], vy[k]);
        let r = radius[k] as f64;
        let r2 = r * r;
        // drum frame: v − Ω ẑ × x = (vx + Ω y, vy − Ω x)
        let wx = vxk + om * yk;
        let wy = vyk - om * xk;
        let r2_wx = r2 * wx;
        let r2_wy = r2 * wy;
        sl[0] += 1.0;
        sl[1] += r2;
        sl[2] += r2_wx;
        sl[3] += r2_wy;
        sl[4] += r2 * vxk;
        sl[5] += r2 * vyk;
        sl[6] += r2_wx * wx;
        sl[7] += r2_wx * wy;
        sl[8] += r2_wy * wy;
        sl[9] += sxx[k];
        sl[10] += sxy[k];
        sl[11] += syx[k];
        sl[12] += syy[k];
        if EXACT {
            for (a, pr) in sl[13..].iter_mut().zip(prim) {
                *a += pr[k];
            }
        }
    }
}

/// Columns of the field pass, in the order the kernel reads them.
const FIELD_COLUMNS: [ColumnSpec; 9] = [
    ColumnSpec {
        name: "radius",
        kind: Kind::F32,
    },
    ColumnSpec {
        name: "x",
        kind: Kind::F64,
    },
    ColumnSpec {
        name: "y",
        kind: Kind::F64,
    },
    ColumnSpec {
        name: "vx",
        kind: Kind::F64,
    },
    ColumnSpec {
        name: "vy",
        kind: Kind::F64,
    },
    ColumnSpec {
        name: "sxx",
        kind: Kind::F64,
    },
    ColumnSpec {
        name: "sxy",
        kind: Kind::F64,
    },
    ColumnSpec {
        name: "syx",
        kind: Kind::F64,
    },
    ColumnSpec {
        name: "syy",
        kind: Kind::F64,
    },
];

fn field_item(
    file: &GrainsFile,
    pf: &ProjectedFile,
    rg: usize,
    p: &FieldParams,
    choice: DecoderChoice,
    mut grid: DenseGrid<N_FIELD>,
) -> Result<(i64, DenseGrid<N_FIELD>, PassTiming)> {
    let timing = FIELD_SCRATCH.with_borrow_mut(|scratch| {
        read_item(&file.path, pf, rg, choice, |chunk| {
            let rows = FieldRows {
                radius: chunk.f32(0),
                x: chunk.f64(1),
                y: chunk.f64(2),
                vx: chunk.f64(3),
                vy: chunk.f64(4),
                sxx: chunk.f64(5),
                sxy: chunk.f64(6),
                syx: chunk.f64(7),
                syy: chunk.f64(8),
            };
            add_field_rows(&mut grid, &rows, p, scratch)
        })
    })?;
    Ok((file.run, grid, timing))
}

/// The field pass (fields.py `field_sums_query`): columns radius, x, y, vx, vy, sxx, sxy, syx,
/// syy; raw sums per run and cell.
pub fn field_sums(
    files: &[GrainsFile],
    params: &FieldParams,
    threads: usize,
    choice: DecoderChoice,
    keep_going: &mut dyn FnMut() -> bool,
) -> Result<FieldSums> {
    check_positive("cell", params.cell)?;
    check_positive("mean_diameter", params.mean_diameter)?;
    let opened = open_all(files, &FIELD_COLUMNS, threads)?;
    let items = work_items(&opened);
    let mut out = FieldSums::default();
    let grids = GridPool::new();
    for_each_in_order(
        &items,
        threads,
        |(k, rg)| field_item(&files[k], &opened[k], rg, params, choice, grids.take()),
        |(run, grid, timing)| {
            out.timing.add(timing);
            out.runs
                .entry(run)
                .or_default()
                .merge(&grid, add_slots)
                .map_err(KernelError)?;
            grids.give(grid);
            Ok(())
        },
        keep_going,
    )?;
    Ok(out)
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

    /// The chunk kernel against the formulas written out row by row (fields.py's order): the
    /// same cells, counts and sums.
    #[test]
    fn field_rows_add_the_sums_of_each_row() {
        let d = 3.3e-3;
        let p = FieldParams {
            mean_diameter: d,
            omega: 0.6,
            e_x: [-0.9, -0.4358898943540674],
            e_z: [-0.4358898943540674, 0.9],
            cell: 1.0,
            exact: true,
        };
        let n = 300;
        let f = |k: usize, a: f64| ((k as f64 + 1.0) * a).sin();
        let radius: Vec<f32> = (0..n)
            .map(|k| (d * (0.5 + 0.05 * f(k, 1.3))) as f32)
            .collect();
        let x: Vec<f64> = (0..n).map(|k| 0.1 * f(k, 0.7)).collect();
        let y: Vec<f64> = (0..n).map(|k| -0.05 + 0.05 * f(k, 1.9)).collect();
        let col = |a: f64| -> Vec<f64> { (0..n).map(|k| 1e-2 * f(k, a)).collect() };
        let (vx, vy, sxx, sxy, syx, syy) =
            (col(2.1), col(2.9), col(3.1), col(3.7), col(4.3), col(5.1));
        let rows = FieldRows {
            radius: &radius,
            x: &x,
            y: &y,
            vx: &vx,
            vy: &vy,
            sxx: &sxx,
            sxy: &sxy,
            syx: &syx,
            syy: &syy,
        };
        let mut grid = DenseGrid::<N_FIELD>::default();
        add_field_rows(&mut grid, &rows, &p, &mut FieldScratch::default()).unwrap();
        let mut want = DenseGrid::<N_FIELD>::default();
        for k in 0..n {
            let x_d = (x[k] * p.e_x[0] + y[k] * p.e_x[1]) / d;
            let z_d = (x[k] * p.e_z[0] + y[k] * p.e_z[1]) / d;
            let (ixf, izf) = ((x_d + 0.5).floor(), (z_d + 0.5).floor());
            let r = radius[k] as f64;
            let r2 = r * r;
            let (wx, wy) = (vx[k] + p.omega * y[k], vy[k] - p.omega * x[k]);
            let prim = crate::overlap::overlap_primitives(x_d, z_d, r / d, ixf, izf, 1.0);
            let s = want.at(ixf as i32, izf as i32).unwrap();
            let row = [
                1.0,
                r2,
                r2 * wx,
                r2 * wy,
                r2 * vx[k],
                r2 * vy[k],
                r2 * wx * wx,
                r2 * wx * wy,
                r2 * wy * wy,
                sxx[k],
                sxy[k],
                syx[k],
                syy[k],
            ];
            for (a, v) in s.iter_mut().zip(row.into_iter().chain(prim)) {
                *a += v;
            }
        }
        let got: Vec<_> = grid.touched().map(|(i, j, s)| (i, j, *s)).collect();
        let want: Vec<_> = want.touched().map(|(i, j, s)| (i, j, *s)).collect();
        assert_eq!(got, want);
        assert!(got.len() > 20);
    }
}
