//! `topomap extract`: GoogLeNet features of every image of a dataset, to a feature file.

use std::path::{Path, PathBuf};

use anyhow::Result;
use topomap::io::{bad_input, status};
use topomap::run::Terminal;
use topomap::ExtractRun;

use crate::inputs::{self, InputArgs};

/// Extract GoogLeNet's 1024-d features of every image of a dataset or robot recording (EfficientNet-Lite0's
/// 1280-d ones with its weights).
///
/// DATASET is a COLD sequence folder (std_cam/*.jpeg, positions from the file names, labels from
/// localization/places.lst when present), a CSV manifest `image,x,y[,z][,t][,yaw][,room|place|label]` with image
/// paths relative to it (or `image,t` with --trajectory FILE), or robot data: a ROS 1 `.bag`, a ROS 2 bag
/// (folder with metadata.yaml, or one `.mcap` / `.db3` file), a TUM RGB-D folder, a KITTI sequence, or a folder
/// of timestamp-named images with --trajectory FILE. Each image of robot data is placed at its stamp on the
/// poses (interpolated); `topomap info DATASET` shows which topics are used. The output holds features,
/// positions, labels and image names (stamps and yaws as the columns `t`, `yaw`; with --labels FILE, robot
/// data's place and room by recording time, empty for an image in no interval); `topomap map --input` reads
/// it.
///
/// Ctrl-C stops after the current chunk of images and writes what was extracted (exit code 130); `--resume`
/// continues it without extracting those images again.
///
/// Example: topomap extract --input COLD/freiburg/seq1_cloudy1 --weights googlenet.safetensors -o fr1.safetensors
///
/// Example: topomap extract -i run.bag -o run.safetensors --resume run.safetensors    (after Ctrl-C)
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The image dataset.
    #[arg(long, short, value_name = "DATASET")]
    pub input: PathBuf,
    /// The feature file to write (atomically).
    #[arg(long, short, value_name = "FILE")]
    pub output: PathBuf,
    /// Continue the unfinished extraction in this feature file (written when Ctrl-C stopped `extract`) from
    /// where it stopped, given the same dataset; it may be --output.
    #[arg(long, value_name = "FILE")]
    pub resume: Option<PathBuf>,
    #[command(flatten)]
    pub inputs: InputArgs,
}

pub fn run(args: Args) -> Result<()> {
    if !args.inputs.kind(&args.input)?.has_images() {
        return Err(bad_input!(
            "{}: not an image dataset (a COLD sequence folder, a CSV manifest with an `image` column, or robot data)",
            args.input.display()
        ));
    }
    let mut also_read: Vec<&Path> = Vec::new();
    also_read.extend(args.inputs.weights.as_deref());
    also_read.extend(args.inputs.robot.trajectory.as_deref());
    also_read.extend(args.inputs.robot.labels.iter().map(|p| p.as_path()));
    let run = ExtractRun::new(
        args.input.clone(),
        args.output.clone(),
        args.resume.clone(),
        &also_read,
    )?;
    let start = std::time::Instant::now();
    let net = inputs::Network::default();
    let source = inputs::open_all(std::slice::from_ref(&args.input), &args.inputs, &net)?.remove(0);
    let done = run.run(source, &mut Terminal::new("extracting")?)?;
    let secs = start.elapsed().as_secs_f64();
    status!(
        "{} images in {secs:.1} s ({:.1} images/s) -> {}",
        done.frames,
        done.frames as f64 / secs,
        args.output.display()
    );
    Ok(())
}
