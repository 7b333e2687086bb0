# Writes the decompression bombs of fuzz/regressions/mcap and fuzz/regressions/ros1_bag (needs the zstd tool):
#   cd fuzz/regressions && python3 make_bombs.py
import bz2, struct, subprocess
N = 400 << 20  # zeros: past the readers' 320 MiB chunk limit
z = subprocess.run("head -c %d /dev/zero | zstd -3 -c" % N, shell=True, capture_output=True, check=True).stdout
comp = bz2.BZ2Compressor(9)
parts = [comp.compress(b"\0" * (1 << 20)) for _ in range(N >> 20)]
b = b"".join(parts) + comp.flush()
def rec(op, body): return bytes([op]) + struct.pack("<Q", len(body)) + body
def s(x): return struct.pack("<I", len(x)) + x
def mcap(declared):
    m = b"\x89MCAP0\r\n" + rec(1, s(b"ros2") + s(b"topomap test"))
    m += rec(6, struct.pack("<QQQI", 0, 0, declared, 0) + s(b"zstd") + struct.pack("<Q", len(z)) + z)
    m += rec(0x0F, struct.pack("<I", 0)) + rec(2, struct.pack("<QQI", 0, 0, 0)) + b"\x89MCAP0\r\n"
    return m
def ros1_rec(fields, data):
    h = b"".join(struct.pack("<I", len(k) + 1 + len(v)) + k + b"=" + v for k, v in fields)
    return struct.pack("<I", len(h)) + h + struct.pack("<I", len(data)) + data
def ros1(declared):
    out = b"#ROSBAG V2.0\n"
    out += ros1_rec([(b"op", b"\x03"), (b"index_pos", struct.pack("<Q", 0)), (b"conn_count", struct.pack("<I", 0)), (b"chunk_count", struct.pack("<I", 0))], b" " * 16)
    out += ros1_rec([(b"op", b"\x05"), (b"compression", b"bz2"), (b"size", struct.pack("<I", declared))], b)
    return out
open("mcap/zstd-chunk-of-400mib.mcap", "wb").write(mcap(N))
open("mcap/zstd-chunk-understated.mcap", "wb").write(mcap(1 << 20))
open("ros1_bag/bz2-chunk-of-400mib.bag", "wb").write(ros1(N))
open("ros1_bag/bz2-chunk-understated.bag", "wb").write(ros1(1 << 20))
