"""Review mends of the hardened engine: the stale-feedback rule on a driver whose clock is another
host's, the frames of a performer without an expert still mirrored for a recorder, and the C3D
worker importing nothing from the current folder."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

from coach_live import wire
from coach_live.engine.expert import Expert
from coach_live.io import load_motion
from coach_live.paths import bundled_data_dir
from coach_live.runtime.bus import Subscriber
from coach_live.runtime.engine_proc import EngineProcess
from _runtime_util import ipc


def _engine(tmp_path, **kw) -> EngineProcess:
    motion = load_motion(bundled_data_dir() / "cmu_02_05.c3d")
    Expert.build(motion, "strike", start=0.74, stop=2.2).save(tmp_path / "strike.npz")
    return EngineProcess(str(tmp_path / "strike.npz"), frames=ipc(tmp_path, "frames"),
                         feedback=ipc(tmp_path, "feedback"), control=ipc(tmp_path, "control"), **kw)


def test_a_driver_clock_from_another_host_is_not_read_as_stale(tmp_path):
    """A remote driver's capture stamps come from its own monotonic clock (here 100 s behind the
    engine's): fresh frames must not all be dropped as 100 s old (before: every output stale)."""
    engine = _engine(tmp_path)
    try:
        frames = list(load_motion(bundled_data_dir() / "cmu_02_05.c3d").frames("p1"))[:240]
        for f in frames:
            f = replace(f, capture_ns=time.monotonic_ns() - 100_000_000_000)
            engine.handle(wire.encode_frame(f))
        perf = engine.performers["p1"]
        assert perf.feedback > 150 and perf.stale == 0, (perf.feedback, perf.stale)
    finally:
        engine.close()


def test_frames_of_a_performer_without_an_expert_are_still_mirrored(tmp_path):
    """docs/protocol.md: the output carries every frame received, so a recorder records the whole
    session; a performer the session maps to no expert (no default) is counted unassigned, and
    its frames still reach the output."""
    engine = _engine(tmp_path)
    engine.default_expert = None                 # only p1 has an expert, as a session config maps it
    engine.mapping = {"p1": str(tmp_path / "strike.npz")}
    sub = Subscriber(ipc(tmp_path, "feedback"), ("frame/",))
    try:
        frame = next(load_motion(bundled_data_dir() / "cmu_02_05.c3d").frames("p9"))
        data = wire.encode_frame(frame)
        got = None
        for _ in range(200):                     # until the subscription has reached the engine
            engine.handle(data)
            got = sub.recv(0.02)
            if got is not None:
                break
        assert got is not None and got.kind == "frame" and got.name == "p9"
        assert engine.unassigned > 0 and "p9" not in engine.performers
    finally:
        sub.close()
        engine.close()


def test_the_c3d_worker_imports_nothing_from_the_current_folder(tmp_path):
    """A recording's folder may hold a 'tempfile.py' (or numpy.py): the parser's worker process
    must not import it (before: it ran on the first C3D parse)."""
    marker = tmp_path / "ran"
    (tmp_path / "tempfile.py").write_text(f"open({str(marker)!r}, 'w').write('x')\n")
    cli = Path(sys.executable).with_name("coach-live")       # a console script: cwd is not on its path
    c3d = bundled_data_dir() / "cmu_02_05.c3d"
    out = subprocess.run([str(cli), "inspect", str(c3d), "--json"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and json.loads(out.stdout)["frames"] == 1854, out.stderr
    assert not marker.exists()
