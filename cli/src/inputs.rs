//! Reading any input the command line accepts into [`Frames`], chosen by what the path is: a feature table
//! (CSV with feature columns), an extracted feature file (`.safetensors`), or an image dataset (a COLD sequence
//! folder or a CSV manifest of images), whose features are extracted on the fly with `--weights`.

use std::path::{Path, PathBuf};

use anyhow::Result;

use topomap_io::features::{self, ExtractOptions};
use topomap_io::frames::{self, Frames};
use topomap_io::{bad_input, dataset, paths};

/// Flags of every command that reads inputs: how to get features out of image datasets.
#[derive(Debug, Clone, clap::Args)]
pub struct InputArgs {
    /// GoogLeNet weights for image datasets (safetensors with torchvision's keys; see `topomap weights`)
    /// [default: the file `topomap weights download` writes, if present].
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// Images per GoogLeNet batch, 1 to 1024; each of the threads decodes and runs its share of it on its own.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Skip images that cannot be read or decoded (counted in a summary line) instead of stopping.
    #[arg(long)]
    pub skip_bad: bool,
    /// Run the plain candle GoogLeNet (the readable reference the fast path is tested against) instead of the
    /// fast path; same features within float rounding, several times slower.
    #[arg(long)]
    pub reference_cnn: bool,
}

impl InputArgs {
    /// The weights and extraction options, or a clear error when no weights can be found.
    pub fn extract_options(&self, dataset: &Path) -> Result<(PathBuf, ExtractOptions)> {
        crate::limits::check("--batch", self.batch, crate::limits::BATCH)?;
        let weights = match &self.weights {
            Some(w) => w.clone(),
            None => {
                let default = paths::default_weights();
                if !default.is_file() {
                    return Err(bad_input!(
                        "{}: an image dataset needs GoogLeNet weights: give --weights FILE, or run `topomap weights download` (it writes {})",
                        dataset.display(),
                        default.display()
                    ));
                }
                default
            }
        };
        Ok((
            weights,
            ExtractOptions {
                batch: self.batch,
                skip_bad: self.skip_bad,
            },
        ))
    }
}

/// Reads every input in order. The network is loaded once, and only when an image dataset needs it.
pub fn load_all(paths: &[PathBuf], args: &InputArgs) -> Result<Vec<Frames>> {
    let mut net = None;
    paths
        .iter()
        .map(|path| {
            if !dataset::is_dataset(path) {
                return load(path);
            }
            let data = dataset::read(path)?;
            let (weights, opts) = args.extract_options(path)?;
            if net.is_none() {
                net = Some(features::load_extractor(&weights, args.reference_cnn)?);
            }
            features::extract(net.as_ref().expect("loaded above"), &data, &opts)
        })
        .collect()
}

/// Reads frames from a feature table (`.csv`) or a feature file (`.safetensors`).
pub fn load(path: &Path) -> Result<Frames> {
    if path.is_dir() {
        return Err(bad_input!(
            "{}: is a folder; image datasets need GoogLeNet features (--weights)",
            path.display()
        ));
    }
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("csv") => frames::read_table(path),
        Some("safetensors") => features::load(path),
        _ => Err(bad_input!(
            "{}: unknown input kind, expected a feature table (.csv), a feature file (.safetensors) or an image dataset",
            path.display()
        )),
    }
}
