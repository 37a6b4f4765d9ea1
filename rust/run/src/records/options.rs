//! How the Parquet encoder is set: compression, encodings, statistics, batch size.
//!
//! The choices below were measured with `bench_grain_frame` (records/bench.rs); the figures are
//! in benchmarks/README.md (the recorder section), the reasoning here:
//!
//! * zstd level 1 rather than 3: 3 costs noticeably more time for a fraction of a percent of the
//!   bytes. Most bytes are float mantissas of simulation state, which no entropy coder
//!   compresses; what zstd saves lives in the exponent and sign bytes. (−1 would be slightly
//!   faster still; not worth leaving the level every tool defaults to.)
//! * BYTE_STREAM_SPLIT for the continuous float columns: it groups the k-th byte of every value,
//!   so the exponent bytes sit together and zstd finds them: smaller than PLAIN for about the
//!   same time. polars and pyarrow read it.
//! * Dictionary encoding off for those columns: every value is distinct, so the dictionary only
//!   costs hashing (several times slower) and a dictionary page before the writer falls back to
//!   PLAIN. It stays on for columns with few distinct values per row group (frame, t,
//!   n_contacts, status, phase, …), which it turns into a handful of RLE runs.
//! * `grain` is DELTA_BINARY_PACKED: it counts 0, 1, 2, … in every frame, which delta coding
//!   stores in a few bits per value without a dictionary as long as the frame.
//! * Chunk statistics only: row-group min/max let a scan skip row groups by `frame`; page indexes
//!   buy nothing for scans that read every row.

use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties, WriterVersion};
use parquet::schema::types::ColumnPath;

use super::metadata::{CREATED_BY, METADATA_KEY};
use super::schema::Table;

/// Rows buffered before they are handed to the encoder. Below a few thousand rows the fixed cost
/// per batch (one column writer call per column) starts to show; above, the raw buffer just
/// grows. A 7183-grain frame is one batch; a few-hundred-grain `quick` frame waits for a dozen.
pub(super) const BATCH_ROWS: usize = 4096;

/// Encoder settings. One constant, [`Tuning::CHOSEN`], is what the sinks use; the benchmark
/// builds others to measure the alternatives.
#[derive(Debug, Clone, Copy)]
pub(super) struct Tuning {
    /// `None`: uncompressed (the benchmark's floor).
    pub(super) zstd_level: Option<i32>,
    pub(super) float_dictionary: bool,
    pub(super) float_byte_stream_split: bool,
    pub(super) statistics: EnabledStatistics,
    pub(super) batch_rows: usize,
}

impl Tuning {
    pub(super) const CHOSEN: Tuning = Tuning {
        zstd_level: Some(1),
        float_dictionary: false,
        float_byte_stream_split: true,
        statistics: EnabledStatistics::Chunk,
        batch_rows: BATCH_ROWS,
    };
}

pub(super) fn writer_properties(
    table: Table,
    metadata_json: &str,
    tuning: Tuning,
) -> WriterProperties {
    let compression = match tuning.zstd_level {
        Some(level) => Compression::ZSTD(ZstdLevel::try_new(level).expect("valid zstd level")),
        None => Compression::UNCOMPRESSED,
    };
    let mut builder = WriterProperties::builder()
        .set_created_by(CREATED_BY.to_string())
        // V1 pages: what every reader (polars, pyarrow, duckdb) has read for a decade.
        .set_writer_version(WriterVersion::PARQUET_1_0)
        .set_compression(compression)
        // Row groups are cut by frame count in `end_frame`, never by the writer mid-frame.
        .set_max_row_group_row_count(None)
        // Chunk min/max let polars skip row groups by frame; page-level indexes buy nothing
        // for scans that read every row.
        .set_statistics_enabled(tuning.statistics)
        .set_key_value_metadata(Some(vec![KeyValue::new(
            METADATA_KEY.to_string(),
            metadata_json.to_string(),
        )]));
    for &name in table.continuous_columns() {
        let path = ColumnPath::from(name);
        builder = builder.set_column_dictionary_enabled(path.clone(), tuning.float_dictionary);
        if tuning.float_byte_stream_split {
            builder = builder.set_column_encoding(path, Encoding::BYTE_STREAM_SPLIT);
        }
    }
    if table == Table::Grains {
        builder = builder
            .set_column_dictionary_enabled("grain".into(), false)
            .set_column_encoding("grain".into(), Encoding::DELTA_BINARY_PACKED);
    }
    builder.build()
}
