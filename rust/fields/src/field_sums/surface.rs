//! The surface pass (`drumrheo.fields.reference.surface_pass`): distinct frames per run and the
//! lab grid of side d from which the free surface is measured (docs/physics.md §4).

use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet};

use super::cells::{stray, CellIndices};
use super::items::{for_each_in_order, open_all, read_item, work_items, GridPool, PassTiming};
use super::{check_positive, GrainsFile, KernelError, Result};
use crate::dense_grid::DenseGrid;
use crate::row_group_columns::{ColumnSpec, Kind, ProjectedFile};
use crate::simd::avx2_or_baseline;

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

/// Adds a chunk to the lab grid of side `d` (reference.py `surface_pass`) and its distinct frames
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
    // reference.py: floor(x / d + 0.5)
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
    mut grid: DenseGrid<SURFACE_SLOTS>,
) -> Result<SurfacePart> {
    let mut frames = Vec::new();
    let timing = SURFACE_SCRATCH.with_borrow_mut(|scratch| {
        read_item(&file.path, pf, rg, |chunk| {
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

/// The surface pass (reference.py `surface_pass`): columns frame, radius, x, y.
pub fn surface_sums(
    files: &[GrainsFile],
    mean_diameter: f64,
    threads: usize,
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
        |(k, rg)| surface_item(&files[k], &opened[k], rg, mean_diameter, grids.take()),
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
