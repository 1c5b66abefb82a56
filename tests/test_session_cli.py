"""``coach-live session CONFIG.toml``: the session config's processes, ``--check``, a whole supervised
session with real processes and sockets, and session files in segments.

The live test runs the command as processes, four sessions side by side on bundled data (the
shipped configs as copies with their own ports: NatNet simulators → NatNet drivers → engine →
recorder, an Xbus suit on a pty, a replay), kills children of one with SIGKILL or SIGTERM and
watches the supervisor bring each back; every process it starts is gone at the end (checked
with psutil).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

from coach_live import wire
from coach_live.cli import main
from coach_live.errors import ConfigError, FormatError
from coach_live.io.session import SessionReader, SessionWriter, next_segment, segments
from coach_live.paths import bundled_data_dir, configs_dir
from coach_live.runtime.session_config import load_session_config
from coach_live.runtime.supervisor import free_port, free_ports

SHIPPED = ("optical_lab", "xsens_suit", "three_athletes", "replay", "team")
TRIAL = bundled_data_dir() / "cmu_02_05.c3d"


# ---------------------------------------------------------------------- segments


def _records(path: Path) -> list[tuple[int, bytes]]:
    return list(SessionReader.open(path).records())


def test_a_session_in_segments_reads_as_one_in_order(tmp_path):
    base = tmp_path / "take.session"
    for number, times in ((1, (10, 20)), (2, (30,)), (3, (40, 50))):
        path = next_segment(base)
        assert path.name == ("take.session" if number == 1 else f"take.{number}.session")
        with SessionWriter(path, {"segment": number}) as w:
            for t in times:
                w.write(t, f"message {t}".encode())
    with (tmp_path / "take.2.session").open("ab") as fh:   # segment 2 ends inside a chunk (a killed recorder)
        fh.write(b"CHNK\x10\x00")
    (tmp_path / "take.5.session").write_bytes(b"")            # not a segment: 4 is missing
    reader = SessionReader.open(base)
    assert reader.meta["segment"] == 1
    assert reader.segments == segments(base) == [base, tmp_path / "take.2.session", tmp_path / "take.3.session"]
    assert list(reader.records()) == [(t, f"message {t}".encode()) for t in (10, 20, 30, 40, 50)]
    assert reader.truncated and reader.ignored_bytes == 6
    assert next_segment(base) == tmp_path / "take.4.session"
    assert _records(tmp_path / "take.3.session") == [(40, b"message 40"), (50, b"message 50")]   # one segment alone


def test_a_later_segment_without_a_whole_header_is_where_the_session_ends(tmp_path):
    """A recorder killed before it wrote its header leaves a 4-byte NAME.2.session: the session reads
    up to it (truncated, those 4 bytes ignored), and the segment after it is not read."""
    base = tmp_path / "take.session"
    with SessionWriter(base, {"segment": 1}) as w:
        w.write(10, b"message 10")
    (tmp_path / "take.2.session").write_bytes(b"CLSE")
    with SessionWriter(tmp_path / "take.3.session", {"segment": 3}) as w:
        w.write(30, b"message 30")
    reader = SessionReader.open(base)
    assert reader.segments == [base]
    assert list(reader.records()) == [(10, b"message 10")]
    assert (reader.truncated, reader.ignored_bytes) == (True, 4)
    with pytest.raises(FormatError, match="bad magic"):   # the first segment's header must be sound
        SessionReader.open(tmp_path / "take.2.session")


# ---------------------------------------------------------------------- the config


def _write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_processes_are_read_with_paths_relative_to_the_config(tmp_path):
    cfg = load_session_config(_write(tmp_path, """
        [broker]
        [recorder]
        output = "takes/a.session"
        [viewer]
        mode = "headless"
        snapshot = "snap.png"
        at_s = 2
        [[drivers]]
        kind = "natnet"
        performer = "p1"
        args = ["--server", "127.0.0.1"]
        [drivers.simulator]
        recording = "rec.c3d"
        args = ["--loop"]
        [[drivers]]
        kind = "xbus"
        performer = "p2"
        required = false
        [[replays]]
        session = "old.session"
        performer = "p3"
        speed = 2
        loop = false
    """.replace("\n        ", "\n")))
    assert cfg.broker is True
    assert cfg.recording == tmp_path / "takes/a.session"
    assert (cfg.viewer.mode, cfg.viewer.snapshot, cfg.viewer.at_s) == ("headless", tmp_path / "snap.png", 2.0)
    p1, p2 = cfg.drivers
    assert (p1.kind, p1.performer, p1.args, p1.required) == ("natnet", "p1", ["--server", "127.0.0.1"], True)
    assert (p1.simulator.kind, p1.simulator.recording, p1.simulator.args) == ("natnet", tmp_path / "rec.c3d", ["--loop"])
    assert (p2.kind, p2.required, p2.simulator) == ("xbus", False, None)
    (rep,) = cfg.replays
    assert (rep.session, rep.performer, rep.speed, rep.loop) == (tmp_path / "old.session", "p3", 2.0, False)
    assert [(e.name, e.performers) for e in cfg.engines] == [("engine", None)]


def test_with_a_broker_everyone_meets_at_the_broker(tmp_path):
    from coach_live.cli.session import plan

    cfg = load_session_config(_write(tmp_path, """
[broker]
[endpoints]
broker_frontend = "tcp://127.0.0.1:7001"
broker_backend = "tcp://127.0.0.1:7002"
control = "tcp://127.0.0.1:7003"
[recorder]
output = "a.session"
[[drivers]]
kind = "natnet"
performer = "p1"
args = ["--server", "127.0.0.1"]
"""))
    stages = plan(cfg, cfg.recording, window=False)
    argv = {spec.name: spec.argv(1)[3:] for stage in stages for spec in stage}
    assert [[spec.name for spec in stage] for stage in stages] == [["broker"], ["engine"], ["recorder"], ["driver-p1"]]
    config = ["--config", str(cfg.path.absolute())]
    assert argv["broker"] == ["broker", "--frontend", "tcp://127.0.0.1:7001", "--backend", "tcp://127.0.0.1:7002", *config]
    assert argv["engine"] == ["engine", "--frames", "tcp://127.0.0.1:7002", "--connect-frames", "--feedback",
                              "tcp://127.0.0.1:7001", "--connect-feedback", "--control", "tcp://127.0.0.1:7003", *config]
    assert argv["recorder"] == ["record", "-o", str((tmp_path / "a.session").absolute()), "--connect",
                                "tcp://127.0.0.1:7002", *config]
    assert argv["driver-p1"] == ["drive", "natnet", "--server", "127.0.0.1", "--performer", "p1", "--frames",
                                 "tcp://127.0.0.1:7001", "--commands", "tcp://127.0.0.1:7002", *config]


@pytest.mark.parametrize("viewer, expected", [
    ('mode = "window"', (True, False, False, True)),     # closing it ends the session; no GL: the session goes on
    ('mode = "headless"\nsnapshot = "snap.png"', (False, False, True, False)),   # one snapshot, then done
])
def test_which_exit_finishes_restarts_or_ends_each_process(tmp_path, viewer, expected):
    """(restart, required, finishes, ends_session): exit code 0 has finished only a replay without
    loop and the headless viewer; the engine stopped by SIGTERM (exit 0) is restarted."""
    from coach_live.cli.session import plan

    cfg = load_session_config(_write(tmp_path, f"""
[viewer]
{viewer}
[[replays]]
session = "a.session"
performer = "p1"
loop = false
[[replays]]
session = "b.session"
performer = "p2"
loop = true
"""))
    specs = [spec for stage in plan(cfg, None, window=True) for spec in stage]
    assert {s.name: (s.restart, s.required, s.finishes, s.ends_session) for s in specs} == {
        "engine": (True, True, False, False), "replay-p1": (True, True, True, False),
        "replay-p2": (True, True, False, False), "viewer": expected}


@pytest.mark.parametrize("text, message", [
    ('[[drivers]]\nkind = "natnet"\nperfomer = "p1"\n', "unknown key 'perfomer' in [[drivers]] entry 1 of "
                                                         "session config '{cfg}'; did you mean 'performer'?"),
    ('[[drivers]]\nkind = "natnet"\nperformer = "p1"\n[drivers.simulator]\nrecordin = "a.c3d"\n',
     "unknown key 'recordin' in [drivers.simulator] of [[drivers]] entry 1 of session config '{cfg}'; "
     "did you mean 'recording'?"),
    ('[viewer]\nmode = "fullscreen"\n', "mode 'fullscreen' in [viewer] of session config '{cfg}' is unknown; "
                                        "use one of window, headless"),
    ('[[drivers]]\nkind = "natnet"\nperformer = "p1"\n[[replays]]\nsession = "a.session"\nperformer = "p1"\n',
     "performer p1 is given to more than one driver or replay in session config '{cfg}'; give each its own "
     "performer id"),
    ('[recorders]\noutput = "a.session"\n', "unknown key 'recorders' in session config '{cfg}'; did you mean "
                                            "'recorder'?"),
])
def test_config_mistakes_are_one_line_errors(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_session_config(path)
    assert str(info.value) == message.format(cfg=path)


# ---------------------------------------------------------------------- --check


def _check(capsys, *args: str) -> tuple[int, list[str], list[str]]:
    rc = main(["session", *args, "--check"])
    out, err = capsys.readouterr()
    return rc, out.splitlines(), err.splitlines()


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_config_passes_check_and_says_what_would_run(capsys, name):
    """--free-ports: a test must not depend on 5560-5562 being free on this machine."""
    rc, out, err = _check(capsys, name, "--free-ports")
    assert (rc, err) == (0, []), out + err
    assert out[-1] == "check passed"
    names = [ln.split()[0] for ln in out if ln.startswith("  ") and not ln.startswith("  (")]
    expected = {"optical_lab": ["engine", "recorder", "driver-p1"],
                "xsens_suit": ["engine", "recorder", "sim-athlete", "driver-athlete"],
                "three_athletes": ["engine", "recorder", "sim-p1", "sim-p2", "sim-p3", "driver-p1", "driver-p2",
                                   "driver-p3"],
                "replay": ["engine", "replay-p1"],
                "team": ["broker", "engine-a", "engine-b", "recorder", "replay-p1", "replay-p2", "replay-p3",
                         "replay-p4"]}[name]
    assert names == expected
    assert all(" coach-live " in ln for ln in out if ln.startswith("  ") and not ln.startswith("  ("))


def test_shipped_configs_are_where_the_package_finds_them():
    """configs/ links to coach_live/configs, which the wheel carries (package-data)."""
    for name in SHIPPED:
        assert (configs_dir() / "sessions" / f"{name}.toml").is_file()
    assert (Path(__file__).resolve().parents[1] / "configs" / "sessions").resolve() == \
        (configs_dir() / "sessions").resolve()


def _one_driver(tmp_path: Path, recording: str = str(TRIAL), extra: str = "") -> Path:
    return _write(tmp_path, f"""{extra}
[engine]
expert = "{TRIAL}"
[[drivers]]
kind = "natnet"
performer = "p1"
args = ["--server", "127.0.0.1"]
[drivers.simulator]
recording = "{recording}"
""")


def test_check_names_a_wrong_key_in_one_line(tmp_path, capsys):
    path = _write(tmp_path, '[[drivers]]\nkind = "natnet"\nperformer = "p1"\nreqired = false\n')
    rc, _out, err = _check(capsys, str(path))
    assert rc == 2
    assert err == [f"coach-live session: error: unknown key 'reqired' in [[drivers]] entry 1 of session config "
                   f"'{path}'; did you mean 'required'?"]


def test_check_names_a_missing_recording_in_one_line(tmp_path, capsys):
    rc, out, err = _check(capsys, str(_one_driver(tmp_path, recording="takes/missing.c3d")))
    assert rc == 2
    assert err == [f"simulator for p1: recording '{tmp_path / 'takes/missing.c3d'}' does not exist; check the path "
                   "(relative to the config file)"]
    assert "check passed" not in out


def test_a_missing_recording_that_is_also_an_expert_is_named_once(tmp_path, capsys):
    """As three_athletes' p2 from an installed package (no tests/data there)."""
    path = _one_driver(tmp_path, recording="takes/missing.c3d", extra='[performers.p1]\nexpert = "takes/missing.c3d"')
    rc, _out, err = _check(capsys, str(path))
    assert (rc, err) == (2, [f"simulator for p1: recording '{tmp_path / 'takes/missing.c3d'}' does not exist; "
                             "check the path (relative to the config file)"])


def test_check_names_a_port_in_use_in_one_line(tmp_path, capsys):
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    try:
        rc, _out, err = _check(capsys, str(_one_driver(tmp_path, extra=f'[endpoints]\nfeedback = "tcp://127.0.0.1:{port}"')))
    finally:
        taken.close()
    assert rc == 2
    assert err == [f"port in use: tcp://127.0.0.1:{port}: Address already in use; stop what listens there, or change "
                   "[endpoints]"]


def test_check_names_a_missing_key_file_in_one_line(tmp_path, capsys):
    from coach_live.runtime.security import generate_keys

    generate_keys(tmp_path / "keys")
    (tmp_path / "keys" / "client.key_secret").unlink()
    rc, _out, err = _check(capsys, str(_one_driver(tmp_path, extra='[security]\nkeys_dir = "keys"')))
    assert rc == 2
    assert len(err) == 1 and err[0].startswith(f"keys: key file '{tmp_path / 'keys' / 'client.key_secret'}' does "
                                               "not exist")


def test_check_names_a_missing_serial_port_unless_a_simulator_makes_it(tmp_path, capsys):
    path = _write(tmp_path, f'[engine]\nexpert = "{TRIAL}"\n[[drivers]]\nkind = "xbus"\nperformer = "p1"\n'
                            'args = ["--port", "pelvis=/dev/ttyNOSUCH7"]\n')
    rc, _out, err = _check(capsys, str(path))
    assert rc == 2
    assert err == ["driver for p1: device '/dev/ttyNOSUCH7' (--port pelvis=/dev/ttyNOSUCH7) is not present; "
                   "plug it in, or fix the path"]


def test_check_takes_the_port_of_an_mvn_driver_for_a_network_port(tmp_path, capsys):
    """MVN's (and QTM's) ``--port`` is the UDP port it listens on, not a serial device."""
    path = _write(tmp_path, f'[engine]\nexpert = "{TRIAL}"\n[[drivers]]\nkind = "mvn"\nperformer = "p1"\n'
                            'args = ["--port", "9763"]\n')
    rc, out, err = _check(capsys, str(path), "--free-ports")
    assert (rc, err, out[-1]) == (0, [], "check passed")


def test_check_refuses_a_config_that_feeds_the_engine_nothing(capsys):
    """``local`` names endpoints only: ``coach-live session`` would refuse to run it, so --check fails."""
    rc, _out, err = _check(capsys, "local", "--free-ports")
    assert (rc, err) == (2, [f"{configs_dir() / 'sessions' / 'local.toml'} names no [[drivers]] nor [[replays]]: "
                             "nothing would feed the engine"])


@pytest.mark.parametrize("existing", ["take.session", "take.2.session"])
def test_a_run_onto_an_existing_recording_is_refused_before_anything_starts(tmp_path, capsys, existing):
    """Else the run would become a segment of that old session."""
    path = _one_driver(tmp_path, extra='[recorder]\noutput = "take.session"')
    (tmp_path / existing).write_bytes(b"an earlier run")
    rc = main(["session", str(path), "--free-ports", "--seconds", "1", "--logs", str(tmp_path / "logs")])
    _out, err = capsys.readouterr()
    assert (rc, err.splitlines()) == (2, [
        f"coach-live session: error: recorder: '{tmp_path / existing}' already exists (sessions are never "
        "overwritten); choose another [recorder] output, put {time} in it, or pass --record FILE"])
    assert not (tmp_path / "logs").exists()
    assert (tmp_path / existing).read_bytes() == b"an earlier run"


def test_the_recorder_writes_the_recording_first_and_the_next_segment_on_each_restart(tmp_path):
    from coach_live.cli.session import plan

    cfg = load_session_config(_one_driver(tmp_path, extra='[recorder]\noutput = "take.session"'))
    (recorder,) = [spec for stage in plan(cfg, cfg.recording, window=False) for spec in stage
                   if spec.name == "recorder"]
    (tmp_path / "take.session").write_bytes(b"")        # what the first start wrote
    assert recorder.argv(1)[recorder.argv(1).index("-o") + 1] == str(tmp_path / "take.session")
    assert recorder.argv(2)[recorder.argv(2).index("-o") + 1] == str(tmp_path / "take.2.session")


def test_check_names_a_missing_hid_controller_unless_a_socket_stands_in(tmp_path, capsys):
    """No Joy-Con is paired with the machines these tests run on."""
    body = f'[engine]\nexpert = "{TRIAL}"\n[[drivers]]\nkind = "joycon"\nperformer = "p1"\n'
    rc, _out, err = _check(capsys, str(_write(tmp_path, body + 'args = ["--serial", "AB12"]\n')))
    assert (rc, err) == (2, ["driver for p1: no joycon HID device with serial AB12 is present; pair or plug it in, "
                             "or give --device tcp://127.0.0.1:PORT of its simulator"])
    port = free_port()
    rc, _out, err = _check(capsys, str(_write(tmp_path, body + f'args = ["--device", "tcp://127.0.0.1:{port}"]\n')),
                           "--free-ports")
    assert (rc, err) == (0, [])


# ---------------------------------------------------------------------- live sessions


class Session:
    """``coach-live session ...`` as a process; its output lines are collected as they come."""

    def __init__(self, tmp_path: Path, *args: str) -> None:
        env = {**os.environ, "COACH_LIVE_HOME": str(tmp_path / "home")}
        env.pop("DISPLAY", None)
        self.proc = subprocess.Popen([sys.executable, "-m", "coach_live", "session", *args, "--free-ports",
                                      "--logs", str(tmp_path / "logs")], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, env=env, cwd=tmp_path)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def text(self) -> str:
        return "\n".join(self.lines)

    def wait_line(self, pattern: str, timeout_s: float = 60.0) -> re.Match:
        """The first output line matching ``pattern``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if m := re.search(pattern, line):
                    return m
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"no line matching {pattern!r}:\n{self.text()}")

    def descendants(self) -> list[int]:
        return [p.pid for p in psutil.Process(self.proc.pid).children(recursive=True)]

    def finish(self, timeout_s: float = 60.0) -> int:
        rc = self.proc.wait(timeout_s)
        self._reader.join(10)
        return rc

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def _topics(path: Path) -> list[str]:
    """Topic of each recorded message, in order (a file still being written: its complete chunks)."""
    return [wire.split(data)[0] for _t, data in SessionReader.open(path).records()] if path.exists() else []


def _wait(cond, what: str, session: Session, timeout_s: float = 60.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if value := cond():
            return value
        assert session.proc.poll() is None, f"the session ended while waiting for {what}:\n{session.text()}"
        time.sleep(0.25)   # each look reads the whole recording
    raise AssertionError(f"timed out waiting for {what}:\n{session.text()}")


def _wait_gone(pid: int, session: Session, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not _gone([pid]):
        assert time.monotonic() < deadline, f"process {pid} is still there:\n{session.text()}"
        time.sleep(0.02)


def _gone(pids: list[int]) -> bool:
    return not any(psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE for p in pids)


def _runnable_copy(name: str, folder: Path) -> Path:
    """Shipped config ``name`` written into ``folder`` so that it runs beside any other run of it (this
    suite runs in parallel checkouts): its fixed UDP ports free ones (the same for a driver and its
    simulator), its pty link inside ``folder``, its relative paths absolute, and its engine publishing
    every output (``stale_after_s = 0``): with several sessions and suites on two cores, frames reach
    the engine later than its 0.25 s stale limit and it rightly drops their feedback (the repetition
    events still come), which is not what these tests look at."""
    shipped = configs_dir() / "sessions"
    text = (shipped / f"{name}.toml").read_text()
    assert text.count("\n[engine]\n") == 1, name
    text = text.replace("\n[engine]\n", "\n[engine]\nstale_after_s = 0\n")
    shipped_ports = sorted(set(re.findall(r'"(151\d\d)"', text)))   # one free port for each, all different
    ports = dict(zip(shipped_ports, free_ports(len(shipped_ports), socket.SOCK_DGRAM)))
    text = re.sub(r'"(151\d\d)"', lambda m: f'"{ports[m[1]]}"', text)
    text = text.replace("/tmp/coach-live-xsens-suit", str(folder / "suit"))
    text = re.sub(r'"(\.\./[^"]*)"', lambda m: f'"{(shipped / m[1]).resolve()}"', text)
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.mark.timeout(300)
def test_live_sessions_side_by_side_restart_what_dies_fail_for_good_and_stop_cleanly(tmp_path):
    """Four sessions at once (their start-ups overlap; 17 processes on this machine):

    - three_athletes, replay and xsens_suit, the shipped configs on bundled data (as copies with their
      own ports and link): feedback of every performer reaches each one's recording;
    - in three_athletes a driver and the recorder killed with SIGKILL and the engine stopped with
      SIGTERM (`kill`: exit code 0) are each restarted, the recorder into a second segment (the two
      read as one), and feedback flows again; two Ctrl-Cs in a row still stop everything in order;
    - a session whose required replay cannot read its file: the replay fails for good, the session
      stops with exit code 2 and one line saying so.
    """
    runs = {"three_athletes": ("p1", "p2", "p3"), "replay": ("p1",), "xsens_suit": ("athlete",)}
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "broken.session").write_bytes(b"not a session at all")
    broken = _write(tmp_path / "broken", f'[engine]\nexpert = "{TRIAL}"\n[[replays]]\nsession = "broken.session"\n')
    sessions: dict[str, Session] = {}
    children: list[int] = []
    try:
        for name in runs:
            (tmp_path / name).mkdir()
            sessions[name] = Session(tmp_path / name, str(_runnable_copy(name, tmp_path / name)), "--record",
                                     str(tmp_path / name / "take.session"))
        sessions["broken"] = Session(tmp_path / "broken", str(broken), "--restarts", "2")
        for name, performers in runs.items():
            take, session = tmp_path / name / "take.session", sessions[name]
            session.wait_line(r"^session running", timeout_s=120)   # several start-ups in a row, at load
            _wait(lambda: all(f"feedback/{p}" in _topics(take) for p in performers),
                  f"feedback of every performer of {name}", session, timeout_s=120)
            children += session.descendants()
        athletes = sessions["three_athletes"]
        pids = _restarts(tmp_path / "three_athletes" / "take.session", athletes)
        for name in ("replay", "xsens_suit"):
            sessions[name].proc.send_signal(signal.SIGINT)
        athletes.proc.send_signal(signal.SIGINT)
        _wait_gone(pids["driver-p3"], athletes)      # the ordered stop has begun (newest first)
        athletes.proc.send_signal(signal.SIGINT)     # an impatient second Ctrl-C: the stop still runs to its end
        for name in runs:
            assert sessions[name].finish() == 130, sessions[name].text()
        assert sessions["broken"].finish() == 2, sessions["broken"].text()
    finally:
        for session in sessions.values():
            session.kill()
    assert _gone(children), [psutil.Process(p).cmdline() for p in children if psutil.pid_exists(p)]
    assert _gone(list(pids.values()))
    stopped = athletes.wait_line(r"^session stopped \(interrupted\): (.*)$").group(1)
    assert re.findall(r"(\S+) \(\S+, (\d+) restarts\)", stopped) == [
        ("engine", "1"), ("recorder", "1"), ("sim-p1", "0"), ("sim-p2", "0"), ("sim-p3", "0"),
        ("driver-p1", "1"), ("driver-p2", "0"), ("driver-p3", "0")]
    _check_segments(tmp_path / "three_athletes", tmp_path / "alone")
    errors = [ln for ln in sessions["broken"].lines if ln.startswith("coach-live session: error:")]
    assert len(errors) == 1
    assert errors[0].startswith("coach-live session: error: replay-p1 failed for good: 2 failures within 60 s, the "
                                "last exit code 2: coach-live replay: error: ")
    assert "is not a coach_live session file" in errors[0]


@pytest.mark.timeout(300)
def test_a_team_session_runs_two_engines_each_serving_its_own_athletes(tmp_path):
    """The shipped team config (a copy on free ports): broker, engine-a serving p1 and p2,
    engine-b serving p3 and p4, four replays; every athlete's feedback reaches the recording,
    each engine's status lists its own athletes only, and Ctrl-C stops all of it."""
    take = tmp_path / "take.session"
    session = Session(tmp_path, str(_runnable_copy("team", tmp_path)), "--record", str(take))
    try:
        session.wait_line(r"^session running", timeout_s=120)
        _wait(lambda: {f"feedback/{p}" for p in ("p1", "p2", "p3", "p4")} <= set(_topics(take))
              and {"status/engine-a", "status/engine-b"} <= set(_topics(take)), "every athlete's feedback",
              session, timeout_s=120)
        session.proc.send_signal(signal.SIGINT)
        assert session.finish() == 130, session.text()
    finally:
        session.kill()
    served: dict[str, set[str]] = {}
    for _t, data in SessionReader.open(take).records():
        msg = wire.decode(data)
        if msg.kind == "status" and msg.name.startswith("engine"):
            served.setdefault(msg.name, set()).update(msg.body["performers"])
    assert served == {"engine-a": {"p1", "p2"}, "engine-b": {"p3", "p4"}}
    stopped = session.wait_line(r"^session stopped \(interrupted\): (.*)$").group(1)
    assert [n for n, _r in re.findall(r"(\S+) \(\S+, (\d+) restarts\)", stopped)] == [
        "broker", "engine-a", "engine-b", "recorder", "replay-p1", "replay-p2", "replay-p3", "replay-p4"]


def _restarts(take: Path, session: Session) -> dict[str, int]:
    """Kill a driver, the recorder and the engine of a running session at once and watch each come
    back (the recorder into a second segment) and feedback flow again; the first pids of the session's
    processes."""
    pids = {m[1]: int(m[2]) for line in list(session.lines) if (m := re.match(r"^  (\S+) running \(pid (\d+)", line))}
    os.kill(pids["driver-p1"], signal.SIGKILL)
    os.kill(pids["recorder"], signal.SIGKILL)
    os.kill(pids["engine"], signal.SIGTERM)   # `kill ENGINE`: it stops cleanly, exit code 0, and is restarted all the same
    session.wait_line(r"^driver-p1 exited \(killed by SIGKILL\); restart 1 in 0\.5 s")
    session.wait_line(r"^recorder exited \(killed by SIGKILL\); restart 1 in 0\.5 s")
    session.wait_line(r"^engine exited \(exit code 0\); restart 1 in 0\.5 s: ")
    for name in ("driver-p1", "recorder", "engine"):
        session.wait_line(rf"^{name} ready again \(restart 1, pid \d+\)", timeout_s=120)
    # the old engine has exited (its restart came after): what is recorded from now on is the new one's
    second = take.with_name("take.2.session")
    before = len(_topics(second))
    _wait(lambda: "feedback/p1" in _topics(second)[before:], "feedback from the restarted engine in the second "
          "segment", session)
    return pids


def _check_segments(folder: Path, scratch: Path) -> None:
    """The two segments of ``folder``'s take read as one session: the first file's records, then the second's."""
    take, second = folder / "take.session", folder / "take.2.session"
    reader = SessionReader.open(take)
    assert reader.segments == [take, second]
    scratch.mkdir()
    shutil.copy(take, scratch / "take.session")
    whole = list(reader.records())
    assert whole == _records(scratch / "take.session") + _records(second)
    assert [wire.split(d)[0] for _t, d in whole].count("feedback/p1") > \
        [wire.split(d)[0] for _t, d in _records(second)].count("feedback/p1") > 0


def test_the_status_table_shows_what_the_engine_and_drivers_publish(tmp_path):
    """Real messages on a real socket: ``status/engine``, a driver's status relayed, repetition events."""
    from coach_live.cli.session import StatusBoard
    from coach_live.model import RepetitionEvent
    from coach_live.runtime.bus import Publisher
    from coach_live.runtime.supervisor import ProcessSpec, Supervisor, fixed

    endpoint = f"tcp://127.0.0.1:{free_port()}"
    pub = Publisher(endpoint, bind=True)
    sup = Supervisor(tmp_path / "logs", report=lambda _l: None)
    lines: list[str] = []
    board = StatusBoard(endpoint, None, sup, ["p1"], tty=False, out=lines.append)
    try:
        waiter = [sys.executable, "-c", "print('up', flush=True); import time; time.sleep(60)"]
        sup.start_all([[ProcessSpec("engine", fixed(waiter), role="engine")],
                       [ProcessSpec("driver-p1", fixed(waiter), role="driver natnet")]])
        assert pub.wait_subscribed("status/", 10)
        pub.send_status("engine", {"fps": 119.6, "dropped": 3, "latency_p50_ms": 1.24, "latency_p99_ms": 4.5,
                                   "performers": {"p1": {"expert": str(tmp_path / "experts" / "strike_v2.npz")}}})
        pub.send_status("drive-natnet", {"performer": "p1", "fps": 120.0, "lost": 2, "malformed": 1})
        pub.send_event(RepetitionEvent("p1", 4, "start", 10.0, 10.0))
        pub.send_event(RepetitionEvent("p1", 4, "end", 11.5, 10.0, 11.5, 0.2, 87.5))  # exact in float32, as it travels
        deadline = time.monotonic() + 10
        while not lines and time.monotonic() < deadline:
            board.pump(0.1)
        board.pump(0.2)
        table = board.table()
    finally:
        board.close()
        pub.close(0)
        sup.stop()
    assert lines == ["p1: repetition 4 ended, score 87.5"]
    assert [row.split() for row in table] == [
        ["process", "state", "restarts", "rate/s", "dropped", "latency", "ms"],
        ["engine", "ready", "0", "119.6", "3", "1.2/4.5"],
        ["driver-p1", "ready", "0", "120.0", "3", "-"],
        [],
        ["performer", "expert", "repetition", "last", "score"],
        ["p1", "strike_v2", "4", "87.5"]]
