//! What made a file's features, recorded beside them (metadata key `provenance` of feature files, map files and
//! place models), so that files whose features were made differently — a map built with weights A and queries
//! extracted with weights B, a place model trained on COLD's 18 object scores applied to GoogLeNet features —
//! are refused instead of combined. Files without the key (written before it existed, or by code that does not
//! know) combine with anything. The precision of the network's weights is recorded but does not keep features
//! apart: bf16 weights give features within a cosine of 0.999 of the f32 ones, made by the same network.

use serde::{Deserialize, Serialize};
use topomap_model::{Backbone, Extractor, Precision, WeightsSource};

use crate::bad_input;

/// The backbone of extracted features: torchvision's GoogLeNet up to its 1024-d average pool. The other
/// backbones are named as [`Backbone::name`] says (`efficientnet-lite0`).
pub const GOOGLENET: &str = "googlenet";
/// The "backbone" of a feature table's columns.
pub const TABLE: &str = "table";
/// torchvision's eval transform, which the extractor reproduces.
pub const TORCHVISION_EVAL: &str =
    "Resize(256, bilinear, antialias) CenterCrop(224) Normalize(ImageNet mean, std)";

/// What made a set of features.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// [`Backbone::name`] ([`GOOGLENET`], …) for extracted features, [`TABLE`] for the feature columns of a table.
    pub backbone: String,
    /// The network's weights: `sha256:<hex>` of the weights file, or `random seed N`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<String>,
    /// The preprocessing of the images ([`TORCHVISION_EVAL`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preprocess: Option<String>,
    /// `bf16` when the network's convolution weights were stored in bf16; absent for f32.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub precision: Option<String>,
    /// The feature dimension.
    pub dims: usize,
    /// A table's feature column names.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub columns: Vec<String>,
}

impl Provenance {
    /// The features `net` extracts.
    pub fn of_extractor(net: &Extractor) -> Provenance {
        let weights = match net.weights() {
            WeightsSource::File { sha256, .. } => format!("sha256:{sha256}"),
            WeightsSource::Random(seed) => format!("random seed {seed}"),
        };
        Provenance {
            backbone: net.backbone().name().into(),
            weights: Some(weights),
            preprocess: Some(TORCHVISION_EVAL.into()),
            precision: (net.precision() != Precision::F32).then(|| net.precision().to_string()),
            dims: net.dim(),
            columns: Vec::new(),
        }
    }

    /// The feature columns `columns` of a table.
    pub fn of_table(columns: &[String]) -> Provenance {
        Provenance {
            backbone: TABLE.into(),
            weights: None,
            preprocess: None,
            precision: None,
            dims: columns.len(),
            columns: columns.to_vec(),
        }
    }

    /// One phrase for messages: `1024-d googlenet features (weights sha256:ab12…)`, `18-d features (table
    /// columns a, b, c, …)`.
    pub fn describe(&self) -> String {
        match (self.backbone.as_str(), &self.weights) {
            (TABLE, _) => {
                let mut names = self
                    .columns
                    .iter()
                    .take(3)
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(", ");
                if self.columns.len() > 3 {
                    names.push_str(", …");
                }
                format!("{}-d features (table columns {names})", self.dims)
            }
            (backbone, Some(w)) => {
                let w = match w.strip_prefix("sha256:") {
                    Some(hex) => format!("sha256:{}…", &hex[..hex.len().min(12)]),
                    None => w.clone(),
                };
                let precision = self
                    .precision
                    .as_ref()
                    .map_or(String::new(), |p| format!(", {p}"));
                format!(
                    "{}-d {backbone} features (weights {w}{precision})",
                    self.dims
                )
            }
            (backbone, None) => format!("{}-d {backbone} features", self.dims),
        }
    }

    /// Whether `self` and `other` describe the same features: equal but perhaps for the precision.
    pub fn same_features(&self, other: &Provenance) -> bool {
        let without = |p: &Provenance| Provenance {
            precision: None,
            ..p.clone()
        };
        without(self) == without(other)
    }

    /// Reads the metadata value `json`.
    pub fn from_json(json: &str) -> anyhow::Result<Provenance> {
        serde_json::from_str(json).map_err(|e| anyhow::anyhow!("metadata key `provenance`: {e}"))
    }

    /// The metadata value.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("plain data")
    }
}

/// Bad input unless `a` (of `what_a`) and `b` (of `what_b`) could be the same features: equal, or either
/// unknown. Features of different dimensions pass, but for those of two networks: every reader checks
/// dimensions, and says so better, where the names of the two backbones say it best.
pub fn check_same(
    what_a: &str,
    a: Option<&Provenance>,
    what_b: &str,
    b: Option<&Provenance>,
) -> anyhow::Result<()> {
    let networks = |a: &Provenance, b: &Provenance| {
        a.backbone != b.backbone && a.backbone != TABLE && b.backbone != TABLE
    };
    match (a, b) {
        (Some(a), Some(b)) if !a.same_features(b) && (a.dims == b.dims || networks(a, b)) => Err(bad_input!(
            "{what_a} holds {}, but {what_b} holds {}: features made differently cannot be combined",
            a.describe(),
            b.describe()
        )),
        _ => Ok(()),
    }
}

/// Bad input unless `made` (of `what`) is a table's features or `asked`'s: `--backbone` names the network
/// whose features a command combines, so another network's are refused, naming both.
pub fn check_backbone(what: &str, made: &Provenance, asked: Backbone) -> anyhow::Result<()> {
    if made.backbone == TABLE || made.backbone == asked.name() {
        return Ok(());
    }
    Err(bad_input!(
        "{what} holds {}, but --backbone is {asked}: features of two networks cannot be combined",
        made.describe()
    ))
}

/// The backbone that made `p`'s features, if a network this build knows made them.
pub fn backbone_of(p: &Provenance) -> Option<Backbone> {
    p.backbone.parse().ok()
}

/// The provenance shared by `items` (name, provenance), or bad input naming the first two that differ;
/// unknown ones are passed over.
pub fn common(
    items: impl IntoIterator<Item = (String, Option<Provenance>)>,
) -> anyhow::Result<Option<Provenance>> {
    let mut first: Option<(String, Provenance)> = None;
    for (name, p) in items {
        let Some(p) = p else { continue };
        match &first {
            None => first = Some((name, p)),
            Some((first_name, q)) => check_same(first_name, Some(q), &name, Some(&p))?,
        }
    }
    Ok(first.map(|(_, p)| p))
}

/// The features the network whose weights are in the file at `weights` extracts.
pub fn of_weights_file(weights: &std::path::Path) -> anyhow::Result<Provenance> {
    let backbone = Backbone::of_weights_file(weights).map_err(crate::error::bad)?;
    let source = WeightsSource::of_file(weights).map_err(crate::error::bad)?;
    let WeightsSource::File { sha256, .. } = source else {
        unreachable!("a file's source")
    };
    Ok(Provenance {
        backbone: backbone.name().into(),
        weights: Some(format!("sha256:{sha256}")),
        preprocess: Some(TORCHVISION_EVAL.into()),
        precision: None,
        dims: backbone.feature_dim(),
        columns: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_and_networks_are_told_apart_and_unknown_combines_with_anything() {
        let cols: Vec<String> = (0..18).map(|k| format!("o{k}")).collect();
        let table = Provenance::of_table(&cols);
        let net = Provenance::of_extractor(&Extractor::random(0).unwrap());
        assert_eq!(net.weights.as_deref(), Some("random seed 0"));
        let wide = Provenance {
            dims: 1024,
            columns: (0..1024).map(|k| format!("o{k}")).collect(),
            ..table.clone()
        };
        let err = check_same("a.map", Some(&net), "q.csv", Some(&wide)).unwrap_err();
        let msg = format!("{err:#}");
        assert!(crate::is_bad_input(&err));
        assert!(
            msg.contains("a.map holds 1024-d googlenet features (weights random seed 0)"),
            "{msg}"
        );
        assert!(
            msg.contains("q.csv holds 1024-d features (table columns o0, o1, o2, …)"),
            "{msg}"
        );
        // Other dimensions are left to the dimension checks.
        check_same("a", Some(&net), "b", Some(&table)).unwrap();
        check_same("a", None, "b", Some(&table)).unwrap();
        check_same("a", Some(&table), "b", Some(&table)).unwrap();
        let both = common([
            ("x".into(), None),
            ("y".into(), Some(table.clone())),
            ("z".into(), Some(table.clone())),
        ]);
        assert_eq!(both.unwrap(), Some(table.clone()));
        let err = common([
            ("y".into(), Some(wide.clone())),
            ("z".into(), Some(net.clone())),
        ])
        .unwrap_err();
        assert!(
            format!("{err:#}").starts_with("y holds 1024-d features (table"),
            "{err:#}"
        );
        assert_eq!(Provenance::from_json(&net.to_json()).unwrap(), net);
    }

    /// Features of two networks are refused naming both, though their dimensions differ.
    #[test]
    fn the_backbone_is_recorded_and_keeps_features_apart() {
        let googlenet = Provenance::of_extractor(&Extractor::random(0).unwrap());
        let lite0 = Provenance::of_extractor(
            &Extractor::random_backbone(Backbone::EfficientNetLite0, 0, Precision::F32).unwrap(),
        );
        assert_eq!(lite0.backbone, "efficientnet-lite0");
        assert_eq!(lite0.dims, 1280);
        assert!(lite0
            .to_json()
            .contains(r#""backbone":"efficientnet-lite0""#));
        let err = check_same("a.map", Some(&googlenet), "q", Some(&lite0)).unwrap_err();
        let msg = format!("{err:#}");
        assert!(crate::is_bad_input(&err));
        assert!(
            msg.contains("a.map holds 1024-d googlenet features (weights random seed 0)")
                && msg
                    .contains("q holds 1280-d efficientnet-lite0 features (weights random seed 0)"),
            "{msg}"
        );
        check_same("a", Some(&lite0), "b", Some(&lite0)).unwrap();
    }

    /// bf16 weights are recorded (f32 files stay as they were) and combine with f32 features of the same
    /// weights, not with other weights.
    #[test]
    fn the_precision_is_recorded_and_does_not_keep_features_apart() {
        let f32 = Provenance::of_extractor(&Extractor::random(0).unwrap());
        let bf16 = Provenance::of_extractor(&Extractor::random_in(0, Precision::Bf16).unwrap());
        assert!(!f32.to_json().contains("precision"), "{}", f32.to_json());
        assert!(
            bf16.to_json().contains(r#""precision":"bf16""#),
            "{}",
            bf16.to_json()
        );
        assert_eq!(Provenance::from_json(&bf16.to_json()).unwrap(), bf16);
        assert_eq!(
            bf16.describe(),
            "1024-d googlenet features (weights random seed 0, bf16)"
        );
        check_same("a.map", Some(&f32), "q", Some(&bf16)).unwrap();
        let other = Provenance::of_extractor(&Extractor::random_in(1, Precision::Bf16).unwrap());
        let err = check_same("a.map", Some(&f32), "q", Some(&other)).unwrap_err();
        assert!(format!("{err:#}")
            .contains("q holds 1024-d googlenet features (weights random seed 1, bf16)"));
    }
}
