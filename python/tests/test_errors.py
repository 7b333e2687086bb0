"""Every ValueError, OSError and TypeError the module raises, with the command line's message where it has one.

Nothing is printed: every test also checks that stdout and stderr stayed empty.
"""

import errno

import numpy as np
import pytest

import topomap
from conftest import cli_error, write_table


@pytest.fixture(autouse=True)
def silent(capfd):
    yield
    out, err = capfd.readouterr()
    assert (out, err) == ("", ""), "the module printed something"


def a_map(n=3):
    m = topomap.Map(dims=2, features=2)
    m.step_many(np.arange(2 * n, dtype=float).reshape(n, 2) * 3, np.ones((n, 2)))
    return m


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(dims=4), "position dimension 4 is not supported: expected 2 or 3"),
        (dict(dims=1), "position dimension 1 is not supported: expected 2 or 3"),
        (dict(features=0), "feature dimension must be at least 1, got 0"),
        (dict(lambda_=0.0), "parameter lambda = 0 is out of range: expected a number from 1e-6 to 1e9 (metres)"),
        (dict(lambda_=float("inf")), "parameter lambda = inf is out of range: expected a number from 1e-6 to 1e9 (metres)"),
        (dict(alpha=1.0), "parameter alpha = 1 is out of range: expected a number in ]0, 1["),
        (dict(tau=-1.0), "parameter tau = -1 is out of range: expected a finite number >= 0"),
        (dict(gamma=1.5), "parameter gamma = 1.5 is out of range: expected a number in [0, 1]"),
        (dict(beta=0.0), "parameter beta = 0 is out of range: expected a number in ]0, 1["),
    ],
)
def test_bad_map_parameters(kwargs, message):
    with pytest.raises(ValueError) as e:
        topomap.Map(**kwargs)
    assert str(e.value) == message


def test_bad_parameters_are_the_command_lines_message(topomap_bin, synthetic_table, tmp_path):
    for flag, kwargs in [("--alpha", dict(alpha=2.0)), ("--gamma", dict(gamma=-0.5)), ("--lambda", dict(lambda_=-1.0))]:
        value = str(next(iter(kwargs.values())))
        stderr = topomap_bin("map", "-i", synthetic_table, "-o", tmp_path / "x.map", f"{flag}={value}", expect_failure=True)
        with pytest.raises(ValueError) as e:
            topomap.Map(features=8, **kwargs)
        assert str(e.value) == cli_error(stderr)


@pytest.mark.filterwarnings("ignore:overflow encountered in cast")
def test_bad_steps_leave_the_map_unchanged():
    m = a_map()
    before = m.to_bytes()
    cases = [
        (([0.0, 0.0, 0.0], [1.0, 1.0]), "input position has 3 components, the map expects 2"),
        (([0.0, 0.0], [1.0, 1.0, 1.0]), "input features has 3 components, the map expects 2"),
        (([0.0, np.nan], [1.0, 1.0]), "input position component 1 is not finite (NaN)"),
        (([0.0, 0.0], [1.0, np.inf]), "input features component 1 is not finite (inf)"),
        (([0.0, 0.0], [1.0, 1e39]), "input features component 1 is not finite (inf)"),
        (([[0.0, 0.0]], [1.0, 1.0]), "position must be a 1-D array (dims,), got shape (1, 2)"),
        (([0.0, 0.0], 1.0), "input features has 1 components, the map expects 2"),
        (([0.0, 0.0], [[1.0, 1.0]]), "features must be a 1-D array (m,), got shape (1, 2)"),
    ]
    for (s, v), message in cases:
        with pytest.raises(ValueError) as e:
            m.step(s, v)
        assert str(e.value) == message
    with pytest.raises(ValueError, match="could not convert string to float"):
        m.step(["a", "b"], [1.0, 1.0])
    assert m.to_bytes() == before


def test_bad_batches_leave_the_map_unchanged():
    m = a_map()
    before = m.to_bytes()
    features = np.ones((4, 2), dtype=np.float32)
    features[3, 0] = np.nan
    cases = [
        ((np.zeros((4, 2)), features), "row 3: input features component 0 is not finite (NaN)"),
        ((np.full((4, 2), -np.inf), np.ones((4, 2))), "row 0: input position component 0 is not finite (-inf)"),
        ((np.zeros((4, 3)), np.ones((4, 2))), "input position has 3 components, the map expects 2"),
        ((np.zeros((4, 2)), np.ones((4, 5))), "input features has 5 components, the map expects 2"),
        ((np.zeros((4, 2)), np.ones((3, 2))), "positions has 4 rows and features 3: one of each per frame"),
        (
            (np.zeros(2), np.ones((1, 2))),
            "positions must be a 2-D array (N, dims), got shape (2,); for one row pass positions[None, :]",
        ),
        ((np.zeros((1, 2)), np.ones((1, 1, 2))), "features must be a 2-D array (N, m), got shape (1, 1, 2)"),
    ]
    for (s, v), message in cases:
        with pytest.raises(ValueError) as e:
            m.step_many(s, v)
        assert str(e.value) == message
    assert m.to_bytes() == before
    assert m.step_many(np.zeros((0, 2)), np.zeros((0, 2))).shape == (0,)


def test_bad_queries():
    m = a_map()
    cases = [
        (([[1.0, 1.0, 1.0]],), {}, "query features has 3 components, the map expects 2"),
        (([[1.0, np.nan]],), {}, "query features component 1 is not finite (NaN)"),
        (([1.0, 1.0],), {}, "queries must be a 2-D array (Q, m), got shape (2,); for one row pass queries[None, :]"),
        (([[1.0, 1.0]],), dict(top=0), "top 0: must be at least 1"),
        (([[1.0, 1.0]],), dict(slope=0.0), "parameter slope = 0 is out of range: expected a finite number > 0"),
        (([[1.0, 1.0]],), dict(slope=float("nan")), "parameter slope = NaN is out of range: expected a finite number > 0"),
    ]
    for args, kwargs, message in cases:
        with pytest.raises(ValueError) as e:
            m.localize(*args, **kwargs)
        assert str(e.value) == message


def test_bad_slope_is_the_command_lines_message(topomap_bin, synthetic_table, tmp_path):
    topomap_bin("map", "-i", synthetic_table, "-o", tmp_path / "walk.map")
    stderr = topomap_bin(
        "localize", "--map", tmp_path / "walk.map", "-i", synthetic_table, "--slope=-1", expect_failure=True
    )
    with pytest.raises(ValueError) as e:
        topomap.Map.load(tmp_path / "walk.map").localize(np.zeros((1, 8)), slope=-1.0)
    assert str(e.value) == cli_error(stderr)


def test_bad_map_files(topomap_bin, synthetic_table, tmp_path):
    topomap_bin("map", "-i", synthetic_table, "-o", tmp_path / "walk.map")
    good = (tmp_path / "walk.map").read_bytes()
    garbage = tmp_path / "garbage.map"
    garbage.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}")
    newer = tmp_path / "newer.map"
    # A finished run of `topomap map` records its inputs: version 2.
    assert good.count(b'"version":"2"') == 1
    newer.write_bytes(good.replace(b'"version":"2"', b'"version":"9"'))
    table_as_map = synthetic_table
    for path in (garbage, newer, table_as_map, tmp_path):
        stderr = topomap_bin("export", "--map", path, "--format", "json", expect_failure=True)
        with pytest.raises(ValueError) as e:
            topomap.Map.load(path)
        assert str(e.value) == cli_error(stderr)
    with pytest.raises(ValueError, match="map format version 9 is newer than this topomap reads"):
        topomap.Map.load(newer)
    with pytest.raises(ValueError, match="not a topomap map file"):
        topomap.Map.from_bytes(b"junk")


def test_missing_and_unwritable_files_are_os_errors(tmp_path):
    missing = tmp_path / "nowhere" / "x.map"
    for call in (
        lambda: topomap.Map.load(missing),
        lambda: topomap.read_features(missing),
        lambda: topomap.PlaceModel.load(missing),
        lambda: topomap.Extractor(missing),
        lambda: a_map().save(missing),
    ):
        with pytest.raises(FileNotFoundError) as e:
            call()
        assert e.value.errno == errno.ENOENT
    with pytest.raises(IsADirectoryError):
        a_map().save(tmp_path)
    locked = tmp_path / "locked.map"
    a_map().save(locked)
    locked.chmod(0)
    try:
        with open(locked, "rb"):
            pass
    except PermissionError:
        with pytest.raises(PermissionError) as e:
            topomap.Map.load(locked)
        assert e.value.filename == str(locked)
    else:
        pass  # running as root: every file is readable


def test_bad_feature_inputs(tmp_path, synthetic_table, topomap_bin):
    a_map().save(tmp_path / "a.safetensors")
    manifest = tmp_path / "frames.csv"
    manifest.write_text("image,x,y\nframe0.png,0,0\n")
    notes = tmp_path / "notes.txt"
    notes.write_text("hello")
    with pytest.raises(ValueError) as e:
        topomap.read_features(tmp_path / "a.safetensors")
    assert str(e.value) == f"{tmp_path / 'a.safetensors'}: this is a map file, not a feature file"
    with pytest.raises(ValueError) as e:
        topomap.read_features(manifest)
    assert str(e.value) == f"{manifest}: is a image manifest; its images need network features: give weights= or extractor="
    with pytest.raises(ValueError, match="unknown input kind"):
        topomap.read_features(notes)
    # A table with a NaN: the message `topomap map` prints for it.
    bad = tmp_path / "bad.csv"
    write_table(bad, np.zeros((2, 2)), np.array([[1.0, np.nan], [1.0, 2.0]], dtype=np.float32))
    stderr = topomap_bin("map", "-i", bad, "-o", tmp_path / "x.map", expect_failure=True)
    with pytest.raises(ValueError) as e:
        topomap.read_features(bad)
    assert str(e.value) == cli_error(stderr)


def test_bad_images(tmp_path, images):
    paths, pixels = images
    ex = topomap.Extractor.random(seed=0)
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"not an image")
    with pytest.raises(FileNotFoundError) as e:
        ex.features([paths[0], tmp_path / "missing.png"])
    assert e.value.errno == errno.ENOENT and "cannot read image" in str(e.value)
    with pytest.raises(ValueError, match=f"cannot decode image {broken}"):
        ex.features([broken])
    with pytest.raises(ValueError) as e:
        ex.features([pixels[0].astype(np.float32)])
    assert str(e.value) == "image 0: expected an H×W×3 uint8 array, got shape (240, 320, 3) and dtype float32"
    with pytest.raises(ValueError, match=r"image 1: expected an H×W×3 uint8 array, got shape \(240, 320\)"):
        ex.features([pixels[0], pixels[0][:, :, 0]])
    with pytest.raises(ValueError, match=r"got shape \(0, 4, 3\)"):
        ex.features([np.zeros((0, 4, 3), dtype=np.uint8)])
    with pytest.raises(ValueError, match=r"got an array of shape \(240, 320, 3\); for one image pass \[image\]"):
        ex.features(pixels[0])
    with pytest.raises(TypeError, match=r"for one image pass \[image\]"):
        ex.features(str(paths[0]))
    with pytest.raises(TypeError, match="image 0: expected a path or an H×W×3 uint8 array, got int"):
        ex.features([3])


def test_bad_weights(tmp_path):
    pth = tmp_path / "googlenet.pth"
    pth.write_bytes(b"PK\x03\x04rest of a zip")
    with pytest.raises(ValueError) as e:
        topomap.Extractor(pth)
    assert "a PyTorch checkpoint, not safetensors weights; convert it first: topomap weights convert" in str(e.value)
    other = tmp_path / "other.safetensors"
    a_map().save(other)
    with pytest.raises(ValueError, match="hold neither GoogLeNet's nor EfficientNet-Lite0's tensors"):
        topomap.Extractor(other)


def test_bad_training():
    x = np.arange(12, dtype=np.float32).reshape(6, 2)
    two = ["a", "b"] * 3
    cases = [
        ((x, ["a"] * 6), {}, 'all training labels are "a": a classifier needs at least two classes'),
        ((x, two[:5]), {}, "5 labels for 6 feature rows: every row needs exactly one label"),
        ((x, ["a", "", "b", "a", "b", "a"]), {}, "training vector 1 has an empty (missing) label"),
        ((np.where(x == 5, np.nan, x), two), {}, "non-finite feature value NaN at row 2, column 1"),
        ((x, two), dict(hidden=0), "hidden=0: must be at least 1 and at most 10000"),
        ((x, two), dict(epochs=0), "epochs=0: must be at least 1 and at most 1000000"),
        ((x, two), dict(lr=0.0), "invalid training configuration: learning rate 0 is not a positive number"),
        ((x[:0], []), {}, "the training set is empty"),
        ((x[0], two), {}, "features must be a 2-D array (N, m), got shape (2,); for one row pass features[None, :]"),
    ]
    for args, kwargs, message in cases:
        with pytest.raises(ValueError) as e:
            topomap.PlaceModel.train(*args, **kwargs)
        assert str(e.value) == message
    with pytest.raises(TypeError):
        topomap.PlaceModel.train(x, [1, 2, 1, 2, 1, 2])


def test_bad_predictions(tmp_path):
    x = np.arange(12, dtype=np.float32).reshape(6, 2)
    pm = topomap.PlaceModel.train(x, ["a", "b"] * 3, epochs=5)
    with pytest.raises(ValueError) as e:
        pm.predict(np.ones((2, 3)))
    assert str(e.value) == "feature dimension mismatch: the place model takes 2-d features, got 3-d"
    with pytest.raises(ValueError) as e:
        pm.predict_proba([[1.0, np.inf]])
    assert str(e.value) == "non-finite feature value inf at row 0, column 1"
    a_map().save(tmp_path / "a.map")
    with pytest.raises(ValueError, match="is not a topomap place model"):
        topomap.PlaceModel.load(tmp_path / "a.map")
    assert pm.predict(np.zeros((0, 2))) == []


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: topomap.Map(features=10**8), "features=100000000: must be at least 1 and at most 100000"),
        (
            lambda: topomap.PlaceModel.train(np.zeros((2, 3)), ["a", "b"], hidden=2**40),
            "hidden=1099511627776: must be at least 1 and at most 10000",
        ),
        (
            lambda: topomap.PlaceModel.train(np.zeros((2, 3)), ["a", "b"], epochs=0),
            "epochs=0: must be at least 1 and at most 1000000",
        ),
    ],
)
def test_arguments_that_size_memory_have_the_command_line_s_ranges(call, message):
    with pytest.raises(ValueError) as e:
        call()
    assert str(e.value) == message


def interrupt_after(seconds):
    """Raises KeyboardInterrupt from a SIGALRM `seconds` from now, as Ctrl-C's SIGINT would."""
    import signal

    def handler(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)


def test_ctrl_c_interrupts_a_long_step_many_and_keeps_the_steps_before_it():
    n = 3_000_000
    positions = np.zeros((n, 2))
    positions[:, 0] = np.arange(n) * 0.01
    features = np.ones((n, 4), dtype=np.float32)
    m = topomap.Map(dims=2, features=4, habituation=False)
    interrupt_after(0.05)
    with pytest.raises(KeyboardInterrupt):
        m.step_many(positions, features)
    # Without the checks the handler runs once all n steps are done.
    assert 0 < m.steps < n


def test_ctrl_c_interrupts_training():
    rng = np.random.default_rng(0)
    features = rng.normal(size=(40, 5)).astype(np.float32)
    labels = ["a", "b"] * 20
    interrupt_after(0.05)
    with pytest.raises(KeyboardInterrupt):
        # A million epochs: minutes, were Ctrl-C not checked between them.
        topomap.PlaceModel.train(features, labels, epochs=1_000_000)
