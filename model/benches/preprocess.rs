//! Time of the eval preprocessing, decode and resample + crop + normalize, on COLD-sized (320×240)
//! frames and on 640×480 and 1280×960 ones (the same scene, upscaled and re-encoded at quality 90):
//! `cargo bench -p topomap-model --bench preprocess`.
//!
//! For the two larger sizes it also times what decoding only the pixels the 256-pixel resize needs would
//! cost: zune-jpeg's reduced-IDCT output at the smallest n/8 scale whose shorter side is still at least
//! 256 (5/8 of 640×480, 3/8 of 1280×960), and the preprocessing of that smaller image. The reduced
//! decode's entropy decoding is the full one's, and its reduced IDCTs are scalar code, so it saves less
//! than its pixels suggest (`scaled … decode` plus `scaled … preprocess_into` against `load_rgb …` plus
//! `preprocess_into …`).

use criterion::{criterion_group, criterion_main, Criterion};
use image::codecs::jpeg::JpegEncoder;
use std::hint::black_box;
use std::path::Path;
use topomap_model::preprocess::{load_rgb, preprocess_into, resample, RESIZE, TENSOR_LEN};
use zune_core::bytestream::ZCursor;
use zune_core::colorspace::ColorSpace;
use zune_core::options::{DecoderOptions, JpegScale};

/// `bytes` decoded by zune-jpeg to RGB at `scale`: the pixels and their width and height.
fn decode_scaled(bytes: &[u8], scale: JpegScale) -> (Vec<u8>, (usize, usize)) {
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::RGB)
        .jpeg_set_scale(scale);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    let pixels = decoder.decode().expect("decode the bench JPEG");
    (pixels, decoder.output_dimensions().expect("decoded"))
}

/// The smallest n/8 scale whose shorter side is at least [`RESIZE`] for a frame whose shorter side is `short`.
fn smallest_scale(short: usize) -> Option<JpegScale> {
    use JpegScale::*;
    [
        Eighth,
        Quarter,
        ThreeEighths,
        Half,
        FiveEighths,
        ThreeQuarters,
        SevenEighths,
    ]
    .into_iter()
    .find(|s| (short * s.numerator()).div_ceil(s.denominator()) >= RESIZE as usize)
}

/// The 320×240 fixture resampled to `width` × `height` and written as a quality-90 JPEG in `dir`.
fn upscaled_jpeg(small: &Path, (width, height): (u32, u32), dir: &Path) -> std::path::PathBuf {
    let path = dir.join(format!("scene_{width}x{height}_q90.jpg"));
    let upscaled = resample::resize(&load_rgb(small).expect("JPEG fixture"), width, height);
    let file = std::fs::File::create(&path).expect("create a bench JPEG");
    upscaled
        .write_with_encoder(JpegEncoder::new_with_quality(file, 90))
        .expect("encode a bench JPEG");
    path
}

fn bench(c: &mut Criterion) {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/preprocess");
    let small = fixtures.join("in_scene_320x240_q90.jpg");
    let dir = tempfile::tempdir().expect("temporary directory");
    let large = upscaled_jpeg(&small, (640, 480), dir.path());
    let larger = upscaled_jpeg(&small, (1280, 960), dir.path());

    let mut out = vec![0.0; TENSOR_LEN];
    for (name, jpeg) in [
        ("320x240", &small),
        ("640x480", &large),
        ("1280x960", &larger),
    ] {
        let img = load_rgb(jpeg).expect("decode the bench JPEG");
        c.bench_function(&format!("preprocess_into {name}"), |b| {
            b.iter(|| preprocess_into(black_box(&img), &mut out))
        });
        c.bench_function(&format!("load_rgb {name} JPEG"), |b| {
            b.iter(|| load_rgb(black_box(jpeg)).unwrap())
        });
        let short = img.width().min(img.height()) as usize;
        let Some(scale) = smallest_scale(short) else {
            continue;
        };
        let bytes = std::fs::read(jpeg).expect("read the bench JPEG");
        let (pixels, (w, h)) = decode_scaled(&bytes, scale);
        let (n, d) = (scale.numerator(), scale.denominator());
        c.bench_function(&format!("scaled {n}/{d} decode {name} JPEG"), |b| {
            b.iter(|| decode_scaled(black_box(&bytes), scale))
        });
        let reduced = image::RgbImage::from_raw(w as u32, h as u32, pixels).expect("RGB");
        c.bench_function(
            &format!("scaled {n}/{d} preprocess_into {name} ({w}x{h})"),
            |b| b.iter(|| preprocess_into(black_box(&reduced), &mut out)),
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
