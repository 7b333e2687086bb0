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
//! [`resize_shorter`](crate::preprocess::resize_shorter) reproduces Pillow's two-pass fixed-point
//! resampler exactly (see [`resample`](crate::preprocess::resample)),
//! so on the same decoded pixels the crop is identical to torchvision's. JPEG decoding is the one
//! step that is not: the `image` crate's decoder (zune-jpeg) and Pillow's libjpeg-turbo differ by a
//! few levels, mostly where 4:2:0 chroma is upsampled (zune-jpeg rounds after the vertical and again
//! after the horizontal step of the "fancy" upsampling, libjpeg-turbo once). On the test fixtures:
//! 4:2:0 at quality 90, 75 % of values exact, max 4, mean 0.34 levels, network-input cosine
//! 0.99994; 4:4:4, 99 % exact, max 3.

pub mod resample;

use image::{ImageFormat, ImageReader, Rgb, RgbImage};
use std::io::Cursor;
use std::path::{Path, PathBuf};

/// Target length of the shorter side in `Resize(256)`.
pub const RESIZE: u32 = 256;
/// Side of the square `CenterCrop(224)`: the network's input size.
pub const CROP: u32 = 224;
/// ImageNet channel means (R, G, B) of `Normalize`.
pub const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (R, G, B) of `Normalize`.
pub const STD: [f32; 3] = [0.229, 0.224, 0.225];
/// Number of `f32`s in one preprocessed image: 3 × [`CROP`] × [`CROP`].
pub const TENSOR_LEN: usize = 3 * (CROP as usize) * (CROP as usize);

/// Failure to turn a file into pixels.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file could not be opened or read.
    #[error("cannot read image {}", path.display())]
    Read {
        /// The image file.
        path: PathBuf,
        /// What the operating system reported.
        source: std::io::Error,
    },
    /// The path is a folder, device, FIFO or socket, not a regular file.
    #[error("image {} is not a regular file", path.display())]
    NotAFile {
        /// The path.
        path: PathBuf,
    },
    /// The file is larger than any camera image ([`MAX_IMAGE_BYTES`]).
    #[error("image {} is {bytes} bytes, more than the {MAX_IMAGE_BYTES} an image may have", path.display())]
    TooLarge {
        /// The image file.
        path: PathBuf,
        /// Its size.
        bytes: u64,
    },
    /// The image has more pixels than any camera frame ([`MAX_IMAGE_PIXELS`]).
    #[error("image {} is {width} × {height} pixels, more than the {MAX_IMAGE_PIXELS} an image may have", path.display())]
    TooManyPixels {
        /// The image file.
        path: PathBuf,
        /// Its width, from its header.
        width: u32,
        /// Its height, from its header.
        height: u32,
    },
    /// The JPEG data stops before the end-of-image marker, or before the last row its header declares:
    /// the file was cut short.
    #[error("image {} is truncated: {what}", path.display())]
    Truncated {
        /// The image file.
        path: PathBuf,
        /// Where its data ends.
        what: &'static str,
    },
    /// The contents are not a JPEG or PNG image, or are corrupt.
    #[error("cannot decode image {}", path.display())]
    Decode {
        /// The image file.
        path: PathBuf,
        /// What the decoder reported.
        source: image::ImageError,
    },
}

/// The largest image file read: 256 MiB, far above any camera frame (a 24-megapixel PNG is ≈ 70 MB).
pub const MAX_IMAGE_BYTES: u64 = 256 << 20;

/// The most pixels a decoded image may have: 8192 × 8192 (64 Mi), above any camera frame (a 61-megapixel
/// sensor's 9504 × 6336 is 57 Mi). It bounds what decoding one image takes, whatever its header declares: at
/// most 256 MiB as RGBA and 192 MiB as RGB. A PNG of a few hundred bytes can declare 100000 × 100000.
pub const MAX_IMAGE_PIXELS: u64 = 1 << 26;

/// Why bytes did not decode to pixels (the caller names the file or message).
#[derive(Debug, thiserror::Error)]
pub enum DecodeFailure {
    /// The header declares more than [`MAX_IMAGE_PIXELS`]; nothing was decoded.
    #[error("{width} × {height} pixels, more than the {MAX_IMAGE_PIXELS} an image may have")]
    TooManyPixels {
        /// The declared width.
        width: u32,
        /// The declared height.
        height: u32,
    },
    /// The JPEG data ends early; the `image` crate's decoder would fill the missing part with grey.
    #[error("truncated: {0}")]
    Truncated(&'static str),
    /// Not a JPEG or PNG image, or a corrupt one.
    #[error("{0}")]
    Decode(image::ImageError),
}

/// Decode a JPEG or PNG file (format from its contents, not its name) to 8-bit RGB, like PIL's
/// `Image.open(path).convert("RGB")`: grey is replicated, alpha dropped, EXIF orientation ignored.
/// A JPEG whose data ends before its end-of-image marker or before the rows its header declares is an
/// error, as in PIL (the `image` crate's decoder would fill the missing part with grey); so is an image
/// of more than [`MAX_IMAGE_PIXELS`], refused from its header before any pixel is decoded.
pub fn load_rgb(path: &Path) -> Result<RgbImage, Error> {
    let read_error = |source| Error::Read {
        path: path.to_owned(),
        source,
    };
    // A device, FIFO or huge file is refused before anything is read: `/dev/zero` would never end, a FIFO
    // would wait for a writer.
    let meta = std::fs::metadata(path).map_err(read_error)?;
    if !meta.is_file() {
        return Err(Error::NotAFile {
            path: path.to_owned(),
        });
    }
    if meta.len() > MAX_IMAGE_BYTES {
        return Err(Error::TooLarge {
            path: path.to_owned(),
            bytes: meta.len(),
        });
    }
    let bytes = std::fs::read(path).map_err(read_error)?;
    decode_rgb(&bytes, None).map_err(|e| {
        let path = path.to_owned();
        match e {
            DecodeFailure::TooManyPixels { width, height } => Error::TooManyPixels {
                path,
                width,
                height,
            },
            DecodeFailure::Truncated(what) => Error::Truncated { path, what },
            DecodeFailure::Decode(source) => Error::Decode { path, source },
        }
    })
}

/// The image in `bytes` as 8-bit RGB, as [`load_rgb`] decodes a file's; `format` is the caller's when it
/// knows it (a ROS `CompressedImage` says it), else guessed from the contents.
pub fn decode_rgb(bytes: &[u8], format: Option<ImageFormat>) -> Result<RgbImage, DecodeFailure> {
    let reader = || match format {
        Some(format) => ImageReader::with_format(Cursor::new(bytes), format),
        None => ImageReader::new(Cursor::new(bytes))
            .with_guessed_format()
            .expect("reading from memory cannot fail"),
    };
    if reader().format() == Some(ImageFormat::Jpeg) {
        return decode_jpeg(bytes);
    }
    let (width, height) = reader().into_dimensions().map_err(DecodeFailure::Decode)?;
    check_pixels(width, height)?;
    Ok(reader()
        .decode()
        .map_err(DecodeFailure::Decode)?
        .into_rgb8())
}

/// Refuses a `width` × `height` image of more than [`MAX_IMAGE_PIXELS`].
pub fn check_pixels(width: u32, height: u32) -> Result<(), DecodeFailure> {
    if u64::from(width) * u64::from(height) > MAX_IMAGE_PIXELS {
        return Err(DecodeFailure::TooManyPixels { width, height });
    }
    Ok(())
}

/// A JPEG decoded by zune-jpeg, the `image` crate's decoder, called as the `image` crate calls it (so the pixels
/// are the same), but refusing a sequential JPEG whose data ends before the last row its header declares: zune-jpeg
/// fills the rows left with grey once it meets the end marker. The scan is decoded with zero bytes in place of its
/// end marker, in strict mode, where running out of them is an error. (Progressive JPEGs decode as they are: each
/// scan refines the whole image, and one cut short leaves it coarse, not grey.) Stray bytes between segments, which
/// libjpeg skips with a warning, are skipped here too.
fn decode_jpeg(bytes: &[u8]) -> Result<RgbImage, DecodeFailure> {
    use zune_core::bytestream::ZCursor;
    use zune_core::colorspace::ColorSpace;
    use zune_jpeg::errors::DecodeErrors;
    let Some(layout) = jpeg_layout(bytes) else {
        return Err(DecodeFailure::Truncated(
            "its JPEG data ends before the end-of-image marker",
        ));
    };
    let jpeg_error = |e: DecodeErrors| {
        DecodeFailure::Decode(image::ImageError::Decoding(
            image::error::DecodingError::new(ImageFormat::Jpeg.into(), e.to_string()),
        ))
    };
    let decoder = |data, strict: bool, out: ColorSpace| {
        let options = zune_core::options::DecoderOptions::default()
            .set_strict_mode(strict)
            .set_max_width(usize::MAX)
            .set_max_height(usize::MAX)
            .jpeg_set_out_colorspace(out);
        zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(data), options)
    };
    let mut headers = decoder(bytes, false, ColorSpace::RGB);
    headers.decode_headers().map_err(jpeg_error)?;
    let (w, h) = headers.dimensions().expect("headers were decoded");
    // JPEG dimensions are at most 65535.
    let (width, height) = (w as u32, h as u32);
    check_pixels(width, height)?;
    // The `image` crate's choice: these four as they are, every other colour space as RGB.
    let space = match headers.input_colorspace().expect("headers were decoded") {
        c @ (ColorSpace::RGB | ColorSpace::RGBA | ColorSpace::Luma | ColorSpace::LumaA) => c,
        _ => ColorSpace::RGB,
    };
    let as_is = || decoder(bytes, false, space).decode().map_err(jpeg_error);
    let pixels = if layout.progressive {
        as_is()?
    } else {
        let mut unended = bytes[..layout.end].to_vec();
        unended.extend([0; 8]);
        match decoder(&unended, true, space).decode() {
            Ok(pixels) => pixels,
            Err(DecodeErrors::ExhaustedData) => {
                return Err(DecodeFailure::Truncated(
                    "its JPEG data ends before the last row its header declares",
                ))
            }
            Err(DecodeErrors::FormatStatic(what)) if what.contains("Premature end of buffer") => {
                return Err(DecodeFailure::Truncated(
                    "its JPEG data ends before the last row its header declares",
                ))
            }
            Err(DecodeErrors::FormatStatic(what))
                if what.contains("Extra bytes between headers") =>
            {
                as_is()?
            }
            Err(e) => return Err(jpeg_error(e)),
        }
    };
    let rgb: Vec<u8> = match space {
        ColorSpace::RGB => pixels,
        ColorSpace::RGBA => pixels
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        ColorSpace::Luma => pixels.iter().flat_map(|&v| [v, v, v]).collect(),
        ColorSpace::LumaA => pixels
            .chunks_exact(2)
            .flat_map(|p| [p[0], p[0], p[0]])
            .collect(),
        _ => unreachable!("the output colour space is one of four"),
    };
    RgbImage::from_raw(width, height, rgb).ok_or_else(|| {
        jpeg_error(DecodeErrors::FormatStatic(
            "the decoded data does not match the image's dimensions",
        ))
    })
}

/// Where a JPEG's end-of-image marker is and what kind of JPEG it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct JpegLayout {
    /// The offset of the end-of-image marker (its `FF`).
    end: usize,
    /// Whether a progressive frame header (SOF2, SOF6, SOF10, SOF14) came before it.
    progressive: bool,
}

/// Where a JPEG stream's markers lead to its end-of-image marker (EOI) inside `data`; `None` if they do not.
///
/// Header segments are skipped by their length; in entropy-coded data `FF 00` is a stuffed byte and
/// `FF D0`..`FF D7` are restart markers, so the first other marker ends the scan. Bytes between
/// segments are skipped, as libjpeg does with a warning.
fn jpeg_layout(data: &[u8]) -> Option<JpegLayout> {
    const EOI: u8 = 0xD9;
    const SOS: u8 = 0xDA;
    let is_standalone = |m: u8| matches!(m, 0x00 | 0x01 | 0xD0..=0xD8);
    let mut i = 0;
    let mut progressive = false;
    loop {
        // Find the next marker code: `FF`, any number of `FF` fill bytes, then the code.
        while i < data.len() && data[i] != 0xFF {
            i += 1;
        }
        while i < data.len() && data[i] == 0xFF {
            i += 1;
        }
        let &marker = data.get(i)?;
        i += 1;
        if marker == EOI {
            return Some(JpegLayout {
                end: i - 2,
                progressive,
            });
        }
        progressive |= matches!(marker, 0xC2 | 0xC6 | 0xCA | 0xCE);
        if is_standalone(marker) {
            continue;
        }
        let len = data
            .get(i..i + 2)
            .map(|l| usize::from(u16::from_be_bytes([l[0], l[1]])))?;
        if len < 2 || i + len > data.len() {
            return None;
        }
        i += len;
        if marker == SOS {
            // Skip the entropy-coded data up to the `FF` of the marker that ends it.
            loop {
                while i < data.len() && data[i] != 0xFF {
                    i += 1;
                }
                let mut j = i;
                while j < data.len() && data[j] == 0xFF {
                    j += 1;
                }
                match data.get(j) {
                    None => return None,
                    Some(0x00 | 0xD0..=0xD7) => i = j + 1,
                    Some(_) => break,
                }
            }
        }
    }
}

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
    std::array::from_fn(|c| std::array::from_fn(|v| (v as f32 / 255.0 - MEAN[c]) / STD[c]))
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
    fn jpeg_end_is_found_past_segments_stuffing_and_restarts() {
        // SOI, APP0 (length 4) whose payload holds a fake EOI, SOS (length 3), entropy data with a
        // stuffed FF 00 and a restart marker, then EOI.
        let complete = [
            0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x04, 0xFF, 0xD9, 0xFF, 0xDA, 0x00, 0x03, 0x01, 0x12,
            0xFF, 0x00, 0x34, 0xFF, 0xD3, 0x56, 0xFF, 0xFF, 0xD9,
        ];
        let end = complete.len() - 2;
        let layout = JpegLayout {
            end,
            progressive: false,
        };
        assert_eq!(jpeg_layout(&complete), Some(layout));
        for cut in 0..complete.len() {
            assert_eq!(jpeg_layout(&complete[..cut]), None, "cut at {cut}");
        }
        // A progressive frame header (SOF2, length 2) before the scan.
        let mut progressive = complete[..8].to_vec();
        progressive.extend([0xFF, 0xC2, 0x00, 0x02]);
        progressive.extend(&complete[8..]);
        assert!(jpeg_layout(&progressive).unwrap().progressive);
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
