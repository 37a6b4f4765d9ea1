//! The one error type of the run crate. Every message is one line: a config error names the
//! field, the value and the allowed range; a file error names the file; an error of a run is
//! prefixed with the run (`rpm=6/run=0: …`, [`Error::Run`]). [`Error::kind`] is what the Python
//! bindings map to an exception class.

use std::path::PathBuf;

use drumrheo_engine::EngineError;
use parquet::errors::ParquetError;

/// Shorthand for the crate's results.
pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config that does not parse, or a field out of its allowed range.
    #[error("{message}")]
    Config {
        /// The dotted field (`solver.dt`), or `config` when the text does not parse.
        field: String,
        /// The whole message: field, value and allowed range.
        message: String,
    },
    /// Creating, reading, writing, syncing or renaming a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The parquet encoder refused the data.
    #[error("{}: parquet: {source}", path.display())]
    Parquet {
        path: PathBuf,
        #[source]
        source: ParquetError,
    },
    /// A sink's caller broke the contract: mismatched column lengths, wrong table, bad metadata.
    #[error("{}: {message}", path.display())]
    Record { path: PathBuf, message: String },
    /// The bytes of an engine snapshot are damaged or truncated.
    #[error("state file: {0}")]
    State(String),
    /// A checkpoint is damaged or belongs to another run.
    #[error("{}: {message}", path.display())]
    Checkpoint { path: PathBuf, message: String },
    /// The engine stopped (non-finite state, a grain escaping, …).
    #[error("{0}")]
    Engine(#[from] EngineError),
    /// Any of the above, in a run: the message starts with the run's name.
    #[error("{label}: {source}")]
    Run {
        label: String,
        #[source]
        source: Box<Error>,
    },
}

/// What went wrong, for callers that map errors to their own classes (the Python bindings).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// The config (or a run's speed, seed, threads) is not allowed.
    Config,
    /// The engine stopped.
    Engine,
    /// Reading or writing the dataset failed.
    Io,
    /// A checkpoint or state file is damaged or belongs to another run.
    Checkpoint,
}

impl Error {
    /// A config error on `field`; `message` is the whole line.
    pub fn config(field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Config {
            field: field.into(),
            message: message.into(),
        }
    }

    /// `field = value: allowed …`, the usual config error.
    pub fn bad_field(field: &str, value: impl std::fmt::Display, allowed: &str) -> Self {
        Error::config(field, format!("{field} = {value}: allowed {allowed}"))
    }

    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// This error, named after the run it happened in (`rpm=6/run=0: …`).
    pub fn in_run(self, label: &str) -> Self {
        Error::Run {
            label: label.to_string(),
            source: Box::new(self),
        }
    }

    pub fn kind(&self) -> ErrorKind {
        match self {
            Error::Config { .. } => ErrorKind::Config,
            Error::Io { .. } | Error::Parquet { .. } | Error::Record { .. } => ErrorKind::Io,
            Error::State(_) | Error::Checkpoint { .. } => ErrorKind::Checkpoint,
            Error::Engine(_) => ErrorKind::Engine,
            Error::Run { source, .. } => source.kind(),
        }
    }
}
