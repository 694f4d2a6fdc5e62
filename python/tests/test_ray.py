"""The Ray example on a local Ray instance: a small list (sample and synthetic pairs, a
missing frame, a line that is not JSON) gives exactly `relpose batch`'s lines."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

import ray

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


def by_line(path):
    return {v["line"]: v for v in map(json.loads, path.read_text().splitlines())}


def test_ray_example_writes_what_relpose_batch_writes(relpose_bin, root, tmp_path):
    data = tmp_path / "data"
    subprocess.run(
        [relpose_bin, "synth", "--rooms", "1", "--size", "64", "--seed", "7", "--out", str(data)],
        check=True,
        capture_output=True,
    )
    sample = root / "assets/sample"
    lines = [
        {"a": str(sample / "frame-000010"), "b": str(sample / "frame-000050"), "id": "sample"},
        {"a": str(sample / "frame-000050"), "b": str(sample / "frame-000010"), "id": "sample-back"},
        {"a": "data/room_00000/view_00", "b": "data/room_00000/view_01", "id": "synthetic-1"},
        {"a": "data/room_00000/view_02", "b": "data/room_00000/view_09", "id": "synthetic-2"},
        {"a": str(sample / "frame-000010"), "b": "no-such-frame", "id": "broken"},
    ]
    pairs = tmp_path / "pairs.jsonl"
    pairs.write_text(
        "# a comment\n" + "\n".join(json.dumps(l) for l in lines) + "\nnot json\n"
    )
    batch_out = tmp_path / "batch.jsonl"
    done = subprocess.run(
        [relpose_bin, "batch", str(pairs), "--out", str(batch_out)], capture_output=True
    )
    assert done.returncode == 2, done.stderr  # some pairs failed
    sys.path.insert(0, str(EXAMPLES))
    import ray_batch

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        ray_out = tmp_path / "ray.jsonl"
        aligned, failed = ray_batch.run(str(pairs), str(ray_out), workers=2)
    finally:
        ray.shutdown()
    assert (aligned, failed) == (4, 2)
    want, got = by_line(batch_out), by_line(ray_out)
    assert sorted(got) == sorted(want) == [2, 3, 4, 5, 6, 7]
    for line, w in want.items():
        g = got[line]
        assert ("error" in g) == ("error" in w), (line, g, w)
        assert g.get("id") == w.get("id")
        assert g["input_hash"] == w["input_hash"] and g["options_hash"] == w["options_hash"]
        if "error" in w:
            assert g["error"].split(": line")[-1] == w["error"].split(": line")[-1]
            continue
        np.testing.assert_allclose(
            np.array(g["estimate"]["matrix"]), np.array(w["estimate"]["matrix"]), atol=1e-9
        )
    # A rerun skips the finished pairs, tries the failed ones again and cuts a torn line off;
    # while the file is locked (as relpose batch locks it) a second run is refused.
    before = ray_out.read_text()
    with open(ray_out, "a") as f:
        f.write('{"a": "x", "estim')
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        assert ray_batch.run(str(pairs), str(ray_out), workers=2) == (0, 2)
        import fcntl

        with open(ray_out, "a") as held:
            fcntl.flock(held, fcntl.LOCK_EX)
            with pytest.raises(BlockingIOError, match="another run"):
                ray_batch.run(str(pairs), str(ray_out), workers=1)
    finally:
        ray.shutdown()
    after = ray_out.read_text()
    assert after.startswith(before)
    assert all(isinstance(json.loads(l), dict) for l in after.splitlines())  # nothing torn
    assert len(after.splitlines()) == len(before.splitlines()) + 2
    # The table reads the Ray run's results as it reads batch's.
    table = subprocess.run([relpose_bin, "eval", "table", str(ray_out)], capture_output=True, text=True)
    # No ground truth in this list: the table says so rather than inventing rows.
    assert table.returncode == 1 and "ground truth" in table.stderr
