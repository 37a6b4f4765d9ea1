//! Parquet sinks: the engine's side of the dataset contract (docs/dataset.md).
//!
//! One [`ParquetSink`] writes one part file of one table (`grains`, `contacts` or `stats`) of one
//! run. Three properties matter more than anything else here:
//!
//! * **Crash safety.** Data goes to `<final>.tmp`; only [`ParquetSink::finish`] fsyncs it and
//!   renames it to its final name (then fsyncs the directory so the rename itself survives a power
//!   cut). A killed run therefore never leaves a file that looks complete, and a sink dropped
//!   without `finish` deletes its partial file.
//! * **Bounded memory and low overhead.** Each frame is copied into column `Vec`s and handed to the
//!   Parquet encoder as soon as `BATCH_ROWS` rows are buffered, so a 7183-grain frame is encoded
//!   (and its pages compressed) on the step that produced it instead of in a burst every
//!   `frames_per_row_group` frames (a burst that also measured slower: 1.40 vs 1.28 ms per
//!   frame). The row group is closed every `frames_per_row_group` frames, so what stays in
//!   memory is one row group of *compressed* pages (≈ 66 B × grains × frames_per_row_group) plus
//!   one batch of raw columns, whatever the length of the run. The `Vec`s are lent to Arrow
//!   without copying and taken back after each batch, so a warm sink allocates nothing per frame.
//! * **Determinism.** Same inputs give byte-identical files: the parquet writer embeds no
//!   timestamp, `created_by` is pinned to `"drumrheo <version>"`, and the only metadata are ours
//!   (`drumrheo`) and the Arrow schema, both functions of the inputs. The Arrow schema's metadata
//!   map must keep a single entry: it is a `HashMap`, so several would serialise in random order.
//!
//! Encoding choices, from `bench_grain_frame` (7183 grains, 10 frames per row group, CPU time per
//! frame on the shared 2-core dev machine, bytes per grain-frame; raw data is 94 B):
//!
//! | floats            | zstd 1             | zstd 3      | zstd −1     | none        |
//! |-------------------|--------------------|-------------|-------------|-------------|
//! | BYTE_STREAM_SPLIT | **1.28 ms, 65.7 B** | 1.51, 65.5 | 1.05, 66.6  | 0.80, 76.5  |
//! | PLAIN             | 1.19, 72.2         | 1.38, 72.2  |             |             |
//! | dictionary        |                    | 5.07, 91.2  |             |             |
//!
//! * zstd level 1 rather than 3: 3 costs 18 % more time to save 0.3 % of the bytes. Most bytes are
//!   float mantissas of simulation state, which no entropy coder compresses; what zstd saves lives
//!   in the exponent and sign bytes. (−1 would save another 0.2 ms, 0.3 % of a frame interval;
//!   not worth leaving the level every tool defaults to.)
//! * BYTE_STREAM_SPLIT for the continuous float columns: it groups the k-th byte of every value,
//!   so the exponent bytes sit together and zstd finds them: 9 % smaller than PLAIN for about the
//!   same time. polars and pyarrow read it.
//! * Dictionary encoding off for those columns: every value is distinct, so the dictionary only
//!   costs hashing (4× slower) and a dictionary page before the writer falls back to PLAIN. It
//!   stays on for columns with few distinct values per row group (frame, t, n_contacts, status,
//!   phase, …), which it turns into a handful of RLE runs.
//! * `grain` is DELTA_BINARY_PACKED: it counts 0, 1, 2, … in every frame, which delta coding
//!   stores in a few bits per value without a 7183-entry dictionary.
//! * Chunk statistics only: row-group min/max let a scan skip row groups by `frame`; page indexes
//!   buy nothing for scans that read every row.

use std::collections::HashMap;
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::StringBuilder;
use arrow_array::types::{
    ArrowPrimitiveType, Float32Type, Float64Type, Int32Type, UInt16Type, UInt32Type, UInt64Type,
    UInt8Type,
};
use arrow_array::{Array, ArrayRef, PrimitiveArray, RecordBatch};
use arrow_schema::{ArrowError, DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::errors::ParquetError;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties, WriterVersion};
use parquet::schema::types::ColumnPath;

/// Key of the key-value metadata entry that carries the run description (docs/dataset.md).
pub const METADATA_KEY: &str = "drumrheo";

/// Pinned `created_by`: the parquet crate's default names its own version, which would make files
/// differ between builds that only bumped a dependency.
pub const CREATED_BY: &str = concat!("drumrheo ", env!("CARGO_PKG_VERSION"));

/// Rows buffered before they are handed to the encoder. Below a few thousand rows the fixed cost
/// per batch (one column writer call per column) starts to show; above, the raw buffer just
/// grows. A 7183-grain frame is one batch; a few-hundred-grain `quick` frame waits for a dozen.
const BATCH_ROWS: usize = 4096;

/// Encoder settings. One constant, [`Tuning::CHOSEN`], is what the sinks use; the benchmark
/// builds others to measure the alternatives.
#[derive(Debug, Clone, Copy)]
struct Tuning {
    /// `None`: uncompressed (the benchmark's floor).
    zstd_level: Option<i32>,
    float_dictionary: bool,
    float_byte_stream_split: bool,
    statistics: EnabledStatistics,
    batch_rows: usize,
}

impl Tuning {
    const CHOSEN: Tuning = Tuning {
        zstd_level: Some(1),
        float_dictionary: false,
        float_byte_stream_split: true,
        statistics: EnabledStatistics::Chunk,
        batch_rows: BATCH_ROWS,
    };
}

/// Which table a sink writes; each has its own fixed schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Table {
    /// One row per grain per frame.
    Grains,
    /// One row per contact per frame (optional, `--contacts`).
    Contacts,
    /// One row per statistics sample of the run.
    Stats,
}

impl Table {
    /// Directory name of the table in the dataset (`DIR/<name>/rpm=…/run=…/part-k.parquet`).
    pub fn name(self) -> &'static str {
        match self {
            Table::Grains => "grains",
            Table::Contacts => "contacts",
            Table::Stats => "stats",
        }
    }

    /// The Arrow schema of the table, exactly as docs/dataset.md lists it; every column non-nullable.
    pub fn schema(self) -> SchemaRef {
        let fields: Vec<Field> = self
            .columns()
            .iter()
            .map(|(name, ty)| Field::new(*name, ty.clone(), false))
            .collect();
        Arc::new(Schema::new(fields))
    }

    fn columns(self) -> &'static [(&'static str, DataType)] {
        use DataType::*;
        match self {
            Table::Grains => &[
                ("frame", UInt32),
                ("t", Float64),
                ("grain", UInt32),
                ("radius", Float32),
                ("x", Float64),
                ("y", Float64),
                ("vx", Float64),
                ("vy", Float64),
                ("omega", Float64),
                ("sxx", Float64),
                ("sxy", Float64),
                ("syx", Float64),
                ("syy", Float64),
                ("n_contacts", UInt16),
            ],
            Table::Contacts => &[
                ("frame", UInt32),
                ("i", Int32),
                ("j", Int32),
                ("cx", Float64),
                ("cy", Float64),
                ("nx", Float64),
                ("ny", Float64),
                ("gap", Float64),
                ("rn", Float64),
                ("rt", Float64),
                ("status", UInt8),
            ],
            Table::Stats => &[
                ("frame", Int32),
                ("step", UInt64),
                ("t", Float64),
                ("phase", Utf8),
                ("kinetic_energy", Float64),
                ("active_contacts", UInt32),
                ("candidate_contacts", UInt32),
                ("sweeps_mean", Float64),
                ("sweeps_max", UInt32),
                ("unconverged_steps", UInt32),
                ("max_overlap_d", Float64),
                ("wall_torque", Float64),
                ("wall_power", Float64),
                ("surface_angle_deg", Float64),
            ],
        }
    }

    /// Float columns whose values are all distinct (simulation state), as opposed to `t`,
    /// constant over a frame.
    fn continuous_columns(self) -> &'static [&'static str] {
        match self {
            Table::Grains => &[
                "radius", "x", "y", "vx", "vy", "omega", "sxx", "sxy", "syx", "syy",
            ],
            Table::Contacts => &["cx", "cy", "nx", "ny", "gap", "rn", "rt"],
            // A few hundred rows a file: not worth a special case.
            Table::Stats => &[],
        }
    }
}

/// One recorded frame of the grains, structure of arrays; index = grain id.
#[derive(Debug, Clone, Copy)]
/// Units and frames as in docs/dataset.md's `grains` table (lab frame, SI, per unit thickness).
pub struct GrainColumns<'a> {
    /// m; stored as f32.
    pub radius: &'a [f64],
    /// Centre position, m.
    pub x: &'a [f64],
    /// Centre position, m.
    pub y: &'a [f64],
    /// Velocity at the end of the step, m/s.
    pub vx: &'a [f64],
    /// Velocity at the end of the step, m/s.
    pub vy: &'a [f64],
    /// rad/s, counter-clockwise positive.
    pub omega: &'a [f64],
    /// Σ over the grain's contacts of ℓ_x f_x (ℓ centre → contact point, f force on the grain), N.
    pub sxx: &'a [f64],
    /// Σ ℓ_x f_y, N.
    pub sxy: &'a [f64],
    /// Σ ℓ_y f_x, N.
    pub syx: &'a [f64],
    /// Σ ℓ_y f_y, N.
    pub syy: &'a [f64],
    /// Contacts carrying a non-zero impulse.
    pub n_contacts: &'a [u16],
}

/// One recorded frame of the contacts, structure of arrays; one entry per contact.
#[derive(Debug, Clone, Copy)]
pub struct ContactColumns<'a> {
    /// Grain id.
    pub i: &'a [i32],
    /// Other body: a grain id, `-1` for the drum wall, `-2 - k` for straight wall `k`.
    pub j: &'a [i32],
    /// Contact point, m.
    pub cx: &'a [f64],
    /// Contact point, m.
    pub cy: &'a [f64],
    /// Unit normal, from j into i (docs/physics.md §2.2).
    pub nx: &'a [f64],
    /// Unit normal.
    pub ny: &'a [f64],
    /// Gap, m (docs/physics.md §2.2; negative: overlap).
    pub gap: &'a [f64],
    /// Normal force on i, N per unit thickness (R_n / h, converted by the caller).
    pub rn: &'a [f64],
    /// Tangential force on i, N per unit thickness (R_t / h).
    pub rt: &'a [f64],
    /// 0 open, 1 stick, 2 slip.
    pub status: &'a [u8],
}

/// One row of run statistics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatsRow {
    /// Frame index, `-1` outside the recorded rotation.
    pub frame: i32,
    /// Step index since the start of the run.
    pub step: u64,
    /// Simulated time, s.
    pub t: f64,
    /// `"settling"`, `"transient"` or `"recording"`.
    pub phase: &'static str,
    /// J per unit thickness.
    pub kinetic_energy: f64,
    /// Active contacts, g(q̃) ≤ 0 (docs/physics.md §2.7).
    pub active_contacts: u32,
    /// Candidate pairs from the broad phase (docs/physics.md §2.7).
    pub candidate_contacts: u32,
    /// NLGS sweeps per step, mean.
    pub sweeps_mean: f64,
    /// NLGS sweeps per step, maximum.
    pub sweeps_max: u32,
    /// Steps whose NLGS stopped without converging (docs/physics.md §2.6).
    pub unconverged_steps: u32,
    /// Largest overlap, in mean diameters.
    pub max_overlap_d: f64,
    /// Torque of the drum wall, N·m per unit thickness.
    pub wall_torque: f64,
    /// Power of the drum wall, W per unit thickness.
    pub wall_power: f64,
    /// Angle of the mean free surface, degrees.
    pub surface_angle_deg: f64,
}

/// Every error names the file it concerns, so a failed campaign says which run broke.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Creating, writing, syncing or renaming the file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: std::io::Error,
    },
    /// The parquet encoder refused the data.
    #[error("{}: parquet: {source}", path.display())]
    Parquet {
        /// The file concerned.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: ParquetError,
    },
    /// The columns did not form a valid record batch.
    #[error("{}: arrow: {source}", path.display())]
    Arrow {
        /// The file concerned.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: ArrowError,
    },
    /// The caller broke the contract: mismatched column lengths, wrong table, bad metadata.
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file concerned.
        path: PathBuf,
        /// Which rule was broken, with the offending values.
        message: String,
    },
}

/// A column's storage, lent to Arrow for one batch and taken back afterwards.
///
/// `Buffer::from_vec` wraps the `Vec`'s allocation without copying and `Buffer::into_vec` gives
/// it back once the batch is dropped, so the allocation lives as long as the sink.
struct Col<T: ArrowPrimitiveType> {
    values: Vec<T::Native>,
}

impl<T: ArrowPrimitiveType> Col<T> {
    fn new() -> Self {
        Col { values: Vec::new() }
    }

    fn lend(&mut self) -> ArrayRef {
        let values = std::mem::take(&mut self.values);
        Arc::new(PrimitiveArray::<T>::new(values.into(), None))
    }

    /// Returns whether the allocation came back; if the encoder kept a reference (it does not
    /// in parquet 60) the column simply allocates anew, with the same capacity.
    fn reclaim(&mut self, array: ArrayRef, capacity_hint: usize) -> bool {
        let owned = array.as_any().downcast_ref::<PrimitiveArray<T>>().cloned();
        drop(array);
        let back = owned.and_then(|a| a.into_parts().1.into_inner().into_vec::<T::Native>().ok());
        match back {
            Some(mut v) => {
                v.clear();
                self.values = v;
                true
            }
            None => {
                self.values = Vec::with_capacity(capacity_hint);
                false
            }
        }
    }
}

/// Per-table raw columns, in schema order.
enum Buffers {
    Grains {
        frame: Col<UInt32Type>,
        t: Col<Float64Type>,
        grain: Col<UInt32Type>,
        radius: Col<Float32Type>,
        /// x, y, vx, vy, omega, sxx, sxy, syx, syy.
        reals: [Col<Float64Type>; 9],
        n_contacts: Col<UInt16Type>,
    },
    Contacts {
        frame: Col<UInt32Type>,
        i: Col<Int32Type>,
        j: Col<Int32Type>,
        /// cx, cy, nx, ny, gap, rn, rt.
        reals: [Col<Float64Type>; 7],
        status: Col<UInt8Type>,
    },
    Stats {
        frame: Col<Int32Type>,
        step: Col<UInt64Type>,
        t: Col<Float64Type>,
        phase: StringBuilder,
        kinetic_energy: Col<Float64Type>,
        active_contacts: Col<UInt32Type>,
        candidate_contacts: Col<UInt32Type>,
        sweeps_mean: Col<Float64Type>,
        sweeps_max: Col<UInt32Type>,
        unconverged_steps: Col<UInt32Type>,
        /// max_overlap_d, wall_torque, wall_power, surface_angle_deg.
        tail: [Col<Float64Type>; 4],
    },
}

impl Buffers {
    fn new(table: Table) -> Self {
        match table {
            Table::Grains => Buffers::Grains {
                frame: Col::new(),
                t: Col::new(),
                grain: Col::new(),
                radius: Col::new(),
                reals: std::array::from_fn(|_| Col::new()),
                n_contacts: Col::new(),
            },
            Table::Contacts => Buffers::Contacts {
                frame: Col::new(),
                i: Col::new(),
                j: Col::new(),
                reals: std::array::from_fn(|_| Col::new()),
                status: Col::new(),
            },
            Table::Stats => Buffers::Stats {
                frame: Col::new(),
                step: Col::new(),
                t: Col::new(),
                phase: StringBuilder::new(),
                kinetic_energy: Col::new(),
                active_contacts: Col::new(),
                candidate_contacts: Col::new(),
                sweeps_mean: Col::new(),
                sweeps_max: Col::new(),
                unconverged_steps: Col::new(),
                tail: std::array::from_fn(|_| Col::new()),
            },
        }
    }

    fn rows(&self) -> usize {
        match self {
            Buffers::Grains { frame, .. } => frame.values.len(),
            Buffers::Contacts { frame, .. } => frame.values.len(),
            Buffers::Stats { frame, .. } => frame.values.len(),
        }
    }

    /// Moves the buffered rows into arrays, in schema order, leaving the buffers empty.
    fn lend(&mut self) -> Vec<ArrayRef> {
        let mut out: Vec<ArrayRef> = Vec::with_capacity(14);
        match self {
            Buffers::Grains {
                frame,
                t,
                grain,
                radius,
                reals,
                n_contacts,
            } => {
                out.extend([frame.lend(), t.lend(), grain.lend(), radius.lend()]);
                out.extend(reals.iter_mut().map(Col::lend));
                out.push(n_contacts.lend());
            }
            Buffers::Contacts {
                frame,
                i,
                j,
                reals,
                status,
            } => {
                out.extend([frame.lend(), i.lend(), j.lend()]);
                out.extend(reals.iter_mut().map(Col::lend));
                out.push(status.lend());
            }
            Buffers::Stats {
                frame,
                step,
                t,
                phase,
                kinetic_energy,
                active_contacts,
                candidate_contacts,
                sweeps_mean,
                sweeps_max,
                unconverged_steps,
                tail,
            } => {
                out.extend([frame.lend(), step.lend(), t.lend()]);
                // Stats are a few hundred rows per file: a fresh string buffer costs nothing.
                out.push(Arc::new(phase.finish()));
                out.extend([
                    kinetic_energy.lend(),
                    active_contacts.lend(),
                    candidate_contacts.lend(),
                    sweeps_mean.lend(),
                    sweeps_max.lend(),
                    unconverged_steps.lend(),
                ]);
                out.extend(tail.iter_mut().map(Col::lend));
            }
        }
        out
    }

    /// Takes the allocations back from a written batch; returns how many columns had to
    /// allocate anew (0 once warm; the tests check it).
    fn reclaim(&mut self, arrays: Vec<ArrayRef>, hint: usize) -> usize {
        let mut it = arrays.into_iter();
        let mut next = || it.next().expect("one array per column");
        let mut lost = 0;
        let mut r = |ok: bool| lost += usize::from(!ok);
        match self {
            Buffers::Grains {
                frame,
                t,
                grain,
                radius,
                reals,
                n_contacts,
            } => {
                r(frame.reclaim(next(), hint));
                r(t.reclaim(next(), hint));
                r(grain.reclaim(next(), hint));
                r(radius.reclaim(next(), hint));
                for c in reals.iter_mut() {
                    r(c.reclaim(next(), hint));
                }
                r(n_contacts.reclaim(next(), hint));
            }
            Buffers::Contacts {
                frame,
                i,
                j,
                reals,
                status,
            } => {
                r(frame.reclaim(next(), hint));
                r(i.reclaim(next(), hint));
                r(j.reclaim(next(), hint));
                for c in reals.iter_mut() {
                    r(c.reclaim(next(), hint));
                }
                r(status.reclaim(next(), hint));
            }
            Buffers::Stats {
                frame,
                step,
                t,
                phase: _,
                kinetic_energy,
                active_contacts,
                candidate_contacts,
                sweeps_mean,
                sweeps_max,
                unconverged_steps,
                tail,
            } => {
                r(frame.reclaim(next(), hint));
                r(step.reclaim(next(), hint));
                r(t.reclaim(next(), hint));
                let _phase = next();
                r(kinetic_energy.reclaim(next(), hint));
                r(active_contacts.reclaim(next(), hint));
                r(candidate_contacts.reclaim(next(), hint));
                r(sweeps_mean.reclaim(next(), hint));
                r(sweeps_max.reclaim(next(), hint));
                r(unconverged_steps.reclaim(next(), hint));
                for c in tail.iter_mut() {
                    r(c.reclaim(next(), hint));
                }
            }
        }
        lost
    }
}

/// One part file of one table of one run, written to `<final>.tmp` until [`finish`](Self::finish).
///
/// After a write error the file is in an unknown state: drop or [`abort`](Self::abort) the sink.
pub struct ParquetSink {
    final_path: PathBuf,
    tmp_path: PathBuf,
    table: Table,
    schema: SchemaRef,
    /// `None` once finished or aborted; Drop deletes the `.tmp` file while it is `Some`.
    writer: Option<ArrowWriter<File>>,
    buffers: Buffers,
    frames_per_row_group: usize,
    batch_rows: usize,
    frames_in_group: usize,
    /// Largest batch seen, so a column that must allocate anew does so only once.
    batch_capacity: usize,
    lost_allocations: usize,
}

impl std::fmt::Debug for ParquetSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParquetSink")
            .field("final_path", &self.final_path)
            .field("table", &self.table)
            .field("open", &self.writer.is_some())
            .field("frames_per_row_group", &self.frames_per_row_group)
            .field("frames_in_group", &self.frames_in_group)
            .finish()
    }
}

impl ParquetSink {
    /// Opens `<final_path>.tmp` for writing (creating the parent directories);
    /// `metadata_json` (a JSON object) goes in the key-value metadata under key `"drumrheo"`.
    /// A row group is closed every `frames_per_row_group` frames (for stats, rows).
    pub fn create(
        final_path: &Path,
        table: Table,
        metadata_json: &str,
        frames_per_row_group: usize,
    ) -> Result<Self, RecordError> {
        Self::create_tuned(
            final_path,
            table,
            metadata_json,
            frames_per_row_group,
            Tuning::CHOSEN,
        )
    }

    fn create_tuned(
        final_path: &Path,
        table: Table,
        metadata_json: &str,
        frames_per_row_group: usize,
        tuning: Tuning,
    ) -> Result<Self, RecordError> {
        let invalid = |message: String| RecordError::Invalid {
            path: final_path.to_path_buf(),
            message,
        };
        if frames_per_row_group == 0 {
            return Err(invalid("frames_per_row_group must be at least 1".into()));
        }
        // The analysis trusts this entry blindly; refuse to write a file it could not parse.
        match serde_json::from_str::<serde_json::Value>(metadata_json) {
            Ok(v) if v.is_object() => {}
            Ok(_) => return Err(invalid("metadata_json is not a JSON object".into())),
            Err(e) => return Err(invalid(format!("metadata_json is not valid JSON: {e}"))),
        }

        let tmp_path = tmp_path_for(final_path);
        let io = |source| RecordError::Io {
            path: tmp_path.clone(),
            source,
        };
        if let Some(dir) = final_path.parent().filter(|d| !d.as_os_str().is_empty()) {
            fs::create_dir_all(dir).map_err(io)?;
        }
        let file = File::create(&tmp_path).map_err(io)?;

        // Also in the Arrow schema's metadata: pyarrow shows a file's key-value metadata only
        // through the embedded Arrow schema when there is one, so without this
        // `pq.read_schema(f).metadata` would lack the entry.
        let schema = Arc::new(
            table
                .schema()
                .as_ref()
                .clone()
                .with_metadata(HashMap::from([(
                    METADATA_KEY.to_string(),
                    metadata_json.to_string(),
                )])),
        );
        let props = writer_properties(table, metadata_json, tuning);
        let writer = ArrowWriter::try_new(file, schema.clone(), Some(props)).map_err(|source| {
            let _ = fs::remove_file(&tmp_path);
            RecordError::Parquet {
                path: tmp_path.clone(),
                source,
            }
        })?;

        Ok(ParquetSink {
            final_path: final_path.to_path_buf(),
            tmp_path,
            table,
            schema,
            writer: Some(writer),
            buffers: Buffers::new(table),
            frames_per_row_group,
            batch_rows: tuning.batch_rows,
            frames_in_group: 0,
            batch_capacity: 0,
            lost_allocations: 0,
        })
    }

    /// The table this sink writes.
    pub fn table(&self) -> Table {
        self.table
    }

    /// Where the file will be once finished.
    pub fn final_path(&self) -> &Path {
        &self.final_path
    }

    /// One row per grain, grain id = index.
    pub fn write_grains(
        &mut self,
        frame: u32,
        t: f64,
        cols: &GrainColumns,
    ) -> Result<(), RecordError> {
        self.expect_table(Table::Grains, "write_grains")?;
        let n = cols.radius.len();
        let lengths = [
            ("x", cols.x.len()),
            ("y", cols.y.len()),
            ("vx", cols.vx.len()),
            ("vy", cols.vy.len()),
            ("omega", cols.omega.len()),
            ("sxx", cols.sxx.len()),
            ("sxy", cols.sxy.len()),
            ("syx", cols.syx.len()),
            ("syy", cols.syy.len()),
            ("n_contacts", cols.n_contacts.len()),
        ];
        self.check_lengths("radius", n, &lengths)?;
        if u32::try_from(n).is_err() {
            return Err(self.invalid(format!("{n} grains do not fit u32 grain ids")));
        }
        let Buffers::Grains {
            frame: frame_col,
            t: t_col,
            grain,
            radius,
            reals,
            n_contacts,
        } = &mut self.buffers
        else {
            unreachable!("buffers match the table, checked above")
        };
        frame_col.values.extend(std::iter::repeat_n(frame, n));
        t_col.values.extend(std::iter::repeat_n(t, n));
        grain.values.extend(0..n as u32);
        // The schema stores radii as f32: they are drawn once and 7 digits are plenty.
        radius.values.extend(cols.radius.iter().map(|&r| r as f32));
        let sources = [
            cols.x, cols.y, cols.vx, cols.vy, cols.omega, cols.sxx, cols.sxy, cols.syx, cols.syy,
        ];
        for (col, src) in reals.iter_mut().zip(sources) {
            col.values.extend_from_slice(src);
        }
        n_contacts.values.extend_from_slice(cols.n_contacts);
        self.end_frame()
    }

    /// One row per contact.
    pub fn write_contacts(&mut self, frame: u32, cols: &ContactColumns) -> Result<(), RecordError> {
        self.expect_table(Table::Contacts, "write_contacts")?;
        let n = cols.i.len();
        let lengths = [
            ("j", cols.j.len()),
            ("cx", cols.cx.len()),
            ("cy", cols.cy.len()),
            ("nx", cols.nx.len()),
            ("ny", cols.ny.len()),
            ("gap", cols.gap.len()),
            ("rn", cols.rn.len()),
            ("rt", cols.rt.len()),
            ("status", cols.status.len()),
        ];
        self.check_lengths("i", n, &lengths)?;
        let Buffers::Contacts {
            frame: frame_col,
            i,
            j,
            reals,
            status,
        } = &mut self.buffers
        else {
            unreachable!("buffers match the table, checked above")
        };
        frame_col.values.extend(std::iter::repeat_n(frame, n));
        i.values.extend_from_slice(cols.i);
        j.values.extend_from_slice(cols.j);
        let sources = [
            cols.cx, cols.cy, cols.nx, cols.ny, cols.gap, cols.rn, cols.rt,
        ];
        for (col, src) in reals.iter_mut().zip(sources) {
            col.values.extend_from_slice(src);
        }
        status.values.extend_from_slice(cols.status);
        self.end_frame()
    }

    /// One row; for this table a "frame" of `frames_per_row_group` is one row.
    pub fn write_stats(&mut self, row: &StatsRow) -> Result<(), RecordError> {
        self.expect_table(Table::Stats, "write_stats")?;
        let Buffers::Stats {
            frame,
            step,
            t,
            phase,
            kinetic_energy,
            active_contacts,
            candidate_contacts,
            sweeps_mean,
            sweeps_max,
            unconverged_steps,
            tail,
        } = &mut self.buffers
        else {
            unreachable!("buffers match the table, checked above")
        };
        frame.values.push(row.frame);
        step.values.push(row.step);
        t.values.push(row.t);
        phase.append_value(row.phase);
        kinetic_energy.values.push(row.kinetic_energy);
        active_contacts.values.push(row.active_contacts);
        candidate_contacts.values.push(row.candidate_contacts);
        sweeps_mean.values.push(row.sweeps_mean);
        sweeps_max.values.push(row.sweeps_max);
        unconverged_steps.values.push(row.unconverged_steps);
        let values = [
            row.max_overlap_d,
            row.wall_torque,
            row.wall_power,
            row.surface_angle_deg,
        ];
        for (col, v) in tail.iter_mut().zip(values) {
            col.values.push(v);
        }
        self.end_frame()
    }

    /// Flushes, closes, fsyncs and renames `.tmp` → final; returns the file's size in bytes.
    pub fn finish(mut self) -> Result<u64, RecordError> {
        let result = self.finish_inner();
        if result.is_err() {
            // Whatever is on disk is not a complete file; Drop would delete it too, but only
            // while `writer` is set, and finish_inner has taken it.
            let _ = fs::remove_file(&self.tmp_path);
        }
        result
    }

    fn finish_inner(&mut self) -> Result<u64, RecordError> {
        self.write_buffered()?;
        let writer = self
            .writer
            .take()
            .expect("sink is open until finish or abort");
        // into_inner closes the last row group and writes the footer.
        let file = writer.into_inner().map_err(|e| self.parquet_err(e))?;
        let io = |source| RecordError::Io {
            path: self.tmp_path.clone(),
            source,
        };
        file.sync_all().map_err(io)?;
        let bytes = file.metadata().map_err(io)?.len();
        drop(file);
        fs::rename(&self.tmp_path, &self.final_path).map_err(io)?;
        sync_parent_dir(&self.final_path).map_err(|source| RecordError::Io {
            path: self.final_path.clone(),
            source,
        })?;
        Ok(bytes)
    }

    /// Drops the partial file.
    pub fn abort(self) {
        // Drop does the work, so that a sink lost to a panic or an early `?` cleans up the same way.
    }

    fn end_frame(&mut self) -> Result<(), RecordError> {
        self.frames_in_group += 1;
        let group_done = self.frames_in_group >= self.frames_per_row_group;
        if group_done || self.buffers.rows() >= self.batch_rows {
            self.write_buffered()?;
        }
        if group_done {
            let writer = self.writer.as_mut().expect("sink is open");
            let flushed = writer.flush();
            flushed.map_err(|e| self.parquet_err(e))?;
            self.frames_in_group = 0;
        }
        Ok(())
    }

    /// Hands the buffered rows to the encoder as one record batch and takes the buffers back.
    fn write_buffered(&mut self) -> Result<(), RecordError> {
        let rows = self.buffers.rows();
        if rows == 0 {
            return Ok(());
        }
        self.batch_capacity = self.batch_capacity.max(rows);
        let arrays = self.buffers.lend();
        let batch = RecordBatch::try_new(self.schema.clone(), arrays).map_err(|source| {
            RecordError::Arrow {
                path: self.tmp_path.clone(),
                source,
            }
        })?;
        let writer = self.writer.as_mut().expect("sink is open");
        let written = writer.write(&batch);
        written.map_err(|e| self.parquet_err(e))?;
        let (_, arrays, _) = batch.into_parts();
        self.lost_allocations += self.buffers.reclaim(arrays, self.batch_capacity);
        Ok(())
    }

    fn expect_table(&self, table: Table, call: &str) -> Result<(), RecordError> {
        if self.table == table {
            Ok(())
        } else {
            Err(self.invalid(format!(
                "{call} on a {} sink (expects {} rows)",
                self.table.name(),
                table.name()
            )))
        }
    }

    fn check_lengths(
        &self,
        first: &str,
        n: usize,
        others: &[(&str, usize)],
    ) -> Result<(), RecordError> {
        match others.iter().find(|&&(_, len)| len != n) {
            None => Ok(()),
            Some(&(name, len)) => Err(self.invalid(format!(
                "column {name} has {len} values but {first} has {n}"
            ))),
        }
    }

    fn invalid(&self, message: String) -> RecordError {
        RecordError::Invalid {
            path: self.final_path.clone(),
            message,
        }
    }

    fn parquet_err(&self, source: ParquetError) -> RecordError {
        RecordError::Parquet {
            path: self.tmp_path.clone(),
            source,
        }
    }
}

impl Drop for ParquetSink {
    fn drop(&mut self) {
        if let Some(writer) = self.writer.take() {
            // Close the descriptor before unlinking, for filesystems that care.
            drop(writer);
            let _ = fs::remove_file(&self.tmp_path);
        }
    }
}

/// Crash-safe small-file write (manifests, checkpoints): write `<path>.tmp`, fsync, rename,
/// then fsync the directory so the rename is durable too.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let tmp = tmp_path_for(path);
    let result = (|| {
        let mut file = File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        drop(file);
        fs::rename(&tmp, path)?;
        sync_parent_dir(path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// `<path>.tmp`, keeping the full file name (`part-0.parquet.tmp`), so a reader globbing
/// `*.parquet` never picks up a partial file.
fn tmp_path_for(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".tmp");
    PathBuf::from(name)
}

fn sync_parent_dir(path: &Path) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    // Directories can be opened and fsynced on Unix; elsewhere the rename is as durable as the
    // platform makes it.
    #[cfg(unix)]
    File::open(dir)?.sync_all()?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

fn writer_properties(table: Table, metadata_json: &str, tuning: Tuning) -> WriterProperties {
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

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::cast::AsArray;
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    use std::time::Instant;

    /// A fresh directory under the system temp dir, removed on drop.
    struct TempDir(PathBuf);

    impl TempDir {
        fn new(tag: &str) -> Self {
            use std::sync::atomic::{AtomicUsize, Ordering};
            static COUNTER: AtomicUsize = AtomicUsize::new(0);
            let n = COUNTER.fetch_add(1, Ordering::Relaxed);
            let dir = std::env::temp_dir().join(format!(
                "drumrheo-recorder-{tag}-{}-{n}",
                std::process::id()
            ));
            let _ = fs::remove_dir_all(&dir);
            fs::create_dir_all(&dir).unwrap();
            TempDir(dir)
        }
        fn path(&self) -> &Path {
            &self.0
        }
        fn entries(&self) -> Vec<String> {
            let mut v: Vec<String> = walk(&self.0)
                .into_iter()
                .map(|p| p.strip_prefix(&self.0).unwrap().display().to_string())
                .collect();
            v.sort();
            v
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    fn walk(dir: &Path) -> Vec<PathBuf> {
        let mut out = Vec::new();
        for e in fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p);
            }
        }
        out
    }

    /// SplitMix64: deterministic test data without a dependency.
    struct Rng(u64);
    impl Rng {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        /// Uniform in [0, 1).
        fn uniform(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
        }
        fn normal(&mut self) -> f64 {
            let u = 1.0 - self.uniform();
            let v = self.uniform();
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    /// Owned grain columns resembling the `paper` setup (docs/physics.md): 7183 disks, diameters
    /// uniform in [3.0, 3.6] mm, a jittered triangular packing filling the lower half of a
    /// 0.225 m drum, velocities of a 6 rpm rigid rotation plus 1 cm/s noise, contact moments of
    /// the order of a grain weight times a radius.
    struct Frame {
        radius: Vec<f64>,
        x: Vec<f64>,
        y: Vec<f64>,
        vx: Vec<f64>,
        vy: Vec<f64>,
        omega: Vec<f64>,
        s: [Vec<f64>; 4],
        n_contacts: Vec<u16>,
    }

    impl Frame {
        fn drum(n: usize, seed: u64) -> Frame {
            let mut rng = Rng(seed);
            let (drum_r, d) = (0.225, 3.3e-3);
            let spin = 6.0 * std::f64::consts::TAU / 60.0;
            let mut f = Frame {
                radius: Vec::with_capacity(n),
                x: Vec::with_capacity(n),
                y: Vec::with_capacity(n),
                vx: Vec::with_capacity(n),
                vy: Vec::with_capacity(n),
                omega: Vec::with_capacity(n),
                s: std::array::from_fn(|_| Vec::with_capacity(n)),
                n_contacts: Vec::with_capacity(n),
            };
            let dy = d * 3f64.sqrt() / 2.0;
            let mut row = 0;
            'fill: loop {
                let y = -drum_r + d / 2.0 + row as f64 * dy;
                let half = (drum_r * drum_r - y * y).max(0.0).sqrt() - d / 2.0;
                let mut x = -half + if row % 2 == 1 { d / 2.0 } else { 0.0 };
                while x <= half {
                    if f.x.len() == n {
                        break 'fill;
                    }
                    let r = 0.5 * (3.0e-3 + 0.6e-3 * rng.uniform());
                    let (px, py) = (x + 1e-4 * rng.normal(), y + 1e-4 * rng.normal());
                    f.radius.push(r);
                    f.x.push(px);
                    f.y.push(py);
                    f.vx.push(-spin * py + 0.01 * rng.normal());
                    f.vy.push(spin * px + 0.01 * rng.normal());
                    f.omega.push(spin + 5.0 * rng.normal());
                    let load = 2500.0 * std::f64::consts::PI * r * r * 9.81 * r;
                    for s in f.s.iter_mut() {
                        s.push(load * (1.0 + rng.normal()));
                    }
                    f.n_contacts.push((rng.next_u64() % 7) as u16);
                    x += d;
                }
                row += 1;
                assert!(y < drum_r, "drum too small for {n} grains");
            }
            f
        }

        fn cols(&self) -> GrainColumns<'_> {
            GrainColumns {
                radius: &self.radius,
                x: &self.x,
                y: &self.y,
                vx: &self.vx,
                vy: &self.vy,
                omega: &self.omega,
                sxx: &self.s[0],
                sxy: &self.s[1],
                syx: &self.s[2],
                syy: &self.s[3],
                n_contacts: &self.n_contacts,
            }
        }
    }

    struct Contacts {
        i: Vec<i32>,
        j: Vec<i32>,
        reals: [Vec<f64>; 7],
        status: Vec<u8>,
    }

    impl Contacts {
        fn random(n: usize, n_grains: i32, seed: u64) -> Contacts {
            let mut rng = Rng(seed);
            let mut c = Contacts {
                i: vec![],
                j: vec![],
                reals: std::array::from_fn(|_| vec![]),
                status: vec![],
            };
            for k in 0..n {
                let i = (k as i32 * 7) % n_grains;
                c.i.push(i);
                // A few contacts on the drum and on a straight wall, to exercise the sentinels.
                c.j.push(match k % 50 {
                    0 => -1,
                    1 => -2,
                    _ => (i + 1 + (rng.next_u64() % 5) as i32) % n_grains,
                });
                for v in c.reals.iter_mut() {
                    v.push(rng.normal());
                }
                c.status.push((rng.next_u64() % 3) as u8);
            }
            c
        }

        fn cols(&self) -> ContactColumns<'_> {
            let r = &self.reals;
            ContactColumns {
                i: &self.i,
                j: &self.j,
                cx: &r[0],
                cy: &r[1],
                nx: &r[2],
                ny: &r[3],
                gap: &r[4],
                rn: &r[5],
                rt: &r[6],
                status: &self.status,
            }
        }
    }

    fn stats_row(k: usize) -> StatsRow {
        StatsRow {
            frame: if k < 2 { -1 } else { k as i32 - 2 },
            step: 50 * k as u64,
            t: 50.0 * 1e-4 * k as f64,
            phase: ["settling", "transient", "recording"][k.min(2)],
            kinetic_energy: 0.5 + k as f64,
            active_contacts: 1000 + k as u32,
            candidate_contacts: 2000 + k as u32,
            sweeps_mean: 12.5 + k as f64,
            sweeps_max: 40 + k as u32,
            unconverged_steps: k as u32,
            max_overlap_d: 1e-4 * k as f64,
            wall_torque: -3.0 * k as f64,
            wall_power: 2.0 * k as f64,
            surface_angle_deg: 30.0 + 0.1 * k as f64,
        }
    }

    const META: &str = r#"{"schema_version":1,"package_version":"0.1.0","rpm":6.0,"run":0,"seed":42,"config":{"grains":7183}}"#;

    fn read_all(path: &Path) -> (Vec<RecordBatch>, String, usize, SchemaRef) {
        let file = File::open(path).unwrap();
        let builder = ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
        let meta = builder.metadata().file_metadata();
        let kv = meta
            .key_value_metadata()
            .unwrap()
            .iter()
            .find(|kv| kv.key == METADATA_KEY)
            .and_then(|kv| kv.value.clone())
            .unwrap();
        assert_eq!(meta.created_by(), Some(CREATED_BY));
        assert_eq!(
            builder
                .schema()
                .metadata()
                .get(METADATA_KEY)
                .map(String::as_str),
            Some(kv.as_str())
        );
        let row_groups = builder.metadata().num_row_groups();
        let schema = builder.schema().clone();
        let batches = builder
            .build()
            .unwrap()
            .collect::<Result<Vec<_>, _>>()
            .unwrap();
        (batches, kv, row_groups, schema)
    }

    fn concat(batches: &[RecordBatch], col: &str) -> Vec<ArrayRef> {
        batches
            .iter()
            .map(|b| b.column_by_name(col).unwrap().clone())
            .collect()
    }

    fn f64s(batches: &[RecordBatch], col: &str) -> Vec<f64> {
        concat(batches, col)
            .iter()
            .flat_map(|a| a.as_primitive::<Float64Type>().values().to_vec())
            .collect()
    }

    fn prims<T: ArrowPrimitiveType>(batches: &[RecordBatch], col: &str) -> Vec<T::Native> {
        concat(batches, col)
            .iter()
            .flat_map(|a| a.as_primitive::<T>().values().to_vec())
            .collect()
    }

    fn assert_schema(schema: &Schema, table: Table) {
        let expected = table.schema();
        assert_eq!(schema.fields().len(), expected.fields().len());
        for (got, want) in schema.fields().iter().zip(expected.fields()) {
            assert_eq!(got.name(), want.name());
            assert_eq!(got.data_type(), want.data_type(), "column {}", got.name());
            assert!(!got.is_nullable(), "column {} nullable", got.name());
        }
    }

    #[test]
    fn grains_round_trip() {
        let dir = TempDir::new("grains");
        let path = dir.path().join("grains/rpm=6/run=0/part-0.parquet");
        let frames: Vec<Frame> = (0..5).map(|k| Frame::drum(300, k)).collect();
        let mut sink = ParquetSink::create(&path, Table::Grains, META, 2).unwrap();
        assert!(tmp_path_for(&path).exists());
        for (k, f) in frames.iter().enumerate() {
            sink.write_grains(k as u32, 0.1 * k as f64, &f.cols())
                .unwrap();
        }
        let bytes = sink.finish().unwrap();
        assert_eq!(bytes, fs::metadata(&path).unwrap().len());
        assert_eq!(
            dir.entries(),
            vec!["grains/rpm=6/run=0/part-0.parquet".to_string()]
        );

        let (batches, kv, row_groups, schema) = read_all(&path);
        assert_eq!(kv, META);
        assert_schema(&schema, Table::Grains);
        // 5 frames at 2 per row group: 2 + 2 + 1.
        assert_eq!(row_groups, 3);
        let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
        assert_eq!(rows, 5 * 300);

        let frame = prims::<UInt32Type>(&batches, "frame");
        let grain = prims::<UInt32Type>(&batches, "grain");
        let t = f64s(&batches, "t");
        let radius = prims::<Float32Type>(&batches, "radius");
        let n_contacts = prims::<UInt16Type>(&batches, "n_contacts");
        let cols = ["x", "y", "vx", "vy", "omega", "sxx", "sxy", "syx", "syy"];
        let reals: Vec<Vec<f64>> = cols.iter().map(|c| f64s(&batches, c)).collect();
        for (k, f) in frames.iter().enumerate() {
            let src = [
                &f.x, &f.y, &f.vx, &f.vy, &f.omega, &f.s[0], &f.s[1], &f.s[2], &f.s[3],
            ];
            for g in 0..300 {
                let row = k * 300 + g;
                assert_eq!(frame[row], k as u32);
                assert_eq!(grain[row], g as u32);
                assert_eq!(t[row], 0.1 * k as f64);
                assert_eq!(radius[row], f.radius[g] as f32);
                assert_eq!(n_contacts[row], f.n_contacts[g]);
                for (c, s) in reals.iter().zip(src) {
                    // Bit-exact: the format stores f64 losslessly.
                    assert_eq!(c[row].to_bits(), s[g].to_bits());
                }
            }
        }
    }

    #[test]
    fn contacts_round_trip() {
        let dir = TempDir::new("contacts");
        let path = dir.path().join("part-0.parquet");
        let frames: Vec<Contacts> = (0..3)
            .map(|k| Contacts::random(500 + 10 * k, 300, k as u64))
            .collect();
        let mut sink = ParquetSink::create(&path, Table::Contacts, META, 8).unwrap();
        for (k, c) in frames.iter().enumerate() {
            sink.write_contacts(k as u32, &c.cols()).unwrap();
        }
        sink.finish().unwrap();
        let (batches, kv, row_groups, schema) = read_all(&path);
        assert_eq!(kv, META);
        assert_schema(&schema, Table::Contacts);
        assert_eq!(row_groups, 1);
        let frame = prims::<UInt32Type>(&batches, "frame");
        let i = prims::<Int32Type>(&batches, "i");
        let j = prims::<Int32Type>(&batches, "j");
        let status = prims::<UInt8Type>(&batches, "status");
        let names = ["cx", "cy", "nx", "ny", "gap", "rn", "rt"];
        let reals: Vec<Vec<f64>> = names.iter().map(|c| f64s(&batches, c)).collect();
        assert_eq!(frame.len(), 500 + 510 + 520);
        let mut row = 0;
        for (k, c) in frames.iter().enumerate() {
            for m in 0..c.i.len() {
                assert_eq!(frame[row], k as u32);
                assert_eq!(i[row], c.i[m]);
                assert_eq!(j[row], c.j[m]);
                assert_eq!(status[row], c.status[m]);
                for (got, src) in reals.iter().zip(&c.reals) {
                    assert_eq!(got[row].to_bits(), src[m].to_bits());
                }
                row += 1;
            }
        }
        assert!(j.contains(&-1) && j.contains(&-2));
    }

    #[test]
    fn stats_round_trip() {
        let dir = TempDir::new("stats");
        let path = dir.path().join("part-0.parquet");
        let mut sink = ParquetSink::create(&path, Table::Stats, META, 4).unwrap();
        let rows: Vec<StatsRow> = (0..10).map(stats_row).collect();
        for r in &rows {
            sink.write_stats(r).unwrap();
        }
        sink.finish().unwrap();
        let (batches, kv, row_groups, schema) = read_all(&path);
        assert_eq!(kv, META);
        assert_schema(&schema, Table::Stats);
        assert_eq!(row_groups, 3);
        let phase: Vec<String> = concat(&batches, "phase")
            .iter()
            .flat_map(|a| {
                a.as_string::<i32>()
                    .iter()
                    .map(|s| s.unwrap().to_string())
                    .collect::<Vec<_>>()
            })
            .collect();
        let frame = prims::<Int32Type>(&batches, "frame");
        let step = prims::<UInt64Type>(&batches, "step");
        let u32col = |c| prims::<UInt32Type>(&batches, c);
        let (active, candidate) = (u32col("active_contacts"), u32col("candidate_contacts"));
        let (sweeps_max, unconverged) = (u32col("sweeps_max"), u32col("unconverged_steps"));
        let f = |c| f64s(&batches, c);
        let (t, ke, sm) = (f("t"), f("kinetic_energy"), f("sweeps_mean"));
        let (ov, tq, pw, ang) = (
            f("max_overlap_d"),
            f("wall_torque"),
            f("wall_power"),
            f("surface_angle_deg"),
        );
        for (k, r) in rows.iter().enumerate() {
            let back = StatsRow {
                frame: frame[k],
                step: step[k],
                t: t[k],
                phase: ["settling", "transient", "recording"]
                    .into_iter()
                    .find(|p| *p == phase[k])
                    .unwrap(),
                kinetic_energy: ke[k],
                active_contacts: active[k],
                candidate_contacts: candidate[k],
                sweeps_mean: sm[k],
                sweeps_max: sweeps_max[k],
                unconverged_steps: unconverged[k],
                max_overlap_d: ov[k],
                wall_torque: tq[k],
                wall_power: pw[k],
                surface_angle_deg: ang[k],
            };
            assert_eq!(&back, r);
        }
    }

    #[test]
    fn empty_file_is_valid() {
        let dir = TempDir::new("empty");
        let path = dir.path().join("part-0.parquet");
        ParquetSink::create(&path, Table::Contacts, META, 4)
            .unwrap()
            .finish()
            .unwrap();
        let (batches, kv, row_groups, schema) = read_all(&path);
        assert_eq!((batches.len(), row_groups), (0, 0));
        assert_eq!(kv, META);
        assert_schema(&schema, Table::Contacts);
    }

    #[test]
    fn abort_and_drop_leave_nothing() {
        let dir = TempDir::new("abort");
        let f = Frame::drum(100, 1);
        let a = dir.path().join("a.parquet");
        let mut sink = ParquetSink::create(&a, Table::Grains, META, 1).unwrap();
        sink.write_grains(0, 0.0, &f.cols()).unwrap();
        sink.abort();
        {
            let mut sink =
                ParquetSink::create(&dir.path().join("b.parquet"), Table::Grains, META, 1).unwrap();
            sink.write_grains(0, 0.0, &f.cols()).unwrap();
            assert_eq!(dir.entries(), vec!["b.parquet.tmp".to_string()]);
        }
        assert!(dir.entries().is_empty(), "left {:?}", dir.entries());
    }

    #[test]
    fn identical_writes_give_identical_bytes() {
        let dir = TempDir::new("determinism");
        let frames: Vec<Frame> = (0..3).map(|k| Frame::drum(1000, k)).collect();
        let write = |name: &str| {
            let path = dir.path().join(name);
            let mut sink = ParquetSink::create(&path, Table::Grains, META, 2).unwrap();
            for (k, f) in frames.iter().enumerate() {
                sink.write_grains(k as u32, k as f64, &f.cols()).unwrap();
            }
            sink.finish().unwrap();
            fs::read(path).unwrap()
        };
        let (a, b) = (write("a.parquet"), write("b.parquet"));
        assert!(a == b, "two identical writes differ");
    }

    #[test]
    fn buffers_are_reused_once_warm() {
        let dir = TempDir::new("reuse");
        let f = Frame::drum(BATCH_ROWS + 10, 3);
        let path = dir.path().join("part-0.parquet");
        let mut sink = ParquetSink::create(&path, Table::Grains, META, 3).unwrap();
        for k in 0..10 {
            sink.write_grains(k, 0.0, &f.cols()).unwrap();
        }
        let Buffers::Grains { reals, .. } = &sink.buffers else {
            unreachable!()
        };
        let before = reals[0].values.as_ptr();
        for k in 10..20 {
            sink.write_grains(k, 0.0, &f.cols()).unwrap();
        }
        let Buffers::Grains { reals, .. } = &sink.buffers else {
            unreachable!()
        };
        assert_eq!(
            reals[0].values.as_ptr(),
            before,
            "column buffer reallocated"
        );
        assert_eq!(sink.lost_allocations, 0);
        sink.finish().unwrap();
    }

    #[test]
    fn contract_violations_are_reported_with_the_path() {
        let dir = TempDir::new("invalid");
        let path = dir.path().join("part-0.parquet");
        let f = Frame::drum(50, 0);
        let short = &f.x[..49];
        let mut cols = f.cols();
        cols.vy = short;
        let mut sink = ParquetSink::create(&path, Table::Grains, META, 1).unwrap();
        let err = sink.write_grains(0, 0.0, &cols).unwrap_err().to_string();
        assert!(
            err.contains("part-0.parquet") && err.contains("vy"),
            "{err}"
        );
        let err = sink.write_stats(&stats_row(0)).unwrap_err().to_string();
        assert!(err.contains("write_stats on a grains sink"), "{err}");
        drop(sink);

        for bad in ["not json", "[1, 2]"] {
            let err = ParquetSink::create(&path, Table::Stats, bad, 1).unwrap_err();
            assert!(matches!(err, RecordError::Invalid { .. }));
            assert!(err.to_string().contains("part-0.parquet"));
        }
        let err = ParquetSink::create(&path, Table::Stats, META, 0).unwrap_err();
        assert!(err.to_string().contains("frames_per_row_group"));
        assert!(dir.entries().is_empty(), "left {:?}", dir.entries());

        // A file where a directory should be: the I/O error names the file.
        let blocker = dir.path().join("blocker");
        fs::write(&blocker, b"x").unwrap();
        let err = ParquetSink::create(&blocker.join("p.parquet"), Table::Stats, META, 1)
            .unwrap_err()
            .to_string();
        assert!(err.contains("blocker"), "{err}");
    }

    #[test]
    fn write_atomic_replaces_and_leaves_no_tmp() {
        let dir = TempDir::new("atomic");
        let path = dir.path().join("run=0.json");
        write_atomic(&path, b"{\"complete\": false}").unwrap();
        write_atomic(&path, b"{\"complete\": true}").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"{\"complete\": true}");
        assert_eq!(dir.entries(), vec!["run=0.json".to_string()]);
        assert!(write_atomic(&dir.path().join("missing/x.json"), b"").is_err());
    }

    #[test]
    fn sink_can_move_to_a_writer_thread() {
        fn is_send<T: Send>() {}
        is_send::<ParquetSink>();
    }

    /// On-CPU time of this thread, s: unlike wall time, barely moved by other processes on a
    /// shared machine. Linux only (NaN elsewhere), which is fine for a benchmark.
    fn thread_cpu_seconds() -> f64 {
        fs::read_to_string("/proc/thread-self/schedstat")
            .ok()
            .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
            .map_or(f64::NAN, |ns| ns * 1e-9)
    }

    /// Writes `frames` frames to one file with `tuning`; returns CPU s per frame, wall s per
    /// frame, wall s of `finish` (footer, fsync, rename) and the file size.
    fn time_write<F: Fn(&mut ParquetSink, usize)>(
        path: &Path,
        table: Table,
        tuning: Tuning,
        frames: usize,
        write: F,
    ) -> [f64; 4] {
        let (cpu0, start) = (thread_cpu_seconds(), Instant::now());
        let mut sink = ParquetSink::create_tuned(path, table, META, 10, tuning).unwrap();
        for k in 0..frames {
            write(&mut sink, k);
        }
        let (cpu1, written) = (thread_cpu_seconds(), Instant::now());
        let size = sink.finish().unwrap();
        [
            (cpu1 - cpu0) / frames as f64,
            (written - start).as_secs_f64() / frames as f64,
            written.elapsed().as_secs_f64(),
            size as f64,
        ]
    }

    /// Times `paper`-sized frames (7183 grains; 14366 contacts, two per grain) for a few
    /// encoder settings, interleaved so that load from other processes hits all alike:
    /// `cargo test --release -- --ignored --nocapture bench_grain_frame`
    /// (`DRUMRHEO_BENCH_KEEP=DIR` keeps one file per setting for other readers).
    ///
    /// On the 2-core dev machine, shared and loaded, best of 7, 40 frames, 10 per row group:
    /// chosen (zstd 1, BSS, no float dictionary, chunk statistics) ≈ 1.4 ms per grain frame and
    /// 65.7 bytes per grain-frame; zstd 3 ≈ +0.3 ms for 65.5 B; uncompressed ≈ 0.9 ms for
    /// 76.5 B; PLAIN floats 72.2 B; float dictionaries ≈ 5 ms for 91.2 B.
    #[test]
    #[ignore]
    fn bench_grain_frame() {
        let n = 7183;
        let n_frames = 40;
        // Distinct frames, so zstd cannot find one frame's bytes in another's.
        let frames: Vec<Frame> = (0..n_frames as u64).map(|k| Frame::drum(n, k)).collect();
        let contacts: Vec<Contacts> = (0..n_frames as u64)
            .map(|k| Contacts::random(2 * n, n as i32, k))
            .collect();
        let dir = TempDir::new("bench");
        let keep = std::env::var_os("DRUMRHEO_BENCH_KEEP").map(PathBuf::from);
        let c = Tuning::CHOSEN;
        #[rustfmt::skip]
        let variants = [
            ("chosen", c),
            ("zstd 3", Tuning { zstd_level: Some(3), ..c }),
            ("zstd -1", Tuning { zstd_level: Some(-1), ..c }),
            ("uncompressed", Tuning { zstd_level: None, ..c }),
            ("plain", Tuning { float_byte_stream_split: false, ..c }),
            ("plain zstd 3", Tuning { zstd_level: Some(3), float_byte_stream_split: false, ..c }),
            ("dict+plain zstd 3", Tuning {
                zstd_level: Some(3), float_dictionary: true, float_byte_stream_split: false, ..c
            }),
            ("page statistics", Tuning { statistics: EnabledStatistics::Page, ..c }),
            ("no statistics", Tuning { statistics: EnabledStatistics::None, ..c }),
            ("batch = row group", Tuning { batch_rows: usize::MAX, ..c }),
        ];
        let min4 = |a: [f64; 4], b: [f64; 4]| std::array::from_fn(|i| a[i].min(b[i]));
        let mut best = vec![[f64::INFINITY; 4]; variants.len()];
        let mut best_contacts = [f64::INFINITY; 4];
        for rep in 0..7 {
            for (v, &(name, tuning)) in variants.iter().enumerate() {
                let path = dir.path().join(format!("{v}.parquet"));
                let t = time_write(&path, Table::Grains, tuning, n_frames, |sink, k| {
                    let cols = frames[k].cols();
                    sink.write_grains(k as u32, k as f64 * 5e-3, &cols).unwrap()
                });
                best[v] = min4(best[v], t);
                if let (Some(keep), 0) = (&keep, rep) {
                    let name = format!("{}.parquet", name.replace(' ', "_"));
                    fs::copy(&path, keep.join(name)).unwrap();
                }
            }
            let path = dir.path().join("contacts.parquet");
            let t = time_write(&path, Table::Contacts, c, n_frames, |sink, k| {
                sink.write_contacts(k as u32, &contacts[k].cols()).unwrap()
            });
            best_contacts = min4(best_contacts, t);
            if let (Some(keep), 0) = (&keep, rep) {
                fs::copy(&path, keep.join("contacts.parquet")).unwrap();
            }
        }
        let report = |what: &str, rows: usize, [cpu, wall, finish, size]: [f64; 4]| {
            println!(
                "{what:>18}: {:.2} ms CPU ({:.2} ms wall) per {rows}-row frame, + {:.0} ms \
                 finish; {:.1} bytes per row",
                1e3 * cpu,
                1e3 * wall,
                1e3 * finish,
                size / (rows * n_frames) as f64
            )
        };
        for (&(name, _), &b) in variants.iter().zip(&best) {
            report(name, n, b);
        }
        report("contacts, chosen", 2 * n, best_contacts);
    }
}
