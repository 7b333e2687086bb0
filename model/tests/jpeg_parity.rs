//! From the same JPEG file to the same features: our decode + preprocessing + GoogLeNet against PIL +
//! torchvision's eval transform + torchvision's GoogLeNet (fixture: `fixtures/make_jpeg_fixtures.py`).
//!
//! The two JPEG decoders differ (the `image` crate's zune-jpeg rounds 4:2:0 chroma upsampling differently
//! from libjpeg-turbo, a few levels at colour edges), so this is a cosine bound, not the 1e-4 of parity.rs.

mod common;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use topomap_model::preprocess::{load_rgb, preprocess};
use topomap_model::random_weights::googlenet_weights;
use topomap_model::GoogLeNet;

use common::{cosine, fixtures};

/// The bound on the cosine similarity of features computed from the same JPEG file.
const MIN_COSINE: f64 = 0.9999;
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
    assert_eq!(expected.len(), 3);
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
        let cos = cosine(&got, &want.to_vec1::<f32>().unwrap());
        eprintln!("{name}: cosine {cos:.7}");
        assert!(cos >= MIN_COSINE, "{name}: cosine {cos} < {MIN_COSINE}");
    }
}
