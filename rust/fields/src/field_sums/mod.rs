//! The compiled accumulate kernel of the analysis: the row-level work of both passes of
//! `drumrheo.fields` (the surface pass and the field-sums pass, docs/physics.md §4), reading the
//! grains Parquet files itself and returning additive sums per cell. The polars expressions of
//! `drumrheo.fields.reference` stay the reference implementation; this module computes, row for
//! row, the same formulas, so the two agree to the round-off of the summation order
//! (tests/test_field_kernels.py).
//!
//! Why a kernel: polars pays one elementwise pass over a column per operation, and the exact
//! disk–cell overlap needs some forty of them plus a hash group-by; here a chunk of rows takes a
//! few loops over contiguous columns and adds into a dense cell grid (`dense_grid`), the
//! overlaps computed by `overlap`, the columns read by `row_group_columns` (the parquet crate's
//! readers). benchmarks/README.md (analysis) has the figures.
//!
//! * [`items`]: work items, (file, row group) pairs. Each item reads only the columns it needs
//!   (projection), chunk by chunk, into its own partial sums on a dense grid covering the cells
//!   it touched; the partials are merged into the result sequentially, in item index order.
//!   Items are computed in parallel (rayon) in windows of a few per thread, so memory holds a
//!   window of partial grids (cells, not rows), and the result is bit-identical whatever the
//!   number of threads: every item starts from zero and the merge order is fixed. Partial grids
//!   are reused (reset, not reallocated) from item to item.
//! * [`cells`]: the cell of every row of a chunk, in one vectorized pass.
//! * [`surface`] and [`field`]: the two passes. A chunk is processed in passes over its
//!   columns: cell indices (and the rotation into the analysis frame) for every row, then the
//!   overlaps, then the additions into the grid. The first two are loops without branches that
//!   the compiler vectorizes; only the additions, which scatter into cells, are a row at a time.
//!
//! Validation of the files (the `drumrheo` metadata, column names and types) happens in Python
//! (`drumrheo.data.dataset`) before this runs; the checks here are a second line that names the
//! file and the column, never a panic.

mod cells;
mod field;
mod items;
mod surface;

use std::fmt;
use std::path::{Path, PathBuf};

pub use crate::dense_grid::DenseGrid;
pub use field::{
    add_field_rows, field_sums, FieldParams, FieldRows, FieldScratch, FieldSums, FIELD_SLOTS,
    N_FIELD,
};
pub use items::PassTiming;
pub use surface::{
    add_surface_rows, surface_sums, SurfaceRows, SurfaceScratch, SurfaceSums, SURFACE_SLOTS,
};

/// A failure of the kernel, naming the file (and the column when one is at fault).
#[derive(Debug, Clone, PartialEq)]
pub struct KernelError(pub String);

impl fmt::Display for KernelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for KernelError {}

pub(crate) type Result<T> = std::result::Result<T, KernelError>;

pub(crate) fn err_at(path: &Path, what: impl fmt::Display) -> KernelError {
    KernelError(format!("{}: {what}", path.display()))
}

/// One grains file and the run it belongs to (from its hive partition).
#[derive(Debug, Clone)]
pub struct GrainsFile {
    pub path: PathBuf,
    pub run: i64,
}

pub(crate) fn check_positive(name: &str, v: f64) -> Result<()> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(KernelError(format!("{name} = {v}: expected > 0")))
    }
}
