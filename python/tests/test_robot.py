"""Robot data from Python: `topomap.extract` and `topomap.read_features` on every kind of input `topomap extract`
takes (the readers' fixtures in robot/tests/fixtures, written by rosbags, the `mcap` package and numpy), held to
the binary's feature files: the same file byte for byte, the same features and labels, the same messages."""

import numpy as np
import pytest

import topomap
from conftest import REPO, cli_error

FIXTURES = REPO / "robot" / "tests" / "fixtures"
TOPICS = {"image_topic": "/camera/rgb", "pose_topic": "/odom"}


def flags(options):
    """The command line's flags of keyword options: image_topic="/x" -> --image-topic /x."""
    out = []
    for key, value in options.items():
        out += ["--" + key.replace("_", "-"), str(value)]
    return out


@pytest.fixture(scope="module")
def weights(topomap_bin, tmp_path_factory):
    path = tmp_path_factory.mktemp("weights") / "random.safetensors"
    topomap_bin("weights", "random", "--seed", "1", "-o", path)
    return path


INPUTS = [
    ("ros1.bag", TOPICS),
    ("ros2_mcap", TOPICS),
    ("ros2_db3", TOPICS),
    ("ros2_mcap/ros2_mcap.mcap", TOPICS),
    ("lz4.mcap", {}),
    ("tum", {}),
    ("kitti", {"dims": 3}),
    ("euroc", {"dims": 3}),
    ("stamped", {"trajectory": FIXTURES / "stamped_trajectory.txt"}),
    ("ros2_mcap", {**TOPICS, "every": 2, "start": 0.1, "end": 1.95}),
    ("ros1.bag", {**TOPICS, "min_distance": 1.0}),
]


@pytest.mark.parametrize("name,options", INPUTS)
def test_extract_writes_the_file_topomap_extract_writes(topomap_bin, weights, tmp_path, name, options):
    cli = tmp_path / "cli.safetensors"
    topomap_bin("extract", "-i", FIXTURES / name, "--weights", weights, "-o", cli, *flags(options))
    py = tmp_path / "py.safetensors"
    got = topomap.extract(FIXTURES / name, py, weights=weights, **options)
    assert py.read_bytes() == cli.read_bytes()
    want = topomap.read_features(cli)
    assert got["images"] == want["images"] and got["labels"] == want["labels"]
    np.testing.assert_array_equal(got["features"], want["features"])
    # Read without a file, through an Extractor of the same weights: the same frames.
    read = topomap.read_features(FIXTURES / name, extractor=topomap.Extractor(weights), **options)
    assert read["images"] == want["images"] and read["labels"] == want["labels"]
    np.testing.assert_allclose(read["features"], want["features"], rtol=0, atol=1e-5)
    np.testing.assert_array_equal(read["positions"], want["positions"])
    assert read["provenance"] == want["provenance"]


def test_labels_reach_python_as_the_command_line_records_them(topomap_bin, weights, tmp_path):
    labels = tmp_path / "labels.csv"
    labels.write_text("start_ns,end_ns,place\n1699999999800000000,1700000000400000000,corridor\n"
                      "1700000001900000000,1700000003000000000,kitchen\n")
    cli = tmp_path / "cli.safetensors"
    bag = FIXTURES / "ros2_mcap"
    topomap_bin("extract", "-i", bag, "--weights", weights, "-o", cli, "--labels", labels, *flags(TOPICS))
    got = topomap.read_features(bag, extractor=topomap.Extractor.random(seed=1), labels=labels, **TOPICS)
    want = topomap.read_features(cli)
    assert got["labels"]["place"] == want["labels"]["place"]
    assert want["labels"]["place"] == ["corridor"] * 3 + [""] * 3 + ["kitchen"] * 2
    np.testing.assert_allclose(got["features"], want["features"], rtol=0, atol=1e-5)
    # A labels file for each robot input, as a list.
    twice = topomap.read_features(bag, weights=weights, labels=[labels], **TOPICS)
    assert twice["labels"] == want["labels"]


def test_bad_input_raises_value_error_with_the_command_line_s_message(topomap_bin, weights, tmp_path):
    bag = FIXTURES / "ros2_mcap"
    overlapping = tmp_path / "overlap.csv"
    overlapping.write_text("start,end,place\n0,10,a\n5,12,b\n")
    cases = [
        ({**TOPICS, "start": 2.0, "end": 1.0}, []),
        ({**TOPICS, "labels": overlapping}, ["--labels", overlapping]),
        ({"image_topic": "/nothing", "pose_topic": "/odom"}, []),
        ({**TOPICS, "max_pose_gap": 0.0}, []),
        ({**TOPICS, "pose_frames": "odom"}, []),
        ({"batch": 0}, []),
    ]
    for options, extra in cases:
        cli_options = {k: v for k, v in options.items() if k != "labels"}
        out = tmp_path / "x.safetensors"
        stderr = topomap_bin("extract", "-i", bag, "--weights", weights, "-o", out, *flags(cli_options), *extra,
                             expect_failure=True)
        with pytest.raises(ValueError) as e:
            topomap.extract(bag, out, weights=weights, **options)
        assert str(e.value) == cli_error(stderr), options
        with pytest.raises(ValueError) as e:
            topomap.read_features(bag, weights=weights, **options)
        assert str(e.value) == cli_error(stderr), options
    with pytest.raises(ValueError, match="its images need network features: give weights= or extractor="):
        topomap.read_features(bag, **TOPICS)
    with pytest.raises(FileNotFoundError):
        topomap.extract(tmp_path / "missing.bag", tmp_path / "y.safetensors", weights=weights)
