"""Round trips of maps and place models through files, bytes and pickle; read_features; the typing stubs."""

import ast
import copy
import inspect
import pickle
from pathlib import Path

import numpy as np

import topomap


def walk(n=150, m=5, seed=4):
    rng = np.random.default_rng(seed)
    positions = np.cumsum(rng.normal(0, 0.35, (n, 2)), axis=0)
    features = rng.random((n, m), dtype=np.float32)
    return positions, features


def same_map(a, b):
    assert a.to_bytes() == b.to_bytes()
    for name in ("positions", "c", "delta", "edges"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert (len(a), a.steps, a.last_visited, a.params, a.dims, a.features) == (
        len(b), b.steps, b.last_visited, b.params, b.dims, b.features,
    )


def test_map_save_load_round_trip_and_resume(tmp_path):
    positions, features = walk()
    m = topomap.Map(dims=2, features=5, tau=0.05, gamma=0.25, persistence=False)
    m.step_many(positions[:90], features[:90])
    m.save(tmp_path / "a.map")
    loaded = topomap.Map.load(str(tmp_path / "a.map"))
    same_map(loaded, m)
    # Mapping A, saving, and continuing with B gives exactly the map of A then B.
    loaded.step_many(positions[90:], features[90:])
    whole = topomap.Map(dims=2, features=5, tau=0.05, gamma=0.25, persistence=False)
    whole.step_many(positions, features)
    same_map(loaded, whole)


def test_map_bytes_pickle_and_copy():
    positions, features = walk()
    m = topomap.Map(dims=2, features=5)
    m.step_many(positions, features)
    same_map(topomap.Map.from_bytes(m.to_bytes()), m)
    same_map(pickle.loads(pickle.dumps(m)), m)
    same_map(copy.deepcopy(m), m)
    assert repr(m) == f"Map(dims=2, features=5, nodes={len(m)}, edges={len(m.edges)}, steps=150)"


def test_arrays_are_the_maps_own_and_inputs_are_not_kept():
    m = topomap.Map(dims=2, features=2)
    v = np.array([1.0, 2.0], dtype=np.float32)
    m.step(np.array([0.0, 0.0]), v)
    v[:] = 9.0
    c = m.c
    c[:] = -1.0
    assert m.c.tolist() == [[1.0, 2.0]]
    # Any array-like: lists, float64 features, int positions, Fortran order.
    m.step([0, 5], [3, 4])
    m.step_many(np.asfortranarray([[10.0, 0.0], [20.0, 0.0]]), np.array([[1.0, 1.0], [2.0, 2.0]]))
    assert len(m) == 4


def test_step_repr_and_equality():
    m = topomap.Map(dims=2, features=1)
    s = m.step([0.0, 0.0], [1.0])
    assert repr(s) == "Step(winner=0, inserted=True, consolidated=[])"
    t = topomap.Map(dims=2, features=1).step([0.0, 0.0], [1.0])
    assert s == t


def test_place_model_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    features = np.concatenate([rng.normal(0, 1, (40, 6)), rng.normal(3, 1, (40, 6))]).astype(np.float32)
    labels = ["kitchen"] * 40 + ["bathroom"] * 40
    pm = topomap.PlaceModel.train(features, labels, hidden=8, epochs=80, lr=1e-2, seed=3)
    assert pm.classes == ["bathroom", "kitchen"] and pm.features == 6
    pm.save(tmp_path / "places.model")
    loaded = topomap.PlaceModel.load(tmp_path / "places.model")
    assert loaded.classes == pm.classes
    assert np.array_equal(loaded.predict_proba(features), pm.predict_proba(features))
    assert loaded.predict(features) == pm.predict(features)
    assert np.mean(np.array(pm.predict(features)) == np.array(labels)) > 0.9
    proba = pm.predict_proba(features)
    assert proba.shape == (80, 2) and proba.dtype == np.float32
    np.testing.assert_allclose(proba.sum(axis=1), 1.0, rtol=1e-6)
    # The same seed and data give the same model, bit for bit; numpy arrays of str are labels too.
    again = topomap.PlaceModel.train(features, np.array(labels), hidden=8, epochs=80, lr=1e-2, seed=3)
    again.save(tmp_path / "again.model")
    assert (tmp_path / "again.model").read_bytes() == (tmp_path / "places.model").read_bytes()


def test_read_features_of_a_table(synthetic_table):
    f = topomap.read_features(synthetic_table)
    assert f["features"].shape == (300, 8) and f["features"].dtype == np.float32
    assert f["positions"].shape == (300, 2) and f["positions"].dtype == np.float64
    assert f["feature_names"] == [f"f{i}" for i in range(8)]
    assert set(f["labels"]) == {"place"} and len(f["labels"]["place"]) == 300
    assert len(f["images"]) == 300


def test_read_features_of_a_cold_table(cold):
    f = topomap.read_features(cold / "freiburg_seq1_cloudy1.csv")
    assert f["features"].shape[1] == 18
    assert {"room", "place"} <= set(f["labels"])
    assert f["images"][0].endswith(".jpeg")


def stub_signatures():
    """{"Class.method": {parameter: default or None}} from topomap/__init__.pyi."""
    tree = ast.parse((Path(topomap.__file__).parent / "__init__.pyi").read_text())
    found = {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            for item in node.body:
                if isinstance(item, ast.FunctionDef):
                    found[f"{node.name}.{item.name}"] = _stub_params(item)
        elif isinstance(node, ast.FunctionDef):
            found[node.name] = _stub_params(node)
    return found


def _stub_params(fn):
    args = [a.arg for a in fn.args.args if a.arg != "self"]
    defaults = [ast.literal_eval(d) for d in fn.args.defaults]
    params = dict(zip(args, [inspect.Parameter.empty] * (len(args) - len(defaults)) + defaults))
    for a, d in zip(fn.args.kwonlyargs, fn.args.kw_defaults):
        params[a.arg] = inspect.Parameter.empty if d is None else ast.literal_eval(d)
    return params


def test_stubs_match_the_module():
    assert (Path(topomap.__file__).parent / "py.typed").is_file()
    for name, params in stub_signatures().items():
        owner, _, attr = name.partition(".")
        obj = getattr(topomap, owner)
        if attr:
            obj = getattr(obj, attr)
            if isinstance(obj, property) or not callable(obj):
                continue
            if attr == "__init__":
                obj = getattr(topomap, owner)
            elif attr.startswith("__"):
                continue
        assert obj.__doc__, f"{name} has no docstring"
        runtime = {
            k: p.default
            for k, p in inspect.signature(obj).parameters.items()
            if k not in ("self", "cls", "$self", "$cls")
        }
        assert runtime.keys() == params.keys(), name
        for k, want in params.items():
            if runtime[k] is not Ellipsis:
                assert runtime[k] == want, f"{name}({k}=...)"


def test_every_class_and_method_has_a_docstring():
    for cls in (topomap.Map, topomap.Step, topomap.Extractor, topomap.PlaceModel, topomap.Live):
        assert cls.__doc__ and len(cls.__doc__) > 40, cls
        for name, member in vars(cls).items():
            if not name.startswith("_"):
                assert getattr(member, "__doc__", None), f"{cls.__name__}.{name}"
    assert topomap.read_features.__doc__ and topomap.recording_messages.__doc__ and topomap.__doc__
    assert topomap.Map.__module__ == "topomap"
