//! [`ParquetSink`]: one part file of one table of one run, written to `<final>.tmp` and renamed
//! by [`ParquetSink::finish`].

use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parquet::errors::ParquetError;
use parquet::file::writer::SerializedFileWriter;

use super::atomic::{sync_parent_dir, tmp_path_for};
use super::buffers::{u32_bits, Buffers};
use super::column_chunks::OpenRowGroup;
use super::metadata::metadata_problem;
use super::options::{writer_properties, Tuning};
use super::schema::{ContactColumns, GrainColumns, StatsRow, Table};
use crate::error::{Error, Result};

/// One part file of one table of one run, written to `<final>.tmp` until [`finish`](Self::finish).
///
/// After a write error the file is in an unknown state: drop or [`abort`](Self::abort) the sink.
pub struct ParquetSink {
    final_path: PathBuf,
    tmp_path: PathBuf,
    table: Table,
    /// `None` once finished or aborted; Drop deletes the `.tmp` file while it is `Some`.
    writer: Option<SerializedFileWriter<File>>,
    /// The column encoders of the row group in progress; `None` until its first batch.
    row_group: Option<OpenRowGroup>,
    pub(super) buffers: Buffers,
    frames_per_row_group: usize,
    batch_rows: usize,
    frames_in_group: usize,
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
    ) -> Result<Self> {
        Self::create_tuned(
            final_path,
            table,
            metadata_json,
            frames_per_row_group,
            Tuning::CHOSEN,
        )
    }

    pub(super) fn create_tuned(
        final_path: &Path,
        table: Table,
        metadata_json: &str,
        frames_per_row_group: usize,
        tuning: Tuning,
    ) -> Result<Self> {
        let invalid = |message: String| Error::Record {
            path: final_path.to_path_buf(),
            message,
        };
        if frames_per_row_group == 0 {
            return Err(invalid("frames_per_row_group must be at least 1".into()));
        }
        if let Some(problem) = metadata_problem(metadata_json) {
            return Err(invalid(problem));
        }

        let tmp_path = tmp_path_for(final_path);
        let io = |source| Error::Io {
            path: tmp_path.clone(),
            source,
        };
        if let Some(dir) = final_path.parent().filter(|d| !d.as_os_str().is_empty()) {
            fs::create_dir_all(dir).map_err(io)?;
        }
        let file = File::create(&tmp_path).map_err(io)?;

        let props = Arc::new(writer_properties(table, metadata_json, tuning));
        let writer =
            SerializedFileWriter::new(file, table.parquet_schema(), props).map_err(|source| {
                let _ = fs::remove_file(&tmp_path);
                Error::Parquet {
                    path: tmp_path.clone(),
                    source,
                }
            })?;

        Ok(ParquetSink {
            final_path: final_path.to_path_buf(),
            tmp_path,
            table,
            writer: Some(writer),
            row_group: None,
            buffers: Buffers::new(table),
            frames_per_row_group,
            batch_rows: tuning.batch_rows,
            frames_in_group: 0,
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
    pub fn write_grains(&mut self, frame: u32, t: f64, cols: &GrainColumns) -> Result<()> {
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
        frame_col.extend(std::iter::repeat_n(u32_bits(frame), n));
        t_col.extend(std::iter::repeat_n(t, n));
        grain.extend((0..n as u32).map(u32_bits));
        // The schema stores radii as f32: they are drawn once and 7 digits are plenty.
        radius.extend(cols.radius.iter().map(|&r| r as f32));
        let sources = [
            cols.x, cols.y, cols.vx, cols.vy, cols.omega, cols.sxx, cols.sxy, cols.syx, cols.syy,
        ];
        for (col, src) in reals.iter_mut().zip(sources) {
            col.extend_from_slice(src);
        }
        n_contacts.extend(cols.n_contacts.iter().map(|&k| i32::from(k)));
        self.end_frame()
    }

    /// One row per contact.
    pub fn write_contacts(&mut self, frame: u32, cols: &ContactColumns) -> Result<()> {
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
        frame_col.extend(std::iter::repeat_n(u32_bits(frame), n));
        i.extend_from_slice(cols.i);
        j.extend_from_slice(cols.j);
        let sources = [
            cols.cx, cols.cy, cols.nx, cols.ny, cols.gap, cols.rn, cols.rt,
        ];
        for (col, src) in reals.iter_mut().zip(sources) {
            col.extend_from_slice(src);
        }
        status.extend(cols.status.iter().map(|&s| i32::from(s)));
        self.end_frame()
    }

    /// One row; for this table a "frame" of `frames_per_row_group` is one row.
    pub fn write_stats(&mut self, row: &StatsRow) -> Result<()> {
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
        frame.push(row.frame);
        // The bits of the u64 (the column's logical type says unsigned).
        step.push(row.step as i64);
        t.push(row.t);
        phase.push(row.phase.as_str().into());
        kinetic_energy.push(row.kinetic_energy);
        active_contacts.push(u32_bits(row.active_contacts));
        candidate_contacts.push(u32_bits(row.candidate_contacts));
        sweeps_mean.push(row.sweeps_mean);
        sweeps_max.push(u32_bits(row.sweeps_max));
        unconverged_steps.push(u32_bits(row.unconverged_steps));
        let values = [
            row.max_overlap_d,
            row.wall_torque,
            row.wall_power,
            row.surface_angle_deg,
        ];
        for (col, v) in tail.iter_mut().zip(values) {
            col.push(v);
        }
        self.end_frame()
    }

    /// Flushes, closes, fsyncs and renames `.tmp` → final; returns the file's size in bytes.
    pub fn finish(mut self) -> Result<u64> {
        let result = self.finish_inner();
        if result.is_err() {
            // Whatever is on disk is not a complete file; Drop would delete it too, but only
            // while `writer` is set, and finish_inner has taken it.
            let _ = fs::remove_file(&self.tmp_path);
        }
        result
    }

    fn finish_inner(&mut self) -> Result<u64> {
        self.write_buffered()?;
        self.close_row_group()?;
        let writer = self
            .writer
            .take()
            .expect("sink is open until finish or abort");
        // into_inner writes the footer.
        let file = writer.into_inner().map_err(|e| self.parquet_err(e))?;
        let io = |source| Error::Io {
            path: self.tmp_path.clone(),
            source,
        };
        file.sync_all().map_err(io)?;
        let bytes = file.metadata().map_err(io)?.len();
        drop(file);
        fs::rename(&self.tmp_path, &self.final_path).map_err(io)?;
        sync_parent_dir(&self.final_path).map_err(|source| Error::Io {
            path: self.final_path.clone(),
            source,
        })?;
        Ok(bytes)
    }

    /// Drops the partial file.
    pub fn abort(self) {
        // Drop does the work, so that a sink lost to a panic or an early `?` cleans up the same way.
    }

    fn end_frame(&mut self) -> Result<()> {
        self.frames_in_group += 1;
        let group_done = self.frames_in_group >= self.frames_per_row_group;
        if group_done || self.buffers.rows() >= self.batch_rows {
            self.write_buffered()?;
        }
        if group_done {
            self.close_row_group()?;
            self.frames_in_group = 0;
        }
        Ok(())
    }

    /// Hands the buffered rows to the column encoders of the open row group (opening it if
    /// needed); the buffers keep their allocations for the next batch.
    fn write_buffered(&mut self) -> Result<()> {
        if self.buffers.rows() == 0 {
            return Ok(());
        }
        let writer = self.writer.as_ref().expect("sink is open");
        let row_group = self
            .row_group
            .get_or_insert_with(|| OpenRowGroup::new(writer.schema_descr(), writer.properties()));
        let encoded = self.buffers.encode_into(&mut row_group.writers);
        encoded.map_err(|e| self.parquet_err(e))
    }

    /// Writes the open row group, if it has rows, to the file.
    fn close_row_group(&mut self) -> Result<()> {
        let Some(row_group) = self.row_group.take() else {
            return Ok(());
        };
        let writer = self.writer.as_mut().expect("sink is open");
        let written = row_group.write_to(writer);
        written.map_err(|e| self.parquet_err(e))
    }

    fn expect_table(&self, table: Table, call: &str) -> Result<()> {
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

    fn check_lengths(&self, first: &str, n: usize, others: &[(&str, usize)]) -> Result<()> {
        match others.iter().find(|&&(_, len)| len != n) {
            None => Ok(()),
            Some(&(name, len)) => Err(self.invalid(format!(
                "column {name} has {len} values but {first} has {n}"
            ))),
        }
    }

    fn invalid(&self, message: String) -> Error {
        Error::Record {
            path: self.final_path.clone(),
            message,
        }
    }

    fn parquet_err(&self, source: ParquetError) -> Error {
        Error::Parquet {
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
