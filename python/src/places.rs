//! `topomap.PlaceModel`: the place-category MLP of `topomap train-places` and `topomap classify`.

use std::ops::ControlFlow;
use std::path::PathBuf;

use numpy::PyArray2;
use pyo3::prelude::*;
use topomap::classifier::mlp::{PlaceModel, Prediction, TrainConfig};
use topomap::io::placemodel;
use topomap::limits;

use crate::arrays::{matrix, owned, Input};
use crate::errors::{from_anyhow, from_error, limit, readable, value_error, writable};

/// A place-category classifier: one hidden layer of ReLU units over standardized features, softmax over
/// the classes (the distinct training labels, sorted), trained full-batch by Adam on cross-entropy from
/// weights seeded by `seed`, so that a seed and a training set fix the model bit for bit.
///
/// `train`'s defaults are those of `topomap train-places`; `save` and `load` read and write its model files.
/// Apply it to a map's nodes with `model.predict(map.c)`.
#[pyclass(module = "topomap", name = "PlaceModel", frozen)]
pub struct PyPlaceModel {
    model: PlaceModel,
}

impl PyPlaceModel {
    /// The model.
    pub(crate) fn model(&self) -> &PlaceModel {
        &self.model
    }

    /// The predictions for the rows of `features` (N, m). Releases the GIL.
    fn run(&self, py: Python<'_>, features: &Bound<'_, PyAny>) -> PyResult<Vec<Prediction>> {
        let x: Input<f32> = matrix(features, "features", "(N, m)")?;
        let n = x.shape()[0];
        let values = x.values();
        let model = &self.model;
        py.detach(|| model.predict(values, n)).map_err(from_error)
    }
}

#[pymethods]
impl PyPlaceModel {
    /// Trains on the rows of `features` (N, m) with one label (str) each; `provenance` records what made the
    /// features (the JSON text `read_features` gives), as `topomap train-places` does. `hidden` and `epochs`
    /// out of the ranges `train-places` takes raise ValueError. Releases the GIL; Ctrl-C raises
    /// KeyboardInterrupt after the epoch running.
    #[staticmethod]
    #[pyo3(signature = (features, labels, hidden = 20, epochs = 500, lr = 1e-3, seed = 0, standardize = true, provenance = None))]
    #[allow(clippy::too_many_arguments)]
    fn train(
        py: Python<'_>,
        features: &Bound<'_, PyAny>,
        labels: Vec<String>,
        hidden: usize,
        epochs: usize,
        lr: f64,
        seed: u64,
        standardize: bool,
        provenance: Option<String>,
    ) -> PyResult<Self> {
        if let Some(p) = &provenance {
            topomap::io::provenance::Provenance::from_json(p)
                .map_err(|e| value_error(format!("provenance: {e:#}")))?;
        }
        limit("hidden", hidden, limits::HIDDEN)?;
        limit("epochs", epochs, limits::EPOCHS)?;
        limit("hidden", hidden, limits::HIDDEN)?;
        limit("epochs", epochs, limits::EPOCHS)?;
        let x: Input<f32> = matrix(features, "features", "(N, m)")?;
        if x.shape()[0] != labels.len() {
            return Err(value_error(format!(
                "{} labels for {} feature rows: every row needs exactly one label",
                labels.len(),
                x.shape()[0]
            )));
        }
        let config = TrainConfig {
            hidden,
            lr,
            epochs,
            seed,
            standardize,
        };
        let (values, m) = (x.values(), x.shape()[1]);
        // Ctrl-C: Python's handlers run between epochs, with the GIL taken back for a moment.
        let mut interrupt = None;
        let trained = py.detach(|| {
            PlaceModel::train_with_progress(values, &labels, m, &config, &mut |_, _| {
                match Python::attach(|py| py.check_signals()) {
                    Ok(()) => ControlFlow::Continue(()),
                    Err(e) => {
                        interrupt = Some(e);
                        ControlFlow::Break(())
                    }
                }
            })
        });
        if let Some(e) = interrupt {
            return Err(e);
        }
        let mut model = trained.map_err(from_error)?;
        model.set_provenance(provenance);
        Ok(Self { model })
    }

    /// The most probable class of each row of `features` (N, m), ties to the first class.
    fn predict(&self, py: Python<'_>, features: &Bound<'_, PyAny>) -> PyResult<Vec<String>> {
        let classes = self.model.classes();
        Ok(self
            .run(py, features)?
            .into_iter()
            .map(|p| classes[p.class].clone())
            .collect())
    }

    /// The softmax probability of every class for each row of `features` (N, m): (N, classes) float32,
    /// columns in the order of `classes`.
    fn predict_proba<'py>(
        &self,
        py: Python<'py>,
        features: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let predictions = self.run(py, features)?;
        let (n, c) = (predictions.len(), self.model.classes().len());
        let probs: Vec<f32> = predictions.into_iter().flat_map(|p| p.probs).collect();
        Ok(owned(py, probs, n, c))
    }

    /// The class names, sorted: column k of `predict_proba` is `classes[k]`.
    #[getter]
    fn classes(&self) -> Vec<String> {
        self.model.classes().to_vec()
    }

    /// The input feature dimension m.
    #[getter]
    fn features(&self) -> usize {
        self.model.input_dim()
    }

    /// Writes the model file `topomap train-places` writes (atomically).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let path = writable(&path)?;
        let model = &self.model;
        py.detach(|| placemodel::save(model, &path))
            .map_err(from_anyhow)
    }

    /// Reads a model file of `topomap train-places` (or of `save`).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        readable(&path)?;
        py.detach(|| PlaceModel::load(&path))
            .map(|model| Self { model })
            .map_err(from_error)
    }

    fn __repr__(&self) -> String {
        format!(
            "PlaceModel(features={}, classes={:?})",
            self.model.input_dim(),
            self.model.classes()
        )
    }
}
