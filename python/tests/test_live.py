"""`topomap.Live`, the online pipeline of `topomap live`: a recording's messages fed with queue="all" give the
file `topomap live --play --rate 0` and `topomap map` write, byte for byte; pushed faster than it maps with
queue="newest" it drops frames and counts them; malformed messages are counted by kind; bad arguments raise
ValueError with the command line's message. Random GoogLeNet weights and small images keep it quick."""

import json
import struct
import threading

import numpy as np
import pytest
import topomap
from conftest import REPO, cli_error, png_bytes

FIXTURES = REPO / "robot" / "tests" / "fixtures"

IMAGE = "/camera/image_raw/compressed"
POSE = "/pose"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
RAW = "sensor_msgs/msg/Image"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"


@pytest.fixture(scope="module")
def weights(topomap_bin, tmp_path_factory):
    """`topomap weights random --seed 3`, the weights both the module and the binary load."""
    path = tmp_path_factory.mktemp("weights") / "random.safetensors"
    topomap_bin("weights", "random", "--seed", "3", "-o", path)
    return path


@pytest.fixture(scope="module")
def extractor(weights):
    return topomap.Extractor(weights, threads=2)


class Cdr:
    """A little-endian CDR message (XCDR1 as ROS 2 writes it): the encapsulation header, then each primitive
    aligned to its size from the end of the header."""

    def __init__(self):
        self.data = bytearray(b"\x00\x01\x00\x00")

    def _put(self, fmt, value):
        size = struct.calcsize(fmt)
        self.data += b"\x00" * (-(len(self.data) - 4) % size)
        self.data += struct.pack("<" + fmt, value)

    def u8(self, v):
        self._put("B", v)

    def u32(self, v):
        self._put("I", v)

    def f64(self, v):
        self._put("d", v)

    def string(self, s):
        raw = s.encode() + b"\x00"
        self.u32(len(raw))
        self.data += raw

    def octets(self, raw):
        self.u32(len(raw))
        self.data += raw

    def header(self, stamp_ns, frame_id):
        self._put("i", stamp_ns // 1_000_000_000)
        self.u32(stamp_ns % 1_000_000_000)
        self.string(frame_id)


def compressed_image(stamp_ns, data, fmt="png"):
    w = Cdr()
    w.header(stamp_ns, "camera")
    w.string(fmt)
    w.octets(data)
    return bytes(w.data)


def raw_image(stamp_ns, height, width, step, data, encoding="rgb8"):
    w = Cdr()
    w.header(stamp_ns, "camera")
    w.u32(height)
    w.u32(width)
    w.string(encoding)
    w.u8(0)
    w.u32(step)
    w.octets(data)
    return bytes(w.data)


def pose_stamped(stamp_ns, position, orientation=(0.0, 0.0, 0.0, 1.0)):
    w = Cdr()
    w.header(stamp_ns, "odom")
    for v in (*position, *orientation):
        w.f64(v)
    return bytes(w.data)


def frame_png(k):
    """A 64 × 48 frame that changes along the walk."""
    y, x = np.mgrid[0:48, 0:64]
    rgb = np.stack([(x * 4 + k * 37) % 256, (y * 5 + k * 11) % 256, (x * y + k * 53) % 256], axis=2)
    return png_bytes(rgb.astype(np.uint8))


def walk(frames, period_ns=100_000_000):
    """`frames` images at 10 Hz, each after the pose of its own stamp, at (k, k / 2): (topic, type, CDR,
    receive time) in the order they arrive. An image is placed once the next pose has come."""
    messages = []
    for k in range(frames):
        t = 1_000_000_000 + k * period_ns
        messages.append((POSE, POSE_STAMPED, pose_stamped(t, (float(k), 0.5 * k, 0.0)), t))
        messages.append((IMAGE, COMPRESSED, compressed_image(t, frame_png(k)), t + 1_000_000))
    return messages


def live_on_walk(extractor, **kwargs):
    return topomap.Live(extractor, image_topic=IMAGE, pose_topic=POSE, **kwargs)


RECORDINGS = [
    (FIXTURES / "lz4.mcap", {}),
    (FIXTURES / "ros1.bag", {"image_topic": "/camera/rgb", "pose_topic": "/odom"}),
    (FIXTURES / "ros2_db3", {"image_topic": "/camera/jpeg", "pose_topic": "/tf"}),
]


@pytest.mark.parametrize("recording,topics", RECORDINGS, ids=lambda r: getattr(r, "name", ""))
def test_a_recording_fed_in_order_is_the_map_file_of_live_play_and_map(
    topomap_bin, weights, extractor, tmp_path, recording, topics
):
    flags = [x for k, v in topics.items() for x in (f"--{k.replace('_', '-')}", v)]
    common = ["--weights", weights, "--threads", "2", *flags]
    topomap_bin("map", "-i", recording, "-o", tmp_path / "map.map", *common)
    topomap_bin("live", "--play", recording, "--rate", "0", "-o", tmp_path / "live.map", *common)

    with topomap.Live(
        extractor, tmp_path / "py.map", recording=recording, queue="all", max_pose_wait=None, **topics
    ) as live:
        fed = 0
        for message in topomap.recording_messages(recording, live.topics):
            live.push(*message)
            fed += 1
        assert fed > 0
    status = live.status()
    assert status["dropped"]["superseded"] == 0
    assert status["mapped"] > 0 and status["mapped"] == live.map.steps
    expected = (tmp_path / "map.map").read_bytes()
    assert (tmp_path / "live.map").read_bytes() == expected
    assert (tmp_path / "py.map").read_bytes() == expected


def test_the_map_graph_and_status_of_a_stream(topomap_bin, extractor, tmp_path):
    frames = 12
    with live_on_walk(extractor, output=tmp_path / "walk.map", queue="all", lambda_=0.6) as live:
        # A reader on another thread while the frames are fed: it never waits for the whole stream.
        seen = []
        reader = threading.Thread(target=lambda: seen.extend(live.status()["mapped"] for _ in range(20)))
        reader.start()
        for message in walk(frames):
            live.push(*message)
        reader.join()
        assert seen == sorted(seen)
    status = live.status()
    assert (status["received"], status["poses"], status["mapped"], status["waiting"]) == (frames, frames, frames, 0)
    assert sum(status["dropped"].values()) == 0 and sum(status["malformed"].values()) == 0
    # Frames extracted while their pose was still to come: as many as the worker's thread came to first.
    assert 0 <= status["ahead"] <= frames
    assert 0 < status["latency_p50"] <= status["latency_p95"]
    assert status["nodes"] == len(live.map) > 1
    assert status["node"] == live.map.last_visited
    assert status["line"].startswith(f"frames {frames} received, {frames} mapped, 0 dropped")
    assert set(status["dropped"]) == {"superseded", "pose-wait", "before-first-pose", "after-last-pose", "pose-gap", "stale"}

    saved = topomap.Map.load(tmp_path / "walk.map")
    m = live.map
    for name in ("positions", "c", "delta", "edges"):
        assert np.array_equal(getattr(saved, name), getattr(m, name)), name
    assert saved.params["lambda"] == 0.6
    assert np.array_equal(m.positions[:3], [[0.0, 0.0], [1.0, 0.5], [2.0, 1.0]])
    exported = topomap_bin("export", "--map", tmp_path / "walk.map", "--format", "json")
    assert json.loads(live.graph_json()) == json.loads(exported)
    # Saved elsewhere it is the same finished run's file.
    live.save(tmp_path / "again.map")
    assert (tmp_path / "again.map").read_bytes() == (tmp_path / "walk.map").read_bytes()


def test_frames_and_poses_pushed_as_values_are_the_messages_a_driver_sends(extractor, tmp_path):
    frames = 5
    with live_on_walk(extractor, output=tmp_path / "raw.map", queue="all") as live:
        for message in walk(frames):
            live.push(*message)
    with live_on_walk(extractor, output=tmp_path / "values.map", queue="all") as live:
        for k in range(frames):
            t = 1.0 + 0.1 * k
            live.push_pose((float(k), 0.5 * k, 0.0), t, received_ns=int(t * 1e9))
            live.push_image(frame_png(k), t, received_ns=int(t * 1e9) + 1_000_000)
    assert (tmp_path / "values.map").read_bytes() == (tmp_path / "raw.map").read_bytes()

    # Pixels go as an rgb8 Image: the same frame as its lossless PNG.
    y, x = np.mgrid[0:48, 0:64]
    rgb = np.stack([(x * 4) % 256, (y * 5) % 256, (x * y) % 256], axis=2).astype(np.uint8)
    maps = []
    for image in (png_bytes(rgb), rgb):
        live = live_on_walk(extractor, queue="all")
        live.push_pose((0.0, 0.0, 0.0), 1.0)
        live.push_image(image, 1.0)
        live.push_pose((1.0, 0.0, 0.0), 1.1)
        live.finish()
        assert live.status()["mapped"] == 1
        maps.append(live.map)
    assert np.array_equal(maps[0].c, maps[1].c)

    with pytest.raises(ValueError, match="neither a JPEG nor a PNG"):
        live.push_image(b"GIF89a", 1.0)
    with pytest.raises(ValueError, match="stamp must be a number of seconds"):
        live.push_pose((0.0, 0.0, 0.0), float("nan"))
    with pytest.raises(ValueError, match="stamp must be a number of seconds"):
        live.push_image(rgb, -1.0)
    with pytest.raises(ValueError, match="expected an H×W×3 uint8 array"):
        live.push_image(np.zeros((4, 4), np.uint8), 1.0)
    with pytest.raises(ValueError, match="push_pose needs a pose topic"):
        topomap.Live(extractor, image_topic=IMAGE, pose_topic="/tf").push_pose((0.0, 0.0, 0.0), 1.0)


def test_newest_drops_the_frames_it_cannot_map_and_counts_them(extractor):
    frames = 40
    live = live_on_walk(extractor, queue="newest")
    for message in walk(frames):
        live.push(*message)
    live.finish()
    status = live.status()
    dropped = status["dropped"]
    assert status["received"] == frames
    # Pushed in a few milliseconds, frames of about a tenth of a second each: most are replaced while one maps.
    assert dropped["superseded"] > frames // 2, status["line"]
    assert status["mapped"] >= 1
    assert status["mapped"] + sum(dropped.values()) == frames
    assert live.map.steps == status["mapped"]
    assert f"{dropped['superseded']} superseded" in status["line"]


def test_an_image_whose_pose_does_not_come_in_time_is_dropped(extractor):
    live = live_on_walk(extractor, queue="all", max_pose_wait=0.5)
    t = 1_000_000_000
    live.push(IMAGE, COMPRESSED, compressed_image(t, frame_png(0)), t)
    live.tick(t + 600_000_000)
    live.push(POSE, POSE_STAMPED, pose_stamped(t + 1, (0.0, 0.0, 0.0)), t + 700_000_000)
    live.finish()
    status = live.status()
    assert (status["dropped"]["pose-wait"], status["mapped"]) == (1, 0)


def test_malformed_messages_are_counted_by_kind_and_the_good_frames_mapped(extractor, tmp_path):
    good = walk(6)
    # Between the third frame (stamped 1.2 s) and the fourth (1.3 s).
    t = 1_250_000_000
    png = frame_png(9)
    bad = [
        (IMAGE, COMPRESSED, compressed_image(t, png, fmt="bmp"), t),  # encoding
        (IMAGE, COMPRESSED, compressed_image(t + 1, png[: len(png) // 2]), t + 1),  # image-data
        (IMAGE, RAW, raw_image(t + 2, 2, 4, 6, bytes(24)), t + 2),  # layout: step 6 < a row of 12 bytes
        (IMAGE, COMPRESSED, b"\x00\x01\x00\x00\x07", t + 3),  # unparsable
        (IMAGE, COMPRESSED, compressed_image(100, png), t + 4),  # stamp-backwards
        (POSE, POSE_STAMPED, pose_stamped(t + 5, (float("nan"), 0.0, 0.0)), t + 5),  # position
        (POSE, POSE_STAMPED, pose_stamped(t + 6, (1.0, 0.0, 0.0), (0.0, 0.0, 0.5, 0.5)), t + 6),  # quaternion
        (POSE, POSE_STAMPED, pose_stamped(t + 7, (1.0, 0.0, 0.0), (float("nan"),) * 4), t + 7),  # quaternion
        (POSE, POSE_STAMPED, pose_stamped(100, (1.0, 0.0, 0.0)), t + 8),  # stamp-backwards
        (POSE, "std_msgs/msg/String", b"\x00\x01\x00\x00\x01\x00\x00\x00\x00", t + 9),  # wrong-type
    ]
    # The bad messages among the good: after the third frame.
    messages = good[:6] + bad + good[6:]
    with live_on_walk(extractor, output=tmp_path / "bad.map", queue="all") as live:
        for message in messages:
            live.push(*message)
    status = live.status()
    assert status["malformed"] == {
        "unparsable": 1,
        "encoding": 1,
        "layout": 1,
        "image-data": 1,
        "quaternion": 2,
        "position": 1,
        "stamp-backwards": 2,
        "wrong-type": 1,
    }
    assert status["received"] == 6 + 5
    assert status["mapped"] == 6 == topomap.Map.load(tmp_path / "bad.map").steps
    warnings = live.warnings()
    assert len(warnings) == 8, warnings
    assert any("is not a unit quaternion" in w for w in warnings)
    assert "9 malformed" not in status["line"] and "10 malformed" in status["line"]


def test_bad_arguments_raise_value_error_with_the_command_lines_message(topomap_bin, extractor, weights, tmp_path):
    recording = FIXTURES / "lz4.mcap"
    for flag, value, keyword in [
        ("--max-pose-wait", "0", {"max_pose_wait": 0.0}),
        ("--max-pose-wait", "-1", {"max_pose_wait": -1.0}),
        ("--checkpoint-every", "inf", {"checkpoint_every": float("inf")}),
    ]:
        expected = cli_error(
            topomap_bin(
                "live", "--play", recording, "-o", tmp_path / "x.map", "--weights", weights, f"{flag}={value}",
                expect_failure=True,
            )
        )
        name = flag[2:].replace("-", "_")
        with pytest.raises(ValueError) as e:
            topomap.Live(extractor, tmp_path / "x.map", recording=recording, **keyword)
        assert str(e.value) == expected.replace(flag, name)
    # A parameter out of its range: the mapper's own message, as the command line prints it.
    expected = cli_error(
        topomap_bin(
            "live", "--play", recording, "-o", tmp_path / "x.map", "--weights", weights, "--lambda=-1",
            expect_failure=True,
        )
    )
    with pytest.raises(ValueError) as e:
        topomap.Live(extractor, tmp_path / "x.map", recording=recording, lambda_=-1.0)
    assert str(e.value) == expected

    with pytest.raises(ValueError, match='queue must be "newest" or "all", not "fifo"'):
        live_on_walk(extractor, queue="fifo")
    with pytest.raises(ValueError, match="dims must be 2 or 3, not 4"):
        live_on_walk(extractor, dims=4)
    with pytest.raises(ValueError, match="threads=0"):
        live_on_walk(extractor, threads=0)
    with pytest.raises(ValueError, match="image_topic is needed"):
        topomap.Live(extractor, pose_topic=POSE)
    with pytest.raises(ValueError, match="pose_topic is needed"):
        topomap.Live(extractor, image_topic=IMAGE)
    with pytest.raises(ValueError, match="checkpoint_every needs an output"):
        live_on_walk(extractor, checkpoint_every=5.0)
    (tmp_path / "not.map").write_text("not a map")
    with pytest.raises(ValueError):
        live_on_walk(extractor, output=tmp_path / "y.map", resume=tmp_path / "not.map")
    with pytest.raises(FileNotFoundError):
        topomap.Live(extractor, recording=tmp_path / "missing.mcap")

    live = live_on_walk(extractor)
    with pytest.raises(ValueError, match='wire must be "cdr" or "ros1", not "xml"'):
        live.push(IMAGE, COMPRESSED, b"", 0, "xml")
    with pytest.raises(ValueError, match="save needs a path"):
        live.save()
    with pytest.raises(ValueError, match="no frame was mapped"):
        live.save(tmp_path / "empty.map")
    live.stop()
    assert not (tmp_path / "empty.map").exists()
    with pytest.raises(ValueError, match="the stream has ended"):
        live.push(IMAGE, COMPRESSED, b"", 0)


def test_a_step_that_fails_is_raised_then_every_call_says_the_run_stopped(extractor, tmp_path):
    # The output's folder taken away under the run: its checkpoint cannot be written.
    folder = tmp_path / "gone"
    folder.mkdir()
    live = live_on_walk(extractor, output=folder / "run.map", queue="all", checkpoint_every=1e-3)
    folder.rmdir()
    with pytest.raises(ValueError, match="cannot write there"):
        for message in walk(3):
            live.push(*message)
        live.finish()
    with pytest.raises(ValueError, match="the run stopped after an error"):
        live.push(*walk(1)[0])


def test_a_stopped_run_writes_a_checkpoint_that_resume_continues(topomap_bin, weights, extractor, tmp_path):
    recording = FIXTURES / "lz4.mcap"
    topomap_bin("map", "-i", recording, "-o", tmp_path / "map.map", "--weights", weights)
    first = topomap.Live(extractor, tmp_path / "run.map", recording=recording, queue="all", max_pose_wait=None)
    messages = list(topomap.recording_messages(recording, first.topics))
    images = [k for k, m in enumerate(messages) if m[0] == first.topics[0]]
    assert len(images) >= 3
    # Stopped with the stream half fed: the frames mapped are kept in a checkpoint, the others left.
    for message in messages[: images[len(images) // 2] + 1]:
        first.push(*message)
    first.stop()
    checkpoint = topomap.Map.load(tmp_path / "run.map")
    assert 0 < checkpoint.steps < len(images)

    with topomap.Live(
        extractor, tmp_path / "run.map", recording=recording, resume=tmp_path / "run.map", queue="all",
        max_pose_wait=None,
    ) as second:
        for message in messages:
            second.push(*message)
    assert (tmp_path / "run.map").read_bytes() == (tmp_path / "map.map").read_bytes()
