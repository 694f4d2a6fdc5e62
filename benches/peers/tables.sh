#!/usr/bin/env bash
# The README's merged results tables, measured in one sitting: relpose (with its ablations)
# and every peer on the 300 synthetic test pairs, on the 7scenes-dev pairs (the real test set)
# and on the tum-rpy-val pairs (the real validation set, which the sensor model's choices were
# fitted on), and their figures.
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
mkdir -p "$out/synth" "$out/real" "$out/tum"

# Synthetic: relpose and its ablations, then the peers on the same observed faces.
[ -e "$out/synth/ours.jsonl" ] || "$relpose" eval align data/pairs64.json --data data/synth64 \
    --ablations --json "$out/synth/ours-rows.json" --results "$out/synth/ours.jsonl"
[ -e "$out/synth/export/pairs.jsonl" ] || "$relpose" eval export data/pairs64.json \
    --data data/synth64 --out "$out/synth/export"
$python benches/peers/peers.py "$out/synth/export" --out "$out/synth/peers.jsonl"

# Real frames: relpose through batch (and without its geometric hypotheses), the peers on the
# frames at full resolution. The TUM frames with TUM's calibration of freiburg1's colour camera.
[ -e "$out/real/pairs.jsonl" ] || "$relpose" pairs ../shared/data/7scenes-dev --out "$out/real/pairs.jsonl"
[ -e "$out/tum/pairs.jsonl" ] || "$relpose" pairs ../shared/data/tum-rpy-val --frames 104 \
    --per-bucket 50 --intrinsics 517.3:516.5:318.6:255.3 \
    --dist 0.2624:-0.9531:-0.0054:0.0026:1.1633 --out "$out/tum/pairs.jsonl"
for set in real tum; do
    "$relpose" batch "$out/$set/pairs.jsonl" --out "$out/$set/ours.jsonl"
    [ -e "$out/$set/export/pairs.jsonl" ] || "$relpose" eval export "$out/$set/pairs.jsonl" \
        --out "$out/$set/export"
    $python benches/peers/peers.py "$out/$set/export" --out "$out/$set/peers.jsonl"
done
"$relpose" batch "$out/real/pairs.jsonl" --no-geometric --out "$out/real/ours-no-geometric.jsonl"
for set in real tum; do
    "$relpose" batch "$out/$set/pairs.jsonl" --fallback --out "$out/$set/ours-fallback.jsonl"
done

for set in synth real tum; do
    ours=("$out/$set/ours.jsonl")
    [ -e "$out/$set/ours-no-geometric.jsonl" ] && ours+=("$out/$set/ours-no-geometric.jsonl")
    [ -e "$out/$set/ours-fallback.jsonl" ] && ours+=("$out/$set/ours-fallback.jsonl")
    "$relpose" eval merge "${ours[@]}" "$out/$set/peers.jsonl" \
        --json "$out/$set/merged.json" --markdown > "$out/$set/merged.md"
    "$relpose" eval merge "${ours[@]}" "$out/$set/peers.jsonl" \
        --markdown --summary > "$out/$set/summary.md"
    "$relpose" eval plot "${ours[@]}" "$out/$set/peers.jsonl" --out "$out/$set/figures"
done
echo "tables: $out/{synth,real,tum}/{merged,summary}.md; figures: $out/{synth,real,tum}/figures/"
