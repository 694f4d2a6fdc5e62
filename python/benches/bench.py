"""Pairs per second through the Python package (1 and 2 threads), through the Ray example
(1 and 2 workers) and through `relpose batch`, on the same list in one run.

    pip install "./python[ray]" && cargo build --release
    python python/benches/bench.py [--pairs 24] [--bin target/release/relpose]

The list repeats the shipped sample pair in both directions; every route aligns it with the
shipped models on this machine's device. The package's figures leave its one model load out;
the Ray example's and batch's include theirs (actors or the process started and loaded inside
the clock, as a user's run would).
"""

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

ROOT = pathlib.Path(__file__).resolve().parents[2]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--pairs", type=int, default=24)
    p.add_argument("--bin", default=str(ROOT / "target/release/relpose"))
    a = p.parse_args()
    import ray

    import relpose

    sys.path.insert(0, str(ROOT / "python/examples"))
    import ray_batch

    sample = ROOT / "assets/sample"
    ends = [str(sample / "frame-000010"), str(sample / "frame-000050")]
    tmp = pathlib.Path(tempfile.mkdtemp())
    pairs = tmp / "pairs.jsonl"
    pairs.write_text(
        "".join(
            json.dumps({"a": ends[k % 2], "b": ends[1 - k % 2], "id": k}) + "\n"
            for k in range(a.pairs)
        )
    )
    lines = pairs.read_text().splitlines()
    rows = []

    aligner = relpose.Aligner()
    frames = {e: relpose.Frame.load(e) for e in ends}
    aligner.align(frames[ends[0]], frames[ends[1]])  # warm
    for threads in (1, 2):
        start = time.time()
        with ThreadPoolExecutor(max_workers=threads) as pool:
            list(
                pool.map(
                    lambda k: aligner.align_line(lines[k], str(tmp), k + 1), range(len(lines))
                )
            )
        rows.append((f"package, {threads} thread(s), align_line", a.pairs / (time.time() - start)))

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    for workers in (1, 2):
        out = tmp / f"ray{workers}.jsonl"
        start = time.time()
        ray_batch.run(str(pairs), str(out), workers=workers)
        rows.append((f"Ray example, {workers} worker(s) (actors started and loaded inside)", a.pairs / (time.time() - start)))
    ray.shutdown()

    out = tmp / "batch.jsonl"
    start = time.time()
    subprocess.run([a.bin, "batch", str(pairs), "--out", str(out)], check=True, capture_output=True)
    rows.append(("relpose batch (one process, models loaded inside)", a.pairs / (time.time() - start)))

    base = rows[-1][1]
    print(f"{a.pairs} pairs (the sample pair), {os.cpu_count()} cores")
    for name, rate in rows:
        print(f"{name:<70} {rate:6.2f} pairs/s  {rate / base:5.2f}x batch")


if __name__ == "__main__":
    main()
