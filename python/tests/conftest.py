"""Shared fixtures: the repository, the relpose binary (for comparing with the command line),
one aligner for the whole session."""

import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def root() -> pathlib.Path:
    return ROOT


@pytest.fixture(scope="session")
def relpose_bin() -> str:
    """The command line: RELPOSE_BIN, else the one `cargo test` built, else built now."""
    given = os.environ.get("RELPOSE_BIN")
    if given:
        return given
    for profile in ("debug", "release"):
        path = ROOT / "target" / profile / "relpose"
        if path.is_file():
            return str(path)
    subprocess.run(["cargo", "build", "--bin", "relpose"], cwd=ROOT, check=True)
    return str(ROOT / "target" / "debug" / "relpose")


@pytest.fixture(scope="session")
def aligner():
    import relpose

    return relpose.Aligner()


@pytest.fixture(scope="session")
def sample(root):
    import relpose

    return (
        relpose.Frame.load(str(root / "assets/sample/frame-000010")),
        relpose.Frame.load(str(root / "assets/sample/frame-000050")),
    )
