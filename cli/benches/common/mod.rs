//! What the extraction benches share: the seeded JPEGs they run on.

use std::path::Path;

use image::{Rgb, RgbImage};

/// Distinct pictures a bench dataset repeats.
pub const DISTINCT_IMAGES: usize = 16;

/// A smooth, seeded picture: JPEG decoding costs what a camera frame costs.
pub fn write_image(path: &Path, seed: u32, (width, height): (u32, u32)) {
    let img = RgbImage::from_fn(width, height, |x, y| {
        let v = |k: u32| ((x * (k + seed) + y * (2 * k + 1) + seed * 37) % 256) as u8;
        Rgb([v(1), v(2), v(3)])
    });
    img.save(path).expect("write a benchmark image");
}
