//! Time of the eval preprocessing, decode and resample + crop + normalize, on COLD-sized (320×240)
//! frames and on 640×480 ones (the same scene, upscaled and re-encoded at quality 90):
//! `cargo bench -p topomap-model --bench preprocess`.

use criterion::{criterion_group, criterion_main, Criterion};
use image::codecs::jpeg::JpegEncoder;
use std::hint::black_box;
use std::path::Path;
use topomap_model::preprocess::{load_rgb, preprocess_into, resample, TENSOR_LEN};

fn bench(c: &mut Criterion) {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/preprocess");
    let small = fixtures.join("in_scene_320x240_q90.jpg");
    let dir = tempfile::tempdir().expect("temporary directory");
    let large = dir.path().join("scene_640x480_q90.jpg");
    let upscaled = resample::resize(&load_rgb(&small).expect("JPEG fixture"), 640, 480);
    let file = std::fs::File::create(&large).expect("create a 640x480 JPEG");
    upscaled
        .write_with_encoder(JpegEncoder::new_with_quality(file, 90))
        .expect("encode a 640x480 JPEG");

    let mut out = vec![0.0; TENSOR_LEN];
    for (name, jpeg) in [("320x240", &small), ("640x480", &large)] {
        let img = load_rgb(jpeg).expect("decode the bench JPEG");
        c.bench_function(&format!("preprocess_into {name}"), |b| {
            b.iter(|| preprocess_into(black_box(&img), &mut out))
        });
        c.bench_function(&format!("load_rgb {name} JPEG"), |b| {
            b.iter(|| load_rgb(black_box(jpeg)).unwrap())
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
