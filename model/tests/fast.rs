//! The fast path against the reference path and against torchvision's fixture (see parity.rs
//! for how `make_fixtures.py` made it), at batch 1 and batch 3, on one and on several threads
//! (which split each step of the pass into parts).
//!
//! Error norm as in parity.rs: per row, max_j |ours_j − theirs_j| / max_j |theirs_j|, worst row.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use candle_core::{DType, Device, IndexOp, Tensor};
use candle_nn::VarBuilder;
use topomap_model::googlenet::BatchNormMode;
use topomap_model::random_weights::{googlenet_weights, input_batch, write_googlenet_weights};
use topomap_model::{Error, FastGoogLeNet, GoogLeNet, Precision, FEATURE_DIM, NUM_CLASSES};

use common::rel_err;

/// The seed `make_fixtures.py` used.
const SEED: u64 = 1;
/// Maximum per-row relative error (norm in the module docs).
const PARITY_TOL: f32 = 1e-4;

fn fixture() -> &'static HashMap<String, Tensor> {
    static FIXTURE: OnceLock<HashMap<String, Tensor>> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/googlenet_seed1.safetensors");
        candle_core::safetensors::load(path, &Device::Cpu).unwrap()
    })
}

fn vb() -> VarBuilder<'static> {
    static WEIGHTS: OnceLock<HashMap<String, Tensor>> = OnceLock::new();
    let w = WEIGHTS.get_or_init(|| googlenet_weights(SEED).unwrap().into_iter().collect());
    VarBuilder::from_tensors(w.clone(), DType::F32, &Device::Cpu)
}

fn fast() -> &'static FastGoogLeNet {
    static NET: OnceLock<FastGoogLeNet> = OnceLock::new();
    NET.get_or_init(|| FastGoogLeNet::new(vb()).unwrap())
}

/// The reference (BatchNorm evaluated separately, as PyTorch does) on the fixture's 3 inputs.
fn reference() -> &'static (Tensor, Tensor) {
    static OUT: OnceLock<(Tensor, Tensor)> = OnceLock::new();
    OUT.get_or_init(|| {
        let net = GoogLeNet::new_with(vb(), BatchNormMode::Separate).unwrap();
        let x = input_batch(SEED, 3, &Device::Cpu).unwrap();
        let f = net.features(&x).unwrap();
        let l = net.classify_features(&f).unwrap();
        (f, l)
    })
}

/// Features and logits of the first `n` fixture inputs on a pool of `threads` threads.
fn run(n: usize, threads: usize) -> (Tensor, Tensor) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let x = input_batch(SEED, n, &Device::Cpu).unwrap();
    pool.install(|| {
        let f = fast().features(&x).unwrap();
        let l = fast().logits(&x).unwrap();
        (f, l)
    })
}

fn check(n: usize, threads: usize) {
    let (f, l) = run(n, threads);
    assert_eq!(f.dims(), [n, FEATURE_DIM]);
    assert_eq!(l.dims(), [n, NUM_CLASSES]);
    let (rf, rl) = reference();
    let vs_ref = rel_err(&f, &rf.i(0..n).unwrap()).max(rel_err(&l, &rl.i(0..n).unwrap()));
    let fixture = (&fixture()["features"], &fixture()["logits"]);
    let vs_torch =
        rel_err(&f, &fixture.0.i(0..n).unwrap()).max(rel_err(&l, &fixture.1.i(0..n).unwrap()));
    eprintln!("fast, batch {n}, {threads} threads: vs reference {vs_ref:.2e}, vs torchvision {vs_torch:.2e}");
    assert!(vs_ref < PARITY_TOL, "vs reference: {vs_ref}");
    assert!(vs_torch < PARITY_TOL, "vs torchvision: {vs_torch}");
}

#[test]
fn batch_1_one_thread_matches_reference_and_torchvision() {
    check(1, 1);
}

#[test]
fn batch_1_two_threads_splits_each_layer_and_matches() {
    check(1, 2);
}

#[test]
fn batch_3_one_thread_matches_reference_and_torchvision() {
    check(3, 1);
}

#[test]
fn batch_3_two_threads_matches() {
    check(3, 2);
}

/// Rows of one batch do not leak into each other (a per-image indexing slip would only show
/// when images differ), and a reused workspace gives the same bits as a fresh one.
#[test]
fn each_image_is_independent_of_its_batch_and_reruns_are_identical() {
    let (f3, _) = run(3, 1);
    let x = input_batch(SEED, 3, &Device::Cpu).unwrap();
    let last = fast().features(&x.i(2..3).unwrap()).unwrap();
    assert!(rel_err(&last, &f3.i(2..3).unwrap()) < PARITY_TOL);
    let (again, _) = run(3, 1);
    assert_eq!(
        f3.to_vec2::<f32>().unwrap(),
        again.to_vec2::<f32>().unwrap()
    );
}

#[test]
fn load_reads_a_file_and_bad_files_fail_like_the_reference() {
    let dir = tempfile::tempdir().unwrap();
    let path: PathBuf = dir.path().join("w.safetensors");
    write_googlenet_weights(&path, SEED).unwrap();
    let net = FastGoogLeNet::load(&path).unwrap();
    let x = input_batch(SEED, 1, &Device::Cpu).unwrap();
    let e = rel_err(
        &net.features(&x).unwrap(),
        &fixture()["features"].i(0..1).unwrap(),
    );
    assert!(e < PARITY_TOL, "{e}");
    let missing = FastGoogLeNet::load(Path::new("/nonexistent/w.safetensors"));
    assert!(matches!(missing, Err(Error::ReadWeights { .. })));
}

#[test]
fn bad_inputs_are_rejected_with_their_shape() {
    let x = Tensor::zeros((2, 1, 224, 224), DType::F32, &Device::Cpu).unwrap();
    let err = fast().features(&x).unwrap_err();
    assert!(
        matches!(&err, Error::InputShape { shape, .. } if shape == &[2, 1, 224, 224]),
        "{err}"
    );
    let f = Tensor::zeros((2, 512), DType::F32, &Device::Cpu).unwrap();
    let err = fast().classify_features(&f).unwrap_err();
    assert!(matches!(&err, Error::FeatureShape { .. }), "{err}");
}

#[test]
fn an_empty_batch_has_no_features_and_a_short_buffer_is_refused() {
    let x = Tensor::zeros((0, 3, 224, 224), DType::F32, &Device::Cpu).unwrap();
    assert_eq!(fast().features(&x).unwrap().dims(), [0, FEATURE_DIM]);
    // One image needs 3 · 224 · 224 floats; one short is an input-shape error naming the length.
    let pixels = vec![0f32; 3 * 224 * 224 - 1];
    let err = fast().features_nchw(&pixels, (1, 224, 224)).unwrap_err();
    assert!(
        matches!(&err, Error::InputShape { shape, .. } if shape == &[3 * 224 * 224 - 1]),
        "{err}"
    );
}

/// `profile` computes the same features as `features_nchw_on`, bit for bit, and times every layer
/// in order, for one image and for a batch of three, on two threads, and one image on one.
#[test]
fn a_profile_times_every_stage_and_changes_no_feature() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    for n in [1, 3] {
        let x = input_batch(SEED, n, &Device::Cpu).unwrap();
        let pixels = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let size = (n, 224, 224);
        let (plain, (profiled, stages)) = pool.install(|| {
            let plain = fast().features_nchw_on(&pixels, size, 2).unwrap();
            let start = std::time::Instant::now();
            let profile = fast().profile(&pixels, size, 2).unwrap();
            let wall = start.elapsed().as_secs_f64();
            let total: f64 = profile.1.iter().map(|s| s.seconds).sum();
            assert!(
                total <= wall * 1.05,
                "n={n}: stages sum to {total} s of {wall} s"
            );
            (plain, profile)
        });
        assert_eq!(plain, profiled, "n={n}: the profile changed the features");
        // Each layer where it first ran (at batch 3, the third image's 3a and 3b ran with their
        // steps split after the first two ran them whole, one on each thread).
        let mut distinct: Vec<&str> = Vec::new();
        for s in &stages {
            if !distinct.contains(&s.layer) {
                distinct.push(s.layer);
            }
        }
        let want = [
            "input",
            "conv1",
            "pool1",
            "conv2",
            "conv3",
            "pool2",
            "inception3a",
            "inception3b",
            "pool3",
            "inception4a",
            "inception4b",
            "inception4c",
            "inception4d",
            "inception4e",
            "pool4",
            "inception5a",
            "inception5b",
            "avgpool",
        ];
        assert_eq!(distinct, want, "n={n}");
        // On two threads a block's works run side by side in four steps.
        let parts: Vec<&str> = stages
            .iter()
            .filter(|s| s.layer == "inception4e")
            .map(|s| s.part)
            .collect();
        let four = [
            "reduce+pool4",
            "branch2+3 in",
            "branch2+3+4",
            "branch2+3 out",
        ];
        assert_eq!(parts, four, "n={n}");
        assert!(stages.iter().all(|s| s.seconds >= 0.0));
    }
    // On one thread, one after another.
    let x = input_batch(SEED, 1, &Device::Cpu).unwrap();
    let pixels = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let (_, stages) = fast().profile(&pixels, (1, 224, 224), 1).unwrap();
    let parts: Vec<&str> = stages
        .iter()
        .filter(|s| s.layer == "inception4e")
        .map(|s| s.part)
        .collect();
    assert_eq!(parts, ["reduce", "branch2", "branch3", "pool4", "branch4"]);
}

/// However many threads split each step and however many images share the batch, an image's
/// features are the same bits (the parts of a step change which thread computes an output, never
/// how), so a map built frame by frame equals one built from batched extraction; in both
/// precisions. Five images on two threads run two heads on each thread and the fifth with its
/// steps split; on three threads, a head on each and two split.
#[test]
fn features_are_the_same_bits_on_any_thread_count_and_batch() {
    let bf16 = FastGoogLeNet::new_in(vb(), Precision::Bf16).unwrap();
    for net in [fast(), &bf16] {
        same_bits_on_any_thread_count_and_batch(net);
    }
}

fn same_bits_on_any_thread_count_and_batch(net: &FastGoogLeNet) {
    let x = input_batch(SEED, 5, &Device::Cpu).unwrap();
    let pixels = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let on = |threads: usize, pixels: &[f32], n: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            net.features_nchw_on(pixels, (n, 224, 224), threads)
                .unwrap()
        })
    };
    let one_thread = on(1, &pixels, 5);
    assert_eq!(on(2, &pixels, 5), one_thread);
    assert_eq!(on(3, &pixels, 5), one_thread);
    let image = 3 * 224 * 224;
    assert_eq!(
        on(2, &pixels[..3 * image], 3),
        one_thread[..3 * FEATURE_DIM]
    );
    for i in 0..5 {
        let alone = on(2, &pixels[i * image..][..image], 1);
        assert_eq!(
            alone,
            one_thread[i * FEATURE_DIM..][..FEATURE_DIM],
            "{:?}, image {i}",
            net.precision()
        );
    }
}
