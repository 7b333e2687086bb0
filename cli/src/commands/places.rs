//! `topomap train-places` and `topomap classify`: the place-category MLP, trained on per-image features and
//! read off a map's consolidated node features (or applied to images directly, the paper's IMAGES baseline).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Result;
use topomap::classifier::mlp::{PlaceModel, TrainConfig};
use topomap::semantics::classify::{classify_frames, classify_nodes, training_set, Classified};

use crate::inputs::{self, InputArgs};
use topomap::io::error::bad;
use topomap::io::frames::Frames;
use topomap::io::provenance::{self, Provenance};
use topomap::io::{bad_input, mapfile, status};

/// Train the place-category MLP on per-image features with labels.
///
/// Example: topomap train-places --input freiburg_seq2_cloudy1.csv --label place --epochs 500 -o places.model
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Training frames with labels (feature tables, feature files, or image datasets with --weights); repeat.
    #[arg(long = "input", short, required = true, value_name = "FILE")]
    pub inputs: Vec<PathBuf>,
    /// Which label column to learn.
    #[arg(long, default_value = "place")]
    pub label: String,
    /// Training epochs, 1 to 1,000,000 (each sees every training vector once, in one batch).
    #[arg(long, default_value_t = 500)]
    pub epochs: usize,
    /// Hidden units, 1 to 10,000.
    #[arg(long, default_value_t = 20)]
    pub hidden: usize,
    /// Adam's learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Seed of the initial weights.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where to write the model (safetensors with its class names and normalization).
    #[arg(long, short, value_name = "MODEL")]
    pub output: PathBuf,
    #[command(flatten)]
    pub sources: InputArgs,
}

/// Classify a map's nodes (or per-image features) with a trained place model.
///
/// Example: topomap classify --map freiburg.map --model places.model
#[derive(Debug, clap::Args)]
pub struct ClassifyArgs {
    /// Classify the nodes of this map (their consolidated features c_j).
    #[arg(
        long,
        value_name = "MAP",
        required_unless_present = "input",
        conflicts_with = "input"
    )]
    pub map: Option<PathBuf>,
    /// Classify these frames instead (the paper's IMAGES baseline); with labels, prints the accuracy.
    #[arg(long, short, value_name = "FILE")]
    pub input: Option<PathBuf>,
    /// The model from `train-places`.
    #[arg(long, value_name = "MODEL")]
    pub model: PathBuf,
    /// The label column to score against, for --input.
    #[arg(long, default_value = "place")]
    pub label: String,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub sources: InputArgs,
}

pub fn train(args: TrainArgs) -> Result<()> {
    // Checked before the inputs are read (which can take minutes for image datasets).
    topomap::limits::check("--epochs", args.epochs, topomap::limits::EPOCHS)?;
    topomap::limits::check("--hidden", args.hidden, topomap::limits::HIDDEN)?;
    if !(args.lr.is_finite() && args.lr > 0.0) {
        return Err(bad_input!("--lr {}: expected a finite number > 0", args.lr));
    }
    let mut sources: Vec<&std::path::Path> = args.inputs.iter().map(|p| p.as_path()).collect();
    sources.extend(args.sources.weights.as_deref());
    topomap::io::atomic::check_not_an_input(&args.output, "--output", &sources)?;
    topomap::io::atomic::check_writable(&args.output)?;
    let inputs = inputs::load_all(&args.inputs, &args.sources)?;
    let provenance = provenance::common(
        args.inputs
            .iter()
            .zip(&inputs)
            .map(|(p, f)| (format!("--input {}", p.display()), f.provenance.clone())),
    )?;
    let (features, labels, m) = training_set(&inputs, &args.label)?;
    let config = TrainConfig {
        hidden: args.hidden,
        lr: args.lr,
        epochs: args.epochs,
        seed: args.seed,
        standardize: true,
    };
    let bar = topomap::io::progress::bar(args.epochs as u64, "training");
    let sources = || {
        let names: Vec<String> = args
            .inputs
            .iter()
            .map(|p| p.display().to_string())
            .collect();
        names.join(", ")
    };
    let mut model = PlaceModel::train_with_progress(&features, &labels, m, &config, &mut |_, _| {
        bar.inc(1);
        std::ops::ControlFlow::Continue(())
    })
    .map_err(|e| bad_input!("{}: `{}` labels: {e}", sources(), args.label))?;
    model.set_provenance(provenance.as_ref().map(Provenance::to_json));
    bar.finish_and_clear();
    let predictions = model.predict(&features, labels.len()).map_err(bad)?;
    let correct = predictions
        .iter()
        .zip(&labels)
        .filter(|(p, l)| &model.classes()[p.class] == *l)
        .count();
    topomap::io::placemodel::save(&model, &args.output)?;
    status!(
        "{} frames, {} classes, training accuracy {:.4} -> {}",
        labels.len(),
        model.classes().len(),
        correct as f64 / labels.len() as f64,
        args.output.display()
    );
    Ok(())
}

pub fn classify(args: ClassifyArgs) -> Result<()> {
    let model = PlaceModel::load(&args.model).map_err(bad)?;
    let model_provenance = model
        .provenance()
        .map(Provenance::from_json)
        .transpose()
        .map_err(|e| bad_input!("{}: {e:#}", args.model.display()))?;
    let same_features = |what: String, p: Option<&Provenance>| {
        provenance::check_same(
            &format!("--model {}", args.model.display()),
            model_provenance.as_ref(),
            &what,
            p,
        )
    };
    let (results, accuracy) = match (&args.map, &args.input) {
        (Some(map), _) => {
            let (map_data, extras) = mapfile::load_with(map)?;
            same_features(
                format!("--map {}", map.display()),
                extras.provenance.as_ref(),
            )?;
            (classify_nodes(&map_data, &model)?, None)
        }
        (None, Some(input)) => {
            let frames = inputs::load_all(std::slice::from_ref(input), &args.sources)?.remove(0);
            same_features(
                format!("--input {}", input.display()),
                frames.provenance.as_ref(),
            )?;
            let results = classify_frames(&frames, &model)?;
            let accuracy = match frames.labels.get(&args.label) {
                Some(truth) => accuracy_against(&results, truth, &model, &frames)?,
                None => None,
            };
            (results, accuracy)
        }
        (None, None) => unreachable!("clap requires --map or --input"),
    };
    let mut out = crate::stdout::buffered()?;
    if args.json {
        // Nodes and frames named as in every other output: `node` and `frame`; accuracy in the shape of
        // `localize --json`'s.
        let (list, key) = if args.map.is_some() {
            ("nodes", "node")
        } else {
            ("frames", "frame")
        };
        let rows: Vec<serde_json::Value> = results
            .iter()
            .map(|r| {
                serde_json::json!({
                    key: r.id,
                    "position": r.position,
                    "class": r.class,
                    "probabilities": r.probabilities,
                })
            })
            .collect();
        let json = serde_json::json!({
            "classes": model.classes(),
            list: rows,
            "accuracy": accuracy.map(|(top1, evaluated)| serde_json::json!({
                "top1": top1,
                "evaluated": evaluated,
                "frames": results.len(),
            })),
        });
        serde_json::to_writer(&mut out, &json)?;
        writeln!(out)?;
    } else {
        let key = if args.map.is_some() { "node" } else { "frame" };
        writeln!(out, "{key}\tposition\tclass\tprobability")?;
        for r in &results {
            let p = r.probabilities.iter().copied().fold(0.0f32, f32::max);
            let pos: Vec<String> = r.position.iter().map(|v| format!("{v:.3}")).collect();
            let class = topomap::io::error::terminal_text(&r.class);
            writeln!(out, "{}\t{}\t{class}\t{p:.4}", r.id, pos.join(","))?;
        }
        if let Some((acc, scored)) = accuracy {
            writeln!(
                out,
                "accuracy {acc:.4} against `{}` ({scored} frames)",
                args.label
            )?;
        }
    }
    out.flush()?;
    Ok(())
}

/// The share of results whose class equals the truth; a true class the model never saw is an error.
/// The accuracy over the frames whose true class the model knows, and how many those are; frames of classes
/// it never saw are counted in one status line (they cannot be right, and are left out of the accuracy).
fn accuracy_against(
    results: &[Classified],
    truth: &[String],
    model: &PlaceModel,
    frames: &Frames,
) -> Result<Option<(f64, usize)>> {
    let mut unknown: std::collections::BTreeMap<&str, usize> = Default::default();
    let (mut scored, mut correct) = (0, 0);
    for (r, t) in results.iter().zip(truth) {
        if t.is_empty() {
            // Unlabelled: no truth to score against.
            continue;
        }
        if model.class_index(t).is_err() {
            *unknown.entry(t.as_str()).or_default() += 1;
            continue;
        }
        scored += 1;
        correct += usize::from(&r.class == t);
    }
    if !unknown.is_empty() {
        let list: Vec<String> = unknown.iter().map(|(c, n)| format!("{c} ({n})")).collect();
        status!(
            "{} of {} frames of {} are of classes the model never saw, left out of the accuracy: {}",
            unknown.values().sum::<usize>(),
            results.len(),
            frames.source.display(),
            list.join(", ")
        );
    }
    Ok((scored > 0).then(|| (correct as f64 / scored as f64, scored)))
}
