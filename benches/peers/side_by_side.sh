#!/usr/bin/env bash
# relpose beside Open3D's RANSAC tutorial pipeline on the same real pairs, in one sitting:
# Open3D (benches/peers/peers.py --methods o3d-ransac) and `relpose batch` alternately, ROUNDS
# times, then seconds per pair per bucket and their ratio.
#
#   benches/peers/side_by_side.sh LIST OUT [ROUNDS]     (from the repository root)
#
# LIST: a `relpose pairs` list of real frames (e.g. of ../shared/data/7scenes-dev); OUT: a
# folder for the export and the results. Both sides' seconds are the registration alone:
# Open3D's from the exported clouds (file reading left out), relpose's the alignment's
# (`"seconds"`: resampling the frames into faces, about 0.02 s a pair, left out likewise).
# Needs target/release/relpose and the peers' environment (benches/peers/README.md).
set -euo pipefail
list=${1:?usage: side_by_side.sh LIST OUT [ROUNDS]}
out=${2:?usage: side_by_side.sh LIST OUT [ROUNDS]}
rounds=${3:-2}
relpose=${RELPOSE:-target/release/relpose}
python="env LD_LIBRARY_PATH=${PEERS_LIB:-peers-lib} ${PEERS_PYTHON:-peers-env/bin/python}"
mkdir -p "$out"
[ -e "$out/export/pairs.jsonl" ] || "$relpose" eval export "$list" --out "$out/export"
for round in $(seq 1 "$rounds"); do
    rm -f "$out/o3d-$round.jsonl" "$out/relpose-$round.jsonl"
    $python benches/peers/peers.py "$out/export" --methods o3d-ransac \
        --out "$out/o3d-$round.jsonl" > /dev/null
    sleep 1 # the peer's thread pool idle before relpose starts, and the other way round
    "$relpose" batch "$list" --out "$out/relpose-$round.jsonl" > /dev/null
    sleep 1
done
$python - "$out" "$rounds" <<'EOF'
import collections, json, sys

out, rounds = sys.argv[1], int(sys.argv[2])


def seconds(path):
    by = collections.defaultdict(list)
    for line in open(path):
        v = json.loads(line)
        if "seconds" in v:
            by[v.get("bucket", "all")].append(v["seconds"])
            by["all"].append(v["seconds"])
    return {k: sum(s) / len(s) for k, s in by.items()}


for r in range(1, rounds + 1):
    o3d, ours = seconds(f"{out}/o3d-{r}.jsonl"), seconds(f"{out}/relpose-{r}.jsonl")
    parts = [
        f"{k} {ours[k]:.3f} s against {o3d[k]:.3f} s, {ours[k] / o3d[k]:.2f}x"
        for k in sorted(ours)
        if k in o3d
    ]
    print(f"round {r}: relpose against Open3D RANSAC per pair: " + "; ".join(parts))
EOF
