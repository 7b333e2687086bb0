//! `topomap extract`: GoogLeNet features of every image of a dataset, to a feature file.

use std::path::PathBuf;

use anyhow::Result;

use crate::inputs::{self, InputArgs};
use topomap_io::{bad_input, features, status};

/// Extract GoogLeNet's 1024-d features of every image of a dataset or robot recording.
///
/// DATASET is a COLD sequence folder (std_cam/*.jpeg, positions from the file names, labels from
/// localization/places.lst when present), a CSV manifest `image,x,y[,z][,t][,yaw][,room|place|label]` with image
/// paths relative to it (or `image,t` with --trajectory FILE), or robot data: a ROS 1 `.bag`, a ROS 2 bag
/// (folder with metadata.yaml, or one `.mcap` / `.db3` file), a TUM RGB-D folder, a KITTI sequence, or a folder
/// of timestamp-named images with --trajectory FILE. Each image of robot data is placed at its stamp on the
/// poses (interpolated); `topomap info DATASET` shows which topics are used. The output holds features,
/// positions, labels and image names (stamps and yaws as the columns `t`, `yaw`); `topomap map --input` reads
/// it.
///
/// Example: topomap extract --input COLD/freiburg/seq1_cloudy1 --weights googlenet.safetensors -o fr1.safetensors
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The image dataset.
    #[arg(long, short, value_name = "DATASET")]
    pub input: PathBuf,
    /// The feature file to write (atomically).
    #[arg(long, short, value_name = "FILE")]
    pub output: PathBuf,
    /// Threads for the network, 1 to 256 [default: all cores].
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub inputs: InputArgs,
}

pub fn run(args: Args) -> Result<()> {
    if let Some(t) = args.threads {
        crate::flags::set_threads(t)?;
    }
    if !args.inputs.kind(&args.input)?.has_images() {
        return Err(bad_input!(
            "{}: not an image dataset (a COLD sequence folder, a CSV manifest with an `image` column, or robot data)",
            args.input.display()
        ));
    }
    let mut inputs: Vec<&std::path::Path> = vec![&args.input];
    inputs.extend(args.inputs.weights.as_deref());
    inputs.extend(args.inputs.trajectory.as_deref());
    topomap_io::atomic::check_not_an_input(&args.output, "--output", &inputs)?;
    topomap_io::atomic::check_writable(&args.output)?;
    let start = std::time::Instant::now();
    let frames = inputs::load_all(std::slice::from_ref(&args.input), &args.inputs)?.remove(0);
    features::save(&frames, &args.output)?;
    let secs = start.elapsed().as_secs_f64();
    status!(
        "{} images in {secs:.1} s ({:.1} images/s) -> {}",
        frames.len(),
        frames.len() as f64 / secs,
        args.output.display()
    );
    Ok(())
}
