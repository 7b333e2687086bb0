"""Shared fixtures: the repository, the COLD tables beside it, the `topomap` binary, small generated inputs.

The binary is the one cargo built: `TOPOMAP_BIN` names it (`.ci/run` sets it); otherwise the release or debug
build under the repository's `target/` is used. Tests that need it, or the COLD data in `../shared/data/cold`
(beside the repository), are skipped with the reason when it is missing.
"""

import os
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
COLD = REPO.parent / "shared" / "data" / "cold"


def _binary():
    named = os.environ.get("TOPOMAP_BIN")
    if named:
        return Path(named) if Path(named).is_file() else None
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    for profile in ("release", "debug"):
        candidate = target / profile / "topomap"
        if candidate.is_file():
            return candidate
    return None


@pytest.fixture(scope="session")
def topomap_bin():
    """Runs the `topomap` binary: `topomap_bin("map", "-i", ...)` returns its stdout, failing on a non-zero exit."""
    binary = _binary()
    if binary is None:
        pytest.skip("needs the topomap binary: set TOPOMAP_BIN, or build it with `cargo build --release`")

    def run(*args, expect_failure=False):
        done = subprocess.run(
            [str(binary), "--quiet", *map(str, args)],
            capture_output=True,
            text=True,
            stdin=subprocess.DEVNULL,
        )
        if expect_failure:
            assert done.returncode != 0, f"topomap {' '.join(map(str, args))} succeeded"
            return done.stderr
        assert done.returncode == 0, f"topomap {' '.join(map(str, args))} failed:\n{done.stderr}"
        return done.stdout

    return run


@pytest.fixture(scope="session")
def cold():
    """The COLD feature tables (18 object scores per frame), or a skip."""
    if not (COLD / "freiburg_seq1_cloudy1.csv").is_file():
        pytest.skip(f"needs the COLD tables in ../shared/data/cold (looked in {COLD})")
    return COLD


def cli_error(stderr):
    """The message of a failed command: its one `topomap: ...` line, without the prefix."""
    lines = [line for line in stderr.splitlines() if line.startswith("topomap: ")]
    assert len(lines) == 1, stderr
    return lines[0][len("topomap: ") :]


def write_table(path, positions, features, labels=None):
    """A feature table as `topomap map` reads it: x, y, an optional `place` column, then the features."""
    columns = ["x", "y"] + (["place"] if labels is not None else []) + [f"f{i}" for i in range(features.shape[1])]
    rows = [",".join(columns)]
    for k in range(len(positions)):
        cells = [repr(float(v)) for v in positions[k]]
        if labels is not None:
            cells.append(labels[k])
        # repr of the float32 value: the shortest decimal that reads back to the same float32.
        cells += [repr(float(v)) for v in features[k]]
        rows.append(",".join(cells))
    Path(path).write_text("\n".join(rows) + "\n")


@pytest.fixture(scope="session")
def synthetic_table(tmp_path_factory):
    """A 300-frame feature table of a robot walking a loop twice, 8-d features, two place labels."""
    rng = np.random.default_rng(7)
    t = np.linspace(0, 4 * np.pi, 300)
    positions = np.stack([3 * np.cos(t), 2 * np.sin(t)], axis=1) + rng.normal(0, 0.05, (300, 2))
    features = (np.abs(np.sin(t))[:, None] * np.arange(1, 9) + rng.normal(0, 0.3, (300, 8))).astype(np.float32)
    labels = ["corridor" if np.cos(s) > 0 else "office" for s in t]
    path = tmp_path_factory.mktemp("table") / "walk.csv"
    write_table(path, positions, features, labels)
    return path


def png_bytes(rgb):
    """An 8-bit RGB PNG of an H×W×3 uint8 array (no compression library beyond zlib)."""
    h, w, _ = rgb.shape

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    raw = b"".join(b"\x00" + rgb[y].tobytes() for y in range(h))
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    return png + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


def write_png(path, rgb):
    """`png_bytes` of `rgb`, written to `path`."""
    Path(path).write_bytes(png_bytes(rgb))


@pytest.fixture(scope="session")
def images(tmp_path_factory):
    """Three PNG frames of different sizes (shaded rooms with boxes) and their pixels."""
    folder = tmp_path_factory.mktemp("images")
    rng = np.random.default_rng(3)
    paths, pixels = [], []
    for k, (h, w) in enumerate([(240, 320), (180, 200), (300, 260)]):
        y, x = np.mgrid[0:h, 0:w]
        img = np.stack([x * 255 // w, y * 255 // h, (x + y + 40 * k) % 256], axis=2).astype(np.uint8)
        for _ in range(4):
            y0, x0 = rng.integers(0, h // 2), rng.integers(0, w // 2)
            img[y0 : y0 + h // 4, x0 : x0 + w // 4] = rng.integers(0, 256, 3)
        path = folder / f"frame{k}.png"
        write_png(path, img)
        paths.append(path)
        pixels.append(img)
    return paths, pixels
