//! From the same JPEG file to the same features: our decode + preprocessing + GoogLeNet against PIL +
//! torchvision's eval transform + torchvision's GoogLeNet (fixture: `fixtures/make_jpeg_fixtures.py`).
//!
//! The decode gives libjpeg-turbo's pixels (tests/preprocess.rs), so the bound is parity.rs's: what a
//! different summation order leaves, and nothing more.

mod common;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use topomap_model::preprocess::{load_rgb, preprocess};
use topomap_model::random_weights::googlenet_weights;
use topomap_model::GoogLeNet;

use common::{fixtures, row_rel_err};

/// Largest difference allowed between our features and torchvision's, relative to the largest of theirs:
/// parity.rs's.
const PARITY_TOL: f32 = 1e-4;
const SEED: u64 = 1;

#[test]
fn features_of_jpeg_files_match_torchvision() {
    let expected = candle_core::safetensors::load(
        fixtures().join("jpeg_features_seed1.safetensors"),
        &Device::Cpu,
    )
    .expect("fixture");
    let weights = googlenet_weights(SEED).unwrap().into_iter().collect();
    let net = GoogLeNet::new(VarBuilder::from_tensors(weights, DType::F32, &Device::Cpu)).unwrap();
    assert_eq!(expected.len(), 6);
    for (name, want) in &expected {
        let img = load_rgb(&fixtures().join("preprocess").join(name)).unwrap();
        let x = Tensor::from_vec(preprocess(&img), (1, 3, 224, 224), &Device::Cpu).unwrap();
        let got = net
            .features(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let err = row_rel_err(&got, &want.to_vec1::<f32>().unwrap());
        eprintln!("{name}: features rel err {err:.2e}");
        assert!(err < PARITY_TOL, "{name}: features rel err {err}");
    }
}
