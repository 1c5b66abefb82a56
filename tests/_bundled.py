"""The redistributable real recordings a fresh clone has, for tests that must run without ../shared.

Two CMU Graphics Lab full-body captures (41-marker set ``cmu41``, 120 Hz; joint centres, Y up, as
:func:`coach_live.io.load_motion` gives them):

- :func:`cmu_02_05`: subject 02 trial 05, the package's own data (``coach_live/data``); 1854
  frames (15.45 s).  The subject stays in place (pelvis < 0.2 m); the right hand makes 5 fast
  movements above 3 m/s.
- :func:`dribble_shoot`: basketball dribble and shoot, bundled under ``tests/data`` at the shared
  corpus's path (``DRIBBLE_SHOOT``); 494 frames (4.12 s), its times starting at 1.55 s (header
  frame 187); the subject travels about 4.3 m (along +X in the file, the loaded +Z).

Facts from the shared data README.  Each loader reads its file once per test session and returns
a fresh copy every call, so a test may change what it gets.
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache
from pathlib import Path

from coach_live.model import Motion

#: Relative path (shared corpus and ``tests/data``) of the bundled dribble-and-shoot recording.
DRIBBLE_SHOOT = "optical/cmu/cmu_dribble_shoot_basketball.c3d"


def cmu_02_05_path() -> Path:
    """The package's bundled CMU 02_05 C3D file."""
    from coach_live.paths import bundled_data_dir

    return bundled_data_dir() / "cmu_02_05.c3d"


def dribble_shoot_path() -> Path:
    """The bundled CMU dribble-and-shoot C3D file (the shared copy when present: the same bytes)."""
    from conftest import shared_file

    return shared_file(DRIBBLE_SHOOT)


@cache
def _loaded(path: str) -> Motion:
    from coach_live.io import load_motion

    return load_motion(path)


def _copy(m: Motion) -> Motion:
    return replace(m, times=m.times.copy(), positions=m.positions.copy(), valid=m.valid.copy(),
                   meta=dict(m.meta))


def cmu_02_05() -> Motion:
    """CMU 02_05 as joint centres (a copy of the once-loaded recording)."""
    return _copy(_loaded(str(cmu_02_05_path())))


def dribble_shoot() -> Motion:
    """The CMU dribble-and-shoot as joint centres (a copy of the once-loaded recording)."""
    return _copy(_loaded(str(dribble_shoot_path())))
