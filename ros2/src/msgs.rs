//! The messages the live node publishes, encoded as little-endian CDR with the encapsulation header, field by
//! field in the order of their `.msg` definitions (ROS 2 Humble and Jazzy, `ros2/common_interfaces`; the two
//! lay out every message here identically, Jazzy only adds the constant `ARROW_STRIP=12` to Marker):
//!
//! ```text
//! builtin_interfaces/Time       int32 sec, uint32 nanosec
//! builtin_interfaces/Duration   int32 sec, uint32 nanosec
//! std_msgs/Header               builtin_interfaces/Time stamp, string frame_id
//! std_msgs/String               string data
//! std_msgs/ColorRGBA            float32 r, g, b, a
//! geometry_msgs/Point           float64 x, y, z
//! geometry_msgs/Vector3         float64 x, y, z
//! geometry_msgs/Quaternion      float64 x, y, z, w
//! geometry_msgs/Pose            Point position, Quaternion orientation
//! geometry_msgs/PoseStamped     std_msgs/Header header, Pose pose
//! sensor_msgs/CompressedImage   std_msgs/Header header, string format, uint8[] data
//! visualization_msgs/UVCoordinate  float32 u, float32 v
//! visualization_msgs/MeshFile   string filename, uint8[] data
//! visualization_msgs/Marker
//!     std_msgs/Header header
//!     string ns
//!     int32 id
//!     int32 type                  ARROW=0 CUBE=1 SPHERE=2 CYLINDER=3 LINE_STRIP=4 LINE_LIST=5 CUBE_LIST=6
//!                                 SPHERE_LIST=7 POINTS=8 TEXT_VIEW_FACING=9 MESH_RESOURCE=10 TRIANGLE_LIST=11
//!     int32 action                ADD=0 MODIFY=0 DELETE=2 DELETEALL=3
//!     geometry_msgs/Pose pose
//!     geometry_msgs/Vector3 scale
//!     std_msgs/ColorRGBA color
//!     builtin_interfaces/Duration lifetime
//!     bool frame_locked
//!     geometry_msgs/Point[] points
//!     std_msgs/ColorRGBA[] colors
//!     string texture_resource
//!     sensor_msgs/CompressedImage texture
//!     UVCoordinate[] uv_coordinates
//!     string text
//!     string mesh_resource
//!     MeshFile mesh_file
//!     bool mesh_use_embedded_materials
//! visualization_msgs/MarkerArray   Marker[] markers
//! ```
//!
//! (ROS 2 Rolling has since made UVCoordinate's fields float64; the markers here leave `uv_coordinates` empty,
//! which is the same bytes either way.) Galactic and older Markers end after `colors` with `text`,
//! `mesh_resource` and `mesh_use_embedded_materials`, without the texture and mesh-file fields: RViz of those
//! distributions cannot read these markers.

use crate::cdr::CdrWriter;

/// A ROS time (`builtin_interfaces/Time`): seconds and nanoseconds since the Unix epoch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stamp {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds within the second, below 10⁹.
    pub nanosec: u32,
}

impl Stamp {
    /// The stamp of a time in nanoseconds since the epoch; seconds beyond `i32::MAX` (the year 2038) saturate.
    pub fn from_nanos(ns: u64) -> Self {
        let sec = i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX);
        Stamp {
            sec,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// Marker types and actions (visualization_msgs/msg/Marker's constants).
const SPHERE: i32 = 2;
const LINE_LIST: i32 = 5;
const TEXT_VIEW_FACING: i32 = 9;
const ADD: i32 = 0;

/// The marker namespaces: one sphere per map node (its id is the node's), one line list of all edges, one text
/// per labelled node (its id is the node's).
pub const NODES_NS: &str = "topomap/nodes";
/// See [`NODES_NS`].
pub const EDGES_NS: &str = "topomap/edges";
/// See [`NODES_NS`].
pub const LABELS_NS: &str = "topomap/labels";

/// A node's sphere diameter and a label's text height, in metres (a node covers λ = 0.9 m).
const NODE_DIAMETER: f64 = 0.3;
const LABEL_HEIGHT: f64 = 0.2;
/// How far above its node a label floats, in metres.
const LABEL_LIFT: f64 = 0.35;
/// The edges' line width in metres and colour (opaque grey).
const EDGE_WIDTH: f64 = 0.05;
const EDGE_RGBA: [f32; 4] = [0.6, 0.6, 0.6, 1.0];
const LABEL_RGBA: [f32; 4] = [1.0, 1.0, 1.0, 1.0];

/// One map node as a marker: its id, position in the map frame, colour and an optional label.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeMarker<'a> {
    /// The node's index in the map, which is the sphere's (and label's) marker id.
    pub id: i32,
    /// Position in the map frame, metres.
    pub position: [f64; 3],
    /// Colour, red, green, blue, alpha in 0..=1.
    pub rgba: [f32; 4],
    /// Text shown above the node (its place, say); `None` for no label.
    pub label: Option<&'a str>,
}

fn header(w: &mut CdrWriter, stamp: Stamp, frame_id: &str) {
    w.i32(stamp.sec);
    w.u32(stamp.nanosec);
    w.string(frame_id);
}

fn pose(w: &mut CdrWriter, position: [f64; 3], orientation_xyzw: [f64; 4]) {
    position
        .iter()
        .chain(&orientation_xyzw)
        .for_each(|&v| w.f64(v));
}

fn rgba(w: &mut CdrWriter, c: [f32; 4]) {
    c.iter().for_each(|&v| w.f32(v));
}

/// `std_msgs/msg/String`.
pub fn string(data: &str) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.string(data);
    w.finish()
}

/// `geometry_msgs/msg/PoseStamped`; the orientation is a quaternion x, y, z, w.
pub fn pose_stamped(
    frame_id: &str,
    stamp: Stamp,
    position: [f64; 3],
    orientation_xyzw: [f64; 4],
) -> Vec<u8> {
    let mut w = CdrWriter::new();
    header(&mut w, stamp, frame_id);
    pose(&mut w, position, orientation_xyzw);
    w.finish()
}

/// What differs between the markers this module writes; every other field is left at its default (identity
/// orientation, lifetime 0 = forever, not frame-locked, no texture, no mesh).
struct Marker<'a> {
    ns: &'a str,
    id: i32,
    kind: i32,
    position: [f64; 3],
    scale: [f64; 3],
    color: [f32; 4],
    points: &'a [[f64; 3]],
    text: &'a str,
}

fn marker(w: &mut CdrWriter, frame_id: &str, stamp: Stamp, m: &Marker) {
    header(w, stamp, frame_id);
    w.string(m.ns);
    w.i32(m.id);
    w.i32(m.kind);
    w.i32(ADD);
    pose(w, m.position, [0.0, 0.0, 0.0, 1.0]);
    m.scale.iter().for_each(|&v| w.f64(v));
    rgba(w, m.color);
    w.i32(0); // lifetime.sec
    w.u32(0); // lifetime.nanosec
    w.bool(false); // frame_locked
    w.len(m.points.len());
    m.points.iter().flatten().for_each(|&v| w.f64(v));
    w.len(0); // colors
    w.string(""); // texture_resource
    header(w, Stamp::default(), ""); // texture.header
    w.string(""); // texture.format
    w.bytes(&[]); // texture.data
    w.len(0); // uv_coordinates
    w.string(m.text);
    w.string(""); // mesh_resource
    w.string(""); // mesh_file.filename
    w.bytes(&[]); // mesh_file.data
    w.bool(false); // mesh_use_embedded_materials
}

/// `visualization_msgs/msg/MarkerArray` of a map: a SPHERE per node (namespace [`NODES_NS`], id the node's), one
/// LINE_LIST of every edge (namespace [`EDGES_NS`], id 0, present even with no edges so that old edges are
/// replaced), and a TEXT_VIEW_FACING label above each node that has one (namespace [`LABELS_NS`]).
pub fn markers(
    frame_id: &str,
    stamp: Stamp,
    nodes: &[NodeMarker],
    edges: &[[[f64; 3]; 2]],
) -> Vec<u8> {
    let points: Vec<[f64; 3]> = edges.iter().flatten().copied().collect();
    let labelled = nodes.iter().filter(|n| n.label.is_some()).count();
    let mut w = CdrWriter::new();
    w.len(nodes.len() + 1 + labelled);
    for n in nodes {
        let sphere = Marker {
            ns: NODES_NS,
            id: n.id,
            kind: SPHERE,
            position: n.position,
            scale: [NODE_DIAMETER; 3],
            color: n.rgba,
            points: &[],
            text: "",
        };
        marker(&mut w, frame_id, stamp, &sphere);
    }
    let lines = Marker {
        ns: EDGES_NS,
        id: 0,
        kind: LINE_LIST,
        position: [0.0; 3],
        scale: [EDGE_WIDTH, 0.0, 0.0], // LINE_LIST: only x, the line width, is used
        color: EDGE_RGBA,
        points: &points,
        text: "",
    };
    marker(&mut w, frame_id, stamp, &lines);
    for n in nodes {
        if let Some(label) = n.label {
            let [x, y, z] = n.position;
            let text = Marker {
                ns: LABELS_NS,
                id: n.id,
                kind: TEXT_VIEW_FACING,
                position: [x, y, z + LABEL_LIFT],
                scale: [0.0, 0.0, LABEL_HEIGHT], // TEXT_VIEW_FACING: only z, the text height, is used
                color: LABEL_RGBA,
                points: &[],
                text: label,
            };
            marker(&mut w, frame_id, stamp, &text);
        }
    }
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A zeroed body of `len` bytes (after the header) with values placed at hand-computed offsets.
    struct Expected(Vec<u8>);

    impl Expected {
        fn new(len: usize) -> Self {
            let mut bytes = vec![0u8; 4 + len];
            bytes[1] = 1; // CDR_LE
            Expected(bytes)
        }
        fn put(&mut self, offset: usize, value: &[u8]) -> &mut Self {
            self.0[4 + offset..4 + offset + value.len()].copy_from_slice(value);
            self
        }
        fn u32(&mut self, offset: usize, v: u32) -> &mut Self {
            self.put(offset, &v.to_le_bytes())
        }
        fn f32(&mut self, offset: usize, v: f32) -> &mut Self {
            self.put(offset, &v.to_le_bytes())
        }
        fn f64(&mut self, offset: usize, v: f64) -> &mut Self {
            self.put(offset, &v.to_le_bytes())
        }
        /// A string at `offset`: length with NUL, then the bytes (the NUL is already zero).
        fn string(&mut self, offset: usize, s: &str) -> &mut Self {
            self.u32(offset, s.len() as u32 + 1)
                .put(offset + 4, s.as_bytes())
        }
    }

    #[test]
    fn string_message() {
        assert_eq!(string("hi"), [0, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0]);
        assert_eq!(string(""), [0, 1, 0, 0, 1, 0, 0, 0, 0]);
    }

    #[test]
    fn stamps_split_nanoseconds() {
        assert_eq!(
            Stamp::from_nanos(1_700_000_000_123_456_789),
            Stamp {
                sec: 1_700_000_000,
                nanosec: 123_456_789
            }
        );
        assert_eq!(Stamp::from_nanos(u64::MAX).sec, i32::MAX);
    }

    #[test]
    fn pose_stamped_message() {
        // stamp.sec @0, stamp.nanosec @4, frame_id @8 (len 4, "map\0" to 16), then seven float64 from 16 (already
        // aligned to 8): position 16, 24, 32 and orientation x, y, z, w at 40, 48, 56, 64; 72 bytes in all.
        let got = pose_stamped(
            "map",
            Stamp { sec: 1, nanosec: 2 },
            [1.5, -2.0, 0.25],
            [0.0, 0.0, 0.6, 0.8],
        );
        let mut want = Expected::new(72);
        want.u32(0, 1).u32(4, 2).string(8, "map");
        for (i, v) in [1.5, -2.0, 0.25, 0.0, 0.0, 0.6, 0.8]
            .into_iter()
            .enumerate()
        {
            want.f64(16 + 8 * i, v);
        }
        assert_eq!(got, want.0);
    }

    /// A marker's empty fields after its points, from `colors_at`, the offset of the colors count (a multiple of
    /// 4): colors, texture, uv_coordinates, text, mesh; returns the offset just past the marker.
    fn marker_tail(want: &mut Expected, colors_at: usize) -> usize {
        // colors count (0) @c, texture_resource "" @c+4 (NUL at c+8), pad to c+12: texture.header.stamp sec, nanosec
        // @c+12, c+16, frame_id "" @c+20 (NUL c+24), pad: format "" @c+28 (NUL c+32), pad: data count @c+36,
        // uv_coordinates count @c+40, text "" @c+44 (NUL c+48), pad: mesh_resource "" @c+52 (NUL c+56), pad:
        // mesh_file.filename "" @c+60 (NUL c+64), pad: mesh_file.data count @c+68, mesh_use_embedded_materials @c+72.
        let c = colors_at;
        want.string(c + 4, "")
            .string(c + 20, "")
            .string(c + 28, "")
            .string(c + 44, "");
        want.string(c + 52, "").string(c + 60, "");
        c + 73
    }

    #[test]
    fn marker_array_of_one_node_and_one_edge() {
        let nodes = [NodeMarker {
            id: 7,
            position: [1.0, 2.0, 0.0],
            rgba: [1.0, 0.0, 0.0, 1.0],
            label: None,
        }];
        let edges = [[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]];
        let got = markers("m", Stamp { sec: 5, nanosec: 6 }, &nodes, &edges);

        let mut want = Expected::new(529);
        want.u32(0, 2); // two markers
                        // The sphere. header: sec @4, nanosec @8, frame_id "m" @12 (to 18); ns "topomap/nodes" (13 + NUL) @20 (to
                        // 38); id @40, type @44, action @48; pose from 56 (52 padded to 8): position 56, 64, 72, orientation 80, 88,
                        // 96, w @104; scale @112, 120, 128; color @136..152; lifetime @152, 156; frame_locked @160; points count @164.
        want.u32(4, 5)
            .u32(8, 6)
            .string(12, "m")
            .string(20, NODES_NS)
            .u32(40, 7)
            .u32(44, 2)
            .u32(48, 0);
        want.f64(56, 1.0).f64(64, 2.0).f64(104, 1.0);
        want.f64(112, 0.3).f64(120, 0.3).f64(128, 0.3);
        want.f32(136, 1.0).f32(148, 1.0);
        let end = marker_tail(&mut want, 168);
        assert_eq!(end, 241);
        // The edges, from 244 (241 padded to 4). header: sec @244, nanosec @248, frame_id @252 (to 258); ns @260 (to
        // 278); id @280, type LINE_LIST @284, action @288; pose from 296: orientation w @344; scale x @352;
        // color @376..392; lifetime @392, 396; frame_locked @400; points count @404, the two points' six float64
        // from 408 (already aligned to 8): 0 0 0 1 0 0, to 456.
        want.u32(244, 5)
            .u32(248, 6)
            .string(252, "m")
            .string(260, EDGES_NS)
            .u32(280, 0)
            .u32(284, 5);
        want.f64(344, 1.0).f64(352, 0.05);
        want.f32(376, 0.6).f32(380, 0.6).f32(384, 0.6).f32(388, 1.0);
        want.u32(404, 2).f64(432, 1.0);
        let end = marker_tail(&mut want, 456);
        assert_eq!(end, 529);
        assert_eq!(got, want.0);
    }

    #[test]
    fn labels_follow_the_nodes_and_edges() {
        let nodes = [
            NodeMarker {
                id: 0,
                position: [0.0; 3],
                rgba: [0.0; 4],
                label: Some("kitchen"),
            },
            NodeMarker {
                id: 1,
                position: [1.0, 0.0, 0.0],
                rgba: [0.0; 4],
                label: None,
            },
        ];
        let with_labels = markers("map", Stamp::default(), &nodes, &[]);
        let without = markers(
            "map",
            Stamp::default(),
            &[
                NodeMarker {
                    label: None,
                    ..nodes[0].clone()
                },
                nodes[1].clone(),
            ],
            &[],
        );
        // Two spheres, the line list and one label.
        assert_eq!(&with_labels[4..8], &4u32.to_le_bytes());
        assert_eq!(&without[4..8], &3u32.to_le_bytes());
        // The label marker is appended: both arrays agree up to the last marker the unlabelled one has.
        assert_eq!(&with_labels[8..without.len()], &without[8..]);
        let tail = &with_labels[without.len()..];
        let find = |needle: &[u8]| tail.windows(needle.len()).any(|w| w == needle);
        assert!(find(b"topomap/labels\0"));
        assert!(find(b"kitchen\0"));
    }
}
