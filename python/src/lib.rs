//! Python bindings over the `topomap` facade: the module `topomap._topomap`, re-exported by the package
//! `topomap` (see `topomap/__init__.py` and its stubs `topomap/__init__.pyi`).
//!
//! Every number comes from the Rust crates: this crate only converts arrays and errors, releases the GIL
//! around the heavy calls (mapping a batch, localizing, extracting features, training), and keeps the
//! command line's defaults and messages.
#![deny(missing_docs)]

use pyo3::prelude::*;

/// numpy arrays in and out: one conversion of each input, shape checks, owned arrays out.
mod arrays;
/// Rust errors as Python exceptions: bad input → `ValueError`, operating-system errors → `OSError`.
mod errors;
/// `Extractor`: GoogLeNet's 1024-d features of image files or pixel arrays.
mod extract;
/// `read_features` and `extract`: the frames of every input the command line reads, and feature files written.
mod features;
/// `Live` and `recording_messages`: the online pipeline of `topomap live`, raw messages in.
mod live;
/// `Map` and `Step`: the topological map, Eqs. (1)–(10).
mod map;
/// `PlaceModel`: the place-category MLP.
mod places;

/// Topological semantic maps from a robot's camera images (Sousa & Bassani), the Rust crates behind the
/// `topomap` command: maps (Eqs. 1–6), localization (Eqs. 7–10), GoogLeNet features and the place MLP, with
/// numpy arrays in and out and the command line's files both ways.
#[pymodule]
fn _topomap(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // A library draws no progress bars or status lines on its caller's terminal.
    topomap::io::progress::set_quiet(true);
    m.add_class::<map::PyMap>()?;
    m.add_class::<map::PyStep>()?;
    m.add_class::<extract::PyExtractor>()?;
    m.add_class::<places::PyPlaceModel>()?;
    m.add_class::<live::PyLive>()?;
    m.add_class::<live::PyRecordingMessages>()?;
    m.add_function(wrap_pyfunction!(live::recording_messages, m)?)?;
    m.add_function(wrap_pyfunction!(features::read_features, m)?)?;
    m.add_function(wrap_pyfunction!(features::extract, m)?)?;
    m.add("DEFAULT_SLOPE", arrays::decimal(topomap::DEFAULT_SLOPE))?;
    m.add("FEATURE_DIM", topomap::model::FEATURE_DIM)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
