//! The flags of every command that reads inputs, resolved once into the facade's
//! [`InputOptions`](topomap::inputs::InputOptions); the inputs are opened by [`topomap::inputs`] by what each
//! path is: a feature table, a feature file, an image dataset, or robot data (a ROS 1 or ROS 2 bag, a TUM RGB-D,
//! KITTI or EuRoC folder, a folder of images with `--trajectory`), whose features are extracted on the fly with
//! `--weights`.

use std::path::{Path, PathBuf};

use anyhow::Result;

use topomap::inputs::{InputOptions, RobotSettings};
use topomap::io::dataset::{InputKind, ReadOptions};
use topomap::io::features::Precision;
use topomap::io::frames::Frames;
use topomap::io::source::Source;
use topomap::io::{bad_input, robot};
use topomap::model::Backbone;

pub use topomap::inputs::{load, Network};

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
    /// How the fast path stores the network's convolution weights (EfficientNet-Lite0's pointwise ones): fp32,
    /// or bf16 (half the memory and the bytes each pass reads, and twice the products an instruction on a CPU
    /// with AVX512_BF16; features within a cosine of 0.999 of fp32's, which they combine with).
    #[arg(long, value_name = "fp32|bf16", default_value = "fp32")]
    pub precision: Precision,
    #[command(flatten)]
    pub robot: RobotArgs,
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
    /// Robot data: label each image by the interval of this CSV its time falls in, as the columns a COLD table
    /// has: header `start,end,place[,room]` (seconds into the recording, as --start and --end count them) or
    /// `start_ns,end_ns,place[,room]` (the images' stamps in nanoseconds); an interval holds start <= t < end.
    /// An image in no interval is unlabelled: its labels are empty, and train-places, classify and the
    /// experiments leave it out. Repeat to give each robot input its own file, in order.
    #[arg(long, value_name = "FILE")]
    pub labels: Vec<PathBuf>,
}

impl InputArgs {
    /// The facade's options from these flags, checked.
    pub fn options(&self) -> Result<InputOptions> {
        Ok(InputOptions {
            weights: self.weights.clone(),
            backbone: self.backbone,
            batch: self.batch,
            threads: self.threads,
            skip_bad: self.skip_bad,
            reference_cnn: self.reference_cnn,
            precision: self.precision,
            robot: self.robot_options()?,
            dims: self.robot.dims.map(usize::from),
            labels: self.robot.labels.clone(),
        })
    }

    /// What `path` is, given these flags.
    pub fn kind(&self, path: &Path) -> Result<InputKind> {
        self.robot.kind(path)
    }

    /// Bad input if `--labels` was given to `command`, which has no use for labels: a map holds none.
    pub fn refuse_labels(&self, command: &str) -> Result<()> {
        match self.robot.labels.first() {
            Some(file) => Err(bad_input!(
                "--labels {}: `{command}` does not use labels (extract records them, and train-places, \
                 classify, view, export, plot and the experiments read them)",
                file.display()
            )),
            None => Ok(()),
        }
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
        topomap::io::dataset::detect(path, self.trajectory.is_some())
    }

    /// The flags as the facade takes them.
    pub fn settings(&self) -> RobotSettings {
        RobotSettings {
            image_topic: self.image_topic.clone(),
            pose_topic: self.pose_topic.clone(),
            pose_frames: self.pose_frames.clone(),
            max_pose_gap: self.max_pose_gap,
            every: self.every,
            start: self.start,
            end: self.end,
            min_distance: self.min_distance,
            trajectory: self.trajectory.clone(),
        }
    }

    /// The robot readers' options from the flags; bad messages are skipped and counted with `skip_bad`.
    pub fn robot_options(&self, skip_bad: bool) -> Result<robot::Options> {
        self.settings().options(skip_bad)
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

/// Opens every input in order, as streams (see [`topomap::inputs::open_all`]).
pub fn open_all<'a>(
    paths: &[PathBuf],
    args: &InputArgs,
    net: &'a Network<'a>,
) -> Result<Vec<Source<'a>>> {
    topomap::inputs::open_all(paths, &args.options()?, net)
}

/// Reads every input in order, whole, with a progress bar over the images extracted.
pub fn load_all(paths: &[PathBuf], args: &InputArgs) -> Result<Vec<Frames>> {
    topomap::inputs::load_all(paths, &args.options()?, &Network::default())
}
