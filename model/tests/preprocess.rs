//! Golden tests of the eval preprocessing against torchvision + Pillow.
//!
//! The fixtures and `expected.json` come from `fixtures/preprocess/make_fixtures.py` (rerun it with
//! `~/.cache/topomap-peers/bin/python model/fixtures/preprocess/make_fixtures.py`). Run with
//! `--nocapture` to see the measured agreement.

use image::RgbImage;
use serde_json::Value;
use std::path::{Path, PathBuf};
use topomap_model::preprocess::{
    self, center_crop, load_rgb, normalize_into, preprocess, preprocess_into, resample,
    resize_shorter, CROP, MEAN, RESIZE, STD, TENSOR_LEN,
};

/// Tolerance on the f64 sum of a 150 528-value tensor whose values match exactly: only the order of
/// the additions differs from torch's.
const SUM_TOLERANCE: f64 = 1e-6;
fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/preprocess")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(fixtures().join("expected.json"))
        .expect("fixtures/preprocess/expected.json");
    serde_json::from_str(&text).expect("expected.json is JSON")
}

fn fixture_image(value: &Value) -> RgbImage {
    let path = fixtures().join(value.as_str().expect("a file name"));
    load_rgb(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn size_of(value: &Value) -> (u32, u32) {
    let v: Vec<u32> = value
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_u64().unwrap() as u32)
        .collect();
    (v[0], v[1])
}

/// How closely two images of the same size agree, over all channel values.
struct Agreement {
    values: usize,
    exact: usize,
    max_diff: u8,
    sum_diff: u64,
}

impl Agreement {
    fn of(ours: &RgbImage, theirs: &RgbImage) -> Self {
        assert_eq!(ours.dimensions(), theirs.dimensions());
        let diffs = ours
            .as_raw()
            .iter()
            .zip(theirs.as_raw())
            .map(|(a, b)| a.abs_diff(*b));
        let mut agreement = Agreement {
            values: ours.as_raw().len(),
            exact: 0,
            max_diff: 0,
            sum_diff: 0,
        };
        for d in diffs {
            agreement.exact += usize::from(d == 0);
            agreement.max_diff = agreement.max_diff.max(d);
            agreement.sum_diff += u64::from(d);
        }
        agreement
    }

    fn exact_percent(&self) -> f64 {
        100.0 * self.exact as f64 / self.values as f64
    }

    fn mean_diff(&self) -> f64 {
        self.sum_diff as f64 / self.values as f64
    }
}

impl std::fmt::Display for Agreement {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.3} % exact, max |diff| {}, mean |diff| {:.4} ({} values)",
            self.exact_percent(),
            self.max_diff,
            self.mean_diff(),
            self.values
        )
    }
}

#[test]
fn png_crops_equal_torchvision_exactly() {
    let expected = expected();
    for case in expected["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let img = fixture_image(&case["input"]);
        assert_eq!(img.dimensions(), size_of(&case["size"]), "{name}");
        let resized = resize_shorter(&img, RESIZE);
        assert_eq!(resized.dimensions(), size_of(&case["resized"]), "{name}");
        let ours = center_crop(&resized, CROP);
        let theirs = fixture_image(&case["crop"]);
        let agreement = Agreement::of(&ours, &theirs);
        println!("{name}: crop vs torchvision {agreement}");
        // The target is >= 99 % exact and within one level; the resampler is Pillow's own
        // arithmetic, so anything short of identical is a bug.
        assert_eq!(agreement.exact, agreement.values, "{name}: {agreement}");
    }
}

#[test]
fn tensors_equal_torchvision() {
    // From PNG and JPEG files alike.
    let expected = expected();
    let pngs = expected["cases"].as_array().unwrap();
    for case in pngs
        .iter()
        .chain(expected["jpeg_cases"].as_array().unwrap())
    {
        let name = case["name"].as_str().unwrap();
        let tensor = preprocess(&fixture_image(&case["input"]));
        assert_eq!(tensor.len(), TENSOR_LEN);
        for sample in case["tensor"]["samples"].as_array().unwrap() {
            let index = sample[0].as_u64().unwrap() as usize;
            let want = sample[1].as_f64().unwrap() as f32;
            assert_eq!(tensor[index], want, "{name}: value {index} (CHW order)");
        }
        let sum: f64 = tensor.iter().map(|&v| f64::from(v)).sum();
        let want = case["tensor"]["sum"].as_f64().unwrap();
        assert!(
            (sum - want).abs() <= SUM_TOLERANCE * want.abs().max(1.0),
            "{name}: sum {sum} vs torch {want}"
        );
    }
}

#[test]
fn normalization_of_every_level_equals_torchvision() {
    // torchvision's ToTensor + Normalize of levels 0..=255 in each channel, bit for bit.
    let expected = expected();
    let lut = expected["normalize_lut"].as_array().unwrap();
    let img = RgbImage::from_fn(256, 1, |x, _| image::Rgb([x as u8; 3]));
    let mut ours = vec![0.0; 3 * 256];
    normalize_into(&img, &mut ours);
    for (c, (row, ours)) in lut.iter().zip(ours.chunks_exact(256)).enumerate() {
        for (level, (want, got)) in row.as_array().unwrap().iter().zip(ours).enumerate() {
            assert_eq!(
                *got,
                want.as_f64().unwrap() as f32,
                "channel {c}, level {level}"
            );
        }
    }
    assert_eq!(MEAN, [0.485, 0.456, 0.406]);
    assert_eq!(STD, [0.229, 0.224, 0.225]);
    assert_eq!((RESIZE, CROP, TENSOR_LEN), (256, 224, 3 * 224 * 224));
}

#[test]
fn plain_resizes_equal_pillow_exactly() {
    // Upscaling, and the single-pass cases (only one dimension changes) that Resize(256) never hits.
    let expected = expected();
    for case in expected["resize_cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let (w, h) = size_of(&case["size"]);
        let ours = resample::resize(&fixture_image(&case["input"]), w, h);
        let theirs = fixture_image(&case["output"]);
        let agreement = Agreement::of(&ours, &theirs);
        println!("{name}: resize to {w}x{h} vs Pillow {agreement}");
        assert_eq!(agreement.exact, agreement.values, "{name}: {agreement}");
    }
}

#[test]
fn jpeg_decodes_as_libjpeg_turbo_does() {
    // 4:2:0 (smooth, and sharp colour edges), 4:4:4, 4:2:2 with restart markers, progressive: PIL's pixels
    // exactly, so the crop, and the network's input, are torchvision's too.
    let expected = expected();
    let cases = expected["jpeg_cases"].as_array().unwrap();
    assert_eq!(cases.len(), 5);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let ours = fixture_image(&case["input"]);
        let decode = Agreement::of(&ours, &fixture_image(&case["decoded"]));
        println!("{name}: decode vs PIL {decode}");
        assert_eq!(decode.exact, decode.values, "{name}: {decode}");
        let crop = Agreement::of(
            &center_crop(&resize_shorter(&ours, RESIZE), CROP),
            &fixture_image(&case["crop"]),
        );
        println!("{name}: crop vs torchvision {crop}");
        assert_eq!(crop.exact, crop.values, "{name}: {crop}");
    }
}

#[test]
fn other_modes_decode_like_pil_convert_rgb() {
    // Grey is replicated, alpha dropped (not composited), palettes expanded, a grey JPEG decoded as libjpeg-turbo does.
    let expected = expected();
    for case in expected["decode_cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let agreement = Agreement::of(
            &fixture_image(&case["input"]),
            &fixture_image(&case["decoded"]),
        );
        println!("{name} ({}): decode vs PIL {agreement}", case["mode"]);
        assert_eq!(agreement.exact, agreement.values, "{name}: {agreement}");
    }
}

#[test]
#[should_panic(expected = "TENSOR_LEN")]
fn preprocess_into_rejects_a_wrong_slot_size() {
    let img = RgbImage::new(320, 240);
    preprocess_into(&img, &mut vec![0.0; TENSOR_LEN - 1]);
}

#[test]
fn bad_files_are_errors_naming_the_file() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("preprocess-bad-files");
    std::fs::create_dir_all(&dir).unwrap();
    let jpeg = std::fs::read(fixtures().join("in_scene_320x240_q90.jpg")).unwrap();
    let png = std::fs::read(fixtures().join("in_scene_320x240.png")).unwrap();
    let cases: [(&str, &[u8]); 5] = [
        ("text.jpeg", b"t1234_x1.0_y2.0_a0.5.jpeg is not a picture\n"),
        ("empty.jpeg", b""),
        ("truncated.jpeg", &jpeg[..jpeg.len() / 2]),
        ("truncated.png", &png[..png.len() / 2]),
        ("unknown.dat", &[0u8; 64]),
    ];
    for (file, bytes) in cases {
        let path = dir.join(file);
        std::fs::write(&path, bytes).unwrap();
        let err = match load_rgb(&path) {
            Ok(img) => panic!("{file} decoded to a {}x{} image", img.width(), img.height()),
            Err(e) => e,
        };
        println!("{file}: {err}");
        assert!(
            err.to_string().contains(&path.display().to_string()),
            "{err}"
        );
        if file == "truncated.jpeg" {
            assert!(
                matches!(err, preprocess::Error::Truncated { .. }),
                "{err:?}"
            );
        } else {
            assert!(matches!(err, preprocess::Error::Decode { .. }), "{err:?}");
        }
    }
    let missing = dir.join("missing.jpeg");
    let err = load_rgb(&missing).unwrap_err();
    assert!(matches!(err, preprocess::Error::Read { .. }), "{err:?}");
    assert!(
        err.to_string().contains(&missing.display().to_string()),
        "{err}"
    );
}
