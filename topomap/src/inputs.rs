//! Every input a front end accepts, opened as a [`Source`](topomap_io::source::Source) by what its path is
//! ([`dataset::detect`](topomap_io::dataset::detect)): a feature table (CSV with feature columns), a feature file
//! (`.safetensors`), an image dataset (a COLD sequence folder or a CSV manifest of images), or robot data (a ROS 1
//! or ROS 2 bag, an MCAP file, a TUM RGB-D, KITTI or EuRoC sequence, a folder of images with a trajectory), whose
//! features are extracted as the source is read. The command line and the Python module both open their inputs
//! here, with the options resolved once into an [`InputOptions`](crate::inputs::InputOptions).
//!
//! ```
//! use topomap::inputs::{self, InputOptions, Network};
//! # fn main() -> anyhow::Result<()> {
//! # let dir = tempfile::tempdir()?;
//! # let walk = dir.path().join("walk.csv");
//! # std::fs::write(&walk, "x,y,f0,f1\n0,0,1,0\n0.5,0,1,1\n2,0,0,1\n")?;
//! let opts = InputOptions::default();      // weights, batch, threads, robot topics, --every, labels, …
//! let net = Network::default();            // the network is loaded once, when an input of images needs it
//! let frames = inputs::load_all(&[walk], &opts, &net)?.remove(0);
//! assert_eq!(frames.len(), 3);
//! # Ok(())
//! # }
//! ```

use std::path::{Path, PathBuf};

use anyhow::Result;
use topomap_io::dataset::{self, InputKind, ReadOptions};
use topomap_io::features::{self, ExtractOptions, Extractor, Precision};
use topomap_io::frames::{self, Frames};
use topomap_io::labels::Labels;
use topomap_io::source::Source;
use topomap_io::{bad_input, paths, progress, provenance, robot};
use topomap_model::Backbone;

/// How inputs are read: the network for inputs of images, and how robot data is placed and subsampled.
#[derive(Debug, Clone, PartialEq)]
pub struct InputOptions {
    /// The network's weights file; `None`: the default file of `backbone` in the data folder.
    pub weights: Option<PathBuf>,
    /// The network asked for; a weights file or feature file of another is refused.
    pub backbone: Option<Backbone>,
    /// Images per network batch (1 to 1024).
    pub batch: usize,
    /// Threads for the network (1 to 256); `None`: all cores.
    pub threads: Option<usize>,
    /// Skip images that do not decode and read damaged recordings for what they hold, instead of stopping.
    pub skip_bad: bool,
    /// Run the plain candle network instead of the fast path.
    pub reference_cnn: bool,
    /// How the fast path stores its weights.
    pub precision: Precision,
    /// How robot data is read (its `skip_bad` is this struct's).
    pub robot: robot::Options,
    /// Position dimensions of robot data and manifests: `None` for the input's own (2 for robot data).
    pub dims: Option<usize>,
    /// Labels files of robot data by recording time: one for every robot input, or one for each in order.
    pub labels: Vec<PathBuf>,
}

impl Default for InputOptions {
    fn default() -> Self {
        InputOptions {
            weights: None,
            backbone: None,
            batch: ExtractOptions::default().batch,
            threads: None,
            skip_bad: false,
            reference_cnn: false,
            precision: Precision::F32,
            robot: robot::Options::default(),
            dims: None,
            labels: Vec::new(),
        }
    }
}

/// What a front end says of robot data, as given: checked and resolved by [`RobotSettings::options`].
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSettings {
    /// The image topic of a bag.
    pub image_topic: Option<String>,
    /// The pose topic of a bag, or `/tf`.
    pub pose_topic: Option<String>,
    /// `PARENT,CHILD`: with `/tf`, the pose of CHILD in PARENT.
    pub pose_frames: String,
    /// Seconds between the two pose samples around an image beyond which it is left out.
    pub max_pose_gap: f64,
    /// Keep every N-th image.
    pub every: u64,
    /// Seconds into the recording before which images are left out.
    pub start: Option<f64>,
    /// Seconds into the recording after which images are left out.
    pub end: Option<f64>,
    /// Metres an image must lie from the last one kept.
    pub min_distance: f64,
    /// A trajectory file placing the images.
    pub trajectory: Option<PathBuf>,
}

impl Default for RobotSettings {
    fn default() -> Self {
        RobotSettings {
            image_topic: None,
            pose_topic: None,
            pose_frames: "odom,base_link".into(),
            max_pose_gap: 0.5,
            every: 1,
            start: None,
            end: None,
            min_distance: 0.0,
            trajectory: None,
        }
    }
}

impl RobotSettings {
    /// The robot readers' options, every value checked (bad input naming the flag); bad messages are skipped
    /// and counted with `skip_bad`.
    pub fn options(&self, skip_bad: bool) -> Result<robot::Options> {
        if !(self.max_pose_gap.is_finite() && self.max_pose_gap > 0.0) {
            return Err(bad_input!(
                "--max-pose-gap must be a positive number of seconds, not {}",
                self.max_pose_gap
            ));
        }
        let frames = match self
            .pose_frames
            .split(',')
            .map(str::trim)
            .collect::<Vec<_>>()[..]
        {
            [parent, child] if !parent.is_empty() && !child.is_empty() => {
                (parent.to_string(), child.to_string())
            }
            _ => {
                return Err(bad_input!(
                    "--pose-frames must be PARENT,CHILD (e.g. odom,base_link), not {:?}",
                    self.pose_frames
                ))
            }
        };
        if self.every == 0 {
            return Err(bad_input!("--every must be 1 or more, not 0"));
        }
        for (flag, v) in [("--start", self.start), ("--end", self.end)] {
            if v.is_some_and(|v| !v.is_finite()) {
                return Err(bad_input!(
                    "{flag} must be a number of seconds, not {}",
                    v.unwrap_or(0.0)
                ));
            }
        }
        if !(self.min_distance.is_finite() && self.min_distance >= 0.0) {
            return Err(bad_input!(
                "--min-distance must be a number of metres, 0 or more, not {}",
                self.min_distance
            ));
        }
        if let (Some(s), Some(e)) = (self.start, self.end) {
            if s > e {
                return Err(bad_input!(
                    "--start {s} is after --end {e}: no image would be kept"
                ));
            }
        }
        Ok(robot::Options {
            subsample: robot::Subsample {
                every: self.every,
                start: self.start,
                end: self.end,
                min_distance: self.min_distance,
            },
            image_topic: self.image_topic.clone(),
            pose_topic: self.pose_topic.clone(),
            tf_frames: frames,
            max_pose_gap: self.max_pose_gap,
            skip_bad,
            trajectory: self.trajectory.clone(),
        })
    }
}

impl InputOptions {
    /// What `path` is, given these options.
    pub fn kind(&self, path: &Path) -> Result<InputKind> {
        dataset::detect(path, self.robot.trajectory.is_some())
    }

    /// How to read an image dataset (a manifest placed on the trajectory, the dimensions).
    pub fn read_options(&self) -> ReadOptions {
        ReadOptions {
            trajectory: self.robot.trajectory.clone(),
            max_pose_gap: self.robot.max_pose_gap,
            dims: self.dims,
        }
    }

    /// The weights and extraction options for the inputs of images at `dataset`, or a clear error when no
    /// weights can be found.
    pub fn extract_options(&self, dataset: &Path) -> Result<(PathBuf, ExtractOptions)> {
        crate::limits::check("--batch", self.batch, crate::limits::BATCH)?;
        let (weights, _) = paths::resolve_weights(
            self.weights.as_deref(),
            self.backbone,
            &format!("{}: an image dataset", dataset.display()),
        )?;
        Ok((
            weights,
            ExtractOptions {
                batch: self.batch,
                skip_bad: self.skip_bad,
            },
        ))
    }

    /// Every file these options read besides the inputs (weights, trajectory, labels), to keep an output from
    /// replacing one.
    pub fn files(&self) -> Vec<&Path> {
        let mut files: Vec<&Path> = Vec::new();
        files.extend(self.weights.as_deref());
        files.extend(self.robot.trajectory.as_deref());
        files.extend(self.labels.iter().map(PathBuf::as_path));
        files
    }
}

/// The labels file of each input of `paths` (robot data only), read: `labels` holds one file for every robot
/// input, or one for each in order; `trajectory` says whether a trajectory file is given (which makes a folder of
/// images robot data).
pub fn labels_for(
    paths: &[PathBuf],
    labels: &[PathBuf],
    trajectory: bool,
) -> Result<Vec<Option<Labels>>> {
    if labels.is_empty() {
        return Ok(vec![None; paths.len()]);
    }
    let kinds = paths
        .iter()
        .map(|p| dataset::detect(p, trajectory))
        .collect::<Result<Vec<_>>>()?;
    let robot = kinds.iter().filter(|k| k.is_robot()).count();
    if robot == 0 {
        return Err(bad_input!(
            "--labels {}: labels by recording time are for robot data, and no input is (feature tables, feature files and image datasets carry labels of their own)",
            labels[0].display()
        ));
    }
    if labels.len() != 1 && labels.len() != robot {
        return Err(bad_input!(
            "{} --labels files for {robot} inputs of robot data: give one for all of them, or one for each in order",
            labels.len()
        ));
    }
    let read = labels
        .iter()
        .map(|p| Labels::read(p))
        .collect::<Result<Vec<_>>>()?;
    let mut next = 0;
    Ok(kinds
        .iter()
        .map(|k| {
            k.is_robot().then(|| {
                let l = read[next.min(read.len() - 1)].clone();
                next += 1;
                l
            })
        })
        .collect())
}

/// The network inputs of images need, loaded once for all inputs of a command (or given).
#[derive(Default)]
pub struct Network<'a> {
    loaded: std::cell::OnceCell<Extractor>,
    given: Option<&'a Extractor>,
}

impl<'a> Network<'a> {
    /// A network already loaded: inputs of images go through it, whatever the options' weights say.
    pub fn given(net: &'a Extractor) -> Network<'a> {
        Network {
            loaded: std::cell::OnceCell::new(),
            given: Some(net),
        }
    }

    /// Whether the network is given (then no weights need be found).
    pub fn is_given(&self) -> bool {
        self.given.is_some()
    }

    fn get(&self, weights: &Path, opts: &InputOptions) -> Result<&Extractor> {
        if let Some(net) = self.given {
            return Ok(net);
        }
        if self.loaded.get().is_none() {
            let mut net = features::load_extractor(weights, opts.reference_cnn, opts.precision)?;
            if let Some(threads) = opts.threads {
                net = net.with_threads(threads).map_err(anyhow::Error::new)?;
            }
            let _ = self.loaded.set(net);
        }
        Ok(self.loaded.get().expect("set above"))
    }
}

/// Opens every input in order, as streams: feature tables and files are read whole, image datasets and robot
/// data are listed (and a bag's poses read) so that a bad file fails before any work; their images are read
/// and extracted as the streams are. The network is loaded into `net` only when an input of images needs it.
pub fn open_all<'a>(
    paths: &[PathBuf],
    opts: &InputOptions,
    net: &'a Network<'a>,
) -> Result<Vec<Source<'a>>> {
    if let Some(t) = opts.threads {
        crate::limits::check("--threads", t, crate::limits::THREADS)?;
    }
    if let Some(d) = opts.dims {
        if !(2..=3).contains(&d) {
            return Err(bad_input!("--dims must be 2 or 3, not {d}"));
        }
    }
    let labels = labels_for(paths, &opts.labels, opts.robot.trajectory.is_some())?;
    paths
        .iter()
        .zip(labels)
        .map(|(path, labels)| {
            let kind = opts.kind(path)?;
            if !kind.has_images() {
                let frames = read_features(path, kind)?;
                if let (Some(asked), Some(made)) = (opts.backbone, &frames.provenance) {
                    provenance::check_backbone(&path.display().to_string(), made, asked)?;
                }
                return Ok(Source::loaded(frames));
            }
            let mut robot_opts = opts.robot.clone();
            robot_opts.skip_bad = opts.skip_bad;
            // The layout first: a folder that is no dataset fails before the network loads.
            let data = match kind {
                InputKind::ColdFolder | InputKind::Manifest => {
                    Some(dataset::read_with(path, &opts.read_options())?)
                }
                _ => None,
            };
            let (weights, extract) = if net.is_given() {
                crate::limits::check("--batch", opts.batch, crate::limits::BATCH)?;
                let extract = ExtractOptions {
                    batch: opts.batch,
                    skip_bad: opts.skip_bad,
                };
                (PathBuf::new(), extract)
            } else {
                opts.extract_options(path)?
            };
            let net = net.get(&weights, opts)?;
            match data {
                Some(data) => Ok(Source::dataset(net, data, extract)),
                None => {
                    let dims = opts.dims.unwrap_or(2);
                    let source = Source::robot(net, path, &robot_opts, extract, dims)?;
                    match labels {
                        Some(labels) => source.with_labels(labels),
                        None => Ok(source),
                    }
                }
            }
        })
        .collect()
}

/// Reads every input in order, whole (see [`open_all`]), with a progress bar over the images extracted.
pub fn load_all(paths: &[PathBuf], opts: &InputOptions, net: &Network<'_>) -> Result<Vec<Frames>> {
    let sources = open_all(paths, opts, net)?;
    let images: usize = sources
        .iter()
        .filter(|s| s.extracts())
        .map(Source::items)
        .sum();
    let bar = progress::bar(images as u64, "extracting");
    let mut done = 0;
    let mut all = Vec::with_capacity(sources.len());
    for source in sources {
        let extracts = source.extracts();
        let items = source.items();
        all.push(source.collect(&|at| {
            if extracts {
                bar.set_position((done + at) as u64)
            }
        })?);
        if extracts {
            done += items;
        }
    }
    bar.finish_and_clear();
    Ok(all)
}

/// Reads frames from a feature table (`.csv`) or a feature file (`.safetensors`); inputs of images are refused,
/// naming what they need.
pub fn load(path: &Path) -> Result<Frames> {
    let kind = dataset::detect(path, false)?;
    if kind.has_images() {
        return Err(bad_input!(
            "{}: is a {}; its images need GoogLeNet features (--weights)",
            path.display(),
            kind.name()
        ));
    }
    read_features(path, kind)
}

fn read_features(path: &Path, kind: InputKind) -> Result<Frames> {
    match kind {
        InputKind::FeatureFile => features::load(path),
        _ => frames::read_table(path),
    }
}
