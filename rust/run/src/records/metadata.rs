//! What every file says about itself: the `drumrheo` key-value entry (docs/dataset.md, "The
//! `drumrheo` key-value metadata") and a pinned `created_by`, so that identical runs give
//! identical bytes.

/// Key of the key-value metadata entry that carries the run description (docs/dataset.md).
pub const METADATA_KEY: &str = "drumrheo";

/// Pinned `created_by`: the parquet crate's default names its own version, which would make files
/// differ between builds that only bumped a dependency.
pub const CREATED_BY: &str = concat!("drumrheo ", env!("CARGO_PKG_VERSION"));

/// Why `metadata_json` cannot go into a file, if it cannot: the analysis trusts this entry
/// blindly, so a file it could not parse is refused before it is written.
pub(super) fn metadata_problem(metadata_json: &str) -> Option<String> {
    match serde_json::from_str::<serde_json::Value>(metadata_json) {
        Ok(v) if v.is_object() => None,
        Ok(_) => Some("metadata_json is not a JSON object".into()),
        Err(e) => Some(format!("metadata_json is not valid JSON: {e}")),
    }
}
