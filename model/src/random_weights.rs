//! Deterministic pseudo-random GoogLeNet weights in torchvision's exact `state_dict` layout, for
//! tests and demos where the pretrained weights are not available. The layout includes `aux1.*`,
//! `aux2.*` and `*.num_batches_tracked`, so a written file looks like a converted checkpoint. The
//! same formula gives EfficientNet-Lite0 weights in the layout of its checkpoint
//! ([`efficientnet_lite0_weights`](crate::random_weights::efficientnet_lite0_weights)).
//!
//! Every value comes from a counter-based formula that `model/fixtures/make_fixtures.py`
//! implements again, bit for bit, so the parity fixture stores outputs only:
//!
//! ```text
//! mix(z)  = splitmix64's finalizer, all arithmetic mod 2^64:
//!           z ^= z >> 30;  z *= 0xBF58476D1CE4E5B9;  z ^= z >> 27;  z *= 0x94D049BB133111EB;  z ^ (z >> 31)
//! base    = mix(seed) XOR fnv1a64(UTF-8 bytes of the key)
//! h_i     = mix(base + (i + 1)·0x9E3779B97F4A7C15)     element i, row-major (splitmix64's i-th output)
//! t_i     = ((h_i >> 40) + 0.5) / 2^24                 a 24-bit uniform in (0, 1), exact in f64
//! value_i = f32(lo + (hi − lo)·t_i)                    computed in f64 (no FMA), rounded once to f32
//! ```
//!
//! Each step is exact or a single correctly rounded IEEE operation, so any language gets the same
//! bits. The range `[lo, hi)` of each tensor ([`value_range`](crate::random_weights::value_range)) keeps activations healthy through
//! all nine inception blocks (the pooled features have a standard deviation near 2), where
//! torchvision's own `init_weights` lets them vanish to ~1e-11 and makes any tolerance meaningless:
//!
//! | tensor                                  | lo, hi              | why                                  |
//! |-----------------------------------------|---------------------|--------------------------------------|
//! | conv weight, fan_in = c_in·k_h·k_w      | ±√(6/fan_in)        | He-uniform (variance 2/fan_in): ReLU layers keep their scale |
//! | linear weight, fan_in = in features     | ±√(3/fan_in)        | variance 1/fan_in: logits of order 1 |
//! | BatchNorm weight (γ)                    | 0.6, 1.4            | away from 1, so a dropped γ shows    |
//! | BatchNorm bias (β), running mean        | −0.2, 0.2           | away from 0, so a dropped term shows |
//! | BatchNorm running variance              | 0.6, 1.6            | away from 1                          |
//! | any other 1-d tensor (linear biases)    | −0.1, 0.1           |                                      |
//! | `input` (see [`input_batch`](crate::random_weights::input_batch))           | −2, 2               | the span of ImageNet-normalized pixels |
//!
//! A BatchNorm's tensors are those of a module named `bn` (torchvision's `conv1.bn.weight`) or
//! `_bn` and a digit (the EfficientNet checkpoint's `_bn0.weight`, `_blocks.3._bn1.running_var`).
//! `num_batches_tracked` is an i64 scalar 0; the network never reads it.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};

use crate::googlenet::tensor_shapes;
use crate::{efficientnet_lite0, Error};
use crate::{INPUT_SIZE, NUM_CLASSES};

/// splitmix64's increment, the golden ratio in 64-bit fixed point.
const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// The key under which [`input_batch`] draws its values.
pub const INPUT_KEY: &str = "input";

fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn fnv1a64(key: &str) -> u64 {
    key.bytes().fold(0xCBF2_9CE4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01B3)
    })
}

/// The `[lo, hi)` range of the values of tensor `key` of shape `shape` (see the module table).
pub fn value_range(key: &str, shape: &[usize]) -> (f64, f64) {
    let fan_in = || shape[1..].iter().product::<usize>() as f64;
    let symmetric = |a: f64| (-a, a);
    if key == INPUT_KEY {
        (-2.0, 2.0)
    } else if shape.len() == 4 {
        symmetric((6.0 / fan_in()).sqrt())
    } else if shape.len() == 2 {
        symmetric((3.0 / fan_in()).sqrt())
    } else {
        match batch_norm_tensor(key) {
            Some("weight") => (0.6, 1.4),
            Some("bias" | "running_mean") => (-0.2, 0.2),
            Some("running_var") => (0.6, 1.6),
            _ => (-0.1, 0.1),
        }
    }
}

/// The tensor's name within its module (`weight`, `running_var`, …) if `key` belongs to a
/// BatchNorm: a module named `bn`, or `_bn` and digits.
fn batch_norm_tensor(key: &str) -> Option<&str> {
    let (module, name) = key.rsplit_once('.')?;
    let module = module.rsplit('.').next()?;
    let numbered = module
        .strip_prefix("_bn")
        .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
    (module == "bn" || numbered).then_some(name)
}

/// The values of tensor `key` (row-major, `shape.iter().product()` of them) for `seed`, by the
/// module's formula.
pub fn tensor_values(seed: u64, key: &str, shape: &[usize]) -> Vec<f32> {
    let (lo, hi) = value_range(key, shape);
    let base = mix(seed) ^ fnv1a64(key);
    let n = shape.iter().product::<usize>() as u64;
    (1..=n)
        .map(|i| {
            let h = mix(base.wrapping_add(i.wrapping_mul(GAMMA)));
            let t = ((h >> 40) as f64 + 0.5) / (1u64 << 24) as f64;
            (lo + (hi - lo) * t) as f32
        })
        .collect()
}

/// A deterministic N×3×224×224 input batch in the range of ImageNet-normalized pixels. Image k is
/// the same whatever N is (the values are drawn row-major under the one key [`INPUT_KEY`]).
pub fn input_batch(seed: u64, n: usize, device: &Device) -> Result<Tensor, Error> {
    let shape = [n, 3, INPUT_SIZE, INPUT_SIZE];
    Ok(Tensor::from_vec(
        tensor_values(seed, INPUT_KEY, &shape),
        &shape,
        device,
    )?)
}

/// The `(key, shape)` of the auxiliary heads, which torchvision's checkpoint holds and the
/// network in eval mode never reads.
fn aux_shapes() -> Vec<(String, Vec<usize>)> {
    [("aux1", 512), ("aux2", 528)]
        .into_iter()
        .flat_map(|(aux, c_in)| {
            let bn = ["weight", "bias", "running_mean", "running_var"]
                .map(|name| (format!("{aux}.conv.bn.{name}"), vec![128]));
            [(format!("{aux}.conv.conv.weight"), vec![128, c_in, 1, 1])]
                .into_iter()
                .chain(bn)
                .chain([
                    (format!("{aux}.fc1.weight"), vec![1024, 2048]),
                    (format!("{aux}.fc1.bias"), vec![1024]),
                    (format!("{aux}.fc2.weight"), vec![NUM_CLASSES, 1024]),
                    (format!("{aux}.fc2.bias"), vec![NUM_CLASSES]),
                ])
        })
        .collect()
}

/// All 364 tensors of torchvision's GoogLeNet `state_dict` (with `aux_logits=True`) for `seed`,
/// on the CPU: f32 values by the module's formula, and an i64 scalar 0 for each
/// `num_batches_tracked`.
pub fn googlenet_weights(seed: u64) -> Result<Vec<(String, Tensor)>, Error> {
    weights_of(seed, tensor_shapes().into_iter().chain(aux_shapes()))
}

/// All 296 tensors of the EfficientNet-Lite0 checkpoint's `state_dict` for `seed`, on the CPU, as
/// [`googlenet_weights`] makes them.
pub fn efficientnet_lite0_weights(seed: u64) -> Result<Vec<(String, Tensor)>, Error> {
    weights_of(seed, efficientnet_lite0::tensor_shapes())
}

/// The formula's tensors of `shapes`, with a `num_batches_tracked` beside each running variance.
fn weights_of(
    seed: u64,
    shapes: impl IntoIterator<Item = (String, Vec<usize>)>,
) -> Result<Vec<(String, Tensor)>, Error> {
    let mut weights = Vec::new();
    for (key, shape) in shapes {
        let values = Tensor::from_vec(tensor_values(seed, &key, &shape), shape, &Device::Cpu)?;
        if let Some(bn) = key.strip_suffix(".running_var") {
            weights.push((
                format!("{bn}.num_batches_tracked"),
                Tensor::new(0i64, &Device::Cpu)?,
            ));
        }
        weights.push((key, values));
    }
    Ok(weights)
}

/// Writes [`googlenet_weights`] for `seed` to a safetensors file at `path`.
pub fn write_googlenet_weights(path: &Path, seed: u64) -> Result<(), Error> {
    write_weights(path, googlenet_weights(seed)?)
}

/// Writes [`efficientnet_lite0_weights`] for `seed` to a safetensors file at `path`.
pub fn write_efficientnet_lite0_weights(path: &Path, seed: u64) -> Result<(), Error> {
    write_weights(path, efficientnet_lite0_weights(seed)?)
}

fn write_weights(path: &Path, weights: Vec<(String, Tensor)>) -> Result<(), Error> {
    let weights: HashMap<String, Tensor> = weights.into_iter().collect();
    candle_core::safetensors::save(&weights, path).map_err(|source| Error::WriteWeights {
        path: path.to_owned(),
        source,
    })
}
