"""Heading reset and recalibration end to end, over real ZeroMQ sockets on loopback: an engine
control request → ``command/<id>`` on the engine's output → the driver process's command
subscriber → the driver's own method, on its reading thread; the outcome in the driver's status
(relayed by the engine); the viewer's key and button; ``coach-live control``.

The Xbus driver reads a virtual MTi on a pty whose pelvis sensor turns 90° after the
calibration pose; a heading reset turns the joint centres back to the calibration heading.
Small drivers defined here (real :class:`drivers.base.Driver` subclasses streaming the bundled
CMU 02_05 joint centres) check the rest: the reading thread, recalibration restarting the
engine's stream, an engine restart, an op a driver lacks.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

from _runtime_util import REPO, cmu_expert, cmu_learner, free_tcp, ipc, wait_for
from coach_live import wire
from coach_live.cli import main as cli_main
from coach_live.model import Frame
from coach_live.runtime.bus import Publisher, Subscriber
from coach_live.runtime.control import ControlClient
from coach_live.runtime.engine_proc import EngineProcess
from coach_live.runtime.security import SecurityError, generate_keys, load_keys
from drivers.base import Driver
from drivers.publish import add_publisher_arguments, open_frames_publisher, publish_frames

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

RATE = 120.0  #: the small drivers' frame rate (CMU 02_05's)


# ----------------------------------------------------------------------------- helpers

@pytest.fixture(scope="module")
def expert(tmp_path_factory) -> Path:
    return cmu_expert(1, tmp_path_factory.mktemp("expert") / "cmu1.npz")


class RecordingEngine(EngineProcess):
    """The real engine, keeping every control request that reached its control socket."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.requests: list[dict] = []

    def control(self, request: dict) -> dict:
        self.requests.append(request)
        return super().control(request)


@contextmanager
def engine(expert: Path, eps: dict[str, str], **kw) -> Iterator[RecordingEngine]:
    """An engine serving ``eps`` (frames, feedback, control) in a thread until the block ends."""
    proc = RecordingEngine(str(expert), frames=eps["frames"], feedback=eps["feedback"], control=eps["control"],
                           status_period_s=0.2, **kw)
    halt = threading.Event()
    thread = threading.Thread(target=proc.run, args=(halt,), daemon=True)
    thread.start()
    try:
        yield proc
    finally:
        halt.set()
        thread.join(10)
        assert not thread.is_alive()


def endpoints(tmp: Path) -> dict[str, str]:
    return {name: ipc(tmp, name) for name in ("frames", "feedback", "control")}


def driver_args(*argv: str) -> argparse.Namespace:
    """A driver's publisher options, parsed as ``coach-live drive ...`` parses them."""
    parser = argparse.ArgumentParser()
    add_publisher_arguments(parser)
    return parser.parse_args(list(argv))


@contextmanager
def driving(driver: Driver, performer: str, *argv: str) -> Iterator[threading.Thread]:
    """``driver`` publishing as a driver process does (``publish_frames``), in a thread."""
    pub = open_frames_publisher(driver_args(*argv))
    stop = threading.Event()
    thread = threading.Thread(target=publish_frames, args=(driver, pub, performer, stop), daemon=True)
    thread.start()
    try:
        yield thread
    finally:
        stop.set()
        thread.join(10)
        assert not thread.is_alive()


def ask(eps: dict[str, str], request: dict, keys=None) -> dict:
    with ControlClient(eps["control"], keys=keys) as client:
        return client.request(request, timeout_s=10.0)


def ask_until_listening(eps: dict[str, str], request: dict, pid: str = "p1", keys=None) -> dict:
    """Send ``request`` until the engine answers that a driver of ``pid`` listens (its
    subscription reaches the engine a moment after the driver connects); the last reply."""
    replies: list[dict] = []

    def heard() -> bool:
        replies.append(ask(eps, request, keys))
        return pid in replies[-1].get("listening", [])

    wait_for(heard, timeout_s=20.0)
    return replies[-1]


def performer_stats(eps: dict[str, str], pid: str = "p1") -> dict:
    return ask(eps, {"cmd": "stats"})["stats"]["performers"].get(pid, {})


class CmuDriver(Driver):
    """Streams CMU 02_05's joint centres (a 2.5 s window, looped) at 120 Hz, like an optical
    driver; records which thread reads."""

    name = "cmu-test"
    source_kind = "optical"

    def __init__(self, performer_id: str = "p1") -> None:
        super().__init__()
        self.performer_id = performer_id
        self.motion = cmu_learner(1)
        self._k = 0
        self._t0 = time.monotonic()
        self.reading_thread: threading.Thread | None = None

    def _read_internal(self, timeout_s: float) -> list[Frame]:
        self.reading_thread = threading.current_thread()
        time.sleep(min(timeout_s, 1.0 / RATE))  # the device's pace
        due = int((time.monotonic() - self._t0) * RATE)
        frames = [self._frame(k) for k in range(self._k, due)]
        self._k = max(self._k, due)
        return frames

    def _frame(self, k: int) -> Frame:
        m, i = self.motion, k % len(self.motion.times)
        return Frame(self.performer_id, k, k / RATE, time.monotonic_ns(), m.joints, m.positions[i],
                     m.valid[i], source=self.source_kind)

    def close(self) -> None:
        pass


class CommandedDriver(CmuDriver):
    """A driver that carries out both operator commands and records each call and its thread."""

    name = "commanded-test"

    def __init__(self, performer_id: str = "p1") -> None:
        super().__init__(performer_id)
        self.calls: list[tuple[str, object, threading.Thread]] = []

    def reset_heading(self, segments: list[str] | None = None) -> None:
        self.calls.append(("reset_heading", segments, threading.current_thread()))

    def recalibrate(self) -> None:
        self.calls.append(("recalibrate", None, threading.current_thread()))


# ----------------------------------------------------------------------------- the Xbus driver

TURN_AT_S, TURN_S = 1.0, 0.5  # the simulated performer turns 90° left, from 1.0 s to 1.5 s


def turning_pelvis(seconds: float = 60.0):
    """One pelvis MTi at 100 Hz: still (the calibration pose), then a 90° turn about the vertical,
    then still again.  Device quaternions (sensor → ENU) with the matching signals."""
    from simulators.imu_synth import ImuRecording

    t = np.arange(0.0, seconds, 0.01)
    yaw = (math.pi / 2) * np.clip((t - TURN_AT_S) / TURN_S, 0.0, 1.0)
    rate = np.gradient(yaw, t)
    quat = np.stack([np.cos(yaw / 2), np.zeros_like(t), np.zeros_like(t), np.sin(yaw / 2)], axis=1)
    acc = np.tile([0.0, 0.0, 9.81], (len(t), 1))   # a yaw keeps gravity on the sensor's z
    gyr = np.stack([np.zeros_like(t), np.zeros_like(t), rate], axis=1)
    mag = np.stack([20 * np.sin(yaw), 20 * np.cos(yaw), np.full_like(t, -40.0)], axis=1)  # north, seen turned
    return ImuRecording("pelvis", t, acc, gyr, mag, quat)


def hips_heading(frame: Frame) -> float:
    """The direction (rad about Y) of the line from the left hip to the right hip."""
    v = frame.positions[frame.joints.index("r_hip")] - frame.positions[frame.joints.index("l_hip")]
    return math.atan2(v[2], v[0])


def angle(a: float, b: float) -> float:
    """a − b, wrapped to (−π, π]."""
    return (a - b + math.pi) % (2 * math.pi) - math.pi


def test_a_heading_reset_from_the_engine_turns_the_xbus_body_back_to_the_calibration_heading(expert, tmp_path):
    from coach_live.inertial.body import Body, template_offsets
    from drivers.xbus.device import MtiDevice
    from drivers.xbus.driver import XbusDriver
    from simulators.xbus.virtual import VirtualMti

    eps = endpoints(tmp_path)
    with engine(expert, eps) as proc:
        out = Subscriber(eps["feedback"], ("frame/p1", "status/"))
        wait_for(lambda: out.recv(0.1) is not None)  # the engine's status: our subscriptions are in
        sim = VirtualMti(turning_pelvis(), link=str(tmp_path / "mti-pelvis"))
        sim.start()
        driver = XbusDriver([MtiDevice(sim.path, "pelvis", quaternion=True)],
                            Body(template_offsets(), {"pelvis": "pelvis"}), "p1", calibration_s=0.5)
        driver.connect()
        frames: list[Frame] = []
        statuses: list[dict] = []

        def take() -> None:
            """What has arrived by now (frames keep coming: never wait for a quiet moment)."""
            for _ in range(500):
                m = out.recv(0.01)
                if m is None:
                    return
                if m.kind == "frame":
                    frames.append(m.body)
                elif m.kind == "status" and m.name == "drive-xbus":
                    statuses.append(m.body)

        try:
            with driving(driver, "p1", "--frames", eps["frames"], "--commands", eps["feedback"]):
                def turned() -> bool:
                    take()
                    return bool(frames) and frames[-1].time_s > TURN_AT_S + TURN_S + 0.2
                wait_for(turned)
                before = [hips_heading(f) for f in frames if f.time_s < TURN_AT_S]
                assert before, "no frame of the calibration pose came through"
                calibration, now = before[0], hips_heading(frames[-1])
                assert abs(abs(angle(now, calibration)) - math.pi / 2) < math.radians(2)  # the performer turned
                wait_for(lambda: "commands" in proc.performers["p1"].hello)   # it repeats with each status
                assert proc.performers["p1"].hello["commands"] == driver.command_ops()
                assert "reset_heading" in driver.command_ops()

                reply = ask_until_listening(eps, {"cmd": "reset_heading", "performer": "p1"})
                assert reply == {"ok": True, "op": "reset_heading", "forwarded": ["p1"], "unsupported": [],
                                 "listening": ["p1"]}
                frames.clear()

                def back() -> bool:
                    take()
                    return bool(frames) and abs(angle(hips_heading(frames[-1]), calibration)) < math.radians(1)
                wait_for(back)
                wait_for(lambda: take() or any(s["commands"] >= 1 for s in statuses))
                done = next(s for s in statuses if s["commands"] >= 1)
                assert done["last_command"] == "reset_heading done" and done["performer"] == "p1"

                # a segment without a sensor: the engine forwards it, the driver refuses and says why
                ask(eps, {"cmd": "reset_heading", "performer": "p1", "segments": ["r_thigh"]})
                wait_for(lambda: take() or any(s["command_errors"] >= 1 for s in statuses))
                refused = next(s for s in statuses if s["command_errors"] >= 1)
                assert "r_thigh" in refused["last_command"] and "no sensor" in refused["last_command"]
                seen = len(frames)
                wait_for(lambda: take() or len(frames) > seen + 20)        # frames read after the refusal
                assert abs(angle(hips_heading(frames[-1]), calibration)) < math.radians(1)  # it changed nothing

                # recalibration: the driver ends its stream (the engine restarts the performer) and,
                # the performer standing still where it turned, calibrates on the heading it faces now
                assert performer_stats(eps)["streams_ended"] == 0
                ask(eps, {"cmd": "recalibrate", "performer": "p1"})
                wait_for(lambda: performer_stats(eps)["streams_ended"] == 1)
                frames.clear()

                def recalibrated() -> bool:
                    take()
                    return bool(frames) and abs(angle(hips_heading(frames[-1]), now)) < math.radians(2)
                wait_for(recalibrated)
                assert any(s["last_command"] == "recalibrate done" for s in statuses)
        finally:
            sim.stop()
            out.close()


# ----------------------------------------------------------------------------- driver side

def test_driver_command_checks_the_request_strictly_and_counts_every_outcome():
    driver = CommandedDriver()
    assert driver.command({"op": "reset_heading", "segments": ["r_thigh", "l_thigh"]}) == \
        {"ok": True, "op": "reset_heading"}
    assert driver.command({"op": "reset_heading"}) == {"ok": True, "op": "reset_heading"}
    assert driver.command({"op": "recalibrate"}) == {"ok": True, "op": "recalibrate"}
    assert [c[:2] for c in driver.calls] == [("reset_heading", ["r_thigh", "l_thigh"]), ("reset_heading", None),
                                            ("recalibrate", None)]
    bad = {"fly": "unknown driver command op 'fly'", "x": "must be a JSON object",
           "segments=[]": "segments must be a list of 1 to 32", "segments=dup": "name a segment twice",
           "segments=Upper": "is not a segment name", "recalibrate+segments": "recalibrate takes no arguments",
           "extra": "reset_heading takes only segments, not 'speed'"}
    requests = {"fly": {"op": "fly"}, "x": ["reset_heading"], "segments=[]": {"op": "reset_heading", "segments": []},
                "segments=dup": {"op": "reset_heading", "segments": ["r_thigh", "r_thigh"]},
                "segments=Upper": {"op": "reset_heading", "segments": ["R_Thigh"]},
                "recalibrate+segments": {"op": "recalibrate", "segments": ["r_thigh"]},
                "extra": {"op": "reset_heading", "speed": 2}}
    for key, request in requests.items():
        reply = driver.command(request)
        assert reply["ok"] is False and bad[key] in reply["error"], (key, reply)
    assert len(driver.calls) == 3  # none of them reached the driver's methods
    status = driver.status()
    assert (status["commands"], status["command_errors"]) == (3, len(requests))
    assert status["last_command"].startswith("reset_heading refused: reset_heading takes only segments")


def test_a_driver_without_the_op_refuses_it_and_a_failing_method_is_counted_not_raised():
    plain = CmuDriver()
    assert plain.command_ops() == []
    reply = plain.command({"op": "reset_heading"})
    assert reply == {"ok": False, "op": "reset_heading",
                     "error": "driver 'cmu-test' does not support reset_heading; it supports no commands"}
    assert plain.stats.command_errors == 1 and plain.stats.commands == 0

    class Broken(CommandedDriver):
        def recalibrate(self) -> None:
            raise ZeroDivisionError("division by zero")

    broken = Broken()
    assert broken.command({"op": "recalibrate"}) == {"ok": False, "op": "recalibrate",
                                                     "error": "ZeroDivisionError: division by zero"}
    assert broken.stats.last_command == "recalibrate refused: ZeroDivisionError: division by zero"


def test_commands_run_on_the_reading_thread_and_a_recalibration_restarts_the_engines_stream(expert, tmp_path):
    eps = endpoints(tmp_path)
    driver = CommandedDriver()
    with engine(expert, eps) as proc, driving(driver, "p1", "--frames", eps["frames"], "--commands", eps["feedback"]):
        wait_for(lambda: performer_stats(eps).get("frames", 0) > 30)
        assert performer_stats(eps)["streams_ended"] == 0
        wait_for(lambda: "commands" in proc.performers["p1"].hello)   # the first hello may be lost: it repeats
        assert proc.performers["p1"].hello["commands"] == ["reset_heading", "recalibrate"]
        reply = ask_until_listening(eps, {"cmd": "recalibrate", "performer": "p1"})
        assert reply["forwarded"] == ["p1"] and reply["listening"] == ["p1"]
        wait_for(lambda: driver.calls)
        op, _, thread = driver.calls[-1]
        assert op == "recalibrate" and thread is driver.reading_thread  # never a thread of its own
        # the driver's end restarted the performer: the old comparator was flushed, frames go on
        wait_for(lambda: performer_stats(eps)["streams_ended"] >= 1)
        frames = performer_stats(eps)["frames"]
        wait_for(lambda: performer_stats(eps)["frames"] > frames + 30)
        ask(eps, {"cmd": "reset_heading", "performer": "p1", "segments": ["r_thigh"]})
        wait_for(lambda: driver.calls[-1][0] == "reset_heading")
        assert driver.calls[-1][1] == ["r_thigh"] and driver.calls[-1][2] is driver.reading_thread
        assert performer_stats(eps)["streams_ended"] == len([c for c in driver.calls if c[0] == "recalibrate"])


def test_the_driver_survives_an_engine_restart_and_hears_the_new_engine(expert, tmp_path):
    """The driver streams on while no engine runs (its publisher drops, its command subscriber
    waits) and, once an engine binds the same endpoints again, frames and commands flow."""
    eps = {name: free_tcp() for name in ("frames", "feedback", "control")}
    driver = CommandedDriver()
    with driving(driver, "p1", "--frames", eps["frames"], "--commands", eps["feedback"]) as thread:
        with engine(expert, eps):
            ask_until_listening(eps, {"cmd": "reset_heading", "performer": "p1"})
            wait_for(lambda: len(driver.calls) >= 1)
        read = driver.stats.frames
        wait_for(lambda: driver.stats.frames > read + 30)   # no engine: it keeps reading
        assert thread.is_alive()
        calls = len(driver.calls)
        with engine(expert, eps):
            reply = ask_until_listening(eps, {"cmd": "reset_heading", "performer": "p1"})
            assert reply["listening"] == ["p1"]
            wait_for(lambda: len(driver.calls) > calls)
            wait_for(lambda: performer_stats(eps).get("frames", 0) > 30)  # frames reach the new engine
    assert driver.stats.command_errors == 0


def test_a_driver_without_an_engine_streams_on_and_off_loopback_commands_need_keys(tmp_path):
    frames_ep = ipc(tmp_path, "frames")
    sink = Subscriber(frames_ep, ("frame/p1",), bind=True)
    driver = CmuDriver()
    try:
        with driving(driver, "p1", "--frames", frames_ep, "--commands", ipc(tmp_path, "no-engine-here")):
            wait_for(lambda: sink.recv(0.1) is not None)
            wait_for(lambda: driver.stats.frames > 60)
    finally:
        sink.close()
    with pytest.raises(SecurityError, match="refusing to connect to tcp://10.1.2.3:5561 without encryption"):
        open_frames_publisher(driver_args("--frames", frames_ep, "--commands", "tcp://10.1.2.3:5561"))
    pub = open_frames_publisher(driver_args("--frames", frames_ep, "--no-commands"))
    assert pub.commands is None
    pub.close()
    with pytest.raises(SystemExit):
        driver_args("--commands", "ipc:///x", "--no-commands")


def test_an_op_the_driver_lacks_is_refused_by_the_engine_from_its_hello_and_by_the_driver_itself(expert, tmp_path):
    eps = endpoints(tmp_path)
    driver = CmuDriver()
    with engine(expert, eps) as proc, driving(driver, "p1", "--frames", eps["frames"], "--commands", eps["feedback"]):
        wait_for(lambda: performer_stats(eps).get("frames", 0) > 0 and "commands" in proc.performers["p1"].hello)
        reply = ask(eps, {"cmd": "recalibrate", "performer": "p1"})
        assert reply == {"ok": False, "error": "the driver of performer 'p1' (optical source) does not support "
                                               "recalibrate; it supports no commands"}
    # an engine that has not seen the hello forwards it: the driver refuses, counts, and goes on
    fake_output = Publisher(ipc(tmp_path, "fake-output"), bind=True)
    driver = CmuDriver()
    try:
        with driving(driver, "p1", "--frames", ipc(tmp_path, "frames2"), "--commands", ipc(tmp_path, "fake-output")):
            assert fake_output.wait_subscribed("command/p1\x00", 10.0)
            fake_output.send_raw(b"command/p1\x00 not a message")
            fake_output.send_raw(wire.encode_command("p10", {"op": "reset_heading"}))  # another performer's
            fake_output.send_raw(wire.encode_command("p1", {"op": "recalibrate"}))
            wait_for(lambda: driver.stats.command_errors >= 1)
            assert driver.stats.errors == 1 and "undecodable command message" in driver.stats.last_error
            assert driver.stats.command_errors == 1 and driver.stats.commands == 0  # p10's never came
            assert driver.stats.last_command == ("recalibrate refused: driver 'cmu-test' does not support "
                                                 "recalibrate; it supports no commands")
            frames = driver.stats.frames
            wait_for(lambda: driver.stats.frames > frames + 30)
    finally:
        fake_output.close()


def test_commands_reach_a_driver_through_a_keyed_engine_with_the_session_config(expert, tmp_path):
    """``--config`` alone: the driver's frames and command endpoints and its client keys come
    from the session config; the engine's sockets are CURVE servers."""
    generate_keys(tmp_path / "keys", ("coach",))
    eps = {name: free_tcp() for name in ("frames", "feedback", "control")}
    session = tmp_path / "lab.toml"
    session.write_text("[endpoints]\n" + "".join(f'{k} = "{v}"\n' for k, v in eps.items())
                       + '[security]\nkeys_dir = "keys"\nclient = "coach"\n')
    client_keys = load_keys(tmp_path / "keys", "client", "coach")
    driver = CommandedDriver()
    with engine(expert, eps, server_keys=load_keys(tmp_path / "keys", "server")), \
            driving(driver, "p1", "--config", str(session)):
        wait_for(lambda: ask(eps, {"cmd": "stats"}, client_keys)["stats"]["frames"] > 0)
        ask_until_listening(eps, {"cmd": "reset_heading", "performer": "p1"}, keys=client_keys)
        wait_for(lambda: driver.calls)
        assert driver.calls[0][0] == "reset_heading"


# ----------------------------------------------------------------------------- engine side

def test_the_engine_refuses_bad_driver_commands_in_one_line(expert, tmp_path):
    eps = endpoints(tmp_path)
    with engine(expert, eps) as proc:
        cases = [({"cmd": "reset_heading"}, "no performer streams to this engine yet"),
                 ({"cmd": "reset_heading", "performer": "p1", "segments": ["r_thig"]},
                  "unknown segment(s) 'r_thig'; use one of pelvis, trunk"),
                 ({"cmd": "reset_heading", "performer": "p1", "segments": "r_thigh"}, "segments must be a list"),
                 ({"cmd": "recalibrate", "performer": "p1", "segments": ["r_thigh"]}, "recalibrate takes no arguments"),
                 ({"cmd": "reset_heading", "performer": "p1", "speed": 1}, "takes only segments, not 'speed'"),
                 ({"cmd": "recalibrate", "performer": 7}, "performer must be a performer id"),
                 ({"cmd": "recalibrate", "performer": ""}, "bad topic name")]
        for request, error in cases:
            reply = ask(eps, request)
            assert reply["ok"] is False and error in reply["error"] and "\n" not in reply["error"], (request, reply)
        assert "" not in proc.performers and 7 not in proc.performers and "7" not in proc.performers
        # a command at the size and nesting limits of every control request
        huge = {"cmd": "reset_heading", "performer": "p1", "segments": ["r_thigh"] * 20000}
        assert "more than the" in ask(eps, huge)["error"]
        nested: list = []
        for _ in range(40):
            nested = [nested]
        assert "levels deep" in ask(eps, {"cmd": "reset_heading", "performer": "p1", "segments": nested})["error"]
        # p1 does not stream yet: refused, and no performer is made for it
        reply = ask(eps, {"cmd": "recalibrate", "performer": "p1"})
        assert not reply["ok"] and "no performer 'p1' streams to this engine yet" in reply["error"]
        assert "p1" not in proc.performers and proc.requests[-1] == {"cmd": "recalibrate", "performer": "p1"}
        assert ask(eps, {"cmd": "stats"})["stats"]["control_errors"] == len(cases) + 3


# ----------------------------------------------------------------------------- the CLI

def test_control_cli_sends_the_command_and_says_what_became_of_it(expert, tmp_path, capsys):
    eps = endpoints(tmp_path)
    driver = CommandedDriver()
    deaf = CmuDriver("p2")   # streams, but does not listen for commands
    with engine(expert, eps) as proc, driving(driver, "p1", "--frames", eps["frames"], "--commands", eps["feedback"]), \
            driving(deaf, "p2", "--frames", eps["frames"], "--no-commands"):
        ask_until_listening(eps, {"cmd": "reset_heading", "performer": "p1"})
        wait_for(lambda: performer_stats(eps, "p2").get("frames", 0) > 0)
        wait_for(lambda: driver.calls)
        capsys.readouterr()
        assert cli_main(["control", "reset-heading", "--performer", "p1", "--segments", "r_thigh, l_thigh",
                         "--control", eps["control"]]) == 0
        out = capsys.readouterr().out
        assert out == ("heading reset sent to the driver of p1; the driver reports the outcome as last_command in "
                       "its status (status/drive-<name> on the engine's output)\n")
        assert proc.requests[-1] == {"cmd": "reset_heading", "performer": "p1", "segments": ["r_thigh", "l_thigh"]}
        wait_for(lambda: driver.calls[-1][1] == ["r_thigh", "l_thigh"])
        assert cli_main(["control", "recalibrate", "--performer", "p1", "--control", eps["control"]]) == 0
        assert proc.requests[-1] == {"cmd": "recalibrate", "performer": "p1"}
        assert capsys.readouterr().out.startswith("recalibration sent to the driver of p1")

        for argv, error in (
                (["reset-heading", "--performer", "p1", "--segments", "r_thig"],
                 "heading reset refused: unknown segment(s) 'r_thig'"),
                (["recalibrate", "--performer", "p2"], "recalibration reached no driver: no driver of p2 listens "
                                                       "for commands: is the driver running, with --commands"),
                (["recalibrate", "--performer", "p3"], "recalibration refused: no performer 'p3' streams to this "
                                                       "engine yet"),
                ([], "name an action: reset-heading or recalibrate"),
                (["recalibrate", "--timeout", "0"], "--timeout 0 is invalid")):
            assert cli_main(["control", *argv, "--control", eps["control"]] if argv else ["control"]) == 2, argv
            err = capsys.readouterr().err
            assert err.startswith(f"coach-live control: error: {error}") and err.count("\n") == 1, err
        with pytest.raises(SystemExit) as exc:
            cli_main(["control", "reset-heading", "--segments", "r_thigh,,l_thigh"])
        assert exc.value.code == 2 and "has an empty name" in capsys.readouterr().err


def test_control_cli_with_no_engine_fails_in_one_line_within_its_timeout():
    """The real command, as a shell runs it: exit code 2, one line, no traceback, no hang."""
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "coach_live", "control", "recalibrate", "--performer", "p1",
                           "--control", free_tcp(), "--timeout", "0.5"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("coach-live control: error: no control reply from tcp://127.0.0.1:")
    assert "within 0.5 s" in proc.stderr and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert proc.stdout == ""
    assert time.monotonic() - start < 30  # the interpreter's start-up, then half a second of waiting


# ----------------------------------------------------------------------------- the viewer

def test_the_viewer_key_and_button_send_the_commands_and_show_the_answer(gl, expert, tmp_path):
    from coach_live.viewer.camera import OrbitCamera
    from coach_live.viewer.controls import Panel, ask_driver, handle_key
    from coach_live.viewer.hud import HudInfo, status_lines
    from coach_live.viewer.renderer import DRIVER_BUTTON_RGBA, NOTICE_RGBA
    from coach_live.viewer.scene import ViewState
    from coach_live.viewer.sources import ANSWER_S, LiveSource, Timeline
    from _viewer_util import SIZE, feedback, real_pose, rgb_at

    gl.state, gl.camera = ViewState(), OrbitCamera()
    eps = endpoints(tmp_path)
    driver = CommandedDriver()
    with engine(expert, eps) as proc, driving(driver, "p1", "--frames", eps["frames"], "--commands", eps["feedback"]):
        ask_until_listening(eps, {"cmd": "reset_heading", "performer": "p1"})
        wait_for(lambda: driver.calls)
        source = LiveSource(eps["feedback"], performer="p1", control=eps["control"])
        info = HudInfo()
        try:
            wait_for(lambda: gl.show(source, info) is not None)  # live feedback on screen
            panel = Panel(*SIZE)
            pixels = gl.draw(source.current, info, source)
            for op, (x, y, w, h) in panel.driver_buttons().items():   # both buttons drawn, live
                assert np.allclose(rgb_at(pixels, (x + 3, y + 3)), DRIVER_BUTTON_RGBA[:3], atol=0.03), op

            calls = len(driver.calls)
            action = handle_key("H", gl.state, gl.camera)            # the key ...
            assert ask_driver(action, source, info)
            wait_for(lambda: len(driver.calls) > calls)
            assert proc.requests[-1] == {"cmd": "reset_heading", "performer": "p1"}
            wait_for(lambda: gl.show(source, info) is not None
                     and info.notice == "heading reset sent to the driver of p1")

            x, y, w, h = panel.driver_buttons()["recalibrate"]       # ... and the button
            hit = panel.hit(x + w / 2, y + h / 2, driver=True)
            assert hit == "driver:recalibrate" and panel.hit(x + w / 2, y + h / 2) is None
            assert ask_driver(hit.split(":", 1)[1], source, info)
            wait_for(lambda: driver.calls[-1][0] == "recalibrate")
            assert proc.requests[-1] == {"cmd": "recalibrate", "performer": "p1"}
            wait_for(lambda: gl.show(source, info) is not None
                     and info.notice == "recalibration sent to the driver of p1")
            nx, ny, scale = gl.renderer.notice_at(SIZE, info, status_lines(info))
            box = (slice(int(ny), int(ny + gl.renderer.atlas.cell_h * scale)),
                   slice(int(nx), int(nx + len(info.notice) * gl.renderer.atlas.cell_w * scale)))

            def notice_pixels(img: np.ndarray) -> int:
                return int((np.abs(img[box] / 255.0 - NOTICE_RGBA[:3]) < 0.1).all(axis=-1).sum())
            assert notice_pixels(gl.draw(source.current, info, source)) > 50   # the answer is on screen
            assert notice_pixels(gl.draw(source.current, HudInfo(mode="live"), source)) == 0

            # briefly: once ANSWER_S has passed the notice goes, a screenshot's notice stays
            text, _ = source.control.answer
            source.control.answer = (text, time.monotonic() - ANSWER_S - 0.1)
            source.fill(info)
            assert info.notice == ""
            info.notice = "saved shot.png"
            source.fill(info)
            assert info.notice == "saved shot.png"
        finally:
            source.close()

    joints, pose = real_pose()
    recorded = Timeline([feedback(joints, pose, pose, seq=0)], "recorded")
    info = HudInfo()
    assert not ask_driver("reset_heading", recorded, info) and "need a live view" in info.notice
    pixels = gl.draw(feedback(joints, pose, pose), HudInfo(mode="recorded"))
    x, y, _, _ = Panel(*SIZE).driver_buttons()["reset_heading"]
    assert not np.allclose(rgb_at(pixels, (x + 3, y + 3)), DRIVER_BUTTON_RGBA[:3], atol=0.03)  # none offline


def test_tap_names_a_command_and_the_drivers_last_command():
    from coach_live.runtime.tap import describe

    cmd = wire.decode(wire.encode_command("p1", {"op": "reset_heading", "segments": ["r_thigh", "l_thigh"]}))
    line = describe(cmd, 0)
    assert "command" in line and "op=reset_heading segments=r_thigh,l_thigh" in line
    assert "end of stream" not in line
    status = wire.decode(wire.encode_status("drive-xbus", {"fps": 100, "last_command": "recalibrate done"}))
    assert "last_command=recalibrate done" in describe(status, 0)


class ScriptedDriver(Driver):
    """Delivers a fixed list of frames once ``go`` is set, then nothing."""

    name = "scripted-test"

    def __init__(self, frames: list[Frame]) -> None:
        super().__init__()
        self.frames = frames
        self.go = threading.Event()

    def _read_internal(self, timeout_s: float) -> list[Frame]:
        if not self.go.wait(min(timeout_s, 0.05)):
            return []
        out, self.frames = self.frames, []
        return out

    def close(self) -> None:
        self.frames = []


def test_a_new_body_calibration_ends_the_stream_before_its_first_frame():
    """Frames solved with a new calibration (the heading accepted after the provisional one)
    start a new engine stream: ``end`` goes out between the two calibrations, in order."""
    joints = ("pelvis", "r_hip")
    frames = [Frame("p1", k, k / 100, 0, joints, np.zeros((2, 3)), np.ones(2, bool), calibration=c)
              for k, c in enumerate((1, 1, 2, 2))]
    sub = Subscriber("tcp://127.0.0.1:0", topics=("frame/", "hello/", "status/"), bind=True)
    driver = ScriptedDriver(frames)
    try:
        with driving(driver, "p1", "--frames", sub.endpoint, "--no-commands"):
            first = sub.recv(10.0)        # the driver's status: its publisher has our subscription
            assert first is not None and first.kind == "status"
            driver.go.set()
            got, deadline = [], time.monotonic() + 20.0
            while len(got) < 6:
                assert time.monotonic() < deadline, got
                msg = sub.recv(10.0)
                assert msg is not None, got
                if msg.kind != "status" and not (msg.kind == "hello" and got):  # hellos repeat with status
                    got.append((msg.kind, msg.body.seq if msg.kind == "frame" else None))
    finally:
        sub.close()
    assert got == [("hello", None), ("frame", 0), ("frame", 1), ("end", None), ("frame", 2), ("frame", 3)]


# ----------------------------------------------------------------------------- review mends

def _engine_only(expert: Path, tmp_path: Path) -> EngineProcess:
    eps = endpoints(tmp_path)
    return EngineProcess(str(expert), frames=eps["frames"], feedback=eps["feedback"], control=eps["control"])


def test_a_first_hello_after_frames_is_not_a_driver_restart(expert, tmp_path):
    """The engine started after the driver (or the first hello was lost): the hello that comes
    with the driver's next status must not restart a stream that is running; a hello of another
    session afterwards still does."""
    proc = _engine_only(expert, tmp_path)
    try:
        m = cmu_learner(1)
        for k in range(5):
            proc.handle(wire.encode_frame(Frame("p1", k, k / RATE, 0, m.joints, m.positions[k], m.valid[k])))
        proc.handle(wire.encode_hello("p1", m.joints, extra={"session": "aaaa"}))
        assert proc.performers["p1"].driver_restarts == 0
        proc.handle(wire.encode_hello("p1", m.joints, extra={"session": "aaaa"}))    # the same again
        assert proc.performers["p1"].driver_restarts == 0
        proc.handle(wire.encode_hello("p1", m.joints, extra={"session": "bbbb"}))    # a restarted driver
        assert proc.performers["p1"].driver_restarts == 1
    finally:
        proc.close()


def test_driver_commands_neither_take_their_op_from_the_request_nor_make_performers(expert, tmp_path):
    eps = endpoints(tmp_path)
    driver = CommandedDriver()
    with engine(expert, eps) as proc, driving(driver, "p1", "--frames", eps["frames"], "--commands", eps["feedback"]):
        ask_until_listening(eps, {"cmd": "reset_heading", "performer": "p1"})
        wait_for(lambda: driver.calls)
        calls = len(driver.calls)
        reply = ask(eps, {"cmd": "reset_heading", "op": "recalibrate", "performer": "p1"})
        assert reply["ok"] and reply["op"] == "reset_heading"
        wait_for(lambda: len(driver.calls) > calls)
        assert driver.calls[-1][0] == "reset_heading"          # the command is the cmd, not the "op" key
        assert all(op != "recalibrate" for op, _, _ in driver.calls)
        typo = ask(eps, {"cmd": "recalibrate", "performer": "p2"})
        assert not typo["ok"] and "no performer 'p2' streams" in typo["error"]
        assert "p2" not in proc.performers                     # a typo does not linger as a performer


def test_driver_status_is_relayed_for_served_performers_only(expert, tmp_path):
    proc = _engine_only(expert, tmp_path)
    try:
        sent: list[bytes] = []
        proc.pub.send_raw = sent.append                       # what the engine would relay
        m = cmu_learner(1)
        proc.handle(wire.encode_frame(Frame("p1", 0, 0.0, 0, m.joints, m.positions[0], m.valid[0])))
        sent.clear()
        refused = proc.refused
        proc.handle(wire.encode_status("drive-xbus", {"fps": 100, "performer": "p1"}))
        proc.handle(wire.encode_status("drive-x7", {"fps": 100, "performer": "ghost"}))
        proc.handle(wire.encode_status("drive-x8", {"fps": 100}))
        assert [wire.decode(d).topic for d in sent] == ["status/drive-xbus"]
        assert proc.refused == refused + 2
    finally:
        proc.close()


def test_the_default_command_endpoint_is_not_the_engines_bind_address(tmp_path):
    from drivers.publish import _engine_output
    from coach_live.errors import ConfigError

    assert _engine_output("tcp://127.0.0.1:5561", "tcp://127.0.0.1:5560", False) == "tcp://127.0.0.1:5561"
    assert _engine_output("tcp://0.0.0.0:5561", "tcp://10.1.2.3:5560", False) == "tcp://10.1.2.3:5561"
    assert _engine_output("tcp://*:5561", "tcp://lab-engine:5560", False) == "tcp://lab-engine:5561"
    with pytest.raises(ConfigError, match="bind address, not one to connect to; give the engine's output"):
        _engine_output("tcp://0.0.0.0:5561", "tcp://*:5560", True)
    with pytest.raises(SecurityError, match=r"cannot connect to tcp://\*:5561: .*names no peer"):
        generate_keys(tmp_path / "keys")   # client keys: the loopback rule lets it through to the connect
        Subscriber("tcp://*:5561", ("command/",), keys=load_keys(tmp_path / "keys", "client"))


def test_control_timeout_is_capped_and_viewer_needs_a_performer_on_screen(capsys):
    from coach_live.viewer.controls import ask_driver
    from coach_live.viewer.hud import HudInfo

    assert cli_main(["control", "recalibrate", "--timeout", "1e300"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "at most 3600" in err[0]

    class Live:
        performer = None
        sent: list = []

        def send_control(self, request):
            self.sent.append(request)
    info, live = HudInfo(), Live()
    assert not ask_driver("reset_heading", live, info) and live.sent == []
    assert "no performer on screen yet" in info.notice


def test_a_failing_commands_message_is_one_short_line():
    class Noisy(CommandedDriver):
        def recalibrate(self) -> None:
            raise RuntimeError("first line\n" + "x" * 5000)
    driver = Noisy()
    reply = driver.command({"op": "recalibrate"})
    assert reply["error"] == "RuntimeError: first line" and "\n" not in driver.stats.last_command


def test_replay_never_republishes_driver_commands(tmp_path):
    from coach_live.io.session import SessionWriter
    from coach_live.runtime.replay import session_records

    path = tmp_path / "s.session"
    m = cmu_learner(1)
    with SessionWriter(path) as w:
        w.write(1, wire.encode_hello("p1", m.joints))
        w.write(2, wire.encode_command("p1", {"op": "recalibrate"}))
        w.write(3, wire.encode_frame(Frame("p1", 0, 0.0, 0, m.joints, m.positions[0], m.valid[0])))
    kinds = [wire.decode(d).kind for _, d in session_records(path, topics=("",))]
    assert kinds == ["hello", "frame"]
