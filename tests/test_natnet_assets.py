"""The NatNet driver on every asset combination Motive streams, simulator ↔ driver on loopback UDP.

Motive streams labelled markers of a marker set, a skeleton, or both; its usual set-up is a
skeleton plus the skeleton's marker set, whose labels (Motive's own marker names) match none of
our marker-set configs.  Assets also come and go mid-stream.  Each case is checked value by
value against ``load_motion`` of the same file (the file importer, not the driver's code).
The file is the bundled CMU dribble-and-shoot (41 markers of the ``cmu41`` set, 120 Hz, its
times starting at 1.55 s); the asset combinations also run on the bundled wheelchair racing
(``ktk_racing``, about 70 Hz), whose missing markers leave joints invalid in every asset.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from coach_live.io import load_motion
from _bundled import dribble_shoot_path
from conftest import shared_file
from drivers.natnet import protocol as P
from drivers.natnet.driver import NatNetDriver
from simulators.natnet.recording import Recording, load_recording
from simulators.natnet.server import NatNetServer

DEADLINE_S = 20.0


@pytest.fixture(scope="module")
def recording():
    path = dribble_shoot_path()
    return load_recording(path), load_motion(path)


@pytest.fixture(scope="module")
def racing():
    path = shared_file("optical/kineticstoolkit/racing_full.c3d")
    return load_recording(path), load_motion(path)


def _unmatched(rec: Recording) -> Recording:
    """The same recording with labels no marker set knows (as Motive names a skeleton's markers)."""
    return dataclasses.replace(rec, set_name="Skeleton_1",
                               labels=tuple(f"Skeleton_1_M{k:02d}" for k in range(len(rec.labels))))


def _collect(driver: NatNetDriver, n: int, until=None) -> list:
    frames: list = []
    deadline = time.monotonic() + DEADLINE_S
    while len(frames) < n:
        assert time.monotonic() < deadline, f"only {len(frames)} of {n} frames within {DEADLINE_S} s"
        frames += driver.read(0.05)
        if until is not None and frames and until(frames[-1]):
            break
    return frames


def _assert_matches_motion(frames: list, motion, joints: tuple[str, ...]) -> None:
    """Each frame's joint centres equal the importer's at the frame's time, to float32 rounding."""
    for f in frames:
        assert f.joints == joints
        k = int(round((f.time_s - motion.times[0]) * motion.rate_hz)) % len(motion.times)
        want = motion.positions[k, [motion.joints.index(j) for j in joints]]
        ok = motion.valid[k, [motion.joints.index(j) for j in joints]]
        np.testing.assert_array_equal(f.valid, ok)
        np.testing.assert_allclose(f.positions[ok], want[ok], rtol=0, atol=4e-7)


def _server(rec: Recording, **kw) -> NatNetServer:
    kw.setdefault("speed", 4.0)
    return NatNetServer(rec, command_port=0, data_port=0, wait_for_client=True, **kw).start()


@pytest.mark.parametrize("skeleton,markers,source", [
    (False, True, "auto"),          # markers only
    (True, False, "auto"),          # skeleton only
    (True, True, "auto"),           # both: the markers win
    (True, True, "skeleton"),       # both, skeleton asked for
    (True, False, "skeleton"),
], ids=["markers", "skeleton", "both", "both-skeleton", "skeleton-skeleton"])
@pytest.mark.parametrize("which", ["recording", "racing"], ids=["cmu41", "ktk_racing"])
def test_each_asset_combination_gives_the_importers_joint_centres(request, which, skeleton, markers, source):
    rec, motion = request.getfixturevalue(which)
    with _server(rec, skeleton=skeleton, markers=markers) as server, \
            NatNetDriver("127.0.0.1", command_port=server.command_port, source=source) as driver:
        frames = _collect(driver, 40)
    assert driver.stats.errors == 0 and driver.stats.malformed == 0
    _assert_matches_motion(frames, motion, motion.joints)
    if which == "racing":
        assert not all(f.valid.all() for f in frames)            # invalid joints were exercised


def test_skeleton_with_unmatched_marker_labels_falls_back_to_the_skeleton(recording):
    """Motive's usual set-up: a skeleton plus a marker set no config matches (crashed before)."""
    rec, motion = recording
    with _server(_unmatched(rec), skeleton=True) as server, \
            NatNetDriver("127.0.0.1", command_port=server.command_port) as driver:
        frames = _collect(driver, 40)
    assert driver.stats.errors == 0
    _assert_matches_motion(frames, motion, motion.joints)


def test_unmatched_labels_without_skeleton_is_a_counted_error_not_a_crash(recording):
    rec, _ = recording
    with _server(_unmatched(rec), speed=1.0) as server, \
            NatNetDriver("127.0.0.1", command_port=server.command_port) as driver:
        deadline = time.monotonic() + DEADLINE_S
        while driver.stats.errors == 0:
            assert time.monotonic() < deadline, "the unusable MODELDEF was never reported"
            assert driver.read(0.05) == []
        assert driver.joints is None
        assert "marker set" in driver.stats.last_error and "\n" not in driver.stats.last_error


def test_markers_only_source_refuses_unmatched_labels_even_with_a_skeleton(recording):
    rec, _ = recording
    with _server(_unmatched(rec), skeleton=True, speed=1.0) as server, \
            NatNetDriver("127.0.0.1", command_port=server.command_port, source="markers") as driver:
        deadline = time.monotonic() + DEADLINE_S
        while driver.stats.errors == 0:
            assert time.monotonic() < deadline, "the unusable MODELDEF was never reported"
            assert driver.read(0.05) == []


def test_assets_changing_mid_stream_switch_the_joint_source(recording):
    """Markers only → skeleton only → the skeleton plus its markers under Motive's names (no set
    matches) → matched markers only: every phase gives the importer's joint centres."""
    rec, motion = recording
    sub = ("pelvis", "r_knee", "l_knee")              # a skeleton of three bones: a visible switch
    cols = [motion.joints.index(j) for j in sub]
    cut = dataclasses.replace(rec, joints=sub, joints_pos=motion.positions[:, cols],
                              joints_valid=motion.valid[:, cols])
    renamed = _unmatched(cut)
    with NatNetServer(cut, command_port=0, data_port=0, wait_for_client=True, loop=True).start() as server, \
            NatNetDriver("127.0.0.1", command_port=server.command_port) as driver:
        _assert_matches_motion(_collect(driver, 10), motion, motion.joints)
        server.set_assets(markers=False, skeleton=True)
        _collect(driver, 400, until=lambda f: f.joints == sub)
        _assert_matches_motion(_collect(driver, 10), motion, sub)
        server.set_assets(markers=True, skeleton=True)
        skeleton_desc = server.modeldef.descriptions[1]
        server.set_modeldef(P.ModelDef([P.MarkerSetDescription(renamed.set_name, list(renamed.labels)),
                                        skeleton_desc]))
        _collect(driver, 400, until=lambda f: driver.client.modeldef.descriptions[0].name == renamed.set_name)
        _assert_matches_motion(_collect(driver, 10), motion, sub)
        server.set_assets(markers=True, skeleton=False)
        _collect(driver, 400, until=lambda f: f.joints == motion.joints)
        _assert_matches_motion(_collect(driver, 10), motion, motion.joints)
    assert driver.stats.errors == 0
