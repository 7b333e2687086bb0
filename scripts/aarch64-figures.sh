#!/usr/bin/env bash
# Regenerates docs/aarch64.md: what was measured of the aarch64 build as scripts/aarch64.sh makes it, under
# qemu-user (not on a board): the stripped binary's size, the peak resident memory of `map`, and the
# instructions `extract` runs on NEON and on the portable loops. Every number on the page comes from a run
# below; the only hand-written text is the prose.
#
#   scripts/aarch64-figures.sh                   # everything
#   scripts/aarch64-figures.sh --skip-baseline   # not the instructions of the portable loops (the longest)
#
# Run as root on Debian 12, as scripts/aarch64.sh, which it calls to build (and which installs Debian's
# Rust, the cross linker and qemu-user). The inputs are made here: a demo world (its images are 320×240),
# and the first 30 images of one of its sequences scaled to 640×480. Instructions are counted from qemu's
# log of every block it runs (scripts/qemu-instructions.c), which makes emulation many times slower:
# minutes of a core for one image on NEON, several times that on the portable loops.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
export CARGO_TERM_COLOR=never
skip_baseline=0
case "${1:-}" in
    "") ;;
    --skip-baseline) skip_baseline=1 ;;
    *) echo "usage: scripts/aarch64-figures.sh [--skip-baseline]" >&2; exit 2 ;;
esac

scripts/aarch64.sh --build

# The tools of the measurements: GNU time (peak resident memory), libjpeg's djpeg and cjpeg (to scale
# the images), a C compiler (the instruction counter).
packages=(time libjpeg-turbo-progs gcc)
if ! dpkg -s "${packages[@]}" >/dev/null 2>&1; then
    apt-get update -q
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${packages[@]}"
fi

target=aarch64-unknown-linux-gnu
target_dir=${CARGO_TARGET_DIR:-target}
arm="$target_dir/$target/release/topomap"
qemu=qemu-aarch64-static
# As scripts/aarch64.sh: `max`, with every extension qemu implements.
cpu=max
host="$target_dir/debug/topomap"
# (rustup's rustc for the host, as scripts/aarch64.sh builds it.)
[ -x "$host" ] || cargo build -p topomap-cli --bin topomap

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
start=$SECONDS
"$host" -q demo --frames 90 --seed 3 --write-world "$work/world" --world-only
"$host" -q weights random --seed 0 -o "$work/weights.safetensors"
first=$(ls -d "$work"/world/*/ | head -1)

# sequence DIR N [SCALE]: a COLD sequence folder of the first N images of the world's first sequence
# (its localization list names them all: the images it lists and the folder has not are left out),
# each image scaled SCALE times in both directions (nearest neighbour).
sequence() {
    mkdir -p "$1/std_cam"
    cp -r "$first/localization" "$1/"
    ls "$first/std_cam" | head -"$2" | while read -r image; do
        if [ "${3:-1}" = 1 ]; then
            cp "$first/std_cam/$image" "$1/std_cam/"
        else
            djpeg -pnm "$first/std_cam/$image" | python3 -c '
import re, sys
data, scale = sys.stdin.buffer.read(), int(sys.argv[1])
# A binary PPM (P6): magic, width, height, maximum, one white space, then the pixels.
header = re.match(rb"P6\s+(\d+)\s+(\d+)\s+255\s", data)
width, height = int(header[1]), int(header[2])
pixels = data[header.end() :]
out = sys.stdout.buffer
out.write(b"P6\n%d %d\n255\n" % (width * scale, height * scale))
for y in range(height):
    row = pixels[3 * width * y : 3 * width * (y + 1)]
    row = b"".join(row[3 * x : 3 * x + 3] * scale for x in range(width))
    out.write(row * scale)
' "$3" | cjpeg -quality 90 >"$1/std_cam/$image"
        fi
    done
    [ "$(ls "$1/std_cam" | wc -l)" = "$2" ] || { echo "aarch64-figures: $1: not $2 images" >&2; exit 1; }
}
sequence "$work/one" 1
sequence "$work/three" 3
sequence "$work/large" 30 2
# dimensions JPEG: its width×height, from its start-of-frame segment.
dimensions() {
    python3 -c 'import struct, sys
data = open(sys.argv[1], "rb").read()
i = 2
while data[i + 1] not in (0xC0, 0xC1, 0xC2):
    i += 2 + int.from_bytes(data[i + 2 : i + 4], "big")
height, width = struct.unpack(">HH", data[i + 5 : i + 9])
print(f"{width}×{height}")' "$1"
}
small=$(dimensions "$(ls -d "$work"/one/std_cam/* | head -1)")
size=$(dimensions "$(ls -d "$work"/large/std_cam/* | head -1)")
echo "aarch64-figures: inputs made in $((SECONDS - start)) s" >&2

aarch64-linux-gnu-strip -o "$work/topomap.stripped" "$arm"
binary_mb=$(stat -c %s "$work/topomap.stripped" | awk '{printf "%.1f", $1 / 1e6}')

# Peak resident memory of qemu and the program it runs (GNU time's maximum resident set size, in KiB).
start=$SECONDS
/usr/bin/time -f %M -o "$work/rss" "$qemu" -cpu "$cpu" "$arm" -q map --input "$work/large" \
    --weights "$work/weights.safetensors" --output "$work/large.map" --threads 2
rss_mib=$(awk '{printf "%.0f", $1 / 1024}' "$work/rss")
echo "aarch64-figures: map on 30 images of $size, peak $rss_mib MiB, in $((SECONDS - start)) s" >&2

cc -O2 -o "$work/qemu-instructions" scripts/qemu-instructions.c
# count NAME LEVEL SEQUENCE: the guest instructions of `extract --threads 1` on SEQUENCE, the network
# capped at LEVEL, counted from qemu's log of the blocks it translates and runs (through a FIFO: the log
# of a run is tens of gigabytes), into $work/NAME.count; the features into $work/NAME.safetensors.
count() {
    local fifo="$work/$1.log" begin=$SECONDS
    mkfifo "$fifo"
    "$work/qemu-instructions" <"$fifo" >"$work/$1.out" &
    local counter=$!
    TOPOMAP_MAX_ISA=$2 "$qemu" -cpu "$cpu" -d in_asm,exec,nochain -D "$fifo" "$arm" -q extract \
        --input "$3" --weights "$work/weights.safetensors" --output "$work/$1.safetensors" --threads 1
    wait "$counter"
    echo "aarch64-figures: $2 on $(ls "$3/std_cam" | wc -l) images: $(cat "$work/$1.out"), in $((SECONDS - begin)) s" >&2
    # "N instructions in B blocks (U blocks unknown)": a block whose translation was not seen is
    # counted as none, so the count is only good if there are none.
    local instructions unknown
    read -r instructions _ _ _ _ unknown _ <"$work/$1.out"
    [ "$unknown" = "(0" ] || { echo "aarch64-figures: blocks of unknown length: $(cat "$work/$1.out")" >&2; exit 1; }
    echo "$instructions" >"$work/$1.count"
}
# The counts are of one thread each, and independent: they run side by side.
start=$SECONDS
pids=()
count neon_one neon "$work/one" & pids+=($!)
count neon_three neon "$work/three" & pids+=($!)
if [ "$skip_baseline" = 1 ]; then
    # The features of the portable loops only, in plain emulation.
    TOPOMAP_MAX_ISA=baseline "$qemu" -cpu "$cpu" "$arm" -q extract --input "$work/one" \
        --weights "$work/weights.safetensors" --output "$work/baseline_one.safetensors" --threads 1
else
    count baseline_one baseline "$work/one" & pids+=($!)
fi
for pid in "${pids[@]}"; do wait "$pid"; done
echo "aarch64-figures: instructions counted in $((SECONDS - start)) s" >&2
billions() { awk -v n="$1" 'BEGIN { printf "%.2f", n / 1e9 }'; }
neon_one=$(cat "$work/neon_one.count")
neon_three=$(cat "$work/neon_three.count")
further=$(billions $(((neon_three - neon_one) / 2)))
if [ "$skip_baseline" = 1 ]; then
    baseline='not measured in this run (`--skip-baseline`: the longest count)'
else
    baseline="$(billions "$(cat "$work/baseline_one.count")") billion"
fi

# The features of the two levels, as scripts/aarch64.sh holds the two architectures': per row,
# max |neon - baseline| / max |baseline|, the worst row.
read -r _ worst < <(python3 scripts/features_agreement.py "$work/neon_one.safetensors" "$work/baseline_one.safetensors")
agreement=$(python3 -c 'import sys; print(f"{float(sys.argv[1]):.0e}".replace("e-0", "e-"))' "$worst")

qemu_version=$("$qemu" --version | head -1)
rustc_version=$(/usr/bin/rustc --version | cut -d" " -f1-2)
page=$(mktemp docs/aarch64.md.XXXXXX)
cat >"$page" <<EOF
# The aarch64 build, measured under emulation

Generated by \`scripts/aarch64-figures.sh\`; do not edit by hand. What was measured of the aarch64 build as
\`scripts/aarch64.sh\` makes it (Debian's Rust, linked statically), run under qemu-user, not on a board:

- compiler: $rustc_version
- emulator: $qemu_version, emulating its \`$cpu\` CPU
- inputs, made by the x86-64 binary: the world of \`topomap demo --frames 90 --seed 3 --write-world DIR
  --world-only\`, whose images are $small, and random GoogLeNet weights (\`topomap weights random --seed 0\`);
  \`extract\` reads the first images of one of its sequences (a COLD sequence folder), \`map\` its first 30
  scaled to $size (nearest neighbour)

| | |
|---|---|
| the \`topomap\` binary, stripped (static) | $binary_mb MB |
| peak resident memory of \`map --threads 2\` on 30 images of $size, emulator included | $rss_mib MiB |
| instructions of \`extract --threads 1\` on one $small image, loading the weights included: NEON | $(billions "$neon_one") billion |
| the same on the portable loops (\`TOPOMAP_MAX_ISA=baseline\`, which the compiler vectorizes itself) | $baseline |
| instructions of each further image, NEON (three images less one, halved) | $further billion |
| the features of the two levels, worst row, max \|neon − baseline\| / max \|baseline\| | $agreement |

The peak resident memory is GNU time's maximum resident set size of \`qemu-aarch64-static\`. The instructions
are counted from qemu's log of the blocks it runs (\`-d in_asm,exec,nochain\`: each block executed, times the
instructions its translation lists), by \`scripts/qemu-instructions.c\`. A count of instructions is not a time:
a board's speed is not measured here.

To regenerate this page (as root on Debian 12: it installs what is missing; the instruction counts make it
take many minutes):

\`\`\`sh
scripts/aarch64-figures.sh
\`\`\`
EOF
chmod 644 "$page"
mv "$page" docs/aarch64.md
echo "aarch64-figures: wrote docs/aarch64.md" >&2
