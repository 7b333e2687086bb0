//! `topomap demo`: the whole pipeline on the built-in building, with nothing to download.
//!
//! Renders the world's runs as COLD sequences, extracts GoogLeNet features, builds a map from two runs, trains
//! the place MLP on one of them, classifies the nodes, localizes the held-out run, lists each node's objects,
//! prints a summary and writes `demo-report/` with the map in the viewer (`topomap view`'s page).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use topomap::classifier::imagenet::imagenet_class_names;
use topomap::classifier::mlp::{PlaceModel, TrainConfig};
use topomap::classifier::objects::ObjectHead;
use topomap::mapper::{Map, Params};

use crate::report::{self, Example, NodeRow, Report, Summary};
use topomap::io::error::bad;
use topomap::io::features::{self, ExtractOptions, Precision};
use topomap::io::frames::Frames;
use topomap::io::{bad_input, dataset, paths, status};
use topomap::mapper::DEFAULT_SLOPE;
use topomap::model::Backbone;
use topomap::semantics::classify as places;
use topomap::semantics::localize;
use topomap::semantics::nodes::{node_features, Wins};
use topomap_sim::world::{Place, World};
use topomap_view::{Run as ViewRun, View};

/// Frames over all runs by default: about 0.1 m apart.
pub const DEFAULT_FRAMES: usize = 2500;
/// The runs: the first two are mapped, the place MLP learns from the first, the last is held out.
const MAPPED_RUNS: usize = 2;
/// Nodes listed per frame when localizing.
const TOP_K: usize = 5;
/// Objects listed per node.
const TOP_OBJECTS: usize = 3;
/// The stage whose speed the summary reports.
const EXTRACT_STAGE: &str = "extract features";
/// Seed of the random weights used when no pretrained ones are installed.
const RANDOM_WEIGHTS_SEED: u64 = 0;

/// Run the whole pipeline on a built-in, procedurally generated office building and write a report.
///
/// Renders three runs through six kinds of room (two mapped, one held out) as COLD sequences, extracts
/// GoogLeNet features (the pretrained weights from `topomap weights download` if present, else random ones;
/// EfficientNet-Lite0's with --backbone efficientnet-lite0 or its weights),
/// builds the map, trains the place MLP, classifies the nodes, localizes the held-out run, lists each node's
/// objects, prints a summary and writes DIR/index.html (open it in a browser).
///
/// Example: topomap demo --frames 600 --output demo-report
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Frames over all runs, 90 to 20,000 (≈ 0.1 m apart at the default; fewer frames are spread farther apart).
    #[arg(long, default_value_t = DEFAULT_FRAMES)]
    pub frames: usize,
    /// Seed of the world: furniture, colours, routes, sensor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The report folder: a new folder, or an earlier report, which is replaced atomically.
    #[arg(long, short, default_value = "demo-report", value_name = "DIR")]
    pub output: PathBuf,
    /// Replace the --output folder even when it is not an earlier report, with everything in it.
    #[arg(long)]
    pub force: bool,
    /// Keep the rendered world: its runs as COLD sequence folders in DIR (a new folder).
    #[arg(long, value_name = "DIR")]
    pub write_world: Option<PathBuf>,
    /// Only write the world (with --write-world), run nothing.
    #[arg(long, requires = "write_world")]
    pub world_only: bool,
    /// The network's weights [default: the file of --backbone in the data folder (`topomap weights download`
    /// writes GoogLeNet's), else random weights].
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// The network: googlenet or efficientnet-lite0 [default: the one --weights holds, else googlenet].
    #[arg(long, value_name = "NAME")]
    pub backbone: Option<Backbone>,
    /// Threads for rendering and the network, 1 to 256 [default: all cores].
    #[arg(long)]
    pub threads: Option<usize>,
    /// How GoogLeNet's convolution weights are stored: fp32, or bf16 (half the memory; features within a
    /// cosine of 0.999 of fp32's).
    #[arg(long, value_name = "fp32|bf16", default_value = "fp32")]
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

pub fn run(args: Args) -> Result<()> {
    topomap::limits::check("--frames", args.frames, topomap::limits::DEMO_FRAMES)?;
    let Some(threads) = args.threads else {
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        return run_on(args, cores);
    };
    // Everything the demo runs in parallel (rendering, the network, the place model's training) runs on a pool
    // of this many threads.
    topomap::limits::check("--threads", threads, topomap::limits::THREADS)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .with_context(|| format!("starting {threads} threads"))?;
    pool.install(|| run_on(args, threads))
}

/// The demo on `threads` threads.
fn run_on(args: Args, threads: usize) -> Result<()> {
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
        return Ok(());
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
        topomap::io::frames::feed(&mut map, f)?;
    }
    stages.lap("build map");

    let (x, labels, m) = places::training_set(&frames[..1], "place")?;
    let config = TrainConfig {
        epochs: 500,
        ..TrainConfig::default()
    };
    let bar = topomap::io::progress::bar(config.epochs as u64, "training");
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
            images: Some(topomap_view::Images::Files(dir)),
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
    print_summary(&report.summary, &output)?;
    Ok(())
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

fn print_summary(s: &Summary, output: &Path) -> Result<()> {
    let mut out = crate::stdout::buffered()?;
    let runs: Vec<String> = s.runs.iter().map(|(n, k)| format!("{n} {k}")).collect();
    writeln!(out, "frames          {} ({})", s.frames, runs.join(", "))?;
    writeln!(
        out,
        "map             {} nodes, {} edges (from {})",
        s.nodes,
        s.edges,
        s.mapped.join(" + ")
    )?;
    writeln!(
        out,
        "place accuracy  nodes {:.3}, images {:.3} ({} categories, majority guess {:.3})",
        s.node_accuracy, s.image_accuracy, s.categories, s.majority_baseline
    )?;
    writeln!(
        out,
        "localization    TOP-1 {:.3}, TOP-{} {:.3} ({} frames of {}; guessing: {:.3}, {:.3})",
        s.top1, s.k, s.topk, s.localized, s.held_out, s.top1_chance, s.topk_chance
    )?;
    let stages: Vec<String> = s
        .stages
        .iter()
        .map(|(n, t)| format!("{n} {t:.1} s"))
        .collect();
    if let Some((_, t)) = s.stages.iter().find(|(n, _)| n == EXTRACT_STAGE) {
        let rate = s.frames as f64 / t;
        writeln!(
            out,
            "{:<15} {rate:.1} images/s ({} weights)",
            s.backbone, s.precision
        )?;
    }
    writeln!(out, "time            {}", stages.join(", "))?;
    writeln!(
        out,
        "report          {}",
        output.join("index.html").display()
    )?;
    out.flush()?;
    Ok(())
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
