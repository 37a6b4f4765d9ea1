//! drumrheo-run: one run of a drum campaign, from a config to a dataset on disk.
//!
//! One idea: turn a [`DrumConfig`] and a seed into the files of one run. In order: [`config`]
//! (presets, validation, seeds, the engine's parameters) → [`packing`] (the settled initial bed)
//! → [`protocol`] (settle, transient, recording, checkpoints, resume) → [`records`] (the Parquet
//! sinks, written atomically); [`state_file`] is the byte codec of an engine snapshot; [`error`]
//! the one error type.
//!
//! Depends on the engine and on the dataset's formats; it must not depend on Python or on the
//! analysis (`drumrheo-fields` reads what this crate writes, through Parquet only).

pub mod config;
pub mod error;
pub mod packing;
pub mod protocol;
pub mod records;
pub mod seeds;
pub mod state_file;

pub use config::DrumConfig;
pub use error::{Error, ErrorKind, Result};

pub const VERSION: &str = env!("CARGO_PKG_VERSION");
