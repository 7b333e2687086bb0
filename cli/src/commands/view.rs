//! `topomap view`: a map as one interactive HTML page that opens from disk ([`topomap::view`]).

use std::path::{Path, PathBuf};

use anyhow::Result;
use topomap::io::dataset::InputKind;
use topomap::io::{mapfile, status};
use topomap::view::{Images, Run, View};

use crate::flags::{NodeArgs, NodeSources};
use crate::inputs::{self, InputArgs};

/// Write a map as one self-contained HTML page to explore in a browser, offline.
///
/// The map to scale with its edges and the trajectories of the inputs; pan by dragging, zoom with the wheel or
/// a pinch. Nodes are coloured by predicted place (--model) or by the majority label of the frames they win;
/// clicking one shows its position, frames won, true and predicted place, top objects (with --weights) and
/// thumbnails of its frames (inputs with images: image datasets and bags). With --weights, a search box
/// highlights the nodes `topomap find` ranks first for an ImageNet class; with --localize, a list of frames
/// shows where each was taken and its top 5 nodes. Everything is inline: the page loads nothing from anywhere.
///
/// Example: topomap view --map fr.map --input fr1.csv --input fr2.csv --model places.model -o fr.html
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The map file.
    #[arg(long, value_name = "MAP")]
    pub map: PathBuf,
    #[command(flatten)]
    pub nodes: NodeArgs,
    /// Frames to localize on the map, listed in the page (a feature table, a feature file, or an image
    /// dataset with --weights).
    #[arg(long, value_name = "FILE")]
    pub localize: Option<PathBuf>,
    /// Leave out the thumbnails of the frames each node wins.
    #[arg(long)]
    pub no_thumbs: bool,
    /// The page (`.html`; `-` for standard output).
    #[arg(long, short, value_name = "FILE")]
    pub output: PathBuf,
    #[command(flatten)]
    pub sources: InputArgs,
}

pub fn run(args: Args) -> Result<()> {
    let mut sources = args.nodes.files();
    sources.extend(
        [Some(args.map.as_path()), args.localize.as_deref()]
            .into_iter()
            .flatten(),
    );
    topomap::io::atomic::check_not_an_input(&args.output, "--output", &sources)?;
    topomap::io::atomic::check_writable(&args.output)?;
    let NodeSources {
        runs: frames,
        model,
    } = args.nodes.read(&args.sources.robot)?;
    // Objects with --weights or --backbone (the default weights of that network), of the map's network.
    let (map, head) = match (&args.sources.weights, args.sources.backbone) {
        (None, None) => (mapfile::load(&args.map)?, None),
        (weights, backbone) => {
            let (map, head) = topomap::semantics::nodes::map_and_head(
                &args.map,
                weights.as_deref(),
                backbone,
                "`topomap view`",
            )?;
            (map, Some(head))
        }
    };
    let queries = match &args.localize {
        Some(path) => {
            // --labels label the runs the nodes count; the frames localized need none.
            let mut opts = args.sources.options()?;
            opts.labels.clear();
            let net = inputs::Network::default();
            Some(topomap::inputs::load_all(std::slice::from_ref(path), &opts, &net)?.remove(0))
        }
        None => None,
    };
    // Image datasets and posed image folders name their images by full path; a bag's frames are named by
    // their messages, whose images are read again for the thumbnails.
    let robot = args.sources.robot.robot_options(false)?;
    let runs: Vec<Run> = frames
        .iter()
        .zip(&args.nodes.inputs)
        .map(|(f, path)| Run {
            frames: f,
            images: match args.sources.kind(path) {
                Ok(InputKind::Ros1Bag | InputKind::Ros2Bag) => {
                    Some(Images::Recording(path, &robot))
                }
                Ok(kind) if kind.has_images() => Some(Images::Files(Path::new(""))),
                _ => None,
            },
        })
        .collect();
    let title = args.map.file_name().map_or_else(
        || args.map.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let page = topomap::view::html(&View {
        title: &title,
        map: &map,
        source: &args.map,
        runs: &runs,
        label: args.nodes.label(),
        model: model.as_ref(),
        head: head.as_ref(),
        queries: queries.as_ref(),
        thumbs: !args.no_thumbs,
    })?;
    topomap::io::atomic::write_bytes_atomic(&args.output, page.as_bytes())?;
    status!(
        "wrote {} ({} nodes, {:.1} MB)",
        args.output.display(),
        map.len(),
        page.len() as f64 / 1e6
    );
    Ok(())
}
