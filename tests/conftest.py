"""Shared fixtures.  Real data lives in ``../shared/data`` (beside the checkout) or wherever
``COACH_LIVE_SHARED_DATA`` points; tests that need it skip with a clear reason when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BUNDLED = REPO / "tests" / "data"

# Lab Streaming Layer stays on loopback in every test process and every CLI a test starts
# (they inherit the environment): liblsl reads LSLAPICFG once, at its first call, so it is set
# here, before any test module imports pylsl, and overrides a developer's own.  The file keeps
# discovery to 127.0.0.1 (machine scope, no multicast, no IPv6); see docs/lsl.md.
os.environ["LSLAPICFG"] = str(BUNDLED / "lsl_api.cfg")


def _shared_data_dir() -> Path:
    env = os.environ.get("COACH_LIVE_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


SHARED_DATA = _shared_data_dir()


def shared_file(relative: str) -> Path:
    """Path of a file of the shared real-data corpus, or skip the test when it is absent.

    The redistributable files are also bundled under ``tests/data`` at the same relative path
    (byte-for-byte copies, licences beside them; see ``tests/data/README.md``), so a fresh clone
    without ``../shared`` still runs the tests that read them."""
    for root in (SHARED_DATA, BUNDLED):
        path = root / relative
        if path.exists():
            return path
    pytest.skip(f"real data '{relative}' not found under {SHARED_DATA} "
                "(set COACH_LIVE_SHARED_DATA to the shared/data folder to run this test)")


@pytest.fixture
def shared() -> "type[shared_file]":
    """``shared('optical/cmu/cmu_02_05.c3d')`` → path, or skip."""
    return shared_file


@pytest.fixture(autouse=True)
def _isolated_user_data(tmp_path_factory, monkeypatch):
    """Stored experts go to a per-test folder, never the user's real data directory."""
    monkeypatch.setenv("COACH_LIVE_HOME", str(tmp_path_factory.mktemp("coach_live_home")))


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels():
    """Compile (or load) the engine's and the NatNet driver's kernels once before any test, so
    the engine and driver processes the tests start load them from numba's on-disk cache
    instead of each compiling them on its own."""
    from coach_live.engine.expert import Expert
    from coach_live.engine.warmup import warm_up
    from coach_live.io import load_motion
    from coach_live.paths import bundled_data_dir

    warm_up(Expert.build(load_motion(bundled_data_dir() / "cmu_02_05.c3d"), "warm-up"))
    from drivers.natnet.labels import load_linear_joints

    load_linear_joints()            # the NatNet driver's (its driver processes load it at start)


@pytest.fixture(scope="module")
def gl():
    """One offscreen viewer (``_viewer_util.SIZE``) per rendering test module; skip without EGL."""
    from _viewer_util import offscreen_viewer

    viewer = offscreen_viewer()
    yield viewer
    viewer.release()
