//! Reading the projected numeric columns of one Parquet row group, in chunks of rows, into
//! reusable buffers: the input side of the analysis kernel (`field_sums`).
//!
//! Why not only arrow-rs' `ParquetRecordBatchReader`: on grains files (the recorder's zstd-1
//! with BYTE_STREAM_SPLIT floats) it spent as much time again as zstd itself re-assembling the
//! split byte streams (a byte-at-a-time loop) and filling fresh batch buffers, ~30 ns a row of
//! the ~75 it took for the field pass' nine columns (benchmarks/fields_kernel.rs). So when every
//! projected column chunk of a row group uses only encodings this module knows — values PLAIN,
//! BYTE_STREAM_SPLIT or dictionary (PLAIN_DICTIONARY / RLE_DICTIONARY), levels RLE, a flat
//! column with at most one definition level — its pages are decoded here; parquet-rs still
//! parses the page headers and decompresses (`SerializedPageReader`). That covers the
//! recorder's files and pyarrow's defaults. Any other row group goes through the arrow reader,
//! chunked the same way, so the kernel sees the same values either way (a test compares them).
//!
//! Chunks are a few thousand rows so that the decoded columns of a chunk stay in the core's L2
//! cache between decoding and the kernel. A chunk holds the values of every column for the same
//! rows; columns are decoded page by page, each keeping only its current page.
//!
//! Nulls are refused (the grains schema has none): a file with a null in a needed column is
//! reported, never silently skipped. Every offset into a page is checked: a corrupt page is an
//! error naming the column and row group, never a panic.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, UInt32Type};
use arrow_array::{Array, ArrowPrimitiveType, RecordBatch};
use arrow_schema::DataType;
use bytes::Bytes;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
};
use parquet::arrow::ProjectionMask;
use parquet::basic::{Encoding, Type as PhysicalType};
use parquet::column::page::{Page, PageReader};
use parquet::errors::ParquetError;
use parquet::file::reader::{ChunkReader, Length};
use parquet::file::serialized_reader::SerializedPageReader;

/// Rows per chunk: 16 Ki rows of the field pass' nine columns are ~1.1 MiB, inside L2.
pub const CHUNK_ROWS: usize = 4 * 1024;

/// The Arrow type a kernel reads a column as; each has one Parquet physical type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    U32,
    F32,
    F64,
}

impl Kind {
    pub fn data_type(self) -> DataType {
        match self {
            Kind::U32 => DataType::UInt32,
            Kind::F32 => DataType::Float32,
            Kind::F64 => DataType::Float64,
        }
    }

    fn physical(self) -> PhysicalType {
        match self {
            Kind::U32 => PhysicalType::INT32,
            Kind::F32 => PhysicalType::FLOAT,
            Kind::F64 => PhysicalType::DOUBLE,
        }
    }
}

/// A column a pass needs: its name and the type it must have.
#[derive(Debug, Clone, Copy)]
pub struct ColumnSpec {
    pub name: &'static str,
    pub kind: Kind,
}

/// Decoded values of one column for the rows of a chunk.
#[derive(Debug)]
enum Values {
    U32(Vec<u32>),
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
            Values::U32(v) => v,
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

/// Which decoder a row group takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decoder {
    /// pages decoded here
    Pages,
    /// arrow-rs' record batch reader
    Arrow,
}

/// A file's footer with the projection to the columns a pass needs (each checked for presence
/// and type when opened).
pub struct ProjectedFile {
    pub meta: ArrowReaderMetadata,
    specs: Vec<ColumnSpec>,
    mask: ProjectionMask,
    /// leaf (column chunk) index of each spec
    leaves: Vec<usize>,
}

impl ProjectedFile {
    /// Reads the footer of `path` and checks the columns; errors do not name the file (the
    /// caller does).
    pub fn open(path: &Path, specs: &[ColumnSpec]) -> Result<Self, String> {
        let file = File::open(path).map_err(|e| format!("cannot open ({e})"))?;
        let meta = ArrowReaderMetadata::load(&file, ArrowReaderOptions::new())
            .map_err(|e| format!("not a readable Parquet file ({e})"))?;
        let schema = meta.schema().clone();
        let mut roots = Vec::with_capacity(specs.len());
        let mut leaves = Vec::with_capacity(specs.len());
        for spec in specs {
            let name = spec.name;
            let k = schema
                .index_of(name)
                .map_err(|_| format!("no column '{name}' (a grains table needs it)"))?;
            let got = schema.field(k).data_type();
            let want = spec.kind.data_type();
            if *got != want {
                return Err(format!("column '{name}' has type {got}, expected {want}"));
            }
            roots.push(k);
            // a primitive top-level field is the one leaf whose path is its name
            let leaf = meta
                .parquet_schema()
                .columns()
                .iter()
                .position(|c| c.path().parts() == [name])
                .ok_or_else(|| format!("column '{name}' is not a flat column"))?;
            leaves.push(leaf);
        }
        let mask = ProjectionMask::roots(meta.parquet_schema(), roots);
        Ok(ProjectedFile {
            meta,
            specs: specs.to_vec(),
            mask,
            leaves,
        })
    }

    pub fn num_row_groups(&self) -> usize {
        self.meta.metadata().num_row_groups()
    }

    /// Whether this module decodes every projected column chunk of `row_group`.
    pub fn decoder_of(&self, row_group: usize) -> Decoder {
        let rg = self.meta.metadata().row_group(row_group);
        let known = self.specs.iter().zip(&self.leaves).all(|(spec, &leaf)| {
            let chunk = rg.column(leaf);
            let descr = chunk.column_descr();
            chunk.column_type() == spec.kind.physical()
                && descr.max_rep_level() == 0
                && descr.max_def_level() <= 1
                && chunk.encodings().all(|e| {
                    matches!(
                        e,
                        Encoding::PLAIN
                            | Encoding::BYTE_STREAM_SPLIT
                            | Encoding::PLAIN_DICTIONARY
                            | Encoding::RLE_DICTIONARY
                            | Encoding::RLE
                    )
                })
        });
        if known {
            Decoder::Pages
        } else {
            Decoder::Arrow
        }
    }

    /// Reads row group `row_group` of `file` (this footer's file) with `decoder`, in chunks of
    /// at most `CHUNK_ROWS` rows, calling `f` on each. Errors name the column and row group.
    pub fn read_row_group(
        &self,
        file: &File,
        row_group: usize,
        decoder: Decoder,
        mut f: impl FnMut(&Chunk) -> Result<(), String>,
    ) -> Result<(), String> {
        let rg = self.meta.metadata().row_group(row_group);
        let rows = usize::try_from(rg.num_rows())
            .map_err(|_| format!("row group {row_group}: negative row count"))?;
        let mut chunk = Chunk::new(&self.specs);
        match decoder {
            Decoder::Pages => {
                let window = Arc::new(self.map_row_group(file, row_group)?);
                let mut cursors = Vec::with_capacity(self.specs.len());
                for (spec, &leaf) in self.specs.iter().zip(&self.leaves) {
                    let chunk_meta = rg.column(leaf);
                    let pages =
                        SerializedPageReader::new(Arc::clone(&window), chunk_meta, rows, None)
                            .map_err(|e| format!("row group {row_group}: {e}"))?;
                    cursors.push(Cursor {
                        spec: *spec,
                        row_group,
                        max_def: chunk_meta.column_descr().max_def_level(),
                        pages: Box::new(pages),
                        dict: Vec::new(),
                        page: None,
                    });
                }
                let mut done = 0;
                while done < rows {
                    let n = CHUNK_ROWS.min(rows - done);
                    for (cursor, values) in cursors.iter_mut().zip(&mut chunk.columns) {
                        match values {
                            Values::U32(v) => cursor.fill(v, n)?,
                            Values::F32(v) => cursor.fill(v, n)?,
                            Values::F64(v) => cursor.fill(v, n)?,
                        }
                    }
                    chunk.len = n;
                    f(&chunk)?;
                    done += n;
                }
                for c in &mut cursors {
                    c.expect_end()?;
                }
            }
            Decoder::Arrow => {
                let file = file
                    .try_clone()
                    .map_err(|e| format!("cannot reopen ({e})"))?;
                let reader =
                    ParquetRecordBatchReaderBuilder::new_with_metadata(file, self.meta.clone())
                        .with_projection(self.mask.clone())
                        .with_row_groups(vec![row_group])
                        .with_batch_size(CHUNK_ROWS)
                        .build()
                        .map_err(|e| format!("row group {row_group}: {e}"))?;
                for batch in reader {
                    let batch = batch.map_err(|e| format!("row group {row_group}: {e}"))?;
                    for (spec, values) in self.specs.iter().zip(&mut chunk.columns) {
                        match values {
                            Values::U32(v) => copy_column::<UInt32Type>(&batch, spec, v)?,
                            Values::F32(v) => copy_column::<Float32Type>(&batch, spec, v)?,
                            Values::F64(v) => copy_column::<Float64Type>(&batch, spec, v)?,
                        }
                    }
                    chunk.len = batch.num_rows();
                    f(&chunk)?;
                }
            }
        }
        Ok(())
    }

    /// The bytes of the projected column chunks of `row_group`, mapped.
    fn map_row_group(&self, file: &File, row_group: usize) -> Result<Window, String> {
        let rg = self.meta.metadata().row_group(row_group);
        let (mut start, mut end) = (u64::MAX, 0u64);
        for &leaf in &self.leaves {
            let (s, len) = rg.column(leaf).byte_range();
            start = start.min(s);
            end = end.max(s.saturating_add(len));
        }
        let file_len = file
            .metadata()
            .map_err(|e| format!("cannot stat ({e})"))?
            .len();
        // a corrupt footer may point past the end: never map (and touch) beyond it
        if start > end || end > file_len {
            return Err(format!(
                "row group {row_group}: column chunks at bytes {start}..{end} of a \
                 {file_len}-byte file (truncated?)"
            ));
        }
        let bytes = map_range(file, start, (end - start) as usize)
            .map_err(|e| format!("row group {row_group}: cannot map ({e})"))?;
        Ok(Window {
            base: start,
            bytes,
            file_len,
        })
    }
}

// --- a row group's bytes ----------------------------------------------------------------------

/// Bytes `base..base + bytes.len()` of a file, as a `ChunkReader` that takes file offsets.
///
/// Why a memory map: read() copies every byte out of the page cache, ~15 ns a grain-row for
/// the two passes' columns, the largest system cost after page faults; mapped, zstd reads the
/// cached pages in place. Only one row group's column chunks are mapped, for the time of its
/// work item, so that the mapped pages counted in the resident set stay bounded by the items
/// in flight, not the dataset. A file must not shrink while it is being read (it would fault):
/// dataset files are written under a temporary name and renamed when complete, never rewritten.
struct Window {
    base: u64,
    bytes: Bytes,
    file_len: u64,
}

impl Window {
    fn range(&self, start: u64, len: usize) -> parquet::errors::Result<std::ops::Range<usize>> {
        let a = start
            .checked_sub(self.base)
            .map(|a| a as usize)
            .filter(|&a| a.checked_add(len).is_some_and(|b| b <= self.bytes.len()));
        a.map(|a| a..a + len).ok_or_else(|| {
            ParquetError::EOF(format!(
                "bytes {start}..+{len} lie outside the column chunks {}..+{}",
                self.base,
                self.bytes.len()
            ))
        })
    }
}

impl Length for Window {
    fn len(&self) -> u64 {
        self.file_len
    }
}

impl ChunkReader for Window {
    type T = bytes::buf::Reader<Bytes>;

    fn get_read(&self, start: u64) -> parquet::errors::Result<Self::T> {
        let tail = self.bytes.len() - self.range(start, 0)?.start;
        let r = self.range(start, tail)?;
        Ok(bytes::Buf::reader(self.bytes.slice(r)))
    }

    fn get_bytes(&self, start: u64, length: usize) -> parquet::errors::Result<Bytes> {
        Ok(self.bytes.slice(self.range(start, length)?))
    }
}

/// A read-only private mapping of `len` bytes at `offset` of `file`.
#[cfg(unix)]
struct Mapping {
    ptr: *mut libc::c_void,
    map_len: usize,
    skip: usize,
    len: usize,
}

// SAFETY: the mapping is read-only and owned: sharing or sending it only shares reads.
#[cfg(unix)]
unsafe impl Send for Mapping {}
#[cfg(unix)]
unsafe impl Sync for Mapping {}

#[cfg(unix)]
impl AsRef<[u8]> for Mapping {
    fn as_ref(&self) -> &[u8] {
        // SAFETY: ptr..ptr + map_len is mapped readable until drop, and skip + len ≤ map_len.
        unsafe { std::slice::from_raw_parts((self.ptr as *const u8).add(self.skip), self.len) }
    }
}

#[cfg(unix)]
impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: unmaps exactly the region mmap returned.
        unsafe { libc::munmap(self.ptr, self.map_len) };
    }
}

#[cfg(unix)]
fn map_range(file: &File, offset: u64, len: usize) -> std::io::Result<Bytes> {
    use std::os::fd::AsRawFd;
    if len == 0 {
        return Ok(Bytes::new());
    }
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) }.max(4096) as u64;
    let aligned = offset / page * page;
    let skip = (offset - aligned) as usize;
    let map_len = skip + len;
    #[cfg(target_os = "linux")]
    let flags = libc::MAP_PRIVATE | libc::MAP_POPULATE;
    #[cfg(not(target_os = "linux"))]
    let flags = libc::MAP_PRIVATE;
    // SAFETY: a new read-only mapping of a range the caller checked lies inside the file; no
    // existing memory is affected.
    let ptr = unsafe {
        libc::mmap(
            std::ptr::null_mut(),
            map_len,
            libc::PROT_READ,
            flags,
            file.as_raw_fd(),
            aligned as libc::off_t,
        )
    };
    if ptr == libc::MAP_FAILED {
        return Err(std::io::Error::last_os_error());
    }
    Ok(Bytes::from_owner(Mapping {
        ptr,
        map_len,
        skip,
        len,
    }))
}

/// Without mmap: the range read into memory.
#[cfg(not(unix))]
fn map_range(file: &File, offset: u64, len: usize) -> std::io::Result<Bytes> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = file.try_clone()?;
    f.seek(SeekFrom::Start(offset))?;
    let mut buf = vec![0u8; len];
    f.read_exact(&mut buf)?;
    Ok(Bytes::from(buf))
}

fn copy_column<T: ArrowPrimitiveType>(
    batch: &RecordBatch,
    spec: &ColumnSpec,
    out: &mut Vec<T::Native>,
) -> Result<(), String> {
    let name = spec.name;
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| format!("no column '{name}'"))?;
    let arr = col
        .as_primitive_opt::<T>()
        .ok_or_else(|| format!("column '{name}' has type {}", col.data_type()))?;
    if arr.null_count() > 0 {
        return Err(format!(
            "column '{name}' has {} null value(s)",
            arr.null_count()
        ));
    }
    out.clear();
    out.extend_from_slice(arr.values());
    Ok(())
}

// --- the page decoder -----------------------------------------------------------------------

/// A fixed-width value as Parquet stores it (little-endian).
trait Native: Copy + Default {
    const WIDTH: usize;
    fn from_le(b: &[u8]) -> Self;
    /// Values `start..start + out.len()` of a BYTE_STREAM_SPLIT section whose streams are
    /// `stride` bytes long (`src.len() ≥ WIDTH · stride`, `start + out.len() ≤ stride`).
    fn join_streams(src: &[u8], stride: usize, start: usize, out: &mut [Self]);
}

/// Byte k of every value, for the values of `out`: one slice per stream, each exactly as long
/// as `out`, so that the loops below index them without bounds checks.
#[inline]
fn streams<const W: usize>(src: &[u8], stride: usize, start: usize, n: usize) -> [&[u8]; W] {
    std::array::from_fn(|j| &src[j * stride + start..][..n])
}

/// The portable join, value by value (and the tail of the SIMD ones).
#[inline]
fn join_scalar<const W: usize, T>(
    s: &[&[u8]; W],
    from: usize,
    out: &mut [T],
    conv: fn([u8; W]) -> T,
) {
    for (k, o) in out.iter_mut().enumerate().skip(from) {
        *o = conv(std::array::from_fn(|j| s[j][k]));
    }
}

// Joining the streams is a byte transpose; value by value it costs ~1.3 ns per f64 (eight
// scattered byte loads), the SSE2 unpack network below ~0.2 ns. SSE2 is part of x86-64, so
// there is no run-time feature test; the result is the same bytes either way.
#[cfg(target_arch = "x86_64")]
fn join_streams_8(s: &[&[u8]; 8], out: &mut [f64]) {
    use std::arch::x86_64::*;
    let blocks = out.len() / 16;
    for b in 0..blocks {
        let o = b * 16;
        // SAFETY: every stream holds out.len() ≥ o + 16 bytes and out has o + 16 values, so
        // the unaligned 16-byte loads and the eight 16-byte stores stay in bounds.
        unsafe {
            let l = |j: usize| _mm_loadu_si128(s[j].as_ptr().add(o) as *const __m128i);
            let (b0, b1, b2, b3) = (l(0), l(1), l(2), l(3));
            let (b4, b5, b6, b7) = (l(4), l(5), l(6), l(7));
            // bytes (0,1), (2,3), … of values 0..7 (lo) and 8..15 (hi)
            let a01l = _mm_unpacklo_epi8(b0, b1);
            let a01h = _mm_unpackhi_epi8(b0, b1);
            let a23l = _mm_unpacklo_epi8(b2, b3);
            let a23h = _mm_unpackhi_epi8(b2, b3);
            let a45l = _mm_unpacklo_epi8(b4, b5);
            let a45h = _mm_unpackhi_epi8(b4, b5);
            let a67l = _mm_unpacklo_epi8(b6, b7);
            let a67h = _mm_unpackhi_epi8(b6, b7);
            // bytes 0..3 (c) and 4..7 (d) of values 0..3, 4..7, 8..11, 12..15
            let c0 = _mm_unpacklo_epi16(a01l, a23l);
            let c1 = _mm_unpackhi_epi16(a01l, a23l);
            let c2 = _mm_unpacklo_epi16(a01h, a23h);
            let c3 = _mm_unpackhi_epi16(a01h, a23h);
            let d0 = _mm_unpacklo_epi16(a45l, a67l);
            let d1 = _mm_unpackhi_epi16(a45l, a67l);
            let d2 = _mm_unpacklo_epi16(a45h, a67h);
            let d3 = _mm_unpackhi_epi16(a45h, a67h);
            let p = out.as_mut_ptr().add(o) as *mut __m128i;
            _mm_storeu_si128(p, _mm_unpacklo_epi32(c0, d0));
            _mm_storeu_si128(p.add(1), _mm_unpackhi_epi32(c0, d0));
            _mm_storeu_si128(p.add(2), _mm_unpacklo_epi32(c1, d1));
            _mm_storeu_si128(p.add(3), _mm_unpackhi_epi32(c1, d1));
            _mm_storeu_si128(p.add(4), _mm_unpacklo_epi32(c2, d2));
            _mm_storeu_si128(p.add(5), _mm_unpackhi_epi32(c2, d2));
            _mm_storeu_si128(p.add(6), _mm_unpacklo_epi32(c3, d3));
            _mm_storeu_si128(p.add(7), _mm_unpackhi_epi32(c3, d3));
        }
    }
    join_scalar(s, blocks * 16, out, f64::from_le_bytes);
}

#[cfg(not(target_arch = "x86_64"))]
fn join_streams_8(s: &[&[u8]; 8], out: &mut [f64]) {
    join_scalar(s, 0, out, f64::from_le_bytes);
}

/// Four streams into 32-bit values (`conv` only reinterprets the bytes).
#[cfg(target_arch = "x86_64")]
fn join_streams_4<T>(s: &[&[u8]; 4], out: &mut [T], conv: fn([u8; 4]) -> T) {
    use std::arch::x86_64::*;
    const { assert!(std::mem::size_of::<T>() == 4) };
    let blocks = out.len() / 16;
    for b in 0..blocks {
        let o = b * 16;
        // SAFETY: as in join_streams_8, with 4-byte values: four 16-byte loads of stream bytes
        // o..o + 16, four 16-byte stores of values o..o + 16, all in bounds; T is 4 bytes of
        // plain data (u32 or f32), so any bit pattern is a valid value.
        unsafe {
            let l = |j: usize| _mm_loadu_si128(s[j].as_ptr().add(o) as *const __m128i);
            let (b0, b1, b2, b3) = (l(0), l(1), l(2), l(3));
            let a01l = _mm_unpacklo_epi8(b0, b1);
            let a01h = _mm_unpackhi_epi8(b0, b1);
            let a23l = _mm_unpacklo_epi8(b2, b3);
            let a23h = _mm_unpackhi_epi8(b2, b3);
            let p = out.as_mut_ptr().add(o) as *mut __m128i;
            _mm_storeu_si128(p, _mm_unpacklo_epi16(a01l, a23l));
            _mm_storeu_si128(p.add(1), _mm_unpackhi_epi16(a01l, a23l));
            _mm_storeu_si128(p.add(2), _mm_unpacklo_epi16(a01h, a23h));
            _mm_storeu_si128(p.add(3), _mm_unpackhi_epi16(a01h, a23h));
        }
    }
    join_scalar(s, blocks * 16, out, conv);
}

#[cfg(not(target_arch = "x86_64"))]
fn join_streams_4<T>(s: &[&[u8]; 4], out: &mut [T], conv: fn([u8; 4]) -> T) {
    join_scalar(s, 0, out, conv);
}

macro_rules! native {
    ($t:ty, $w:literal, $join:expr) => {
        impl Native for $t {
            const WIDTH: usize = $w;
            #[inline]
            fn from_le(b: &[u8]) -> Self {
                let mut a = [0u8; $w];
                a.copy_from_slice(&b[..$w]);
                <$t>::from_le_bytes(a)
            }
            #[inline]
            fn join_streams(src: &[u8], stride: usize, start: usize, out: &mut [Self]) {
                let s = streams::<$w>(src, stride, start, out.len());
                $join(&s, out)
            }
        }
    };
}

native!(u32, 4, |s, out| join_streams_4(s, out, u32::from_le_bytes));
native!(f32, 4, |s, out| join_streams_4(s, out, f32::from_le_bytes));
native!(f64, 8, join_streams_8);

/// Where the values of the current data page are and how they are encoded.
enum Encoded {
    Plain,
    Split,
    /// decoded dictionary indices
    Dict(Vec<u32>),
}

struct CurrentPage {
    page: Page,
    /// byte offset of the values section in the page buffer
    start: usize,
    /// values in the page, and how many were taken
    n: usize,
    taken: usize,
    encoded: Encoded,
}

/// One column chunk being decoded, page by page.
struct Cursor {
    spec: ColumnSpec,
    row_group: usize,
    max_def: i16,
    pages: Box<dyn PageReader>,
    /// the dictionary page's values (PLAIN), if the chunk has one
    dict: Vec<u8>,
    page: Option<CurrentPage>,
}

fn page_buf(p: &Page) -> &[u8] {
    match p {
        Page::DataPage { buf, .. }
        | Page::DataPageV2 { buf, .. }
        | Page::DictionaryPage { buf, .. } => buf,
    }
}

impl Cursor {
    fn corrupt(&self, what: impl std::fmt::Display) -> String {
        format!(
            "column '{}', row group {}: {what}",
            self.spec.name, self.row_group
        )
    }

    /// Replaces `out` by the next `n` values.
    fn fill<T: Native>(&mut self, out: &mut Vec<T>, n: usize) -> Result<(), String> {
        // every value is written below (no zero-fill unless the chunk length changes)
        out.resize(n, T::default());
        let mut done = 0;
        while done < n {
            if self.page.as_ref().is_none_or(|p| p.taken == p.n) {
                self.next_data_page::<T>()?;
            }
            let Some(p) = self.page.as_mut() else {
                return Err(self.corrupt("fewer values than rows"));
            };
            let m = (n - done).min(p.n - p.taken);
            let dst = &mut out[done..done + m];
            let buf = page_buf(&p.page);
            let values = &buf[p.start..];
            match &p.encoded {
                Encoded::Plain => {
                    let src = &values[p.taken * T::WIDTH..(p.taken + m) * T::WIDTH];
                    for (o, b) in dst.iter_mut().zip(src.chunks_exact(T::WIDTH)) {
                        *o = T::from_le(b);
                    }
                }
                Encoded::Split => T::join_streams(values, p.n, p.taken, dst),
                Encoded::Dict(idx) => {
                    for (o, &i) in dst.iter_mut().zip(&idx[p.taken..p.taken + m]) {
                        // indices were checked against the dictionary's length
                        *o = T::from_le(&self.dict[i as usize * T::WIDTH..]);
                    }
                }
            }
            p.taken += m;
            done += m;
        }
        Ok(())
    }

    /// Loads the next data page (reading a dictionary page first if one comes).
    fn next_data_page<T: Native>(&mut self) -> Result<(), String> {
        self.page = None;
        loop {
            let page = self
                .pages
                .get_next_page()
                .map_err(|e| self.corrupt(e))?
                .ok_or_else(|| self.corrupt("fewer values than rows"))?;
            match &page {
                Page::DictionaryPage {
                    buf,
                    num_values,
                    encoding,
                    ..
                } => {
                    if !matches!(encoding, Encoding::PLAIN | Encoding::PLAIN_DICTIONARY) {
                        return Err(self.corrupt(format!("dictionary page encoded {encoding}")));
                    }
                    let len = *num_values as usize * T::WIDTH;
                    let values = buf
                        .get(..len)
                        .ok_or_else(|| self.corrupt("dictionary page shorter than its values"))?;
                    self.dict.clear();
                    self.dict.extend_from_slice(values);
                }
                Page::DataPage {
                    buf,
                    num_values,
                    encoding,
                    def_level_encoding,
                    ..
                } => {
                    let n = *num_values as usize;
                    let mut start = 0;
                    if self.max_def > 0 {
                        if *def_level_encoding != Encoding::RLE {
                            return Err(self.corrupt(format!(
                                "definition levels encoded {def_level_encoding}"
                            )));
                        }
                        let len = buf
                            .get(..4)
                            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
                            .ok_or_else(|| self.corrupt("truncated page"))?;
                        let levels = buf
                            .get(4..4 + len)
                            .ok_or_else(|| self.corrupt("truncated definition levels"))?;
                        let defined = count_defined(levels, n).map_err(|e| self.corrupt(e))?;
                        if defined != n {
                            return Err(self.corrupt(format!(
                                "{} null value(s) (column '{}' may not be null)",
                                n - defined,
                                self.spec.name
                            )));
                        }
                        start = 4 + len;
                    }
                    let encoded = self.values_of::<T>(buf, start, n, *encoding)?;
                    self.page = Some(CurrentPage {
                        page,
                        start,
                        n,
                        taken: 0,
                        encoded,
                    });
                    return Ok(());
                }
                Page::DataPageV2 {
                    buf,
                    num_values,
                    encoding,
                    num_nulls,
                    def_levels_byte_len,
                    rep_levels_byte_len,
                    ..
                } => {
                    if *num_nulls > 0 {
                        return Err(self.corrupt(format!(
                            "{num_nulls} null value(s) (column '{}' may not be null)",
                            self.spec.name
                        )));
                    }
                    let n = *num_values as usize;
                    let start = *def_levels_byte_len as usize + *rep_levels_byte_len as usize;
                    let encoded = self.values_of::<T>(buf, start, n, *encoding)?;
                    self.page = Some(CurrentPage {
                        page,
                        start,
                        n,
                        taken: 0,
                        encoded,
                    });
                    return Ok(());
                }
            }
        }
    }

    /// Checks that the values section at `start` holds `n` values in `encoding`.
    fn values_of<T: Native>(
        &self,
        buf: &[u8],
        start: usize,
        n: usize,
        encoding: Encoding,
    ) -> Result<Encoded, String> {
        let values = buf
            .get(start..)
            .ok_or_else(|| self.corrupt("truncated page"))?;
        match encoding {
            Encoding::PLAIN | Encoding::BYTE_STREAM_SPLIT => {
                if values.len() < n * T::WIDTH {
                    return Err(self.corrupt(format!(
                        "page of {n} values holds only {} bytes",
                        values.len()
                    )));
                }
                Ok(if encoding == Encoding::PLAIN {
                    Encoded::Plain
                } else {
                    Encoded::Split
                })
            }
            Encoding::PLAIN_DICTIONARY | Encoding::RLE_DICTIONARY => {
                let entries = self.dict.len() / T::WIDTH;
                let (&width, rest) = values
                    .split_first()
                    .ok_or_else(|| self.corrupt("truncated page"))?;
                let mut idx = Vec::with_capacity(n);
                rle_hybrid(rest, width, n, &mut idx).map_err(|e| self.corrupt(e))?;
                if idx.iter().any(|&i| i as usize >= entries) {
                    return Err(self.corrupt(format!(
                        "dictionary index out of range (dictionary of {entries} values)"
                    )));
                }
                Ok(Encoded::Dict(idx))
            }
            other => Err(self.corrupt(format!("values encoded {other}"))),
        }
    }

    /// After the last row: no further data page may hold values.
    fn expect_end(&mut self) -> Result<(), String> {
        if self.page.as_ref().is_some_and(|p| p.taken < p.n) {
            return Err(self.corrupt("more values than rows"));
        }
        while let Some(page) = self.pages.get_next_page().map_err(|e| self.corrupt(e))? {
            let extra = match page {
                Page::DataPage { num_values, .. } | Page::DataPageV2 { num_values, .. } => {
                    num_values
                }
                Page::DictionaryPage { .. } => 0,
            };
            if extra > 0 {
                return Err(self.corrupt("more values than rows"));
            }
        }
        Ok(())
    }
}

/// Unsigned LEB128 varint at the start of `b`: (value, bytes used).
fn uleb128(b: &[u8]) -> Result<(u64, usize), String> {
    let mut v = 0u64;
    for (k, &byte) in b.iter().enumerate().take(10) {
        v |= u64::from(byte & 0x7f) << (7 * k);
        if byte & 0x80 == 0 {
            return Ok((v, k + 1));
        }
    }
    Err("truncated or overlong varint in RLE data".into())
}

/// Decodes `n` values of Parquet's RLE / bit-packing hybrid of `width` bits into `out`.
fn rle_hybrid(mut b: &[u8], width: u8, n: usize, out: &mut Vec<u32>) -> Result<(), String> {
    if width > 32 {
        return Err(format!("RLE bit width {width}"));
    }
    let w = width as usize;
    let bytes_per_run_value = w.div_ceil(8);
    while out.len() < n {
        let (header, used) = uleb128(b)?;
        b = &b[used..];
        if header & 1 == 0 {
            // a run: one value repeated header/2 times
            let count = (header >> 1) as usize;
            let raw = b.get(..bytes_per_run_value).ok_or("truncated RLE run")?;
            let mut v = 0u32;
            for (k, &byte) in raw.iter().enumerate() {
                v |= u32::from(byte) << (8 * k);
            }
            b = &b[bytes_per_run_value..];
            let count = count.min(n - out.len());
            if count == 0 {
                return Err("empty RLE run".into());
            }
            out.extend(std::iter::repeat_n(v, count));
        } else {
            // bit-packed groups of 8 values, least significant bit first
            let groups = (header >> 1) as usize;
            let len = groups.checked_mul(w).ok_or("overlong bit-packed run")?;
            let packed = b.get(..len).ok_or("truncated bit-packed run")?;
            b = &b[len..];
            let values = (groups * 8).min(n - out.len());
            if values == 0 && groups == 0 {
                return Err("empty bit-packed run".into());
            }
            let mask = if w == 32 { u32::MAX } else { (1u32 << w) - 1 };
            for k in 0..values {
                let bit = k * w;
                let mut word = 0u64;
                for (j, &byte) in packed[bit / 8..].iter().take(5).enumerate() {
                    word |= u64::from(byte) << (8 * j);
                }
                out.push(((word >> (bit % 8)) as u32) & mask);
            }
        }
    }
    Ok(())
}

/// The number of defined values (level 1) among the first `n` definition levels (bit width 1),
/// run by run, so that a page without nulls costs one run header.
fn count_defined(levels: &[u8], n: usize) -> Result<usize, String> {
    let mut defined = 0;
    let mut seen = 0;
    let mut b = levels;
    while seen < n {
        let (header, used) = uleb128(b)?;
        b = &b[used..];
        if header & 1 == 0 {
            let count = ((header >> 1) as usize).min(n - seen);
            let (&v, rest) = b.split_first().ok_or("truncated RLE run")?;
            if count == 0 {
                return Err("empty RLE run".into());
            }
            if v & 1 == 1 {
                defined += count;
            }
            seen += count;
            b = rest;
        } else {
            let groups = (header >> 1) as usize;
            let packed = b.get(..groups).ok_or("truncated bit-packed run")?;
            if groups == 0 {
                return Err("empty bit-packed run".into());
            }
            let take = (groups * 8).min(n - seen);
            let full = take / 8;
            defined += packed[..full]
                .iter()
                .map(|x| x.count_ones() as usize)
                .sum::<usize>();
            if !take.is_multiple_of(8) {
                defined += (packed[full] & ((1u8 << (take % 8)) - 1)).count_ones() as usize;
            }
            seen += take;
            b = &b[groups..];
        }
    }
    Ok(defined)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rle_hybrid_runs_and_bit_packing() {
        // run of 5 × 3 (width 2), then one bit-packed group of 8 values 0..7 at width 3
        let mut data = vec![5 << 1, 3];
        data.push(1 << 1 | 1);
        let vals: Vec<u32> = (0..8).collect();
        let mut bits = 0u32;
        for (k, v) in vals.iter().enumerate() {
            bits |= v << (3 * k);
        }
        data.extend_from_slice(&bits.to_le_bytes()[..3]);
        let mut out = Vec::new();
        rle_hybrid(&data[..2], 2, 5, &mut out).unwrap();
        assert_eq!(out, vec![3; 5]);
        out.clear();
        rle_hybrid(&data[2..], 3, 8, &mut out).unwrap();
        assert_eq!(out, vals);
        out.clear();
        assert!(rle_hybrid(&data[2..4], 3, 8, &mut out).is_err());
    }

    #[test]
    fn definition_levels_counted() {
        // 10 defined as a run; 8 bit-packed with one null
        assert_eq!(count_defined(&[10 << 1, 1], 10).unwrap(), 10);
        assert_eq!(count_defined(&[1 << 1 | 1, 0b1110_1111], 8).unwrap(), 7);
        assert!(count_defined(&[10 << 1], 10).is_err());
    }

    /// The SIMD joins against the definition (byte j of value k at j · stride + k), on lengths
    /// that are and are not multiples of the 16-value blocks, from offsets inside a page.
    #[test]
    fn split_streams_join() {
        let n = 83;
        let vals: Vec<f64> = (0..n)
            .map(|k| (k as f64 * 0.7).sin() * 1e-3 - k as f64)
            .collect();
        let mut src = vec![0u8; 8 * n];
        for (k, v) in vals.iter().enumerate() {
            for (j, b) in v.to_le_bytes().iter().enumerate() {
                src[j * n + k] = *b;
            }
        }
        for (start, len) in [(0, n), (3, 16), (5, 49), (70, 13), (0, 0)] {
            let mut out = vec![0.0; len];
            f64::join_streams(&src, n, start, &mut out);
            assert_eq!(out, vals[start..start + len], "{start} {len}");
        }
        let vals: Vec<f32> = (0..n).map(|k| k as f32 * -1.25e-3 + 0.5).collect();
        let mut src = vec![0u8; 4 * n];
        for (k, v) in vals.iter().enumerate() {
            for (j, b) in v.to_le_bytes().iter().enumerate() {
                src[j * n + k] = *b;
            }
        }
        for (start, len) in [(0, n), (1, 32), (60, 23)] {
            let mut out = vec![0.0f32; len];
            f32::join_streams(&src, n, start, &mut out);
            assert_eq!(out, vals[start..start + len], "{start} {len}");
            let mut bits = vec![0u32; len];
            u32::join_streams(&src, n, start, &mut bits);
            let want: Vec<u32> = vals[start..start + len]
                .iter()
                .map(|v| v.to_bits())
                .collect();
            assert_eq!(bits, want);
        }
    }
}
