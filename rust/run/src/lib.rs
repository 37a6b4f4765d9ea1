//! drumrheo-run: one run of a drum campaign, from a config to a dataset on disk.
//!
//! One idea: turn a [`DrumConfig`] and a seed into the files of one run. In order: [`config`]
//! (presets, validation, seeds, the engine's parameters) → [`packing`] (the settled initial bed)
//! → [`protocol`] (settle, transient, recording, checkpoints, resume) → [`recorder`] (the Parquet
//! sinks, written atomically); [`state_file`] is the byte codec of an engine snapshot.
//!
//! Depends on the engine and on the dataset's formats; it must not depend on Python or on the
//! analysis (`drumrheo-fields` reads what this crate writes, through Parquet only).

pub mod config;
pub mod packing;
pub mod protocol;
pub mod recorder;
pub mod state_file;

pub use config::{ConfigError, DrumConfig};

pub const VERSION: &str = env!("CARGO_PKG_VERSION");
