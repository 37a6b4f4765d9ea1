//! drumrheo-fields: the compiled accumulate kernel of the analysis (`drumrheo.fields`).
//!
//! One idea: read grains Parquet files and add their rows into per-cell sums. [`field_sums`]
//! runs the surface and field passes over work items; [`overlap`] gives the exact disk–cell
//! overlaps, [`dense_grid`] the cells the sums go into, [`row_group_columns`] the projected
//! columns of a row group, read by the parquet crate. [`lagrangian`] is the per-grain pass
//! over consecutive frames (affine fits, D²_min, δ_L), binned on the same grid.
//!
//! It reads the dataset's schema and nothing else: it must not depend on the engine or the run
//! crate, so it analyses files written by any engine that follows the schema.

pub mod dense_grid;
pub mod field_sums;
pub mod lagrangian;
pub mod overlap;
pub mod row_group_columns;
mod simd;
