//! `topomap live` on a ROS 2 network, held to an independent DDS implementation: Eclipse Cyclone DDS (its Python
//! binding, driven by ros2/tests/cyclone_peer.py) publishes CompressedImage JPEGs with Odometry and a latched
//! `/tf_static`; after SIGINT the node's map equals the map `topomap map` makes of a recording of the very messages
//! Cyclone sent, and a Cyclone subscriber has received markers (one node marker per map node) and the graph JSON
//! of `topomap export --format json`. Then the same faster than the network maps: frames are dropped and counted,
//! and the node keeps mapping. And with malformed messages among the good ones (an unknown encoding or format, a
//! truncated JPEG, a `step` smaller than a row, NaN and non-unit quaternions, a NaN position, stamps going
//! backwards): each is counted by its kind, and the map is that of the good messages alone.
//!
//! Runs in a network namespace of its own (tests/common/netns.rs); says `skipped` without Cyclone DDS or root.

mod common;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::{map_content, netns, tempdir, topomap};
use serde_json::Value;

/// How long any one process may run before the test gives up on it.
const TIMEOUT: Duration = Duration::from_secs(90);
const DOMAIN: &str = "7";

fn s(p: &Path) -> String {
    p.display().to_string()
}

fn peer_script() -> PathBuf {
    common::workspace().join("ros2/tests/cyclone_peer.py")
}

/// `frames` JPEGs of a scene that changes along the walk, named in order.
fn write_jpegs(dir: &Path, frames: usize) {
    std::fs::create_dir_all(dir).unwrap();
    for i in 0..frames {
        let img = image::RgbImage::from_fn(96, 72, |x, y| {
            let v = (x * 3 + y * 2 + i as u32 * 17) % 256;
            image::Rgb([
                v as u8,
                (255 - v) as u8,
                ((x * y + i as u32 * 29) % 256) as u8,
            ])
        });
        img.save(dir.join(format!("{i:04}.jpg"))).unwrap();
    }
}

/// The lines a child prints on standard output, as they come.
fn lines_of(child: &mut Child) -> mpsc::Receiver<String> {
    let out = child.stdout.take().expect("piped stdout");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                return;
            }
        }
    });
    rx
}

/// Waits for `child` to exit, for at most `within`; kills it and fails otherwise.
fn wait_exit(child: &mut Child, within: Duration, what: &str) -> std::process::ExitStatus {
    let deadline = Instant::now() + within;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("{what} did not exit within {within:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Stops the node as a user does, with SIGINT: it must exit 0 within seconds. Its standard error.
fn stop(node: &mut Child) -> String {
    let pid = libc::pid_t::try_from(node.id()).unwrap();
    // SAFETY: kill(2) with a valid signal number has no memory effects in this process.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGINT) }, 0);
    let status = wait_exit(node, Duration::from_secs(10), "topomap live after SIGINT");
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut node.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(
        status.success(),
        "topomap live exited with {status}: {stderr}"
    );
    stderr
}

/// An MCAP recording of `messages` (topic, type, CDR bytes), in the order they were sent, as `ros2 bag record`
/// would have written them.
fn write_recording(path: &Path, messages: &[(String, String, Vec<u8>)]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut bag =
        mcap::Writer::with_options(file, mcap::WriteOptions::new().profile("ros2")).unwrap();
    let mut channels: BTreeMap<String, u16> = BTreeMap::new();
    let none = BTreeMap::new();
    for (k, (topic, ros_type, data)) in messages.iter().enumerate() {
        let channel = match channels.get(topic) {
            Some(&c) => c,
            None => {
                let schema = bag.add_schema(ros_type, "ros2msg", b"").unwrap();
                let c = bag.add_channel(schema, topic, "cdr", &none).unwrap();
                channels.insert(topic.clone(), c);
                c
            }
        };
        let t = 1_000_000_000 + k as u64 * 1_000_000;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: k as u32,
            log_time: t,
            publish_time: t,
        };
        bag.write_to_known_channel(&header, data).unwrap();
    }
    bag.finish().unwrap();
}

/// A Cyclone DDS peer: `cyclone_peer.py` with `args`.
fn peer(python: &str, args: &[&str]) -> Child {
    Command::new(python)
        .arg(peer_script())
        .args(["--domain", DOMAIN, "--timeout", "80"])
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("start the Cyclone DDS peer")
}

/// The node: `topomap live` on the domain, mapping to `output`, with its standard error piped.
fn node(weights: &Path, output: &Path, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_topomap"))
        .args([
            "live",
            "--domain-id",
            DOMAIN,
            "--weights",
            &s(weights),
            "--output",
            &s(output),
        ])
        .args(["--discovery-timeout", "60", "--status-every", "1"])
        .args(extra)
        .stderr(Stdio::piped())
        .spawn()
        .expect("start topomap live")
}

/// Publishes `frames` JPEGs at `rate` per second and returns every message Cyclone sent, in order.
fn publish(
    python: &str,
    jpegs: &Path,
    frames: usize,
    rate: &str,
) -> (Child, Vec<(String, String, Vec<u8>)>) {
    let mut publisher = peer(
        python,
        &["publish", "--jpeg-dir", &s(jpegs), "--rate", rate],
    );
    let lines = lines_of(&mut publisher);
    let mut sent = Vec::new();
    let deadline = Instant::now() + TIMEOUT;
    // /tf_static, then an image and an odometry message per frame.
    while sent.len() < 1 + 2 * frames {
        let line = lines
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            .expect("the publisher sends every frame in time");
        let v: Value = serde_json::from_str(&line).unwrap();
        let hex = v["cdr"].as_str().unwrap();
        let bytes = (0..hex.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
            .collect();
        sent.push((
            v["topic"].as_str().unwrap().to_string(),
            v["type"].as_str().unwrap().to_string(),
            bytes,
        ));
    }
    (publisher, sent)
}

/// One message the peer sent: topic, type, CDR bytes, and the kind of malformation it was given, if any.
struct Sent {
    topic: String,
    ros_type: String,
    cdr: Vec<u8>,
    bad: Option<String>,
}

/// Publishes as `args` ask until the peer says it is done, and returns every message it sent, in order.
fn publish_until_done(python: &str, args: &[&str]) -> (Child, Vec<Sent>) {
    let mut publisher = peer(python, args);
    let lines = lines_of(&mut publisher);
    let mut sent = Vec::new();
    let deadline = Instant::now() + TIMEOUT;
    loop {
        let line = lines
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            .expect("the publisher sends every message in time");
        let v: Value = serde_json::from_str(&line).unwrap();
        if let Some(done) = v["done"].as_u64() {
            assert_eq!(done as usize, sent.len(), "a line for every message sent");
            return (publisher, sent);
        }
        let hex = v["cdr"].as_str().unwrap();
        sent.push(Sent {
            topic: v["topic"].as_str().unwrap().to_string(),
            ros_type: v["type"].as_str().unwrap().to_string(),
            cdr: (0..hex.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
                .collect(),
            bad: v["bad"].as_str().map(str::to_string),
        });
    }
}

/// The counts by kind in the malformed part of a status line ("3 malformed (1 encoding, 2 quaternion)").
fn malformed_counts(line: &str) -> BTreeMap<String, u64> {
    let Some(at) = line.find(" malformed (") else {
        return BTreeMap::new();
    };
    let rest = &line[at + " malformed (".len()..];
    rest[..rest.find(')').expect("a closing parenthesis")]
        .split(", ")
        .map(|part| {
            let (n, kind) = part.split_once(' ').expect("a count and a kind");
            (kind.to_string(), n.parse().unwrap())
        })
        .collect()
}

fn random_weights(dir: &Path) -> PathBuf {
    let path = dir.join("weights.safetensors");
    topomap(["weights", "random", "--seed", "1", "-o", &s(&path)]).ok();
    path
}

#[test]
fn the_node_maps_what_cyclone_publishes_as_map_maps_a_recording_of_it() {
    const TEST: &str = "the_node_maps_what_cyclone_publishes_as_map_maps_a_recording_of_it";
    let Some(python) = netns::in_namespace(TEST) else {
        return;
    };
    const FRAMES: usize = 40;
    let dir = tempdir();
    let jpegs = dir.path().join("jpegs");
    write_jpegs(&jpegs, FRAMES);
    let weights = random_weights(dir.path());
    let live_map = dir.path().join("live.map");

    let mut subscriber = peer(
        python.as_str(),
        &[
            "subscribe",
            "--topics",
            "/topomap/markers,/topomap/graph",
            "--follow",
        ],
    );
    let received = lines_of(&mut subscriber);
    let mut live = node(&weights, &live_map, &["--max-pose-wait", "5"]);
    // Well below what the network maps in a second, so that no frame is dropped.
    let (mut publisher, sent) = publish(&python, &jpegs, FRAMES, "4");
    // The last frames are mapped and published, then the node is stopped as a user stops it.
    std::thread::sleep(Duration::from_secs(4));
    let stderr = stop(&mut live);
    drop(publisher.stdin.take());
    wait_exit(&mut publisher, Duration::from_secs(10), "the publisher");
    drop(subscriber.stdin.take());
    wait_exit(&mut subscriber, Duration::from_secs(10), "the subscriber");

    // The map `topomap map` makes of a recording of the same messages.
    let recording = dir.path().join("sent.mcap");
    write_recording(&recording, &sent);
    let recorded_map = dir.path().join("recorded.map");
    topomap([
        "map",
        "-i",
        &s(&recording),
        "-o",
        &s(&recorded_map),
        "--weights",
        &s(&weights),
    ])
    .ok();
    assert!(
        map_content(&live_map) == map_content(&recorded_map),
        "the node's map differs from the recording's: {stderr}"
    );

    // What Cyclone received: markers with one sphere per node, and the graph JSON of the final map.
    let (map, _) = topomap_io::mapfile::load_with(&live_map).unwrap();
    let mut last_markers = None;
    let mut last_graph = None;
    for line in received.try_iter() {
        let v: Value = serde_json::from_str(&line).unwrap();
        match v["topic"].as_str() {
            Some("/topomap/markers") => last_markers = Some(v["message"].clone()),
            Some("/topomap/graph") => {
                last_graph = Some(v["message"]["data"].as_str().unwrap().to_string())
            }
            _ => {}
        }
    }
    let markers = last_markers.expect("Cyclone received markers");
    let nodes = markers["markers"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["ns"] == "topomap/nodes")
        .count();
    assert_eq!(nodes, map.len(), "one node marker per map node");
    let exported = topomap(["export", "--map", &s(&live_map), "--format", "json"]).ok();
    let graph = last_graph.expect("Cyclone received the graph");
    let (graph, exported): (Value, Value) = (
        serde_json::from_str(&graph).unwrap(),
        serde_json::from_str(&exported).unwrap(),
    );
    let shape = |g: &Value| (g["nodes"].as_array().map(Vec::len), g["edges"].clone());
    assert!(
        graph == exported,
        "the graph published, nodes and edges {:?}, is not the export of the final map, {:?}",
        shape(&graph),
        shape(&exported)
    );
}

#[test]
fn faster_than_the_network_maps_frames_are_dropped_and_counted() {
    const TEST: &str = "faster_than_the_network_maps_frames_are_dropped_and_counted";
    let Some(python) = netns::in_namespace(TEST) else {
        return;
    };
    const FRAMES: usize = 150;
    let dir = tempdir();
    let jpegs = dir.path().join("jpegs");
    write_jpegs(&jpegs, FRAMES);
    let weights = random_weights(dir.path());
    let live_map = dir.path().join("live.map");
    let mut live = node(&weights, &live_map, &[]);
    let (mut publisher, _) = publish(&python, &jpegs, FRAMES, "200");
    std::thread::sleep(Duration::from_secs(2));
    let stderr = stop(&mut live);
    drop(publisher.stdin.take());
    wait_exit(&mut publisher, Duration::from_secs(10), "the publisher");
    let (map, _) = topomap_io::mapfile::load_with(&live_map).unwrap();
    assert!(!map.is_empty(), "the node kept mapping: {stderr}");
    // The last status line: "frames N received, M mapped, K dropped (...)".
    let last = stderr
        .lines()
        .rev()
        .find(|l| l.contains("frames ") && l.contains(" received"))
        .unwrap_or_else(|| panic!("a status line in {stderr}"));
    let count = |what: &str| -> u64 {
        let at = last
            .find(what)
            .unwrap_or_else(|| panic!("no {what:?} in {last:?}"));
        last[..at].rsplit(' ').next().unwrap().parse().unwrap()
    };
    assert!(
        count(" dropped") > 0,
        "frames are dropped and counted: {last}"
    );
    assert!(count(" mapped") > 0, "frames are mapped: {last}");
}

#[test]
fn malformed_messages_among_good_ones_are_counted_by_kind_and_the_good_frames_mapped() {
    const TEST: &str =
        "malformed_messages_among_good_ones_are_counted_by_kind_and_the_good_frames_mapped";
    let Some(python) = netns::in_namespace(TEST) else {
        return;
    };
    const FRAMES: usize = 8;
    let dir = tempdir();
    let jpegs = dir.path().join("jpegs");
    write_jpegs(&jpegs, FRAMES);
    let weights = random_weights(dir.path());
    let frames = FRAMES.to_string();
    // CompressedImage frames with an unknown format, a truncated JPEG, and images and odometry going backwards,
    // NaN and non-unit quaternions, a NaN position; then rgb8 Image frames with an unknown encoding and a `step`
    // smaller than a row. Each malformed message has a time slot of its own, at a slot a second (a frame maps in
    // well under that, even on a loaded machine): no frame is dropped for another.
    // (the peer's --image-kind, the node's image topic, the malformed kinds and their counts)
    type Case<'a> = (&'a str, &'a str, &'a [(&'a str, u64)]);
    let cases: [Case; 2] = [
        (
            "compressed",
            "/camera/image_raw/compressed",
            &[
                ("encoding", 1),
                ("image-data", 1),
                ("position", 1),
                ("quaternion", 2),
                ("stamp-backwards", 2),
            ],
        ),
        (
            "raw",
            "/camera/image_raw",
            &[("encoding", 1), ("layout", 1)],
        ),
    ];
    for (kind, image_topic, expected) in cases {
        let live_map = dir.path().join(format!("{kind}.map"));
        let topics = ["--image-topic", image_topic, "--pose-topic", "/odom"];
        let mut args = vec!["--max-pose-wait", "5"];
        args.extend(topics);
        let mut live = node(&weights, &live_map, &args);
        let jpeg_dir = s(&jpegs);
        let (mut publisher, sent) = publish_until_done(
            &python,
            &[
                "publish",
                "--jpeg-dir",
                &jpeg_dir,
                "--image-kind",
                kind,
                "--frames",
                &frames,
                "--malformed",
                "--rate",
                "1",
            ],
        );
        // The last frames are mapped, then the node is stopped: it must still answer, and exit 0.
        std::thread::sleep(Duration::from_secs(2));
        let stderr = stop(&mut live);
        drop(publisher.stdin.take());
        wait_exit(&mut publisher, Duration::from_secs(10), "the publisher");

        let mut sent_kinds: BTreeMap<String, u64> = BTreeMap::new();
        for m in &sent {
            if let Some(bad) = &m.bad {
                *sent_kinds.entry(bad.clone()).or_default() += 1;
            }
        }
        let expected: BTreeMap<String, u64> =
            expected.iter().map(|(k, n)| (k.to_string(), *n)).collect();
        assert_eq!(sent_kinds, expected, "{kind}: what the peer sent");
        let last = stderr
            .lines()
            .rev()
            .find(|l| l.contains("frames ") && l.contains(" received"))
            .unwrap_or_else(|| panic!("a status line in {stderr}"));
        assert_eq!(
            malformed_counts(last),
            expected,
            "{kind}: every malformed message counted by its kind: {stderr}"
        );
        assert!(
            last.contains(&format!("{FRAMES} mapped, 0 dropped")),
            "{kind}: every good frame mapped: {last}"
        );

        // The map is the one `topomap map` makes of a recording of the good messages alone.
        let good: Vec<(String, String, Vec<u8>)> = sent
            .into_iter()
            .filter(|m| m.bad.is_none())
            .map(|m| (m.topic, m.ros_type, m.cdr))
            .collect();
        let recording = dir.path().join(format!("{kind}-good.mcap"));
        write_recording(&recording, &good);
        let recorded_map = dir.path().join(format!("{kind}-recorded.map"));
        let mut map_args = vec![
            "map".to_string(),
            "-i".into(),
            s(&recording),
            "-o".into(),
            s(&recorded_map),
            "--weights".into(),
            s(&weights),
        ];
        map_args.extend(topics.iter().map(|t| t.to_string()));
        topomap(&map_args).ok();
        assert!(
            map_content(&live_map) == map_content(&recorded_map),
            "{kind}: the node's map differs from the good messages' recording: {stderr}"
        );
    }
}
