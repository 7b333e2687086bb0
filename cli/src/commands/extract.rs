//! `topomap extract`: GoogLeNet features of every image of a dataset, to a feature file.

use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::inputs::{self, InputArgs};
use topomap_io::frames::Frames;
use topomap_io::{bad_input, features, progress, signals, status};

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
    let mut inputs: Vec<&Path> = vec![&args.input];
    inputs.extend(args.inputs.weights.as_deref());
    inputs.extend(args.inputs.robot.trajectory.as_deref());
    topomap_io::atomic::check_not_an_input(&args.output, "--output", &inputs)?;
    topomap_io::atomic::check_writable(&args.output)?;
    let resumed = match &args.resume {
        Some(path) => Some(resumed(path, &args.input)?),
        None => None,
    };
    let start = std::time::Instant::now();
    let net = inputs::Network::default();
    let mut source =
        inputs::open_all(std::slice::from_ref(&args.input), &args.inputs, &net)?.remove(0);
    let (mut frames, first) = match resumed {
        Some((frames, partial)) => {
            if partial.items != source.items() {
                return Err(bad_input!(
                    "--resume {}: an extraction of {} images of {}, but {} has {}",
                    args.resume.as_deref().unwrap_or(Path::new("")).display(),
                    partial.items,
                    partial.input,
                    args.input.display(),
                    source.items()
                ));
            }
            source.skip_to(partial.reached)?;
            (frames, partial.reached)
        }
        None => (source.empty_frames(), 0),
    };
    signals::catch_ctrl_c()?;
    let bar = progress::bar(source.items() as u64, "extracting");
    bar.set_position(first as u64);
    let new_frames = frames.len();
    while let Some(chunk) = source.next_chunk()? {
        frames.append(chunk.frames);
        bar.set_position(source.position() as u64);
        if signals::interrupted() && source.position() < source.items() {
            bar.finish_and_clear();
            let partial = features::Partial {
                input: args.input.display().to_string(),
                items: source.items(),
                reached: source.position(),
            };
            features::save_partial(&frames, Some(&partial), &args.output)?;
            return Err(anyhow::Error::new(signals::Interrupted(format!(
                "interrupted after {} of {} images: the features so far are in {}; continue with the same command and --resume {}",
                partial.reached,
                partial.items,
                args.output.display(),
                topomap_io::error::shell_quote(&args.output.display().to_string())
            ))));
        }
    }
    bar.finish_and_clear();
    source.finish(first)?;
    features::save(&frames, &args.output)?;
    let secs = start.elapsed().as_secs_f64();
    let extracted = frames.len() - new_frames;
    status!(
        "{extracted} images in {secs:.1} s ({:.1} images/s) -> {}",
        extracted as f64 / secs,
        args.output.display()
    );
    Ok(())
}

/// The frames of the unfinished extraction at `path`, which must be one of `input`.
fn resumed(path: &Path, input: &Path) -> Result<(Frames, features::Partial)> {
    let (frames, partial) = features::load_partial(path)?;
    let Some(partial) = partial else {
        return Err(bad_input!(
            "--resume {}: a finished feature file; there is nothing to continue",
            path.display()
        ));
    };
    let name = |p: &Path| p.file_name().map(|n| n.to_os_string());
    if name(Path::new(&partial.input)) != name(input) {
        return Err(bad_input!(
            "--resume {}: an extraction of {}, not of {}",
            path.display(),
            partial.input,
            input.display()
        ));
    }
    Ok((frames, partial))
}
