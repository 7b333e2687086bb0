//! Image bytes to pixels, bounded: JPEG and PNG files and messages decoded to 8-bit RGB as PIL's
//! `Image.open(path).convert("RGB")` does, with every size a file declares checked before anything is decoded
//! ([`MAX_IMAGE_BYTES`], [`MAX_IMAGE_PIXELS`]) and a JPEG cut short refused instead of filled with grey.
//!
//! The network's preprocessing (topomap-model) and the recording readers (topomap-robot) both decode through it,
//! so an image reads the same from a file and from a bag message, and neither reader links the network.
#![deny(missing_docs)]

use std::io::Cursor;
use std::path::{Path, PathBuf};

use image::{ImageFormat, ImageReader, RgbImage};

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
/// fills the rows left with grey once it meets the end marker, except in strict mode, where meeting it early is an
/// error. (Progressive JPEGs decode as they are: each scan refines the whole image, and one cut short leaves it
/// coarse, not grey.) Stray bytes between segments, which libjpeg skips with a warning, are skipped here too.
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
        // Through the end-of-image marker: whatever follows it is not the image's.
        match decoder(&bytes[..layout.end + 2], true, space).decode() {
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
    // The next `FF` at or after `i`, else the end (memchr's vector search: the entropy-coded data is nearly all of
    // a JPEG, and an `FF` in it is rare).
    let next_ff =
        |i: usize| memchr::memchr(0xFF, &data[i.min(data.len())..]).map_or(data.len(), |k| i + k);
    loop {
        // Find the next marker code: `FF`, any number of `FF` fill bytes, then the code.
        i = next_ff(i);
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
                i = next_ff(i);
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
