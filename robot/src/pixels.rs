//! The pixels of a raw `sensor_msgs/Image` as RGB, for every camera encoding the readers decode.
//!
//! ```text
//! rgb8 bgr8 rgba8 bgra8 mono8 8UC1        8 bits a channel, alpha dropped, mono copied to r = g = b
//! rgb16 bgr16 rgba16 bgra16 mono16        16 bits a channel, in the byte order `is_bigendian` says, to 8 bits
//!                                         as v8 = round(v16 * 255 / 65535) = (255 v16 + 32767) div 65535
//! bayer_rggb8 bggr8 gbrg8 grbg8 (and …16) one colour a pixel in a 2x2 pattern, the first row's two then the
//!                                         second's (rggb: R G / G B); 16-bit ones first to 8 bits as above.
//!                                         Bilinear demosaic: a pixel's own colour is kept, each other colour is
//!                                         the mean (rounded half up) of the pixels of that colour among its 8
//!                                         neighbours inside the image: at R, G of the 4 beside it and B of the
//!                                         4 diagonal; at G, R and B of the 2 beside it of each.
//! yuv422 = uyvy (U Y0 V Y1), yuyv = yuv422_yuy2 (Y0 U Y1 V)  two pixels in 4 bytes sharing U and V; BT.601 in
//!                                         limited ("video") range, Y in 16..235, U, V in 16..240:
//!   R = 1.164 (Y - 16) + 1.596 (V - 128)
//!   G = 1.164 (Y - 16) - 0.392 (U - 128) - 0.813 (V - 128)
//!   B = 1.164 (Y - 16) + 2.017 (U - 128)                        each rounded to nearest and clamped to 0..255
//! ```
//!
//! Depth and other non-camera encodings (`16UC1`, `32FC1`, OpenCV's `<bits><U|S|F>C<n>` but `8UC1`) are not
//! pictures of the scene: [`is_camera`] tells them apart, and a topic of them is never chosen as the image topic.

use image::RgbImage;

/// The encodings decoded, for messages.
pub(crate) const ENCODINGS: &str = "rgb8, bgr8, rgba8, bgra8, mono8, rgb16, bgr16, rgba16, bgra16, mono16, \
     bayer_rggb8, bayer_bggr8, bayer_gbrg8, bayer_grbg8 and their 16-bit forms, yuv422 (uyvy), yuyv";

/// Whether `encoding` is a camera's picture (not depth, disparity, or another OpenCV matrix type).
pub(crate) fn is_camera(encoding: &str) -> bool {
    let cv = encoding.split_once('C').is_some_and(|(bits, n)| {
        let (digits, kind) = bits.split_at(bits.len().saturating_sub(1));
        !digits.is_empty()
            && digits.bytes().all(|b| b.is_ascii_digit())
            && matches!(kind, "U" | "S" | "F")
            && !n.is_empty()
            && n.bytes().all(|b| b.is_ascii_digit())
    });
    !cv || encoding == "8UC1"
}

/// How the bytes of a pixel row hold the colours.
enum Layout {
    /// `channels` samples of `bytes` bytes a pixel; the sample index of red, green and blue.
    Packed {
        channels: usize,
        bytes: usize,
        order: [usize; 3],
    },
    /// A Bayer mosaic: the colour (0 red, 1 green, 2 blue) at (even, even), (odd, even), (even, odd), (odd, odd).
    Bayer { pattern: [usize; 4], bytes: usize },
    /// 4:2:2 YUV, two pixels in 4 bytes: the offsets of Y0, U, Y1, V.
    Yuv422 { at: [usize; 4] },
}

fn layout(encoding: &str) -> Option<Layout> {
    let packed = |channels, bytes, order| {
        Some(Layout::Packed {
            channels,
            bytes,
            order,
        })
    };
    let bayer = |p: &str, bytes| {
        let colour = |c| match c {
            b'r' => 0,
            b'g' => 1,
            _ => 2,
        };
        let b = p.as_bytes();
        Some(Layout::Bayer {
            pattern: [colour(b[0]), colour(b[1]), colour(b[2]), colour(b[3])],
            bytes,
        })
    };
    match encoding {
        "rgb8" => packed(3, 1, [0, 1, 2]),
        "bgr8" => packed(3, 1, [2, 1, 0]),
        "rgba8" => packed(4, 1, [0, 1, 2]),
        "bgra8" => packed(4, 1, [2, 1, 0]),
        "mono8" | "8UC1" => packed(1, 1, [0, 0, 0]),
        "rgb16" => packed(3, 2, [0, 1, 2]),
        "bgr16" => packed(3, 2, [2, 1, 0]),
        "rgba16" => packed(4, 2, [0, 1, 2]),
        "bgra16" => packed(4, 2, [2, 1, 0]),
        "mono16" => packed(1, 2, [0, 0, 0]),
        "yuv422" | "uyvy" | "UYVY" => Some(Layout::Yuv422 { at: [1, 0, 3, 2] }),
        "yuyv" | "yuv422_yuy2" | "YUYV" => Some(Layout::Yuv422 { at: [0, 1, 2, 3] }),
        _ => {
            let rest = encoding.strip_prefix("bayer_")?;
            let (p, bits) = rest.split_at(rest.len().min(4));
            if !["rggb", "bggr", "gbrg", "grbg"].contains(&p) {
                return None;
            }
            match bits {
                "8" => bayer(p, 1),
                "16" => bayer(p, 2),
                _ => None,
            }
        }
    }
}

/// A 16-bit sample to 8 bits: round(v * 255 / 65535).
pub(crate) fn to8(v: u16) -> u8 {
    ((u32::from(v) * 255 + 32767) / 65535) as u8
}

/// BT.601 limited range to RGB (see the module docs).
pub(crate) fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = 1.164 * (f64::from(y) - 16.0);
    let (d, e) = (f64::from(u) - 128.0, f64::from(v) - 128.0);
    let px = |x: f64| x.round().clamp(0.0, 255.0) as u8;
    [
        px(c + 1.596 * e),
        px(c - 0.392 * d - 0.813 * e),
        px(c + 2.017 * d),
    ]
}

/// The pixels of a `width` x `height` image of `encoding`, rows `step` bytes apart in `data`, as RGB; `Err` says
/// what is wrong. The size is checked against the data before anything is allocated.
pub fn raw_to_rgb(
    encoding: &str,
    width: u32,
    height: u32,
    big_endian: bool,
    step: u32,
    data: &[u8],
) -> Result<RgbImage, String> {
    let Some(layout) = layout(encoding) else {
        let what = if is_camera(encoding) {
            ""
        } else {
            " (not a camera image)"
        };
        return Err(format!(
            "image encoding {encoding:?}{what} is not supported ({ENCODINGS} are)"
        ));
    };
    let (w, h, step) = (width as usize, height as usize, step as usize);
    if w == 0 || h == 0 {
        return Err(format!("empty {width}x{height} image"));
    }
    topomap_decode::check_pixels(width, height).map_err(|e| format!("{encoding} image of {e}"))?;
    let row = match &layout {
        Layout::Packed {
            channels, bytes, ..
        } => w.saturating_mul(channels * bytes),
        Layout::Bayer { bytes, .. } => w.saturating_mul(*bytes),
        Layout::Yuv422 { .. } => {
            if w % 2 != 0 {
                return Err(format!("{encoding} image of odd width {width}"));
            }
            w.saturating_mul(2)
        }
    };
    if step < row || step.checked_mul(h) != Some(data.len()) {
        return Err(format!(
            "{width}x{height} {encoding} image with step {step} needs {} bytes (rows of at least {row}), has {}",
            step.saturating_mul(h),
            data.len()
        ));
    }
    let sample = |line: &[u8], i: usize, bytes: usize| -> u8 {
        if bytes == 1 {
            return line[i];
        }
        let b = [line[2 * i], line[2 * i + 1]];
        to8(if big_endian {
            u16::from_be_bytes(b)
        } else {
            u16::from_le_bytes(b)
        })
    };
    // Bounded by data.len(): w * h * 3 <= 3 * step * h.
    let mut out = Vec::with_capacity(w * h * 3);
    match layout {
        Layout::Packed {
            channels,
            bytes,
            order,
        } => {
            for y in 0..h {
                let line = &data[y * step..y * step + row];
                for x in 0..w {
                    out.extend(order.map(|c| sample(line, x * channels + c, bytes)));
                }
            }
        }
        Layout::Yuv422 { at } => {
            for y in 0..h {
                let line = &data[y * step..y * step + row];
                for pair in line.chunks_exact(4) {
                    let (u, v) = (pair[at[1]], pair[at[3]]);
                    out.extend(yuv_to_rgb(pair[at[0]], u, v));
                    out.extend(yuv_to_rgb(pair[at[2]], u, v));
                }
            }
        }
        Layout::Bayer { pattern, bytes } => {
            let mosaic: Vec<u8> = (0..h)
                .flat_map(|y| {
                    let line = &data[y * step..y * step + row];
                    (0..w).map(move |x| sample(line, x, bytes))
                })
                .collect();
            out.extend(demosaic(&mosaic, w, h, pattern));
        }
    }
    RgbImage::from_raw(width, height, out).ok_or_else(|| "image buffer of the wrong size".into())
}

/// Bilinear demosaic of a `w` x `h` Bayer mosaic (see the module docs), as RGB bytes.
pub(crate) fn demosaic(mosaic: &[u8], w: usize, h: usize, pattern: [usize; 4]) -> Vec<u8> {
    let colour = |x: usize, y: usize| pattern[(y % 2) * 2 + x % 2];
    let mut out = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let own = colour(x, y);
            let (mut sum, mut n) = ([0u32; 3], [0u32; 3]);
            for ny in y.saturating_sub(1)..(y + 2).min(h) {
                for nx in x.saturating_sub(1)..(x + 2).min(w) {
                    if (nx, ny) != (x, y) {
                        let c = colour(nx, ny);
                        sum[c] += u32::from(mosaic[ny * w + nx]);
                        n[c] += 1;
                    }
                }
            }
            for c in 0..3 {
                // A 1-pixel-wide or -high image lacks some colours: its own stands in.
                let mean = (sum[c] + n[c] / 2).checked_div(n[c]).map(|m| m as u8);
                out.push(match mean {
                    Some(m) if c != own => m,
                    _ => mosaic[y * w + x],
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sixteen_bits_round_to_eight() {
        // (255 v + 32767) div 65535: 0 -> 0, 257 -> 1.4999 -> 1, 32768 -> 128.0007 -> 128, 65535 -> 255.
        assert_eq!([0, 257, 32768, 65535].map(to8), [0, 1, 128, 255]);
        // Around 128.5: (255 * 33024 + 32767) div 65535 = 8453887 div 65535 = 128 (65535 * 129 = 8454015),
        // (255 * 33025 + 32767) div 65535 = 8454142 div 65535 = 129.
        assert_eq!([33024, 33025].map(to8), [128, 129]);
    }

    #[test]
    fn rgb16_honours_the_byte_order() {
        // One pixel (r, g, b) = (0x1234, 0x8000, 0xffff): 0x1234 = 4660 -> (1188300 + 32767) div 65535 = 18.
        let le = [0x34, 0x12, 0x00, 0x80, 0xff, 0xff];
        let be = [0x12, 0x34, 0x80, 0x00, 0xff, 0xff];
        assert_eq!(
            raw_to_rgb("rgb16", 1, 1, false, 6, &le).unwrap().as_raw(),
            &[18, 128, 255]
        );
        assert_eq!(
            raw_to_rgb("rgb16", 1, 1, true, 6, &be).unwrap().as_raw(),
            &[18, 128, 255]
        );
        assert_eq!(
            raw_to_rgb("bgr16", 1, 1, true, 6, &be).unwrap().as_raw(),
            &[255, 128, 18]
        );
        assert_eq!(
            raw_to_rgb("mono16", 1, 1, true, 2, &[0x80, 0x00])
                .unwrap()
                .as_raw(),
            &[128; 3]
        );
    }

    #[test]
    fn bilinear_demosaic_of_a_4x2_rggb_mosaic() {
        // R G R G      values   10  20  30  40
        // G B G B               50  60  70  80
        let mosaic = [10, 20, 30, 40, 50, 60, 70, 80];
        let rgb = demosaic(&mosaic, 4, 2, [0, 1, 1, 2]);
        let px = |x: usize, y: usize| &rgb[(y * 4 + x) * 3..(y * 4 + x) * 3 + 3];
        // (0,0) R 10: G of (1,0) 20 and (0,1) 50 -> 35; B of (1,1) 60.
        assert_eq!(px(0, 0), [10, 35, 60]);
        // (1,0) G 20: R of (0,0) 10 and (2,0) 30 -> 20; B of (1,1) 60.
        assert_eq!(px(1, 0), [20, 20, 60]);
        // (2,0) R 30: G of 20, 40, 70 -> 43.33 -> 43; B of (1,1) 60 and (3,1) 80 -> 70.
        assert_eq!(px(2, 0), [30, 43, 70]);
        // (1,1) B 60: R of (0,0) 10, (2,0) 30 -> 20; G of (1,0) 20, (0,1) 50, (2,1) 70 -> 46.67 -> 47.
        assert_eq!(px(1, 1), [20, 47, 60]);
        // (3,1) B 80: R of (2,0) 30; G of (3,0) 40 and (2,1) 70 -> 55.
        assert_eq!(px(3, 1), [30, 55, 80]);
        // The same mosaic as bggr reads the colours the other way round: (0,0) is B.
        let bgr = demosaic(&mosaic, 4, 2, [2, 1, 1, 0]);
        assert_eq!(&bgr[..3], [60, 35, 10]);
    }

    #[test]
    fn yuv_bt601_limited_range() {
        // Black, white and the primaries' corners: Y 16 -> 0, Y 235 -> 1.164 * 219 = 254.9 -> 255.
        assert_eq!(yuv_to_rgb(16, 128, 128), [0, 0, 0]);
        assert_eq!(yuv_to_rgb(235, 128, 128), [255, 255, 255]);
        // Y 81, U 90, V 240 (BT.601 red): R = 1.164 * 65 + 1.596 * 112 = 75.66 + 178.75 = 254.4 -> 254,
        // G = 75.66 - 0.392 * (-38) - 0.813 * 112 = 75.66 + 14.90 - 91.06 = -0.5 -> 0, B = 75.66 + 2.017 * (-38)
        // = 75.66 - 76.65 = -0.99 -> 0 (clamped).
        assert_eq!(yuv_to_rgb(81, 90, 240), [254, 0, 0]);
        // uyvy and yuyv: the same two pixels, bytes in their orders.
        let uyvy = raw_to_rgb("uyvy", 2, 1, false, 4, &[90, 81, 240, 235]).unwrap();
        let yuyv = raw_to_rgb("yuyv", 2, 1, false, 4, &[81, 90, 235, 240]).unwrap();
        assert_eq!(uyvy, yuyv);
        assert_eq!(&uyvy.as_raw()[..3], [254, 0, 0]);
        assert!(raw_to_rgb("yuv422", 3, 1, false, 6, &[0; 6])
            .unwrap_err()
            .contains("odd width"));
    }

    #[test]
    fn depth_is_not_a_camera_image() {
        for enc in ["16UC1", "32FC1", "16SC1", "64FC3", "8UC3"] {
            assert!(!is_camera(enc), "{enc}");
        }
        for enc in ["rgb8", "mono16", "8UC1", "bayer_rggb8", "yuv422", "nv12"] {
            assert!(is_camera(enc), "{enc}");
        }
        let err = raw_to_rgb("16UC1", 1, 1, false, 2, &[0, 0]).unwrap_err();
        assert!(
            err.contains("\"16UC1\" (not a camera image) is not supported"),
            "{err}"
        );
    }
}
