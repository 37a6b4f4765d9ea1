//! drumrheo: Non-Smooth Contact Dynamics (Moreau–Jean, NLGS, Signorini–Coulomb with Newton
//! restitution) of 2D rigid disks in a rotating drum, with per-grain Parquet records.
//!
//! Stages and data, in step order: [`config`] → [`packing`] → [`world`] (which calls
//! [`broad_phase`] and [`solver`]) → records. The Python module lives behind the `python`
//! feature so `cargo test` needs no Python.

pub mod broad_phase;
pub mod cell_grid;
pub mod config;
pub mod field_sums;
pub mod grains;
pub mod overlap;
pub mod packing;
pub mod protocol;
#[cfg(feature = "python")]
mod python;
pub mod recorder;
pub mod row_group_columns;
mod simd;
pub mod snapshot;
pub mod solver;
pub mod walls;
pub mod world;

pub use config::{ConfigError, DrumConfig};
pub use world::{EngineError, EngineParams, StepStats, World};

pub const VERSION: &str = env!("CARGO_PKG_VERSION");
