#!/usr/bin/env bash
# Builds topomap for aarch64 (64-bit ARM: Jetson, Raspberry Pi 5, Graviton) with Debian's Rust and
# cross linker, and runs it under qemu-user: the test binaries of the crates with architecture-
# specific or numerically delicate code, then `extract` and `map` on a small recording, whose
# features are held to those of the x86-64 binary. Run as root on Debian 12 (it installs what is
# missing); `.ci/run` calls it.
#
#   scripts/aarch64.sh            # everything
#   scripts/aarch64.sh --build    # only build (the tests, and the topomap binary)
#
# The binaries are linked statically (+crt-static): Debian's qemu-user 7.2 hangs in pthread_create
# and join in dynamically linked aarch64 programs, and every test harness starts threads.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TERM_COLOR=never

packages=(rustc-web cargo-web libstd-rust-web-dev:arm64 gcc-aarch64-linux-gnu qemu-user-static)
if ! dpkg -s "${packages[@]}" >/dev/null 2>&1; then
    dpkg --print-foreign-architectures | grep -qx arm64 || dpkg --add-architecture arm64
    apt-get update -q
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${packages[@]}"
fi

# Debian's cargo and rustc (they install beside rustup's, which has no aarch64 standard library).
cargo=/usr/bin/cargo
export RUSTC=/usr/bin/rustc RUSTDOC=/usr/bin/rustdoc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUSTFLAGS="-C target-feature=+crt-static -D warnings"
target=aarch64-unknown-linux-gnu
target_dir=${CARGO_TARGET_DIR:-target}
qemu=qemu-aarch64-static
# The emulated CPU: `max` has every extension qemu implements, BF16 (FEAT_BF16) among them, so that
# `--precision bf16` runs on the `bfdot` kernel; a Neoverse N1 has no BF16, so there the tests of
# that kernel say they are skipped.
cpu=max

# The crates whose tests run emulated: image decoding, the network and its kernels, the mapper's maths,
# the readers of robot recordings (byte order, decompression), the files, the facade's pipeline.
crates=(topomap-decode topomap-model topomap-mapper topomap-robot topomap-io topomap)
# The model's integration tests, less `fast` and `bf16` (the whole network at several batch sizes
# and thread counts, or on six images: minutes each, emulated); `fast`'s two tests below run the
# network once on each kernel level instead. (The model's library tests hold the bf16 network on
# the `bfdot` kernel to f32's; `bf16` runs on it too, in minutes: build it with `--test bf16` and
# run it under `qemu-aarch64-static -cpu max`.)
model_tests=(parity preprocess max_pool jpeg_parity)

# The mapper's equations and invariants.
mapper_tests=(equations finite localize properties)

build_json=$(mktemp)
trap 'rm -f "$build_json"' EXIT
package_args=()
for crate in "${crates[@]}"; do package_args+=(-p "$crate"); done
# One build: the `topomap` binary comes with the command-line crate's `help` test, which needs it,
# so that the binary and the tests share one resolution of the dependencies' features (a separate
# `cargo build` of the binary would compile most of them a second time).
start=$SECONDS
"$cargo" test --release --no-run --target "$target" "${package_args[@]}" --lib \
    $(for t in "${model_tests[@]}" fast "${mapper_tests[@]}"; do echo "--test $t"; done) \
    --test robot --test robot_props --test pipeline -p topomap-cli --test help \
    --message-format=json-render-diagnostics >"$build_json"
echo "aarch64: built in $((SECONDS - start)) s" >&2
[ "${1:-}" = --build ] && exit 0

# The test executables cargo just built, as "crate-name:kind:path" lines.
executables=$(python3 - "$build_json" <<'EOF'
import json, sys
for line in open(sys.argv[1]):
    m = json.loads(line)
    # The command line's tests start the binary, which qemu-user would not follow into (the binary
    # runs end to end below); they are built only for it.
    cli = m.get("manifest_path", "").endswith("/cli/Cargo.toml")
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["profile"]["test"] and not cli:
        print(f'{m["target"]["name"]}:{",".join(m["target"]["kind"])}:{m["executable"]}')
EOF
)

run() {
    echo "aarch64 ($cpu): $*" >&2
    (cd "$1" && shift && TOPOMAP_TEST_TIMEOUT= "$qemu" -cpu "$cpu" "$@")
}

start=$SECONDS
while IFS=: read -r name kind path; do
    skip=()
    case "$name:$kind" in
        topomap_model:lib) dir=model ;;
        topomap_mapper:lib | equations:test | finite:test | localize:test | properties:test) dir=mapper ;;
        # Less the whole network against the reference (minutes, emulated): `fast` below does that.
        topomap_io:lib)
            dir=io
            skip=(--skip features::tests::the_fast_path_is_the_default_and_agrees_with_the_reference)
            ;;
        topomap:lib) dir=topomap ;;
        topomap_decode:lib) dir=decode ;;
        topomap_robot:lib | robot:test | robot_props:test) dir=robot ;;
        pipeline:test) dir=topomap ;;
        fast:test) continue ;;
        *) dir=model ;;
    esac
    run "$dir" "$path" -q "${skip[@]}"
done <<<"$executables"

# The network on every kernel level of the architecture: NEON and the portable loops, each held
# to the reference network and torchvision's fixture at batch 1.
fast=$(grep '^fast:' <<<"$executables" | cut -d: -f3)
for level in neon baseline; do
    TOPOMAP_MAX_ISA=$level run model "$fast" -q --exact batch_1_one_thread_matches_reference_and_torchvision
done
# On a CPU without BF16 the `bfdot` kernel's tests say they are skipped, and bf16 pairs run on the
# portable kernel, held to the same definition.
model_lib=$(grep '^topomap_model:lib:' <<<"$executables" | cut -d: -f3)
cpu=neoverse-n1 run model "$model_lib" -q --nocapture fast::gemm::
echo "aarch64: the tests passed under qemu in $((SECONDS - start)) s" >&2

# End to end: a small recording extracted and mapped by the aarch64 binary, the features held to
# the x86-64 binary's (the same network to float rounding: the kernels sum in other orders), the maps'
# nodes and edges the same (they follow the positions).
host="$target_dir/debug/topomap"
# (rustup's rustc for the host: Debian's would compile every dependency again.)
[ -x "$host" ] || env -u RUSTC -u RUSTDOC cargo build -p topomap-cli --bin topomap
arm="$target_dir/$target/release/topomap"
work=$(mktemp -d)
trap 'rm -f "$build_json"; rm -rf "$work"' EXIT
"$host" -q demo --frames 90 --seed 3 --write-world "$work/world" --world-only
"$host" -q weights random --seed 0 -o "$work/weights.safetensors"
# The first 6 images of one of its sequences (each image is seconds of emulated network).
sequence="$work/sequence"
first=$(ls -d "$work"/world/*/ | head -1)
mkdir -p "$sequence/std_cam"
cp -r "$first/localization" "$sequence/"
ls "$first/std_cam" | head -6 | while read -r image; do cp "$first/std_cam/$image" "$sequence/std_cam/"; done
"$host" -q extract --input "$sequence" --weights "$work/weights.safetensors" --output "$work/x86.safetensors"
"$host" -q map --input "$work/x86.safetensors" --output "$work/x86.map"
run . "$arm" -q extract --input "$sequence" --weights "$work/weights.safetensors" \
    --output "$work/arm.safetensors" --threads 2
run . "$arm" -q map --input "$work/arm.safetensors" --output "$work/arm.map"
for side in x86 arm; do "$host" -q export --map "$work/$side.map" >"$work/$side.json"; done
# Per row, max |arm - x86| / max |x86|, the worst row (the fast path's parity norm).
read -r images err < <(python3 scripts/features_agreement.py "$work/arm.safetensors" "$work/x86.safetensors")
python3 - "$work" "$images" "$err" <<'EOF'
import json, sys

work, images, err = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
print(f"aarch64: {images} images, features within {err:.1e} of x86-64's (worst row, relative)")
assert err < 1e-4, err
maps = [json.load(open(f"{work}/{side}.json")) for side in ("arm", "x86")]
nodes = [[n["position"] for n in m["nodes"]] for m in maps]
assert nodes[0] == nodes[1] and maps[0]["edges"] == maps[1]["edges"], "the maps differ"
print(f"aarch64: the same map, {len(nodes[0])} nodes")
EOF
