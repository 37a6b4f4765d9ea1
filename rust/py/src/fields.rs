//! The analysis' accumulate kernel (`drumrheo-fields`): the surface and field passes of one
//! speed over grains files, returned as dicts of numpy arrays.

use pyo3::prelude::*;
use pyo3::types::PyDict;

use drumrheo_fields::field_sums::{
    self as kernel, FieldParams, GrainsFile, KernelError, PassTiming, FIELD_SLOTS, N_FIELD,
};

use crate::columns::array;
use crate::{Error, Result};

fn grains_files(paths: Vec<std::path::PathBuf>, runs: Vec<i64>) -> Result<Vec<GrainsFile>> {
    if paths.len() != runs.len() {
        return Err(Error::Dataset(format!(
            "{} paths but {} runs",
            paths.len(),
            runs.len()
        )));
    }
    Ok(paths
        .into_iter()
        .zip(runs)
        .map(|(path, run)| GrainsFile { path, run })
        .collect())
}

/// Runs `f` without the GIL; Ctrl-C is checked between windows of work items.
pub(crate) fn detached<T: Send>(
    py: Python<'_>,
    f: impl FnOnce(&mut dyn FnMut() -> bool) -> std::result::Result<T, KernelError> + Send,
) -> Result<T> {
    let mut raised: Option<PyErr> = None;
    let result = py.detach(|| {
        let mut keep_going = || {
            Python::attach(|py| match py.check_signals() {
                Ok(()) => true,
                Err(e) => {
                    raised = Some(e);
                    false
                }
            })
        };
        f(&mut keep_going)
    });
    if let Some(e) = raised {
        return Err(e.into());
    }
    Ok(result?)
}

/// The surface pass of one speed over grains files (`runs[k]` is the run of `paths[k]`):
/// a dict of numpy arrays, `frames_run`/`frames` (distinct frames per run) and the lab grid of
/// side `mean_diameter`: `jx`, `jy`, `rows`, `r2`, `ax`, `ay`, `r_max` (SI units).
#[pyfunction]
#[pyo3(signature = (paths, runs, mean_diameter, threads=0))]
fn surface_sums<'py>(
    py: Python<'py>,
    paths: Vec<std::path::PathBuf>,
    runs: Vec<i64>,
    mean_diameter: f64,
    threads: usize,
) -> Result<Bound<'py, PyDict>> {
    let files = grains_files(paths, runs)?;
    let s = detached(py, |keep_going| {
        kernel::surface_sums(&files, mean_diameter, threads, keep_going)
    })?;
    let d = PyDict::new(py);
    d.set_item("frames_run", array(s.frames.keys().copied().collect()))?;
    d.set_item(
        "frames",
        array(s.frames.values().map(|&n| n as u64).collect()),
    )?;
    let cells: Vec<_> = s.grid.touched().collect();
    d.set_item("jx", array(cells.iter().map(|c| c.0).collect()))?;
    d.set_item("jy", array(cells.iter().map(|c| c.1).collect()))?;
    let names = ["rows", "r2", "ax", "ay", "r_max"];
    for (k, name) in names.iter().enumerate() {
        d.set_item(*name, array(cells.iter().map(|c| c.2[k]).collect()))?;
    }
    d.set_item("timing", timing_dict(py, &s.timing)?)?;
    Ok(d)
}

/// The field pass of one speed: raw sums per (run, ix, iz) as a dict of numpy arrays `run`,
/// `ix`, `iz` and the slots of `field_sums::FIELD_SLOTS` (sums.py `RAW_COLUMNS` and
/// `OVERLAP_COLUMNS`; `n` as uint64), sorted by run, ix, iz.
#[pyfunction]
#[pyo3(signature = (
    paths, runs, mean_diameter, omega, e_x, e_z, cell, exact=true, threads=0
))]
#[allow(clippy::too_many_arguments)]
fn field_sums<'py>(
    py: Python<'py>,
    paths: Vec<std::path::PathBuf>,
    runs: Vec<i64>,
    mean_diameter: f64,
    omega: f64,
    e_x: [f64; 2],
    e_z: [f64; 2],
    cell: f64,
    exact: bool,
    threads: usize,
) -> Result<Bound<'py, PyDict>> {
    let files = grains_files(paths, runs)?;
    let params = FieldParams {
        mean_diameter,
        omega,
        e_x,
        e_z,
        cell,
        exact,
    };
    let sums = detached(py, |keep_going| {
        kernel::field_sums(&files, &params, threads, keep_going)
    })?;
    let cells: Vec<(i64, i32, i32, &[f64; N_FIELD])> = sums
        .runs
        .iter()
        .flat_map(|(&run, grid)| grid.touched().map(move |(i, j, s)| (run, i, j, s)))
        .collect();
    // slot 0 counts rows: an integer column
    let d = cell_columns(py, &cells, &FIELD_SLOTS, 1)?;
    d.set_item("timing", timing_dict(py, &sums.timing)?)?;
    Ok(d)
}

/// Per-cell sums as columns: run, ix, iz, then one per slot, in `slots` order; the first
/// `counts` slots hold row counts and become integer columns.
pub(crate) fn cell_columns<'py, const N: usize>(
    py: Python<'py>,
    cells: &[(i64, i32, i32, &[f64; N])],
    slots: &[&str; N],
    counts: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("run", array(cells.iter().map(|c| c.0).collect()))?;
    d.set_item("ix", array(cells.iter().map(|c| c.1).collect()))?;
    d.set_item("iz", array(cells.iter().map(|c| c.2).collect()))?;
    for (k, name) in slots.iter().enumerate() {
        if k < counts {
            d.set_item(*name, array(cells.iter().map(|c| c.3[k] as u64).collect()))?;
        } else {
            d.set_item(*name, array(cells.iter().map(|c| c.3[k]).collect()))?;
        }
    }
    Ok(d)
}

/// CPU time of a pass: decode and kernel seconds, work items.
fn timing_dict<'py>(py: Python<'py>, t: &PassTiming) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("decode_s", t.decode_ns as f64 * 1e-9)?;
    d.set_item("kernel_s", t.kernel_ns as f64 * 1e-9)?;
    d.set_item("items", t.items)?;
    Ok(d)
}

/// The codecs of a Parquet file's column chunks, by pyarrow's names; `DatasetError` naming
/// the file for a footer that cannot be read.
#[pyfunction]
fn column_codecs(path: std::path::PathBuf) -> Result<Vec<&'static str>> {
    drumrheo_fields::row_group_columns::column_codecs(&path)
        .map_err(|e| Error::Dataset(format!("{}: {e}", path.display())))
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(column_codecs, m)?)?;
    m.add_function(wrap_pyfunction!(surface_sums, m)?)?;
    m.add_function(wrap_pyfunction!(field_sums, m)?)?;
    Ok(())
}
