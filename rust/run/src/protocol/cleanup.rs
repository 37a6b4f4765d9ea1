//! Stale files of a run: `.tmp` files and parts a checkpoint does not cover.

use std::fs;

use super::plan::{part_index, RunPaths};
use crate::error::{Error, Result};
use crate::records::atomic::tmp_path_for;
use crate::records::Table;

/// Removes `.tmp` files of the run and the parts with index >= `keep_below` (all parts when 0).
pub(super) fn clean_run_files(paths: &RunPaths, keep_below: u32) -> Result<()> {
    for table in [Table::Grains, Table::Contacts, Table::Stats] {
        let dir = paths.dir(table);
        let entries = match fs::read_dir(dir) {
            Ok(entries) => entries,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(e) => return Err(Error::io(dir, e)),
        };
        for entry in entries {
            let entry = entry.map_err(|e| Error::io(dir, e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let stale_part = part_index(&name).is_some_and(|k| k >= keep_below);
            if name.ends_with(".tmp") || stale_part {
                fs::remove_file(entry.path()).map_err(|e| Error::io(entry.path(), e))?;
            }
        }
    }
    let _ = fs::remove_file(tmp_path_for(&paths.checkpoint));
    Ok(())
}
