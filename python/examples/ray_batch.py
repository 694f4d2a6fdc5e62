"""A relpose pair list over a Ray cluster: one aligner per worker (the models loaded once),
the same JSON Lines as `relpose batch`, a bad pair reported and the run going on.

    python python/examples/ray_batch.py pairs.jsonl --out results.jsonl --workers 2
    python python/examples/ray_batch.py pairs.jsonl --out results.jsonl --address auto

Without --address it starts a local Ray instance; `--address auto` (or ray://HEAD:10001)
joins a running cluster (`ray start --head` on one machine, `ray start --address HEAD:6379`
on the others), where every machine has relpose installed (`pip install ./python`) and sees
the list's scans at the same paths. Results are written in the order pairs finish, each line
flushed as it arrives; `relpose eval table results.jsonl` reads them.

The results file is written through `relpose.ResultsFile`, the code `relpose batch` writes
with: one run writes a file at a time (an exclusive lock; another run, Ray or batch, raises
BlockingIOError naming the holder), a rerun on the same file skips the pairs finished with the
same models and options (by the lines' "input_hash" and "options_hash") and aligns the rest,
a torn last line (a run stopped mid-write) is cut off, and every line is written whole.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Iterator, Optional, Tuple

import ray
from ray.util import ActorPool


@ray.remote
class Worker:
    """One aligner, loaded once, aligning the lines it is given."""

    def __init__(self, device: str = "auto") -> None:
        import relpose

        self.aligner = relpose.Aligner(device=device)

    def align(self, text: str, base: str, line: int, list_name: str) -> str:
        return self.aligner.align_line(text, base, line, list_name)

    def options_hash(self) -> str:
        return self.aligner.options_hash


def pair_lines(path: str) -> Iterator[Tuple[int, str]]:
    """The list's pair lines with their 1-based numbers, blank lines and # comments skipped,
    streamed (a list of millions of pairs is never held whole)."""
    with open(path, encoding="utf-8") as f:
        for number, text in enumerate(f, start=1):
            t = text.strip()
            if t and not t.startswith("#"):
                yield number, t


def run(
    list_path: str,
    out_path: str,
    workers: int = 2,
    address: Optional[str] = None,
    device: str = "auto",
) -> Tuple[int, int]:
    """Aligns every pair of `list_path` not yet finished in `out_path` over `workers` Ray
    actors; returns (aligned, failed)."""
    import relpose

    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    base = os.path.dirname(os.path.abspath(list_path))
    actors = [Worker.remote(device) for _ in range(workers)]
    # The workers' models and options, as their lines will record them.
    options_hash = ray.get(actors[0].options_hash.remote())
    aligned = failed = 0
    with relpose.ResultsFile(out_path, options_hash) as out:
        skipped = [0]

        def unfinished() -> Iterator[Tuple[int, str]]:
            for number, text in pair_lines(list_path):
                if out.finished(text):
                    skipped[0] += 1
                else:
                    yield number, text

        pool = ActorPool(actors)
        # A bounded number in flight: the list is streamed, not submitted whole.
        in_flight = 0
        for number, text in unfinished():
            pool.submit(lambda w, v: w.align.remote(v[1], base, v[0], list_path), (number, text))
            in_flight += 1
            if in_flight >= 4 * workers:
                aligned, failed = _write(pool.get_next_unordered(), out, aligned, failed)
                in_flight -= 1
        while pool.has_next():
            aligned, failed = _write(pool.get_next_unordered(), out, aligned, failed)
    if skipped[0]:
        print(f"relpose: {skipped[0]} pairs were finished before: skipped", file=sys.stderr)
    return aligned, failed


def _write(result: str, out, aligned: int, failed: int) -> Tuple[int, int]:
    out.append(result)
    line = json.loads(result)
    if "error" in line:
        print(f"relpose: {line['error']}", file=sys.stderr)
        return aligned, failed + 1
    return aligned + 1, failed


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("pairs", help="the pair list (JSON Lines, as relpose batch takes)")
    p.add_argument("--out", required=True, help="results (JSON Lines, appended)")
    p.add_argument("--workers", type=int, default=2, help="Ray actors, one aligner each")
    p.add_argument("--address", default=None, help="a running cluster (auto, ray://HEAD:10001)")
    p.add_argument("--device", default="auto", choices=["auto", "gpu", "cpu"])
    a = p.parse_args()
    if a.workers < 1:
        p.error("--workers must be at least 1")
    aligned, failed = run(a.pairs, a.out, a.workers, a.address, a.device)
    print(f"{aligned} aligned, {failed} failed; wrote {a.out}")
    return 2 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
