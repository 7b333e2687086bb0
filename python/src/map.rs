//! `topomap.Map` and `topomap.Step`: the map of `topomap::mapper`, stepped frame by frame or a batch at a time,
//! localized on, and saved as the very files `topomap map` writes.

use std::path::PathBuf;

use numpy::{PyArray1, PyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use topomap::io::mapfile::{self, Checkpoint, CheckpointInput};
use topomap::io::provenance::Provenance;
use topomap::limits;
use topomap::mapper::Error as MapError;
use topomap::{Localizer, Map, Params, Step, DEFAULT_SLOPE};

use crate::arrays::{decimal, matrix, owned, vector};
use crate::errors::{from_anyhow, from_error, limit, readable, value_error, writable};

/// The node ids (Q, k) and activations (Q, k) of a `localize`.
type Ranked<'py> = (Bound<'py, PyArray2<i64>>, Bound<'py, PyArray2<f32>>);

/// A topological map (Sousa & Bassani, Eqs. 1–10).
///
/// Nodes are numbered 0, 1, … in the order they were inserted. Each holds a position p_j (`dims`
/// coordinates, metres), the consolidated features c_j and the average feature distance δ_j (`features`
/// components each). One step with position s and features v (Eqs. 1–6): the nearest node within λ wins
/// (ties: the lower index); where there is none a node is inserted at s with c = γ c_l + (1 − γ) v (l the last
/// visited node; c = v without persistence) and an edge l–new; otherwise every node within λ whose last
/// consolidated vector differs from v by at least τ (squared distance; always without habituation)
/// consolidates: c_j += α (v − c_j), δ_j += αβ (|v − c_j| − δ_j), and the previous and the current winner
/// are joined by an edge.
///
/// The defaults are those of `topomap map`: λ = 0.9 (the paper), α = 0.01, τ = 1, γ = 0.5, β = 0.1.
/// `persistence=False` is the paper's PM−VP ablation, `habituation=False` its PM−VH.
///
/// Maps pickle, and `save` / `load` read and write the files of `topomap map` and `topomap localize`.
#[pyclass(module = "topomap", name = "Map")]
pub struct PyMap {
    map: Map,
    /// What made the features, recorded in the map's file.
    provenance: Option<Provenance>,
    /// The inputs `feed` stepped through whole, in order, recorded in the map's file as `topomap map` records
    /// its inputs (so that `map --resume` refuses to feed them again).
    fed: Vec<CheckpointInput>,
    /// The localizer of the last `localize`, kept current as steps change nodes.
    localizer: Option<Cached>,
}

/// A localizer for one slope and the nodes that consolidated since it was brought up to date.
struct Cached {
    slope: f32,
    localizer: Localizer,
    changed: Vec<usize>,
}

impl PyMap {
    /// A map that records `provenance` as what made its features, and no input fed.
    pub(crate) fn wrap(map: Map, provenance: Option<Provenance>) -> Self {
        Self {
            map,
            provenance,
            fed: Vec::new(),
            localizer: None,
        }
    }

    /// A map read from a file: its record of inputs fed is kept when its run finished (an unfinished
    /// checkpoint's position means nothing to steps taken here).
    fn from_file((map, extras): (Map, mapfile::Extras)) -> Self {
        let fed = match extras.checkpoint {
            Some(c) if c.input == c.inputs.len() => c.inputs,
            _ => Vec::new(),
        };
        Self {
            fed,
            ..Self::wrap(map, extras.provenance)
        }
    }

    /// What the map's file holds besides the map.
    fn extras(&self) -> mapfile::Extras {
        mapfile::Extras {
            provenance: self.provenance.clone(),
            checkpoint: (!self.fed.is_empty()).then(|| Checkpoint {
                inputs: self.fed.clone(),
                input: self.fed.len(),
                frame: 0,
            }),
        }
    }

    /// Steps every row in order with the GIL released, taking it back every few thousand steps so that
    /// Ctrl-C raises KeyboardInterrupt (the steps before it are kept). Rows are checked by the caller.
    fn step_rows(&mut self, py: Python<'_>, s: &[f64], v: &[f32]) -> PyResult<Vec<i64>> {
        /// Steps between checks for Ctrl-C: well under a second on the largest maps.
        const ROWS_PER_CHECK: usize = 4096;
        let (n, m) = (self.map.position_dims(), self.map.feature_dims());
        let mut winners = Vec::with_capacity(s.len() / n);
        for (s, v) in s
            .chunks(n * ROWS_PER_CHECK)
            .zip(v.chunks(m * ROWS_PER_CHECK))
        {
            let (map, localizer, first) = (&mut self.map, &mut self.localizer, winners.len());
            let part = py.detach(|| {
                let mut winners = Vec::with_capacity(s.len() / n);
                for (k, (s, v)) in s.chunks_exact(n).zip(v.chunks_exact(m)).enumerate() {
                    let step = map
                        .step(s, v)
                        .map_err(|e| format!("row {}: {e}", first + k))?;
                    if let Some(cached) = localizer.as_mut() {
                        cached.changed.extend(&step.consolidated);
                    }
                    winners.push(step.winner as i64);
                }
                Ok::<_, String>(winners)
            });
            winners.extend(part.map_err(value_error)?);
            py.check_signals()?;
        }
        Ok(winners)
    }

    /// Notes the nodes a step changed, for the next `localize`.
    fn note(&mut self, step: &Step) {
        if let Some(cached) = &mut self.localizer {
            cached.changed.extend(&step.consolidated);
        }
    }
}

#[pymethods]
impl PyMap {
    /// An empty map of `dims`-D positions (2 or 3) and `features`-D feature vectors, with the mapper's
    /// parameters; a parameter out of its range raises ValueError naming it. `provenance` records what made
    /// the features (the JSON text `read_features` gives), so that the saved file is the one `topomap map`
    /// writes from the same input and the command line refuses to combine it with other features.
    #[new]
    #[pyo3(signature = (dims = 2, features = 1024, lambda_ = 0.9, alpha = 0.01, tau = 1.0, gamma = 0.5, beta = 0.1, persistence = true, habituation = true, provenance = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        dims: usize,
        features: usize,
        lambda_: f64,
        alpha: f32,
        tau: f32,
        gamma: f32,
        beta: f32,
        persistence: bool,
        habituation: bool,
        provenance: Option<String>,
    ) -> PyResult<Self> {
        let provenance = provenance
            .map(|p| Provenance::from_json(&p))
            .transpose()
            .map_err(|e| value_error(format!("provenance: {e:#}")))?;
        if let Some(p) = provenance.as_ref().filter(|p| p.dims != features) {
            return Err(value_error(format!(
                "provenance says {}, but the map has {features}-d features",
                p.describe()
            )));
        }
        let params = Params {
            lambda: lambda_,
            alpha,
            tau,
            gamma,
            beta,
            persistence,
            habituation,
        };
        let map = Map::new(params, dims, features).map_err(from_error)?;
        // After the mapper's own checks, which say what a dimension of 0 means.
        limit("features", features, limits::FEATURES)?;
        Ok(Self::wrap(map, provenance))
    }

    /// One frame: position (`dims` floats) and features (`features` floats), Eqs. 1–6. Returns what the
    /// step did. A wrong length or a NaN/inf raises ValueError and leaves the map unchanged.
    fn step(
        &mut self,
        position: &Bound<'_, PyAny>,
        features: &Bound<'_, PyAny>,
    ) -> PyResult<PyStep> {
        let s = vector::<f64>(position, "position", "(dims,)")?;
        let v = vector::<f32>(features, "features", "(m,)")?;
        let step = self.map.step(s.values(), v.values()).map_err(from_error)?;
        self.note(&step);
        Ok(PyStep::from(step))
    }

    /// Many frames in order: positions (N, dims) and features (N, m), the same as N calls of `step`.
    /// Returns the (N,) int64 winners (the inserted node where a step inserted one). Every row is checked
    /// before the first step, so a bad row raises ValueError and leaves the map unchanged. Releases the GIL;
    /// Ctrl-C raises KeyboardInterrupt within a few thousand steps, keeping the steps before it.
    fn step_many<'py>(
        &mut self,
        py: Python<'py>,
        positions: &Bound<'py, PyAny>,
        features: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let s = matrix::<f64>(positions, "positions", "(N, dims)")?;
        let v = matrix::<f32>(features, "features", "(N, m)")?;
        let (n, m) = (self.map.position_dims(), self.map.feature_dims());
        if s.shape()[0] != v.shape()[0] {
            return Err(value_error(format!(
                "positions has {} rows and features {}: one of each per frame",
                s.shape()[0],
                v.shape()[0]
            )));
        }
        check_rows(s.values(), s.shape()[1], n, "input position")?;
        check_rows(v.values(), v.shape()[1], m, "input features")?;
        let winners = self.step_rows(py, s.values(), v.values())?;
        Ok(PyArray1::from_vec(py, winners))
    }

    /// Every frame of `frames`, the dict `read_features` gives, in order (as `step_many` of its positions and
    /// features), and records its input in the map: `save` then writes the file `topomap map` writes from the
    /// same inputs, which `topomap map --resume` refuses to feed the same input again. Features that another
    /// network or other weights made than the map's raise ValueError naming both. Returns the winners.
    fn feed<'py>(
        &mut self,
        py: Python<'py>,
        frames: &Bound<'py, PyDict>,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let item = |key: &str| {
            frames.get_item(key)?.ok_or_else(|| {
                value_error(format!(
                    "frames: no key {key:?}; give what read_features returns"
                ))
            })
        };
        let path: String = item("path")?.extract()?;
        let (positions, features) = (item("positions")?, item("features")?);
        // Features of another network or other weights never join the map's; a map that does not say what
        // made its features takes the first input's word for it, as `topomap map` does.
        let made: Option<String> = item("provenance")?.extract()?;
        let made = made
            .map(|p| Provenance::from_json(&p))
            .transpose()
            .map_err(|e| value_error(format!("frames: provenance: {e:#}")))?;
        topomap::io::provenance::check_same(
            "the map",
            self.provenance.as_ref(),
            &path,
            made.as_ref(),
        )
        .map_err(from_anyhow)?;
        let winners = self.step_many(py, &positions, &features)?;
        if self.provenance.is_none() {
            self.provenance = made;
        }
        self.fed.push(CheckpointInput {
            file: path,
            frames: winners.len()?,
        });
        Ok(winners)
    }

    /// Eqs. 7–10 for every row of queries (Q, m): the `top` nodes of highest activation under the distance
    /// weighted by each node's relevance (slope `slope` of Eq. 8), best first, ties to the lower index.
    /// Returns ids (Q, k) int64 and activations (Q, k) float32 with k = min(top, len(map)); the defaults are
    /// those of `topomap localize`. Releases the GIL; Ctrl-C raises KeyboardInterrupt.
    // The text signature spells DEFAULT_SLOPE out, which the generated one cannot (the tests compare the two).
    #[pyo3(signature = (queries, top = 5, slope = DEFAULT_SLOPE), text_signature = "($self, queries, top=5, slope=0.01)")]
    fn localize<'py>(
        &mut self,
        py: Python<'py>,
        queries: &Bound<'py, PyAny>,
        top: usize,
        slope: f32,
    ) -> PyResult<Ranked<'py>> {
        let x = matrix::<f32>(queries, "queries", "(Q, m)")?;
        if top == 0 {
            return Err(value_error("top 0: must be at least 1"));
        }
        let m = self.map.feature_dims();
        if x.shape()[1] != m {
            return Err(from_error(MapError::DimensionMismatch {
                what: "query features",
                expected: m,
                got: x.shape()[1],
            }));
        }
        let q = x.shape()[0];
        // Asking for more nodes than the map has gives all of them; the bound keeps memory to the map's size.
        let k = top.min(self.map.len());
        let map = &self.map;
        let cached = &mut self.localizer;
        py.detach(|| {
            match cached {
                Some(c) if c.slope.to_bits() == slope.to_bits() => {
                    c.localizer.refresh(map, &c.changed);
                    c.changed.clear();
                }
                _ => {
                    *cached = Some(Cached {
                        slope,
                        localizer: Localizer::new(map, slope)?,
                        changed: Vec::new(),
                    })
                }
            }
            Ok::<(), MapError>(())
        })
        .map_err(from_error)?;
        let localizer = &cached.as_ref().expect("set above").localizer;
        // A few hundred queries at a time, with Ctrl-C checked between them.
        const QUERIES_PER_CHECK: usize = 256;
        let mut tops = Vec::with_capacity(q);
        for part in x.values().chunks(m * QUERIES_PER_CHECK) {
            tops.extend(py.detach(|| localizer.top_k(part, k)).map_err(from_error)?);
            py.check_signals()?;
        }
        let mut ids = Vec::with_capacity(q * k);
        let mut scores = Vec::with_capacity(q * k);
        for row in tops {
            debug_assert_eq!(row.len(), k, "every query ranks min(top, nodes) nodes");
            for (j, a) in row {
                ids.push(j as i64);
                scores.push(a);
            }
        }
        Ok((owned(py, ids, q, k), owned(py, scores, q, k)))
    }

    /// The number of nodes.
    fn __len__(&self) -> usize {
        self.map.len()
    }

    /// Every node's position p_j: (nodes, dims) float64.
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        owned(
            py,
            self.map.positions().to_vec(),
            self.map.len(),
            self.map.position_dims(),
        )
    }

    /// Every node's consolidated features c_j: (nodes, m) float32.
    #[getter]
    fn c<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        owned(
            py,
            self.map.c().to_vec(),
            self.map.len(),
            self.map.feature_dims(),
        )
    }

    /// Every node's average feature distance δ_j: (nodes, m) float32.
    #[getter]
    fn delta<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        owned(
            py,
            self.map.delta().to_vec(),
            self.map.len(),
            self.map.feature_dims(),
        )
    }

    /// Every undirected edge once: (E, 2) int64, each row lo < hi, rows ascending.
    #[getter]
    fn edges<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let flat: Vec<i64> = self
            .map
            .edges()
            .flat_map(|(a, b)| [a as i64, b as i64])
            .collect();
        let e = flat.len() / 2;
        owned(py, flat, e, 2)
    }

    /// The number of position coordinates, 2 or 3.
    #[getter]
    fn dims(&self) -> usize {
        self.map.position_dims()
    }

    /// The number of feature components m.
    #[getter]
    fn features(&self) -> usize {
        self.map.feature_dims()
    }

    /// The number of steps taken since the map was created, across saves and loads.
    #[getter]
    fn steps(&self) -> u64 {
        self.map.steps()
    }

    /// The last visited node (the previous step's winner), or None for an empty map.
    #[getter]
    fn last_visited(&self) -> Option<usize> {
        self.map.last_visited()
    }

    /// The parameters: a dict with lambda, alpha, tau, gamma, beta, persistence, habituation.
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let p = self.map.params();
        let d = PyDict::new(py);
        d.set_item("lambda", p.lambda)?;
        d.set_item("alpha", decimal(p.alpha))?;
        d.set_item("tau", decimal(p.tau))?;
        d.set_item("gamma", decimal(p.gamma))?;
        d.set_item("beta", decimal(p.beta))?;
        d.set_item("persistence", p.persistence)?;
        d.set_item("habituation", p.habituation)?;
        Ok(d)
    }

    /// What made the features, as JSON text (see `read_features`), or None where unknown.
    #[getter]
    fn provenance(&self) -> Option<String> {
        self.provenance.as_ref().map(Provenance::to_json)
    }

    /// Writes the map file `topomap map` writes (atomically: a failure leaves any earlier file intact).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let path = writable(&path)?;
        let (map, extras) = (&self.map, self.extras());
        py.detach(|| mapfile::save_with(map, &extras, &path))
            .map_err(from_anyhow)
    }

    /// Reads a map file of `topomap map` (or of `save`); a file that is not one, is corrupt, or is of a newer
    /// format version raises ValueError.
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        readable(&path)?;
        py.detach(|| mapfile::load_with(&path))
            .map(Self::from_file)
            .map_err(from_anyhow)
    }

    /// The bytes of the map file.
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let bytes = mapfile::to_bytes_with(&self.map, &self.extras()).map_err(from_anyhow)?;
        Ok(PyBytes::new(py, &bytes))
    }

    /// A map from the bytes of a map file.
    #[staticmethod]
    fn from_bytes(data: &[u8]) -> PyResult<Self> {
        mapfile::from_bytes_with(data)
            .map(Self::from_file)
            .map_err(from_anyhow)
    }

    /// Pickling: the map file's bytes.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let from_bytes = slf.get_type().getattr("from_bytes")?;
        Ok((from_bytes, (slf.borrow().to_bytes(slf.py())?,)))
    }

    fn __repr__(&self) -> String {
        format!(
            "Map(dims={}, features={}, nodes={}, edges={}, steps={})",
            self.map.position_dims(),
            self.map.feature_dims(),
            self.map.len(),
            self.map.edge_count(),
            self.map.steps()
        )
    }
}

/// Refuses rows of the wrong width and the first non-finite value, with the mapper's own messages (prefixed by
/// the row), before any step is taken.
fn check_rows<T: Copy + Into<f64>>(
    values: &[T],
    width: usize,
    expected: usize,
    what: &'static str,
) -> PyResult<()> {
    if width != expected {
        return Err(from_error(MapError::DimensionMismatch {
            what,
            expected,
            got: width,
        }));
    }
    match values.iter().position(|&x| !x.into().is_finite()) {
        Some(at) => Err(value_error(format!(
            "row {}: {}",
            at / width,
            MapError::NonFinite {
                what,
                index: at % width,
                value: values[at].into(),
            }
        ))),
        None => Ok(()),
    }
}

/// What one `Map.step` did (Eqs. 1–6): the winner (or the inserted node), whether a node was inserted, and
/// the nodes that consolidated the input.
#[pyclass(module = "topomap", name = "Step", frozen, eq)]
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PyStep {
    /// The winner of Eq. 2, or the inserted node.
    #[pyo3(get)]
    winner: usize,
    /// Whether the step inserted a node (then `winner` is the new node).
    #[pyo3(get)]
    inserted: bool,
    /// The nodes that consolidated the input (Eqs. 4 and 6), ascending; empty when a node was inserted.
    #[pyo3(get)]
    consolidated: Vec<usize>,
}

impl From<Step> for PyStep {
    fn from(s: Step) -> Self {
        Self {
            winner: s.winner,
            inserted: s.inserted,
            consolidated: s.consolidated,
        }
    }
}

#[pymethods]
impl PyStep {
    fn __repr__(&self) -> String {
        let python_bool = |b: bool| if b { "True" } else { "False" };
        format!(
            "Step(winner={}, inserted={}, consolidated={:?})",
            self.winner,
            python_bool(self.inserted),
            self.consolidated
        )
    }
}
