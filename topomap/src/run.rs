//! A map built from recorded inputs in one run, as `topomap map` builds it: the inputs fed in order a chunk at a
//! time (images extracted as they are mapped), checkpoints, `--resume` of a checkpoint or of a finished map, the
//! provenance checks that keep features of different networks apart, and a stop asked for between two steps.
//! Front ends supply the inputs, opened ([`Source`](topomap_io::source::Source)), and a
//! [`Progress`](crate::run::Progress) that shows the run and says when to stop.
//!
//! ```
//! use topomap::io::{frames::read_table, source::Source};
//! use topomap::{MapOptions, MapRun};
//! # fn main() -> anyhow::Result<()> {
//! # let dir = tempfile::tempdir()?;
//! # let walk = dir.path().join("walk.csv");
//! # std::fs::write(&walk, "x,y,f0,f1\n0,0,1,0\n0.5,0,1,1\n2,0,0,1\n")?;
//! # let output = dir.path().join("walk.map");
//! let inputs = vec![walk];                                   // feature tables, feature files, datasets, bags
//! let opts = MapOptions { output, checkpoint_every: Some(1000), ..MapOptions::default() };
//! let run = MapRun::new(inputs.clone(), &[], opts)?;         // reads a map to resume, checks the output
//! let sources = vec![Source::loaded(read_table(&inputs[0])?)]; // each input opened, in order
//! let mapped = run.run(sources, &mut ())?;                   // (): no progress shown, never stopped
//! assert_eq!((mapped.fed, mapped.nodes), (3, 2));
//! # Ok(())
//! # }
//! ```
//!
//! Every map a run writes, the final one included, records the inputs of that run and how far it got
//! ([`Checkpoint`](topomap_io::mapfile::Checkpoint)), so that resuming a finished run with the same inputs is
//! refused instead of feeding them twice, and resuming a checkpoint continues after its last frame.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use topomap_io::error::{bad, shell_quote};
use topomap_io::frames::{check_dims, Frames};
use topomap_io::mapfile::{self, Checkpoint, CheckpointInput, Extras};
use topomap_io::provenance;
use topomap_io::source::Source;
use topomap_io::{atomic, bad_input, progress, signals, status};
use topomap_mapper::{Map, Params};

/// Parameters a run asks for, each overriding the map's (or the defaults when a run starts a new map).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ParamOverrides {
    /// λ, the spatial threshold in metres.
    pub lambda: Option<f64>,
    /// α, the learning rate of the consolidated features.
    pub alpha: Option<f32>,
    /// τ, the habituation threshold.
    pub tau: Option<f32>,
    /// γ, the persistence of the last visited node's features.
    pub gamma: Option<f32>,
    /// β, the relative rate of the distance vector δ.
    pub beta: Option<f32>,
    /// The ablation PM−VP: a new node starts from the input's features alone.
    pub no_persistence: bool,
    /// The ablation PM−VH: no habituation.
    pub no_habituation: bool,
}

impl ParamOverrides {
    /// Whether any parameter is given.
    pub fn any(&self) -> bool {
        *self != Self::default()
    }

    /// `base` with these parameters applied, validated (a bad value is bad input).
    pub fn apply(&self, base: Params) -> Result<Params> {
        let p = Params {
            lambda: self.lambda.unwrap_or(base.lambda),
            alpha: self.alpha.unwrap_or(base.alpha),
            tau: self.tau.unwrap_or(base.tau),
            gamma: self.gamma.unwrap_or(base.gamma),
            beta: self.beta.unwrap_or(base.beta),
            persistence: base.persistence && !self.no_persistence,
            habituation: base.habituation && !self.no_habituation,
        };
        p.validate().map_err(bad)?;
        Ok(p)
    }
}

/// How a run shows its progress and learns that it should stop. Every method has a default that does nothing.
pub trait Progress {
    /// The run will pass `items` items (rows, images or image messages) in all.
    fn start(&mut self, _items: u64) {}
    /// `items` more items were passed (mapped, or skipped as unusable).
    fn advance(&mut self, _items: u64) {}
    /// The run has passed its last item, or stops early.
    fn finish(&mut self) {}
    /// Whether the run should stop after the step it has just taken (asked after every step): it then writes
    /// its map as a checkpoint and returns the error [`signals::Interrupted`], which says how to go on.
    fn stop_requested(&mut self) -> bool {
        false
    }
}

/// The progress of a run that shows nothing and never stops.
impl Progress for () {}

/// The progress of a run on a terminal: a bar on standard error (none when it is not a terminal or output is
/// quiet), and Ctrl-C as the stop: from [`Terminal::new`] on, the first Ctrl-C asks the run to stop at its next
/// step (a second one ends the program at once).
#[derive(Debug)]
pub struct Terminal {
    bar: indicatif::ProgressBar,
    what: &'static str,
}

impl Terminal {
    /// A bar labelled `what` ("mapping"), and Ctrl-C caught.
    pub fn new(what: &'static str) -> Result<Self> {
        signals::catch_ctrl_c()?;
        Ok(Self {
            bar: indicatif::ProgressBar::hidden(),
            what,
        })
    }
}

impl Progress for Terminal {
    fn start(&mut self, items: u64) {
        self.bar = progress::bar(items, self.what);
    }

    fn advance(&mut self, items: u64) {
        self.bar.inc(items);
    }

    fn finish(&mut self) {
        self.bar.finish_and_clear();
    }

    fn stop_requested(&mut self) -> bool {
        signals::interrupted()
    }
}

/// What a finished run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mapped {
    /// Frames fed to the map in this run.
    pub fed: usize,
    /// The map's nodes.
    pub nodes: usize,
    /// The map's edges.
    pub edges: usize,
}

/// What a run is asked to do.
#[derive(Debug, Clone, Default)]
pub struct MapOptions {
    /// Where to write the map (atomically; checkpoints too).
    pub output: PathBuf,
    /// A map to continue instead of starting an empty one: a checkpoint continues where its run stopped,
    /// given the same inputs; it may be `output`.
    pub resume: Option<PathBuf>,
    /// Parameters asked for: a resumed map keeps its own, and asking for different ones is bad input.
    pub params: ParamOverrides,
    /// Also write the map every this many mapping steps, with the input position reached.
    pub checkpoint_every: Option<u64>,
}

/// A run over inputs given by path, writing its map to one file: a new map, or one read from a file to
/// resume, with the parameters asked for.
#[derive(Debug)]
pub struct MapRun {
    inputs: Vec<PathBuf>,
    output: PathBuf,
    resume: Option<Resumed>,
    params: Params,
    checkpoint_every: Option<u64>,
}

/// The map a run continues, as read from its file.
#[derive(Debug)]
struct Resumed {
    path: PathBuf,
    map: Map,
    extras: Extras,
}

impl MapRun {
    /// A run over `inputs` (their file names and item counts identify them in the map's record) as `opts`
    /// asks, before any input is opened: the map to resume is read whole here, and the output is checked to
    /// be writable and to be none of `inputs` and `also_read` (the other files the run reads, such as the
    /// network's weights).
    pub fn new(inputs: Vec<PathBuf>, also_read: &[&Path], opts: MapOptions) -> Result<Self> {
        let MapOptions {
            output,
            resume,
            params,
            checkpoint_every,
        } = opts;
        if checkpoint_every == Some(0) {
            return Err(bad_input!("--checkpoint-every must be at least 1"));
        }
        let resume = match resume {
            Some(path) => {
                let (map, extras) = mapfile::load_with(&path)?;
                if params.any() && params.apply(*map.params())? != *map.params() {
                    return Err(bad_input!(
                        "--resume {}: the map keeps its own parameters; drop the parameter flags that differ",
                        path.display()
                    ));
                }
                Some(Resumed { path, map, extras })
            }
            None => None,
        };
        let params = match &resume {
            Some(r) => *r.map.params(),
            None => params.apply(Params::default())?,
        };
        let mut read: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
        read.extend(also_read);
        atomic::check_not_an_input(&output, "--output", &read)?;
        atomic::check_writable(&output)?;
        Ok(Self {
            inputs,
            output,
            resume,
            params,
            checkpoint_every,
        })
    }

    /// Feeds `sources`, the run's inputs opened in the order given to [`MapRun::new`], and writes the map.
    pub fn run(self, sources: Vec<Source<'_>>, progress: &mut dyn Progress) -> Result<Mapped> {
        let Self {
            inputs,
            output,
            resume,
            params,
            checkpoint_every,
        } = self;
        assert_eq!(inputs.len(), sources.len(), "one source per input");
        let inputs: Vec<(PathBuf, Source)> = inputs.into_iter().zip(sources).collect();
        inputs
            .iter()
            .filter_map(|(_, s)| s.loaded_frames())
            .for_each(Frames::warn_if_degenerate);

        let named = |path: &Path| format!("--input {}", path.display());
        let inputs_provenance =
            provenance::common(inputs.iter().map(|(p, s)| (named(p), s.provenance())))?;
        let record: Vec<CheckpointInput> = inputs
            .iter()
            .map(|(path, source)| CheckpointInput {
                file: path.display().to_string(),
                frames: source.items(),
            })
            .collect();
        let Continued {
            mut map,
            checkpoint,
            provenance,
            start,
        } = continued(resume, inputs_provenance, &record)?;
        let to_feed = inputs.iter().map(|(_, s)| s.items()).sum::<usize>()
            - inputs[..start.0]
                .iter()
                .map(|(_, s)| s.items())
                .sum::<usize>()
            - start.1;
        let unfinished = checkpoint
            .as_ref()
            .filter(|(_, c)| c.input < c.inputs.len());
        if let (Some(_), Some((path, _))) = (unfinished, inputs.get(start.0)) {
            status!(
                "resuming after frame {} of {} ({to_feed} to go)",
                start.1,
                path.display()
            );
        }

        progress.start(to_feed as u64);
        let write = |map: &Map, (input, frame)| {
            let extras = Extras {
                provenance: provenance.clone(),
                checkpoint: Some(Checkpoint {
                    inputs: record.clone(),
                    input,
                    frame,
                }),
            };
            mapfile::save_with(map, &extras, &output)
        };
        let n_inputs = inputs.len();
        let mut fed = 0usize;
        for (i, (path, mut source)) in inputs.into_iter().enumerate().skip(start.0) {
            let first = if i == start.0 { start.1 } else { 0 };
            source.skip_to(first)?;
            let mut passed = first;
            while let Some(chunk) = source.next_chunk()? {
                let frames = &chunk.frames;
                if frames.is_empty() {
                    progress.advance((chunk.end - passed) as u64);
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
                    progress.advance((item + 1 - passed) as u64);
                    passed = item + 1;
                    let reached = if item + 1 == source.items() {
                        (i + 1, 0)
                    } else {
                        (i, item + 1)
                    };
                    if reached.0 == n_inputs {
                        break; // the final map follows
                    }
                    if progress.stop_requested() {
                        progress.finish();
                        write(map, reached)?;
                        return Err(anyhow::Error::new(signals::Interrupted(format!(
                            "interrupted after frame {} of {}: the map so far is in {}; continue with the same command and --resume {}",
                            item + 1,
                            path.display(),
                            output.display(),
                            shell_quote(&output.display().to_string())
                        ))));
                    }
                    if checkpoint_every.is_some_and(|n| map.steps() % n == 0) {
                        write(map, reached)
                            .with_context(|| format!("checkpoint after {} steps", map.steps()))?;
                    }
                }
                progress.advance((chunk.end - passed) as u64);
                passed = chunk.end;
            }
            source.finish(first)?;
        }
        progress.finish();
        let Some(map) = map else {
            return Err(bad_input!("no frames in the inputs: nothing to map"));
        };
        write(&map, (n_inputs, 0))?;
        Ok(Mapped {
            fed,
            nodes: map.len(),
            edges: map.edge_count(),
        })
    }
}

/// Where a run starts: the map it continues (none for a new map), the checkpoint that map records with its
/// path, what made the features, and the position to continue at (input, item).
pub(crate) struct Continued {
    pub(crate) map: Option<Map>,
    pub(crate) checkpoint: Option<(PathBuf, Checkpoint)>,
    pub(crate) provenance: Option<provenance::Provenance>,
    pub(crate) start: (usize, usize),
}

/// The start of a run over inputs recorded as `record`, whose features `inputs_provenance` made, continuing
/// `resume` if given: the provenance checks of `--resume`, a finished run's inputs refused, a checkpoint's
/// position found.
fn continued(
    resume: Option<Resumed>,
    inputs_provenance: Option<provenance::Provenance>,
    record: &[CheckpointInput],
) -> Result<Continued> {
    let (map, checkpoint, provenance) = match resume {
        Some(Resumed { path, map, extras }) => {
            provenance::check_same(
                &format!("--resume {}", path.display()),
                extras.provenance.as_ref(),
                "the inputs",
                inputs_provenance.as_ref(),
            )?;
            let provenance = extras.provenance.or(inputs_provenance);
            (Some(map), extras.checkpoint.map(|c| (path, c)), provenance)
        }
        None => (None, None, inputs_provenance),
    };
    let start = match &checkpoint {
        Some((path, c)) if c.input == c.inputs.len() => {
            refuse_inputs_fed(c, record, path)?;
            (0, 0)
        }
        Some((path, c)) => resume_position(c, record, path)?,
        None => (0, 0),
    };
    Ok(Continued {
        map,
        checkpoint,
        provenance,
        start,
    })
}

/// A run fed online ([`crate::live`]): what [`MapRun::new`] read and checked, continued for inputs recorded as
/// `record` whose features `inputs_provenance` made.
pub(crate) struct OnlineStart {
    pub(crate) params: Params,
    pub(crate) continued: Continued,
}

impl MapRun {
    /// The start of an online run over inputs recorded as `record` (see [`OnlineStart`]).
    pub(crate) fn online(
        self,
        record: &[CheckpointInput],
        inputs_provenance: Option<provenance::Provenance>,
    ) -> Result<OnlineStart> {
        Ok(OnlineStart {
            params: self.params,
            continued: continued(self.resume, inputs_provenance, record)?,
        })
    }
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
