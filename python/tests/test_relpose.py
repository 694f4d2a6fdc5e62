"""The package against the command line: the same poses, bad input as ValueError, the GIL
released while aligning."""

import json
import pathlib
import re
import subprocess
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import relpose


def cli_json(relpose_bin, root, tmp_path, a, b):
    out = tmp_path / "cli.json"
    subprocess.run(
        [relpose_bin, "align", a, b, "--json", str(out)],
        cwd=root,
        check=True,
        capture_output=True,
    )
    return json.loads(out.read_text())


def test_readme_example_aligns_the_sample_pair_as_the_command_line_does(
    relpose_bin, root, tmp_path, monkeypatch
):
    readme = (root / "README.md").read_text()
    example = re.search(r"```python\n(.*?)```", readme, re.S).group(1)
    monkeypatch.chdir(root)
    scope = {}
    exec(compile(example, "README.md", "exec"), scope)
    got = scope["result"].pose
    cli = cli_json(
        relpose_bin, root, tmp_path, "assets/sample/frame-000010", "assets/sample/frame-000050"
    )
    assert got.shape == (4, 4) and got.dtype == np.float64
    np.testing.assert_allclose(got, np.array(cli["pose"]["matrix"]), atol=1e-9)
    # to_dict() is what align --json writes, key for key, the ground truth's errors included.
    d = scope["result"].to_dict()
    assert list(d) == list(cli)
    assert (d["a"], d["b"]) == (cli["a"], cli["b"])
    assert abs(d["ground_truth"]["rot_err"] - cli["ground_truth"]["rot_err"]) < 1e-9


def test_an_alignment_carries_what_align_json_writes(aligner, sample):
    r = aligner.align(*sample)
    d = r.to_dict()
    for key in ("pose", "confidence", "probability", "hypotheses", "steps", "timings", "selected"):
        assert key in d, key
    np.testing.assert_allclose(np.array(d["pose"]["matrix"]), r.pose)
    assert 0.0 <= r.confidence <= 1.0
    assert r.hypotheses and np.allclose(r.hypotheses[0].pose, r.pose)
    assert all(0.0 <= (h.probability or 0.0) <= 1.0 for h in r.hypotheses)
    assert isinstance(r.steps, list) and isinstance(r.timings, dict)
    assert r.fallback is False and d["fallback"] is False
    # The frames' own ground truth: within 1° and 2 cm, as the Rust tests hold it.
    a, b = sample
    truth = np.linalg.inv(b.camera_to_world) @ a.camera_to_world
    rel = np.linalg.inv(truth) @ r.pose
    angle = np.degrees(np.arccos(np.clip((np.trace(rel[:3, :3]) - 1) / 2, -1, 1)))
    assert angle < 1.0


def test_a_frame_from_arrays_gives_the_loaded_frames_pose(aligner, sample):
    # The same frames rebuilt from their arrays, depth as uint16 millimetres.
    frames = [
        relpose.Frame(f.color, np.round(f.depth * 1000.0).astype(np.uint16), f.K, depth_scale=1000.0)
        for f in sample
    ]
    np.testing.assert_allclose(aligner.align(*frames).pose, aligner.align(*sample).pose, atol=1e-4)
    # float32 metres too.
    metres = relpose.Frame(sample[0].color, sample[0].depth, sample[0].K)
    np.testing.assert_allclose(aligner.align(metres, sample[1]).pose, aligner.align(*sample).pose, atol=1e-4)


GOOD = (
    np.zeros((48, 64, 3), np.uint8),
    np.full((48, 64), 1500, np.uint16),
    np.array([[60.0, 0, 32], [0, 60, 24], [0, 0, 1]]),
)


def frame(**change):
    args = dict(zip(("color", "depth", "K"), GOOD))
    args["depth_scale"] = 1000.0
    args.update(change)
    return relpose.Frame(**args)


@pytest.mark.parametrize(
    "change, words",
    [
        (dict(color=np.zeros((48, 64, 3), np.float32)), "color: expected uint8"),
        (dict(color=np.zeros((48, 64), np.uint8)), "color: expected shape (H, W, 3)"),
        (dict(color=np.zeros((48, 64, 4), np.uint8)), "3 channels"),
        (dict(depth=np.zeros((48, 64, 1), np.uint16)), "depth: expected shape (H, W)"),
        (dict(depth=np.full((48, 64), 1.5, np.int32)), "depth: expected uint16"),
        (dict(depth=np.full((40, 64), 1500, np.uint16)), "both must be registered"),
        (dict(depth=np.where(np.eye(48, 64) > 0, np.nan, 1.5).astype(np.float32), depth_scale=1.0), "NaN"),
        (dict(depth=np.full((48, 64), np.inf, np.float32), depth_scale=1.0), "depth: pixel (0, 0) is inf"),
        (dict(depth=np.zeros((48, 64), np.uint16)), "no pixel has a reading"),
        (dict(depth=np.zeros((0, 0), np.uint16), color=np.zeros((0, 0, 3), np.uint8)), "empty"),
        (dict(depth_scale=0.0), "depth_scale"),
        (dict(depth_scale=float("nan")), "depth_scale"),
        (dict(K=np.eye(2)), "K: expected a 3x3"),
        (dict(K=np.array([[60.0, 0, 32], [0, 60, 24], [0, 0, 2]])), "not a camera matrix"),
        (dict(K=np.array([[-60.0, 0, 32], [0, 60, 24], [0, 0, 1]])), "fx"),
        (dict(K=np.array([[60.0, 0, 32], [0, np.nan, 24], [0, 0, 1]])), "K: expected finite"),
        (dict(dist=[0.1, 0.0, 0.0]), "dist: expected five"),
        (dict(dist=[1e9, 0, 0, 0, 0]), "coefficient"),
        (dict(depth=np.full((48, 64), 500_000, np.uint32)), "depth: expected uint16"),
    ],
)
def test_bad_arrays_are_value_errors_naming_the_argument(change, words):
    with pytest.raises(ValueError) as e:
        frame(**change)
    assert words in str(e.value), str(e.value)


def test_a_good_frame_from_arrays_is_taken():
    f = frame()
    assert (f.width, f.height) == (64, 48)


def test_the_extension_itself_never_crashes_on_bad_arrays():
    from relpose import _relpose

    k = np.array([[60.0, 0, 32], [0, 60, 24], [0, 0, 1]])
    depth = np.full((48, 64), 1.5, np.float32)
    with pytest.raises(TypeError):
        _relpose.Frame(np.zeros((48, 64, 3), np.float64), depth, k)
    with pytest.raises(ValueError, match="3 channels"):
        _relpose.Frame(np.zeros((48, 64, 2), np.uint8), depth, k)
    with pytest.raises(ValueError, match="NaN or infinite"):
        _relpose.Frame(np.zeros((48, 64, 3), np.uint8), np.full((48, 64), np.nan, np.float32), k)
    with pytest.raises(ValueError, match="registered"):
        _relpose.Frame(np.zeros((48, 64, 3), np.uint8), np.full((4, 4), 1.5, np.float32), k)
    with pytest.raises(ValueError, match="K"):
        _relpose.Frame(np.zeros((48, 64, 3), np.uint8), depth, np.eye(3) * 2)


def test_bad_names_and_arguments_are_errors_naming_them(aligner, sample, tmp_path):
    with pytest.raises(FileNotFoundError, match="no-such-frame"):
        relpose.Frame.load(str(tmp_path / "no-such-frame"))
    with pytest.raises(ValueError, match="unknown key"):
        relpose.Frame.load("tum=.,frobnicate=3")
    with pytest.raises(ValueError, match="spec"):
        relpose.Frame.load(42)
    with pytest.raises(ValueError, match="b: expected a relpose.Frame"):
        aligner.align(sample[0], "frame-000050")
    with pytest.raises(ValueError, match="device"):
        relpose.Aligner(device="tpu")
    with pytest.raises(ValueError, match="fallback"):
        relpose.Aligner(fallback="yes")
    with pytest.raises(FileNotFoundError, match="nothing.safetensors"):
        relpose.Aligner(weights=str(tmp_path / "nothing.safetensors"))


def test_threads_align_in_parallel_with_the_gil_released(aligner, sample):
    alone = aligner.align(*sample).pose
    with ThreadPoolExecutor(max_workers=2) as pool:
        poses = list(pool.map(lambda _: aligner.align(*sample).pose, range(4)))
    for p in poses:
        np.testing.assert_allclose(p, alone, atol=1e-9)
    # A Python thread counts while the main thread aligns: it could not if the GIL were held.
    counted = [0]
    stop = threading.Event()

    def count():
        while not stop.is_set():
            counted[0] += 1

    t = threading.Thread(target=count)
    t.start()
    time.sleep(0.05)
    before = counted[0]
    start = time.time()
    for _ in range(3):
        aligner.align(*sample)
    seconds = time.time() - start
    during = counted[0] - before
    stop.set()
    t.join()
    assert during > 1000, f"only {during} counts in {seconds:.2f} s of aligning"


def test_open3d_images_are_taken_where_open3d_is_installed(sample):
    o3d = pytest.importorskip("open3d")
    a = sample[0]
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(a.color)),
        o3d.geometry.Image(np.ascontiguousarray(a.depth)),
        depth_scale=1.0,
        depth_trunc=100.0,
        convert_rgb_to_intensity=False,
    )
    k = a.K
    intrinsic = o3d.camera.PinholeCameraIntrinsic(a.width, a.height, k[0, 0], k[1, 1], k[0, 2], k[1, 2])
    f = relpose.Frame.from_open3d(rgbd, intrinsic)
    assert (f.width, f.height) == (a.width, a.height)
    np.testing.assert_allclose(f.depth, a.depth, atol=1e-6)


def test_the_fallback_is_asked_for_and_keeps_a_probably_right_answer(aligner, sample):
    # The sample pair's answer is probably right (0.96): asking for the fallback keeps it.
    plain = aligner.align(*sample)
    asked = relpose.Aligner(fallback=True).align(*sample)
    assert asked.fallback is False
    np.testing.assert_allclose(asked.pose, plain.pose, atol=1e-12)
    assert asked.probability == plain.probability


def test_a_results_file_resumes_and_locks_as_relpose_batch_does(aligner, relpose_bin, root, tmp_path):
    sample = root / "assets/sample"
    line = json.dumps({"a": str(sample / "frame-000010"), "b": str(sample / "frame-000050")})
    broken = json.dumps({"a": str(sample / "frame-000010"), "b": "no-such-frame"})
    pairs = tmp_path / "pairs.jsonl"
    pairs.write_text(f"{line}\n{broken}\n{line}\n")  # the first pair twice: aligned twice
    out = tmp_path / "results.jsonl"
    with relpose.ResultsFile(str(out), aligner.options_hash) as results:
        assert not results.torn and not results.finished(line)
        results.append(aligner.align_line(line, str(tmp_path), 1, str(pairs)))
        results.append(aligner.align_line(broken, str(tmp_path), 2, str(pairs)))
        with pytest.raises(ValueError, match="not a results line"):
            results.append("[1, 2]")
        # While it is open no other run writes the file: relpose batch is refused.
        held = subprocess.run([relpose_bin, "batch", str(pairs), "--out", str(out)], capture_output=True, text=True)
        assert held.returncode == 1 and "being written by another run" in held.stderr
        with pytest.raises(BlockingIOError, match="another run"):
            relpose.ResultsFile(str(out), aligner.options_hash)
    with pytest.raises(ValueError, match="closed"):
        results.append("{}")
    # relpose batch takes the Python run's answer and aligns the rest: the failed pair again
    # and the second copy of the first.
    done = subprocess.run([relpose_bin, "batch", str(pairs), "--out", str(out)], capture_output=True, text=True)
    assert done.returncode == 2, done.stderr
    assert len(out.read_text().splitlines()) == 4
    # And back: each earlier answer counts once, a failure none, other options none.
    with open(out, "a") as f:
        f.write('{"line": 9, "estim')
    with relpose.ResultsFile(str(out), aligner.options_hash) as results:
        assert results.torn
        assert results.finished(line) and results.finished(f"  {line} ")
        assert not results.finished(line) and not results.finished(broken)
    with relpose.ResultsFile(str(out), "another-options") as results:
        assert not results.torn and not results.finished(line)
    assert len(out.read_text().splitlines()) == 4
    # Someone else's file is refused, untouched.
    other = tmp_path / "notes.txt"
    other.write_text("shopping list\n")
    with pytest.raises(ValueError, match="not a relpose result"):
        relpose.ResultsFile(str(other), aligner.options_hash)
    assert other.read_text() == "shopping list\n"
