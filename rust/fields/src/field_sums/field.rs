//! The field pass (`drumrheo.fields.reference.field_sums_query`): the raw sums per run and cell
//! of docs/physics.md §4, with the exact disk–cell overlaps.

use std::cell::RefCell;
use std::collections::BTreeMap;

use super::cells::{stray, CellIndices};
use super::items::{for_each_in_order, open_all, read_item, work_items, GridPool, PassTiming};
use super::{check_positive, GrainsFile, KernelError, Result};
use crate::dense_grid::{add_slots, DenseGrid};
use crate::overlap::{overlap_chunk, ChunkPrimitives, Disks};
use crate::row_group_columns::{ColumnSpec, Kind, ProjectedFile};
use crate::simd::avx2_or_baseline;

thread_local! {
    static FIELD_SCRATCH: RefCell<FieldScratch> = RefCell::default();
}

/// Slots of the field grid, the raw sums of sums.py (`RAW_COLUMNS` then `OVERLAP_COLUMNS`).
pub const FIELD_SLOTS: [&str; 21] = [
    "n", "r2", "r2_wx", "r2_wy", "r2_vx", "r2_vy", "r2_wx_wx", "r2_wx_wy", "r2_wy_wy", "sxx",
    "sxy", "syx", "syy", "seg_l", "seg_r", "seg_d", "seg_u", "k_ld", "k_lu", "k_rd", "k_ru",
];
pub const N_FIELD: usize = FIELD_SLOTS.len();

/// What the field pass of one speed needs (reference.py `field_sums_query`).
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

/// Adds a chunk to the per-cell raw sums (reference.py `field_sums_query`): rotation into the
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
/// as reference.py: x_d = (x e_x0 + y e_x1) / d, ix = floor(x_d / cell + 0.5), r_d = r / d.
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

/// Rows ahead whose cell the scatter asks the cache for: about as many as the cache misses a
/// row's arithmetic can overlap.
const PREFETCH_AHEAD: usize = 8;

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
        if k + PREFETCH_AHEAD < n {
            grid.prefetch(ci[k + PREFETCH_AHEAD], cj[k + PREFETCH_AHEAD]);
        }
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
    mut grid: DenseGrid<N_FIELD>,
) -> Result<(i64, DenseGrid<N_FIELD>, PassTiming)> {
    let timing = FIELD_SCRATCH.with_borrow_mut(|scratch| {
        read_item(&file.path, pf, rg, |chunk| {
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

/// The field pass (reference.py `field_sums_query`): columns radius, x, y, vx, vy, sxx, sxy, syx,
/// syy; raw sums per run and cell.
pub fn field_sums(
    files: &[GrainsFile],
    params: &FieldParams,
    threads: usize,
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
        |(k, rg)| field_item(&files[k], &opened[k], rg, params, grids.take()),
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

    /// The chunk kernel against the formulas written out row by row (reference.py's order): the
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
