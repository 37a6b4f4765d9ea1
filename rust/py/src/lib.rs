//! drumrheo-py: the thin pyo3 module `drumrheo._core`, one file per API area: [`config`],
//! [`engine`] (the `World` class), [`run`] (one run of the protocol), [`fields`] (the
//! analysis kernel) and [`lagrangian`] (its Lagrangian pass).
//!
//! One idea: convert arguments, release the GIL around long loops (checking for Ctrl-C between
//! chunks) and map errors at one point, [`Error`] → `PyErr`, onto the classes of
//! `drumrheo.errors`. Docstrings and argument handling live in the Python wrappers.
//!
//! The only crate that knows Python: nothing depends on it, and it holds no logic the Rust
//! tests would miss (it is not a default member, since its test binaries need libpython).

mod columns;
mod config;
mod engine;
mod fields;
mod lagrangian;
mod run;

use pyo3::prelude::*;

use drumrheo_engine::EngineError;
use drumrheo_fields::field_sums::KernelError;
use drumrheo_run::ErrorKind;

/// The Python classes errors map to, imported (not created) so that `except ConfigError` in
/// Python catches what Rust raises.
mod py_errors {
    pyo3::import_exception!(drumrheo.errors, ConfigError);
    pyo3::import_exception!(drumrheo.errors, DatasetError);
    pyo3::import_exception!(drumrheo.errors, SimulationError);
}

/// Every error the bindings raise. The crates' errors are foreign to this crate and so is
/// `PyErr`, so they meet here: one `From` per crate error into this, one into `PyErr`.
pub(crate) enum Error {
    /// The run crate's one error type (config, I/O, records, checkpoints, the engine in a run).
    Run(drumrheo_run::Error),
    Kernel(KernelError),
    /// Arguments that do not describe a dataset (e.g. paths and runs of different lengths).
    Dataset(String),
    /// Raised by Python itself (a callback, a conversion, Ctrl-C): passed through unchanged.
    Python(PyErr),
}

pub(crate) type Result<T> = std::result::Result<T, Error>;

impl From<drumrheo_run::Error> for Error {
    fn from(e: drumrheo_run::Error) -> Self {
        Error::Run(e)
    }
}

/// The engine stepped from Python (`World`) fails as it would in a run.
impl From<EngineError> for Error {
    fn from(e: EngineError) -> Self {
        Error::Run(e.into())
    }
}

impl From<KernelError> for Error {
    fn from(e: KernelError) -> Self {
        Error::Kernel(e)
    }
}

impl From<PyErr> for Error {
    fn from(e: PyErr) -> Self {
        Error::Python(e)
    }
}

/// The one conversion point: each kind of error to its class of drumrheo.errors.
impl From<Error> for PyErr {
    fn from(e: Error) -> Self {
        use py_errors::{ConfigError, DatasetError, SimulationError};
        match e {
            Error::Run(e) => {
                let message = e.to_string();
                match e.kind() {
                    ErrorKind::Config => ConfigError::new_err(message),
                    ErrorKind::Engine => SimulationError::new_err(message),
                    ErrorKind::Io | ErrorKind::Checkpoint => DatasetError::new_err(message),
                }
            }
            Error::Kernel(e) => DatasetError::new_err(e.0),
            Error::Dataset(message) => DatasetError::new_err(message),
            Error::Python(e) => e,
        }
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", drumrheo_run::VERSION)?;
    config::register(m)?;
    m.add_class::<engine::PyWorld>()?;
    run::register(m)?;
    fields::register(m)?;
    lagrangian::register(m)?;
    Ok(())
}
