"""relpose: the rigid pose between two RGB-D scans of a room, even when they barely overlap.

    import relpose
    aligner = relpose.Aligner()                      # the shipped models, loaded once
    a = relpose.Frame.load("assets/sample/frame-000010")
    b = relpose.Frame.load("assets/sample/frame-000050")
    r = aligner.align(a, b)
    print(r.pose, r.confidence, r.probability)       # pose: 4x4, maps A's camera frame into B's

Poses map points of scan A's camera frame (OpenCV axes: x right, y down, z forward, metres)
into scan B's: p_B = R p_A + t. Aligning releases the GIL, so a thread pool aligns pairs in
parallel. Bad input raises ValueError (or FileNotFoundError) naming the argument.
"""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import numpy as np

from . import _relpose
from ._relpose import Alignment, Hypothesis, ResultsFile, line_hash

__all__ = [
    "Aligner",
    "Frame",
    "Alignment",
    "Hypothesis",
    "ResultsFile",
    "line_hash",
    "__version__",
]
__version__ = _relpose.__version__


def _array(name: str, value: Any) -> np.ndarray:
    try:
        return np.asarray(value)
    except Exception as e:  # an object numpy cannot read
        raise ValueError(f"{name}: not an array ({e})") from None


class Frame:
    """One RGB-D frame: colour and depth registered to one grid, with the camera matrix.

    color: HxWx3 uint8 (RGB). depth: HxW, uint16 in 1/depth_scale metres (5000 for TUM,
    1000 for Kinect millimetres), or float32/float64 in metres / depth_scale; 0 = no reading.
    K: the 3x3 camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]. dist: OpenCV's five
    distortion coefficients (k1, k2, p1, p2, k3) of the colour camera, undone here.
    """

    def __init__(
        self,
        color: Any,
        depth: Any,
        K: Any,
        depth_scale: float = 1.0,
        dist: Optional[Sequence[float]] = None,
    ) -> None:
        color = _array("color", color)
        depth = _array("depth", depth)
        K = _array("K", K)
        if color.dtype != np.uint8:
            raise ValueError(f"color: expected uint8 (0-255 RGB), got {color.dtype}")
        if color.ndim != 3:
            raise ValueError(f"color: expected shape (H, W, 3), got {color.shape}")
        if color.shape[2] != 3:
            raise ValueError(
                f"color: expected 3 channels (RGB), got {color.shape[2]} (shape {color.shape})"
            )
        if depth.ndim != 2:
            raise ValueError(f"depth: expected shape (H, W), got {depth.shape}")
        if depth.shape != color.shape[:2]:
            raise ValueError(
                f"color is {color.shape[1]}x{color.shape[0]} but depth is "
                f"{depth.shape[1]}x{depth.shape[0]}: both must be registered to one grid"
            )
        if depth.size == 0:
            raise ValueError("depth: the image is empty")
        if not isinstance(depth_scale, (int, float)) or not math.isfinite(depth_scale) or depth_scale <= 0:
            raise ValueError(f"depth_scale: {depth_scale!r}; expected a number > 0 (units per metre)")
        if depth.dtype == np.uint16:
            metres = depth.astype(np.float32) / np.float32(depth_scale)
        elif depth.dtype in (np.float32, np.float64):
            if not np.isfinite(depth).all():
                bad = np.argwhere(~np.isfinite(depth))[0]
                raise ValueError(
                    f"depth: pixel ({bad[1]}, {bad[0]}) is {depth[bad[0], bad[1]]}; "
                    "NaN and infinity are not readings (0 means none)"
                )
            metres = (depth / depth_scale).astype(np.float32)
        else:
            raise ValueError(
                f"depth: expected uint16 (with depth_scale) or float32 metres, got {depth.dtype}"
            )
        if not (metres > 0).any():
            raise ValueError("depth: no pixel has a reading (all zero)")
        if K.shape != (3, 3):
            raise ValueError(f"K: expected a 3x3 camera matrix, got shape {K.shape}")
        if not np.issubdtype(K.dtype, np.number) or not np.isfinite(K).all():
            raise ValueError("K: expected finite numbers")
        coefficients = None
        if dist is not None:
            d = _array("dist", dist).astype(np.float64).ravel()
            if d.size != 5 or not np.isfinite(d).all():
                raise ValueError(f"dist: expected five finite numbers (k1, k2, p1, p2, k3), got {dist!r}")
            coefficients = [float(v) for v in d]
        self._frame = _relpose.Frame(
            np.ascontiguousarray(color),
            np.ascontiguousarray(metres),
            np.ascontiguousarray(K, dtype=np.float64),
            coefficients,
        )

    @classmethod
    def load(cls, spec: str, base: Optional[str] = None) -> "Frame":
        """A frame named as the command line names scans: `DIR/frame-000010` (7-Scenes),
        `tum=DIR,index=N[,intrinsics=fx:fy:cx:cy][,dist=k1:k2:p1:p2:k3]`,
        `color=C.png,depth=D.png,intrinsics=fx:fy:cx:cy[,scale=1000]`, or a synthetic view
        `DATA/room_00012/view_03`; relative paths from `base` (default: the current folder)."""
        if not isinstance(spec, str):
            raise ValueError(f"spec: expected a scan name (str), got {type(spec).__name__}")
        frame = cls.__new__(cls)
        frame._frame = _relpose.Frame.load(spec, None if base is None else str(base))
        return frame

    @classmethod
    def from_open3d(cls, rgbd: Any, intrinsic: Any) -> "Frame":
        """A frame from an Open3D RGBDImage (made with convert_rgb_to_intensity=False, depth
        in metres as Open3D keeps it) and its PinholeCameraIntrinsic."""
        color = np.asarray(rgbd.color)
        if color.ndim != 3:
            raise ValueError(
                "rgbd: its colour is grey; make it with "
                "RGBDImage.create_from_color_and_depth(..., convert_rgb_to_intensity=False)"
            )
        depth = np.asarray(rgbd.depth, dtype=np.float32)
        return cls(color, depth, np.asarray(intrinsic.intrinsic_matrix), depth_scale=1.0)

    @property
    def width(self) -> Optional[int]:
        return self._frame.width

    @property
    def height(self) -> Optional[int]:
        return self._frame.height

    @property
    def color(self) -> Optional[np.ndarray]:
        """The colour, HxWx3 uint8 RGB, as relpose decoded it (None for a synthetic view)."""
        return self._frame.color

    @property
    def depth(self) -> Optional[np.ndarray]:
        """The depth, HxW float32 metres, 0 = no reading (None for a synthetic view)."""
        return self._frame.depth

    @property
    def K(self) -> Optional[np.ndarray]:
        """The 3x3 camera matrix (None for a synthetic view)."""
        return self._frame.K

    @property
    def camera_to_world(self) -> Optional[np.ndarray]:
        """The source's camera-to-world pose (4x4), where it gives one."""
        return self._frame.camera_to_world

    def __repr__(self) -> str:
        return repr(self._frame)


class Aligner:
    """The shipped models (or given weights and parameters), loaded once.

    device: "auto" (the GPU if one opens; on a CPU adapter such as lavapipe the network runs
    on candle), "gpu" or "cpu". weights: safetensors from `relpose train`; params: pipeline
    parameters (JSON); either aligns every pair with one model. fallback: answer the identity
    where no hypothesis is probably right (`relpose align --fallback`; off by default).
    """

    def __init__(
        self,
        device: str = "auto",
        weights: Optional[str] = None,
        params: Optional[str] = None,
        fallback: bool = False,
    ) -> None:
        if device not in ("auto", "gpu", "cpu"):
            raise ValueError(f'device: {device!r}; expected "auto", "gpu" or "cpu"')
        if not isinstance(fallback, bool):
            raise ValueError(f"fallback: {fallback!r}; expected True or False")
        self._aligner = _relpose.Aligner(
            device,
            None if weights is None else str(weights),
            None if params is None else str(params),
            fallback,
        )

    def align(self, a: Frame, b: Frame) -> Alignment:
        """The pose that maps A's camera frame into B's, with its confidence, calibrated
        probability (of a rotation error under 10°), best hypotheses, steps and timings."""
        for name, f in (("a", a), ("b", b)):
            if not isinstance(f, Frame):
                raise ValueError(f"{name}: expected a relpose.Frame, got {type(f).__name__}")
        return self._aligner.align(a._frame, b._frame)

    def align_line(self, text: str, base: str, line: int = 1, list: str = "pairs.jsonl") -> str:
        """The results line `relpose batch` writes for one line of a pair list (JSON text),
        the pair's scans named relative to `base`; a bad pair is an "error" line, never an
        exception."""
        return self._aligner.align_line(text, str(base), line, list)

    def describe(self) -> str:
        """The models and where they run, in words."""
        return self._aligner.describe()

    @property
    def options_hash(self) -> str:
        """What `relpose batch` records of the models and options ("options_hash"): a rerun
        skips the pairs finished with the same."""
        return self._aligner.options_hash

    def __repr__(self) -> str:
        return repr(self._aligner)
