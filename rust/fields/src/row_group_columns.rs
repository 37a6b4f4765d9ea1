//! Reading the projected numeric columns of one Parquet row group, in chunks of rows, into
//! reusable buffers: the input side of the analysis kernel (`field_sums`).
//!
//! The parquet crate does the reading: its page reader (page headers, decompression) and its
//! typed column readers (every encoding and page version it knows, the definition levels)
//! decode straight into this module's buffers. What this module adds is the I/O under the page
//! reader: each column chunk is read with one seek and one read into a buffer reused from row
//! group to row group (`ChunkBytes`), where the crate's reader over a `File` reopens the file,
//! seeks and reads every page into a fresh zero-filled buffer (the memset and the page faults
//! of fresh memory were ~8 % of the analysis' CPU). No memory map: a file that another process
//! truncates while it is read then gives a read error, where a mapped page beyond the new end
//! would raise SIGBUS, which cannot be caught.
//!
//! Why column readers rather than the arrow record batch reader: they fill buffers that live
//! as long as the work item, where record batches are fresh arrays for every batch, and the
//! kernel wants plain slices of one type per column anyway (benchmarks/README.md, analysis,
//! compares the two). It also keeps the arrow crates out of the build.
//!
//! Chunks are a few thousand rows so that the decoded columns of a chunk stay in the core's L2
//! cache between decoding and the kernel. A chunk holds the values of every column for the same
//! rows.
//!
//! Nulls are refused (the grains schema has none): a file with a null in a needed column is
//! reported, never silently skipped. Errors name the column and row group, never a panic.

use std::cell::RefCell;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::sync::Arc;

use bytes::{Buf, Bytes};
use parquet::basic::{Compression, ConvertedType, LogicalType, Type as PhysicalType};
use parquet::column::reader::{get_column_reader, get_typed_column_reader, ColumnReaderImpl};
use parquet::data_type::{DataType as ParquetType, DoubleType, FloatType, Int32Type};
use parquet::errors::ParquetError;
use parquet::file::metadata::{ColumnChunkMetaData, ParquetMetaData, ParquetMetaDataReader};
use parquet::file::reader::{ChunkReader, Length};
use parquet::file::serialized_reader::SerializedPageReader;
use parquet::schema::types::ColumnDescriptor;

/// Rows per chunk: 4 Ki rows of the field pass' nine columns are ~300 KiB, inside L2.
pub const CHUNK_ROWS: usize = 4 * 1024;

/// The type a kernel reads a column as (named as the dataset contract and pyarrow name it);
/// each is one Parquet physical type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    U32,
    F32,
    F64,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::U32 => "UInt32",
            Kind::F32 => "Float32",
            Kind::F64 => "Float64",
        }
    }

    fn physical(self) -> PhysicalType {
        match self {
            Kind::U32 => PhysicalType::INT32,
            Kind::F32 => PhysicalType::FLOAT,
            Kind::F64 => PhysicalType::DOUBLE,
        }
    }

    /// Whether the column holds this kind: the physical type, and for an integer the width
    /// and sign its logical (or legacy converted) type gives, so an INT32 of signed ids is not
    /// read as unsigned.
    fn matches(self, column: &ColumnDescriptor) -> bool {
        column.physical_type() == self.physical()
            && (self != Kind::U32 || column_type_name(column) == "UInt32")
    }
}

/// A column's type under the names arrow readers give it (Int32, UInt16, Float64, Utf8, …), for
/// the messages that tell a user why a file was refused.
fn column_type_name(column: &ColumnDescriptor) -> String {
    let integer = |bits: i8, signed: bool| format!("{}Int{bits}", if signed { "" } else { "U" });
    let legacy = column.converted_type();
    match (column.physical_type(), column.logical_type_ref()) {
        (PhysicalType::INT32 | PhysicalType::INT64, Some(LogicalType::Integer(int))) => {
            integer(int.bit_width, int.is_signed)
        }
        (PhysicalType::INT32, None) => match legacy {
            ConvertedType::UINT_8 => integer(8, false),
            ConvertedType::UINT_16 => integer(16, false),
            ConvertedType::UINT_32 => integer(32, false),
            ConvertedType::INT_8 => integer(8, true),
            ConvertedType::INT_16 => integer(16, true),
            _ => integer(32, true),
        },
        (PhysicalType::INT64, None) => match legacy {
            ConvertedType::UINT_64 => integer(64, false),
            _ => integer(64, true),
        },
        (PhysicalType::FLOAT, _) => "Float32".into(),
        (PhysicalType::DOUBLE, _) => "Float64".into(),
        (PhysicalType::BYTE_ARRAY, Some(LogicalType::String)) => "Utf8".into(),
        (physical, Some(logical)) => format!("{physical} ({logical:?})"),
        (physical, None) => physical.to_string(),
    }
}

/// A column a pass needs: its name and the type it must have.
#[derive(Debug, Clone, Copy)]
pub struct ColumnSpec {
    pub name: &'static str,
    pub kind: Kind,
}

/// Decoded values of one column for the rows of a chunk. A UINT_32 column is stored as
/// Parquet INT32, which the crate decodes as i32: the bits are the u32's.
#[derive(Debug)]
enum Values {
    U32(Vec<i32>),
    F32(Vec<f32>),
    F64(Vec<f64>),
}

/// The values of every projected column (in `ColumnSpec` order) for the same rows.
#[derive(Debug)]
pub struct Chunk {
    len: usize,
    columns: Vec<Values>,
}

impl Chunk {
    fn new(specs: &[ColumnSpec]) -> Self {
        let columns = specs
            .iter()
            .map(|s| match s.kind {
                Kind::U32 => Values::U32(Vec::with_capacity(CHUNK_ROWS)),
                Kind::F32 => Values::F32(Vec::with_capacity(CHUNK_ROWS)),
                Kind::F64 => Values::F64(Vec::with_capacity(CHUNK_ROWS)),
            })
            .collect();
        Chunk { len: 0, columns }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    // The kinds are fixed by the pass' own `ColumnSpec` list, so a mismatch is a bug in the
    // caller, not a property of the file.
    pub fn u32(&self, k: usize) -> &[u32] {
        match &self.columns[k] {
            // SAFETY: i32 and u32 have the same size and alignment and every bit pattern is a
            // valid u32, so the slice reinterprets the same memory for the same lifetime.
            Values::U32(v) => unsafe { std::slice::from_raw_parts(v.as_ptr().cast(), v.len()) },
            other => unreachable!("column {k} is {other:?}, not u32"),
        }
    }

    pub fn f32(&self, k: usize) -> &[f32] {
        match &self.columns[k] {
            Values::F32(v) => v,
            other => unreachable!("column {k} is {other:?}, not f32"),
        }
    }

    pub fn f64(&self, k: usize) -> &[f64] {
        match &self.columns[k] {
            Values::F64(v) => v,
            other => unreachable!("column {k} is {other:?}, not f64"),
        }
    }
}

/// A file's footer with the projection to the columns a pass needs (each checked for presence
/// and type when opened).
pub struct ProjectedFile {
    pub meta: ParquetMetaData,
    specs: Vec<ColumnSpec>,
    /// leaf (column chunk) index of each spec
    leaves: Vec<usize>,
}

impl ProjectedFile {
    /// Reads the footer of `path` and checks the columns; errors do not name the file (the
    /// caller does).
    pub fn open(path: &Path, specs: &[ColumnSpec]) -> Result<Self, String> {
        let file = File::open(path).map_err(|e| format!("cannot open ({e})"))?;
        let meta = ParquetMetaDataReader::new()
            .parse_and_finish(&file)
            .map_err(|e| format!("not a readable Parquet file ({e})"))?;
        let schema = meta.file_metadata().schema_descr();
        let top = schema.root_schema().get_fields();
        let mut leaves = Vec::with_capacity(specs.len());
        for spec in specs {
            let name = spec.name;
            if !top.iter().any(|f| f.name() == name) {
                return Err(format!("no column '{name}' (a grains table needs it)"));
            }
            let want = spec.kind.name();
            // a primitive top-level field is the one leaf whose path is its name (a group's
            // leaves have longer paths)
            let leaf = schema
                .columns()
                .iter()
                .position(|c| c.path().parts() == [name])
                .ok_or_else(|| format!("column '{name}' is not a flat {want} column"))?;
            let descr = schema.column(leaf);
            if !spec.kind.matches(&descr) {
                let got = column_type_name(&descr);
                return Err(format!("column '{name}' has type {got}, expected {want}"));
            }
            if descr.max_rep_level() > 0 {
                return Err(format!("column '{name}' is not a flat {want} column"));
            }
            leaves.push(leaf);
        }
        Ok(ProjectedFile {
            meta,
            specs: specs.to_vec(),
            leaves,
        })
    }

    pub fn num_row_groups(&self) -> usize {
        self.meta.num_row_groups()
    }

    /// Reads row group `row_group` of `file` (this footer's file) in chunks of at most
    /// `CHUNK_ROWS` rows, calling `f` on each. Errors name the column and row group.
    pub fn read_row_group(
        &self,
        file: &File,
        row_group: usize,
        mut f: impl FnMut(&Chunk) -> Result<(), String>,
    ) -> Result<(), String> {
        let rg = self.meta.row_group(row_group);
        let rows = usize::try_from(rg.num_rows())
            .map_err(|_| format!("row group {row_group}: negative row count"))?;
        let file_len = file
            .metadata()
            .map_err(|e| format!("cannot stat ({e})"))?
            .len();
        let mut file = file;
        let mut columns = Vec::with_capacity(self.specs.len());
        for (spec, &leaf) in self.specs.iter().zip(&self.leaves) {
            let at = |e: &dyn std::fmt::Display| {
                format!("column '{}', row group {row_group}: {e}", spec.name)
            };
            let chunk_meta = rg.column(leaf);
            check_codec(chunk_meta.compression()).map_err(|e| at(&e))?;
            let bytes =
                Arc::new(ChunkBytes::read(&mut file, file_len, chunk_meta).map_err(|e| at(&e))?);
            let pages = SerializedPageReader::new(Arc::clone(&bytes), chunk_meta, rows, None)
                .map_err(|e| at(&e))?;
            let descr = chunk_meta.column_descr_ptr();
            let max_def = descr.max_def_level();
            let reader = get_column_reader(descr, Box::new(pages));
            let reader = match spec.kind {
                Kind::U32 => Reader::I32(get_typed_column_reader::<Int32Type>(reader)),
                Kind::F32 => Reader::F32(get_typed_column_reader::<FloatType>(reader)),
                Kind::F64 => Reader::F64(get_typed_column_reader::<DoubleType>(reader)),
            };
            columns.push(Column {
                spec: *spec,
                row_group,
                reader,
                bytes,
                levels: (max_def > 0).then(Vec::new),
            });
        }
        let mut chunk = Chunk::new(&self.specs);
        let mut done = 0;
        while done < rows {
            let n = CHUNK_ROWS.min(rows - done);
            for (column, values) in columns.iter_mut().zip(&mut chunk.columns) {
                column.fill(values, n)?;
            }
            chunk.len = n;
            f(&chunk)?;
            done += n;
        }
        for column in &mut columns {
            column.expect_end()?;
        }
        for column in columns {
            let Column { reader, bytes, .. } = column;
            // the page reader holds the other reference to the chunk's bytes
            drop(reader);
            if let Ok(bytes) = Arc::try_unwrap(bytes) {
                bytes.give_back();
            }
        }
        Ok(())
    }
}

/// The codec of every column chunk of `path`, row group after row group, by the names
/// pyarrow's metadata uses; an error for a footer the crate cannot read, an unknown codec
/// included. (pyarrow's own accessor aborts the process on an unknown codec value: its C++
/// exception is not caught. Found by tests/test_hostile_files.py's many flipped bits.)
pub fn column_codecs(path: &Path) -> Result<Vec<&'static str>, String> {
    let file = File::open(path).map_err(|e| format!("cannot open ({e})"))?;
    let meta = ParquetMetaDataReader::new()
        .parse_and_finish(&file)
        .map_err(|e| format!("not a readable Parquet file ({e})"))?;
    Ok(meta
        .row_groups()
        .iter()
        .flat_map(|g| g.columns().iter().map(|c| codec_name(c.compression())))
        .collect())
}

fn codec_name(codec: Compression) -> &'static str {
    match codec {
        Compression::UNCOMPRESSED => "UNCOMPRESSED",
        Compression::SNAPPY => "SNAPPY",
        Compression::GZIP(_) => "GZIP",
        Compression::LZO => "LZO",
        Compression::BROTLI(_) => "BROTLI",
        Compression::LZ4 => "LZ4",
        Compression::ZSTD(_) => "ZSTD",
        Compression::LZ4_RAW => "LZ4_RAW",
    }
}

/// The parquet crate is built with the zstd and snappy codecs only (each other codec adds its
/// compile time to every install; benchmarks/README.md, "Build time"): say so by name instead
/// of the crate's "disabled feature" message. The analysis reads files in other codecs
/// through a zstd copy (python/drumrheo/data/recode.py).
fn check_codec(codec: Compression) -> Result<(), String> {
    let name = match codec {
        Compression::UNCOMPRESSED | Compression::SNAPPY | Compression::ZSTD(_) => return Ok(()),
        Compression::GZIP(_) => "gzip",
        Compression::BROTLI(_) => "brotli",
        Compression::LZ4 => "lz4",
        Compression::LZ4_RAW => "lz4_raw",
        Compression::LZO => "lzo",
    };
    Err(format!(
        "{name} pages, which the kernel does not decode (it reads uncompressed, snappy and zstd)"
    ))
}

thread_local! {
    /// Buffers of column chunks read on this thread, for the next row group's.
    static CHUNK_BUFFERS: RefCell<Vec<Vec<u8>>> = const { RefCell::new(Vec::new()) };
}

/// The bytes of one column chunk (read whole: the pass reads every page of it), addressed by
/// file offset, which is how the page reader asks for them.
struct ChunkBytes {
    start: u64,
    data: Bytes,
}

impl ChunkBytes {
    /// Reads the chunk `meta` describes from `file` (of `file_len` bytes), into a buffer of
    /// this thread's pool.
    fn read(file: &mut &File, file_len: u64, meta: &ColumnChunkMetaData) -> Result<Self, String> {
        // `byte_range` asserts these are not negative; a damaged footer must give an error
        let start = meta
            .dictionary_page_offset()
            .unwrap_or_else(|| meta.data_page_offset());
        let (start, len) = match (
            u64::try_from(start),
            usize::try_from(meta.compressed_size()),
        ) {
            (Ok(start), Ok(len)) => (start, len),
            _ => return Err("negative column chunk offset or size in the footer".into()),
        };
        if start.saturating_add(len as u64) > file_len {
            return Err(format!(
                "column chunk of {len} bytes at offset {start} ends beyond the file's \
                 {file_len} bytes (truncated?)"
            ));
        }
        let mut buf = CHUNK_BUFFERS
            .with_borrow_mut(|pool| pool.pop())
            .unwrap_or_default();
        // zero-fills only what this buffer has never held
        buf.resize(len, 0);
        file.seek(SeekFrom::Start(start))
            .and_then(|_| file.read_exact(&mut buf))
            .map_err(|e| format!("cannot read {len} bytes at offset {start} ({e})"))?;
        Ok(ChunkBytes {
            start,
            data: Bytes::from(buf),
        })
    }

    /// Returns the buffer to the pool, if nothing else holds a slice of it.
    fn give_back(self) {
        if let Ok(buf) = self.data.try_into_mut() {
            CHUNK_BUFFERS.with_borrow_mut(|pool| pool.push(buf.into()));
        }
    }

    /// `data` from file offset `start`, `len` bytes (`None`: to the end).
    fn slice(&self, start: u64, len: Option<usize>) -> parquet::errors::Result<Bytes> {
        let from = start
            .checked_sub(self.start)
            .and_then(|k| usize::try_from(k).ok())
            .filter(|&k| k <= self.data.len());
        let to = from.and_then(|k| match len {
            Some(len) => k.checked_add(len).filter(|&e| e <= self.data.len()),
            None => Some(self.data.len()),
        });
        match (from, to) {
            (Some(from), Some(to)) => Ok(self.data.slice(from..to)),
            _ => Err(ParquetError::EOF(format!(
                "page at offset {start} outside its column chunk ({} bytes at {})",
                self.data.len(),
                self.start
            ))),
        }
    }
}

impl Length for ChunkBytes {
    fn len(&self) -> u64 {
        self.start + self.data.len() as u64
    }
}

impl ChunkReader for ChunkBytes {
    type T = bytes::buf::Reader<Bytes>;

    fn get_read(&self, start: u64) -> parquet::errors::Result<Self::T> {
        Ok(self.slice(start, None)?.reader())
    }

    fn get_bytes(&self, start: u64, length: usize) -> parquet::errors::Result<Bytes> {
        self.slice(start, Some(length))
    }
}

/// The crate's column reader of one column chunk, by physical type.
enum Reader {
    I32(ColumnReaderImpl<Int32Type>),
    F32(ColumnReaderImpl<FloatType>),
    F64(ColumnReaderImpl<DoubleType>),
}

/// One column chunk being read, chunk by chunk.
struct Column {
    spec: ColumnSpec,
    row_group: usize,
    reader: Reader,
    /// what `reader` reads from
    bytes: Arc<ChunkBytes>,
    /// definition levels of a nullable column (the crate needs them to count nulls)
    levels: Option<Vec<i16>>,
}

impl Column {
    fn corrupt(&self, what: impl std::fmt::Display) -> String {
        format!(
            "column '{}', row group {}: {what}",
            self.spec.name, self.row_group
        )
    }

    /// Replaces `out` by the next `n` values.
    fn fill(&mut self, out: &mut Values, n: usize) -> Result<(), String> {
        let levels = self.levels.as_mut();
        let got = match (&mut self.reader, out) {
            (Reader::I32(r), Values::U32(v)) => read(r, levels, v, n),
            (Reader::F32(r), Values::F32(v)) => read(r, levels, v, n),
            (Reader::F64(r), Values::F64(v)) => read(r, levels, v, n),
            _ => unreachable!("buffers are made from the same specs as the readers"),
        };
        let (records, values) = got.map_err(|e| self.corrupt(e))?;
        if records < n {
            return Err(self.corrupt("fewer values than rows"));
        }
        if values < records {
            return Err(self.corrupt(format!(
                "{} null value(s) (column '{}' may not be null)",
                records - values,
                self.spec.name
            )));
        }
        Ok(())
    }

    /// After the last row: the column chunk may hold no further values.
    fn expect_end(&mut self) -> Result<(), String> {
        let levels = self.levels.as_mut();
        let extra = match &mut self.reader {
            Reader::I32(r) => read(r, levels, &mut Vec::new(), 1),
            Reader::F32(r) => read(r, levels, &mut Vec::new(), 1),
            Reader::F64(r) => read(r, levels, &mut Vec::new(), 1),
        };
        match extra.map_err(|e| self.corrupt(e))? {
            (0, _) => Ok(()),
            _ => Err(self.corrupt("more values than rows")),
        }
    }
}

/// Reads `n` records of `r` into `out` (cleared first): (records, non-null values) read.
fn read<T: ParquetType>(
    r: &mut ColumnReaderImpl<T>,
    mut levels: Option<&mut Vec<i16>>,
    out: &mut Vec<T::T>,
    n: usize,
) -> parquet::errors::Result<(usize, usize)> {
    out.clear();
    if let Some(l) = levels.as_deref_mut() {
        l.clear();
    }
    let (records, values, _) = r.read_records(n, levels, None, out)?;
    Ok((records, values))
}
