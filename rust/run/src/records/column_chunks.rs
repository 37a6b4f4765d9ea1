//! The open row group of a sink: one column encoder per column, each writing its compressed
//! pages to its own memory buffer, so that batches can go to every column in turn while the
//! file receives each column chunk whole when the row group closes.
//!
//! The file writer of the parquet crate takes a row group's columns one after the other;
//! encoding them side by side in memory and splicing the finished chunks with
//! `append_column` is how the crate's own arrow writer does it. What stays in memory is the
//! compressed pages of one row group.

use std::fs::File;
use std::sync::{Arc, Mutex};

use bytes::Bytes;
use parquet::column::page::{CompressedPage, PageWriteSpec, PageWriter};
use parquet::column::writer::{get_column_writer, ColumnWriter};
use parquet::errors::{ParquetError, Result};
use parquet::file::properties::WriterPropertiesPtr;
use parquet::file::writer::{SerializedFileWriter, SerializedPageWriter, TrackedWrite};
use parquet::schema::types::SchemaDescriptor;

type PageBuffer = Arc<Mutex<TrackedWrite<Vec<u8>>>>;

/// Serialises pages (header + body) into a shared buffer, offsets counted from its start;
/// `append_column` moves them to the chunk's place in the file.
struct MemoryPageWriter(PageBuffer);

impl PageWriter for MemoryPageWriter {
    fn write_page(&mut self, page: CompressedPage) -> Result<PageWriteSpec> {
        let mut buffer = lock(&self.0)?;
        SerializedPageWriter::new(&mut buffer).write_page(page)
    }

    fn close(&mut self) -> Result<()> {
        Ok(())
    }
}

fn lock(buffer: &PageBuffer) -> Result<std::sync::MutexGuard<'_, TrackedWrite<Vec<u8>>>> {
    buffer.lock().map_err(|_| poisoned())
}

fn poisoned() -> ParquetError {
    ParquetError::General("a column's page buffer was poisoned".into())
}

/// The column encoders of the row group being written, in schema order.
pub(super) struct OpenRowGroup {
    pub(super) writers: Vec<ColumnWriter<'static>>,
    buffers: Vec<PageBuffer>,
}

impl OpenRowGroup {
    pub(super) fn new(schema: &SchemaDescriptor, props: &WriterPropertiesPtr) -> Self {
        let (writers, buffers) = schema
            .columns()
            .iter()
            .map(|descr| {
                let buffer: PageBuffer = Arc::new(Mutex::new(TrackedWrite::new(Vec::new())));
                let pages = Box::new(MemoryPageWriter(buffer.clone()));
                let writer = get_column_writer(descr.clone(), props.clone(), pages);
                (writer, buffer)
            })
            .unzip();
        OpenRowGroup { writers, buffers }
    }

    /// Closes every column (flushing its last page and, for dictionary columns, writing the
    /// dictionary page first) and writes them as one row group of `file`.
    pub(super) fn write_to(self, file: &mut SerializedFileWriter<File>) -> Result<()> {
        let mut row_group = file.next_row_group()?;
        for (writer, buffer) in self.writers.into_iter().zip(self.buffers) {
            let closed = writer.close()?;
            let pages = Arc::try_unwrap(buffer)
                .map_err(|_| ParquetError::General("a closed column kept its pages".into()))?
                .into_inner()
                .map_err(|_| poisoned())?
                .into_inner()?;
            row_group.append_column(&Bytes::from(pages), closed)?;
        }
        row_group.close()?;
        Ok(())
    }
}
