//! Atomic files: written as `<name>.tmp`, fsynced, renamed, the directory fsynced. The one
//! helper of the Rust side (parts, checkpoints); a reader never sees a partial file.

use std::fs::{self, File};
use std::path::{Path, PathBuf};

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
pub(crate) fn tmp_path_for(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".tmp");
    PathBuf::from(name)
}

pub(super) fn sync_parent_dir(path: &Path) -> std::io::Result<()> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::records::fixtures::entries;

    #[test]
    fn write_atomic_replaces_and_leaves_no_tmp() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run=0.json");
        write_atomic(&path, b"{\"complete\": false}").unwrap();
        write_atomic(&path, b"{\"complete\": true}").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"{\"complete\": true}");
        assert_eq!(entries(dir.path()), vec!["run=0.json".to_string()]);
        assert!(write_atomic(&dir.path().join("missing/x.json"), b"").is_err());
    }
}
