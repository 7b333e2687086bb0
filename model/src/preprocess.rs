//! torchvision's ImageNet evaluation preprocessing, pixel for pixel.
//!
//! The pretrained GoogLeNet expects what this torchvision pipeline produces from a PIL image:
//!
//! ```text
//! Image.open(path).convert("RGB")
//! transforms.Resize(256)          shorter side to 256, PIL antialiased BILINEAR
//! transforms.CenterCrop(224)
//! transforms.ToTensor()           u8 / 255 as f32, HWC -> CHW
//! transforms.Normalize(mean=[0.485, 0.456, 0.406], std=[0.229, 0.224, 0.225])
//! ```
//!
//! JPEG files decode to the pixels PIL's libjpeg-turbo gives (zune-jpeg, the `image` crate's decoder, held to
//! them on 4:2:0, 4:2:2 with restart markers, 4:4:4, progressive and grey files), and
//! [`resize_shorter`](crate::preprocess::resize_shorter) reproduces Pillow's two-pass fixed-point
//! resampler exactly (see [`resample`](crate::preprocess::resample)), so the network's input is
//! torchvision's, value for value.

pub mod resample;

use image::{Rgb, RgbImage};

// Decoding, with its limits, is the decode crate's: the recording readers decode through it too.
pub use topomap_decode::{
    check_pixels, decode_rgb, load_rgb, DecodeFailure, Error, MAX_IMAGE_BYTES, MAX_IMAGE_PIXELS,
};

/// Target length of the shorter side in `Resize(256)`.
pub const RESIZE: u32 = 256;
/// Side of the square `CenterCrop(224)`: the network's input size.
pub const CROP: u32 = 224;
/// ImageNet channel means (R, G, B) of `Normalize`: the one definition. The networks fold it into their first
/// layer in f64 (`transform_input`, EfficientNet-Lite0's rescaling); the pixel table rounds it to f32, the
/// same f32 as the literals.
pub const MEAN: [f64; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (R, G, B) of `Normalize`, likewise.
pub const STD: [f64; 3] = [0.229, 0.224, 0.225];
/// Number of `f32`s in one preprocessed image: 3 × [`CROP`] × [`CROP`].
pub const TENSOR_LEN: usize = 3 * (CROP as usize) * (CROP as usize);

/// Output size of torchvision's `Resize(size)` for a `width` × `height` image: the shorter side
/// becomes `size`, the longer one `int(size * long / short)` (truncated, computed in f64 as Python
/// does).
pub fn resized_size(width: u32, height: u32, size: u32) -> (u32, u32) {
    let (short, long) = if width <= height {
        (width, height)
    } else {
        (height, width)
    };
    let new_long = (f64::from(size) * f64::from(long) / f64::from(short)) as u32;
    if width <= height {
        (size, new_long)
    } else {
        (new_long, size)
    }
}

/// torchvision's `Resize(size)` on a PIL image: the shorter side to `size` with Pillow's antialiased
/// bilinear filter, bit-exact.
///
/// # Panics
/// If the image is empty.
pub fn resize_shorter(img: &RgbImage, size: u32) -> RgbImage {
    let (w, h) = resized_size(img.width(), img.height(), size);
    resample::resize(img, w, h)
}

/// Where a crop of length `crop` starts along an axis of length `len`, as torchvision's
/// `center_crop` computes it: `int(round((len - crop) / 2.0))`, Python's `round` taking ties to
/// even (an excess of 117 starts at 58, one of 33 at 16). A negative start means zero padding.
fn crop_start(len: u32, crop: u32) -> i64 {
    if crop > len {
        // torchvision pads (crop - len) // 2 before, the rest after, then crops at 0.
        -i64::from((crop - len) / 2)
    } else {
        (f64::from(len - crop) / 2.0).round_ties_even() as i64
    }
}

/// torchvision's `CenterCrop(size)`; a side shorter than `size` is padded with black as torchvision
/// does.
pub fn center_crop(img: &RgbImage, size: u32) -> RgbImage {
    let x0 = crop_start(img.width(), size);
    let y0 = crop_start(img.height(), size);
    RgbImage::from_fn(size, size, |x, y| {
        let (sx, sy) = (i64::from(x) + x0, i64::from(y) + y0);
        if (0..i64::from(img.width())).contains(&sx) && (0..i64::from(img.height())).contains(&sy) {
            *img.get_pixel(sx as u32, sy as u32)
        } else {
            Rgb([0, 0, 0])
        }
    })
}

/// `ToTensor` then `Normalize` in f32, for every channel and level: `(v / 255 - mean) / std`, the
/// same IEEE operations torch performs, so the values are identical, not merely close.
fn normalization_table() -> [[f32; 256]; 3] {
    std::array::from_fn(|c| {
        std::array::from_fn(|v| (v as f32 / 255.0 - MEAN[c] as f32) / STD[c] as f32)
    })
}

/// `ToTensor` + `Normalize` of any RGB image into `out`, channel-major (CHW).
///
/// # Panics
/// If `out.len()` is not 3 × width × height.
pub fn normalize_into(img: &RgbImage, out: &mut [f32]) {
    let plane = img.width() as usize * img.height() as usize;
    assert_eq!(
        out.len(),
        3 * plane,
        "output holds {} values, a {}x{} RGB image needs {}",
        out.len(),
        img.width(),
        img.height(),
        3 * plane
    );
    let (r, rest) = out.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    normalize_pixels(&normalization_table(), img.as_raw(), [r, g, b]);
}

/// `ToTensor` + `Normalize` of packed RGB `pixels` into the three channel planes.
fn normalize_pixels(table: &[[f32; 256]; 3], pixels: &[u8], [r, g, b]: [&mut [f32]; 3]) {
    for (((px, r), g), b) in pixels.chunks_exact(3).zip(r).zip(g).zip(b) {
        *r = table[0][usize::from(px[0])];
        *g = table[1][usize::from(px[1])];
        *b = table[2][usize::from(px[2])];
    }
}

/// The whole eval transform into `out` ([`TENSOR_LEN`] values, 3 × 224 × 224 CHW), e.g. one slot of
/// a batch buffer. Only the pixels that survive the center crop are resampled, and each row is
/// normalized as it leaves the resampler; they equal `center_crop(&resize_shorter(img, RESIZE), CROP)`.
///
/// # Panics
/// If `out.len() != TENSOR_LEN` or the image is empty.
pub fn preprocess_into(img: &RgbImage, out: &mut [f32]) {
    assert_eq!(
        out.len(),
        TENSOR_LEN,
        "preprocess_into needs a slice of TENSOR_LEN values"
    );
    let (w, h) = resized_size(img.width(), img.height(), RESIZE);
    // The resized shorter side is RESIZE >= CROP, so the crop never pads.
    let x0 = crop_start(w, CROP) as u32;
    let y0 = crop_start(h, CROP) as u32;
    let table = normalization_table();
    let plane = (CROP * CROP) as usize;
    let (r, rest) = out.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    let side = CROP as usize;
    resample::resize_window_rows(img, w, h, x0..x0 + CROP, y0..y0 + CROP, |y, row| {
        let span = y * side..(y + 1) * side;
        let planes = [&mut r[span.clone()], &mut g[span.clone()], &mut b[span]];
        normalize_pixels(&table, row, planes);
    });
}

/// A zeroed buffer of `images` preprocessed images ([`TENSOR_LEN`] values each), allocated fallibly: a batch's
/// size comes from the caller (a flag, a binding's argument), so too large a one is an error, not an abort.
pub fn batch_buffer(images: usize) -> Result<Vec<f32>, crate::Error> {
    let too_big = || crate::Error::BatchMemory {
        images,
        bytes: images.saturating_mul(TENSOR_LEN * std::mem::size_of::<f32>()),
    };
    let len = images.checked_mul(TENSOR_LEN).ok_or_else(too_big)?;
    let mut out = Vec::new();
    out.try_reserve_exact(len).map_err(|_| too_big())?;
    out.resize(len, 0.0);
    Ok(out)
}

/// The whole eval transform: 3 × 224 × 224 normalized values, channel-major (CHW), what
/// `GoogLeNet::features` takes for one image.
///
/// # Panics
/// If the image is empty.
pub fn preprocess(img: &RgbImage) -> Vec<f32> {
    let mut out = vec![0.0; TENSOR_LEN];
    preprocess_into(img, &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_buffer_too_large_is_an_error_not_an_abort() {
        assert_eq!(batch_buffer(2).unwrap(), vec![0.0; 2 * TENSOR_LEN]);
        // 2^40 images of 602112 bytes: more than the address space; usize::MAX images overflow the count.
        for images in [1 << 40, usize::MAX] {
            let err = batch_buffer(images).unwrap_err().to_string();
            assert!(
                err.contains(&format!("a batch of {images} images")),
                "{err}"
            );
        }
    }

    #[test]
    fn resized_size_follows_torchvision() {
        // COLD's 320x240: 256 * 320 / 240 = 341.33 -> 341.
        assert_eq!(resized_size(320, 240, 256), (341, 256));
        assert_eq!(resized_size(240, 320, 256), (256, 341));
        // 256 * 300 / 257 = 298.83 -> 298 (truncation, not rounding).
        assert_eq!(resized_size(257, 300, 256), (256, 298));
        assert_eq!(resized_size(500, 257, 256), (498, 256));
        assert_eq!(resized_size(100, 100, 256), (256, 256));
        assert_eq!(resized_size(256, 384, 256), (256, 384));
    }

    #[test]
    fn crop_start_rounds_half_to_even() {
        assert_eq!(crop_start(341, 224), 58); // 58.5 -> 58
        assert_eq!(crop_start(257, 224), 16); // 16.5 -> 16
        assert_eq!(crop_start(259, 224), 18); // 17.5 -> 18
        assert_eq!(crop_start(298, 224), 37);
        assert_eq!(crop_start(224, 224), 0);
        assert_eq!(crop_start(221, 224), -1); // pads 1 before, 2 after
    }

    #[test]
    fn center_crop_pads_short_sides_with_black() {
        let img = RgbImage::from_fn(3, 6, |x, y| Rgb([10 * x as u8 + 1, 10 * y as u8, 7]));
        let out = center_crop(&img, 4);
        // Width 3 -> pad 0 before, 1 after; height 6 -> start at round(1.0) = 1.
        assert_eq!(out.get_pixel(0, 0), img.get_pixel(0, 1));
        assert_eq!(out.get_pixel(2, 3), img.get_pixel(2, 4));
        assert_eq!(out.get_pixel(3, 2), &Rgb([0, 0, 0]));
    }

    #[test]
    fn normalization_is_chw_with_imagenet_constants() {
        let img = RgbImage::from_fn(2, 1, |x, _| {
            if x == 0 {
                Rgb([0, 128, 255])
            } else {
                Rgb([255, 0, 51])
            }
        });
        let mut out = [0.0; 6];
        normalize_into(&img, &mut out);
        // R plane first: (0 - 0.485) / 0.229 = -2.1179, (1 - 0.485) / 0.229 = 2.2489.
        let expected = [
            -0.485 / 0.229,
            0.515 / 0.229,
            (128.0 / 255.0 - 0.456) / 0.224,
            -0.456 / 0.224,
            0.594 / 0.225,
            (0.2 - 0.406) / 0.225,
        ];
        for (got, want) in out.iter().zip(expected) {
            assert!((f64::from(*got) - want).abs() < 1e-6, "{out:?}");
        }
    }

    #[test]
    fn fused_preprocess_equals_resize_then_crop() {
        // Extreme aspect ratios too: for 90x2 only a 224-wide window of an 11520x256 resize is made.
        for (w, h) in [
            (320, 240),
            (240, 320),
            (100, 75),
            (257, 300),
            (256, 256),
            (600, 230),
            (1, 1),
            (1, 40),
            (90, 2),
        ] {
            let img = RgbImage::from_fn(w, h, |x, y| {
                Rgb([
                    (x * 5 + y) as u8,
                    (x * y / 7) as u8,
                    ((x + 3 * y) % 251) as u8,
                ])
            });
            let crop = center_crop(&resize_shorter(&img, RESIZE), CROP);
            let mut expected = vec![0.0; TENSOR_LEN];
            normalize_into(&crop, &mut expected);
            assert_eq!(preprocess(&img), expected, "{w}x{h}");
        }
    }
}
