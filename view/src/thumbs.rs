//! Thumbnails: a few of the frames a node wins, scaled to [`WIDTH`](crate::thumbs::WIDTH) pixels wide and embedded in the page as
//! JPEG data URIs, so that the page needs no file beside it.

use std::path::Path;

use anyhow::Result;
use base64::Engine as _;
use image::codecs::jpeg::JpegEncoder;
use image::imageops::FilterType;
use image::RgbImage;
use rayon::prelude::*;
use topomap_io::bad_input;

/// Thumbnail width in pixels (the height keeps the image's aspect, up to [`MAX_HEIGHT`]).
pub const WIDTH: u32 = 96;
/// The tallest thumbnail: an image more than four times as tall as wide is narrowed to fit (a 1 × 100000 image
/// would otherwise make a 96 × 9600000 thumbnail, 2.7 GB).
pub const MAX_HEIGHT: u32 = 4 * WIDTH;
/// JPEG quality of a thumbnail: small files; faces and furniture still read at this size.
const QUALITY: u8 = 70;
/// Frames shown per node.
pub const PER_NODE: usize = 6;

/// Up to [`PER_NODE`] of `won` spread evenly over it: the middle of each of that many equal stretches.
pub fn pick<T: Copy>(won: &[T]) -> Vec<T> {
    let n = won.len().min(PER_NODE);
    (0..n)
        .map(|i| won[(2 * i + 1) * won.len() / (2 * n)])
        .collect()
}

/// The thumbnail of the image at `path` as a `data:image/jpeg;base64,…` URI; an unreadable image is bad input.
/// The image is read as `extract` reads it (a regular file, at most
/// [`MAX_IMAGE_PIXELS`](topomap_model::preprocess::MAX_IMAGE_PIXELS), a JPEG whole).
pub fn data_uri(path: &Path) -> Result<String> {
    let img = topomap_model::preprocess::load_rgb(path).map_err(|e| {
        // The reader's error names the image.
        bad_input!(
            "cannot make a thumbnail: {}",
            topomap_io::error::message(&anyhow::Error::new(e))
        )
    })?;
    image_uri(&img)
}

/// The thumbnail of decoded pixels (a bag's image) as a `data:image/jpeg;base64,…` URI.
pub fn image_uri(img: &RgbImage) -> Result<String> {
    let (width, height) = size(img.width(), img.height());
    let small = image::imageops::resize(img, width, height, FilterType::Triangle);
    let mut jpeg = Vec::new();
    JpegEncoder::new_with_quality(&mut jpeg, QUALITY).encode_image(&small)?;
    Ok(format!(
        "data:image/jpeg;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(jpeg)
    ))
}

/// The size of the thumbnail of a `width` × `height` image: [`WIDTH`] wide, as tall as the aspect says, within
/// [`MAX_HEIGHT`]; never 0.
fn size(width: u32, height: u32) -> (u32, u32) {
    let (w, h) = (u64::from(width.max(1)), u64::from(height.max(1)));
    let tall = (u64::from(WIDTH) * h / w).max(1);
    if tall <= u64::from(MAX_HEIGHT) {
        return (WIDTH, tall as u32);
    }
    let narrow = (u64::from(MAX_HEIGHT) * w / h).max(1);
    (narrow as u32, MAX_HEIGHT)
}

/// The thumbnails of `paths`, in order, decoded on every core.
pub fn data_uris(paths: &[&Path]) -> Result<Vec<String>> {
    paths.par_iter().map(|p| data_uri(p)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_the_middles_of_equal_stretches() {
        assert_eq!(pick(&[7]), [7]);
        assert_eq!(pick(&(0..12).collect::<Vec<_>>()), [1, 3, 5, 7, 9, 11]);
        assert_eq!(pick(&(0..3).collect::<Vec<_>>()), [0, 1, 2]);
        assert!(pick::<u8>(&[]).is_empty());
    }

    #[test]
    fn thumbnails_keep_the_aspect_within_bounds() {
        assert_eq!(size(320, 240), (96, 72));
        assert_eq!(size(1, 100_000), (1, MAX_HEIGHT));
        assert_eq!(size(100, 400), (96, 384));
        assert_eq!(size(100, 500), (76, 384));
        assert_eq!(size(100_000, 1), (96, 1));
    }

    #[test]
    fn a_thumbnail_is_a_small_jpeg_data_uri_and_the_same_every_time() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("frame.png");
        image::RgbImage::from_fn(320, 240, |x, y| image::Rgb([x as u8, y as u8, 90]))
            .save(&path)
            .unwrap();
        let uri = data_uri(&path).unwrap();
        assert!(
            uri.starts_with("data:image/jpeg;base64,/9j/"),
            "{}",
            &uri[..40]
        );
        assert!(uri.len() < 6000, "{} bytes", uri.len());
        assert_eq!(uri, data_uri(&path).unwrap());
        let err = data_uri(&dir.path().join("missing.jpeg")).unwrap_err();
        assert!(topomap_io::is_bad_input(&err));
    }
}
