"""The module and the `topomap` binary agree: the same map files byte for byte, the same localization, the same
features, the same place models, the same defaults."""

import inspect
import json
import re

import numpy as np
import pytest
import topomap


def map_in_python(tables, path, **params):
    """Feeds the tables to one map in order (recording them as inputs, as `topomap map` does) and saves it."""
    frames = [topomap.read_features(t) for t in tables]
    first = frames[0]
    m = topomap.Map(
        dims=first["positions"].shape[1],
        features=first["features"].shape[1],
        provenance=first["provenance"],
        **params,
    )
    for f in frames:
        winners = m.feed(f)
        assert winners.shape == (len(f["positions"]),)
    m.save(path)
    return m


def test_synthetic_map_is_the_file_topomap_map_writes(topomap_bin, synthetic_table, tmp_path):
    topomap_bin("map", "-i", synthetic_table, "-o", tmp_path / "cli.map", "--alpha", "0.05", "--no-habituation")
    map_in_python([synthetic_table], tmp_path / "py.map", alpha=0.05, habituation=False)
    assert (tmp_path / "py.map").read_bytes() == (tmp_path / "cli.map").read_bytes()


def test_feed_takes_the_inputs_provenance_and_refuses_other_features(topomap_bin, synthetic_table, tmp_path):
    import json

    f = topomap.read_features(synthetic_table)
    m = topomap.Map(dims=f["positions"].shape[1], features=f["features"].shape[1])
    m.feed(f)
    assert m.provenance == f["provenance"]
    m.save(tmp_path / "py.map")
    topomap_bin("map", "-i", synthetic_table, "-o", tmp_path / "cli.map")
    assert (tmp_path / "py.map").read_bytes() == (tmp_path / "cli.map").read_bytes()
    other = json.loads(f["provenance"])
    other["columns"] = ["other_" + c for c in other["columns"]]
    with pytest.raises(ValueError, match="the map"):
        m.feed(dict(f, provenance=json.dumps(other)))
    assert len(m.edges) == len(topomap.Map.load(tmp_path / "py.map").edges)


def test_cold_map_is_the_file_topomap_map_writes(topomap_bin, cold, tmp_path):
    tables = [cold / "freiburg_seq1_cloudy1.csv", cold / "freiburg_seq2_cloudy1.csv"]
    topomap_bin("map", "-i", tables[0], "-i", tables[1], "-o", tmp_path / "cli.map")
    m = map_in_python(tables, tmp_path / "py.map")
    assert (tmp_path / "py.map").read_bytes() == (tmp_path / "cli.map").read_bytes()
    assert len(m) > 50

    # Map.load of the command's file gives the same arrays, and the JSON export the same numbers.
    loaded = topomap.Map.load(tmp_path / "cli.map")
    for name in ("positions", "c", "delta", "edges"):
        assert np.array_equal(getattr(loaded, name), getattr(m, name)), name
    assert (loaded.steps, loaded.last_visited, loaded.params) == (m.steps, m.last_visited, m.params)
    # Both record the table's columns as what made the features.
    assert loaded.provenance == m.provenance
    assert json.loads(m.provenance)["columns"][:2] == topomap.read_features(tables[0])["feature_names"][:2]
    exported = json.loads(topomap_bin("export", "--map", tmp_path / "cli.map", "--format", "json"))
    assert [n["node"] for n in exported["nodes"]] == list(range(len(m)))
    assert np.array_equal(np.array([n["position"] for n in exported["nodes"]]), m.positions)
    assert np.array_equal(np.array([n["c"] for n in exported["nodes"]], dtype=np.float32), m.c)
    assert np.array_equal(np.array(exported["edges"]), m.edges)


def localize_both(topomap_bin, map_path, queries_table, top, slope):
    out = json.loads(
        topomap_bin("localize", "--map", map_path, "--input", queries_table, "--top", top, "--slope", slope, "--json")
    )
    m = topomap.Map.load(map_path)
    ids, scores = m.localize(topomap.read_features(queries_table)["features"], top=top, slope=slope)
    want_ids = np.array([[t["node"] for t in q["top"]] for q in out["queries"]])
    want_scores = np.array([[t["activation"] for t in q["top"]] for q in out["queries"]], dtype=np.float32)
    assert np.array_equal(ids, want_ids)
    assert np.array_equal(scores, want_scores)


def test_synthetic_localize_equals_topomap_localize(topomap_bin, synthetic_table, tmp_path):
    topomap_bin("map", "-i", synthetic_table, "-o", tmp_path / "walk.map")
    localize_both(topomap_bin, tmp_path / "walk.map", synthetic_table, 5, 0.05)


def test_cold_localize_equals_topomap_localize(topomap_bin, cold, tmp_path):
    topomap_bin("map", "-i", cold / "freiburg_seq1_cloudy1.csv", "-o", tmp_path / "fr.map")
    localize_both(topomap_bin, tmp_path / "fr.map", cold / "freiburg_seq2_cloudy2.csv", 5, topomap.DEFAULT_SLOPE)


def random_weights_and_manifest(topomap_bin, paths, tmp_path):
    """`topomap weights random --seed 0` and a manifest placing `paths` 1 m apart, in tmp_path."""
    weights = tmp_path / "random.safetensors"
    topomap_bin("weights", "random", "--seed", "0", "-o", weights)
    manifest = tmp_path / "frames.csv"
    manifest.write_text("image,x,y\n" + "".join(f"{p},{k}.0,0.0\n" for k, p in enumerate(paths)))
    return weights, manifest


def test_random_extractor_features_equal_topomap_extract(topomap_bin, images, tmp_path):
    paths, pixels = images
    weights, manifest = random_weights_and_manifest(topomap_bin, paths, tmp_path)
    topomap_bin("extract", "--input", manifest, "--weights", weights, "-o", tmp_path / "frames.safetensors")
    want = topomap.read_features(tmp_path / "frames.safetensors")
    assert want["images"] == [p.name for p in paths]

    random = topomap.Extractor.random(seed=0)
    got = random.features(paths)
    assert got.shape == (3, 1024) and got.dtype == np.float32
    np.testing.assert_allclose(got, want["features"], rtol=0, atol=1e-5)
    # The same weights from the file, and the same images as pixel arrays (PNG is lossless), in any mix.
    from_file = topomap.Extractor(weights)
    assert np.array_equal(from_file.features([str(p) for p in paths]), got)
    assert np.array_equal(random.features(pixels), got)
    assert np.array_equal(random.features([pixels[0], paths[1], pixels[2]]), got)
    assert np.array_equal(random.features(np.stack([pixels[0], pixels[0]])), got[[0, 0]])
    assert random.features([]).shape == (0, 1024)
    assert (random.dim, random.weights, random.reference) == (1024, "random seed 0", False)
    assert random.precision == "fp32"
    # On a pool of its own of one or three threads, the same bits.
    for threads in [1, 3]:
        own = topomap.Extractor(weights, threads=threads)
        assert own.threads == threads
        assert np.array_equal(own.features(paths), got)
    for threads in [0, 257]:
        with pytest.raises(ValueError, match=f"threads={threads}: must be at least 1 and at most 256"):
            topomap.Extractor.random(threads=threads)


def test_bf16_extractor_equals_topomap_extract_precision_bf16_and_stays_close_to_fp32(topomap_bin, images, tmp_path):
    paths, _ = images
    weights, manifest = random_weights_and_manifest(topomap_bin, paths, tmp_path)
    out = tmp_path / "bf16.safetensors"
    topomap_bin("extract", "--input", manifest, "--weights", weights, "--precision", "bf16", "-o", out)
    want = topomap.read_features(out)
    bf16 = topomap.Extractor(weights, precision="bf16")
    assert bf16.precision == "bf16" and 'precision="bf16"' in repr(bf16)
    rounded = bf16.features(paths)
    assert np.array_equal(rounded, want["features"])
    assert '"precision":"bf16"' in want["provenance"]
    exact = topomap.Extractor(weights).features(paths)
    assert not np.array_equal(rounded, exact)
    cosine = (rounded * exact).sum(1) / np.linalg.norm(rounded, axis=1) / np.linalg.norm(exact, axis=1)
    assert (cosine >= 0.999).all(), cosine
    with pytest.raises(ValueError, match='unknown precision "fp16": expected fp32 or bf16'):
        topomap.Extractor.random(precision="fp16")
    with pytest.raises(ValueError, match="reference network"):
        topomap.Extractor(weights, reference=True, precision="bf16")


def test_efficientnet_lite0_extractor_equals_topomap_extract_and_its_backbone_is_checked(topomap_bin, images, tmp_path):
    paths, pixels = images
    _, manifest = random_weights_and_manifest(topomap_bin, paths, tmp_path)
    weights = tmp_path / "lite0.safetensors"
    topomap_bin("weights", "random", "--backbone", "efficientnet-lite0", "--seed", "2", "-o", weights)
    out = tmp_path / "lite0-frames.safetensors"
    topomap_bin("extract", "--input", manifest, "--weights", weights, "-o", out)
    want = topomap.read_features(out)
    assert '"backbone":"efficientnet-lite0"' in want["provenance"]

    from_file = topomap.Extractor(weights, backbone="efficientnet-lite0")
    random = topomap.Extractor.random(seed=2, backbone="efficientnet-lite0")
    for ex in (from_file, random):
        assert (ex.backbone, ex.dim) == ("efficientnet-lite0", 1280)
        got = ex.features(paths)
        assert got.shape == (3, 1280) and got.dtype == np.float32
        np.testing.assert_allclose(got, want["features"], rtol=0, atol=1e-5)
    assert np.array_equal(random.features(pixels), random.features(paths))
    assert 'backbone="efficientnet-lite0"' in repr(random)
    assert topomap.Extractor.random(seed=0).backbone == "googlenet"
    with pytest.raises(ValueError, match=r"lite0.safetensors hold efficientnet-lite0 weights, not googlenet's"):
        topomap.Extractor(weights, backbone="googlenet")
    with pytest.raises(ValueError, match='unknown backbone "resnet50": expected one of googlenet, efficientnet-lite0'):
        topomap.Extractor.random(backbone="resnet50")
    rounded = topomap.Extractor.random(seed=2, backbone="efficientnet-lite0", precision="bf16")
    assert rounded.precision == "bf16"
    a, b = rounded.features(pixels), random.features(pixels)
    cosines = (a * b).sum(1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    assert (cosines >= 0.999).all() and not np.array_equal(a, b), cosines
    bf16_out = tmp_path / "lite0-bf16.safetensors"
    topomap_bin("extract", "--input", manifest, "--weights", weights, "--precision", "bf16", "-o", bf16_out)
    bf16_file = topomap.read_features(bf16_out)
    assert '"precision":"bf16"' in bf16_file["provenance"]
    assert np.array_equal(bf16_file["features"], rounded.features(paths))


def test_place_model_is_the_file_topomap_train_places_writes(topomap_bin, synthetic_table, tmp_path):
    topomap_bin("train-places", "-i", synthetic_table, "--epochs", "60", "-o", tmp_path / "cli.model")
    f = topomap.read_features(synthetic_table)
    pm = topomap.PlaceModel.train(f["features"], f["labels"]["place"], epochs=60, provenance=f["provenance"])
    pm.save(tmp_path / "py.model")
    assert (tmp_path / "py.model").read_bytes() == (tmp_path / "cli.model").read_bytes()

    out = json.loads(topomap_bin("classify", "--input", synthetic_table, "--model", tmp_path / "cli.model", "--json"))
    assert pm.classes == out["classes"] == ["corridor", "office"]
    assert pm.predict(f["features"]) == [r["class"] for r in out["frames"]]
    want = np.array([r["probabilities"] for r in out["frames"]], dtype=np.float32)
    assert np.array_equal(pm.predict_proba(f["features"]), want)
    # A map's nodes, as `topomap classify --map`.
    topomap_bin("map", "-i", synthetic_table, "-o", tmp_path / "walk.map")
    out = json.loads(topomap_bin("classify", "--map", tmp_path / "walk.map", "--model", tmp_path / "cli.model", "--json"))
    assert pm.predict(topomap.Map.load(tmp_path / "walk.map").c) == [r["class"] for r in out["nodes"]]


def cli_defaults(topomap_bin, command):
    """`--flag` → its `[default: X]` in the command's --help."""
    text = topomap_bin(*command.split(), "--help")
    found = {}
    for flag, body in re.findall(r"--([a-z-]+)(?: <[A-Z]+>)?\n((?:\s{10,}.*\n?)+)", text):
        default = re.search(r"\[default: ([^\]]+)\]", " ".join(body.split()))
        if default:
            found[flag] = default.group(1)
    return found


def defaults(function):
    return {name: p.default for name, p in inspect.signature(function).parameters.items()}


def test_defaults_are_the_command_lines(topomap_bin):
    mapping = cli_defaults(topomap_bin, "map")
    m = defaults(topomap.Map)
    for flag, name in [("lambda", "lambda_"), ("alpha", "alpha"), ("tau", "tau"), ("gamma", "gamma"), ("beta", "beta")]:
        assert float(mapping[flag]) == m[name], flag
    assert (m["persistence"], m["habituation"]) == (True, True)
    assert topomap.Map().params == {
        "lambda": m["lambda_"], "alpha": m["alpha"], "tau": m["tau"], "gamma": m["gamma"], "beta": m["beta"],
        "persistence": True, "habituation": True,
    }

    localize = cli_defaults(topomap_bin, "localize")
    assert int(localize["top"]) == defaults(topomap.Map.localize)["top"]
    assert float(localize["slope"]) == topomap.DEFAULT_SLOPE == defaults(topomap.Map.localize)["slope"]

    train = cli_defaults(topomap_bin, "train-places")
    t = defaults(topomap.PlaceModel.train)
    for flag in ("epochs", "hidden", "seed"):
        assert int(train[flag]) == t[flag], flag
    assert float(train["lr"]) == t["lr"]
