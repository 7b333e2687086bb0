//! GoogLeNet (Inception v1) as torchvision builds it, for CPU inference in candle.
//!
//! Szegedy et al., "Going Deeper with Convolutions", CVPR 2015 (arXiv:1409.4842). The code
//! mirrors torchvision's `torchvision/models/googlenet.py` (0.29) configured the way its ImageNet
//! weights (`GoogLeNet_Weights.IMAGENET1K_V1`) are used: `transform_input=True`, eval mode, no
//! auxiliary heads. Tensors are read under their `state_dict` keys unchanged
//! (`inception3a.branch2.1.conv.weight`, `fc.bias`, …); `aux1.*`, `aux2.*` and
//! `*.num_batches_tracked` are never read.
//!
//! The details the pretrained weights depend on are marked where they happen: `transform_input`,
//! BatchNorm eps = 1e-3, `ceil_mode=True` max-pools, and the "5x5" branch being 3x3 (torchvision
//! pytorch/vision#906). Dropout (p = 0.2, before `fc`) is the identity in eval mode.
//!
//! [`BatchNormMode::Separate`](crate::googlenet::BatchNormMode::Separate) evaluates every BatchNorm from its four stored tensors as PyTorch
//! does, and is the readable reference; [`BatchNormMode::Folded`](crate::googlenet::BatchNormMode::Folded) folds each BatchNorm into its
//! convolution at load time. The parity tests hold both to torchvision's outputs.

use std::path::Path;
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Module, ModuleT, Shape, Tensor};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{BatchNorm, BatchNormConfig, Conv2d, Conv2dConfig, Init, Linear, VarBuilder};

use crate::error::{ShapeMismatch, WeightProblems};
use crate::{Error, NUM_CLASSES};

/// Length of the feature vector: the pooled output of `inception5b`, the input of `fc`.
pub const FEATURE_DIM: usize = 1024;
/// The network's name in error messages.
const NETWORK: &str = "torchvision's GoogLeNet";

/// torchvision's `BasicConv2d` builds `BatchNorm2d(eps=0.001)`, not PyTorch's default 1e-5.
const BN_EPS: f64 = 1e-3;

/// The per-channel statistics torchvision's eval transform normalizes with.
pub(crate) use crate::preprocess::{MEAN as IMAGENET_MEAN, STD as IMAGENET_STD};

/// The nine inception blocks, with torchvision's `Inception(...)` arguments.
#[rustfmt::skip]
pub(crate) const INCEPTION: [(&str, [usize; 7]); 9] = [
    //               in  1x1 3x3red 3x3 5x5red 5x5 pool_proj
    ("inception3a", [192,  64,  96, 128,  16,  32,  32]),
    ("inception3b", [256, 128, 128, 192,  32,  96,  64]),
    ("inception4a", [480, 192,  96, 208,  16,  48,  64]),
    ("inception4b", [512, 160, 112, 224,  24,  64,  64]),
    ("inception4c", [512, 128, 128, 256,  24,  64,  64]),
    ("inception4d", [512, 112, 144, 288,  32,  64,  64]),
    ("inception4e", [528, 256, 160, 320,  32, 128, 128]),
    ("inception5a", [832, 256, 160, 320,  32, 128, 128]),
    ("inception5b", [832, 384, 192, 384,  48, 128, 128]),
];

/// How each convolution's BatchNorm is evaluated.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum BatchNormMode {
    /// Conv, then eval-mode BatchNorm `(x − μ)/√(σ² + ε)·γ + β`, as PyTorch computes it.
    #[default]
    Separate,
    /// BatchNorm folded into the conv at load time: weights scaled by `s = γ/√(σ² + ε)` per
    /// output channel, bias `β − μ·s`. Same function, one pass less over every activation.
    Folded,
}

/// torchvision's `BasicConv2d`: conv (no bias) → BatchNorm → ReLU.
#[derive(Debug, Clone)]
pub(crate) enum BasicConv2d {
    Separate { conv: Conv2d, bn: BatchNorm },
    Folded(Conv2d),
}

impl BasicConv2d {
    fn new(
        vb: VarBuilder,
        (c_in, c_out): (usize, usize),
        kernel: usize,
        stride: usize,
        padding: usize,
        mode: BatchNormMode,
    ) -> candle_core::Result<Self> {
        let config = Conv2dConfig {
            padding,
            stride,
            ..Default::default()
        };
        let conv = candle_nn::conv2d_no_bias(c_in, c_out, kernel, config, vb.pp("conv"))?;
        let bn_config = BatchNormConfig {
            eps: BN_EPS,
            ..Default::default()
        };
        let bn = candle_nn::batch_norm(c_out, bn_config, vb.pp("bn"))?;
        Ok(match mode {
            BatchNormMode::Separate => Self::Separate { conv, bn },
            BatchNormMode::Folded => Self::Folded(conv.absorb_bn(&bn)?),
        })
    }

    /// The conv with its BatchNorm folded in, for paths that take the layers apart.
    pub(crate) fn folded(&self) -> candle_core::Result<&Conv2d> {
        match self {
            Self::Folded(conv) => Ok(conv),
            Self::Separate { .. } => {
                candle_core::bail!("the network was built with BatchNormMode::Separate")
            }
        }
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let x = match self {
            Self::Separate { conv, bn } => bn.forward_t(&conv.forward(x)?, false)?,
            Self::Folded(conv) => conv.forward(x)?,
        };
        x.relu()
    }
}

/// torchvision's `Inception` block: four branches concatenated along the channels.
#[derive(Debug, Clone)]
pub(crate) struct Inception {
    pub(crate) branch1: BasicConv2d,
    pub(crate) branch2: [BasicConv2d; 2],
    pub(crate) branch3: [BasicConv2d; 2],
    pub(crate) branch4: BasicConv2d,
}

impl Inception {
    fn new(vb: VarBuilder, channels: [usize; 7], mode: BatchNormMode) -> candle_core::Result<Self> {
        let [c_in, ch1x1, ch3x3red, ch3x3, ch5x5red, ch5x5, pool_proj] = channels;
        let conv = |vb: VarBuilder, c: (usize, usize), k: usize| {
            BasicConv2d::new(vb, c, k, 1, k / 2, mode)
        };
        let (b2, b3) = (vb.pp("branch2"), vb.pp("branch3"));
        Ok(Self {
            branch1: conv(vb.pp("branch1"), (c_in, ch1x1), 1)?,
            branch2: [
                conv(b2.pp(0), (c_in, ch3x3red), 1)?,
                conv(b2.pp(1), (ch3x3red, ch3x3), 3)?,
            ],
            // The paper's 5x5 conv is 3x3 in torchvision (pytorch/vision#906), and so are its weights.
            branch3: [
                conv(b3.pp(0), (c_in, ch5x5red), 1)?,
                conv(b3.pp(1), (ch5x5red, ch5x5), 3)?,
            ],
            // branch4.0 is the max-pool, which has no weights.
            branch4: conv(vb.pp("branch4").pp(1), (c_in, pool_proj), 1)?,
        })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let b1 = self.branch1.forward(x)?;
        let b2 = self.branch2[1].forward(&self.branch2[0].forward(x)?)?;
        let b3 = self.branch3[1].forward(&self.branch3[0].forward(x)?)?;
        let b4 = self.branch4.forward(&max_pool2d_ceil(x, 3, 1, 1)?)?;
        Tensor::cat(&[b1, b2, b3, b4], 1)
    }
}

/// torchvision's GoogLeNet in eval mode, without the auxiliary heads.
#[derive(Debug, Clone)]
pub struct GoogLeNet {
    pub(crate) conv1: BasicConv2d,
    pub(crate) conv2: BasicConv2d,
    pub(crate) conv3: BasicConv2d,
    pub(crate) inception: [Inception; 9],
    pub(crate) fc: Linear,
}

impl GoogLeNet {
    /// Loads a safetensors file of torchvision's `state_dict` (extra keys are ignored), with
    /// [`BatchNormMode::Separate`].
    pub fn load(path: &Path, device: &Device) -> Result<Self, Error> {
        Self::load_with(path, device, BatchNormMode::Separate)
    }

    /// Loads a safetensors file of torchvision's `state_dict`, evaluating BatchNorm as `mode` says.
    pub fn load_with(path: &Path, device: &Device, mode: BatchNormMode) -> Result<Self, Error> {
        let tensors =
            candle_core::safetensors::load(path, device).map_err(|source| Error::ReadWeights {
                path: path.to_owned(),
                source,
            })?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, device);
        Self::new_with(vb, mode).map_err(|err| match err {
            Error::BadWeights { problems, .. } => Error::BadWeights {
                origin: format!("weights file {}", path.display()),
                network: NETWORK,
                problems,
            },
            other => other,
        })
    }

    /// Builds the network from a `VarBuilder` rooted at the `state_dict`'s top level, with
    /// [`BatchNormMode::Separate`].
    pub fn new(vb: VarBuilder) -> Result<Self, Error> {
        Self::new_with(vb, BatchNormMode::Separate)
    }

    /// Builds the network from a `VarBuilder`, evaluating BatchNorm as `mode` says. If a tensor is
    /// missing or misshapen, the error lists every missing key and every wrong shape.
    pub fn new_with(vb: VarBuilder, mode: BatchNormMode) -> Result<Self, Error> {
        Self::build(&vb, mode).map_err(|err| {
            let problems = check_weights(&vb);
            if problems.is_empty() {
                Error::Candle(err)
            } else {
                Error::BadWeights {
                    origin: "the VarBuilder".to_owned(),
                    network: NETWORK,
                    problems,
                }
            }
        })
    }

    /// Builds the layers in torchvision's order, which is the order [`tensor_shapes`] lists.
    fn build(vb: &VarBuilder, mode: BatchNormMode) -> candle_core::Result<Self> {
        let conv1 = BasicConv2d::new(vb.pp("conv1"), (3, 64), 7, 2, 3, mode)?;
        let conv2 = BasicConv2d::new(vb.pp("conv2"), (64, 64), 1, 1, 0, mode)?;
        let conv3 = BasicConv2d::new(vb.pp("conv3"), (64, 192), 3, 1, 1, mode)?;
        let inception = INCEPTION
            .iter()
            .map(|&(name, channels)| Inception::new(vb.pp(name), channels, mode))
            .collect::<candle_core::Result<Vec<_>>>()?
            .try_into()
            .expect("INCEPTION has nine rows, so nine blocks were built");
        let fc = candle_nn::linear(FEATURE_DIM, NUM_CLASSES, vb.pp("fc"))?;
        Ok(Self {
            conv1,
            conv2,
            conv3,
            inception,
            fc,
        })
    }

    /// The 1024-d features of a batch: the output of the global average pool, the input of `fc`.
    ///
    /// `x` is N×3×224×224 f32, normalized as torchvision's eval transform leaves it
    /// (`(x − mean)/std` with ImageNet's statistics). Other sizes run too (the pool is global),
    /// but the weights were trained at 224.
    pub fn features(&self, x: &Tensor) -> Result<Tensor, Error> {
        if x.dtype() != DType::F32 || x.rank() != 4 || x.dim(1)? != 3 {
            return Err(Error::InputShape {
                shape: x.dims().to_vec(),
                dtype: x.dtype(),
            });
        }
        let [i3a, i3b, i4a, i4b, i4c, i4d, i4e, i5a, i5b] = &self.inception;
        let x = transform_input(x)?;
        // N x 3 x 224 x 224
        let x = self.conv1.forward(&x)?;
        // N x 64 x 112 x 112
        let x = max_pool2d_ceil(&x, 3, 2, 0)?;
        // N x 64 x 56 x 56
        let x = self.conv2.forward(&x)?;
        // N x 64 x 56 x 56
        let x = self.conv3.forward(&x)?;
        // N x 192 x 56 x 56
        let x = max_pool2d_ceil(&x, 3, 2, 0)?;

        // N x 192 x 28 x 28
        let x = i3a.forward(&x)?;
        // N x 256 x 28 x 28
        let x = i3b.forward(&x)?;
        // N x 480 x 28 x 28
        let x = max_pool2d_ceil(&x, 3, 2, 0)?;
        // N x 480 x 14 x 14
        let x = i4a.forward(&x)?;
        // N x 512 x 14 x 14
        let x = i4b.forward(&x)?;
        // N x 512 x 14 x 14
        let x = i4c.forward(&x)?;
        // N x 512 x 14 x 14
        let x = i4d.forward(&x)?;
        // N x 528 x 14 x 14
        let x = i4e.forward(&x)?;
        // N x 832 x 14 x 14
        let x = max_pool2d_ceil(&x, 2, 2, 0)?;
        // N x 832 x 7 x 7
        let x = i5a.forward(&x)?;
        // N x 832 x 7 x 7
        let x = i5b.forward(&x)?;
        // N x 1024 x 7 x 7

        // AdaptiveAvgPool2d((1, 1)) and flatten: N x 1024
        Ok(x.mean((2, 3))?)
    }

    /// The ImageNet logits (N×1000) of a batch laid out as for [`GoogLeNet::features`].
    pub fn logits(&self, x: &Tensor) -> Result<Tensor, Error> {
        // Dropout(p=0.2) sits between the pool and fc; in eval mode it is the identity.
        self.classify_features(&self.features(x)?)
    }

    /// The `fc` layer alone: N×1024 features (e.g. a node's consolidated vector) → N×1000 logits.
    pub fn classify_features(&self, features: &Tensor) -> Result<Tensor, Error> {
        Error::check_features(features, FEATURE_DIM)?;
        Ok(self.fc.forward(features)?)
    }

    /// The final classification layer (`fc.weight` 1000×1024, `fc.bias` 1000).
    pub fn fc(&self) -> &Linear {
        &self.fc
    }
}

/// `transform_input=True`: Google trained these weights on pixels scaled to [−1, 1], i.e.
/// `(p − 0.5)/0.5`, while torchvision's transform feeds `(p − mean)/std`. Per channel,
/// x' = x·(std/0.5) + (mean − 0.5)/0.5 turns one into the other.
fn transform_input(x: &Tensor) -> candle_core::Result<Tensor> {
    let per_channel = |v: [f64; 3]| Tensor::from_iter(v.map(|c| c as f32), x.device());
    let scale = per_channel(IMAGENET_STD.map(|s| s / 0.5))?.reshape((1, 3, 1, 1))?;
    let shift = per_channel(IMAGENET_MEAN.map(|m| (m - 0.5) / 0.5))?.reshape((1, 3, 1, 1))?;
    x.broadcast_mul(&scale)?.broadcast_add(&shift)
}

/// PyTorch's `nn.MaxPool2d(kernel, stride, padding, ceil_mode=True)` on an N×C×H×W f32 tensor;
/// candle's own max-pool has neither padding nor ceil mode.
///
/// The input is padded with −∞, which never wins a max: `padding` on the top and left, and on
/// the bottom and right as far as the last of [`ceil_mode_output_len`] windows reaches. Then it
/// is pooled without padding.
pub fn max_pool2d_ceil(
    x: &Tensor,
    kernel: usize,
    stride: usize,
    padding: usize,
) -> candle_core::Result<Tensor> {
    let (_, _, h, w) = x.dims4()?;
    let mut x = x.clone();
    for (dim, len) in [(2, h), (3, w)] {
        let out = ceil_mode_output_len(len, kernel, stride, padding)?;
        let right = ((out - 1) * stride + kernel).saturating_sub(len + padding);
        x = pad_neg_inf(&x, dim, padding, right)?;
    }
    x.max_pool2d_with_stride(kernel, stride)
}

/// Output length of PyTorch's max-pool with `ceil_mode=True` (ATen's `pooling_output_shape`):
/// ⌈(len + 2·padding − kernel)/stride⌉ + 1, minus one when that last window would start in the
/// right padding, i.e. when (out − 1)·stride ≥ len + padding.
pub fn ceil_mode_output_len(
    len: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
) -> candle_core::Result<usize> {
    if kernel == 0 || stride == 0 || 2 * padding > kernel || len + 2 * padding < kernel {
        candle_core::bail!(
            "max-pool of length {len} with kernel {kernel}, stride {stride}, padding {padding}: \
             PyTorch requires kernel, stride > 0, padding <= kernel/2 and a window that fits"
        );
    }
    let out = (len + 2 * padding - kernel).div_ceil(stride) + 1;
    Ok(if (out - 1) * stride >= len + padding {
        out - 1
    } else {
        out
    })
}

fn pad_neg_inf(x: &Tensor, dim: usize, left: usize, right: usize) -> candle_core::Result<Tensor> {
    let side = |n: usize| {
        let mut dims = x.dims().to_vec();
        dims[dim] = n;
        Tensor::full(f32::NEG_INFINITY, dims, x.device())
    };
    match (left, right) {
        (0, 0) => Ok(x.clone()),
        (0, r) => Tensor::cat(&[x, &side(r)?], dim),
        (l, 0) => Tensor::cat(&[&side(l)?, x], dim),
        (l, r) => Tensor::cat(&[&side(l)?, x, &side(r)?], dim),
    }
}

/// The `(key, shape)` of every tensor [`GoogLeNet::new`] reads, in the order it reads them.
pub fn tensor_shapes() -> Vec<KeyShape> {
    recorded_shapes(|vb| GoogLeNet::build(vb, BatchNormMode::Separate).map(drop))
}

/// The `(key, shape)` of every tensor `build` reads from its `VarBuilder`, in the order it reads them.
pub(crate) fn recorded_shapes(
    build: impl FnOnce(&VarBuilder) -> candle_core::Result<()>,
) -> Vec<KeyShape> {
    let seen = Arc::new(Mutex::new(Vec::new()));
    let vb = VarBuilder::from_backend(
        Box::new(ShapeRecorder(Arc::clone(&seen))),
        DType::F32,
        Device::Cpu,
    );
    build(&vb)
        .expect("building from zero-cost placeholder tensors of the requested shapes cannot fail");
    let seen = seen.lock().expect("no other thread holds the recorder");
    seen.clone()
}

/// A `VarBuilder` backend that records each requested key and shape and returns zeros.
struct ShapeRecorder(Arc<Mutex<Vec<KeyShape>>>);

/// A `state_dict` key and the shape of its tensor.
pub(crate) type KeyShape = (String, Vec<usize>);

impl SimpleBackend for ShapeRecorder {
    fn get(
        &self,
        shape: Shape,
        name: &str,
        _: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        self.0
            .lock()
            .expect("no other thread holds the recorder")
            .push((name.to_owned(), shape.dims().to_vec()));
        Tensor::zeros((), dtype, dev)?.broadcast_as(shape)
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("the shape recorder needs a shape for {name}")
    }

    fn contains_tensor(&self, _: &str) -> bool {
        true
    }
}

/// Every key of [`tensor_shapes`] that `vb` lacks or holds with another shape.
fn check_weights(vb: &VarBuilder) -> WeightProblems {
    check_weights_against(vb, tensor_shapes())
}

/// Every key of `shapes` that `vb` lacks or holds with another shape.
pub(crate) fn check_weights_against(vb: &VarBuilder, shapes: Vec<KeyShape>) -> WeightProblems {
    let mut problems = WeightProblems::default();
    for (key, expected) in shapes {
        if vb.get(expected.as_slice(), &key).is_ok() {
            continue;
        }
        if !vb.contains_tensor(&key) {
            problems.missing.push(key);
        } else if let Ok(found) = vb.get_unchecked(&key) {
            if found.dims() != expected {
                let found = found.dims().to_vec();
                problems.wrong_shape.push(ShapeMismatch {
                    key,
                    expected,
                    found,
                });
            }
        }
    }
    problems
}
