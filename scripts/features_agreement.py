"""How far apart two feature files of `topomap extract` are: per row, max |a - b| / max |b|, the worst row (the
fast path's parity norm), printed after the number of rows. Both files must hold the same number of rows, at least one.

    python3 scripts/features_agreement.py A.safetensors B.safetensors
"""
import json
import struct
import sys


def features(path):
    """The `features` tensor of a safetensors file, as rows of floats."""
    data = open(path, "rb").read()
    n = struct.unpack("<Q", data[:8])[0]
    t = json.loads(data[8 : 8 + n])["features"]
    start, end = t["data_offsets"]
    raw = data[8 + n + start : 8 + n + end]
    values = struct.unpack(f"<{len(raw) // 4}f", raw)
    width = t["shape"][1]
    return [values[i : i + width] for i in range(0, len(values), width)]


a, b = features(sys.argv[1]), features(sys.argv[2])
assert len(a) == len(b) > 0, (len(a), len(b))
worst = max(max(abs(x - y) for x, y in zip(r, s)) / max(abs(y) for y in s) for r, s in zip(a, b))
print(len(a), worst)
