//! Columns handed to Python as numpy arrays without the numpy crate (and its ndarray build):
//! each column is copied once into a `bytearray` that `numpy.frombuffer` then views, so the
//! array is writable and owns its memory; arrays coming in are read through the buffer
//! protocol ([`pyo3::buffer::PyBuffer`]).

use std::borrow::Cow;

use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::PyByteArray;

/// A fixed-size element with its numpy dtype (native byte order).
pub(crate) trait Element: Copy {
    const DTYPE: &'static str;
    const SIZE: usize;
    fn write(self, out: &mut [u8]);
}

macro_rules! numeric_element {
    ($($t:ty => $dtype:literal),* $(,)?) => {$(
        impl Element for $t {
            const DTYPE: &'static str = $dtype;
            const SIZE: usize = std::mem::size_of::<$t>();
            fn write(self, out: &mut [u8]) {
                out.copy_from_slice(&self.to_ne_bytes());
            }
        }
    )*};
}

numeric_element!(
    f64 => "f8", f32 => "f4",
    i64 => "i8", i32 => "i4", i16 => "i2", i8 => "i1",
    u64 => "u8", u32 => "u4", u16 => "u2", u8 => "u1",
);

impl Element for bool {
    const DTYPE: &'static str = "?";
    const SIZE: usize = 1;
    fn write(self, out: &mut [u8]) {
        out[0] = u8::from(self);
    }
}

/// A column that converts into a one-dimensional numpy array when it is handed to Python; it
/// borrows or owns its values, since they are copied into the array either way.
pub(crate) struct Column<'a, T: Element>(Cow<'a, [T]>);

pub(crate) fn array<T: Element>(values: Vec<T>) -> Column<'static, T> {
    Column(Cow::Owned(values))
}

/// [`array`] of values the caller keeps (a reused buffer): copied once, into the array.
pub(crate) fn array_of<T: Element>(values: &[T]) -> Column<'_, T> {
    Column(Cow::Borrowed(values))
}

impl<'py, T: Element> IntoPyObject<'py> for Column<'_, T> {
    type Target = PyAny;
    type Output = Bound<'py, PyAny>;
    type Error = PyErr;

    fn into_pyobject(self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        static FROMBUFFER: PyOnceLock<Py<PyAny>> = PyOnceLock::new();
        let bytes = PyByteArray::new_with(py, self.0.len() * T::SIZE, |buf| {
            for (out, value) in buf.chunks_exact_mut(T::SIZE).zip(self.0.iter().copied()) {
                value.write(out);
            }
            Ok(())
        })?;
        FROMBUFFER
            .import(py, "numpy", "frombuffer")?
            .call1((bytes, T::DTYPE))
    }
}
