"""Sample times and rates of every motion format are checked at load: npz, BVH and session files
refuse what would crash ``compare`` or the engine later (a rate of 0, times that do not increase,
NaN times) with one line naming the file; a live session keeps its frames in time order and
counts the reordered ones it drops, as the engine dropped them."""

from __future__ import annotations

import numpy as np
import pytest

from coach_live import wire
from coach_live.errors import FormatError
from coach_live.io import load_motion, save_motion
from coach_live.io.session import SessionWriter
from coach_live.model import JOINTS, Frame, Motion

J = ("chest", "pelvis", "r_knee")


def _motion(times, rate_hz: float = 100.0) -> Motion:
    n = len(times)
    pos = np.tile(np.array([[0.0, 1.4, 0.0], [0.0, 1.0, 0.0], [0.1, 0.5, 0.0]]), (n, 1, 1))
    return Motion(times=np.asarray(times, float), positions=pos, valid=np.ones((n, 3), bool), joints=J,
                  rate_hz=rate_hz)


@pytest.mark.parametrize("times, rate, needle", [
    ([0.0, 0.01, 0.01, 0.03], 100.0, "time does not increase at frame 3"),
    ([0.0, 0.02, 0.01], 100.0, "time does not increase at frame 3"),
    ([0.0, float("nan"), 0.02], 100.0, "the time of frame 2 is missing"),
    ([float("nan")] * 3, 100.0, "every time is missing"),
    ([0.0, 0.01, 0.02], 0.0, "sample rate 0.0 Hz is not a positive number"),
    ([0.0, 0.01, 0.02], -100.0, "sample rate -100.0 Hz"),
])
def test_npz_with_bad_times_or_rate_is_refused_in_one_line(tmp_path, times, rate, needle):
    path = tmp_path / "bad.npz"
    save_motion(_motion(times, rate), path)
    with pytest.raises(FormatError, match=needle) as err:
        load_motion(path)
    assert "\n" not in str(err.value) and "bad.npz" in str(err.value)


def test_npz_with_increasing_times_loads(tmp_path):
    save_motion(_motion([0.0, 0.01, 0.03]), tmp_path / "ok.npz")
    assert load_motion(tmp_path / "ok.npz").times.tolist() == [0.0, 0.01, 0.03]


def _bvh(frame_time: str) -> str:
    return ("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n"
            "  JOINT LeftUpLeg\n  {\n    OFFSET 0.1 0 0\n    CHANNELS 0\n    End Site\n    {\n"
            "      OFFSET 0 -0.4 0\n    }\n  }\n}\n"
            f"MOTION\nFrames: 2\nFrame Time: {frame_time}\n0 1 0\n0 1.01 0\n")


@pytest.mark.parametrize("frame_time", ["0", "-0.01", "nan", "inf"])
def test_bvh_frame_time_must_be_a_positive_number(tmp_path, frame_time):
    path = tmp_path / "bad.bvh"
    path.write_text(_bvh(frame_time))
    with pytest.raises(FormatError, match="Frame Time") as err:
        load_motion(path)
    assert "\n" not in str(err.value)


def _session(path, times) -> None:
    with SessionWriter(path, {"origin": "test"}) as w:
        for k, t in enumerate(times):
            f = Frame("p1", k, t, 0, JOINTS, np.zeros((21, 3)), np.ones(21, bool), source="optical")
            w.write(k * 10_000_000, wire.encode_frame(f, send_ns=k))


def test_a_session_keeps_frames_in_time_order_and_counts_the_dropped(tmp_path):
    path = tmp_path / "live.session"
    _session(path, [0.0, 0.01, 0.005, 0.02, 0.02, float("nan"), 0.03])  # reordered, duplicate, NaN
    m = load_motion(path)
    assert m.times.tolist() == [0.0, 0.01, 0.02, 0.03]
    assert m.meta["dropped_out_of_order"] == 3 and m.rate_hz == pytest.approx(100.0)


@pytest.mark.parametrize("times, needle", [([0.5], "sample rate 0.0 Hz"),
                                           ([float("nan"), float("nan")], "no frame of 'p1' has a valid time")])
def test_a_session_without_a_rate_is_refused_in_one_line(tmp_path, times, needle):
    path = tmp_path / "one.session"
    _session(path, times)
    with pytest.raises(FormatError, match=needle) as err:
        load_motion(path)
    assert "\n" not in str(err.value)


def test_a_session_whose_clock_restarts_is_refused_not_spliced(tmp_path):
    """A looping replay recorded: the second run's times start again at 0; taking the frames later
    than the first run's end would splice two runs into one motion."""
    path = tmp_path / "loop.session"
    _session(path, [0.0, 0.1, 0.2, 0.3, 0.0, 0.1, 0.2, 0.3, 0.4])
    with pytest.raises(FormatError, match=r"restarts at its frame 5 \(0.3 s, then 0 s\)") as err:
        load_motion(path)
    assert "\n" not in str(err.value)

