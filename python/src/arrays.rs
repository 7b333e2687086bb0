//! numpy arrays in and out.
//!
//! An input is any array-like: it goes through `numpy.ascontiguousarray(x, dtype=…)` once, which takes a
//! C-contiguous array of the right dtype as it is (no copy) and converts anything else. Its shape is then
//! checked here, and its values (NaN, ∞, lengths) by the Rust crates, whose messages the errors keep.
//! Outputs are new arrays that own their data.

use numpy::ndarray::Array2;
use numpy::{
    Element, IntoPyArray, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::value_error;

/// A C-contiguous input array of `T`, borrowed for the call.
pub struct Input<'py, T: Element> {
    array: PyReadonlyArrayDyn<'py, T>,
}

impl<'py, T: Element> Input<'py, T> {
    /// `obj` as a C-contiguous array of `T`, converted once if it is not one already.
    pub fn new(obj: &Bound<'py, PyAny>) -> PyResult<Self> {
        let py = obj.py();
        let kwargs = PyDict::new(py);
        kwargs.set_item("dtype", numpy::dtype::<T>(py))?;
        let array = py
            .import("numpy")?
            .call_method("ascontiguousarray", (obj,), Some(&kwargs))?
            .cast_into::<PyArrayDyn<T>>()?;
        let array = array
            .try_readonly()
            .map_err(|e| value_error(e.to_string()))?;
        Ok(Self { array })
    }

    /// The shape.
    pub fn shape(&self) -> &[usize] {
        self.array.shape()
    }

    /// The values in C order.
    pub fn values(&self) -> &[T] {
        self.array
            .as_slice()
            .expect("numpy.ascontiguousarray returns a C-contiguous array")
    }

    /// The shape as Python prints it: `(3,)`, `(2, 3)`.
    pub fn shape_text(&self) -> String {
        shape_text(self.shape())
    }
}

/// A 1-D input (`name` in messages, `want` its expected shape in words, e.g. `"(dims,)"`).
pub fn vector<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    want: &str,
) -> PyResult<Input<'py, T>> {
    let input = Input::new(obj)?;
    if input.shape().len() != 1 {
        return Err(value_error(format!(
            "{name} must be a 1-D array {want}, got shape {}",
            input.shape_text()
        )));
    }
    Ok(input)
}

/// A 2-D input (`name` in messages, `want` its expected shape in words, e.g. `"(N, m)"`); a 1-D array gets
/// a hint to add the batch axis.
pub fn matrix<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    want: &str,
) -> PyResult<Input<'py, T>> {
    let input = Input::new(obj)?;
    match input.shape().len() {
        2 => Ok(input),
        1 => Err(value_error(format!(
            "{name} must be a 2-D array {want}, got shape {}; for one row pass {name}[None, :]",
            input.shape_text()
        ))),
        _ => Err(value_error(format!(
            "{name} must be a 2-D array {want}, got shape {}",
            input.shape_text()
        ))),
    }
}

/// A `rows × cols` array owning `data` (row-major).
pub fn owned<'py, T: Element>(
    py: Python<'py>,
    data: Vec<T>,
    rows: usize,
    cols: usize,
) -> Bound<'py, PyArray2<T>> {
    Array2::from_shape_vec((rows, cols), data)
        .expect("data holds rows × cols values")
        .into_pyarray(py)
}

/// A shape as Python prints it.
pub fn shape_text(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => {
            let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
            format!("({})", dims.join(", "))
        }
    }
}

/// An f32 parameter as a Python float with the decimal it was given as: 0.01, not 0.009999999776482582
/// (as map files write it, in the shortest form that reads back to the same f32).
pub fn decimal(x: f32) -> f64 {
    x.to_string().parse().expect("an f32 prints as a number")
}
