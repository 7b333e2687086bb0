//! The whole pipeline on a built-in world, as one call: `topomap demo` and any other front end run
//! [`run`](crate::demo::run). A procedurally generated office building seen on three runs ([`topomap_sim`]) is
//! rendered as COLD sequences, its features extracted, two runs mapped, the place MLP trained on the first, the
//! nodes classified, the held-out run localized and each node's objects listed; the report folder
//! ([`report`](crate::demo::report)) shows it all.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use topomap_classifier::imagenet::imagenet_class_names;
use topomap_classifier::mlp::{PlaceModel, TrainConfig};
use topomap_classifier::objects::ObjectHead;
use topomap_io::error::bad;
use topomap_io::features::{self, ExtractOptions, Precision};
use topomap_io::frames::Frames;
use topomap_io::{bad_input, dataset, paths, status};
use topomap_mapper::{Map, Params, DEFAULT_SLOPE};
use topomap_model::Backbone;
use topomap_semantics::classify as places;
use topomap_semantics::localize;
use topomap_semantics::nodes::{node_features, Wins};
use topomap_sim::world::{Place, World};
use topomap_view::{Images, Run as ViewRun, View};

use report::{Example, NodeRow, Report};
pub use report::{Summary, MARKER};

/// The report folder: `index.html`, the map's figure and page, example frames, `summary.json`.
pub mod report;

/// Frames over all runs by default: about 0.1 m apart.
pub const DEFAULT_FRAMES: usize = 2500;
/// The runs: the first two are mapped, the place MLP learns from the first, the last is held out.
const MAPPED_RUNS: usize = 2;
/// Nodes listed per frame when localizing.
const TOP_K: usize = 5;
/// Objects listed per node.
const TOP_OBJECTS: usize = 3;
/// The stage whose speed the summary reports.
pub const EXTRACT_STAGE: &str = "extract features";
/// Seed of the random weights used when no pretrained ones are installed.
const RANDOM_WEIGHTS_SEED: u64 = 0;

/// What the demo runs with, resolved by the front end.
#[derive(Debug, Clone)]
pub struct Options {
    /// Frames over all runs, within [`crate::limits::DEMO_FRAMES`].
    pub frames: usize,
    /// Seed of the world: furniture, colours, routes, sensor noise.
    pub seed: u64,
    /// The report folder: a new folder, or an earlier report, which is replaced atomically.
    pub output: PathBuf,
    /// Replace `output` even when it is not an earlier report, with everything in it.
    pub force: bool,
    /// Keep the rendered world: its runs as COLD sequence folders in this new folder.
    pub write_world: Option<PathBuf>,
    /// Only write the world (with `write_world`), run nothing.
    pub world_only: bool,
    /// The network's weights; `None`: the file of `backbone` in the data folder, else random weights.
    pub weights: Option<PathBuf>,
    /// The network; `None`: the one `weights` holds, else GoogLeNet.
    pub backbone: Option<Backbone>,
    /// Threads for rendering and the network; `None`: all cores.
    pub threads: Option<usize>,
    /// How the network's convolution weights are stored.
    pub precision: Precision,
}

/// Wall-clock time of each stage.
struct Stages {
    start: Instant,
    done: Vec<(String, f64)>,
}

impl Stages {
    fn new() -> Self {
        Self {
            start: Instant::now(),
            done: Vec::new(),
        }
    }

    fn lap(&mut self, stage: &str) {
        let now = Instant::now();
        self.done
            .push((stage.to_string(), (now - self.start).as_secs_f64()));
        self.start = now;
    }
}

/// What a demo wrote, for the front end to print.
#[derive(Debug, Clone)]
pub struct Written {
    /// The numbers, with the time the report took to write as the last stage.
    pub summary: Summary,
    /// The report folder, as written (an existing folder by its canonical path).
    pub report: PathBuf,
}

/// Runs the demo and writes its report folder (`None` with `world_only`, which writes the world alone).
pub fn run(args: &Options) -> Result<Option<Written>> {
    crate::limits::check("--frames", args.frames, crate::limits::DEMO_FRAMES)?;
    let Some(threads) = args.threads else {
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        return run_on(args, cores);
    };
    // Everything the demo runs in parallel (rendering, the network, the place model's training) runs on a pool
    // of this many threads.
    crate::limits::check("--threads", threads, crate::limits::THREADS)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .with_context(|| format!("starting {threads} threads"))?;
    pool.install(|| run_on(args, threads))
}

/// The demo on `threads` threads.
fn run_on(args: &Options, threads: usize) -> Result<Option<Written>> {
    let given = match &args.weights {
        Some(w) if !w.is_file() => {
            return Err(bad_input!("--weights {}: no such file", w.display()))
        }
        Some(w) => Some(paths::resolve_weights(Some(w), args.backbone, "the demo")?),
        None => None,
    };
    if let Some(dir) = &args.write_world {
        if dir.exists() {
            return Err(bad_input!(
                "--write-world {}: already exists; give a new folder",
                dir.display()
            ));
        }
        let parent = folder_of(dir);
        if !parent.is_dir() {
            return Err(bad_input!(
                "--write-world {}: the folder {} does not exist",
                dir.display(),
                parent.display()
            ));
        }
    }
    let output = if args.world_only {
        args.output.clone()
    } else {
        let output = report::check_output(&args.output, args.force)?;
        let parent = folder_of(&output);
        if !parent.is_dir() {
            return Err(bad_input!(
                "--output {}: the folder {} does not exist",
                output.display(),
                parent.display()
            ));
        }
        if let Some(world) = &args.write_world {
            check_apart(world, &args.output)?;
        }
        output
    };
    // The report's figure needs the font: say so before minutes of work, not after.
    if !args.world_only {
        topomap_eval::figure::register_font().map_err(bad)?;
    }
    let world = World::new(args.seed);
    let runs = world.runs(args.frames)?;
    let mut stages = Stages::new();

    // The world: kept where asked (built beside it, renamed when complete), else in a temporary folder.
    let scratch = tempfile::tempdir().context("creating a temporary folder")?;
    let world_dir = match &args.write_world {
        Some(dir) => {
            let parent = folder_of(dir);
            let tmp = tempfile::Builder::new()
                .prefix(".topomap-world-")
                .permissions(std::os::unix::fs::PermissionsExt::from_mode(0o777))
                .tempdir_in(parent)
                .with_context(|| format!("creating a folder in {}", parent.display()))?;
            topomap_sim::write_world(&world, &runs, tmp.path(), threads)?;
            std::fs::rename(tmp.path(), dir)
                .with_context(|| format!("renaming the finished world to {}", dir.display()))?;
            // The folder now lives at `dir`: nothing is left for the guard to remove.
            let _ = tmp.keep();
            dir.clone()
        }
        None => {
            let dir = scratch.path().join("world");
            topomap_sim::write_world(&world, &runs, &dir, threads)?;
            dir
        }
    };
    stages.lap("render world");
    let total: usize = runs.iter().map(|r| r.poses.len()).sum();
    status!(
        "rendered {total} frames in {} runs to {}",
        runs.len(),
        world_dir.display()
    );
    if args.world_only {
        return Ok(None);
    }

    // Weights: pretrained if installed, else random ones written to the scratch folder.
    let backbone = given
        .as_ref()
        .map_or(args.backbone.unwrap_or_default(), |g| g.1);
    let installed = paths::default_weights_of(backbone);
    let (weights, pretrained) = match given {
        Some((w, _)) => (w, true),
        None if installed.is_file() => (installed.clone(), true),
        None => {
            let path = scratch
                .path()
                .join(format!("random-{backbone}.safetensors"));
            backbone.write_random_weights(&path, RANDOM_WEIGHTS_SEED)?;
            (path, false)
        }
    };
    let notice = (!pretrained).then(|| {
        let how = match backbone {
            Backbone::GoogLeNet => "run `topomap weights download`",
            Backbone::EfficientNetLite0 => {
                "convert its checkpoint, see `topomap weights convert --help`"
            }
        };
        format!(
            "no pretrained {} weights at {} ({how}): using random weights, so the object names are \
             meaningless, but places and localization still work",
            backbone.title(),
            installed.display()
        )
    });
    if let Some(n) = &notice {
        status!("{n}");
    }
    let net = features::load_extractor(&weights, false, args.precision)?;
    let opts = ExtractOptions::default();
    let mut frames = Vec::new();
    for run in &runs {
        let data = dataset::read_cold(&world_dir.join(&run.name))?;
        frames.push(features::extract(&net, &data, &opts)?);
    }
    stages.lap(EXTRACT_STAGE);

    let mut map = Map::new(Params::default(), 2, frames[0].feature_dims).map_err(bad)?;
    for f in &frames[..MAPPED_RUNS] {
        topomap_io::frames::feed(&mut map, f)?;
    }
    stages.lap("build map");

    let (x, labels, m) = places::training_set(&frames[..1], "place")?;
    let config = TrainConfig {
        epochs: 500,
        ..TrainConfig::default()
    };
    let bar = topomap_io::progress::bar(config.epochs as u64, "training");
    let model = PlaceModel::train_with_progress(&x, &labels, m, &config, &mut |_, _| {
        bar.inc(1);
        std::ops::ControlFlow::Continue(())
    })
    .map_err(bad)?;
    bar.finish_and_clear();
    stages.lap("train place MLP");

    let held_out = frames.last().expect("three runs");
    let nodes = places::classify_nodes(&map, &model)?;
    let wins = Wins::of(&map, &frames[..MAPPED_RUNS], "place");
    let truth: Vec<String> = wins
        .truth()
        .into_iter()
        .map(|t| t.unwrap_or_default().to_string())
        .collect();
    let node_accuracy = share(
        nodes
            .iter()
            .zip(&truth)
            .filter(|(n, t)| &n.class == *t)
            .count(),
        nodes.len(),
    );
    let images = places::classify_frames(held_out, &model)?;
    let held_truth = held_out.label_column("place")?;
    let image_accuracy = share(
        images
            .iter()
            .zip(held_truth)
            .filter(|(r, t)| &r.class == *t)
            .count(),
        images.len(),
    );
    stages.lap("classify places");

    let queries = localize::localize(&map, held_out, TOP_K, DEFAULT_SLOPE)?;
    let acc = localize::accuracy(&queries, TOP_K);
    let (chance1, chancek) = localization_chance(&queries, map.len(), TOP_K);
    stages.lap("localize");

    let head = ObjectHead::load_fc(&weights).map_err(bad)?;
    let c = node_features(&map, &head, &weights)?;
    let names = imagenet_class_names();
    let objects = head.top_k(&c, TOP_OBJECTS).map_err(bad)?;
    stages.lap("objects");

    let node_rows: Vec<NodeRow> = nodes
        .iter()
        .zip(&truth)
        .zip(&objects)
        .map(|((n, t), objs)| NodeRow {
            predicted: n.class.clone(),
            truth: t.clone(),
            objects: objs
                .iter()
                .map(|&(k, p)| (names[k].to_string(), p))
                .collect(),
        })
        .collect();
    let examples = examples(&world_dir, &runs, held_out, &images, &queries);
    let image_dirs: Vec<PathBuf> = runs
        .iter()
        .map(|r| world_dir.join(&r.name).join("std_cam"))
        .collect();
    let mapped: Vec<ViewRun> = frames[..MAPPED_RUNS]
        .iter()
        .zip(&image_dirs)
        .map(|(f, dir)| ViewRun {
            frames: f,
            images: Some(Images::Files(dir)),
        })
        .collect();
    let viewer = topomap_view::html(&View {
        title: "demo map",
        map: &map,
        source: Path::new("the demo's map"),
        runs: &mapped,
        label: "place",
        model: Some(&model),
        head: Some(&head),
        queries: Some(held_out),
        thumbs: true,
    })?;
    stages.lap("viewer");
    let (categories, majority_baseline) = majority(&truth);
    let summary = Summary {
        seed: args.seed,
        backbone: backbone.title().to_string(),
        weights: if pretrained {
            "pretrained".to_string()
        } else {
            format!("random (seed {RANDOM_WEIGHTS_SEED})")
        },
        precision: args.precision.to_string(),
        runs: frames.iter().map(|f| (f.name(), f.len())).collect(),
        frames: total,
        mapped: frames[..MAPPED_RUNS].iter().map(Frames::name).collect(),
        trained_on: frames[0].name(),
        held_out: held_out.name(),
        nodes: map.len(),
        edges: map.edge_count(),
        categories,
        majority_baseline,
        node_accuracy,
        image_accuracy,
        top1: acc.top1,
        topk: acc.topk,
        k: acc.k,
        localized: acc.evaluated,
        top1_chance: chance1,
        topk_chance: chancek,
        stages: stages.done,
    };
    let mut report = Report {
        world: &world,
        runs: &runs,
        map: &map,
        nodes: node_rows,
        examples,
        summary,
        notice,
        viewer,
    };
    let report_start = Instant::now();
    report::write(&report, &output, args.force)?;
    // The report cannot hold its own writing time: only the printed summary has it.
    report.summary.stages.push((
        "write report".to_string(),
        report_start.elapsed().as_secs_f64(),
    ));
    Ok(Some(Written {
        summary: report.summary,
        report: output,
    }))
}

fn share(count: usize, of: usize) -> f64 {
    if of == 0 {
        0.0
    } else {
        count as f64 / of as f64
    }
}

/// TOP-1 and TOP-k accuracy of guessing: over the frames with a node within λ, the chance that k nodes drawn at
/// random from n include one of the t right ones, 1 − C(n − t, k) / C(n, k) = 1 − Π_{i<k} (n − t − i) / (n − i).
fn localization_chance(queries: &[localize::Query], n: usize, k: usize) -> (f64, f64) {
    let evaluated: Vec<usize> = queries
        .iter()
        .map(|q| q.truth.len())
        .filter(|&t| t > 0)
        .collect();
    let chance = |k: usize| {
        let miss = |t: usize| {
            (0..k.min(n))
                .map(|i| n.saturating_sub(t + i) as f64 / (n - i) as f64)
                .product::<f64>()
        };
        evaluated.iter().map(|&t| 1.0 - miss(t)).sum::<f64>() / evaluated.len().max(1) as f64
    };
    (chance(1), chance(k))
}

/// The number of categories and the share of the commonest one (the accuracy of always guessing it).
fn majority(truth: &[String]) -> (usize, f64) {
    let mut counts = std::collections::BTreeMap::new();
    for t in truth {
        *counts.entry(t.as_str()).or_insert(0usize) += 1;
    }
    let most = counts.values().copied().max().unwrap_or(0);
    (counts.len(), share(most, truth.len()))
}

/// One held-out frame from the middle of its first stretch in each category, and one night frame.
fn examples(
    world_dir: &Path,
    runs: &[topomap_sim::world::Run],
    held_out: &Frames,
    images: &[places::Classified],
    queries: &[localize::Query],
) -> Vec<Example> {
    let run = runs.last().expect("three runs");
    let truth = held_out.label_column("place").unwrap_or_default();
    let mut out = Vec::new();
    for place in Place::ALL {
        let stretch: Vec<usize> = (0..truth.len())
            .skip_while(|&k| truth[k] != place.name())
            .take_while(|&k| truth[k] == place.name())
            .collect();
        let Some(&k) = stretch.get(stretch.len() / 2) else {
            continue;
        };
        let q = &queries[k];
        let hit = q.top.first().is_some_and(|(j, _)| q.truth.contains(j));
        out.push(Example {
            image: world_dir
                .join(&run.name)
                .join("std_cam")
                .join(&held_out.images[k]),
            caption: format!(
                "{} ({}): the MLP says {}; localized at node {}{}",
                place.name(),
                run.rooms[k],
                images[k].class,
                q.top.first().map_or(0, |t| t.0),
                if hit {
                    " (within λ)"
                } else {
                    " (not within λ)"
                }
            ),
        });
    }
    if let Some(night) = runs
        .iter()
        .find(|r| r.lighting == topomap_sim::world::Lighting::Night)
    {
        let k = night.poses.len() / 3;
        out.push(Example {
            image: world_dir
                .join(&night.name)
                .join("std_cam")
                .join(night.poses[k].file_name()),
            caption: format!("{} at night ({})", night.rooms[k], night.name),
        });
    }
    out
}

/// The folder `path` is in (`.` for a bare name).
fn folder_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Refuses a world folder inside the report folder or around it: the report replaces its folder whole, which
/// would delete the world written into it (or the world's folder would hold the report).
fn check_apart(world: &Path, report: &Path) -> Result<()> {
    let (w, r) = (absolute(world)?, absolute(report)?);
    if w.starts_with(&r) || r.starts_with(&w) {
        return Err(bad_input!(
            "--write-world {} and --output {}: one folder holds the other, and the report replaces its folder \
             whole; give two folders side by side",
            world.display(),
            report.display()
        ));
    }
    Ok(())
}

/// `path` made absolute with links resolved, as far as it exists (the rest joined as named).
fn absolute(path: &Path) -> Result<PathBuf> {
    let path =
        std::path::absolute(path).with_context(|| format!("resolving {}", path.display()))?;
    let mut existing = path.as_path();
    let mut rest = Vec::new();
    loop {
        if let Ok(canonical) = std::fs::canonicalize(existing) {
            return Ok(rest.iter().rev().fold(canonical, |p, c| p.join(c)));
        }
        match (existing.parent(), existing.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_os_string());
                existing = parent;
            }
            _ => return Ok(path),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn query(truth: Vec<usize>) -> localize::Query {
        localize::Query {
            frame: 0,
            image: String::new(),
            position: vec![0.0, 0.0],
            top: Vec::new(),
            truth,
        }
    }

    #[test]
    fn guessing_finds_one_of_t_right_nodes_among_n_with_the_hypergeometric_chance() {
        // n = 4 nodes. One right node: TOP-1 1/4, TOP-2 1 − (3/4)(2/3) = 1/2. Two right nodes: TOP-1 2/4,
        // TOP-2 1 − (2/4)(1/3) = 5/6. Frames without a right node are not counted. Mean: (1/4 + 2/4) / 2 = 3/8
        // and (1/2 + 5/6) / 2 = 2/3.
        let queries = [query(vec![1]), query(vec![0, 3]), query(vec![])];
        let (c1, c2) = localization_chance(&queries, 4, 2);
        approx::assert_relative_eq!(c1, 3.0 / 8.0, epsilon = 1e-12);
        approx::assert_relative_eq!(c2, 2.0 / 3.0, epsilon = 1e-12);
        // k ≥ n: every node is listed, a hit is certain.
        assert_eq!(localization_chance(&queries, 4, 9).1, 1.0);
    }

    #[test]
    fn the_majority_baseline_is_the_share_of_the_commonest_category() {
        let truth = ["corridor", "kitchen", "corridor"].map(String::from);
        let (categories, share) = majority(&truth);
        assert_eq!(categories, 2);
        approx::assert_relative_eq!(share, 2.0 / 3.0, epsilon = 1e-12);
    }
}
