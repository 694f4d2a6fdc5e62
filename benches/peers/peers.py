#!/usr/bin/env python3
"""Other registration systems on exactly the pairs relpose is measured on.

Reads what `relpose eval export` wrote (EXPORT/pairs.jsonl and EXPORT/clouds/*.ply: each scan
as relpose observes it, in its camera frame) and writes one JSON Lines result per method and
pair, in the fields relpose's results use: method, id, bucket, overlap, estimate (A's camera
frame into B's), rot_err (degrees), trans_err (metres, DESIGN.md section 6's centroid form),
confidence (the share of A's downsampled points within the inlier distance of B's under the
estimate) and seconds (registration alone, file reading left out). `relpose eval table` and
`relpose eval merge` turn them into the table's rows; `relpose eval plot` draws them.

Rerun with the same --out to continue: finished (method, pair) lines are kept, a torn last
line is dropped.
"""

import argparse
import json
import math
import os
import sys
import tempfile
import time

import numpy as np
import open3d as o3d

REG = o3d.pipelines.registration

METHODS = [
    "identity",
    "o3d-ransac",
    "o3d-ransac-ref",
    "o3d-fgr",
    "o3d-ransac-icp",
    "kiss-matcher",
]

# Open3D's global registration tutorial.
TUTORIAL_VOXEL = 0.05
# The reference implementation's Open3D baseline (zhenpeiyang/RelativePose).
# Its normals and FPFH radii (0.1, 0.25) are the tutorial's (2 and 5 voxels).
REF_DISTANCE = 0.075
# Multi-scale colored ICP after RANSAC: voxel radius and iterations per scale.
ICP_SCALES = [(0.04, 50), (0.02, 30), (0.01, 14)]
KISS_VOXEL = 0.05


def features(pcd, voxel, normal_radius, fpfh_radius):
    down = pcd.voxel_down_sample(voxel)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius, max_nn=30))
    fpfh = REG.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=fpfh_radius, max_nn=100))
    return down, fpfh


def tutorial_features(a, b):
    """Both clouds at the tutorial's voxel, normals and FPFH radii (2 and 5 voxels), which are
    also the reference's."""
    v = TUTORIAL_VOXEL
    return features(a, v, 2 * v, 5 * v), features(b, v, 2 * v, 5 * v)


def ransac(a, b, mutual, distance, ransac_n, criteria):
    (da, fa), (db, fb) = tutorial_features(a, b)
    r = REG.registration_ransac_based_on_feature_matching(
        da, db, fa, fb, mutual, distance,
        REG.TransformationEstimationPointToPoint(False), ransac_n,
        [REG.CorrespondenceCheckerBasedOnEdgeLength(0.9), REG.CorrespondenceCheckerBasedOnDistance(distance)],
        criteria)
    return r.transformation


def ransac_tutorial(a, b):
    return ransac(a, b, True, 1.5 * TUTORIAL_VOXEL, 3, REG.RANSACConvergenceCriteria(100000, 0.999))


def ransac_reference(a, b):
    # The reference (Open3D 0.9) stopped after 500 validations; Open3D 0.20 stops at a
    # confidence instead, and a confidence of 1 would run all 4M iterations.
    return ransac(a, b, False, REF_DISTANCE, 4, REG.RANSACConvergenceCriteria(4000000, 0.999))


def fgr(a, b):
    (da, fa), (db, fb) = tutorial_features(a, b)
    r = REG.registration_fgr_based_on_feature_matching(
        da, db, fa, fb, REG.FastGlobalRegistrationOption(maximum_correspondence_distance=REF_DISTANCE))
    return r.transformation


def ransac_colored_icp(a, b):
    t = ransac_tutorial(a, b)
    for radius, iterations in ICP_SCALES:
        da, db = a.voxel_down_sample(radius), b.voxel_down_sample(radius)
        if len(da.points) < 10 or len(db.points) < 10:
            continue
        for p in (da, db):
            p.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * radius, max_nn=30))
        try:
            r = REG.registration_colored_icp(
                da, db, radius, t, REG.TransformationEstimationForColoredICP(),
                REG.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=iterations))
        except RuntimeError:
            # Too few correspondences at this scale (no overlap): keep the pose so far.
            continue
        if r.fitness > 0:
            t = r.transformation
    return t


def kiss(a, b):
    import kiss_matcher
    m = kiss_matcher.KISSMatcher(kiss_matcher.KISSMatcherConfig(KISS_VOXEL))
    s = m.estimate(np.asarray(a.points), np.asarray(b.points))
    t = np.eye(4)
    if s.valid:
        t[:3, :3] = np.asarray(s.rotation)
        t[:3, 3] = np.asarray(s.translation).ravel()
    return t


RUN = {
    "identity": lambda a, b: np.eye(4),
    "o3d-ransac": ransac_tutorial,
    "o3d-ransac-ref": ransac_reference,
    "o3d-fgr": fgr,
    "o3d-ransac-icp": ransac_colored_icp,
    "kiss-matcher": kiss,
}


def rotation_error_deg(r_est, r_gt):
    c = (np.trace(r_est.T @ r_gt) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def translation_error(t_est, t_gt, centroid_a):
    c = np.asarray(centroid_a)
    return float(np.linalg.norm(t_est[:3, 3] - t_gt[:3, 3] + (t_est[:3, :3] - t_gt[:3, :3]) @ c))


def confidence(a, b, t):
    """The share of A's tutorial-downsampled points with a B point within 1.5 voxels."""
    da, db = a.voxel_down_sample(TUTORIAL_VOXEL), b.voxel_down_sample(TUTORIAL_VOXEL)
    if len(da.points) == 0 or len(db.points) == 0:
        return 0.0
    return float(REG.evaluate_registration(da, db, 1.5 * TUTORIAL_VOXEL, t).fitness)


def read_done(out):
    """Keeps the complete lines of an earlier run (rewritten atomically) and returns their keys."""
    if not os.path.exists(out):
        return set()
    keep, done = [], set()
    with open(out) as f:
        for line in f:
            if not line.endswith("\n"):
                break
            try:
                v = json.loads(line)
            except json.JSONDecodeError:
                break
            keep.append(line)
            done.add((v["method"], json.dumps(v["id"])))
    write_atomic(out, "".join(keep))
    return done


def write_atomic(path, text):
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".peers-")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    # mkstemp makes the file private; give it the permissions a new file would have.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("export", help="folder written by `relpose eval export`")
    ap.add_argument("--out", required=True, help="results (JSON Lines), appended per pair")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated, of: " + ", ".join(METHODS))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--limit", type=int, help="use the first N pairs only")
    args = ap.parse_args()
    methods = [m for m in args.methods.split(",") if m]
    bad = [m for m in methods if m not in RUN]
    if bad:
        sys.exit(f"peers.py: no method {bad[0]!r}; have {', '.join(METHODS)}")
    index = os.path.join(args.export, "pairs.jsonl")
    try:
        with open(index) as f:
            pairs = [json.loads(l) for l in f if l.strip()]
    except (OSError, json.JSONDecodeError) as e:
        sys.exit(f"peers.py: {index}: {e}")
    pairs = pairs[: args.limit] if args.limit else pairs
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    o3d.utility.random.seed(0)
    if hasattr(o3d.utility, "set_max_threads"):
        o3d.utility.set_max_threads(args.threads)
    done = read_done(args.out)
    clouds = {}

    def cloud(rel):
        if rel not in clouds:
            p = o3d.io.read_point_cloud(os.path.join(args.export, rel))
            if len(p.points) == 0:
                sys.exit(f"peers.py: {os.path.join(args.export, rel)}: no points")
            clouds[rel] = p
        return clouds[rel]

    with open(args.out, "a") as out:
        for method in methods:
            t0, n = time.time(), 0
            for k, p in enumerate(pairs):
                if (method, json.dumps(p["id"])) in done:
                    continue
                a, b = cloud(p["a"]), cloud(p["b"])
                start = time.perf_counter()
                t = np.asarray(RUN[method](a, b), dtype=float)
                seconds = 0.0 if method == "identity" else time.perf_counter() - start
                line = {"method": method, "id": p["id"], "bucket": p.get("bucket"),
                        "overlap": p.get("overlap"), "estimate": {"matrix": t.tolist()},
                        "confidence": 0.0 if method == "identity" else confidence(a, b, t),
                        "seconds": seconds}
                if "pose" in p:
                    gt = np.asarray(p["pose"]["matrix"], dtype=float)
                    line["rot_err"] = rotation_error_deg(t[:3, :3], gt[:3, :3])
                    line["trans_err"] = translation_error(t, gt, p["centroid_a"])
                out.write(json.dumps(line) + "\n")
                out.flush()
                n += 1
                if sys.stderr.isatty():
                    print(f"\r{method}: {k + 1}/{len(pairs)}", end="", file=sys.stderr, flush=True)
            print(f"\r{method}: {n} pairs in {time.time() - t0:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
