#!/usr/bin/env bash
# One sitting on a machine with a real GPU (issue 12, item 4), prepared to run once: build,
# name the adapter, run the kernel benches (roofline, render, pose, net), render a small
# synthetic set and align its pairs through the whole pipeline on the GPU and on the CPU path,
# and print pairs per second for each. Everything it prints also lands in OUT/.
#
#   benches/gpu.sh OUT                  # about 10 minutes on an H100-class machine
#   ROOMS=4 PER_BUCKET=2 BENCHES=0 benches/gpu.sh OUT   # a quick dry run (lavapipe too)
#
# Needs: Rust, a Vulkan driver for the card (wgpu picks the first discrete adapter).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:?usage: benches/gpu.sh OUT}
ROOMS=${ROOMS:-12}
PER_BUCKET=${PER_BUCKET:-10}
BENCHES=${BENCHES:-1}
mkdir -p "$OUT"
if [ -z "${XDG_RUNTIME_DIR:-}" ] || [ ! -d "${XDG_RUNTIME_DIR}" ]; then
    export XDG_RUNTIME_DIR="$(mktemp -d)"
    chmod 700 "$XDG_RUNTIME_DIR"
fi
R=target/release/relpose
log() { echo "gpu.sh: $*" | tee -a "$OUT/summary.txt"; }

cargo build --release --locked --bins --benches 2>&1 | tail -1
$R info 2>&1 | tee "$OUT/info.txt"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null | tee -a "$OUT/info.txt" || true

if [ "$BENCHES" = 1 ]; then
    for bench in roofline render pose net; do
        log "cargo bench --bench $bench"
        cargo bench --locked --bench "$bench" 2>&1 | grep -v '^\s*\(Running\|Finished\|Compiling\)' | tee "$OUT/bench-$bench.txt"
    done
fi

# Rooms of a seed no model trained on; pairs from every split (none is tuned on here).
$R synth --rooms "$ROOMS" --size 64 --seed 4242 --out "$OUT/synth" 2>&1 | tail -1
$R synth pairs "$OUT/synth" --split train --per-bucket "$PER_BUCKET" --out "$OUT/pairs.json" 2>&1 | tail -1
for device in gpu cpu; do
    start=$(date +%s.%N)
    $R eval align "$OUT/pairs.json" --data "$OUT/synth" --methods ours --device "$device" \
        --results "$OUT/results-$device.jsonl" --json "$OUT/align-$device.json" 2>&1 | tail -8 | tee "$OUT/align-$device.txt"
    end=$(date +%s.%N)
    pairs=$(grep -c '"method"' "$OUT/results-$device.jsonl" || true)
    log "$device: $(awk -v n="$pairs" -v a="$start" -v b="$end" 'BEGIN { printf "%d pairs in %.1f s: %.2f pairs/s", n, b - a, n / (b - a) }') (the whole command, loading included)"
done
log "done; the figures are in $OUT/"
