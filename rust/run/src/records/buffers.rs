//! The raw columns a sink buffers between batches, kept in the Parquet physical type of their
//! column (unsigned integers as the `i32`/`i64` that carry their bits), so a batch goes to the
//! column encoders as plain slices and the same allocations serve every batch of the run.

use parquet::column::writer::{get_typed_column_writer_mut, ColumnWriter};
use parquet::data_type::{
    ByteArray, ByteArrayType, DataType, DoubleType, FloatType, Int32Type, Int64Type,
};
use parquet::errors::Result;

use super::schema::Table;

/// Per-table raw columns, in schema order.
pub(super) enum Buffers {
    Grains {
        frame: Vec<i32>,
        t: Vec<f64>,
        grain: Vec<i32>,
        radius: Vec<f32>,
        /// x, y, vx, vy, omega, sxx, sxy, syx, syy.
        reals: [Vec<f64>; 9],
        n_contacts: Vec<i32>,
    },
    Contacts {
        frame: Vec<i32>,
        i: Vec<i32>,
        j: Vec<i32>,
        /// cx, cy, nx, ny, gap, rn, rt.
        reals: [Vec<f64>; 7],
        status: Vec<i32>,
    },
    Stats {
        frame: Vec<i32>,
        step: Vec<i64>,
        t: Vec<f64>,
        phase: Vec<ByteArray>,
        kinetic_energy: Vec<f64>,
        active_contacts: Vec<i32>,
        candidate_contacts: Vec<i32>,
        sweeps_mean: Vec<f64>,
        sweeps_max: Vec<i32>,
        unconverged_steps: Vec<i32>,
        /// max_overlap_d, wall_torque, wall_power, surface_angle_deg.
        tail: [Vec<f64>; 4],
    },
}

/// The bits of an unsigned value in the signed type Parquet stores it as; readers get the
/// unsigned value back from the column's logical type (schema.rs).
pub(super) fn u32_bits(v: u32) -> i32 {
    v as i32
}

impl Buffers {
    pub(super) fn new(table: Table) -> Self {
        match table {
            Table::Grains => Buffers::Grains {
                frame: Vec::new(),
                t: Vec::new(),
                grain: Vec::new(),
                radius: Vec::new(),
                reals: Default::default(),
                n_contacts: Vec::new(),
            },
            Table::Contacts => Buffers::Contacts {
                frame: Vec::new(),
                i: Vec::new(),
                j: Vec::new(),
                reals: Default::default(),
                status: Vec::new(),
            },
            Table::Stats => Buffers::Stats {
                frame: Vec::new(),
                step: Vec::new(),
                t: Vec::new(),
                phase: Vec::new(),
                kinetic_energy: Vec::new(),
                active_contacts: Vec::new(),
                candidate_contacts: Vec::new(),
                sweeps_mean: Vec::new(),
                sweeps_max: Vec::new(),
                unconverged_steps: Vec::new(),
                tail: Default::default(),
            },
        }
    }

    pub(super) fn rows(&self) -> usize {
        match self {
            Buffers::Grains { frame, .. } => frame.len(),
            Buffers::Contacts { frame, .. } => frame.len(),
            Buffers::Stats { frame, .. } => frame.len(),
        }
    }

    /// Encodes the buffered rows into `writers` (one per column, in schema order) and empties
    /// the buffers, keeping their allocations.
    pub(super) fn encode_into(&mut self, writers: &mut [ColumnWriter<'static>]) -> Result<()> {
        let mut writers = writers.iter_mut();
        let mut next = || writers.next().expect("one column writer per column");
        match self {
            Buffers::Grains {
                frame,
                t,
                grain,
                radius,
                reals,
                n_contacts,
            } => {
                encode::<Int32Type>(next(), frame)?;
                encode::<DoubleType>(next(), t)?;
                encode::<Int32Type>(next(), grain)?;
                encode::<FloatType>(next(), radius)?;
                for col in reals.iter_mut() {
                    encode::<DoubleType>(next(), col)?;
                }
                encode::<Int32Type>(next(), n_contacts)?;
            }
            Buffers::Contacts {
                frame,
                i,
                j,
                reals,
                status,
            } => {
                encode::<Int32Type>(next(), frame)?;
                encode::<Int32Type>(next(), i)?;
                encode::<Int32Type>(next(), j)?;
                for col in reals.iter_mut() {
                    encode::<DoubleType>(next(), col)?;
                }
                encode::<Int32Type>(next(), status)?;
            }
            Buffers::Stats {
                frame,
                step,
                t,
                phase,
                kinetic_energy,
                active_contacts,
                candidate_contacts,
                sweeps_mean,
                sweeps_max,
                unconverged_steps,
                tail,
            } => {
                encode::<Int32Type>(next(), frame)?;
                encode::<Int64Type>(next(), step)?;
                encode::<DoubleType>(next(), t)?;
                encode::<ByteArrayType>(next(), phase)?;
                encode::<DoubleType>(next(), kinetic_energy)?;
                encode::<Int32Type>(next(), active_contacts)?;
                encode::<Int32Type>(next(), candidate_contacts)?;
                encode::<DoubleType>(next(), sweeps_mean)?;
                encode::<Int32Type>(next(), sweeps_max)?;
                encode::<Int32Type>(next(), unconverged_steps)?;
                for col in tail.iter_mut() {
                    encode::<DoubleType>(next(), col)?;
                }
            }
        }
        Ok(())
    }
}

/// Every column is required (no definition levels) and flat (no repetition levels).
fn encode<T: DataType>(writer: &mut ColumnWriter<'static>, values: &mut Vec<T::T>) -> Result<()> {
    get_typed_column_writer_mut::<T>(writer).write_batch(values, None, None)?;
    values.clear();
    Ok(())
}
