//! topomap-ros2 held to Eclipse Cyclone DDS (its Python binding, driven by `cyclone_peer.py` beside this file):
//! Cyclone publishes ROS 2 messages and topomap-ros2 must receive each one byte for byte as Cyclone serialized
//! it; topomap-ros2 publishes and Cyclone must decode the same field values.
//!
//! Needs `TOPOMAP_CYCLONE_PYTHON`, a Python with `cyclonedds` (`.ci/run` makes one), and root, for a network
//! namespace of its own whose loopback carries multicast (this machine's `lo` does not): each test re-runs itself
//! under `unshare --net`. Without either it says `skipped` and passes. Every wait is bounded.

use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde_json::Value;
use topomap_ros2::{msgs, Participant, Qos, TopicInfo};

#[path = "../../tests/common/netns.rs"]
mod netns;

/// How long any one peer may run before the test kills it.
const PEER_TIMEOUT: Duration = Duration::from_secs(30);
const FRAMES: usize = 30;
/// How many of the frames also go out as raw rgb8 images.
const RAW_FRAMES: usize = 5;

/// Prints RustDDS's warnings and errors, so that a failed exchange shows what the DDS layer saw.
struct StderrLog;

impl log::Log for StderrLog {
    fn enabled(&self, m: &log::Metadata) -> bool {
        m.level() <= log::Level::Warn
    }
    fn log(&self, r: &log::Record) {
        if self.enabled(r.metadata()) {
            eprintln!("{} {}: {}", r.level(), r.target(), r.args());
        }
    }
    fn flush(&self) {}
}

/// The Python with cyclonedds inside the test's own network namespace (see [`netns::in_namespace`]), with
/// RustDDS's warnings printed; `None` in the outer run.
fn in_namespace(test: &str) -> Option<String> {
    let python = netns::in_namespace(test)?;
    if log::set_logger(&StderrLog).is_ok() {
        log::set_max_level(log::LevelFilter::Warn);
    }
    Some(python)
}

/// A running Cyclone DDS peer; its output is read as it comes, so that a full pipe never blocks it.
struct Peer {
    child: Child,
    stdout: JoinHandle<String>,
    stderr: JoinHandle<String>,
}

fn read_all(mut from: impl Read + Send + 'static) -> JoinHandle<String> {
    std::thread::spawn(move || {
        let mut text = String::new();
        from.read_to_string(&mut text).unwrap();
        text
    })
}

fn peer(python: &str, args: &[&str]) -> Peer {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/cyclone_peer.py");
    let mut child = Command::new(python)
        .arg(script)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting the Cyclone DDS peer");
    let stdout = read_all(child.stdout.take().unwrap());
    let stderr = read_all(child.stderr.take().unwrap());
    Peer {
        child,
        stdout,
        stderr,
    }
}

/// Waits for the peer (killing it after [`PEER_TIMEOUT`]) and returns its JSON lines; panics if it failed.
fn finish(mut peer: Peer) -> Vec<Value> {
    drop(peer.child.stdin.take());
    let deadline = Instant::now() + PEER_TIMEOUT;
    while peer.child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            peer.child.kill().unwrap();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = peer.child.wait().unwrap();
    let (out, err) = (peer.stdout.join().unwrap(), peer.stderr.join().unwrap());
    assert!(
        status.success(),
        "the Cyclone DDS peer failed ({status}): {err}"
    );
    out.lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// `FRAMES` small JPEGs, different from each other, in a new folder.
fn jpegs() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for i in 0..FRAMES {
        // Texture that JPEG compresses poorly, so that a frame needs many DDS fragments.
        let img = image::RgbImage::from_fn(320, 240, |x, y| {
            let h = (x.wrapping_mul(2_654_435_761) ^ y.wrapping_mul(40_503) ^ (i as u32 * 97)) >> 7;
            image::Rgb([(h & 0xff) as u8, ((h >> 8) & 0xff) as u8, (x + y) as u8])
        });
        img.save(dir.path().join(format!("{i:03}.jpg"))).unwrap();
    }
    dir
}

/// A message as Cyclone DDS puts it on the wire: its serialization padded with zeros to a multiple of 4 bytes
/// (XTypes' rule; the two low bits of the encapsulation options say how many, and RustDDS does not pass them on).
fn padded(mut cdr: Vec<u8>) -> Vec<u8> {
    cdr.resize(cdr.len().div_ceil(4) * 4, 0);
    cdr
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

#[test]
fn cyclone_publishes_and_every_message_arrives_byte_for_byte() {
    let Some(python) = in_namespace("cyclone_publishes_and_every_message_arrives_byte_for_byte")
    else {
        return;
    };
    let started = Instant::now();
    let participant = Participant::new(0, "topomap_test").unwrap();
    let mut images = participant
        .subscribe(
            "/camera/image_raw/compressed",
            "sensor_msgs/msg/CompressedImage",
            Qos::SensorData,
        )
        .unwrap();
    let mut odom = participant
        .subscribe("odom", "nav_msgs/msg/Odometry", Qos::Reliable)
        .unwrap();
    let mut raw = participant
        .subscribe(
            "/camera/image_raw",
            "sensor_msgs/msg/Image",
            Qos::SensorData,
        )
        .unwrap();
    // A reliable reader does not match a best-effort writer (DDS's rule, which Cyclone and RustDDS share): it
    // gets nothing, while the sensor-data reader of the same topic gets every frame.
    let mut too_strict = participant
        .subscribe(
            "/camera/image_raw/compressed",
            "sensor_msgs/msg/CompressedImage",
            Qos::Reliable,
        )
        .unwrap();
    let dir = jpegs();
    let child = peer(
        &python,
        &[
            "publish",
            "--jpeg-dir",
            dir.path().to_str().unwrap(),
            "--rate",
            "20",
            "--raw",
            &RAW_FRAMES.to_string(),
            "--timeout",
            "20",
        ],
    );

    let (mut got_images, mut got_odom, mut got_raw) = (Vec::new(), Vec::new(), Vec::new());
    let deadline = Instant::now() + Duration::from_secs(25);
    while (got_images.len() < FRAMES || got_odom.len() < FRAMES || got_raw.len() < RAW_FRAMES)
        && Instant::now() < deadline
    {
        if let Some(m) = raw.recv_timeout(Duration::from_millis(10)) {
            got_raw.push(m.unwrap());
        }
        if let Some(m) = images.recv_timeout(Duration::from_millis(10)) {
            got_images.push(m.unwrap());
        }
        if let Some(m) = odom.recv_timeout(Duration::from_millis(10)) {
            got_odom.push(m.unwrap());
        }
    }
    // /tf_static was published before anyone subscribed: a transient-local reader still gets it.
    let mut tf_static = participant
        .subscribe("/tf_static", "tf2_msgs/msg/TFMessage", Qos::Latched)
        .unwrap();
    let latched = tf_static
        .recv_timeout(Duration::from_secs(10))
        .expect("the latched /tf_static message")
        .unwrap();
    let topics = participant.topics();
    let sent = finish(child);

    let of = |topic: &str| -> Vec<Vec<u8>> {
        sent.iter()
            .filter(|r| r["topic"] == topic)
            .map(|r| padded(hex(r["cdr"].as_str().unwrap())))
            .collect()
    };
    let (sent_images, sent_odom, sent_tf) = (
        of("/camera/image_raw/compressed"),
        of("/odom"),
        of("/tf_static"),
    );
    let sent_raw = of("/camera/image_raw");
    assert_eq!(sent_images.len(), FRAMES);
    assert_eq!(got_images.len(), FRAMES, "images received (best effort)");
    assert_eq!(got_odom.len(), FRAMES, "odometry received (reliable)");
    for (i, (got, want)) in got_images.iter().zip(&sent_images).enumerate() {
        assert_eq!(got.topic, "/camera/image_raw/compressed");
        assert_eq!(got.ros_type, "sensor_msgs/msg/CompressedImage");
        assert_eq!(&got.data, want, "image {i}");
        assert!(
            got.data.len() > 20_000,
            "image {i} is {} bytes: it should need several DDS fragments",
            got.data.len()
        );
    }
    assert_eq!(
        got_raw.len(),
        RAW_FRAMES,
        "raw images received (best effort)"
    );
    for (i, (got, want)) in got_raw.iter().zip(&sent_raw).enumerate() {
        assert_eq!(got.data.len(), want.len(), "raw image {i}");
        assert!(got.data == *want, "raw image {i} differs");
    }
    let now_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    let first_ns = got_images[0].received_ns;
    assert!(
        now_ns - first_ns < 60_000_000_000,
        "receive times are this machine's clock: {first_ns} vs {now_ns}"
    );
    assert!(got_images
        .windows(2)
        .all(|w| w[0].received_ns <= w[1].received_ns));
    for (i, (got, want)) in got_odom.iter().zip(&sent_odom).enumerate() {
        assert_eq!(&got.data, want, "odometry {i}");
    }
    assert_eq!(latched.data, sent_tf[0]);
    assert!(
        too_strict.recv_timeout(Duration::ZERO).is_none(),
        "a reliable reader matched a best-effort writer"
    );
    for (topic, ros_type) in [
        (
            "/camera/image_raw/compressed",
            "sensor_msgs/msg/CompressedImage",
        ),
        ("/odom", "nav_msgs/msg/Odometry"),
        ("/tf_static", "tf2_msgs/msg/TFMessage"),
        ("/camera/image_raw", "sensor_msgs/msg/Image"),
    ] {
        let info = TopicInfo {
            topic: topic.to_string(),
            ros_type: ros_type.to_string(),
        };
        assert!(
            topics.contains(&info),
            "{info:?} not discovered in {topics:?}"
        );
    }
    println!(
        "{FRAMES} images of {}..{} bytes, {RAW_FRAMES} raw images of {} bytes, {FRAMES} odometry and /tf_static received in {:.2} s",
        got_images.iter().map(|m| m.data.len()).min().unwrap(),
        got_images.iter().map(|m| m.data.len()).max().unwrap(),
        got_raw[0].data.len(),
        started.elapsed().as_secs_f64()
    );
}

#[test]
fn topomap_publishes_and_cyclone_decodes_the_same_fields() {
    let Some(python) = in_namespace("topomap_publishes_and_cyclone_decodes_the_same_fields") else {
        return;
    };
    let participant = Participant::new(0, "topomap_test").unwrap();
    let markers = participant
        .publisher(
            "/topomap/markers",
            "visualization_msgs/msg/MarkerArray",
            Qos::Reliable,
        )
        .unwrap();
    let pose = participant
        .publisher(
            "/topomap/pose",
            "geometry_msgs/msg/PoseStamped",
            Qos::Reliable,
        )
        .unwrap();
    let graph = participant
        .publisher("/topomap/graph", "std_msgs/msg/String", Qos::Latched)
        .unwrap();
    let stamp = msgs::Stamp {
        sec: 1_700_000_000,
        nanosec: 250_000_000,
    };
    // The graph is published before Cyclone subscribes: latched, it still arrives.
    let graph_json = r#"{"nodes":[{"id":0},{"id":1}],"links":[{"source":0,"target":1}]}"#;
    graph.publish(&msgs::string(graph_json)).unwrap();

    let child = peer(&python, &["subscribe", "--timeout", "20"]);
    let deadline = Instant::now() + Duration::from_secs(20);
    while (markers.subscriptions() == 0 || pose.subscriptions() == 0) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        markers.subscriptions() > 0 && pose.subscriptions() > 0,
        "Cyclone's readers never matched"
    );
    std::thread::sleep(Duration::from_millis(300));
    let nodes = [
        msgs::NodeMarker {
            id: 0,
            position: [0.0, 0.0, 0.0],
            rgba: [1.0, 0.0, 0.0, 1.0],
            label: Some("corridor"),
        },
        msgs::NodeMarker {
            id: 1,
            position: [0.9, 0.5, 0.0],
            rgba: [0.0, 0.5, 1.0, 0.75],
            label: None,
        },
    ];
    markers
        .publish(&msgs::markers(
            "map",
            stamp,
            &nodes,
            &[[[0.0, 0.0, 0.0], [0.9, 0.5, 0.0]]],
        ))
        .unwrap();
    pose.publish(&msgs::pose_stamped(
        "map",
        stamp,
        [0.9, 0.5, 0.0],
        [0.0, 0.0, 0.6, 0.8],
    ))
    .unwrap();
    let received = finish(child);

    let on = |topic: &str| -> &Value {
        &received
            .iter()
            .find(|r| r["topic"] == topic)
            .unwrap_or_else(|| panic!("nothing on {topic}: {received:?}"))["message"]
    };
    assert_eq!(on("/topomap/graph")["data"], graph_json);
    // ROS 2 tools would list the node: its participant announces it on ros_discovery_info.
    let nodes_info = &on("ros_discovery_info")["node_entities_info_seq"];
    assert!(
        nodes_info
            .as_array()
            .unwrap()
            .iter()
            .any(|n| n["node_namespace"] == "/" && n["node_name"] == "topomap_test"),
        "{nodes_info}"
    );

    let p = on("/topomap/pose");
    assert_eq!(p["header"]["stamp"]["sec"], 1_700_000_000);
    assert_eq!(p["header"]["stamp"]["nanosec"], 250_000_000);
    assert_eq!(p["header"]["frame_id"], "map");
    assert_eq!(
        p["pose"]["position"],
        serde_json::json!({"x": 0.9, "y": 0.5, "z": 0.0})
    );
    assert_eq!(
        p["pose"]["orientation"],
        serde_json::json!({"x": 0.0, "y": 0.0, "z": 0.6, "w": 0.8})
    );

    let m = on("/topomap/markers")["markers"].as_array().unwrap();
    assert_eq!(m.len(), 4, "two spheres, the edges, one label");
    for (marker, node) in m[..2].iter().zip(&nodes) {
        assert_eq!(marker["ns"], msgs::NODES_NS);
        assert_eq!(marker["id"], node.id);
        assert_eq!(marker["type"], 2); // SPHERE
        assert_eq!(marker["action"], 0);
        assert_eq!(marker["header"]["frame_id"], "map");
        assert_eq!(marker["header"]["stamp"]["sec"], 1_700_000_000);
        let pos = &marker["pose"]["position"];
        assert_eq!(
            [pos["x"].as_f64(), pos["y"].as_f64(), pos["z"].as_f64()],
            node.position.map(Some)
        );
        assert_eq!(marker["pose"]["orientation"]["w"], 1.0);
        let c = &marker["color"];
        let rgba = ["r", "g", "b", "a"].map(|k| c[k].as_f64().unwrap() as f32);
        assert_eq!(rgba, node.rgba);
        assert_eq!(marker["scale"]["x"], 0.3);
        assert_eq!(marker["points"].as_array().unwrap().len(), 0);
        assert_eq!(marker["texture_resource"], "");
        assert_eq!(marker["mesh_use_embedded_materials"], false);
    }
    let edges = &m[2];
    assert_eq!(edges["ns"], msgs::EDGES_NS);
    assert_eq!(edges["type"], 5); // LINE_LIST
    assert_eq!(
        edges["points"],
        serde_json::json!([{"x": 0.0, "y": 0.0, "z": 0.0}, {"x": 0.9, "y": 0.5, "z": 0.0}])
    );
    let label = &m[3];
    assert_eq!(label["ns"], msgs::LABELS_NS);
    assert_eq!(label["type"], 9); // TEXT_VIEW_FACING
    assert_eq!(label["id"], 0);
    assert_eq!(label["text"], "corridor");
    assert_eq!(label["pose"]["position"]["z"], 0.35);
}
