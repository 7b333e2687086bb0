//! The fast path with its weights in bf16 (`Precision::Bf16`) against the same network in f32 and
//! against torchvision: the features of the parity fixture's inputs (see parity.rs) and of the
//! JPEG photos of `fixtures/preprocess` (see jpeg_parity.rs) keep a cosine of at least 0.999 (that
//! they are the same bits whatever the batch and the thread count is tested in fast.rs).

mod common;

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use topomap_model::preprocess::{load_rgb, preprocess};
use topomap_model::random_weights::{googlenet_weights, input_batch};
use topomap_model::{FastGoogLeNet, Precision};

use common::{cosine, fixtures};

/// The seed of the fixtures' weights.
const SEED: u64 = 1;
/// Least cosine of bf16 features to f32 ones.
const MIN_COSINE: f64 = 0.999;

fn net(precision: Precision) -> FastGoogLeNet {
    let weights: HashMap<String, Tensor> = googlenet_weights(SEED).unwrap().into_iter().collect();
    let vb = VarBuilder::from_tensors(weights, DType::F32, &Device::Cpu);
    FastGoogLeNet::new_in(vb, precision).unwrap()
}

/// Each image's features by both precisions, and torchvision's where the fixture has them.
#[test]
fn bf16_features_keep_a_cosine_of_0_999_to_f32_and_to_torchvision() {
    let (f32_net, bf16_net) = (net(Precision::F32), net(Precision::Bf16));
    assert_eq!(bf16_net.precision(), Precision::Bf16);
    let parity = candle_core::safetensors::load(
        fixtures().join("googlenet_seed1.safetensors"),
        &Device::Cpu,
    )
    .unwrap();
    let photos = candle_core::safetensors::load(
        fixtures().join("jpeg_features_seed1.safetensors"),
        &Device::Cpu,
    )
    .unwrap();
    // (name, pixels, torchvision's features)
    let mut images: Vec<(String, Vec<f32>, Vec<f32>)> = Vec::new();
    let inputs = input_batch(SEED, 3, &Device::Cpu).unwrap();
    let torch = parity["features"].to_vec2::<f32>().unwrap();
    for (i, want) in torch.into_iter().enumerate() {
        let pixels = inputs.get(i).unwrap().flatten_all().unwrap();
        images.push((format!("input {i}"), pixels.to_vec1().unwrap(), want));
    }
    for (name, want) in &photos {
        let img = load_rgb(&fixtures().join("preprocess").join(name)).unwrap();
        images.push((name.clone(), preprocess(&img), want.to_vec1().unwrap()));
    }
    assert_eq!(images.len(), 3 + 6);
    let mut worst = 1f64;
    for (name, pixels, torch) in &images {
        let size = (1, 224, 224);
        let exact = f32_net.features_nchw(pixels, size).unwrap();
        let rounded = bf16_net.features_nchw(pixels, size).unwrap();
        assert_ne!(exact, rounded, "{name}: bf16 weights changed no feature");
        let (to_f32, to_torch) = (cosine(&rounded, &exact), cosine(&rounded, torch));
        eprintln!("{name}: bf16 cosine {to_f32:.6} to f32, {to_torch:.6} to torchvision");
        assert!(to_f32 >= MIN_COSINE, "{name}: cosine {to_f32} to f32");
        assert!(
            to_torch >= MIN_COSINE,
            "{name}: cosine {to_torch} to torchvision"
        );
        worst = worst.min(to_f32);
    }
    eprintln!("least cosine of bf16 to f32 features: {worst:.6}");
}
