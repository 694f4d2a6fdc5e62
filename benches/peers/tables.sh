#!/usr/bin/env bash
# The README's merged results tables, measured in one sitting: relpose (with its ablations)
# and every peer on the 300 synthetic test pairs and on the 7scenes-dev pairs, and their figures.
#
#   benches/peers/tables.sh OUT      (from the repository root; about 2 hours on 2 cores)
#
# Needs target/release/relpose, data/synth64 + data/pairs64.json (README: synthetic rooms),
# ../shared/data/7scenes-dev, and the peers' environment (benches/peers/README.md). Every
# step resumes or is skipped when its output exists, so a rerun continues.
set -euo pipefail
out=${1:?usage: tables.sh OUT}
relpose=${RELPOSE:-target/release/relpose}
python="env LD_LIBRARY_PATH=${PEERS_LIB:-peers-lib} ${PEERS_PYTHON:-peers-env/bin/python}"
mkdir -p "$out/synth" "$out/real"

# Synthetic: relpose and its ablations, then the peers on the same observed faces.
[ -e "$out/synth/ours.jsonl" ] || "$relpose" eval align data/pairs64.json --data data/synth64 \
    --ablations --json "$out/synth/ours-rows.json" --results "$out/synth/ours.jsonl"
[ -e "$out/synth/export/pairs.jsonl" ] || "$relpose" eval export data/pairs64.json \
    --data data/synth64 --out "$out/synth/export"
$python benches/peers/peers.py "$out/synth/export" --out "$out/synth/peers.jsonl"

# Real frames: relpose through batch, the peers on the frames at full resolution.
[ -e "$out/real/pairs.jsonl" ] || "$relpose" pairs ../shared/data/7scenes-dev --out "$out/real/pairs.jsonl"
"$relpose" batch "$out/real/pairs.jsonl" --out "$out/real/ours.jsonl"
[ -e "$out/real/export/pairs.jsonl" ] || "$relpose" eval export "$out/real/pairs.jsonl" \
    --out "$out/real/export"
$python benches/peers/peers.py "$out/real/export" --out "$out/real/peers.jsonl"

for set in synth real; do
    "$relpose" eval merge "$out/$set/ours.jsonl" "$out/$set/peers.jsonl" \
        --json "$out/$set/merged.json" --markdown > "$out/$set/merged.md"
    "$relpose" eval merge "$out/$set/ours.jsonl" "$out/$set/peers.jsonl" \
        --markdown --summary > "$out/$set/summary.md"
    "$relpose" eval plot "$out/$set/ours.jsonl" "$out/$set/peers.jsonl" --out "$out/$set/figures"
done
echo "tables: $out/{synth,real}/{merged,summary}.md; figures: $out/{synth,real}/figures/"
