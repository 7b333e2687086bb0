"""A ROS 2 peer on Eclipse Cyclone DDS (the `cyclonedds` Python binding), which topomap-ros2's tests hold the Rust
participant to: an independent DDS implementation, speaking ROS 2's DDS topic names (`rt/...`) and type names
(`pkg::msg::dds_::Type_`) with the messages declared here from their ROS 2 Humble/Jazzy `.msg` definitions.

    python cyclone_peer.py publish --domain 0 --jpeg-dir DIR --rate 20
        publishes /tf_static (latched), then every JPEG of DIR (sorted) as sensor_msgs/msg/CompressedImage on
        /camera/image_raw/compressed (best effort, as camera drivers do) with a nav_msgs/msg/Odometry on /odom
        (reliable) for each, at --rate per second, once both writers have a subscriber; then stays until its standard
        input closes; with --raw N, also N raw 320x240 rgb8 sensor_msgs/msg/Image on /camera/image_raw (best
        effort). Prints one JSON line per message sent: topic, type and the CDR bytes it serialized (hex).
        With --malformed, a malformed message now and then among the good ones, each on a time slot of its own
        (its line says which kind in "bad"): with --image-kind compressed (the default) an unknown format, a
        truncated JPEG, an image stamped before the one before it, and Odometry with a NaN position, NaN and
        non-unit quaternions and a stamp going backwards (each followed by a good one); with --image-kind raw,
        the frames are rgb8 sensor_msgs/msg/Image on /camera/image_raw, the malformed ones of an unknown
        encoding and of a `step` smaller than a row. Ends with the line {"done": N}, N messages sent.
    python cyclone_peer.py subscribe --domain 0 --timeout 20 [--topics T1,T2] [--follow]
        reads /topomap/markers, /topomap/pose (reliable), /topomap/graph (latched) and ROS 2's graph of nodes
        (ros_discovery_info), or only the --topics named, until it has one of each or the timeout passes, printing
        each message's fields as a JSON line; with --follow, every message until its standard input closes.

Every wait is bounded (--timeout, 20 s by default); the exit code is 0 unless something failed.
"""

import argparse
import dataclasses
import json
import os
import select
import sys
import time
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as t
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader, InvalidSample
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time_(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
class Duration_(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
class Header_(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time_ = field(default_factory=Time_)
    frame_id: str = ""


@dataclass
class String_(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str = ""


@dataclass
class ColorRGBA_(IdlStruct, typename="std_msgs::msg::dds_::ColorRGBA_"):
    r: t.float32 = 0.0
    g: t.float32 = 0.0
    b: t.float32 = 0.0
    a: t.float32 = 0.0


@dataclass
class Vector3_(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Point_(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Quaternion_(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@dataclass
class Pose_(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point_ = field(default_factory=Point_)
    orientation: Quaternion_ = field(default_factory=Quaternion_)


@dataclass
class PoseStamped_(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header_ = field(default_factory=Header_)
    pose: Pose_ = field(default_factory=Pose_)


@dataclass
class PoseWithCovariance_(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose_ = field(default_factory=Pose_)
    covariance: t.array[t.float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Twist_(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3_ = field(default_factory=Vector3_)
    angular: Vector3_ = field(default_factory=Vector3_)


@dataclass
class TwistWithCovariance_(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist_ = field(default_factory=Twist_)
    covariance: t.array[t.float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Odometry_(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header_ = field(default_factory=Header_)
    child_frame_id: str = ""
    pose: PoseWithCovariance_ = field(default_factory=PoseWithCovariance_)
    twist: TwistWithCovariance_ = field(default_factory=TwistWithCovariance_)


@dataclass
class Transform_(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3_ = field(default_factory=Vector3_)
    rotation: Quaternion_ = field(default_factory=Quaternion_)


@dataclass
class TransformStamped_(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header_ = field(default_factory=Header_)
    child_frame_id: str = ""
    transform: Transform_ = field(default_factory=Transform_)


@dataclass
class TFMessage_(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: t.sequence[TransformStamped_] = field(default_factory=list)


@dataclass
class CompressedImage_(IdlStruct, typename="sensor_msgs::msg::dds_::CompressedImage_"):
    header: Header_ = field(default_factory=Header_)
    format: str = ""
    data: t.sequence[t.uint8] = field(default_factory=list)


@dataclass
class Image_(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header_ = field(default_factory=Header_)
    height: t.uint32 = 0
    width: t.uint32 = 0
    encoding: str = ""
    is_bigendian: t.uint8 = 0
    step: t.uint32 = 0
    data: t.sequence[t.uint8] = field(default_factory=list)


@dataclass
class UVCoordinate_(IdlStruct, typename="visualization_msgs::msg::dds_::UVCoordinate_"):
    u: t.float32 = 0.0
    v: t.float32 = 0.0


@dataclass
class MeshFile_(IdlStruct, typename="visualization_msgs::msg::dds_::MeshFile_"):
    filename: str = ""
    data: t.sequence[t.uint8] = field(default_factory=list)


@dataclass
class Marker_(IdlStruct, typename="visualization_msgs::msg::dds_::Marker_"):
    header: Header_ = field(default_factory=Header_)
    ns: str = ""
    id: t.int32 = 0
    type: t.int32 = 0
    action: t.int32 = 0
    pose: Pose_ = field(default_factory=Pose_)
    scale: Vector3_ = field(default_factory=Vector3_)
    color: ColorRGBA_ = field(default_factory=ColorRGBA_)
    lifetime: Duration_ = field(default_factory=Duration_)
    frame_locked: bool = False
    points: t.sequence[Point_] = field(default_factory=list)
    colors: t.sequence[ColorRGBA_] = field(default_factory=list)
    texture_resource: str = ""
    texture: CompressedImage_ = field(default_factory=CompressedImage_)
    uv_coordinates: t.sequence[UVCoordinate_] = field(default_factory=list)
    text: str = ""
    mesh_resource: str = ""
    mesh_file: MeshFile_ = field(default_factory=MeshFile_)
    mesh_use_embedded_materials: bool = False


@dataclass
class MarkerArray_(IdlStruct, typename="visualization_msgs::msg::dds_::MarkerArray_"):
    markers: t.sequence[Marker_] = field(default_factory=list)


# ROS 2's graph (rmw_dds_common, Iron and later: a Gid is 16 bytes; Humble's were 24), which `ros2 node list` reads.
@dataclass
class Gid_(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
    data: t.array[t.uint8, 16] = field(default_factory=lambda: [0] * 16)


@dataclass
class NodeEntitiesInfo_(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    node_namespace: str = ""
    node_name: str = ""
    reader_gid_seq: t.sequence[Gid_] = field(default_factory=list)
    writer_gid_seq: t.sequence[Gid_] = field(default_factory=list)


@dataclass
class ParticipantEntitiesInfo_(IdlStruct, typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"):
    gid: Gid_ = field(default_factory=Gid_)
    node_entities_info_seq: t.sequence[NodeEntitiesInfo_] = field(default_factory=list)


# ROS 2's QoS presets (rmw's qos_profiles.h): sensor data, default, and tf2's static-transform profile.
SENSOR_DATA = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5), Policy.Durability.Volatile)
RELIABLE = Qos(
    Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.History.KeepLast(10), Policy.Durability.Volatile
)
LATCHED = Qos(
    Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.History.KeepLast(1), Policy.Durability.TransientLocal
)


def emit(record):
    # Arrays of octets decode as bytes: written as lists of numbers.
    print(json.dumps(record, default=list), flush=True)


def wait_until(condition, timeout, what):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            sys.exit(f"cyclone_peer: timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


def raw_frame(i, width=64, height=48):
    """An rgb8 frame of a scene that changes along the walk."""
    return bytes((x * 7 + y * 3 + i * 11) % 256 for y in range(height) for x in range(width * 3))


def malformed_slots(args, jpegs):
    """The kinds of message the walk sends, one per time slot: a good frame (its JPEG or raw index), or a
    malformed message's kind; the malformed ones come after the first half of the good frames, between good
    frames, so that each is taken alone."""
    good = [("good", k) for k in range(len(jpegs) if args.image_kind == "compressed" else args.frames)]
    if not args.malformed:
        return good
    if args.image_kind == "compressed":
        bad = ["encoding", "image-data", "image-stamp-backwards", "position", "quaternion", "quaternion-nan",
               "pose-stamp-backwards"]
    else:
        bad = ["encoding", "layout"]
    half = len(good) // 2
    slots, rest = good[:half], good[half:]
    for k, kind in enumerate(bad):
        slots += [("bad", kind)] + rest[k : k + 1]
    return slots + rest[len(bad) :]


def publish(args):
    dp = DomainParticipant(args.domain)
    compressed = args.image_kind == "compressed"
    images = DataWriter(dp, Topic(dp, "rt/camera/image_raw/compressed", CompressedImage_), qos=SENSOR_DATA) if compressed else None
    odom = DataWriter(dp, Topic(dp, "rt/odom", Odometry_), qos=RELIABLE)
    tf_static = DataWriter(dp, Topic(dp, "rt/tf_static", TFMessage_), qos=LATCHED)
    raw = DataWriter(dp, Topic(dp, "rt/camera/image_raw", Image_), qos=SENSOR_DATA) if args.raw or not compressed else None
    sent = 0

    def send(writer, topic, ros_type, message, bad=None):
        nonlocal sent
        writer.write(message)
        sent += 1
        record = {"topic": topic, "type": ros_type, "cdr": message.serialize().hex()}
        if bad:
            record["bad"] = bad
        emit(record)

    camera = TransformStamped_(
        header=Header_(stamp=Time_(sec=100, nanosec=0), frame_id="base_link"),
        child_frame_id="camera",
        transform=Transform_(translation=Vector3_(x=0.1, y=0.0, z=0.5), rotation=Quaternion_()),
    )
    send(tf_static, "/tf_static", "tf2_msgs/msg/TFMessage", TFMessage_(transforms=[camera]))

    jpegs = sorted(f for f in os.listdir(args.jpeg_dir) if f.endswith(".jpg")) if args.jpeg_dir else []
    for writer, what in ((images, "an image reader"), (odom, "an odometry reader"), (raw, "a raw image reader")):
        if writer:
            wait_until(lambda: writer.get_publication_matched_status().current_count > 0, args.timeout, what)
    # Matching is two-sided: give the remote reader time to learn of these writers too.
    time.sleep(0.5)

    def stamp_of(slot):
        return Time_(sec=100 + slot // 10, nanosec=(slot % 10) * 100_000_000)

    def jpeg_of(i):
        with open(os.path.join(args.jpeg_dir, jpegs[i]), "rb") as f:
            return f.read()

    def compressed_image(stamp, data, fmt="jpeg", bad=None):
        message = CompressedImage_(header=Header_(stamp=stamp, frame_id="camera"), format=fmt, data=list(data))
        send(images, "/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", message, bad)

    def raw_image(stamp, i, width=64, height=48, encoding="rgb8", step=None, bad=None):
        step = width * 3 if step is None else step
        image = Image_(
            header=Header_(stamp=stamp, frame_id="camera"),
            height=height,
            width=width,
            encoding=encoding,
            step=step,
            data=list(raw_frame(i, width, height)[: step * height]),
        )
        send(raw, "/camera/image_raw", "sensor_msgs/msg/Image", image, bad)

    def odometry(stamp, position, orientation=None, bad=None):
        pose = PoseWithCovariance_(
            pose=Pose_(position=Point_(*position), orientation=orientation or Quaternion_(z=0.6, w=0.8)),
            covariance=[0.01 * k for k in range(36)],
        )
        twist = TwistWithCovariance_(twist=Twist_(linear=Vector3_(x=0.5)))
        message = Odometry_(header=Header_(stamp=stamp, frame_id="odom"), child_frame_id="base_link", pose=pose, twist=twist)
        send(odom, "/odom", "nav_msgs/msg/Odometry", message, bad)

    nan = float("nan")
    for slot, (what, value) in enumerate(malformed_slots(args, jpegs)):
        stamp = stamp_of(slot)
        where = (0.1 * slot, 0.05 * slot, 0.0)
        if what == "good":
            if compressed:
                compressed_image(stamp, jpeg_of(value))
            else:
                raw_image(stamp, value)
            odometry(stamp, where)
            if raw and compressed and value < args.raw:
                # An uncompressed rgb8 frame, 320 x 240, as a camera driver's image_raw (230 kB: many DDS fragments).
                raw_image(stamp, value, width=320, height=240)
        elif value == "encoding":
            if compressed:
                compressed_image(stamp, jpeg_of(0), fmt="tiff", bad=value)
            else:
                raw_image(stamp, slot, encoding="yuv9000", bad=value)
            odometry(stamp, where)
        elif value == "image-data":
            jpeg = jpeg_of(0)
            compressed_image(stamp, jpeg[: len(jpeg) // 2], bad=value)
            odometry(stamp, where)
        elif value == "layout":
            raw_image(stamp, slot, step=64 * 3 - 3, bad=value)
            odometry(stamp, where)
        elif value == "image-stamp-backwards":
            compressed_image(stamp_of(0), jpeg_of(0), bad="stamp-backwards")
            odometry(stamp, where)
        else:
            # A malformed pose, then the good one of the slot, so that poses keep coming.
            before = Time_(sec=stamp.sec, nanosec=stamp.nanosec - 50_000_000 if stamp.nanosec else 0)
            if value == "position":
                odometry(before, (nan, 0.0, 0.0), bad=value)
            elif value == "quaternion":
                odometry(before, where, Quaternion_(z=0.5, w=0.5), bad=value)
            elif value == "quaternion-nan":
                odometry(before, where, Quaternion_(x=nan, y=nan, z=nan, w=nan), bad="quaternion")
            else:
                odometry(stamp_of(0), where, bad="stamp-backwards")
            odometry(stamp, where)
        time.sleep(1.0 / args.rate)
    emit({"done": sent})
    # Stay (serving /tf_static to late readers, and resending reliable data) until told to go.
    ready, _, _ = select.select([sys.stdin], [], [], args.timeout)
    if ready:
        sys.stdin.read()


def subscribe(args):
    dp = DomainParticipant(args.domain)
    readers = {
        "/topomap/markers": DataReader(dp, Topic(dp, "rt/topomap/markers", MarkerArray_), qos=RELIABLE),
        "/topomap/pose": DataReader(dp, Topic(dp, "rt/topomap/pose", PoseStamped_), qos=RELIABLE),
        "/topomap/graph": DataReader(dp, Topic(dp, "rt/topomap/graph", String_), qos=LATCHED),
        "ros_discovery_info": DataReader(
            dp, Topic(dp, "ros_discovery_info", ParticipantEntitiesInfo_), qos=LATCHED
        ),
    }
    if args.topics:
        readers = {topic: readers[topic] for topic in args.topics.split(",")}
    emit({"ready": True})
    pending = set(readers)
    deadline = time.monotonic() + args.timeout
    while (args.follow or pending) and time.monotonic() < deadline:
        for topic, reader in readers.items():
            for sample in reader.take(N=10):
                # A writer gone (the node stopped) arrives as a sample without data.
                if isinstance(sample, InvalidSample):
                    continue
                emit({"topic": topic, "message": dataclasses.asdict(sample)})
                pending.discard(topic)
        if args.follow and select.select([sys.stdin], [], [], 0)[0] and not sys.stdin.read(1):
            break
        time.sleep(0.02)
    if pending:
        sys.exit(f"cyclone_peer: timed out after {args.timeout} s; nothing on {sorted(pending)}")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mode", choices=["publish", "subscribe"])
    parser.add_argument("--domain", type=int, default=0)
    parser.add_argument("--jpeg-dir")
    parser.add_argument("--rate", type=float, default=20.0)
    parser.add_argument("--raw", type=int, default=0, help="also publish this many raw rgb8 sensor_msgs/msg/Image")
    parser.add_argument("--image-kind", choices=["compressed", "raw"], default="compressed")
    parser.add_argument("--frames", type=int, default=10, help="with --image-kind raw: the good frames")
    parser.add_argument("--malformed", action="store_true", help="malformed messages among the good ones")
    parser.add_argument("--timeout", type=float, default=20.0)
    parser.add_argument("--topics", help="subscribe: only these topics, comma-separated")
    parser.add_argument("--follow", action="store_true", help="subscribe: every message until stdin closes")
    args = parser.parse_args()
    publish(args) if args.mode == "publish" else subscribe(args)


if __name__ == "__main__":
    main()
