"""Topological semantic maps from a robot's camera images (Sousa & Bassani).

The Rust crates behind the ``topomap`` command, with numpy arrays in and out::

    import numpy as np, topomap

    m = topomap.Map(dims=2, features=1024)           # the defaults of `topomap map`
    winners = m.step_many(positions, features)       # (N, 2) float64, (N, 1024) float32: Eqs. 1-6
    ids, scores = m.localize(queries, top=5)         # Eqs. 7-10
    m.save("office.map")                             # the file `topomap map` writes

    ex = topomap.Extractor.random(seed=0)            # or topomap.Extractor("googlenet.safetensors")
    f = ex.features(["frame0.jpeg", "frame1.jpeg"])  # (2, 1024) float32, as `topomap extract`
    fr = topomap.extract("run.bag", "run.safetensors", extractor=ex)   # any input `topomap extract` takes

    with topomap.Live(ex, "run.map", image_topic="/camera/image_raw/compressed", pose_topic="/odom") as live:
        live.push(topic, ros_type, cdr_bytes)        # raw ROS 2 messages as a subscription delivers them
        live.status()["mapped"]                      # the map grows on a thread of its own

Bad input raises ValueError with the message the command line prints; a missing or unreadable file raises
OSError (FileNotFoundError, PermissionError, ...). Nothing is printed.
"""

from ._topomap import (
    DEFAULT_SLOPE,
    FEATURE_DIM,
    Extractor,
    Live,
    Map,
    PlaceModel,
    RecordingMessages,
    Step,
    __version__,
    extract,
    read_features,
    recording_messages,
)

__all__ = [
    "DEFAULT_SLOPE",
    "FEATURE_DIM",
    "Extractor",
    "Live",
    "Map",
    "PlaceModel",
    "RecordingMessages",
    "Step",
    "__version__",
    "extract",
    "read_features",
    "recording_messages",
]
