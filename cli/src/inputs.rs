//! Reading any input the command line accepts into [`Frames`](topomap::io::frames::Frames), chosen by what the path is
//! ([`dataset::detect`](topomap::io::dataset::detect)): a feature table (CSV with feature columns), an extracted feature file
//! (`.safetensors`), an image dataset (a COLD sequence folder or a CSV manifest of images), or robot data (a
//! ROS 1 or ROS 2 bag, a TUM RGB-D or KITTI folder, a folder of images with `--trajectory`), whose features
//! are extracted on the fly with `--weights`.

use std::path::{Path, PathBuf};

use anyhow::Result;

use topomap::io::dataset::{self, InputKind, ReadOptions};
use topomap::io::features::{self, ExtractOptions, Extractor, Precision};
use topomap::io::frames::{self, Frames};
use topomap::io::source::Source;
use topomap::io::{bad_input, paths, progress, provenance, robot};
use topomap::model::Backbone;

/// Flags of every command that reads inputs: how to get features out of image datasets.
#[derive(Debug, Clone, clap::Args)]
pub struct InputArgs {
    /// Network weights for image datasets: GoogLeNet's (safetensors with torchvision's keys) or
    /// EfficientNet-Lite0's (its checkpoint's keys), told apart by their keys; see `topomap weights`
    /// [default: the GoogLeNet file `topomap weights download` writes, if present].
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// The network for image datasets: googlenet or efficientnet-lite0 [default: the one --weights holds,
    /// else googlenet]; without --weights, its file in the data folder (`topomap weights` says where). A
    /// feature file or map of the other network's features is refused.
    #[arg(long, value_name = "NAME")]
    pub backbone: Option<Backbone>,
    /// Images per network batch, 1 to 1024: the threads decode a batch's images side by side, then run the
    /// network on it together.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Threads for the network, 1 to 256 [default: all cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Skip images that cannot be read or decoded (counted in a summary line) instead of stopping.
    #[arg(long)]
    pub skip_bad: bool,
    /// Run the plain candle network (GoogLeNet's or EfficientNet-Lite0's readable reference, which its fast path
    /// is tested against) instead of the fast path; same features within float rounding, several times slower.
    #[arg(long)]
    pub reference_cnn: bool,
    /// How the fast path stores GoogLeNet's convolution weights: fp32, or bf16 (half the memory and the
    /// bytes each pass reads; features within a cosine of 0.999 of fp32's, which they combine with).
    #[arg(long, value_name = "fp32|bf16", default_value = "fp32")]
    pub precision: Precision,
    #[command(flatten)]
    pub robot: RobotArgs,
}

impl InputArgs {
    /// The weights and extraction options, or a clear error when no weights can be found.
    pub fn extract_options(&self, dataset: &Path) -> Result<(PathBuf, ExtractOptions)> {
        topomap::limits::check("--batch", self.batch, topomap::limits::BATCH)?;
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
}

/// Flags of every command that reads robot data: which topics, how images are placed on the poses.
#[derive(Debug, Clone, clap::Args)]
pub struct RobotArgs {
    /// The image topic of a bag [default: its one topic of an image type].
    #[arg(long, value_name = "TOPIC")]
    pub image_topic: Option<String>,
    /// The pose topic of a bag, or `/tf` for the transforms [default: its one topic of a pose type
    /// (Odometry, PoseStamped, PoseWithCovarianceStamped), else /tf if it has it].
    #[arg(long, value_name = "TOPIC")]
    pub pose_topic: Option<String>,
    /// With /tf: the robot's pose is that of frame CHILD in frame PARENT.
    #[arg(long, value_name = "PARENT,CHILD", default_value = "odom,base_link")]
    pub pose_frames: String,
    /// Skip images whose two bracketing pose samples are more than this many seconds apart.
    #[arg(long, value_name = "SECONDS", default_value_t = 0.5)]
    pub max_pose_gap: f64,
    /// Robot data: keep every N-th image only (by its place among the input's images, counted from 0).
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub every: u64,
    /// Robot data: leave out the images stamped less than this many seconds into the recording (after a bag's
    /// earliest log time, a dataset's first image).
    #[arg(long, value_name = "SECONDS")]
    pub start: Option<f64>,
    /// Robot data: leave out the images stamped more than this many seconds into the recording.
    #[arg(long, value_name = "SECONDS")]
    pub end: Option<f64>,
    /// Robot data: leave out the images placed less than this many metres from the last one kept.
    #[arg(long, value_name = "METRES", default_value_t = 0.0)]
    pub min_distance: f64,
    /// A trajectory file (TUM's `t tx ty tz qx qy qz qw` lines or an ASL CSV; KITTI poses for a KITTI sequence) placing the
    /// images of a folder of timestamp-named images, of a manifest with a `t` column and no `x`, `y`, or
    /// replacing a dataset's own (groundtruth.txt, poses.txt).
    #[arg(long, value_name = "FILE")]
    pub trajectory: Option<PathBuf>,
    /// Position dimensions: 2 for (x, y), 3 for (x, y, z) [default: 2; a manifest with x, y columns: 3 if it
    /// has a `z` column].
    #[arg(long, value_name = "2|3", value_parser = clap::value_parser!(u8).range(2..=3))]
    pub dims: Option<u8>,
}

impl InputArgs {
    /// What `path` is, given these flags.
    pub fn kind(&self, path: &Path) -> Result<InputKind> {
        self.robot.kind(path)
    }

    /// The robot readers' options from the flags.
    pub fn robot_options(&self) -> Result<robot::Options> {
        self.robot.robot_options(self.skip_bad)
    }

    /// How to read an image dataset (a manifest placed on `--trajectory`, `--dims`).
    pub fn read_options(&self) -> Result<ReadOptions> {
        self.robot.read_options()
    }
}

impl RobotArgs {
    /// What `path` is, given these flags.
    pub fn kind(&self, path: &Path) -> Result<InputKind> {
        dataset::detect(path, self.trajectory.is_some())
    }

    /// The robot readers' options from the flags; bad messages are skipped and counted with `skip_bad`.
    pub fn robot_options(&self, skip_bad: bool) -> Result<robot::Options> {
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

    /// How to read an image dataset (a manifest placed on `--trajectory`, `--dims`).
    pub fn read_options(&self) -> Result<ReadOptions> {
        let robot = self.robot_options(false)?;
        Ok(ReadOptions {
            trajectory: robot.trajectory,
            max_pose_gap: robot.max_pose_gap,
            dims: self.dims.map(usize::from),
        })
    }
}

/// The network an input of images needs, loaded once for all inputs of a command.
#[derive(Default)]
pub struct Network(std::cell::OnceCell<Extractor>);

impl Network {
    fn get(&self, weights: &Path, args: &InputArgs) -> Result<&Extractor> {
        if self.0.get().is_none() {
            let mut net = features::load_extractor(weights, args.reference_cnn, args.precision)?;
            if let Some(threads) = args.threads {
                net = net.with_threads(threads).map_err(anyhow::Error::new)?;
            }
            let _ = self.0.set(net);
        }
        Ok(self.0.get().expect("set above"))
    }
}

/// Opens every input in order, as streams: feature tables and files are read whole, image datasets and robot
/// data are listed (and a bag's poses read) so that a bad file fails before any work; their images are read
/// and extracted as the streams are. The network is loaded into `net` only when an input of images needs it.
pub fn open_all<'a>(
    paths: &[PathBuf],
    args: &InputArgs,
    net: &'a Network,
) -> Result<Vec<Source<'a>>> {
    if let Some(t) = args.threads {
        topomap::limits::check("--threads", t, topomap::limits::THREADS)?;
    }
    paths
        .iter()
        .map(|path| {
            let kind = args.kind(path)?;
            if !kind.has_images() {
                let frames = read_features(path, kind)?;
                if let (Some(asked), Some(made)) = (args.backbone, &frames.provenance) {
                    provenance::check_backbone(&path.display().to_string(), made, asked)?;
                }
                return Ok(Source::loaded(frames));
            }
            // Flags and layout first: a bad flag or a folder that is no dataset fails before the network loads.
            let robot_opts = args.robot_options()?;
            let data = match kind {
                InputKind::ColdFolder | InputKind::Manifest => {
                    Some(dataset::read_with(path, &args.read_options()?)?)
                }
                _ => None,
            };
            let (weights, opts) = args.extract_options(path)?;
            let net = net.get(&weights, args)?;
            match data {
                Some(data) => Ok(Source::dataset(net, data, opts)),
                None => {
                    let dims = args.robot.dims.map_or(2, usize::from);
                    Source::robot(net, path, &robot_opts, opts, dims)
                }
            }
        })
        .collect()
}

/// Reads every input in order, whole (see [`open_all`]), with a progress bar over the images extracted.
pub fn load_all(paths: &[PathBuf], args: &InputArgs) -> Result<Vec<Frames>> {
    let net = Network::default();
    let sources = open_all(paths, args, &net)?;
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

/// Reads frames from a feature table (`.csv`) or a feature file (`.safetensors`).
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
