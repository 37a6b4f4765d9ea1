//! The raw columns a sink buffers between batches, lent to Arrow without copying and taken
//! back after each batch, so a warm sink allocates nothing per frame.

use std::sync::Arc;

use arrow_array::builder::StringBuilder;
use arrow_array::types::{
    ArrowPrimitiveType, Float32Type, Float64Type, Int32Type, UInt16Type, UInt32Type, UInt64Type,
    UInt8Type,
};
use arrow_array::{Array, ArrayRef, PrimitiveArray};

use super::schema::Table;

/// A column's storage, lent to Arrow for one batch and taken back afterwards.
///
/// `Buffer::from_vec` wraps the `Vec`'s allocation without copying and `Buffer::into_vec` gives
/// it back once the batch is dropped, so the allocation lives as long as the sink.
pub(super) struct Col<T: ArrowPrimitiveType> {
    pub(super) values: Vec<T::Native>,
}

impl<T: ArrowPrimitiveType> Col<T> {
    pub(super) fn new() -> Self {
        Col { values: Vec::new() }
    }

    pub(super) fn lend(&mut self) -> ArrayRef {
        let values = std::mem::take(&mut self.values);
        Arc::new(PrimitiveArray::<T>::new(values.into(), None))
    }

    /// Returns whether the allocation came back; if the encoder kept a reference (it does not
    /// in parquet 60) the column simply allocates anew, with the same capacity.
    pub(super) fn reclaim(&mut self, array: ArrayRef, capacity_hint: usize) -> bool {
        let owned = array.as_any().downcast_ref::<PrimitiveArray<T>>().cloned();
        drop(array);
        let back = owned.and_then(|a| a.into_parts().1.into_inner().into_vec::<T::Native>().ok());
        match back {
            Some(mut v) => {
                v.clear();
                self.values = v;
                true
            }
            None => {
                self.values = Vec::with_capacity(capacity_hint);
                false
            }
        }
    }
}

/// Per-table raw columns, in schema order.
pub(super) enum Buffers {
    Grains {
        frame: Col<UInt32Type>,
        t: Col<Float64Type>,
        grain: Col<UInt32Type>,
        radius: Col<Float32Type>,
        /// x, y, vx, vy, omega, sxx, sxy, syx, syy.
        reals: [Col<Float64Type>; 9],
        n_contacts: Col<UInt16Type>,
    },
    Contacts {
        frame: Col<UInt32Type>,
        i: Col<Int32Type>,
        j: Col<Int32Type>,
        /// cx, cy, nx, ny, gap, rn, rt.
        reals: [Col<Float64Type>; 7],
        status: Col<UInt8Type>,
    },
    Stats {
        frame: Col<Int32Type>,
        step: Col<UInt64Type>,
        t: Col<Float64Type>,
        phase: StringBuilder,
        kinetic_energy: Col<Float64Type>,
        active_contacts: Col<UInt32Type>,
        candidate_contacts: Col<UInt32Type>,
        sweeps_mean: Col<Float64Type>,
        sweeps_max: Col<UInt32Type>,
        unconverged_steps: Col<UInt32Type>,
        /// max_overlap_d, wall_torque, wall_power, surface_angle_deg.
        tail: [Col<Float64Type>; 4],
    },
}

impl Buffers {
    pub(super) fn new(table: Table) -> Self {
        match table {
            Table::Grains => Buffers::Grains {
                frame: Col::new(),
                t: Col::new(),
                grain: Col::new(),
                radius: Col::new(),
                reals: std::array::from_fn(|_| Col::new()),
                n_contacts: Col::new(),
            },
            Table::Contacts => Buffers::Contacts {
                frame: Col::new(),
                i: Col::new(),
                j: Col::new(),
                reals: std::array::from_fn(|_| Col::new()),
                status: Col::new(),
            },
            Table::Stats => Buffers::Stats {
                frame: Col::new(),
                step: Col::new(),
                t: Col::new(),
                phase: StringBuilder::new(),
                kinetic_energy: Col::new(),
                active_contacts: Col::new(),
                candidate_contacts: Col::new(),
                sweeps_mean: Col::new(),
                sweeps_max: Col::new(),
                unconverged_steps: Col::new(),
                tail: std::array::from_fn(|_| Col::new()),
            },
        }
    }

    pub(super) fn rows(&self) -> usize {
        match self {
            Buffers::Grains { frame, .. } => frame.values.len(),
            Buffers::Contacts { frame, .. } => frame.values.len(),
            Buffers::Stats { frame, .. } => frame.values.len(),
        }
    }

    /// Moves the buffered rows into arrays, in schema order, leaving the buffers empty.
    pub(super) fn lend(&mut self) -> Vec<ArrayRef> {
        let mut out: Vec<ArrayRef> = Vec::with_capacity(14);
        match self {
            Buffers::Grains {
                frame,
                t,
                grain,
                radius,
                reals,
                n_contacts,
            } => {
                out.extend([frame.lend(), t.lend(), grain.lend(), radius.lend()]);
                out.extend(reals.iter_mut().map(Col::lend));
                out.push(n_contacts.lend());
            }
            Buffers::Contacts {
                frame,
                i,
                j,
                reals,
                status,
            } => {
                out.extend([frame.lend(), i.lend(), j.lend()]);
                out.extend(reals.iter_mut().map(Col::lend));
                out.push(status.lend());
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
                out.extend([frame.lend(), step.lend(), t.lend()]);
                // Stats are a few hundred rows per file: a fresh string buffer costs nothing.
                out.push(Arc::new(phase.finish()));
                out.extend([
                    kinetic_energy.lend(),
                    active_contacts.lend(),
                    candidate_contacts.lend(),
                    sweeps_mean.lend(),
                    sweeps_max.lend(),
                    unconverged_steps.lend(),
                ]);
                out.extend(tail.iter_mut().map(Col::lend));
            }
        }
        out
    }

    /// Takes the allocations back from a written batch; returns how many columns had to
    /// allocate anew (0 once warm; the tests check it).
    pub(super) fn reclaim(&mut self, arrays: Vec<ArrayRef>, hint: usize) -> usize {
        let mut it = arrays.into_iter();
        let mut next = || it.next().expect("one array per column");
        let mut lost = 0;
        let mut r = |ok: bool| lost += usize::from(!ok);
        match self {
            Buffers::Grains {
                frame,
                t,
                grain,
                radius,
                reals,
                n_contacts,
            } => {
                r(frame.reclaim(next(), hint));
                r(t.reclaim(next(), hint));
                r(grain.reclaim(next(), hint));
                r(radius.reclaim(next(), hint));
                for c in reals.iter_mut() {
                    r(c.reclaim(next(), hint));
                }
                r(n_contacts.reclaim(next(), hint));
            }
            Buffers::Contacts {
                frame,
                i,
                j,
                reals,
                status,
            } => {
                r(frame.reclaim(next(), hint));
                r(i.reclaim(next(), hint));
                r(j.reclaim(next(), hint));
                for c in reals.iter_mut() {
                    r(c.reclaim(next(), hint));
                }
                r(status.reclaim(next(), hint));
            }
            Buffers::Stats {
                frame,
                step,
                t,
                phase: _,
                kinetic_energy,
                active_contacts,
                candidate_contacts,
                sweeps_mean,
                sweeps_max,
                unconverged_steps,
                tail,
            } => {
                r(frame.reclaim(next(), hint));
                r(step.reclaim(next(), hint));
                r(t.reclaim(next(), hint));
                let _phase = next();
                r(kinetic_energy.reclaim(next(), hint));
                r(active_contacts.reclaim(next(), hint));
                r(candidate_contacts.reclaim(next(), hint));
                r(sweeps_mean.reclaim(next(), hint));
                r(sweeps_max.reclaim(next(), hint));
                r(unconverged_steps.reclaim(next(), hint));
                for c in tail.iter_mut() {
                    r(c.reclaim(next(), hint));
                }
            }
        }
        lost
    }
}
