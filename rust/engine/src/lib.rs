//! drumrheo-engine: Non-Smooth Contact Dynamics (Moreau–Jean, NLGS, Signorini–Coulomb with
//! Newton restitution) of 2D rigid disks in a rotating drum.
//!
//! One idea: advance a [`World`] by one θ-step. Data and stages, in step order: [`grains`] and
//! [`walls`] → [`world`] (told by its settings, reporting its step statistics; it calls [`broad_phase`] and [`solver`]); [`observe`] reads the
//! state for records without stepping, [`snapshot`] takes and restores the full state as plain
//! data.
//!
//! No I/O and no configuration: this crate depends on rayon, serde and thiserror only — never on
//! arrow, parquet, a config format or a random generator — so `cargo test -p drumrheo-engine`
//! builds none of them. Config, packing, checkpoint files and Parquet live in `drumrheo-run`.

pub mod broad_phase;
mod contact_set;
pub mod grains;
pub mod observe;
mod settings;
pub mod snapshot;
pub mod solver;
mod step_report;
#[cfg(test)]
mod test_rng;
pub mod walls;
pub mod world;

pub use observe::{ContactRecords, GrainRecords};
pub use snapshot::Snapshot;
pub use world::{EngineError, EngineParams, StepStats, World};
