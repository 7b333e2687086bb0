//! Parity with `efficientnet-lite-pytorch`. `model/fixtures/make_efficientnet_fixtures.py` ran its
//! EfficientNet-Lite0 (eval) on the seeded weights and inputs of `random_weights`, which it computes
//! by the same formula, and with the real ImageNet checkpoint on the six photos of
//! `fixtures/photos`; these tests run ours on the same weights and inputs.
//!
//! The bounds, per image: the cosine of the features at least [`MIN_COSINE`]; the same five
//! top-scoring classes in the same order; the logits within [`LOGITS_TOL`] under max_j |ours_j −
//! torch_j| / max_j |torch_j|. The tests with the real weights need the checkpoint beside the
//! repository (`../shared/weights/efficientnet-lite0-57934424.pth`, never copied into it) and say
//! `SKIPPED` without it.

mod common;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use candle_core::{DType, Device, IndexOp, Tensor};
use candle_nn::VarBuilder;
use topomap_model::efficientnet_lite0::{depthwise, same_padding, FEATURE_DIM};
use topomap_model::googlenet::BatchNormMode;
use topomap_model::preprocess::{load_rgb, preprocess, TENSOR_LEN};
use topomap_model::random_weights::{
    efficientnet_lite0_weights, googlenet_weights, input_batch, tensor_values,
};
use topomap_model::NUM_CLASSES;
use topomap_model::{
    Backbone, EfficientNetLite0, Error, Extractor, FastEfficientNetLite0, Precision,
};

use common::{cosine, fixtures, rel_err};

/// The seed the script used.
const SEED: u64 = 1;
/// Least cosine between our features and PyTorch's.
const MIN_COSINE: f64 = 0.99999;
/// Largest per-row max|a − b| / max|b| of the logits.
const LOGITS_TOL: f32 = 1e-3;
/// The photos, in the script's order.
const PHOTOS: [&str; 6] = [
    "astronaut.png",
    "camera.png",
    "chelsea.png",
    "coffee.png",
    "grace_hopper.png",
    "rocket.png",
];
const CHECKPOINT: &str = "efficientnet-lite0-57934424.pth";

fn load_fixture(name: &str) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(fixtures().join(name), &Device::Cpu).unwrap()
}

fn random_fixture() -> &'static HashMap<String, Tensor> {
    static FIXTURE: OnceLock<HashMap<String, Tensor>> = OnceLock::new();
    FIXTURE.get_or_init(|| load_fixture("efficientnet_lite0_seed1.safetensors"))
}

fn weights() -> &'static HashMap<String, Tensor> {
    static WEIGHTS: OnceLock<HashMap<String, Tensor>> = OnceLock::new();
    WEIGHTS.get_or_init(|| {
        efficientnet_lite0_weights(SEED)
            .unwrap()
            .into_iter()
            .collect()
    })
}

fn random_fast() -> FastEfficientNetLite0 {
    let vb = VarBuilder::from_tensors(weights().clone(), DType::F32, &Device::Cpu);
    FastEfficientNetLite0::new(vb).unwrap()
}

fn random_net(mode: BatchNormMode) -> EfficientNetLite0 {
    let vb = VarBuilder::from_tensors(weights().clone(), DType::F32, &Device::Cpu);
    EfficientNetLite0::new_with(vb, mode).unwrap()
}

/// The checkpoint, if it is beside the repository (in `../shared/weights`, or in the `weights` folder of
/// the folder `TOPOMAP_SHARED_DIR` names, for a checkout elsewhere).
fn checkpoint() -> Option<PathBuf> {
    let shared = std::env::var_os("TOPOMAP_SHARED_DIR").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared"),
        PathBuf::from,
    );
    let path = shared.join("weights").join(CHECKPOINT);
    path.exists().then_some(path)
}

/// The indices of the five largest values, largest first.
fn top5(row: &[f32]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..row.len()).collect();
    order.sort_by(|&i, &j| row[j].total_cmp(&row[i]).then(i.cmp(&j)));
    order.truncate(5);
    order
}

/// Holds one image's features and logits to PyTorch's under the module's bounds.
fn assert_close(
    what: &str,
    (features, logits): (&Tensor, &Tensor),
    (want_f, want_l): (&Tensor, &Tensor),
) {
    let (f, wf) = (
        features.to_vec1::<f32>().unwrap(),
        want_f.to_vec1::<f32>().unwrap(),
    );
    let (l, wl) = (
        logits.to_vec1::<f32>().unwrap(),
        want_l.to_vec1::<f32>().unwrap(),
    );
    let cos = cosine(&f, &wf);
    let el = rel_err(&logits.unsqueeze(0).unwrap(), &want_l.unsqueeze(0).unwrap());
    eprintln!(
        "{what}: features 1 − cosine {:.1e}, logits rel err {el:.2e}, top-5 {:?}",
        1.0 - cos,
        top5(&l)
    );
    assert!(
        cos >= MIN_COSINE,
        "{what}: features cosine {cos} < {MIN_COSINE}"
    );
    assert_eq!(top5(&l), top5(&wl), "{what}: top-5 classes");
    assert!(
        el <= LOGITS_TOL,
        "{what}: logits rel err {el} > {LOGITS_TOL}"
    );
}

#[test]
fn same_padding_is_tensorflows() {
    // total = max((⌈len/s⌉ − 1)·s + k − len, 0), smaller half first.
    assert_eq!(same_padding(224, 3, 2), (0, 1)); // (112 − 1)·2 + 3 − 224 = 1
    assert_eq!(same_padding(56, 5, 2), (1, 2)); // (28 − 1)·2 + 5 − 56 = 3
    assert_eq!(same_padding(14, 5, 2), (1, 2)); // (7 − 1)·2 + 5 − 14 = 3
    assert_eq!(same_padding(28, 3, 2), (0, 1)); // (14 − 1)·2 + 3 − 28 = 1
    assert_eq!(same_padding(7, 3, 1), (1, 1)); // 6 + 3 − 7 = 2
    assert_eq!(same_padding(14, 5, 1), (2, 2)); // 13 + 5 − 14 = 4
    assert_eq!(same_padding(7, 1, 1), (0, 0));
    assert_eq!(same_padding(225, 3, 2), (1, 1)); // (113 − 1)·2 + 3 − 225 = 2
}

#[test]
fn weight_formula_gives_the_scripts_bits() {
    let probes: Vec<_> = random_fixture()
        .iter()
        .filter_map(|(k, v)| Some((k.strip_prefix("probe.")?, v)))
        .collect();
    assert_eq!(probes.len(), 4);
    for (key, stored) in probes {
        let shape = weights()[key].dims().to_vec();
        let ours = &tensor_values(SEED, key, &shape)[..16];
        assert_eq!(ours, stored.to_vec1::<f32>().unwrap(), "{key}");
    }
}

#[test]
fn random_weights_have_the_checkpoints_state_dict_layout() {
    let bytes = std::fs::read(fixtures().join("efficientnet_lite0_seed1.safetensors")).unwrap();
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
    assert_eq!(theirs.len(), 296);
    assert_eq!(ours, theirs);
}

#[test]
fn random_weights_match_pytorch_batch_3_both_batch_norm_modes() {
    let x = input_batch(SEED, 3, &Device::Cpu).unwrap();
    let (want_f, want_l) = (&random_fixture()["features"], &random_fixture()["logits"]);
    for mode in [BatchNormMode::Separate, BatchNormMode::Folded] {
        let net = random_net(mode);
        let features = net.features(&x).unwrap();
        let logits = net.classify_features(&features).unwrap();
        assert_eq!(features.dims(), [3, FEATURE_DIM]);
        assert_eq!(logits.dims(), [3, NUM_CLASSES]);
        eprintln!(
            "{mode:?}: features rel err {:.2e}",
            rel_err(&features, want_f)
        );
        for i in 0..3 {
            let row = |t: &Tensor| t.i(i).unwrap();
            assert_close(
                &format!("{mode:?}, input {i}"),
                (&row(&features), &row(&logits)),
                (&row(want_f), &row(want_l)),
            );
        }
    }
}

/// The fast path against PyTorch on the seeded weights, and against the candle network it is built
/// from, on the same batch.
#[test]
fn the_fast_path_matches_pytorch_and_the_candle_network_on_random_weights() {
    let x = input_batch(SEED, 3, &Device::Cpu).unwrap();
    let (want_f, want_l) = (&random_fixture()["features"], &random_fixture()["logits"]);
    let fast = random_fast();
    let features = fast.features(&x).unwrap();
    let logits = fast.classify_features(&features).unwrap();
    assert_eq!(features.dims(), [3, FEATURE_DIM]);
    let candle = random_net(BatchNormMode::Separate);
    let (cf, cl) = (candle.features(&x).unwrap(), candle.logits(&x).unwrap());
    for i in 0..3 {
        let row = |t: &Tensor| t.i(i).unwrap();
        let (f, l) = (row(&features), row(&logits));
        assert_close(
            &format!("fast vs PyTorch, input {i}"),
            (&f, &l),
            (&row(want_f), &row(want_l)),
        );
        assert_close(
            &format!("fast vs candle, input {i}"),
            (&f, &l),
            (&row(&cf), &row(&cl)),
        );
    }
}

/// An image's fast features are the same bits whatever batch it runs in and on however many
/// threads split each step (the parts of a step change which thread computes an output, never
/// how), so a map built frame by frame equals one built from batched extraction.
#[test]
fn fast_features_are_the_same_bits_on_any_thread_count_and_batch() {
    let fast = random_fast();
    let x = input_batch(SEED, 3, &Device::Cpu).unwrap();
    let pixels = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let on = |threads: usize, pixels: &[f32], n: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let out = pool.install(|| fast.features_nchw_on(pixels, (n, 224, 224), threads));
        out.unwrap().iter().map(|f| f.to_bits()).collect::<Vec<_>>()
    };
    let whole = on(1, &pixels, 3);
    let image = 3 * 224 * 224;
    for threads in [1, 2, 3] {
        assert_eq!(
            on(threads, &pixels, 3),
            whole,
            "batch of 3 on {threads} threads"
        );
        assert_eq!(
            on(threads, &pixels[..2 * image], 2),
            whole[..2 * FEATURE_DIM],
            "batch of 2 on {threads} threads"
        );
        for i in 0..3 {
            let alone = on(threads, &pixels[i * image..][..image], 1);
            let row = &whole[i * FEATURE_DIM..][..FEATURE_DIM];
            assert_eq!(alone, row, "image {i} alone on {threads} threads");
        }
    }
}

#[test]
fn one_image_alone_gives_its_row_of_the_batch() {
    let net = random_net(BatchNormMode::Separate);
    let x = input_batch(SEED, 1, &Device::Cpu).unwrap();
    let logits = net.logits(&x).unwrap();
    let want = random_fixture()["logits"].i(0..1).unwrap();
    let e = rel_err(&logits, &want);
    assert!(e <= LOGITS_TOL, "{e}");
}

/// The inputs differ by far more than the tolerance, so a network that ignored (or scrambled) its
/// input could not pass.
#[test]
fn fixture_rows_differ_by_much_more_than_the_tolerance() {
    let f = random_fixture()["features"].to_vec2::<f32>().unwrap();
    let photos = load_fixture("efficientnet_lite0_photos.safetensors");
    let p: Vec<Vec<f32>> = PHOTOS
        .iter()
        .map(|name| {
            photos[&format!("features.{name}")]
                .to_vec1::<f32>()
                .unwrap()
        })
        .collect();
    for rows in [&f[..], &p[..]] {
        for (i, a) in rows.iter().enumerate() {
            for b in &rows[i + 1..] {
                let cos = cosine(a, b);
                assert!(1.0 - cos > 100.0 * (1.0 - MIN_COSINE), "cosine {cos}");
            }
        }
    }
}

#[test]
fn real_weights_match_pytorch_on_six_photos() {
    let Some(pth) = checkpoint() else {
        eprintln!("SKIPPED: ../shared/weights/{CHECKPOINT} is absent");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let weights = dir.path().join("efficientnet-lite0.safetensors");
    topomap_weights::convert(&pth, &weights, &[]).unwrap();
    let net = EfficientNetLite0::load(&weights, &Device::Cpu).unwrap();
    let fast = FastEfficientNetLite0::load(&weights).unwrap();

    let mut pixels = Vec::with_capacity(PHOTOS.len() * TENSOR_LEN);
    for name in PHOTOS {
        let img = load_rgb(&fixtures().join("photos").join(name)).unwrap();
        pixels.extend(preprocess(&img));
    }
    let x = Tensor::from_vec(pixels, (PHOTOS.len(), 3, 224, 224), &Device::Cpu).unwrap();
    let want = load_fixture("efficientnet_lite0_photos.safetensors");
    let fast_features = fast.features(&x).unwrap();
    let runs = [
        ("candle", net.features(&x).unwrap()),
        ("fast", fast_features),
    ];
    for (path, features) in runs {
        let logits = net.classify_features(&features).unwrap();
        for (i, name) in PHOTOS.iter().enumerate() {
            assert_close(
                &format!("{path}: {name}"),
                (&features.i(i).unwrap(), &logits.i(i).unwrap()),
                (
                    &want[&format!("features.{name}")],
                    &want[&format!("logits.{name}")],
                ),
            );
        }
    }

    // The pointwise weights in bf16 (and, with AVX512_BF16, the activations they multiply): each photo's
    // features within cosine 0.999 of PyTorch's, and the same top-1 class.
    let rounded = FastEfficientNetLite0::load_in(&weights, Precision::Bf16).unwrap();
    let features = rounded.features(&x).unwrap();
    let logits = net.classify_features(&features).unwrap();
    for (i, name) in PHOTOS.iter().enumerate() {
        let got = features.i(i).unwrap().to_vec1::<f32>().unwrap();
        let torch = want[&format!("features.{name}")].to_vec1::<f32>().unwrap();
        let cos = cosine(&got, &torch);
        let top = |t: &Tensor| top5(&t.to_vec1::<f32>().unwrap())[0];
        let (ours, theirs) = (
            top(&logits.i(i).unwrap()),
            top(&want[&format!("logits.{name}")]),
        );
        eprintln!("bf16, {name}: cosine {cos:.6} to PyTorch, top-1 {ours} (PyTorch {theirs})");
        assert!(cos >= 0.999, "bf16, {name}: cosine {cos}");
        assert_eq!(ours, theirs, "bf16, {name}: top-1 class");
    }
}

#[test]
fn googlenet_weights_are_refused_with_every_missing_key() {
    let w: HashMap<String, Tensor> = googlenet_weights(SEED).unwrap().into_iter().collect();
    let vb = VarBuilder::from_tensors(w, DType::F32, &Device::Cpu);
    let err = EfficientNetLite0::new(vb).unwrap_err();
    let Error::BadWeights { problems, .. } = &err else {
        panic!("{err}")
    };
    assert_eq!(problems.missing.len(), 247, "{err}");
    assert_eq!(problems.missing[0], "_conv_stem.weight");
    assert!(problems.wrong_shape.is_empty());
}

#[test]
fn a_wrong_shape_and_a_missing_key_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    let mut w = weights().clone();
    w.insert(
        "_blocks.3._depthwise_conv.weight".into(),
        Tensor::zeros((144, 1, 3, 3), DType::F32, &Device::Cpu).unwrap(),
    );
    w.remove("_bn1.running_var");
    candle_core::safetensors::save(&w, &path).unwrap();
    let msg = EfficientNetLite0::load(&path, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    assert!(
        msg.contains("key _blocks.3._depthwise_conv.weight has shape [144, 1, 3, 3], expected [144, 1, 5, 5]"),
        "{msg}"
    );
    assert!(msg.contains("1 missing key(s): _bn1.running_var"), "{msg}");
}

#[test]
fn bad_inputs_are_rejected_with_their_shape() {
    let net = random_net(BatchNormMode::Folded);
    let x = Tensor::zeros((1, 4, 224, 224), DType::F32, &Device::Cpu).unwrap();
    let err = net.features(&x).unwrap_err();
    assert!(
        matches!(&err, Error::InputShape { shape, .. } if shape == &[1, 4, 224, 224]),
        "{err}"
    );
    let f = Tensor::zeros((2, 1024), DType::F32, &Device::Cpu).unwrap();
    let err = net.classify_features(&f).unwrap_err();
    assert!(
        matches!(&err, Error::FeatureShape { shape, .. } if shape == &[2, 1024]),
        "{err}"
    );
}

#[test]
fn the_extractor_tells_the_backbone_from_the_weights_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("lite0.safetensors");
    topomap_model::random_weights::write_efficientnet_lite0_weights(&path, SEED).unwrap();
    assert_eq!(
        Backbone::of_weights_file(&path).unwrap(),
        Backbone::EfficientNetLite0
    );
    let extractor = Extractor::load(&path).unwrap();
    assert_eq!(extractor.backbone(), Backbone::EfficientNetLite0);
    assert_eq!(extractor.dim(), FEATURE_DIM);
    let x = input_batch(SEED, 1, &Device::Cpu).unwrap();
    let pixels = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let features = extractor.features_nchw(&pixels, 1, 1).unwrap();
    let logits = extractor.logits_of_features(&features).unwrap();
    let want = random_fixture()["logits"].i(0..1).unwrap();
    let e = rel_err(
        &Tensor::from_vec(logits, (1, NUM_CLASSES), &Device::Cpu).unwrap(),
        &want,
    );
    assert!(e <= LOGITS_TOL, "{e}");
    // The fast path by default, the candle network as the reference; the fast one's features are
    // its own, the same bits as the network run alone.
    assert!(!extractor.is_reference());
    let fast = FastEfficientNetLite0::load(&path).unwrap();
    assert_eq!(
        features,
        fast.features_nchw_on(&pixels, (1, 224, 224), 1).unwrap()
    );
    let reference = Extractor::load_reference(&path).unwrap();
    assert!(reference.is_reference());
    assert_eq!(reference.backbone(), Backbone::EfficientNetLite0);
    let slow = reference.features_nchw(&pixels, 1, 1).unwrap();
    let cos = cosine(&features, &slow);
    assert!(
        cos >= MIN_COSINE,
        "fast against the reference: cosine {cos}"
    );

    // Its pointwise weights in bf16: features within cosine 0.999 of f32's.
    let rounded = Extractor::load_in(&path, Precision::Bf16).unwrap();
    assert_eq!(
        (rounded.backbone(), rounded.precision()),
        (Backbone::EfficientNetLite0, Precision::Bf16)
    );
    let bf16 = rounded.features_nchw(&pixels, 1, 1).unwrap();
    let cos = cosine(&features, &bf16);
    assert!(
        cos >= 0.999 && bf16 != features,
        "bf16 against f32: cosine {cos}"
    );

    let neither = dir.path().join("neither.safetensors");
    let mut w = weights().clone();
    w.remove("_conv_stem.weight");
    candle_core::safetensors::save(&w, &neither).unwrap();
    let err = Backbone::of_weights_file(&neither).unwrap_err();
    assert!(
        matches!(&err, Error::UnknownBackbone { path } if path == &neither),
        "{err}"
    );
}

/// The depthwise convolution as k² scaled windows gives candle's grouped `conv2d` (groups = channels)
/// for the network's kernels and strides, on odd and even sizes, to float rounding.
#[test]
fn depthwise_equals_candles_grouped_convolution() {
    let device = Device::Cpu;
    let values = |n: usize, seed: usize| -> Vec<f32> {
        (0..n)
            .map(|i| ((i * 7919 + seed * 104_729) % 2001) as f32 / 1000.0 - 1.0)
            .collect()
    };
    let c = 7;
    for (k, stride) in [(3, 1), (3, 2), (5, 1), (5, 2)] {
        for size in [11, 12] {
            let x = Tensor::from_vec(values(2 * c * size * size, k), (2, c, size, size), &device)
                .unwrap();
            let w = Tensor::from_vec(values(c * k * k, size), (c, 1, k, k), &device).unwrap();
            let want = x.conv2d(&w, 0, stride, 1, c).unwrap();
            let got = depthwise(&x, &w, stride).unwrap();
            assert_eq!(got.dims(), want.dims(), "k {k} stride {stride} size {size}");
            let scale = want
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            let diff = (got - &want)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(
                diff <= 1e-6 * scale,
                "k {k} stride {stride} size {size}: max |diff| {diff} of {scale}"
            );
        }
    }
}
