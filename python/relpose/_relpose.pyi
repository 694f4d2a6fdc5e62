"""Typing stubs of the Rust extension (python/src/lib.rs); `relpose` wraps it."""

from typing import Any, Optional, Sequence

import numpy as np
import numpy.typing as npt

__version__: str

class Frame:
    def __init__(
        self,
        color: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.float32],
        k: npt.NDArray[np.float64],
        dist: Optional[Sequence[float]] = None,
        name: Optional[str] = None,
    ) -> None: ...
    @staticmethod
    def load(spec: str, base: Optional[str] = None) -> "Frame": ...
    @property
    def width(self) -> Optional[int]: ...
    @property
    def height(self) -> Optional[int]: ...
    @property
    def color(self) -> Optional[npt.NDArray[np.uint8]]: ...
    @property
    def depth(self) -> Optional[npt.NDArray[np.float32]]: ...
    @property
    def K(self) -> Optional[npt.NDArray[np.float64]]: ...
    @property
    def camera_to_world(self) -> Optional[npt.NDArray[np.float64]]: ...

class Hypothesis:
    """One of the best distinct hypotheses."""
    @property
    def pose(self) -> npt.NDArray[np.float64]:
        """The pose A→B, 4x4."""
    @property
    def source(self) -> str:
        """Where it came from (a step's mode, the geometric match, the identity)."""
    @property
    def confidence(self) -> float: ...
    @property
    def probability(self) -> Optional[float]:
        """The calibrated chance that its rotation error is under 10°."""

class Alignment:
    """What aligning a pair gave; to_dict() is what `relpose align --json` writes."""
    @property
    def pose(self) -> npt.NDArray[np.float64]:
        """The pose mapping A's camera frame into B's (p_B = R p_A + t), 4x4 float64."""
    @property
    def confidence(self) -> float:
        """The pipeline's confidence in its answer, 0 to 1."""
    @property
    def probability(self) -> Optional[float]:
        """The calibrated chance that the rotation error is under 10°."""
    @property
    def fallback(self) -> bool:
        """True where no hypothesis was probably right and the pose is the identity."""
    @property
    def hypotheses(self) -> list[Hypothesis]:
        """The best distinct hypotheses, the answer first (unless it fell back)."""
    @property
    def steps(self) -> list[dict[str, Any]]:
        """Each recurrent step's answer."""
    @property
    def timings(self) -> dict[str, float]:
        """Seconds per stage and in all."""
    def to_dict(self) -> dict[str, Any]:
        """Everything, as the JSON `relpose align --json` writes."""

class Aligner:
    def __init__(
        self,
        device: str = "auto",
        weights: Optional[str] = None,
        params: Optional[str] = None,
        fallback: bool = False,
    ) -> None: ...
    def align(self, a: Frame, b: Frame) -> Alignment: ...
    def align_line(self, text: str, base: str, line: int = 1, list: str = "pairs.jsonl") -> str: ...
    def describe(self) -> str: ...
    @property
    def options_hash(self) -> str: ...

class ResultsFile:
    """A results file written as `relpose batch` writes one: locked for one run (another
    run's open raises BlockingIOError), the earlier results read (a torn last line cut off),
    whole lines appended."""
    def __init__(self, path: str, options_hash: str) -> None: ...
    def finished(self, text: str) -> bool:
        """Whether the pair list's line `text` has an answer under these options (each answer
        counts once)."""
    def append(self, line: str) -> None:
        """Appends one results line (JSON text, as Aligner.align_line returns it)."""
    @property
    def torn(self) -> bool:
        """Whether opening cut off a torn last line."""
    def close(self) -> None:
        """Releases the lock (also at the end of a with block)."""
    def __enter__(self) -> "ResultsFile": ...
    def __exit__(self, *args: Any) -> None: ...

def line_hash(text: str) -> str:
    """What `relpose batch` records of a pair list's line ("input_hash")."""
