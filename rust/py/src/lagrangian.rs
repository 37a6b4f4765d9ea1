//! The Lagrangian pass (`drumrheo-fields` `lagrangian`): the affine fits of one frame pair from
//! numpy arrays, and the whole pass over the runs of a speed, returned as dicts of numpy arrays.

use pyo3::buffer::PyBuffer;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use drumrheo_fields::lagrangian::{self as kernel, LagrangianParams, RunJob, LAGRANGIAN_SLOTS};

use crate::columns::array;
use crate::fields::{cell_columns, detached};
use crate::{Error, Result};

fn points(py: Python<'_>, name: &str, a: &PyBuffer<f64>) -> Result<Vec<[f64; 2]>> {
    if a.dimensions() != 2 || a.shape()[1] != 2 {
        return Err(Error::Dataset(format!(
            "{name} has shape {:?}: expected (N, 2) positions",
            a.shape()
        )));
    }
    let flat = a.to_vec(py)?;
    Ok(flat.chunks_exact(2).map(|r| [r[0], r[1]]).collect())
}

/// The fits of every grain from positions `p0` to `p1` ((N, 2) float64, in mean diameters):
/// `f_xx`, `f_xy`, `f_yx`, `f_yy`, `d2min` (per neighbour, NaN without a fit), `neighbours`,
/// `ok`.
#[pyfunction]
#[pyo3(signature = (p0, p1, cutoff, min_neighbours=3, threads=0))]
fn affine_fits<'py>(
    py: Python<'py>,
    p0: PyBuffer<f64>,
    p1: PyBuffer<f64>,
    cutoff: f64,
    min_neighbours: u32,
    threads: usize,
) -> Result<Bound<'py, PyDict>> {
    let (p0, p1) = (points(py, "p0", &p0)?, points(py, "p1", &p1)?);
    let fits = py.detach(|| kernel::affine_fits(&p0, &p1, cutoff, min_neighbours, threads))?;
    let d = PyDict::new(py);
    for (k, name) in ["f_xx", "f_xy", "f_yx", "f_yy"].iter().enumerate() {
        d.set_item(*name, array(fits.iter().map(|f| f.f[k]).collect()))?;
    }
    let d2 = fits
        .iter()
        .map(|f| if f.ok { f.d2min } else { f64::NAN })
        .collect();
    d.set_item("d2min", array(d2))?;
    let n = fits.iter().map(|f| i64::from(f.neighbours)).collect();
    d.set_item("neighbours", array(n))?;
    d.set_item("ok", array(fits.iter().map(|f| f.ok).collect()))?;
    Ok(d)
}

/// The pass over runs (`files[k]`: the grains files of run `runs[k]` in part order, δ_L binned
/// after `windows[k]` frame pairs): per-cell sums `run`, `ix`, `iz`, `n_l`, `s_l`, `n_d`, `s_d`
/// over the touched cells, sorted by run (in the given order), ix, iz; `rows_run`, `rows`: the
/// grain-rows read per run.
#[pyfunction]
#[pyo3(signature = (
    runs, files, windows, mean_diameter, e_x, e_z, cell, half, factor, cutoff,
    min_neighbours=3, threads=0
))]
#[allow(clippy::too_many_arguments)]
fn lagrangian_sums<'py>(
    py: Python<'py>,
    runs: Vec<i64>,
    files: Vec<Vec<std::path::PathBuf>>,
    windows: Vec<usize>,
    mean_diameter: f64,
    e_x: [f64; 2],
    e_z: [f64; 2],
    cell: f64,
    half: i32,
    factor: f64,
    cutoff: f64,
    min_neighbours: u32,
    threads: usize,
) -> Result<Bound<'py, PyDict>> {
    if files.len() != runs.len() || windows.len() != runs.len() {
        return Err(Error::Dataset(format!(
            "{} runs but {} file lists and {} windows",
            runs.len(),
            files.len(),
            windows.len()
        )));
    }
    let jobs: Vec<RunJob> = runs
        .into_iter()
        .zip(files)
        .zip(windows)
        .map(|((run, files), window)| RunJob { run, files, window })
        .collect();
    let params = LagrangianParams {
        mean_diameter,
        e_x,
        e_z,
        cell,
        half,
        factor,
        cutoff,
        min_neighbours,
    };
    let sums = detached(py, |keep_going| {
        kernel::lagrangian_sums(&jobs, &params, threads, keep_going)
    })?;
    let cells: Vec<(i64, i32, i32, &[f64; 4])> = sums
        .iter()
        .flat_map(|s| s.cells.iter().map(move |(i, j, c)| (s.run, *i, *j, c)))
        .collect();
    let d = cell_columns(py, &cells, &LAGRANGIAN_SLOTS, 0)?;
    d.set_item("rows_run", array(sums.iter().map(|s| s.run).collect()))?;
    d.set_item("rows", array(sums.iter().map(|s| s.rows).collect()))?;
    Ok(d)
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(affine_fits, m)?)?;
    m.add_function(wrap_pyfunction!(lagrangian_sums, m)?)?;
    Ok(())
}
