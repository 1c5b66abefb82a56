"""``load_expert`` over a real engine's control socket reads only what the operator allowed.

Allowed: a stored expert by name (``COACH_LIVE_HOME/experts``), and files inside a folder given
with ``--expert-dir``.  Everything else (a file elsewhere, one that does not exist, a ``..`` or
a symlink out of the folder, a name with a trailing newline) gets the same one-line answer, so
the control socket cannot be used to learn which paths exist on the engine's machine.
"""

from __future__ import annotations

import os

import pytest

from _runtime_util import cmu_expert, control, ipc, start, stop, wait_for

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    """An engine process with a store holding 'dj2', an allowed folder holding dj3.npz, and an
    expert file (dj1.npz) outside both."""
    d = tmp_path_factory.mktemp("access")
    home, allowed, outside = d / "home", d / "allowed", d / "outside"
    for folder in (home / "experts", allowed, outside):
        folder.mkdir(parents=True)
    for k, path in ((1, outside / "dj1.npz"), (2, home / "experts" / "dj2.npz"), (3, allowed / "dj3.npz")):
        cmu_expert(k, path)                    # experts cmu1..cmu3 of the bundled CMU 02_05
    os.symlink(outside / "dj1.npz", allowed / "escape.npz")
    eps = {k: ipc(d, k) for k in ("frames", "feedback", "control")}
    proc = start("engine", "--frames", eps["frames"], "--feedback", eps["feedback"], "--control",
                 eps["control"], "--expert", str(allowed / "dj3.npz"), "--expert-dir", str(allowed),
                 env={"COACH_LIVE_HOME": str(home)})
    wait_for(lambda: proc.poll() is not None or _alive(eps["control"]), 60)
    assert proc.poll() is None, proc.communicate()
    yield {"control": eps["control"], "allowed": allowed, "outside": outside}
    stop(proc)


def _alive(endpoint: str) -> bool:
    try:
        return control(endpoint, {"cmd": "stats"}, timeout_s=0.5)["ok"]
    except TimeoutError:
        return False


def _load(engine, spec: str) -> dict:
    return control(engine["control"], {"cmd": "load_expert", "expert": spec, "performer": "p1"})


def test_stored_names_and_files_in_an_allowed_folder_load(engine):
    reply = _load(engine, "dj2")
    assert reply["ok"] and reply["expert"] == "cmu2" and reply["joints"]
    assert _load(engine, str(engine["allowed"] / "dj3.npz"))["expert"] == "cmu3"


def test_anything_else_gets_one_answer_whether_it_exists_or_not(engine):
    allowed, outside = engine["allowed"], engine["outside"]
    specs = [str(outside / "dj1.npz"),             # exists, outside the folders
             str(outside / "missing.npz"),         # does not exist, outside
             str(allowed / "missing.npz"),         # does not exist, inside
             str(allowed / ".." / "outside" / "dj1.npz"),  # climbs out
             str(allowed / "escape.npz"),          # a symlink out of the folder
             "/etc/passwd", "/etc", "dj2\n", "no_such_expert"]
    replies = [_load(engine, spec) for spec in specs]
    assert not any(r["ok"] for r in replies)
    texts = {r["error"].replace(repr(spec), "SPEC") for r, spec in zip(replies, specs)}
    assert len(texts) == 1, texts
    assert "--expert-dir" in texts.pop()
