//! The message types the readers understand, decoded from either wire format.
//!
//! Field order (the same in ROS 1 and ROS 2; only `Header` differs, see [`super::wire`]):
//! ```text
//! sensor_msgs/Image            header, height u32, width u32, encoding string, is_bigendian u8, step u32, data u8[]
//! sensor_msgs/CompressedImage  header, format string, data u8[]
//! geometry_msgs/Pose           position (3 f64), orientation (4 f64: x y z w)
//! geometry_msgs/PoseStamped    header, pose
//! .../PoseWithCovarianceStamped header, pose, covariance 36 f64
//! nav_msgs/Odometry            header, child_frame_id string, pose, covariance, twist...
//! tf2_msgs/TFMessage           TransformStamped[]: header, child_frame_id, translation (3 f64), rotation (4 f64)
//! ```

use image::RgbImage;

use super::error::DecodeError;
use super::trajectory::Pose;
use super::wire::{Reader, Wire};

/// What a topic's messages can serve as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    Image,
    CompressedImage,
    Odometry,
    PoseStamped,
    PoseWithCovarianceStamped,
    Tf,
}

impl Kind {
    /// The kind of a message type, spelled `pkg/msg/Name` (ROS 2) or `pkg/Name` (ROS 1).
    pub(crate) fn of(type_name: &str) -> Option<Kind> {
        let (pkg, name) = type_name.split_once('/')?;
        let name = name.strip_prefix("msg/").unwrap_or(name);
        Some(match (pkg, name) {
            ("sensor_msgs", "Image") => Kind::Image,
            ("sensor_msgs", "CompressedImage") => Kind::CompressedImage,
            ("nav_msgs", "Odometry") => Kind::Odometry,
            ("geometry_msgs", "PoseStamped") => Kind::PoseStamped,
            ("geometry_msgs", "PoseWithCovarianceStamped") => Kind::PoseWithCovarianceStamped,
            ("tf2_msgs", "TFMessage") | ("tf", "tfMessage") => Kind::Tf,
            _ => return None,
        })
    }

    pub(crate) fn is_image(self) -> bool {
        matches!(self, Kind::Image | Kind::CompressedImage)
    }

    /// A topic of its own that gives poses (TF is chosen by frame pair, not as a topic).
    pub(crate) fn is_pose(self) -> bool {
        matches!(
            self,
            Kind::Odometry | Kind::PoseStamped | Kind::PoseWithCovarianceStamped
        )
    }
}

type Result<T> = std::result::Result<T, DecodeError>;

fn pose(r: &mut Reader) -> Result<Pose> {
    Ok(Pose {
        translation: r.vec3()?,
        rotation: r.quat()?,
    })
}

/// A stamped pose from a pose-kind message.
pub(crate) fn decode_pose(kind: Kind, data: &[u8], wire: Wire) -> Result<(f64, Pose)> {
    let mut r = Reader::new(data, wire)?;
    let (stamp, _) = r.header()?;
    let at = |e: DecodeError| e.at(stamp);
    if kind == Kind::Odometry {
        r.string().map_err(at)?;
    }
    let p = pose(&mut r).map_err(at)?;
    if kind != Kind::PoseStamped {
        r.skip_f64(36).map_err(at)?;
    }
    Ok((stamp, p))
}

/// One transform of a `TFMessage`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Transform {
    pub stamp: f64,
    pub parent: String,
    pub child: String,
    pub pose: Pose,
}

pub(crate) fn decode_tf(data: &[u8], wire: Wire) -> Result<Vec<Transform>> {
    let mut r = Reader::new(data, wire)?;
    // A TransformStamped is at least 7 f64 + header: 56 bytes bounds the count.
    let n = r.seq_len(56)?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let (stamp, parent) = r.header()?;
        let child = r.string()?;
        let pose = pose(&mut r).map_err(|e| e.at(stamp))?;
        out.push(Transform {
            stamp,
            parent: strip_slash(parent),
            child: strip_slash(child),
            pose,
        });
    }
    Ok(out)
}

/// tf2 ignores a leading `/` on frame ids (ROS 1 bags often have them).
pub(crate) fn strip_slash(frame: String) -> String {
    match frame.strip_prefix('/') {
        Some(s) => s.to_string(),
        None => frame,
    }
}

/// The `header.stamp` of an image message, without decoding its pixels.
pub(crate) fn image_stamp(data: &[u8], wire: Wire) -> Result<f64> {
    let mut r = Reader::new(data, wire)?;
    Ok(r.header()?.0)
}

/// An image message decoded to RGB, with its stamp.
pub(crate) fn decode_image(kind: Kind, data: &[u8], wire: Wire) -> Result<(f64, RgbImage)> {
    let mut r = Reader::new(data, wire)?;
    let (stamp, _) = r.header()?;
    let img = match kind {
        Kind::CompressedImage => compressed(&mut r),
        _ => raw(&mut r),
    };
    img.map(|i| (stamp, i)).map_err(|e| e.at(stamp))
}

fn compressed(r: &mut Reader) -> Result<RgbImage> {
    let format = r.string()?;
    let data = r.bytes()?;
    let f = format.to_ascii_lowercase();
    let fmt = if f.contains("jpeg") || f.contains("jpg") {
        image::ImageFormat::Jpeg
    } else if f.contains("png") {
        image::ImageFormat::Png
    } else {
        return Err(DecodeError::new(format!(
            "compressed image format {format:?} is neither jpeg nor png"
        )));
    };
    // The pixel limit and the JPEG checks of image files hold for images in bags too.
    topomap_decode::decode_rgb(data, Some(fmt))
        .map_err(|e| DecodeError::new(format!("{format} image does not decode: {e}")))
}

fn raw(r: &mut Reader) -> Result<RgbImage> {
    let height = r.u32()?;
    let width = r.u32()?;
    let encoding = r.string()?;
    let big_endian = r.u8()? != 0;
    let step = r.u32()?;
    let data = r.bytes()?;
    super::pixels::raw_to_rgb(&encoding, width, height, big_endian, step, data)
        .map_err(DecodeError::new)
}

/// The encoding of an image message, without reading its pixels.
pub(crate) fn image_encoding(data: &[u8], wire: Wire) -> Result<String> {
    let mut r = Reader::new(data, wire)?;
    r.header()?;
    r.u32()?;
    r.u32()?;
    r.string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const KINDS: [Kind; 6] = [
        Kind::Image,
        Kind::CompressedImage,
        Kind::Odometry,
        Kind::PoseStamped,
        Kind::PoseWithCovarianceStamped,
        Kind::Tf,
    ];

    #[test]
    fn ros1_and_ros2_type_names() {
        assert_eq!(Kind::of("sensor_msgs/Image"), Some(Kind::Image));
        assert_eq!(Kind::of("sensor_msgs/msg/Image"), Some(Kind::Image));
        assert_eq!(Kind::of("tf2_msgs/msg/TFMessage"), Some(Kind::Tf));
        assert_eq!(Kind::of("sensor_msgs/msg/Imu"), None);
    }

    /// A ROS 1 image: header (seq, secs, nsecs, frame_id ""), then the image fields.
    fn ros1_image(w: u32, h: u32, enc: &str, step: u32, data: &[u8]) -> Vec<u8> {
        let mut m = Vec::new();
        for v in [1u32, 5, 500_000_000, 0, h, w, enc.len() as u32] {
            m.extend(v.to_le_bytes());
        }
        m.extend(enc.as_bytes());
        m.push(0);
        m.extend(step.to_le_bytes());
        m.extend((data.len() as u32).to_le_bytes());
        m.extend(data);
        m
    }

    #[test]
    fn bgra_swaps_and_drops_alpha_and_step_padding_is_skipped() {
        // 1x2 bgra8 with 2 bytes of row padding: (b, g, r, a) = (1, 2, 3, 9).
        let m = ros1_image(1, 2, "bgra8", 6, &[1, 2, 3, 9, 0, 0, 4, 5, 6, 9, 0, 0]);
        let (stamp, img) = decode_image(Kind::Image, &m, Wire::Ros1).unwrap();
        assert_eq!(stamp, 5.5);
        assert_eq!(img.as_raw(), &[3, 2, 1, 6, 5, 4]);
        let short = ros1_image(1, 2, "bgra8", 6, &[0; 11]);
        let err = decode_image(Kind::Image, &short, Wire::Ros1).unwrap_err();
        assert_eq!(err.stamp, Some(5.5));
        assert!(err.what.contains("needs 12 bytes"), "{}", err.what);
    }

    proptest! {
        #[test]
        fn arbitrary_messages_never_panic(data in prop::collection::vec(any::<u8>(), 0..300), cdr in any::<bool>()) {
            let wire = if cdr { Wire::Cdr } else { Wire::Ros1 };
            for kind in KINDS {
                let _ = match kind {
                    Kind::Tf => decode_tf(&data, wire).map(drop),
                    k if k.is_image() => decode_image(k, &data, wire).map(drop),
                    k => decode_pose(k, &data, wire).map(drop),
                };
            }
        }
    }
}
