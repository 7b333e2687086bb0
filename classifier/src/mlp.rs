//! Place categories: a shallow MLP over per-image or per-node feature vectors.
//!
//! The paper classifies the place category of each node (and, as its IMAGES baseline, of each image) with a
//! multilayer perceptron of one hidden layer, trained on labelled image features:
//!
//! ```text
//! x̂ = (x − μ) / σ                              per-dimension standardization from the training set (optional)
//! h = ReLU(W₁ x̂ + b₁)                          W₁: [hidden, m]
//! z = W₂ h + b₂                                W₂: [classes, hidden]
//! p = softmax(z),  class = argmax_k p_k        ties to the lower index
//! L = −(1/n) Σ_i log p_{y_i}(x_i)              cross-entropy over the whole training set (batch mode)
//! ```
//!
//! L is minimised by Adam (candle-nn's AdamW with zero weight decay, β = (0.9, 0.999), ε = 1e-8), one step per
//! epoch on all training vectors. Initial weights and biases are drawn like PyTorch's `nn.Linear`, from
//! U(−1/√fan_in, 1/√fan_in), by a SplitMix64 generator seeded from [`TrainConfig::seed`], so a seed and a
//! training set fix the model bit for bit. Classes are the distinct labels in sorted order.

use std::collections::{BTreeMap, BTreeSet};
use std::ops::ControlFlow;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::optim::{AdamW, Optimizer, ParamsAdamW};
use candle_nn::{Linear, Module};

use crate::error::During;
use crate::objects::softmax;
use crate::tensor_file;
use crate::Error;
use topomap_weights::Entry;

/// Format tag in a saved model's metadata.
const FORMAT: &str = "topomap-place-mlp";
/// Version of the saved layout this build writes and reads.
const FORMAT_VERSION: u32 = 1;

/// Training hyper-parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainConfig {
    /// Units in the hidden layer (the paper: 20).
    pub hidden: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Optimisation steps, each on the whole training set.
    pub epochs: usize,
    /// Seed of the initial weights.
    pub seed: u64,
    /// Standardize each input dimension with the training set's mean and standard deviation; the model keeps
    /// them and applies them at prediction time.
    pub standardize: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            hidden: 20,
            lr: 1e-3,
            epochs: 1000,
            seed: 0,
            standardize: true,
        }
    }
}

/// Per-dimension standardization `x̂ = (x − mean) / std`.
#[derive(Debug, Clone, PartialEq)]
pub struct Standardization {
    /// Mean of each input dimension over the training set.
    pub mean: Vec<f32>,
    /// Standard deviation of each input dimension over the training set; 1 where the dimension is constant,
    /// which centres it without dividing by zero.
    pub std: Vec<f32>,
}

/// The network: input → hidden (ReLU) → one logit per class.
#[derive(Debug, Clone)]
pub struct Mlp {
    hidden: Linear,
    output: Linear,
}

impl Mlp {
    /// Logits `[N, classes]` of (already standardized) inputs `[N, m]`.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.output.forward(&self.hidden.forward(x)?.relu()?)
    }

    /// Input dimension m.
    pub fn input_dim(&self) -> usize {
        self.hidden.weight().dims()[1]
    }

    /// Hidden units.
    pub fn hidden_dim(&self) -> usize {
        self.hidden.weight().dims()[0]
    }

    /// Output classes.
    pub fn num_classes(&self) -> usize {
        self.output.weight().dims()[0]
    }

    fn tensors(&self) -> [(&'static str, &Tensor); 4] {
        [
            ("hidden.weight", self.hidden.weight()),
            (
                "hidden.bias",
                self.hidden.bias().expect("the hidden layer has a bias"),
            ),
            ("output.weight", self.output.weight()),
            (
                "output.bias",
                self.output.bias().expect("the output layer has a bias"),
            ),
        ]
    }
}

/// The class of one feature vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Index into [`PlaceModel::classes`] of the most probable class (ties to the lower index).
    pub class: usize,
    /// Softmax probability of every class, in [`PlaceModel::classes`] order.
    pub probs: Vec<f32>,
}

/// A trained place-category classifier: the network, its class names, and the input standardization.
#[derive(Debug, Clone)]
pub struct PlaceModel {
    mlp: Mlp,
    classes: Vec<String>,
    normalization: Option<Standardization>,
    /// What made the features it was trained on, as the caller recorded it (opaque JSON; metadata key
    /// `provenance`), where known.
    provenance: Option<String>,
}

impl PlaceModel {
    /// Trains on `labels.len()` feature vectors of dimension `m`, stored row-major in `features`.
    pub fn train<S: AsRef<str>>(
        features: &[f32],
        labels: &[S],
        m: usize,
        config: &TrainConfig,
    ) -> Result<Self, Error> {
        Self::train_with_progress(features, labels, m, config, &mut |_, _| {
            ControlFlow::Continue(())
        })
    }

    /// [`PlaceModel::train`], calling `on_epoch(epoch, loss)` after each epoch with the training loss of the
    /// parameters that epoch started from (epochs count from 0); `ControlFlow::Break` stops the training with
    /// [`Error::Stopped`] (a caller's Ctrl-C, say). Training whose loss becomes NaN or infinite
    /// (or whose final parameters are not finite) stops with [`Error::Diverged`]: a model that diverged is
    /// never returned.
    pub fn train_with_progress<S: AsRef<str>>(
        features: &[f32],
        labels: &[S],
        m: usize,
        config: &TrainConfig,
        on_epoch: &mut dyn FnMut(usize, f32) -> ControlFlow<()>,
    ) -> Result<Self, Error> {
        check_config(config)?;
        if labels.is_empty() {
            return Err(Error::EmptyTrainingSet);
        }
        let n = labels.len();
        check_features(features, n, m)?;
        let labels: Vec<&str> = labels.iter().map(AsRef::as_ref).collect();
        if let Some(row) = labels.iter().position(|l| l.is_empty()) {
            return Err(Error::EmptyLabel { row });
        }
        let classes: Vec<String> = labels
            .iter()
            .copied()
            .collect::<BTreeSet<_>>()
            .into_iter()
            .map(str::to_string)
            .collect();
        if classes.len() < 2 {
            return Err(Error::OneClass {
                class: classes[0].clone(),
            });
        }
        let targets: Vec<u32> = labels
            .iter()
            .map(|l| {
                classes
                    .binary_search_by(|c| c.as_str().cmp(l))
                    .expect("every label is a class") as u32
            })
            .collect();

        let normalization = config
            .standardize
            .then(|| Standardization::fit(features, m));
        let inputs = match &normalization {
            Some(s) => s.apply(features),
            None => features.to_vec(),
        };
        let mlp = fit(&inputs, &targets, m, classes.len(), config, on_epoch)?;
        Ok(Self {
            mlp,
            classes,
            normalization,
            provenance: None,
        })
    }

    /// Class and probabilities of each of the `n` feature vectors stored row-major in `features`.
    pub fn predict(&self, features: &[f32], n: usize) -> Result<Vec<Prediction>, Error> {
        let m = self.input_dim();
        if n == 0 || !features.len().is_multiple_of(n) {
            if n == 0 && features.is_empty() {
                return Ok(Vec::new());
            }
            return Err(Error::FeatureLen {
                len: features.len(),
                rows: n,
                dim: m,
            });
        }
        if features.len() / n != m {
            return Err(Error::FeatureDim {
                expected: m,
                got: features.len() / n,
            });
        }
        check_features(features, n, m)?;
        let inputs = match &self.normalization {
            Some(s) => s.apply(features),
            None => features.to_vec(),
        };
        let logits = Tensor::from_vec(inputs, (n, m), &Device::Cpu)
            .and_then(|x| self.mlp.forward(&x))
            .and_then(|z| z.to_vec2::<f32>())
            .during("classifying with the place MLP")?;
        Ok(logits
            .iter()
            .map(|z| {
                let probs = softmax(z);
                let class = argmax(&probs);
                Prediction { class, probs }
            })
            .collect())
    }

    /// Class names, sorted; output `k` of the network is `classes()[k]`.
    pub fn classes(&self) -> &[String] {
        &self.classes
    }

    /// Index of a class name, or an error listing the model's classes.
    pub fn class_index(&self, name: &str) -> Result<usize, Error> {
        self.classes
            .iter()
            .position(|c| c == name)
            .ok_or_else(|| Error::UnknownPlaceClass {
                name: name.to_string(),
                known: self.classes.clone(),
            })
    }

    /// Input feature dimension m.
    pub fn input_dim(&self) -> usize {
        self.mlp.input_dim()
    }

    /// The network.
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// The input standardization, if the model was trained with one.
    pub fn normalization(&self) -> Option<&Standardization> {
        self.normalization.as_ref()
    }

    /// The model as the bytes of one safetensors file: the layers under PyTorch-style names
    /// (`hidden.weight`, …), the standardization as `standardize.mean`/`standardize.std`, and in the header's
    /// `__metadata__` the format tag and version, class names (a JSON array), and dimensions. The same model
    /// always gives the same bytes. `topomap_io::placemodel::save` writes them atomically.
    pub fn to_bytes(&self) -> Result<Vec<u8>, Error> {
        let mut tensors: Vec<(&str, Vec<usize>, Vec<u8>)> = Vec::new();
        let mut push = |name: &'static str, t: &Tensor| -> Result<(), Error> {
            let values = t
                .flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .during("reading the place MLP weights")?;
            tensors.push((name, t.dims().to_vec(), f32_bytes(&values)));
            Ok(())
        };
        for (name, t) in self.mlp.tensors() {
            push(name, t)?;
        }
        if let Some(s) = &self.normalization {
            tensors.push(("standardize.mean", vec![s.mean.len()], f32_bytes(&s.mean)));
            tensors.push(("standardize.std", vec![s.std.len()], f32_bytes(&s.std)));
        }
        let metadata: BTreeMap<String, String> = [
            ("format", FORMAT.to_string()),
            ("format_version", FORMAT_VERSION.to_string()),
            (
                "classes",
                serde_json::to_string(&self.classes).expect("strings serialize"),
            ),
            ("input_dim", self.input_dim().to_string()),
            ("hidden", self.mlp.hidden_dim().to_string()),
            ("standardize", self.normalization.is_some().to_string()),
        ]
        .into_iter()
        .chain(self.provenance.clone().map(|p| ("provenance", p)))
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let entries: Vec<Entry> = tensors
            .iter()
            .map(|(name, shape, data)| Entry {
                name,
                dtype: safetensors::Dtype::F32,
                shape: shape.clone(),
                data,
            })
            .collect();
        Ok(topomap_weights::serialize(&entries, &metadata))
    }

    /// Reads a model file (the bytes of [`PlaceModel::to_bytes`]).
    pub fn load(path: &Path) -> Result<Self, Error> {
        let bytes = tensor_file::read(path)?;
        let file = tensor_file::parse(path, &bytes)?;
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|source| {
            Error::SafeTensors {
                path: path.to_path_buf(),
                source,
            }
        })?;
        let empty = Default::default();
        let meta = header.metadata().as_ref().unwrap_or(&empty);
        if meta.get("format").map(String::as_str) != Some(FORMAT) {
            return Err(Error::NotAPlaceModel {
                path: path.to_path_buf(),
                format: FORMAT,
            });
        }
        let version = meta.get("format_version").cloned().unwrap_or_default();
        if version != FORMAT_VERSION.to_string() {
            return Err(Error::UnsupportedVersion {
                path: path.to_path_buf(),
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let corrupt = |reason: String| Error::CorruptModel {
            path: path.to_path_buf(),
            reason,
        };
        let field = |key: &str| {
            meta.get(key)
                .ok_or_else(|| corrupt(format!("metadata has no {key:?}")))
        };
        let dim = |key: &str| -> Result<usize, Error> {
            let text = field(key)?;
            text.parse::<usize>()
                .ok()
                .filter(|&d| d > 0)
                .ok_or_else(|| {
                    corrupt(format!(
                        "metadata {key:?} is {text:?}, not a positive integer"
                    ))
                })
        };
        let classes: Vec<String> = serde_json::from_str(field("classes")?).map_err(|e| {
            corrupt(format!(
                "metadata \"classes\" is not a JSON array of strings: {e}"
            ))
        })?;
        let sorted_unique = classes.windows(2).all(|w| w[0] < w[1]);
        if classes.len() < 2 || !sorted_unique || classes.iter().any(String::is_empty) {
            return Err(corrupt(format!(
                "classes {classes:?} are not at least two distinct sorted names"
            )));
        }
        let (m, hidden, c) = (dim("input_dim")?, dim("hidden")?, classes.len());
        let standardize = match field("standardize")?.as_str() {
            "true" => true,
            "false" => false,
            other => {
                return Err(corrupt(format!(
                    "metadata \"standardize\" is {other:?}, not true/false"
                )))
            }
        };
        let load = |key: &str, shape: &[usize]| tensor_file::load_float(path, &file, key, shape);
        let mlp = Mlp {
            hidden: Linear::new(
                load("hidden.weight", &[hidden, m])?,
                Some(load("hidden.bias", &[hidden])?),
            ),
            output: Linear::new(
                load("output.weight", &[c, hidden])?,
                Some(load("output.bias", &[c])?),
            ),
        };
        let normalization = if standardize {
            let vector = |key: &str| {
                load(key, &[m])?
                    .to_vec1::<f32>()
                    .during("reading the standardization")
            };
            let s = Standardization {
                mean: vector("standardize.mean")?,
                std: vector("standardize.std")?,
            };
            if s.mean.iter().any(|v| !v.is_finite())
                || s.std.iter().any(|&v| !(v.is_finite() && v > 0.0))
            {
                return Err(corrupt(
                    "standardization has a non-finite mean or a non-positive std".into(),
                ));
            }
            Some(s)
        } else {
            None
        };
        Ok(Self {
            mlp,
            classes,
            normalization,
            provenance: meta.get("provenance").cloned(),
        })
    }

    /// What made the features the model was trained on, as recorded with [`PlaceModel::set_provenance`].
    pub fn provenance(&self) -> Option<&str> {
        self.provenance.as_deref()
    }

    /// Records what made the features the model was trained on (any JSON text; written with the model).
    pub fn set_provenance(&mut self, provenance: Option<String>) {
        self.provenance = provenance;
    }
}

impl Standardization {
    /// Mean and (population) standard deviation of each of the `m` columns of row-major `features`.
    fn fit(features: &[f32], m: usize) -> Self {
        let n = (features.len() / m) as f64;
        let mut sum = vec![0f64; m];
        let mut sum_sq = vec![0f64; m];
        for row in features.chunks_exact(m) {
            for (j, &x) in row.iter().enumerate() {
                sum[j] += f64::from(x);
                sum_sq[j] += f64::from(x) * f64::from(x);
            }
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        let std = sum_sq
            .iter()
            .zip(&mean)
            .map(|(sq, mu)| {
                let sd = (sq / n - mu * mu).max(0.0).sqrt() as f32;
                // Dimensions that (nearly) never vary in training carry no information; dividing by ~0 would
                // only blow up noise at prediction time.
                if sd > 1e-6 {
                    sd
                } else {
                    1.0
                }
            })
            .collect();
        Self {
            mean: mean.iter().map(|&v| v as f32).collect(),
            std,
        }
    }

    fn apply(&self, features: &[f32]) -> Vec<f32> {
        features
            .chunks_exact(self.mean.len())
            .flat_map(|row| {
                row.iter()
                    .zip(&self.mean)
                    .zip(&self.std)
                    .map(|((x, mu), sd)| (x - mu) / sd)
            })
            .collect()
    }
}

/// Initializes and trains the network on prepared inputs; [`Error::Diverged`] as soon as a loss is not finite.
fn fit(
    inputs: &[f32],
    targets: &[u32],
    m: usize,
    classes: usize,
    config: &TrainConfig,
    on_epoch: &mut dyn FnMut(usize, f32) -> ControlFlow<()>,
) -> Result<Mlp, Error> {
    let diverged = |epoch, loss| Error::Diverged {
        epoch,
        loss,
        lr: config.lr,
    };
    let during = "training the place MLP";
    let (mlp, x, y, mut optimizer) = setup(inputs, targets, m, classes, config).during(during)?;
    let loss_of = |mlp: &Mlp| candle_nn::loss::cross_entropy(&mlp.forward(&x)?, &y);
    for epoch in 0..config.epochs {
        let loss = loss_of(&mlp).during(during)?;
        let value = loss.to_scalar::<f32>().during(during)?;
        if !value.is_finite() {
            return Err(diverged(epoch, value));
        }
        optimizer.backward_step(&loss).during(during)?;
        if on_epoch(epoch, value).is_break() {
            return Err(Error::Stopped { epoch });
        }
    }
    // The last step's parameters have no loss yet. An infinite weight can still leave the loss finite (a
    // bias of −∞), so the weights are checked too.
    let loss = loss_of(&mlp)
        .and_then(|l| l.to_scalar::<f32>())
        .during(during)?;
    let weights_finite = mlp.tensors().iter().try_fold(true, |ok, (_, t)| {
        let values = t.flatten_all()?.to_vec1::<f32>()?;
        candle_core::Result::Ok(ok && values.iter().all(|v| v.is_finite()))
    });
    if !(loss.is_finite() && weights_finite.during(during)?) {
        return Err(diverged(config.epochs, loss));
    }
    // The trained tensors still belong to the optimizer's variables; detach them from the autograd graph.
    let detach = |l: &Linear| Linear::new(l.weight().detach(), l.bias().map(Tensor::detach));
    Ok(Mlp {
        hidden: detach(&mlp.hidden),
        output: detach(&mlp.output),
    })
}

/// The initial network (its tensors are the optimizer's variables), the inputs and targets as tensors, and
/// the optimizer.
fn setup(
    inputs: &[f32],
    targets: &[u32],
    m: usize,
    classes: usize,
    config: &TrainConfig,
) -> candle_core::Result<(Mlp, Tensor, Tensor, AdamW)> {
    let device = Device::Cpu;
    let n = targets.len();
    let mut rng = SplitMix64(config.seed);
    let h = config.hidden;
    let w1 = Var::from_tensor(&rng.linear_init((h, m), m, &device)?)?;
    let b1 = Var::from_tensor(&rng.linear_init(h, m, &device)?)?;
    let w2 = Var::from_tensor(&rng.linear_init((classes, h), h, &device)?)?;
    let b2 = Var::from_tensor(&rng.linear_init(classes, h, &device)?)?;
    let mlp = Mlp {
        hidden: Linear::new(w1.as_tensor().clone(), Some(b1.as_tensor().clone())),
        output: Linear::new(w2.as_tensor().clone(), Some(b2.as_tensor().clone())),
    };
    let params = ParamsAdamW {
        lr: config.lr,
        weight_decay: 0.0,
        ..ParamsAdamW::default()
    };
    let optimizer = AdamW::new(vec![w1, b1, w2, b2], params)?;
    let x = Tensor::from_slice(inputs, (n, m), &device)?;
    let y = Tensor::from_slice(targets, n, &device)?;
    Ok((mlp, x, y, optimizer))
}

/// SplitMix64 (Steele, Lea & Flood 2014): a tiny generator whose stream is fixed by its seed alone, so the
/// initial weights do not depend on candle's or any global RNG.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1), from the top 24 bits (exactly representable in f32).
    fn next_unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// PyTorch `nn.Linear`'s default init: U(−1/√fan_in, 1/√fan_in) for weights and biases alike.
    fn linear_init<S: Into<candle_core::Shape>>(
        &mut self,
        shape: S,
        fan_in: usize,
        device: &Device,
    ) -> candle_core::Result<Tensor> {
        let shape = shape.into();
        let bound = 1.0 / (fan_in as f32).sqrt();
        let values: Vec<f32> = (0..shape.elem_count())
            .map(|_| (2.0 * self.next_unit() - 1.0) * bound)
            .collect();
        Tensor::from_vec(values, shape, device)?.to_dtype(DType::F32)
    }
}

fn check_config(config: &TrainConfig) -> Result<(), Error> {
    if config.hidden == 0 {
        return Err(Error::Config(
            "the hidden layer needs at least one unit".into(),
        ));
    }
    if !(config.lr.is_finite() && config.lr > 0.0) {
        return Err(Error::Config(format!(
            "learning rate {} is not a positive number",
            config.lr
        )));
    }
    if config.epochs == 0 {
        return Err(Error::Config("training needs at least one epoch".into()));
    }
    Ok(())
}

/// `features` holds `n` finite rows of `m` values.
fn check_features(features: &[f32], n: usize, m: usize) -> Result<(), Error> {
    if m == 0 || features.len() != n * m {
        return Err(Error::FeatureLen {
            len: features.len(),
            rows: n,
            dim: m,
        });
    }
    if let Some(i) = features.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFinite {
            row: i / m,
            column: i % m,
            value: features[i],
        });
    }
    Ok(())
}

/// Index of the largest value, the lower index on ties.
fn argmax(values: &[f32]) -> usize {
    values
        .iter()
        .enumerate()
        .fold(0, |best, (i, &v)| if v > values[best] { i } else { best })
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const EPS: f32 = 1e-6;

    /// Three well separated Gaussian blobs in 5-d, 40 points each, labelled "a", "b", "c".
    fn blobs(seed: u64) -> (Vec<f32>, Vec<String>) {
        let mut rng = SplitMix64(seed);
        let mut gaussian = || {
            // Box–Muller; 1 − u keeps the log argument in (0, 1].
            let (u, v) = (1.0 - rng.next_unit(), rng.next_unit());
            (-2.0 * u.ln()).sqrt() * (std::f32::consts::TAU * v).cos()
        };
        let centres = [
            [3.0, 0.0, 0.0, 1.0, 0.0],
            [0.0, 3.0, 0.0, 0.0, 1.0],
            [0.0, 0.0, 3.0, -1.0, 0.0],
        ];
        let (mut features, mut labels) = (Vec::new(), Vec::new());
        for i in 0..120 {
            let k = i % 3;
            features.extend(centres[k].iter().map(|c| c + 0.5 * gaussian()));
            labels.push(["a", "b", "c"][k].to_string());
        }
        (features, labels)
    }

    fn config(seed: u64) -> TrainConfig {
        TrainConfig {
            epochs: 300,
            lr: 1e-2,
            seed,
            ..TrainConfig::default()
        }
    }

    fn weights(model: &PlaceModel) -> Vec<Vec<f32>> {
        model
            .mlp()
            .tensors()
            .iter()
            .map(|(_, t)| t.flatten_all().unwrap().to_vec1::<f32>().unwrap())
            .collect()
    }

    fn accuracy(model: &PlaceModel, features: &[f32], labels: &[String]) -> f64 {
        let predictions = model.predict(features, labels.len()).unwrap();
        let right = predictions
            .iter()
            .zip(labels)
            .filter(|(p, l)| &model.classes()[p.class] == *l)
            .count();
        right as f64 / labels.len() as f64
    }

    #[test]
    fn splitmix64_matches_the_reference_stream() {
        // First outputs of the reference implementation (Vigna's splitmix64.c) for seed 0.
        let mut rng = SplitMix64(0);
        assert_eq!(rng.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(rng.next_u64(), 0x6E78_9E6A_A1B9_65F4);
    }

    #[test]
    fn initial_weights_lie_within_the_pytorch_bound() {
        let t = SplitMix64(7)
            .linear_init((20, 16), 16, &Device::Cpu)
            .unwrap();
        let values = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // 1/√16 = 0.25.
        assert!(values.iter().all(|v| v.abs() <= 0.25));
        assert!(
            values.iter().any(|v| v.abs() > 0.2),
            "the draws should fill the range"
        );
    }

    #[test]
    fn forward_by_hand() {
        // x = (1, 2); W₁ = [[1, 0], [0, −1]], b₁ = 0 → h = ReLU(1, −2) = (1, 0);
        // W₂ = I, b₂ = (0, ln 3) → z = (1, ln 3) → p = (e, 3) / (e + 3) = (0.475367, 0.524633).
        let t = |v: Vec<f32>, s: (usize, usize)| Tensor::from_vec(v, s, &Device::Cpu).unwrap();
        let model = PlaceModel {
            mlp: Mlp {
                hidden: Linear::new(
                    t(vec![1., 0., 0., -1.], (2, 2)),
                    Some(t(vec![0., 0.], (1, 2)).squeeze(0).unwrap()),
                ),
                output: Linear::new(
                    t(vec![1., 0., 0., 1.], (2, 2)),
                    Some(t(vec![0., 3f32.ln()], (1, 2)).squeeze(0).unwrap()),
                ),
            },
            classes: vec!["x".into(), "y".into()],
            normalization: None,
            provenance: None,
        };
        let p = model.predict(&[1., 2.], 1).unwrap();
        assert_eq!(p[0].class, 1);
        assert_relative_eq!(p[0].probs[0], 0.475_367, epsilon = EPS);
        assert_relative_eq!(p[0].probs[1], 0.524_633, epsilon = EPS);
    }

    #[test]
    fn standardization_by_hand() {
        // Column 0: (1, 3) → mean 2, std 1. Column 1: (5, 5) → mean 5, constant → std 1.
        let s = Standardization::fit(&[1., 5., 3., 5.], 2);
        assert_eq!(s.mean, vec![2., 5.]);
        assert_eq!(s.std, vec![1., 1.]);
        assert_eq!(s.apply(&[1., 5., 4., 6.]), vec![-1., 0., 2., 1.]);
    }

    #[test]
    fn argmax_breaks_ties_by_lower_index() {
        assert_eq!(argmax(&[0.2, 0.4, 0.4]), 1);
        assert_eq!(argmax(&[0.5, 0.5]), 0);
    }

    #[test]
    fn a_break_from_on_epoch_stops_the_training_after_that_epoch() {
        let (features, labels) = blobs(1);
        let mut seen = Vec::new();
        let err =
            PlaceModel::train_with_progress(&features, &labels, 5, &config(3), &mut |e, _| {
                seen.push(e);
                if e == 2 {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            })
            .unwrap_err();
        assert!(matches!(err, Error::Stopped { epoch: 2 }), "{err}");
        assert_eq!(seen, [0, 1, 2]);
    }

    #[test]
    fn learns_separable_blobs_to_full_training_accuracy() {
        let (features, labels) = blobs(1);
        let mut losses = Vec::new();
        let model =
            PlaceModel::train_with_progress(&features, &labels, 5, &config(3), &mut |e, l| {
                losses.push((e, l));
                ControlFlow::Continue(())
            })
            .unwrap();
        assert_eq!(model.classes(), ["a", "b", "c"]);
        assert_eq!(accuracy(&model, &features, &labels), 1.0);
        // Held-out points from the same blobs.
        let (test_features, test_labels) = blobs(2);
        assert!(accuracy(&model, &test_features, &test_labels) > 0.95);
        assert_eq!(losses.len(), 300);
        assert!(losses.iter().enumerate().all(|(i, &(e, _))| i == e));
        assert!(
            losses[299].1 < 0.1 * losses[0].1,
            "loss {} → {}",
            losses[0].1,
            losses[299].1
        );
        for p in model.predict(&features[..10], 2).unwrap() {
            assert_relative_eq!(p.probs.iter().sum::<f32>(), 1.0, epsilon = 1e-5);
        }
    }

    #[test]
    fn same_seed_same_model_bit_for_bit_other_seed_differs() {
        let (features, labels) = blobs(1);
        let a = PlaceModel::train(&features, &labels, 5, &config(11)).unwrap();
        let b = PlaceModel::train(&features, &labels, 5, &config(11)).unwrap();
        let c = PlaceModel::train(&features, &labels, 5, &config(12)).unwrap();
        let bits = |m: &PlaceModel| -> Vec<u32> {
            weights(m).concat().iter().map(|v| v.to_bits()).collect()
        };
        assert_eq!(bits(&a), bits(&b));
        assert_ne!(bits(&a), bits(&c));
        assert_eq!(
            a.predict(&features, 120).unwrap(),
            b.predict(&features, 120).unwrap()
        );
    }

    #[test]
    fn save_load_round_trip_predicts_identically() {
        let dir = tempfile::tempdir().unwrap();
        let (features, labels) = blobs(1);
        for standardize in [true, false] {
            let config = TrainConfig {
                standardize,
                hidden: 7,
                ..config(5)
            };
            let model = PlaceModel::train(&features, &labels, 5, &config).unwrap();
            let path = dir.path().join(format!("places-{standardize}.safetensors"));
            std::fs::write(&path, model.to_bytes().unwrap()).unwrap();
            let loaded = PlaceModel::load(&path).unwrap();
            assert_eq!(loaded.classes(), model.classes());
            assert_eq!(loaded.normalization(), model.normalization());
            assert_eq!(loaded.mlp().hidden_dim(), 7);
            assert_eq!(weights(&loaded), weights(&model));
            assert_eq!(
                loaded.predict(&features, 120).unwrap(),
                model.predict(&features, 120).unwrap()
            );
        }
        // Saving over an existing model replaces it and leaves no temporary file.
        let path = dir.path().join("places-true.safetensors");
        let model = PlaceModel::train(&features, &labels, 5, &config(6)).unwrap();
        std::fs::write(&path, model.to_bytes().unwrap()).unwrap();
        assert_eq!(weights(&PlaceModel::load(&path).unwrap()), weights(&model));
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
    }

    #[test]
    fn training_input_errors() {
        let c = config(0);
        let no_labels: [&str; 0] = [];
        assert!(matches!(
            PlaceModel::train(&[], &no_labels, 2, &c),
            Err(Error::EmptyTrainingSet)
        ));
        let err = PlaceModel::train(&[1., 2., 3., 4.], &["a", "b", "a"], 2, &c).unwrap_err();
        assert!(
            matches!(
                err,
                Error::FeatureLen {
                    len: 4,
                    rows: 3,
                    dim: 2
                }
            ),
            "{err}"
        );
        let err = PlaceModel::train(&[1., 2., 3., 4.], &["a", ""], 2, &c).unwrap_err();
        assert!(matches!(err, Error::EmptyLabel { row: 1 }), "{err}");
        let err = PlaceModel::train(&[1., 2., 3., 4.], &["a", "a"], 2, &c).unwrap_err();
        assert!(
            matches!(&err, Error::OneClass { class } if class == "a"),
            "{err}"
        );
        let err = PlaceModel::train(&[1., 2., f32::NAN, 4.], &["a", "b"], 2, &c).unwrap_err();
        assert!(
            matches!(
                err,
                Error::NonFinite {
                    row: 1,
                    column: 0,
                    ..
                }
            ),
            "{err}"
        );
        for bad in [
            TrainConfig {
                hidden: 0,
                ..c.clone()
            },
            TrainConfig {
                lr: 0.0,
                ..c.clone()
            },
            TrainConfig {
                lr: f64::NAN,
                ..c.clone()
            },
            TrainConfig {
                epochs: 0,
                ..c.clone()
            },
        ] {
            assert!(matches!(
                PlaceModel::train(&[1., 2., 3., 4.], &["a", "b"], 2, &bad),
                Err(Error::Config(_))
            ));
        }
    }

    #[test]
    fn prediction_input_errors() {
        let (features, labels) = blobs(1);
        let model = PlaceModel::train(
            &features,
            &labels,
            5,
            &TrainConfig {
                epochs: 1,
                ..config(0)
            },
        )
        .unwrap();
        let err = model.predict(&[0.0; 8], 2).unwrap_err();
        assert!(
            matches!(
                err,
                Error::FeatureDim {
                    expected: 5,
                    got: 4
                }
            ),
            "{err}"
        );
        assert!(
            err.to_string().contains("5-d") && err.to_string().contains("4-d"),
            "{err}"
        );
        assert!(matches!(
            model.predict(&[0.0; 7], 2),
            Err(Error::FeatureLen { .. })
        ));
        assert!(matches!(
            model.predict(&[0.0; 5], 0),
            Err(Error::FeatureLen { .. })
        ));
        assert_eq!(model.predict(&[], 0).unwrap(), vec![]);
        assert_eq!(model.class_index("b").unwrap(), 1);
        let err = model.class_index("kitchen").unwrap_err().to_string();
        assert!(err.contains("kitchen") && err.contains("\"a\""), "{err}");
    }

    #[test]
    fn diverged_training_is_an_error_naming_the_epoch() {
        let (features, labels) = blobs(1);
        for epochs in [1, 300] {
            let config = TrainConfig {
                lr: 1e30,
                epochs,
                ..config(0)
            };
            let mut last = None;
            let err =
                PlaceModel::train_with_progress(&features, &labels, 5, &config, &mut |e, _| {
                    last = Some(e);
                    ControlFlow::Continue(())
                })
                .unwrap_err();
            let Error::Diverged { epoch, loss, lr } = err else {
                panic!("{err}");
            };
            assert!(!loss.is_finite() && lr == 1e30, "{err}");
            // Every epoch before the diverged one was reported; with one epoch, the parameters after it
            // (epoch 1) are the ones that diverged.
            assert_eq!(last.map_or(0, |e| e + 1), epoch, "{err}");
            assert!(epoch <= epochs);
            let text = err.to_string();
            assert!(
                text.contains(&format!("diverged at epoch {epoch} (loss {loss})"))
                    && text.contains("lower --lr"),
                "{text}"
            );
        }
    }

    #[test]
    fn load_refuses_non_finite_tensors() {
        let dir = tempfile::tempdir().unwrap();
        let (features, labels) = blobs(1);
        let model = PlaceModel::train(&features, &labels, 5, &config(0)).unwrap();
        let output = model.mlp.output.weight();
        let mut values = output.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        values[4] = f32::NAN;
        let weight = Tensor::from_vec(values, output.dims(), &Device::Cpu).unwrap();
        let nan_weight = PlaceModel {
            mlp: Mlp {
                hidden: model.mlp.hidden.clone(),
                output: Linear::new(weight, model.mlp.output.bias().cloned()),
            },
            ..model.clone()
        };
        let mut mean = model.normalization.clone().unwrap();
        mean.mean[2] = f32::INFINITY;
        let inf_mean = PlaceModel {
            normalization: Some(mean),
            ..model.clone()
        };
        for (model, key, index, name) in [
            (nan_weight, "output.weight", 4, "nan.safetensors"),
            (inf_mean, "standardize.mean", 2, "inf.safetensors"),
        ] {
            let path = dir.path().join(name);
            std::fs::write(&path, model.to_bytes().unwrap()).unwrap();
            let err = PlaceModel::load(&path).unwrap_err();
            assert!(
                matches!(&err, Error::NonFiniteTensor { path: p, key: k, index: i, .. }
                    if p == &path && k == key && *i == index),
                "{err}"
            );
            let text = err.to_string();
            assert!(text.contains(name) && text.contains(key), "{text}");
        }
    }

    #[test]
    fn saving_is_deterministic() {
        let dir = tempfile::tempdir().unwrap();
        let (features, labels) = blobs(1);
        let a = PlaceModel::train(&features, &labels, 5, &config(3)).unwrap();
        let b = PlaceModel::train(&features, &labels, 5, &config(3)).unwrap();
        let paths: Vec<std::path::PathBuf> = ["a1", "a2", "b"]
            .iter()
            .map(|n| dir.path().join(format!("{n}.safetensors")))
            .collect();
        std::fs::write(&paths[0], a.to_bytes().unwrap()).unwrap();
        std::fs::write(&paths[1], a.to_bytes().unwrap()).unwrap();
        std::fs::write(&paths[2], b.to_bytes().unwrap()).unwrap();
        let bytes: Vec<Vec<u8>> = paths.iter().map(|p| std::fs::read(p).unwrap()).collect();
        // `assert!` rather than `assert_eq!`: a failure would print two files' bytes.
        assert!(bytes[0] == bytes[1], "the same model saved twice differs");
        assert!(
            bytes[0] == bytes[2],
            "two trainings with the same seed differ"
        );
    }

    #[test]
    fn load_errors() {
        let dir = tempfile::tempdir().unwrap();
        let (features, labels) = blobs(1);
        let model = PlaceModel::train(
            &features,
            &labels,
            5,
            &TrainConfig {
                epochs: 1,
                ..config(0)
            },
        )
        .unwrap();
        let good = dir.path().join("good.safetensors");
        std::fs::write(&good, model.to_bytes().unwrap()).unwrap();
        let bytes = std::fs::read(&good).unwrap();
        let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let meta = header.metadata().clone().unwrap();

        // Rewrites the good model with edited metadata and without the tensors named in `drop`.
        let rewrite = |name: &str,
                       edit: &dyn Fn(&mut std::collections::HashMap<String, String>),
                       drop: &[&str]| {
            let mut meta = meta.clone();
            edit(&mut meta);
            let tensors: Vec<_> = file
                .tensors()
                .into_iter()
                .filter(|(k, _)| !drop.contains(&k.as_str()))
                .collect();
            let path = dir.path().join(name);
            std::fs::write(&path, safetensors::serialize(tensors, Some(meta)).unwrap()).unwrap();
            PlaceModel::load(&path).unwrap_err()
        };
        let err = rewrite("other.safetensors", &|m| drop(m.remove("format")), &[]);
        assert!(matches!(err, Error::NotAPlaceModel { .. }), "{err}");
        let err = rewrite(
            "v2.safetensors",
            &|m| drop(m.insert("format_version".into(), "2".into())),
            &[],
        );
        assert!(
            matches!(&err, Error::UnsupportedVersion { found, supported: 1, .. } if found == "2"),
            "{err}"
        );
        let err = rewrite(
            "classes.safetensors",
            &|m| drop(m.insert("classes".into(), "[\"a\"".into())),
            &[],
        );
        assert!(matches!(err, Error::CorruptModel { .. }), "{err}");
        let err = rewrite(
            "unsorted.safetensors",
            &|m| drop(m.insert("classes".into(), r#"["b","a","c"]"#.into())),
            &[],
        );
        assert!(matches!(err, Error::CorruptModel { .. }), "{err}");
        let err = rewrite(
            "dim.safetensors",
            &|m| drop(m.insert("input_dim".into(), "6".into())),
            &[],
        );
        assert!(
            matches!(&err, Error::TensorMismatch { key, .. } if key == "hidden.weight"),
            "{err}"
        );
        let err = rewrite("missing.safetensors", &|_| {}, &["output.bias"]);
        assert!(
            matches!(&err, Error::MissingTensor { key, .. } if key == "output.bias"),
            "{err}"
        );

        let garbage = dir.path().join("garbage.safetensors");
        std::fs::write(&garbage, [7u8; 64]).unwrap();
        assert!(matches!(
            PlaceModel::load(&garbage),
            Err(Error::SafeTensors { .. })
        ));
        assert!(matches!(
            PlaceModel::load(&dir.path().join("absent")),
            Err(Error::Io { .. })
        ));
    }
}
