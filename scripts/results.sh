#!/usr/bin/env bash
# Regenerates docs/results.md: this project's numbers for the paper's experiments (Section IV) on the COLD
# tables in ../shared/data/cold, beside the paper's where they are known.
#
#   scripts/results.sh [DATA]        (DATA defaults to ../shared/data/cold, relative to the repository)
#
# Builds the release binary, runs every experiment with --json into docs/results/<experiment>.json, and renders
# them with `topomap eval render`. Every number on the page comes from those reports or from the data; the only
# hand-written text is the prose below. The experiments' settings (runs, seeds, ranges) are the EXPERIMENTS lines.
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
data=${1:-../shared/data/cold}
[ -d "$data" ] || { echo "results.sh: $data: no such folder" >&2; exit 2; }
# As given (relative to the repository by default), so that the page and the reports name no machine's paths;
# places-over-time runs inside docs/ (so that its report links the figure relative to the page) and reads it
# from there.
case "$data" in
  /*) docs_data=$data ;;
  *) docs_data=../$data ;;
esac

cargo build --release --quiet -p topomap-cli
bin=${CARGO_TARGET_DIR:-$root/target}/release/topomap

out=docs/results
mkdir -p "$out"

# One line per experiment: its name (the report's file name) and its arguments after `topomap eval`.
# The τ range of tune is the paper's [1, 100] (Table I) scaled to these features: their squared distances are mostly
# below 1 (see the prose), so [1, 100] would make habituation block nearly every update.
EXPERIMENTS=(
  "topology|topology --data $data --runs 10 --seed 0"
  "localization|localization --data $data --runs 10 --seed 0 --ir 0,20,40"
  "places|places --data $data --runs 10 --seed 0"
  "rooms|rooms --data $data --runs 10 --seed 0"
  "tune|tune --data $data --samples 32 --seed 0 --objective localization-top1 --tau 0.001:1"
)

reports=()
for line in "${EXPERIMENTS[@]}"; do
  name=${line%%|*}
  args=${line#*|}
  echo "results.sh: topomap eval $args" >&2
  # shellcheck disable=SC2086 # the arguments are meant to split
  "$bin" --quiet eval $args --json > "$out/$name.json.tmp"
  mv "$out/$name.json.tmp" "$out/$name.json"
  reports+=("$out/$name.json")
done

# Fig. 4: run inside docs/ so that the report (and the page) link the figure as results/fig4.svg.
echo "results.sh: topomap eval places-over-time --data $data --runs 10 --seed 0 --plot results/fig4.svg" >&2
(cd docs && "$bin" --quiet eval places-over-time --data "$docs_data" --runs 10 --seed 0 --plot results/fig4.svg --json) \
  > "$out/places-over-time.json.tmp"
mv "$out/places-over-time.json.tmp" "$out/places-over-time.json"
reports+=("$out/places-over-time.json")

# Objects needs GoogLeNet's 1024-d features: on these tables the command refuses, and the page quotes it.
set +e
objects_message=$("$bin" --quiet eval objects --data "$data" --json 2>&1 >/dev/null)
objects_code=$?
set -e
if [ "$objects_code" -ne 2 ]; then
  echo "results.sh: expected eval objects to refuse the 18-d tables (exit 2), got exit $objects_code" >&2
  exit 1
fi

# Facts about the features, computed from the data: their columns, and the share of frames whose scores are
# all zero (scores under 0.2 were zeroed by the dataset's authors).
first=$(ls "$data"/*.csv | head -n 1)
columns=$(head -n 1 "$first" | tr ',' '\n' | grep -v -x -E 'frame|image|x|y|z|t|room|place|label' | paste -sd, - | sed 's/,/, /g')
zero_share=$(awk -F, 'FNR == 1 { for (i = 1; i <= NF; i++) meta[i] = ($i ~ /^(frame|image|x|y|z|t|room|place|label)$/); next }
  { zero = 1; for (i = 1; i <= NF; i++) if (!meta[i] && $i + 0 != 0) zero = 0; n++; zeros += zero }
  END { printf "%.1f %% of %d", 100 * zeros / n, n }' "$data"/*.csv)

page=docs/results.md
{
  cat <<EOF
# Results: the paper's experiments on the COLD tables

Every number below comes from the reports of \`topomap eval … --json\` in \`docs/results/\`, rendered by
\`topomap eval render\` beside the paper's published values (Sousa & Bassani, Section IV).

## Which features

The paper builds its maps from GoogLeNet's 1024-d pooled features of the COLD camera images. The images are not
available here: the tables in \`$data\` carry, per frame, the position, the room and place labels, and the object
scores that the dataset's authors computed with a pre-trained CNN in earlier work (scores under 0.2 set to 0).
These scores are the features of every map below: columns $columns.

What that changes:

- **Topology** is unaffected: where nodes go depends on the positions and λ only.
- **Localization** has much less to go on: the scores of $zero_share frames are all zero, so most views of
  different places are the same vector and no distance can tell them apart. The numbers measure the method on
  these features, not what it reaches with GoogLeNet's.
- **Parameters**: τ is a threshold on squared feature distances, whose scale depends on the features; the
  paper's τ range (Table I) is for GoogLeNet features, so the search uses its own range (shown in its section). The other
  experiments use this implementation's defaults (listed in each section), not tuned values.
- **Places and rooms**: the MLP learns place and room categories from the same 18 scores; many frames of
  different rooms share a vector (all zeros, above all), so its accuracy on images is capped well below the
  paper's, and the nodes' accuracy with it. Compare PM with IMAGES rather than with the paper's absolute values.
- **Objects** reads object classes through GoogLeNet's own classification layer and so needs its 1024-d
  features and weights; on these tables the command refuses:

  > \`$objects_message\`

EOF
  "$bin" --quiet eval render "${reports[@]}"
} > "$page.tmp"
mv "$page.tmp" "$page"
echo "results.sh: wrote $page" >&2
