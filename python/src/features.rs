//! `topomap.read_features` and `topomap.extract`: the frames of every input `topomap extract`, `map` or
//! `train-places` read, as numpy arrays, opened by the facade's `topomap::inputs` and written by its
//! `ExtractRun`, as the command line opens and writes them.

use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::PyDict;
use topomap::inputs::{self, InputOptions, Network, RobotSettings};
use topomap::io::dataset::detect;
use topomap::io::features;
use topomap::io::frames::Frames;
use topomap::{Backbone, ExtractRun, Precision};

use crate::arrays::owned;
use crate::errors::{from_anyhow, readable, value_error};
use crate::extract::PyExtractor;

/// The keyword arguments of `read_features` and `extract` that say how an input is read: the flags of the
/// command line's name.
struct Keywords<'a> {
    weights: Option<PathBuf>,
    backbone: Option<&'a str>,
    extractor: Option<PyRef<'a, PyExtractor>>,
    batch: usize,
    threads: Option<usize>,
    skip_bad: bool,
    reference: bool,
    precision: &'a str,
    robot: RobotSettings,
    dims: Option<usize>,
    labels: Vec<PathBuf>,
}

impl Keywords<'_> {
    /// The facade's options, checked with the command line's messages.
    fn options(&self) -> PyResult<InputOptions> {
        let precision: Precision = self
            .precision
            .parse()
            .map_err(|e: topomap::model::precision::UnknownPrecision| value_error(e.to_string()))?;
        let backbone = self
            .backbone
            .map(|b| b.parse::<Backbone>().map_err(value_error))
            .transpose()?;
        for path in self.weights.iter().chain(&self.labels) {
            readable(path)?;
        }
        Ok(InputOptions {
            weights: self.weights.clone(),
            backbone,
            batch: self.batch,
            threads: self.threads,
            skip_bad: self.skip_bad,
            reference_cnn: self.reference,
            precision,
            robot: self.robot.options(self.skip_bad).map_err(from_anyhow)?,
            dims: self.dims,
            labels: self.labels.clone(),
        })
    }
}

/// `labels`: one path, or a list of them.
fn label_paths(labels: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<PathBuf>> {
    match labels {
        None => Ok(Vec::new()),
        Some(l) if l.is_instance_of::<pyo3::types::PyString>() || l.hasattr("__fspath__")? => {
            Ok(vec![l.extract()?])
        }
        Some(l) => l.extract(),
    }
}

/// The frames as the dict `read_features` returns.
fn frames_dict<'py>(
    py: Python<'py>,
    f: Frames,
    path: &std::path::Path,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let n = f.len();
    d.set_item("features", owned(py, f.features, n, f.feature_dims))?;
    d.set_item("positions", owned(py, f.positions, n, f.position_dims))?;
    d.set_item("images", f.images)?;
    d.set_item("labels", f.labels)?;
    d.set_item("feature_names", f.feature_names)?;
    d.set_item("provenance", f.provenance.map(|p| p.to_json()))?;
    d.set_item("path", path.display().to_string())?;
    Ok(d)
}

/// The frames of any input the command line reads, as a dict: `features` (N, m) float32, `positions` (N, dims)
/// float64, `images` (list of N names, empty strings where unknown), `labels` ({column: list of N str}: `room`,
/// `place`, `label` where the input has them, "" for a frame of robot data in no interval of its `labels`
/// file; also `t` and `yaw` for robot data) and `feature_names` (a table's feature columns; empty for network
/// features), `provenance` (what made the features, as JSON text, or None where the file does not say; give
/// it to `Map` and `PlaceModel.train` so that their files record it as the command line's do), and `path`
/// (the path as given, which `Map.feed` records).
///
/// A feature file or feature table is read as it is. An input of images (a COLD folder, an image manifest, a
/// ROS 1 or ROS 2 bag, an MCAP file, a TUM, KITTI or EuRoC sequence, a folder of images with `trajectory`) is
/// run through the network, as `topomap extract` runs it: `extractor` (an `Extractor`) or the `weights` file
/// (with `backbone`, `reference`, `precision`, `threads`), `batch`, `skip_bad`; for robot data
/// `image_topic`, `pose_topic`, `pose_frames`, `max_pose_gap`, `every`, `start`, `end`, `min_distance`,
/// `trajectory`, `dims` and `labels` (a labels file, or one per robot input) are the flags of the same
/// names. Releases the GIL while it reads and extracts.
#[pyfunction]
#[pyo3(signature = (
    path, *, weights = None, backbone = None, extractor = None, batch = 8, threads = None, skip_bad = false,
    reference = false, precision = "fp32", image_topic = None, pose_topic = None,
    pose_frames = "odom,base_link", max_pose_gap = 0.5, every = 1, start = None, end = None,
    min_distance = 0.0, trajectory = None, dims = None, labels = None
))]
#[allow(clippy::too_many_arguments)]
pub fn read_features<'py>(
    py: Python<'py>,
    path: PathBuf,
    weights: Option<PathBuf>,
    backbone: Option<&str>,
    extractor: Option<PyRef<'py, PyExtractor>>,
    batch: usize,
    threads: Option<usize>,
    skip_bad: bool,
    reference: bool,
    precision: &str,
    image_topic: Option<String>,
    pose_topic: Option<String>,
    pose_frames: &str,
    max_pose_gap: f64,
    every: u64,
    start: Option<f64>,
    end: Option<f64>,
    min_distance: f64,
    trajectory: Option<PathBuf>,
    dims: Option<usize>,
    labels: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    readable(&path)?;
    let kw = Keywords {
        weights,
        backbone,
        extractor,
        batch,
        threads,
        skip_bad,
        reference,
        precision,
        robot: RobotSettings {
            image_topic,
            pose_topic,
            pose_frames: pose_frames.to_string(),
            max_pose_gap,
            every,
            start,
            end,
            min_distance,
            trajectory,
        },
        dims,
        labels: label_paths(labels)?,
    };
    let opts = kw.options()?;
    let kind = detect(&path, opts.robot.trajectory.is_some()).map_err(from_anyhow)?;
    if kind.has_images() && kw.weights.is_none() && kw.extractor.is_none() && kw.backbone.is_none()
    {
        return Err(value_error(format!(
            "{}: is a {}; its images need network features: give weights= or extractor=",
            path.display(),
            kind.name()
        )));
    }
    let net = kw.extractor.as_ref().map(|e| &e.net);
    let frames = py
        .detach(|| {
            let network = net.map_or_else(Network::default, Network::given);
            inputs::load_all(std::slice::from_ref(&path), &opts, &network).map(|mut f| f.remove(0))
        })
        .map_err(from_anyhow)?;
    frames_dict(py, frames, &path)
}

/// Extracts the features of every image of `input` to the feature file `output`, as `topomap extract --input
/// INPUT --output OUTPUT` does (the same file, byte for byte, for the same options), and returns its frames as
/// `read_features` does. `input` is any input of images `topomap extract` takes; the keyword arguments are
/// those of `read_features`, and `resume` continues an unfinished extraction (an interrupted `topomap
/// extract`'s file) as `--resume` does. Bad input raises ValueError with the command line's message. Releases
/// the GIL while it extracts.
#[pyfunction]
#[pyo3(signature = (
    input, output, *, resume = None, weights = None, backbone = None, extractor = None, batch = 8,
    threads = None, skip_bad = false, reference = false, precision = "fp32", image_topic = None,
    pose_topic = None, pose_frames = "odom,base_link", max_pose_gap = 0.5, every = 1, start = None,
    end = None, min_distance = 0.0, trajectory = None, dims = None, labels = None
))]
#[allow(clippy::too_many_arguments)]
pub fn extract<'py>(
    py: Python<'py>,
    input: PathBuf,
    output: PathBuf,
    resume: Option<PathBuf>,
    weights: Option<PathBuf>,
    backbone: Option<&str>,
    extractor: Option<PyRef<'py, PyExtractor>>,
    batch: usize,
    threads: Option<usize>,
    skip_bad: bool,
    reference: bool,
    precision: &str,
    image_topic: Option<String>,
    pose_topic: Option<String>,
    pose_frames: &str,
    max_pose_gap: f64,
    every: u64,
    start: Option<f64>,
    end: Option<f64>,
    min_distance: f64,
    trajectory: Option<PathBuf>,
    dims: Option<usize>,
    labels: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    if !input.is_dir() {
        readable(&input)?;
    }
    let kw = Keywords {
        weights,
        backbone,
        extractor,
        batch,
        threads,
        skip_bad,
        reference,
        precision,
        robot: RobotSettings {
            image_topic,
            pose_topic,
            pose_frames: pose_frames.to_string(),
            max_pose_gap,
            every,
            start,
            end,
            min_distance,
            trajectory,
        },
        dims,
        labels: label_paths(labels)?,
    };
    let opts = kw.options()?;
    let net = kw.extractor.as_ref().map(|e| &e.net);
    let frames = py
        .detach(|| -> anyhow::Result<Frames> {
            if !opts.kind(&input)?.has_images() {
                return Err(topomap::io::bad_input!(
                    "{}: not an image dataset (a COLD sequence folder, a CSV manifest with an `image` column, or robot data)",
                    input.display()
                ));
            }
            let run = ExtractRun::new(input.clone(), output.clone(), resume, &opts.files())?;
            let network = net.map_or_else(Network::default, Network::given);
            let source = inputs::open_all(std::slice::from_ref(&input), &opts, &network)?.remove(0);
            run.run(source, &mut ())?;
            features::load(&output)
        })
        .map_err(from_anyhow)?;
    frames_dict(py, frames, &output)
}
