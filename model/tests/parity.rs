//! Parity with torchvision. `model/fixtures/make_fixtures.py` ran torchvision's GoogLeNet
//! (eval, `transform_input=True`) on the seeded weights and inputs of `random_weights`, which it
//! computes by the same formula; these tests run ours on the same weights and inputs.
//!
//! Error norm, per image (row): max_j |ours_j − torch_j| / max_j |torch_j|, and the worst row
//! counts. Torch's own float32-vs-float64 difference under this norm is ~3e-7 (the script
//! prints it), so 1e-4 leaves room for a different summation order and nothing more.

mod common;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use candle_core::{DType, Device, IndexOp, Tensor};
use candle_nn::VarBuilder;
use topomap_model::googlenet::BatchNormMode;
use topomap_model::random_weights::{googlenet_weights, input_batch, tensor_values};
use topomap_model::{Error, GoogLeNet, FEATURE_DIM, NUM_CLASSES};

use common::rel_err;

/// The seed `make_fixtures.py` used.
const SEED: u64 = 1;
/// Maximum per-row relative error (norm in the module docs).
const PARITY_TOL: f32 = 1e-4;

fn fixture_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/googlenet_seed1.safetensors")
}

fn fixture() -> &'static HashMap<String, Tensor> {
    static FIXTURE: OnceLock<HashMap<String, Tensor>> = OnceLock::new();
    FIXTURE.get_or_init(|| candle_core::safetensors::load(fixture_path(), &Device::Cpu).unwrap())
}

fn weights() -> &'static HashMap<String, Tensor> {
    static WEIGHTS: OnceLock<HashMap<String, Tensor>> = OnceLock::new();
    WEIGHTS.get_or_init(|| googlenet_weights(SEED).unwrap().into_iter().collect())
}

fn net(mode: BatchNormMode) -> Result<GoogLeNet, Error> {
    let vb = VarBuilder::from_tensors(weights().clone(), DType::F32, &Device::Cpu);
    GoogLeNet::new_with(vb, mode)
}

/// Features and logits of the fixture's three inputs, computed once per mode.
fn outputs(mode: BatchNormMode) -> &'static (Tensor, Tensor) {
    static SEPARATE: OnceLock<(Tensor, Tensor)> = OnceLock::new();
    static FOLDED: OnceLock<(Tensor, Tensor)> = OnceLock::new();
    let cell = match mode {
        BatchNormMode::Separate => &SEPARATE,
        BatchNormMode::Folded => &FOLDED,
    };
    cell.get_or_init(|| {
        let net = net(mode).unwrap();
        let x = input_batch(SEED, 3, &Device::Cpu).unwrap();
        let features = net.features(&x).unwrap();
        let logits = net.classify_features(&features).unwrap();
        (features, logits)
    })
}

#[test]
fn weight_formula_gives_the_scripts_bits() {
    for (probe, stored) in fixture().iter().filter(|(k, _)| k.starts_with("probe.")) {
        let key = probe.strip_prefix("probe.").unwrap();
        let shape = match weights().get(key) {
            Some(t) => t.dims().to_vec(),
            None => vec![3, 3, 224, 224], // the script's input batch
        };
        let ours = &tensor_values(SEED, key, &shape)[..16];
        assert_eq!(ours, stored.to_vec1::<f32>().unwrap(), "{key}");
    }
    assert_eq!(
        fixture().keys().filter(|k| k.starts_with("probe.")).count(),
        5
    );
}

#[test]
fn random_weights_have_torchvisions_state_dict_layout() {
    let bytes = std::fs::read(fixture_path()).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let layout = &meta.metadata().as_ref().unwrap()["state_dict"];
    let theirs: BTreeMap<String, (Vec<usize>, String)> =
        serde_json::from_str::<Vec<(String, Vec<usize>, String)>>(layout)
            .unwrap()
            .into_iter()
            .map(|(k, s, d)| (k, (s, d)))
            .collect();
    let dtype_name = |d: DType| match d {
        DType::F32 => "float32",
        DType::I64 => "int64",
        other => panic!("unexpected dtype {other:?}"),
    };
    let ours: BTreeMap<String, (Vec<usize>, String)> = weights()
        .iter()
        .map(|(k, t)| (k.clone(), (t.dims().to_vec(), dtype_name(t.dtype()).into())))
        .collect();
    assert_eq!(theirs.len(), 364);
    assert_eq!(ours, theirs);
}

#[test]
fn features_and_logits_match_torchvision_batch_3() {
    let (features, logits) = outputs(BatchNormMode::Separate);
    assert_eq!(features.dims(), [3, FEATURE_DIM]);
    assert_eq!(logits.dims(), [3, NUM_CLASSES]);
    let ef = rel_err(features, &fixture()["features"]);
    let el = rel_err(logits, &fixture()["logits"]);
    eprintln!("separate BN, batch 3: features rel err {ef:.2e}, logits rel err {el:.2e}");
    assert!(ef < PARITY_TOL, "features rel err {ef}");
    assert!(el < PARITY_TOL, "logits rel err {el}");
}

#[test]
fn features_and_logits_match_torchvision_batch_1() {
    let net = net(BatchNormMode::Separate).unwrap();
    let x = input_batch(SEED, 1, &Device::Cpu).unwrap();
    let features = net.features(&x).unwrap();
    let logits = net.logits(&x).unwrap();
    let ef = rel_err(&features, &fixture()["features"].i(0..1).unwrap());
    let el = rel_err(&logits, &fixture()["logits"].i(0..1).unwrap());
    eprintln!("separate BN, batch 1: features rel err {ef:.2e}, logits rel err {el:.2e}");
    assert!(ef < PARITY_TOL, "features rel err {ef}");
    assert!(el < PARITY_TOL, "logits rel err {el}");
}

#[test]
fn folded_batch_norm_matches_torchvision_and_the_separate_path() {
    let (features, logits) = outputs(BatchNormMode::Folded);
    let ef = rel_err(features, &fixture()["features"]);
    let el = rel_err(logits, &fixture()["logits"]);
    let (sep_features, sep_logits) = outputs(BatchNormMode::Separate);
    let between = rel_err(features, sep_features).max(rel_err(logits, sep_logits));
    eprintln!("folded BN, batch 3: features {ef:.2e}, logits {el:.2e}, vs separate {between:.2e}");
    assert!(ef < PARITY_TOL && el < PARITY_TOL, "{ef} {el}");
    assert!(between < PARITY_TOL, "{between}");
}

/// The images differ by far more than the tolerance, so a network that ignored (or scrambled)
/// its input could not pass the parity tests.
#[test]
fn fixture_rows_differ_by_much_more_than_the_tolerance() {
    let f = &fixture()["features"];
    for (i, j) in [(0, 1), (0, 2), (1, 2)] {
        let e = rel_err(&f.i(i..i + 1).unwrap(), &f.i(j..j + 1).unwrap());
        assert!(e > 100.0 * PARITY_TOL, "rows {i} and {j}: {e}");
    }
}

#[test]
fn load_reads_a_written_file_and_ignores_aux_and_counters() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    topomap_model::random_weights::write_googlenet_weights(&path, SEED).unwrap();
    let net = GoogLeNet::load(&path, &Device::Cpu).unwrap();
    assert_eq!(
        net.fc().weight().to_vec2::<f32>().unwrap(),
        weights()["fc.weight"].to_vec2::<f32>().unwrap()
    );
    let x = input_batch(SEED, 1, &Device::Cpu).unwrap();
    let e = rel_err(
        &net.features(&x).unwrap(),
        &fixture()["features"].i(0..1).unwrap(),
    );
    assert!(e < PARITY_TOL, "{e}");
}

#[test]
fn missing_keys_are_all_listed() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    let mut w = weights().clone();
    for key in [
        "conv1.conv.weight",
        "inception4c.branch3.1.bn.running_var",
        "fc.bias",
    ] {
        w.remove(key).unwrap();
    }
    candle_core::safetensors::save(&w, &path).unwrap();
    let err = GoogLeNet::load(&path, &Device::Cpu).unwrap_err();
    let Error::BadWeights {
        origin, problems, ..
    } = &err
    else {
        panic!("{err}")
    };
    assert_eq!(origin, &format!("weights file {}", path.display()));
    assert_eq!(
        problems.missing,
        [
            "conv1.conv.weight",
            "inception4c.branch3.1.bn.running_var",
            "fc.bias"
        ]
    );
    assert!(problems.wrong_shape.is_empty());
    let msg = err.to_string();
    assert!(
        msg.contains(
            "3 missing key(s): conv1.conv.weight, inception4c.branch3.1.bn.running_var, fc.bias"
        ),
        "{msg}"
    );
}

#[test]
fn a_wrong_shape_names_the_key_and_both_shapes() {
    let mut w = weights().clone();
    w.insert(
        "fc.weight".into(),
        Tensor::zeros((NUM_CLASSES, 512), DType::F32, &Device::Cpu).unwrap(),
    );
    w.remove("conv2.bn.bias");
    let vb = VarBuilder::from_tensors(w, DType::F32, &Device::Cpu);
    let err = GoogLeNet::new(vb).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("key fc.weight has shape [1000, 512], expected [1000, 1024]"),
        "{msg}"
    );
    assert!(msg.contains("1 missing key(s): conv2.bn.bias"), "{msg}");
}

#[test]
fn bad_inputs_are_rejected_with_their_shape() {
    let net = net(BatchNormMode::Folded).unwrap();
    let x = Tensor::zeros((1, 1, 224, 224), DType::F32, &Device::Cpu).unwrap();
    let err = net.features(&x).unwrap_err();
    assert!(
        matches!(&err, Error::InputShape { shape, .. } if shape == &[1, 1, 224, 224]),
        "{err}"
    );
    let f = Tensor::zeros((2, 512), DType::F32, &Device::Cpu).unwrap();
    let err = net.classify_features(&f).unwrap_err();
    assert!(
        matches!(&err, Error::FeatureShape { shape, .. } if shape == &[2, 512]),
        "{err}"
    );
    let missing = GoogLeNet::load(Path::new("/nonexistent/w.safetensors"), &Device::Cpu);
    assert!(matches!(missing, Err(Error::ReadWeights { .. })));
}
