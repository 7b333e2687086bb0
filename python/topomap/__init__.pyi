"""Topological semantic maps from a robot's camera images (Sousa & Bassani), numpy in and out."""

import os
from typing import Dict, List, Optional, Sequence, Tuple, TypedDict, Union

import numpy as np
import numpy.typing as npt

__version__: str

DEFAULT_SLOPE: float
"""The slope s of Eq. 8 when none is given (`topomap localize --slope`): 0.01."""

FEATURE_DIM: int
"""GoogLeNet's feature dimension: 1024."""

_Path = Union[str, "os.PathLike[str]"]
_Image = Union[_Path, npt.NDArray[np.uint8]]

class Step:
    """What one step did (Eqs. 1-6)."""

    @property
    def winner(self) -> int:
        """The winner of Eq. 2, or the inserted node."""
    @property
    def inserted(self) -> bool:
        """Whether the step inserted a node (then `winner` is the new node)."""
    @property
    def consolidated(self) -> List[int]:
        """The nodes that consolidated the input (Eqs. 4 and 6), ascending; empty when a node was inserted."""

class Map:
    """A topological map (Sousa & Bassani, Eqs. 1-10).

    Nodes are numbered 0, 1, ... in the order they were inserted, each with a position, consolidated
    features c and average feature distance delta. The defaults are those of `topomap map`.
    """

    def __init__(
        self,
        dims: int = 2,
        features: int = 1024,
        lambda_: float = 0.9,
        alpha: float = 0.01,
        tau: float = 1.0,
        gamma: float = 0.5,
        beta: float = 0.1,
        persistence: bool = True,
        habituation: bool = True,
        provenance: Optional[str] = None,
    ) -> None:
        """An empty map of `dims`-D positions (2 or 3) and `features`-D feature vectors; `provenance` (the JSON
        text `read_features` gives) records what made them."""
    @property
    def provenance(self) -> Optional[str]:
        """What made the features, as JSON text, or None where unknown."""
    def step(self, position: npt.ArrayLike, features: npt.ArrayLike) -> Step:
        """One frame: position (dims,) and features (m,), Eqs. 1-6."""
    def step_many(self, positions: npt.ArrayLike, features: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Many frames in order: positions (N, dims), features (N, m) -> (N,) winners. Releases the GIL;
        Ctrl-C raises KeyboardInterrupt, keeping the steps before it."""
    def feed(self, frames: "_Features") -> npt.NDArray[np.int64]:
        """Every frame of what `read_features` returned, in order, recording its input in the map as
        `topomap map` does (so `save` writes the same file): -> (N,) winners. Features of another network or
        other weights than the map's raise ValueError; a map without a provenance takes the input's."""
    def localize(
        self, queries: npt.ArrayLike, top: int = 5, slope: float = 0.01
    ) -> Tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]:
        """Eqs. 7-10: queries (Q, m) -> ids (Q, k) int64, activations (Q, k) float32, k = min(top, len(map))."""
    def __len__(self) -> int:
        """The number of nodes."""
    @property
    def positions(self) -> npt.NDArray[np.float64]:
        """Every node's position: (nodes, dims) float64."""
    @property
    def c(self) -> npt.NDArray[np.float32]:
        """Every node's consolidated features: (nodes, m) float32."""
    @property
    def delta(self) -> npt.NDArray[np.float32]:
        """Every node's average feature distance: (nodes, m) float32."""
    @property
    def edges(self) -> npt.NDArray[np.int64]:
        """Every undirected edge once: (E, 2) int64, each row lo < hi, rows ascending."""
    @property
    def dims(self) -> int:
        """The number of position coordinates, 2 or 3."""
    @property
    def features(self) -> int:
        """The number of feature components m."""
    @property
    def steps(self) -> int:
        """The number of steps taken since the map was created, across saves and loads."""
    @property
    def last_visited(self) -> Optional[int]:
        """The last visited node, or None for an empty map."""
    @property
    def params(self) -> Dict[str, Union[float, bool]]:
        """lambda, alpha, tau, gamma, beta, persistence, habituation."""
    def save(self, path: _Path) -> None:
        """Writes the map file `topomap map` writes (atomically)."""
    @staticmethod
    def load(path: _Path) -> "Map":
        """Reads a map file of `topomap map` (or of `save`)."""
    def to_bytes(self) -> bytes:
        """The bytes of the map file."""
    @staticmethod
    def from_bytes(data: bytes) -> "Map":
        """A map from the bytes of a map file."""

class Extractor:
    """GoogLeNet (1024-d) or EfficientNet-Lite0 (1280-d) as a feature extractor: images in, features out, as
    `topomap extract`."""

    def __init__(
        self,
        weights: _Path,
        reference: bool = False,
        precision: str = "fp32",
        backbone: Optional[str] = None,
        threads: Optional[int] = None,
    ) -> None:
        """Loads a network's weights from a safetensors file, its backbone told from its keys (and checked
        against backbone, "googlenet" or "efficientnet-lite0", when given); precision "fp32" or "bf16"; threads:
        a pool of its own of that many threads (1 to 256), else all cores."""
    @staticmethod
    def random(
        seed: int = 0, precision: str = "fp32", backbone: str = "googlenet", threads: Optional[int] = None
    ) -> "Extractor":
        """The deterministic random weights of `topomap weights random --seed SEED --backbone BACKBONE`."""
    @property
    def threads(self) -> int:
        """The threads the extractor runs on."""
    def features(self, images: Union[Sequence[_Image], npt.NDArray[np.uint8]]) -> npt.NDArray[np.float32]:
        """Paths and/or HxWx3 uint8 arrays (or one NxHxWx3 array) -> (N, dim) float32. Releases the GIL."""
    @property
    def dim(self) -> int:
        """The feature dimension: 1024 for GoogLeNet, 1280 for EfficientNet-Lite0."""
    @property
    def backbone(self) -> str:
        """The network: "googlenet" or "efficientnet-lite0"."""
    @property
    def weights(self) -> str:
        """Where the weights came from: the file, or "random seed N"."""
    @property
    def reference(self) -> bool:
        """Whether this is the plain candle reference network."""
    @property
    def precision(self) -> str:
        """How the convolution weights are stored: "fp32" or "bf16"."""

class PlaceModel:
    """The place-category MLP of `topomap train-places` and `topomap classify`."""

    @staticmethod
    def train(
        features: npt.ArrayLike,
        labels: Sequence[str],
        hidden: int = 20,
        epochs: int = 500,
        lr: float = 1e-3,
        seed: int = 0,
        standardize: bool = True,
        provenance: Optional[str] = None,
    ) -> "PlaceModel":
        """Trains on the rows of features (N, m) with one label each. Releases the GIL."""
    def predict(self, features: npt.ArrayLike) -> List[str]:
        """The most probable class of each row of features (N, m)."""
    def predict_proba(self, features: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """(N, classes) float32 softmax probabilities, columns in the order of `classes`."""
    @property
    def classes(self) -> List[str]:
        """The class names, sorted."""
    @property
    def features(self) -> int:
        """The input feature dimension m."""
    def save(self, path: _Path) -> None:
        """Writes the model file `topomap train-places` writes (atomically)."""
    @staticmethod
    def load(path: _Path) -> "PlaceModel":
        """Reads a model file of `topomap train-places` (or of `save`)."""

class _Status(TypedDict):
    """What `Live.status` returns."""

    received: int
    poses: int
    mapped: int
    waiting: int
    dropped: Dict[str, int]
    malformed: Dict[str, int]
    latency_p50: Optional[float]
    latency_p95: Optional[float]
    nodes: int
    edges: int
    node: Optional[int]
    place: Optional[Tuple[str, float]]
    objects: List[Tuple[str, float]]
    line: str

_Message = Tuple[str, str, bytes, int, str]

class Live:
    """The online pipeline of `topomap live`: raw ROS messages in, the map grown on a thread of its own.

    Images are placed on the pose stream by their header stamp as `topomap map` places them. queue="newest"
    keeps one frame waiting (a newer one replaces it, counted as dropped "superseded"); queue="all" maps every
    frame (an image pushed waits for the worker). With queue="all", max_pose_wait=None and recording=REC, the
    messages of REC fed in order give the file `topomap live --play REC --rate 0` and `topomap map -i REC`
    write. Malformed messages are counted by kind in `status()`, never raised. A context manager: leaving the
    block finishes the stream (after an exception: stops it) and writes the output.
    """

    def __init__(
        self,
        extractor: Extractor,
        output: Optional[_Path] = None,
        *,
        recording: Optional[_Path] = None,
        image_topic: Optional[str] = None,
        pose_topic: Optional[str] = None,
        tf_frames: Tuple[str, str] = ("odom", "base_link"),
        queue: str = "newest",
        max_pose_wait: Optional[float] = 1.0,
        max_pose_gap: float = 0.5,
        dims: int = 2,
        lambda_: Optional[float] = None,
        alpha: Optional[float] = None,
        tau: Optional[float] = None,
        gamma: Optional[float] = None,
        beta: Optional[float] = None,
        persistence: bool = True,
        habituation: bool = True,
        resume: Optional[_Path] = None,
        checkpoint_every: Optional[float] = None,
        model: Optional[PlaceModel] = None,
        threads: Optional[int] = None,
    ) -> None:
        """Starts the run. The topics: those of `recording` (by the rules of `topomap map`), else `image_topic`
        and `pose_topic` ("/tf": the pose of tf_frames[1] in tf_frames[0]). max_pose_wait: seconds an image waits
        for its pose (None: to the end of the stream); map parameters None: `topomap map`'s defaults, or the
        resumed map's own; model: a place model for the status and the graph; threads: the extractor's."""
    def push(
        self, topic: str, ros_type: str, data: bytes, received_ns: Optional[int] = None, wire: str = "cdr"
    ) -> None:
        """One raw message: topic, ROS type name, serialized bytes (CDR with its encapsulation header; "ros1"
        for a ROS 1 bag's), receive time in nanoseconds (None: since the run started). Releases the GIL."""
    def push_image(
        self, image: Union[bytes, npt.NDArray[np.uint8]], stamp: float, received_ns: Optional[int] = None
    ) -> None:
        """A camera frame on the image topic stamped `stamp` (seconds): JPEG or PNG bytes (a CompressedImage) or
        an HxWx3 uint8 array (an rgb8 Image)."""
    def push_pose(
        self,
        position: Tuple[float, float, float],
        stamp: float,
        orientation: Tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
        received_ns: Optional[int] = None,
    ) -> None:
        """The robot's pose at `stamp` (seconds) on the pose topic, as a PoseStamped; orientation (x, y, z, w)."""
    def tick(self, now_ns: Optional[int] = None) -> None:
        """Drops the images whose pose has not come within max_pose_wait, now_ns on the receive clock."""
    @property
    def topics(self) -> List[str]:
        """The topics read: the image topic, then the pose topic (or /tf and /tf_static)."""
    def status(self) -> _Status:
        """Messages received, frames mapped, dropped by reason, malformed by kind, latency p50/p95 (seconds),
        nodes and edges, the current node, and `topomap live`'s status line."""
    def warnings(self) -> List[str]:
        """The lines not taken yet for the first malformed message of each kind."""
    def graph_json(self) -> str:
        """The map as `topomap export --format json` writes it, one line."""
    @property
    def map(self) -> Map:
        """A copy of the map now."""
    def places(self) -> Optional[List[Tuple[int, str, float]]]:
        """Every node's place by the model, as (class index, name, probability); None without a model."""
    def save(self, path: Optional[_Path] = None) -> None:
        """Writes the map file to path, else the output: a checkpoint before `finish`, the finished run's after."""
    def finish(self) -> None:
        """Ends the stream, maps every queued frame and writes the output. Releases the GIL."""
    def stop(self) -> None:
        """Ends the stream at once (queued frames unmapped) and writes the output as a checkpoint."""
    def __enter__(self) -> "Live": ...
    def __exit__(self, *exc: object) -> bool: ...

class RecordingMessages:
    """An iterator over a recording's messages, as `recording_messages` gives them."""

    def __iter__(self) -> "RecordingMessages": ...
    def __next__(self) -> _Message: ...

def recording_messages(path: _Path, topics: List[str]) -> RecordingMessages:
    """The messages of a recording (ROS 1 bag, ROS 2 bag, MCAP) on `topics`, in file order, as tuples
    (topic, ros_type, data, received_ns, wire) for `Live.push(*message)`, each received at its log time."""

class _Features(TypedDict):
    """What `read_features` returns."""

    features: npt.NDArray[np.float32]
    positions: npt.NDArray[np.float64]
    images: List[str]
    labels: Dict[str, List[str]]
    feature_names: List[str]
    provenance: Optional[str]
    path: str

def read_features(
    path: _Path,
    *,
    weights: Optional[_Path] = None,
    backbone: Optional[str] = None,
    extractor: Optional[Extractor] = None,
    batch: int = 8,
    threads: Optional[int] = None,
    skip_bad: bool = False,
    reference: bool = False,
    precision: str = "fp32",
    image_topic: Optional[str] = None,
    pose_topic: Optional[str] = None,
    pose_frames: str = "odom,base_link",
    max_pose_gap: float = 0.5,
    every: int = 1,
    start: Optional[float] = None,
    end: Optional[float] = None,
    min_distance: float = 0.0,
    trajectory: Optional[_Path] = None,
    dims: Optional[int] = None,
    labels: Union[_Path, Sequence[_Path], None] = None,
) -> _Features:
    """The frames of any input the command line reads: a feature file or table as it is, an input of images
    (COLD folder, manifest, ROS 1/ROS 2 bag, MCAP, TUM, KITTI, EuRoC, image folder with `trajectory`) through
    the network (`extractor` or `weights`), as `topomap extract` runs it; the keywords are its flags. Releases
    the GIL."""

def extract(
    input: _Path,
    output: _Path,
    *,
    resume: Optional[_Path] = None,
    weights: Optional[_Path] = None,
    backbone: Optional[str] = None,
    extractor: Optional[Extractor] = None,
    batch: int = 8,
    threads: Optional[int] = None,
    skip_bad: bool = False,
    reference: bool = False,
    precision: str = "fp32",
    image_topic: Optional[str] = None,
    pose_topic: Optional[str] = None,
    pose_frames: str = "odom,base_link",
    max_pose_gap: float = 0.5,
    every: int = 1,
    start: Optional[float] = None,
    end: Optional[float] = None,
    min_distance: float = 0.0,
    trajectory: Optional[_Path] = None,
    dims: Optional[int] = None,
    labels: Union[_Path, Sequence[_Path], None] = None,
) -> _Features:
    """Extracts `input` to the feature file `output` as `topomap extract` does (the same file for the same
    options; `resume` continues an unfinished one) and returns its frames as `read_features` does."""
