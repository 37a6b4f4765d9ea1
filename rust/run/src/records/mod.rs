//! Parquet sinks: the engine's side of the dataset contract (docs/dataset.md).
//!
//! One [`ParquetSink`] writes one part file of one table (`grains`, `contacts` or `stats`) of one
//! run. Three properties matter more than anything else here:
//!
//! * **Crash safety.** Data goes to `<final>.tmp`; only [`ParquetSink::finish`] fsyncs it and
//!   renames it to its final name (then fsyncs the directory so the rename itself survives a power
//!   cut). A killed run therefore never leaves a file that looks complete, and a sink dropped
//!   without `finish` deletes its partial file ([`atomic`]).
//! * **Bounded memory and low overhead.** Each frame is copied into column `Vec`s and handed to the
//!   Parquet encoder as soon as `BATCH_ROWS` rows are buffered, so a paper-sized frame is encoded
//!   (and its pages compressed) on the step that produced it instead of in a burst every
//!   `frames_per_row_group` frames (a burst also measured slower: benchmarks/README.md). The row
//!   group is closed every `frames_per_row_group` frames, so what stays in memory is one row group
//!   of *compressed* pages plus one batch of raw columns, whatever the length of the run. The
//!   raw columns keep their Parquet physical types and their allocations from batch to batch
//!   ([`buffers`]); a row group's columns are encoded side by side in memory and reach the file
//!   whole when it closes ([`column_chunks`]).
//! * **Determinism.** Same inputs give byte-identical files: the parquet writer embeds no
//!   timestamp, `created_by` is pinned to `"drumrheo <version>"`, and the only metadata are ours
//!   (`drumrheo`), a function of the inputs ([`metadata`]).
//!
//! Files: [`schema`] (the tables' columns), [`metadata`] (what a file says about itself),
//! [`options`] (encoder settings and why), [`buffers`] (the raw columns), [`column_chunks`]
//! (the open row group), [`sink`] (the writer),
//! [`atomic`] (the `.tmp` + rename helper, also used for checkpoints).

pub mod atomic;
mod buffers;
mod column_chunks;
pub mod metadata;
mod options;
pub mod schema;
pub mod sink;

#[cfg(test)]
mod bench;
#[cfg(test)]
mod fixtures;
#[cfg(test)]
mod tests;

pub use atomic::write_atomic;
pub use metadata::{CREATED_BY, METADATA_KEY};
pub use schema::{ContactColumns, GrainColumns, StatsRow, Table};
pub use sink::ParquetSink;
