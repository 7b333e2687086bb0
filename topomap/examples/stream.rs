//! Maps an image dataset image by image, as a robot's own loop would, and prints each step.
//!
//! ```sh
//! cargo run --release -p topomap --example stream -- DATASET [WEIGHTS] [MAP]
//! ```
//! DATASET is a COLD sequence folder or an `image,x,y` manifest; WEIGHTS a GoogLeNet safetensors file (random
//! weights of seed 0 without it); MAP, if given, is where the map is saved.

use std::path::PathBuf;

use topomap::{Extractor, Params, Pipeline};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args_os().skip(1).map(PathBuf::from);
    let Some(input) = args.next() else {
        return Err("usage: stream DATASET [WEIGHTS] [MAP]".into());
    };
    let extractor = match args.next() {
        Some(weights) => Extractor::load(weights)?,
        None => Extractor::random(0)?,
    };
    let dataset = topomap::io::dataset::read(&input).map_err(|e| format!("{e:#}"))?;
    let d = dataset.position_dims;
    let mut p = Pipeline::with_dims(extractor, Params::default(), d)?;
    for (k, path) in dataset.images.iter().enumerate() {
        let image = topomap::model::preprocess::load_rgb(path)?;
        let position = &dataset.positions[k * d..(k + 1) * d];
        let step = p.push_image(&image, position)?;
        let what = if step.inserted { "inserted" } else { "won" };
        println!(
            "{k:>5} {position:?}: node {} {what}, {} consolidated, {} nodes",
            step.winner,
            step.consolidated.len(),
            p.map().len()
        );
    }
    if let Some(out) = args.next() {
        p.save(&out)?;
        println!("{} nodes -> {}", p.map().len(), out.display());
    }
    Ok(())
}
