//! How the Parquet encoder is set: compression, encodings, statistics, batch size.
//!
//! The choices below were measured with `bench_grain_frame` (records/bench.rs, the writer) and
//! `benchmarks/analysis.py` (the reader); the figures are in benchmarks/README.md (the recorder
//! and analysis sections), the reasoning here:
//!
//! * The grains table's per-row floats (x, y, vx, vy, omega and the moments) are PLAIN and
//!   uncompressed. They are the analysis kernel's input, decoded once per pass over every row,
//!   and PLAIN uncompressed is what the parquet crate decodes with a copy. Compressed, they save
//!   about 10 % of the file: their bytes are float mantissas of simulation state, which no
//!   entropy coder compresses; only the exponent and sign bytes shrink. For that 10 %, zstd (on
//!   BYTE_STREAM_SPLIT or PLAIN values) and the crate's byte-at-a-time BYTE_STREAM_SPLIT decoder
//!   cost about 2.5× the decode time, which made the whole analysis ~1.5× slower. `radius`
//!   repeats every frame in grain order, so it keeps zstd, which stores a frame's radii as one
//!   match of the previous frame's (13× smaller).
//! * The other tables' continuous floats (contacts) are BYTE_STREAM_SPLIT with zstd: read once by
//!   polars, whose decoder of it is fast, they are the largest table and the 10 % counts there.
//!   BYTE_STREAM_SPLIT groups the k-th byte of every value, so zstd finds the exponent bytes
//!   together: smaller than PLAIN for about the same time.
//! * zstd level 1 rather than 3 where a column is compressed: 3 costs noticeably more time for a
//!   fraction of a percent of the bytes. (−1 would be slightly faster still; not worth leaving
//!   the level every tool defaults to.)
//! * Dictionary encoding off for the continuous columns: every value is distinct, so the
//!   dictionary only costs hashing (several times slower) and a dictionary page before the
//!   writer falls back to PLAIN. It stays on for columns with few distinct values per row group
//!   (frame, t, n_contacts, status, phase, …), which it turns into a handful of RLE runs.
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

/// How a table's continuous float columns are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum FloatLayout {
    /// BYTE_STREAM_SPLIT, compressed with the file's codec: the smallest.
    SplitCompressed,
    /// PLAIN, compressed with the file's codec.
    PlainCompressed,
    /// PLAIN and uncompressed: decoding is a copy.
    PlainUncompressed,
}

/// Encoder settings. One constant, [`Tuning::CHOSEN`], is what the sinks use; the benchmark
/// builds others to measure the alternatives.
#[derive(Debug, Clone, Copy)]
pub(super) struct Tuning {
    /// `None`: uncompressed (the benchmark's floor).
    pub(super) zstd_level: Option<i32>,
    pub(super) float_dictionary: bool,
    /// the grains table's per-row floats (what the analysis kernel decodes on every pass)
    pub(super) grains_floats: FloatLayout,
    /// the other tables' continuous floats
    pub(super) other_floats: FloatLayout,
    pub(super) statistics: EnabledStatistics,
    pub(super) batch_rows: usize,
}

impl Tuning {
    pub(super) const CHOSEN: Tuning = Tuning {
        zstd_level: Some(1),
        float_dictionary: false,
        grains_floats: FloatLayout::PlainUncompressed,
        other_floats: FloatLayout::SplitCompressed,
        statistics: EnabledStatistics::Chunk,
        batch_rows: BATCH_ROWS,
    };
}

/// Grains columns that repeat frame after frame (in grain order): compressed whatever the
/// layout of the per-row floats, since a frame of them is one match of the previous frame's.
const FRAME_REPEATING: [&str; 1] = ["radius"];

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
        let layout = match table {
            Table::Grains if FRAME_REPEATING.contains(&name) => FloatLayout::PlainCompressed,
            Table::Grains => tuning.grains_floats,
            _ => tuning.other_floats,
        };
        match layout {
            FloatLayout::SplitCompressed => {
                builder = builder.set_column_encoding(path, Encoding::BYTE_STREAM_SPLIT);
            }
            FloatLayout::PlainCompressed => {}
            FloatLayout::PlainUncompressed => {
                builder = builder.set_column_compression(path, Compression::UNCOMPRESSED);
            }
        }
    }
    if table == Table::Grains {
        builder = builder
            .set_column_dictionary_enabled("grain".into(), false)
            .set_column_encoding("grain".into(), Encoding::DELTA_BINARY_PACKED);
    }
    builder.build()
}
