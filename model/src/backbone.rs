//! Which network extracts the features: the name a user gives, what a weights file holds, and the
//! random weights of each.

use std::path::Path;

use candle_core::{Device, Tensor};

use crate::{efficientnet_lite0, googlenet, random_weights, Error};

/// A network whose pooled features the pipeline consumes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub enum Backbone {
    /// torchvision's GoogLeNet: 1024-d features, the paper's network.
    #[default]
    GoogLeNet,
    /// EfficientNet-Lite0: 1280-d features for about a quarter of GoogLeNet's work.
    EfficientNetLite0,
}

impl Backbone {
    /// Every backbone, the default first.
    pub const ALL: [Backbone; 2] = [Backbone::GoogLeNet, Backbone::EfficientNetLite0];

    /// The name on the command line and in provenance records: `googlenet`, `efficientnet-lite0`.
    pub fn name(self) -> &'static str {
        match self {
            Self::GoogLeNet => "googlenet",
            Self::EfficientNetLite0 => "efficientnet-lite0",
        }
    }

    /// The length of its feature vectors.
    pub fn feature_dim(self) -> usize {
        match self {
            Self::GoogLeNet => googlenet::FEATURE_DIM,
            Self::EfficientNetLite0 => efficientnet_lite0::FEATURE_DIM,
        }
    }

    /// The first tensor its `state_dict` holds, which no other backbone's has.
    fn marker_key(self) -> &'static str {
        match self {
            Self::GoogLeNet => "conv1.conv.weight",
            Self::EfficientNetLite0 => "_conv_stem.weight",
        }
    }

    /// The backbone whose `state_dict` the keys are of, if any.
    pub fn of_keys<'a>(keys: impl IntoIterator<Item = &'a str>) -> Option<Backbone> {
        let keys: Vec<&str> = keys.into_iter().collect();
        Self::ALL
            .into_iter()
            .find(|b| keys.contains(&b.marker_key()))
    }

    /// The backbone of a safetensors weights file, told from its keys.
    pub fn of_weights_file(path: &Path) -> Result<Backbone, Error> {
        let tensors = candle_core::safetensors::load(path, &Device::Cpu).map_err(|source| {
            Error::ReadWeights {
                path: path.to_owned(),
                source,
            }
        })?;
        Self::of_keys(tensors.keys().map(String::as_str)).ok_or_else(|| Error::UnknownBackbone {
            path: path.to_owned(),
        })
    }

    /// The seeded random weights ([`random_weights`]) in its checkpoint's layout.
    pub fn random_weights(self, seed: u64) -> Result<Vec<(String, Tensor)>, Error> {
        match self {
            Self::GoogLeNet => random_weights::googlenet_weights(seed),
            Self::EfficientNetLite0 => random_weights::efficientnet_lite0_weights(seed),
        }
    }

    /// Writes [`Backbone::random_weights`] for `seed` to the safetensors file `path`.
    pub fn write_random_weights(self, path: &Path, seed: u64) -> Result<(), Error> {
        match self {
            Self::GoogLeNet => random_weights::write_googlenet_weights(path, seed),
            Self::EfficientNetLite0 => random_weights::write_efficientnet_lite0_weights(path, seed),
        }
    }

    /// The name in prose: `GoogLeNet`, `EfficientNet-Lite0`.
    pub fn title(self) -> &'static str {
        match self {
            Self::GoogLeNet => "GoogLeNet",
            Self::EfficientNetLite0 => "EfficientNet-Lite0",
        }
    }
}

impl std::fmt::Display for Backbone {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Backbone {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|b| b.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|b| b.name()).collect();
                format!(
                    "unknown backbone {s:?}: expected one of {}",
                    names.join(", ")
                )
            })
    }
}
