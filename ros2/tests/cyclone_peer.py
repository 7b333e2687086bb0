"""A ROS 2 peer on Eclipse Cyclone DDS (the `cyclonedds` Python binding), which topomap-ros2's tests hold the Rust
participant to: an independent DDS implementation, speaking ROS 2's DDS topic names (`rt/...`) and type names
(`pkg::msg::dds_::Type_`) with the messages declared here from their ROS 2 Humble/Jazzy `.msg` definitions.

    python cyclone_peer.py publish --domain 0 --jpeg-dir DIR --rate 20
        publishes /tf_static (latched), then every JPEG of DIR (sorted) as sensor_msgs/msg/CompressedImage on
        /camera/image_raw/compressed (best effort, as camera drivers do) with a nav_msgs/msg/Odometry on /odom
        (reliable) for each, at --rate per second, once both writers have a subscriber; then stays until its standard
        input closes; with --raw N, also N raw 320x240 rgb8 sensor_msgs/msg/Image on /camera/image_raw (best
        effort). Prints one JSON line per message sent: topic, type and the CDR bytes it serialized (hex).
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


def publish(args):
    dp = DomainParticipant(args.domain)
    images = DataWriter(dp, Topic(dp, "rt/camera/image_raw/compressed", CompressedImage_), qos=SENSOR_DATA)
    odom = DataWriter(dp, Topic(dp, "rt/odom", Odometry_), qos=RELIABLE)
    tf_static = DataWriter(dp, Topic(dp, "rt/tf_static", TFMessage_), qos=LATCHED)
    raw = DataWriter(dp, Topic(dp, "rt/camera/image_raw", Image_), qos=SENSOR_DATA) if args.raw else None

    def send(writer, topic, ros_type, message):
        writer.write(message)
        emit({"topic": topic, "type": ros_type, "cdr": message.serialize().hex()})

    camera = TransformStamped_(
        header=Header_(stamp=Time_(sec=100, nanosec=0), frame_id="base_link"),
        child_frame_id="camera",
        transform=Transform_(translation=Vector3_(x=0.1, y=0.0, z=0.5), rotation=Quaternion_()),
    )
    send(tf_static, "/tf_static", "tf2_msgs/msg/TFMessage", TFMessage_(transforms=[camera]))

    jpegs = sorted(f for f in os.listdir(args.jpeg_dir) if f.endswith(".jpg"))
    wait_until(lambda: images.get_publication_matched_status().current_count > 0, args.timeout, "an image reader")
    wait_until(lambda: odom.get_publication_matched_status().current_count > 0, args.timeout, "an odometry reader")
    if raw:
        wait_until(lambda: raw.get_publication_matched_status().current_count > 0, args.timeout, "a raw image reader")
    # Matching is two-sided: give the remote reader time to learn of these writers too.
    time.sleep(0.5)
    for i, name in enumerate(jpegs):
        with open(os.path.join(args.jpeg_dir, name), "rb") as f:
            jpeg = f.read()
        stamp = Time_(sec=100 + i // 10, nanosec=(i % 10) * 100_000_000)
        send(
            images,
            "/camera/image_raw/compressed",
            "sensor_msgs/msg/CompressedImage",
            CompressedImage_(header=Header_(stamp=stamp, frame_id="camera"), format="jpeg", data=list(jpeg)),
        )
        pose = PoseWithCovariance_(
            pose=Pose_(position=Point_(x=0.1 * i, y=0.05 * i, z=0.0), orientation=Quaternion_(z=0.6, w=0.8)),
            covariance=[0.01 * k for k in range(36)],
        )
        twist = TwistWithCovariance_(twist=Twist_(linear=Vector3_(x=0.5)))
        message = Odometry_(header=Header_(stamp=stamp, frame_id="odom"), child_frame_id="base_link", pose=pose, twist=twist)
        send(odom, "/odom", "nav_msgs/msg/Odometry", message)
        if raw and i < args.raw:
            # An uncompressed rgb8 frame, 320 x 240, as a camera driver's image_raw (230 kB: many DDS fragments).
            width, height = 320, 240
            pixels = [(x * 7 + y * 3 + i * 11) % 256 for y in range(height) for x in range(width * 3)]
            image = Image_(
                header=Header_(stamp=stamp, frame_id="camera"),
                height=height,
                width=width,
                encoding="rgb8",
                step=width * 3,
                data=pixels,
            )
            send(raw, "/camera/image_raw", "sensor_msgs/msg/Image", image)
        time.sleep(1.0 / args.rate)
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
    parser.add_argument("--timeout", type=float, default=20.0)
    parser.add_argument("--topics", help="subscribe: only these topics, comma-separated")
    parser.add_argument("--follow", action="store_true", help="subscribe: every message until stdin closes")
    args = parser.parse_args()
    publish(args) if args.mode == "publish" else subscribe(args)


if __name__ == "__main__":
    main()
