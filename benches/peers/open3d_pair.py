"""Open3D's global registration tutorial pipeline (RANSAC on FPFH) on two 7-Scenes-style
frames, timed, so that `relpose align` on the same frames can be set beside it.

    python3 benches/peers/open3d_pair.py assets/sample/frame-000010 assets/sample/frame-000050

Prints the pose (A's camera frame into B's, as relpose), the rotation error against the
frames' ground truth and the median time of --repeat runs. Needs `pip install open3d-cpu
libusb-package numpy pillow` (Open3D's import wants libusb-1.0 on the library path: the
libusb-package wheel ships it, see the README of this folder).
"""
import argparse
import time

import numpy as np
import open3d as o3d
from PIL import Image

from peers import ransac_tutorial, rotation_error_deg


def load(stem):
    folder = stem.rsplit("/", 1)[0]
    k = np.loadtxt(f"{folder}/camera-intrinsics.txt").reshape(3, 3)
    depth = np.asarray(Image.open(f"{stem}.depth.png"), dtype=np.float64) / 1000.0
    depth[depth >= 65.0] = 0.0  # 7-Scenes marks holes with 65535
    colour = np.asarray(Image.open(f"{stem}.color.jpg").convert("RGB"))
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    pts = np.stack([(u - k[0, 2]) * z / k[0, 0], (v - k[1, 2]) * z / k[1, 1], z], axis=1)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(colour[v, u] / 255.0)
    pose = np.loadtxt(f"{stem}.pose.txt")
    return pc, pose


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    o3d.utility.set_max_threads(args.threads) if hasattr(o3d.utility, "set_max_threads") else None
    (a, ma), (b, mb) = load(args.a), load(args.b)
    truth = np.linalg.inv(mb) @ ma
    times = []
    for _ in range(args.repeat):
        t = time.perf_counter()
        est = ransac_tutorial(a, b)
        times.append(time.perf_counter() - t)
    print("pose (A's camera frame into B's):")
    print(np.array2string(est, precision=5))
    print(f"rotation error {rotation_error_deg(est[:3, :3], truth[:3, :3]):.2f} deg")
    print(f"seconds per pair (median of {args.repeat}): {np.median(times):.3f}")


if __name__ == "__main__":
    main()
