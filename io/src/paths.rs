//! Where topomap keeps files between runs.

use std::path::PathBuf;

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
