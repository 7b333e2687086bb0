#!/usr/bin/env bash
# Runs the fuzz targets one after another, each for a bounded time (the machine's cores are shared).
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET…]     # default: 60 s each, all fourteen targets
#
# Needs the nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`). Each target starts from the
# committed seeds (fuzz/seeds/T) and crashers (fuzz/regressions/T) and grows a working corpus in fuzz/corpus/T
# (not committed). A crash, a hang (> 5 s), an RSS above 512 MB or a heap larger than the reader's bound
# (fuzz/src/readers.rs) stops the run with the input saved in fuzz/artifacts/T; add it to fuzz/regressions/T
# with a test in tests/fuzz_regressions.rs once fixed.
set -euo pipefail

seconds=${1:-60}
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    targets=(pth mapfile features table cold_name places_lst ros1_bag mcap mcap_prefix tum_trajectory kitti_poses
             asl_csv euroc_list raw_image)
fi

cd "$(dirname "$0")/../fuzz"
cargo +nightly fuzz build
for t in "${targets[@]}"; do
    mkdir -p "corpus/$t"
    dirs=("corpus/$t" "seeds/$t")
    if [ -d "regressions/$t" ]; then
        dirs+=("regressions/$t")
    fi
    echo "== $t: ${seconds}s" >&2
    cargo +nightly fuzz run "$t" "${dirs[@]}" -- \
        -max_total_time="$seconds" -rss_limit_mb=512 -malloc_limit_mb=64 -timeout=5 -print_final_stats=1
done
