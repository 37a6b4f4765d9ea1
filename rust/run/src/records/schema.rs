//! The three tables of a run (docs/dataset.md): their columns and types, and the column sets
//! the protocol hands over per frame (grains, contacts) or per row (stats).

use std::sync::Arc;

use parquet::basic::{IntType, LogicalType, Repetition, Type as PhysicalType};
use parquet::schema::types::{Type, TypePtr};
use serde::{Deserialize, Serialize};

use crate::protocol::Phase;

/// Which table a sink writes; each has its own fixed schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Table {
    /// One row per grain per frame.
    Grains,
    /// One row per contact per frame (optional, `--contacts`).
    Contacts,
    /// One row per statistics sample of the run.
    Stats,
}

impl Table {
    /// Directory name of the table in the dataset (`DIR/<name>/rpm=…/run=…/part-k.parquet`).
    pub fn name(self) -> &'static str {
        match self {
            Table::Grains => "grains",
            Table::Contacts => "contacts",
            Table::Stats => "stats",
        }
    }

    /// The table's Parquet schema, exactly as docs/dataset.md lists it: every column a required
    /// leaf of the root message, unsigned integers marked by their logical type.
    pub fn parquet_schema(self) -> TypePtr {
        let fields: Vec<TypePtr> = self
            .columns()
            .iter()
            .map(|&(name, ty)| Arc::new(ty.leaf(name)))
            .collect();
        Arc::new(
            Type::group_type_builder("schema")
                .with_fields(fields)
                .build()
                .expect("the tables' schemas are valid"),
        )
    }

    pub(crate) fn columns(self) -> &'static [(&'static str, ColumnType)] {
        use ColumnType::*;
        match self {
            Table::Grains => &[
                ("frame", UInt32),
                ("t", Float64),
                ("grain", UInt32),
                ("radius", Float32),
                ("x", Float64),
                ("y", Float64),
                ("vx", Float64),
                ("vy", Float64),
                ("omega", Float64),
                ("sxx", Float64),
                ("sxy", Float64),
                ("syx", Float64),
                ("syy", Float64),
                ("n_contacts", UInt16),
            ],
            Table::Contacts => &[
                ("frame", UInt32),
                ("i", Int32),
                ("j", Int32),
                ("cx", Float64),
                ("cy", Float64),
                ("nx", Float64),
                ("ny", Float64),
                ("gap", Float64),
                ("rn", Float64),
                ("rt", Float64),
                ("status", UInt8),
            ],
            Table::Stats => &[
                ("frame", Int32),
                ("step", UInt64),
                ("t", Float64),
                ("phase", Str),
                ("kinetic_energy", Float64),
                ("active_contacts", UInt32),
                ("candidate_contacts", UInt32),
                ("sweeps_mean", Float64),
                ("sweeps_max", UInt32),
                ("unconverged_steps", UInt32),
                ("max_overlap_d", Float64),
                ("wall_torque", Float64),
                ("wall_power", Float64),
                ("surface_angle_deg", Float64),
            ],
        }
    }

    /// Float columns whose values are all distinct (simulation state), as opposed to `t`,
    /// constant over a frame.
    pub(super) fn continuous_columns(self) -> &'static [&'static str] {
        match self {
            Table::Grains => &[
                "radius", "x", "y", "vx", "vy", "omega", "sxx", "sxy", "syx", "syy",
            ],
            Table::Contacts => &["cx", "cy", "nx", "ny", "gap", "rn", "rt"],
            // A few hundred rows a file: not worth a special case.
            Table::Stats => &[],
        }
    }
}

/// A column's type as the dataset contract names it (docs/dataset.md), the names pyarrow and
/// polars show. Each is one Parquet physical type plus, for unsigned integers and text, the
/// logical type that tells a reader how to read the bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColumnType {
    UInt8,
    UInt16,
    UInt32,
    Int32,
    UInt64,
    Float32,
    Float64,
    /// UTF-8 text.
    Str,
}

impl ColumnType {
    pub fn physical(self) -> PhysicalType {
        match self {
            ColumnType::UInt8 | ColumnType::UInt16 | ColumnType::UInt32 | ColumnType::Int32 => {
                PhysicalType::INT32
            }
            ColumnType::UInt64 => PhysicalType::INT64,
            ColumnType::Float32 => PhysicalType::FLOAT,
            ColumnType::Float64 => PhysicalType::DOUBLE,
            ColumnType::Str => PhysicalType::BYTE_ARRAY,
        }
    }

    /// As the arrow writer marked them, so that files read back with the same types:
    /// signed 32-bit integers and floats carry none.
    pub fn logical(self) -> Option<LogicalType> {
        let unsigned = |bit_width| {
            LogicalType::Integer(IntType {
                bit_width,
                is_signed: false,
            })
        };
        match self {
            ColumnType::UInt8 => Some(unsigned(8)),
            ColumnType::UInt16 => Some(unsigned(16)),
            ColumnType::UInt32 => Some(unsigned(32)),
            ColumnType::UInt64 => Some(unsigned(64)),
            ColumnType::Str => Some(LogicalType::String),
            ColumnType::Int32 | ColumnType::Float32 | ColumnType::Float64 => None,
        }
    }

    fn leaf(self, name: &str) -> Type {
        Type::primitive_type_builder(name, self.physical())
            .with_repetition(Repetition::REQUIRED)
            .with_logical_type(self.logical())
            .build()
            .expect("a primitive column with a matching logical type is valid")
    }
}

/// One recorded frame of the grains, structure of arrays; index = grain id.
/// Units and frames as in docs/dataset.md's `grains` table (lab frame, SI, per unit thickness).
#[derive(Debug, Clone, Copy)]
pub struct GrainColumns<'a> {
    /// m; stored as f32.
    pub radius: &'a [f64],
    /// Centre position, m.
    pub x: &'a [f64],
    /// Centre position, m.
    pub y: &'a [f64],
    /// Velocity at the end of the step, m/s.
    pub vx: &'a [f64],
    /// Velocity at the end of the step, m/s.
    pub vy: &'a [f64],
    /// rad/s, counter-clockwise positive.
    pub omega: &'a [f64],
    /// Σ over the grain's contacts of ℓ_x f_x (ℓ centre → contact point, f force on the grain), N.
    pub sxx: &'a [f64],
    /// Σ ℓ_x f_y, N.
    pub sxy: &'a [f64],
    /// Σ ℓ_y f_x, N.
    pub syx: &'a [f64],
    /// Σ ℓ_y f_y, N.
    pub syy: &'a [f64],
    /// Contacts carrying a non-zero impulse.
    pub n_contacts: &'a [u16],
}

/// One recorded frame of the contacts, structure of arrays; one entry per contact.
#[derive(Debug, Clone, Copy)]
pub struct ContactColumns<'a> {
    /// Grain id.
    pub i: &'a [i32],
    /// Other body: a grain id, `-1` for the drum wall, `-2 - k` for straight wall `k`.
    pub j: &'a [i32],
    /// Contact point, m.
    pub cx: &'a [f64],
    /// Contact point, m.
    pub cy: &'a [f64],
    /// Unit normal, from j into i (docs/physics.md §2.2).
    pub nx: &'a [f64],
    /// Unit normal.
    pub ny: &'a [f64],
    /// Gap, m (docs/physics.md §2.2; negative: overlap).
    pub gap: &'a [f64],
    /// Normal force on i, N per unit thickness (R_n / h, converted by the caller).
    pub rn: &'a [f64],
    /// Tangential force on i, N per unit thickness (R_t / h).
    pub rt: &'a [f64],
    /// 0 open, 1 stick, 2 slip.
    pub status: &'a [u8],
}

/// One row of run statistics; also how the rows of the open stats part are kept in a checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StatsRow {
    /// Frame index, `-1` outside the recorded rotation.
    pub frame: i32,
    /// Step index since the start of the run.
    pub step: u64,
    /// Simulated time, s.
    pub t: f64,
    /// Settling, transient or recording (stored as `"settling"`, … ; never `Done`).
    pub phase: Phase,
    /// J per unit thickness.
    pub kinetic_energy: f64,
    /// Active contacts, g(q̃) ≤ 0 (docs/physics.md §2.7).
    pub active_contacts: u32,
    /// Candidate pairs from the broad phase (docs/physics.md §2.7).
    pub candidate_contacts: u32,
    /// NLGS sweeps per step, mean.
    pub sweeps_mean: f64,
    /// NLGS sweeps per step, maximum.
    pub sweeps_max: u32,
    /// Steps whose NLGS stopped without converging (docs/physics.md §2.6).
    pub unconverged_steps: u32,
    /// Largest overlap, in mean diameters.
    pub max_overlap_d: f64,
    /// Torque of the drum wall, N·m per unit thickness.
    pub wall_torque: f64,
    /// Power of the drum wall, W per unit thickness.
    pub wall_power: f64,
    /// Angle of the mean free surface, degrees.
    pub surface_angle_deg: f64,
}
