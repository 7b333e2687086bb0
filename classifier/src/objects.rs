//! Objects seen around a node: the network's own classification layer applied to a node's consolidated
//! features.
//!
//! The paper reads object classes off the map without retraining anything: a node's c_j is a 1024-d GoogLeNet
//! feature vector, so GoogLeNet's final fully connected layer (torchvision's `fc`, 1024 → 1000) turns it into
//! ImageNet logits. A map of EfficientNet-Lite0's 1280-d features is read through that network's `_fc`
//! (1280 → 1000) the same way. Two views of the logits:
//!
//! ```text
//! z = W c + b                                  W: [1000, 1024] (or [1000, 1280]), b: [1000]
//! p_k = exp(z_k) / Σ_{l=1..1000} exp(z_l)      top-k labels with probabilities
//! o_k = exp(z_k) / Σ_{l ∈ S} exp(z_l), k ∈ S   the paper's object vector o_j over a class subset S
//! ```
//!
//! The head is linear, so on the average of identical vectors it gives exactly their per-image logits: a node
//! that consolidated many views of one scene names the same objects as each view.

use std::path::Path;

use candle_core::{DType, Tensor};

use crate::error::During;
use crate::imagenet::NUM_CLASSES;
use crate::tensor_file;
use crate::Error;

/// Dimension of GoogLeNet's pooled features, the input of its `fc` layer.
pub const GOOGLENET_FEATURE_DIM: usize = topomap_model::googlenet::FEATURE_DIM;

/// Dimension of EfficientNet-Lite0's pooled features, the input of its `_fc` layer.
pub const EFFICIENTNET_LITE0_FEATURE_DIM: usize = topomap_model::efficientnet_lite0::FEATURE_DIM;

/// The classification layers a weights file may hold, by their `state_dict` names: torchvision's GoogLeNet
/// (`fc.*`), and EfficientNet-Lite0's checkpoint (`_fc.*`), with their input dimensions.
const HEADS: [(&str, &str, usize); 2] = [
    ("fc.weight", "fc.bias", GOOGLENET_FEATURE_DIM),
    ("_fc.weight", "_fc.bias", EFFICIENTNET_LITE0_FEATURE_DIM),
];

/// A linear classification layer `z = W x + b` read as class probabilities.
#[derive(Debug, Clone)]
pub struct ObjectHead {
    /// `[classes, features]`, f32.
    weight: Tensor,
    /// `[classes]`, f32.
    bias: Tensor,
}

impl ObjectHead {
    /// A head from a weight `[classes, features]` and a bias `[classes]` (converted to f32).
    pub fn from_tensors(weight: Tensor, bias: Tensor) -> Result<Self, Error> {
        let fits =
            matches!((weight.dims(), bias.dims()), (&[c, d], &[cb]) if c == cb && c > 0 && d > 0);
        if !fits {
            return Err(Error::HeadShape {
                weight: weight.dims().to_vec(),
                bias: bias.dims().to_vec(),
            });
        }
        Ok(Self {
            weight: weight
                .to_dtype(DType::F32)
                .during("converting the head weight to f32")?,
            bias: bias
                .to_dtype(DType::F32)
                .during("converting the head bias to f32")?,
        })
    }

    /// The classification layer of a safetensors file of network weights: GoogLeNet's `fc` (`fc.weight`
    /// `[1000, 1024]`, `fc.bias` `[1000]`, torchvision's names) or, in a file without `fc.weight`,
    /// EfficientNet-Lite0's `_fc` (`_fc.weight` `[1000, 1280]`, `_fc.bias`); other tensors in the file are
    /// ignored. A file with neither is reported as missing GoogLeNet's.
    pub fn load_fc(path: &Path) -> Result<Self, Error> {
        let bytes = tensor_file::read(path)?;
        let file = tensor_file::parse(path, &bytes)?;
        let names = file.names();
        let (weight, bias, dim) = HEADS
            .into_iter()
            .find(|(weight, _, _)| names.iter().any(|n| n == weight))
            .unwrap_or(HEADS[0]);
        let weight = tensor_file::load_float(path, &file, weight, &[NUM_CLASSES, dim])?;
        let bias = tensor_file::load_float(path, &file, bias, &[NUM_CLASSES])?;
        Self::from_tensors(weight, bias)
    }

    /// Number of classes (rows of the weight).
    pub fn num_classes(&self) -> usize {
        self.weight.dims()[0]
    }

    /// Feature dimension (columns of the weight).
    pub fn feature_dim(&self) -> usize {
        self.weight.dims()[1]
    }

    /// The weight, `[classes, features]`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias, `[classes]`.
    pub fn bias(&self) -> &Tensor {
        &self.bias
    }

    /// Logits `[N, classes]` of features `[N, features]`.
    pub fn logits(&self, features: &Tensor) -> Result<Tensor, Error> {
        match features.dims() {
            &[_, d] if d == self.feature_dim() => {}
            dims => {
                return Err(Error::FeatureShape {
                    expected: self.feature_dim(),
                    got: dims.to_vec(),
                })
            }
        }
        let features = features
            .to_device(self.weight.device())
            .and_then(|f| f.to_dtype(DType::F32))
            .during("moving features to the head's device")?;
        features
            .matmul(&self.weight.t().during("transposing the head weight")?)
            .and_then(|z| z.broadcast_add(&self.bias))
            .during("computing object logits")
    }

    /// Softmax over all classes, one row per feature vector.
    pub fn probabilities(&self, features: &Tensor) -> Result<Vec<Vec<f32>>, Error> {
        Ok(self
            .logit_rows(features)?
            .iter()
            .map(|z| softmax(z))
            .collect())
    }

    /// The `k` most probable classes of each feature vector as `(class index, probability)` with the
    /// probability a softmax over all classes; most probable first, ties to the lower index. `k` larger than
    /// the number of classes gives all of them.
    pub fn top_k(&self, features: &Tensor, k: usize) -> Result<Vec<Vec<(usize, f32)>>, Error> {
        Ok(self
            .probabilities(features)?
            .into_iter()
            .map(|p| top_classes(&p, k))
            .collect())
    }

    /// The paper's object vector o_j: the logits of `classes` only, softmaxed over those only; row `i` holds one
    /// probability per entry of `classes`, in that order.
    pub fn subset_softmax(
        &self,
        features: &Tensor,
        classes: &[usize],
    ) -> Result<Vec<Vec<f32>>, Error> {
        if classes.is_empty() {
            return Err(Error::EmptyClassList);
        }
        let mut seen = vec![false; self.num_classes()];
        for &index in classes {
            let slot = seen.get_mut(index).ok_or(Error::ClassIndex {
                index,
                classes: self.num_classes(),
            })?;
            // A class counted twice would take a double share of the probability mass.
            if std::mem::replace(slot, true) {
                return Err(Error::DuplicateClass { index });
            }
        }
        Ok(self
            .logit_rows(features)?
            .iter()
            .map(|z| softmax(&classes.iter().map(|&k| z[k]).collect::<Vec<_>>()))
            .collect())
    }

    fn logit_rows(&self, features: &Tensor) -> Result<Vec<Vec<f32>>, Error> {
        self.logits(features)?
            .to_vec2::<f32>()
            .during("reading object logits")
    }
}

/// The `k` largest of `probabilities` as `(class index, probability)`, largest first, ties to the lower index.
pub fn top_classes(probabilities: &[f32], k: usize) -> Vec<(usize, f32)> {
    let mut ranked: Vec<(usize, f32)> = probabilities.iter().copied().enumerate().collect();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    ranked.truncate(k);
    ranked
}

/// Numerically stable softmax, accumulated in f64 so that 1000 terms still sum to 1 within f32 rounding.
pub fn softmax(logits: &[f32]) -> Vec<f32> {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let exps: Vec<f64> = logits.iter().map(|&z| f64::from(z - max).exp()).collect();
    let sum: f64 = exps.iter().sum();
    exps.iter().map(|&e| (e / sum) as f32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use candle_core::Device;

    const EPS: f32 = 1e-6;
    const FC_WEIGHT: &str = HEADS[0].0;
    const FC_BIAS: &str = HEADS[0].1;

    /// Deterministic pseudo-random values in [-1, 1) for test tensors.
    fn pseudo_random(n: usize, seed: u64) -> Vec<f32> {
        let mut state = seed;
        (0..n)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// The 3-class, 2-feature head z = W x + b with W = [[1, 0], [0, 1], [1, 1]], b = [0, 0, -1].
    fn tiny_head() -> ObjectHead {
        let w = Tensor::from_vec(vec![1f32, 0., 0., 1., 1., 1.], (3, 2), &Device::Cpu).unwrap();
        let b = Tensor::from_vec(vec![0f32, 0., -1.], 3, &Device::Cpu).unwrap();
        ObjectHead::from_tensors(w, b).unwrap()
    }

    fn googlenet_sized_head() -> ObjectHead {
        let (c, d) = (NUM_CLASSES, GOOGLENET_FEATURE_DIM);
        let w: Vec<f32> = pseudo_random(c * d, 1).iter().map(|v| v * 0.05).collect();
        let w = Tensor::from_vec(w, (c, d), &Device::Cpu).unwrap();
        let b = Tensor::from_vec(pseudo_random(c, 2), c, &Device::Cpu).unwrap();
        ObjectHead::from_tensors(w, b).unwrap()
    }

    #[test]
    fn logits_by_hand() {
        // x = (2, 3): z = (2, 3, 2 + 3 - 1) = (2, 3, 4).
        let x = Tensor::from_vec(vec![2f32, 3.], (1, 2), &Device::Cpu).unwrap();
        let z = tiny_head().logits(&x).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(z, vec![vec![2., 3., 4.]]);
    }

    #[test]
    fn subset_softmax_by_hand() {
        // x = (2, 3), z = (2, 3, 4). Subset {2, 0}: softmax of (4, 2) =
        // (1 / (1 + e^-2), e^-2 / (1 + e^-2)) = (0.880797, 0.119203).
        let x = Tensor::from_vec(vec![2f32, 3.], (1, 2), &Device::Cpu).unwrap();
        let o = tiny_head().subset_softmax(&x, &[2, 0]).unwrap();
        assert_relative_eq!(o[0][0], 0.880_797, epsilon = EPS);
        assert_relative_eq!(o[0][1], 0.119_203, epsilon = EPS);
        // A single class takes all the mass.
        assert_eq!(
            tiny_head().subset_softmax(&x, &[1]).unwrap(),
            vec![vec![1.0]]
        );
    }

    #[test]
    fn top_k_orders_by_probability_and_breaks_ties_by_lower_index() {
        // x = (1, 1): z = (1, 1, 1), all tied; x = (0, 2): z = (0, 2, 1).
        let x = Tensor::from_vec(vec![1f32, 1., 0., 2.], (2, 2), &Device::Cpu).unwrap();
        let top = tiny_head().top_k(&x, 2).unwrap();
        let classes = |row: &Vec<(usize, f32)>| row.iter().map(|&(k, _)| k).collect::<Vec<_>>();
        assert_eq!(classes(&top[0]), vec![0, 1]);
        assert_relative_eq!(top[0][0].1, 1.0 / 3.0, epsilon = EPS);
        assert_eq!(classes(&top[1]), vec![1, 2]);
        // softmax(0, 2, 1)_1 = e^2 / (1 + e^2 + e) = 0.665241.
        assert_relative_eq!(top[1][0].1, 0.665_241, epsilon = EPS);
        assert_eq!(tiny_head().top_k(&x, 10).unwrap()[1].len(), 3);
    }

    #[test]
    fn softmax_over_all_classes_sums_to_one() {
        let head = googlenet_sized_head();
        let x = Tensor::from_vec(pseudo_random(3 * 1024, 3), (3, 1024), &Device::Cpu).unwrap();
        for row in head.probabilities(&x).unwrap() {
            assert_eq!(row.len(), NUM_CLASSES);
            assert!(row.iter().all(|&p| p > 0.0));
            assert_relative_eq!(row.iter().sum::<f32>(), 1.0, epsilon = 1e-5);
        }
        for row in head
            .subset_softmax(&x, &crate::imagenet::PAPER_OBJECT_INDICES)
            .unwrap()
        {
            assert_relative_eq!(row.iter().sum::<f32>(), 1.0, epsilon = 1e-5);
        }
    }

    #[test]
    fn consolidated_average_of_identical_vectors_gives_the_per_image_logits() {
        let head = googlenet_sized_head();
        let v = pseudo_random(GOOGLENET_FEATURE_DIM, 4);
        // A node that consolidated the same view 7 times: c_j = (1/7) Σ v.
        let copies = 7;
        let consolidated: Vec<f32> = v
            .iter()
            .map(|&x| (0..copies).map(|_| x).sum::<f32>() / copies as f32)
            .collect();
        let per_image = Tensor::from_vec(v, (1, GOOGLENET_FEATURE_DIM), &Device::Cpu).unwrap();
        let node =
            Tensor::from_vec(consolidated, (1, GOOGLENET_FEATURE_DIM), &Device::Cpu).unwrap();
        let z_image = head.logits(&per_image).unwrap().to_vec2::<f32>().unwrap();
        let z_node = head.logits(&node).unwrap().to_vec2::<f32>().unwrap();
        for (a, b) in z_image[0].iter().zip(&z_node[0]) {
            assert_relative_eq!(a, b, epsilon = 1e-5, max_relative = 1e-5);
        }
        assert_eq!(
            head.top_k(&per_image, 5).unwrap()[0]
                .iter()
                .map(|t| t.0)
                .collect::<Vec<_>>(),
            head.top_k(&node, 5).unwrap()[0]
                .iter()
                .map(|t| t.0)
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn shape_errors_name_the_shapes() {
        let w = Tensor::zeros((3, 2), DType::F32, &Device::Cpu).unwrap();
        let b = Tensor::zeros(4, DType::F32, &Device::Cpu).unwrap();
        let err = ObjectHead::from_tensors(w, b).unwrap_err().to_string();
        assert!(err.contains("[3, 2]") && err.contains("[4]"), "{err}");

        let x = Tensor::zeros((2, 5), DType::F32, &Device::Cpu).unwrap();
        let err = tiny_head().logits(&x).unwrap_err().to_string();
        assert!(err.contains("[2, 5]") && err.contains("[N, 2]"), "{err}");

        let x = Tensor::zeros((1, 2), DType::F32, &Device::Cpu).unwrap();
        assert!(matches!(
            tiny_head().subset_softmax(&x, &[0, 3]),
            Err(Error::ClassIndex {
                index: 3,
                classes: 3
            })
        ));
        assert!(matches!(
            tiny_head().subset_softmax(&x, &[1, 1]),
            Err(Error::DuplicateClass { index: 1 })
        ));
        assert!(matches!(
            tiny_head().subset_softmax(&x, &[]),
            Err(Error::EmptyClassList)
        ));
    }

    /// A file of EfficientNet-Lite0 weights gives its `_fc` layer, 1280 → 1000, whatever else it holds.
    #[test]
    fn load_fc_reads_efficientnet_lite0s_classifier() {
        let dir = tempfile::tempdir().unwrap();
        let (c, d) = (NUM_CLASSES, EFFICIENTNET_LITE0_FEATURE_DIM);
        let weight = Tensor::from_vec(pseudo_random(c * d, 7), (c, d), &Device::Cpu).unwrap();
        let bias = Tensor::from_vec(pseudo_random(c, 8), c, &Device::Cpu).unwrap();
        let stem = Tensor::zeros((32, 3, 3, 3), DType::F32, &Device::Cpu).unwrap();
        let path = dir.path().join("lite0.safetensors");
        let tensors = [
            ("_conv_stem.weight".to_string(), stem),
            ("_fc.weight".to_string(), weight.clone()),
            ("_fc.bias".to_string(), bias.clone()),
        ];
        candle_core::safetensors::save(&tensors.into(), &path).unwrap();
        let head = ObjectHead::load_fc(&path).unwrap();
        assert_eq!(head.feature_dim(), 1280);
        assert_eq!(
            head.weight().to_vec2::<f32>().unwrap(),
            weight.to_vec2::<f32>().unwrap()
        );
        assert_eq!(
            head.bias().to_vec1::<f32>().unwrap(),
            bias.to_vec1::<f32>().unwrap()
        );
    }

    #[test]
    fn load_fc_reads_torchvision_keys_and_checks_them() {
        let dir = tempfile::tempdir().unwrap();
        let head = googlenet_sized_head();
        let other = Tensor::zeros(3, DType::F32, &Device::Cpu).unwrap();
        let path = dir.path().join("googlenet.safetensors");
        let tensors = [
            ("conv1.conv.weight", other.clone()),
            (FC_WEIGHT, head.weight().clone()),
            (FC_BIAS, head.bias().clone()),
        ];
        candle_core::safetensors::save(&tensors.iter().cloned().collect(), &path).unwrap();
        let loaded = ObjectHead::load_fc(&path).unwrap();
        assert_eq!(
            loaded.weight().to_vec2::<f32>().unwrap(),
            head.weight().to_vec2::<f32>().unwrap()
        );
        assert_eq!(
            loaded.bias().to_vec1::<f32>().unwrap(),
            head.bias().to_vec1::<f32>().unwrap()
        );

        // A converter may store half precision: it loads as the same values in f32.
        let half = dir.path().join("googlenet-f16.safetensors");
        let weight_f16 = head.weight().to_dtype(DType::F16).unwrap();
        let tensors = [
            (FC_WEIGHT.to_string(), weight_f16.clone()),
            (FC_BIAS.to_string(), head.bias().clone()),
        ];
        candle_core::safetensors::save(&tensors.into(), &half).unwrap();
        assert_eq!(
            ObjectHead::load_fc(&half)
                .unwrap()
                .weight()
                .to_vec2::<f32>()
                .unwrap(),
            weight_f16
                .to_dtype(DType::F32)
                .unwrap()
                .to_vec2::<f32>()
                .unwrap()
        );

        let missing = dir.path().join("no_fc.safetensors");
        candle_core::safetensors::save(
            &[(FC_WEIGHT.to_string(), head.weight().clone())].into(),
            &missing,
        )
        .unwrap();
        let err = ObjectHead::load_fc(&missing).unwrap_err();
        assert!(
            matches!(&err, Error::MissingTensor { key, .. } if key == FC_BIAS),
            "{err}"
        );

        let wrong = dir.path().join("wrong.safetensors");
        let tensors = [
            (FC_WEIGHT.to_string(), other.clone()),
            (FC_BIAS.to_string(), other),
        ];
        candle_core::safetensors::save(&tensors.into(), &wrong).unwrap();
        let err = ObjectHead::load_fc(&wrong).unwrap_err().to_string();
        assert!(
            err.contains("fc.weight") && err.contains("[1000, 1024]") && err.contains("[3]"),
            "{err}"
        );

        let garbage = dir.path().join("garbage.safetensors");
        std::fs::write(&garbage, b"not a tensor file").unwrap();
        assert!(matches!(
            ObjectHead::load_fc(&garbage),
            Err(Error::SafeTensors { .. })
        ));
        assert!(matches!(
            ObjectHead::load_fc(&dir.path().join("absent")),
            Err(Error::Io { .. })
        ));
    }
}
