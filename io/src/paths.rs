//! Where topomap keeps files between runs.

use std::path::{Path, PathBuf};

use topomap_model::Backbone;

/// The folder of downloaded and converted weights: `$TOPOMAP_HOME`, else `$XDG_DATA_HOME/topomap`, else
/// `~/.local/share/topomap`, else `./topomap-data`.
pub fn data_dir() -> PathBuf {
    let var = |name| {
        std::env::var_os(name)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    var("TOPOMAP_HOME")
        .or_else(|| var("XDG_DATA_HOME").map(|d| d.join("topomap")))
        .or_else(|| var("HOME").map(|h| h.join(".local/share/topomap")))
        .unwrap_or_else(|| PathBuf::from("topomap-data"))
}

/// The default GoogLeNet weights: `googlenet.safetensors` in [`data_dir`].
pub fn default_weights() -> PathBuf {
    data_dir().join(topomap_weights::download::OUTPUT_NAME)
}

/// The default weights of `backbone` in [`data_dir`]: `googlenet.safetensors` (what `topomap weights download`
/// writes), `efficientnet-lite0.safetensors` (where the README converts its checkpoint to).
pub fn default_weights_of(backbone: Backbone) -> PathBuf {
    match backbone {
        Backbone::GoogLeNet => default_weights(),
        Backbone::EfficientNetLite0 => data_dir().join(EFFICIENTNET_LITE0_NAME),
    }
}

/// The file name of EfficientNet-Lite0's default weights.
pub const EFFICIENTNET_LITE0_NAME: &str = "efficientnet-lite0.safetensors";

/// The weights file a command runs with and its backbone, from `--weights` and `--backbone` as given: the
/// file's backbone is told from its keys and must be `backbone` when both are given; without a file, the
/// default weights of `backbone` (GoogLeNet when neither is given). `what` names what needs the weights in
/// the message when the default file is absent. Bad input (exit code 2) names both backbones when they
/// disagree.
pub fn resolve_weights(
    weights: Option<&Path>,
    backbone: Option<Backbone>,
    what: &str,
) -> anyhow::Result<(PathBuf, Backbone)> {
    match weights {
        Some(path) => {
            crate::features::refuse_checkpoint(path)?;
            let held = Backbone::of_weights_file(path).map_err(crate::error::bad)?;
            match backbone {
                Some(asked) if asked != held => Err(crate::bad_input!(
                    "--backbone {asked}, but --weights {} holds {held} weights",
                    path.display()
                )),
                _ => Ok((path.to_path_buf(), held)),
            }
        }
        None => {
            let backbone = backbone.unwrap_or_default();
            let path = default_weights_of(backbone);
            if !path.is_file() {
                let how = match backbone {
                    Backbone::GoogLeNet => format!(
                        "run `topomap weights download` (it writes {})",
                        path.display()
                    ),
                    Backbone::EfficientNetLite0 => format!(
                        "convert its checkpoint with `topomap weights convert CHECKPOINT -o {}`",
                        path.display()
                    ),
                };
                return Err(crate::bad_input!(
                    "{what} needs {backbone} weights: give --weights FILE, or {how}"
                ));
            }
            Ok((path, backbone))
        }
    }
}
