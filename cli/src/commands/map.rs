//! `topomap map`: build (or continue) a topological map from inputs fed in the order given.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use topomap_mapper::{Map, Params};

use crate::flags::ParamArgs;
use crate::inputs;
use crate::inputs::InputArgs;
use topomap_io::error::bad;
use topomap_io::frames::{check_dims, Frames};
use topomap_io::mapfile::{Checkpoint, CheckpointInput};
use topomap_io::source::Source;
use topomap_io::{atomic, bad_input, mapfile, progress, provenance, signals, status};

/// Build a topological map from inputs fed in the order given.
///
/// Ctrl-C stops after the current step and writes the map so far (exit code 130); `--resume` continues it.
///
/// Example: topomap map --input freiburg_seq1_cloudy1.csv --input freiburg_seq2_cloudy1.csv --output fr.map
///
/// Example: topomap map -i seq1.csv -i seq2.csv -o fr.map --checkpoint-every 1000    (after a crash, add: --resume fr.map)
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Input frames: a feature table (CSV with x, y[, z] and feature columns), a feature file from `extract`,
    /// or an image dataset (with --weights). Repeat to feed several in order.
    #[arg(long = "input", short, required = true, value_name = "FILE")]
    pub inputs: Vec<PathBuf>,
    /// Continue this saved map instead of starting an empty one (its parameters are kept). A checkpoint
    /// (--checkpoint-every, Ctrl-C) continues where its run stopped, given the same inputs; it may be --output.
    #[arg(long, value_name = "MAP")]
    pub resume: Option<PathBuf>,
    /// Where to write the map (written atomically).
    #[arg(long, short, value_name = "MAP")]
    pub output: PathBuf,
    /// Also write the map to --output every N mapping steps, with the input position reached, so that a crashed
    /// run can be continued with --resume.
    #[arg(long, value_name = "N")]
    pub checkpoint_every: Option<u64>,
    #[command(flatten)]
    pub params: ParamArgs,
    #[command(flatten)]
    pub sources: InputArgs,
}

pub fn run(args: Args) -> Result<()> {
    if args.checkpoint_every == Some(0) {
        return Err(bad_input!("--checkpoint-every must be at least 1"));
    }
    let (mut map, checkpoint, resumed_provenance) = match &args.resume {
        Some(path) => {
            let (map, extras) = mapfile::load_with(path)?;
            if args.params.any() && args.params.apply(*map.params())? != *map.params() {
                return Err(bad_input!(
                    "--resume {}: the map keeps its own parameters; drop the parameter flags that differ",
                    path.display()
                ));
            }
            (Some(map), extras.checkpoint, extras.provenance)
        }
        None => (None, None, None),
    };
    let params = match &map {
        Some(map) => *map.params(),
        None => args.params.apply(Params::default())?,
    };
    let mut sources: Vec<&std::path::Path> = args.inputs.iter().map(|p| p.as_path()).collect();
    sources.extend(args.sources.weights.as_deref());
    // `--resume` may name the output: the map is read whole before anything is written.
    atomic::check_not_an_input(&args.output, "--output", &sources)?;
    atomic::check_writable(&args.output)?;
    // Open every input before mapping, so that a bad file fails before any work; images are extracted as
    // they are mapped, a chunk at a time.
    let net = inputs::Network::default();
    let sources = inputs::open_all(&args.inputs, &args.sources, &net)?;
    sources
        .iter()
        .filter_map(Source::loaded_frames)
        .for_each(Frames::warn_if_degenerate);
    let named = |path: &Path| format!("--input {}", path.display());
    let inputs_provenance = provenance::common(
        args.inputs
            .iter()
            .zip(&sources)
            .map(|(p, s)| (named(p), s.provenance())),
    )?;
    if let Some(path) = &args.resume {
        provenance::check_same(
            &format!("--resume {}", path.display()),
            resumed_provenance.as_ref(),
            "the inputs",
            inputs_provenance.as_ref(),
        )?;
    }
    let provenance = resumed_provenance.or(inputs_provenance);
    let run_inputs: Vec<CheckpointInput> = args
        .inputs
        .iter()
        .zip(&sources)
        .map(|(path, source)| CheckpointInput {
            file: path.display().to_string(),
            frames: source.items(),
        })
        .collect();
    let start = match (&checkpoint, &args.resume) {
        (Some(c), Some(path)) if c.input == c.inputs.len() => {
            refuse_inputs_fed(c, &run_inputs, path)?;
            (0, 0)
        }
        (Some(c), Some(path)) => resume_position(c, &run_inputs, path)?,
        _ => (0, 0),
    };
    let to_feed = sources.iter().map(Source::items).sum::<usize>()
        - sources[..start.0].iter().map(Source::items).sum::<usize>()
        - start.1;
    let unfinished = checkpoint.as_ref().filter(|c| c.input < c.inputs.len());
    if let (Some(_), Some(path)) = (unfinished, args.inputs.get(start.0)) {
        status!(
            "resuming after frame {} of {} ({to_feed} to go)",
            start.1,
            path.display()
        );
    }

    signals::catch_ctrl_c()?;
    let bar = progress::bar(to_feed as u64, "mapping");
    let checkpoint_at = |map: &Map, (input, frame)| {
        let extras = mapfile::Extras {
            provenance: provenance.clone(),
            checkpoint: Some(Checkpoint {
                inputs: run_inputs.clone(),
                input,
                frame,
            }),
        };
        mapfile::save_with(map, &extras, &args.output)
    };
    let n_inputs = sources.len();
    let mut fed = 0usize;
    for (i, mut source) in sources.into_iter().enumerate().skip(start.0) {
        let first = if i == start.0 { start.1 } else { 0 };
        source.skip_to(first)?;
        let mut passed = first;
        while let Some(chunk) = source.next_chunk()? {
            let frames = &chunk.frames;
            if frames.is_empty() {
                bar.inc((chunk.end - passed) as u64);
                passed = chunk.end;
                continue;
            }
            let map = match &mut map {
                Some(map) => map,
                None => map.insert(
                    Map::new(params, frames.position_dims, frames.feature_dims).map_err(bad)?,
                ),
            };
            check_dims(map, frames)?;
            for (k, &item) in chunk.items.iter().enumerate() {
                map.step(frames.position(k), frames.feature(k))
                    .map_err(bad)?;
                fed += 1;
                bar.inc((item + 1 - passed) as u64);
                passed = item + 1;
                let reached = if item + 1 == source.items() {
                    (i + 1, 0)
                } else {
                    (i, item + 1)
                };
                if reached.0 == n_inputs {
                    break; // the final map follows
                }
                if signals::interrupted() {
                    bar.finish_and_clear();
                    checkpoint_at(map, reached)?;
                    return Err(anyhow::Error::new(signals::Interrupted(format!(
                        "interrupted after frame {} of {}: the map so far is in {}; continue with the same command and --resume {}",
                        item + 1,
                        source.path().display(),
                        args.output.display(),
                        topomap_io::error::shell_quote(&args.output.display().to_string())
                    ))));
                }
                if args.checkpoint_every.is_some_and(|n| map.steps() % n == 0) {
                    checkpoint_at(map, reached)
                        .with_context(|| format!("checkpoint after {} steps", map.steps()))?;
                }
            }
            bar.inc((chunk.end - passed) as u64);
            passed = chunk.end;
        }
        source.finish(first)?;
    }
    bar.finish_and_clear();
    let Some(map) = map else {
        return Err(bad_input!("no frames in the inputs: nothing to map"));
    };
    // The finished map records what it fed, so that `--resume` with the same inputs (its recovery command run
    // after it finished, say) is refused instead of feeding them twice.
    checkpoint_at(&map, (n_inputs, 0))?;
    status!(
        "{fed} frames -> {} nodes, {} edges: {}",
        map.len(),
        map.edge_count(),
        args.output.display()
    );
    Ok(())
}

/// Refuses inputs that the finished run `checkpoint` already fed (the same file name and item count).
fn refuse_inputs_fed(
    checkpoint: &Checkpoint,
    inputs: &[CheckpointInput],
    map_path: &Path,
) -> Result<()> {
    let fed = inputs
        .iter()
        .find(|i| checkpoint.inputs.iter().any(|c| same_input(c, i)));
    match fed {
        Some(input) => Err(bad_input!(
            "--resume {}: the map already holds every frame of {} ({} items): its run finished, and feeding them again would map them twice",
            map_path.display(),
            input.file,
            input.frames
        )),
        None => Ok(()),
    }
}

/// Whether two runs' inputs are the same: by file name (paths may be spelled differently) and item count.
fn same_input(a: &CheckpointInput, b: &CheckpointInput) -> bool {
    let name = |file: &str| Path::new(file).file_name().map(|n| n.to_os_string());
    name(&a.file) == name(&b.file) && a.frames == b.frames
}

/// Where to continue the run `checkpoint` stopped, given this run's inputs: the same files (by name, as paths
/// may be spelled differently) with the same frame counts, in the same order.
fn resume_position(
    checkpoint: &Checkpoint,
    inputs: &[CheckpointInput],
    map_path: &Path,
) -> Result<(usize, usize)> {
    let same = checkpoint.inputs.len() == inputs.len()
        && checkpoint
            .inputs
            .iter()
            .zip(inputs)
            .all(|(a, b)| same_input(a, b));
    if !same {
        let list = |inputs: &[CheckpointInput]| {
            inputs
                .iter()
                .map(|i| format!("{} ({} frames)", i.file, i.frames))
                .collect::<Vec<_>>()
                .join(", ")
        };
        return Err(bad_input!(
            "--resume {}: a checkpoint of a run over {}; to continue it give the same --input files in the same order, not {}",
            map_path.display(),
            list(&checkpoint.inputs),
            list(inputs)
        ));
    }
    Ok((checkpoint.input, checkpoint.frame))
}
