"""The supervisor (:mod:`coach_live.runtime.supervisor`) with real child processes: small Python
programs whose behaviour each test chooses (print a ready line, exit with a code, ignore signals).

Pinned: readiness waits for the ready text; a child that dies is restarted with back-off
0.05, 0.1, 0.2 s (doubling), each restart reported with its exit code and its last words; the
failures within the window make it fail for good, which ends the session only when it is
required; exit code 0 is restarted like any exit (a command stopped by SIGTERM exits 0) unless
the child ``finishes`` (then it just ends; for ``ends_session`` the session ends too); stop
escalates SIGINT → SIGTERM → SIGKILL, and a second Ctrl-C cannot cut it short; and no child
outlives a supervisor killed by SIGKILL.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import psutil
import pytest

from coach_live.runtime.supervisor import (FAILED, READY, STOPPED, ProcessSpec, RestartPolicy,
                                           Supervisor, SupervisorError, describe_exit, fixed)

FAST = RestartPolicy(backoff_s=0.05, max_backoff_s=1.0, max_failures=4, window_s=60.0)


def _py(code: str) -> list[str]:
    return [sys.executable, "-c", textwrap.dedent(code)]


#: Prints its ready line, then waits to be killed.
WAITER = _py("""
    import sys, time
    print("child ready", flush=True)
    while True:
        time.sleep(1)
""")


def _until(cond, timeout_s: float = 20.0, sup: Supervisor | None = None, what: str = "condition"):
    """Poll ``sup`` (when given) until ``cond()`` is truthy; fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        reason = sup.poll() if sup is not None else None
        value = cond()
        if value:
            return value
        assert reason is None, f"session ended while waiting for {what}: {reason}"
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _reason(sup: Supervisor, timeout_s: float = 30.0) -> str:
    """Poll until the supervisor says why the session must end."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        reason = sup.poll()
        if reason is not None:
            return reason
        time.sleep(0.01)
    raise AssertionError("the session did not end")


@pytest.fixture
def sup(tmp_path):
    lines: list[str] = []
    s = Supervisor(tmp_path / "logs", policy=FAST, report=lines.append,
                   stop_signals=((signal.SIGINT, 2.0), (signal.SIGTERM, 1.0), (signal.SIGKILL, 2.0)))
    s.lines = lines
    yield s
    s.stop()
    for c in s.children:
        assert c.proc is None or c.proc.poll() is not None


def test_ready_waits_for_the_ready_text_and_stop_ends_the_child(sup):
    child = sup.start(ProcessSpec("w", fixed(_py("""
        import time
        print("loading", flush=True)
        time.sleep(0.3)
        print("listening now", flush=True)
        time.sleep(60)
    """)), ready_text="listening"))
    assert child.state == READY
    assert "listening now" in child.output()          # not ready at "loading"
    pid = child.pid
    summary = sup.stop()
    assert summary == [{"name": "w", "pid": pid, "returncode": -signal.SIGINT, "restarts": 0, "state": STOPPED}]
    assert not psutil.pid_exists(pid)


def test_a_required_child_that_exits_before_it_is_ready_fails_the_start_with_its_words(sup):
    with pytest.raises(SupervisorError) as info:
        sup.start(ProcessSpec("bad", fixed(_py("import sys; sys.exit('cannot bind tcp://127.0.0.1:1: in use')")),
                              ready_text="ready"))
    assert str(info.value).startswith("bad exited with code 1: cannot bind tcp://127.0.0.1:1: in use (log: ")


def test_a_child_not_ready_by_its_deadline_is_killed_and_named(sup):
    with pytest.raises(SupervisorError) as info:
        sup.start(ProcessSpec("mute", fixed(_py("import time; time.sleep(60)")), ready_s=0.5))
    assert str(info.value).startswith("mute was not ready within 0.5 s: no output")
    assert sup.children[0].proc.returncode == -signal.SIGKILL


def test_a_killed_child_is_restarted_with_doubling_back_off_and_each_restart_is_reported(sup):
    child = sup.start(ProcessSpec("drv", fixed(WAITER), ready_text="child ready", restart=True))
    pids = [child.pid]
    for n in (1, 2, 3):
        os.kill(child.pid, signal.SIGKILL)
        _until(lambda: child.state == READY and child.pid != pids[-1], sup=sup, what=f"restart {n}")
        pids.append(child.pid)
    assert child.restarts == 3 and len(set(pids)) == 4
    restarts = [ln for ln in sup.lines if "exited" in ln]
    assert restarts == [f"drv exited (killed by SIGKILL); restart {n} in {d} s: child ready"
                        for n, d in ((1, 0.05), (2, 0.1), (3, 0.2))]
    assert [ln for ln in sup.lines if "ready again" in ln] == [
        f"drv ready again (restart {n}, pid {pid})" for n, pid in zip((1, 2, 3), pids[1:])]


def test_a_required_child_that_keeps_dying_fails_for_good_and_ends_the_session(sup):
    crash = _py("""
        import sys
        print("child ready", flush=True)
        print("device unplugged", file=sys.stderr, flush=True)
        sys.exit(3)
    """)
    other = sup.start(ProcessSpec("engine", fixed(WAITER), ready_text="child ready", restart=True))
    child = sup.start(ProcessSpec("drv", fixed(crash), ready_text="child ready", restart=True))
    reason = _reason(sup)
    assert reason.startswith(
        "drv failed for good: 4 failures within 60 s, the last exit code 3: child ready | device unplugged (log: ")
    assert child.state == FAILED and child.starts == 4
    assert other.state == READY                            # the supervisor stops nothing itself: its owner does
    assert "drv failed for good: 4 failures in 60 s (last: exit code 3): child ready | device unplugged" in sup.lines


def test_an_optional_child_that_fails_for_good_does_not_end_the_session(sup):
    child = sup.start(ProcessSpec("p3", fixed(_py("print('child ready', flush=True); raise SystemExit(4)")),
                                  ready_text="child ready", restart=True, required=False))
    _until(lambda: child.state == FAILED, sup=sup, what="failed for good")
    assert sup.poll() is None and child.starts == 4


def test_exit_code_0_has_finished_only_for_a_child_that_finishes(sup):
    done = _py("print('child ready', flush=True)")
    replay = sup.start(ProcessSpec("replay", fixed(done), ready_text="child ready", restart=True, finishes=True))
    _until(lambda: replay.state == STOPPED, sup=sup, what="the replay's end")
    assert replay.starts == 1 and "replay stopped (exit code 0): child ready" in sup.lines
    sup.start(ProcessSpec("viewer", fixed(done), ready_text=None, restart=True, ends_session=True))
    assert _reason(sup) == "viewer ended"


#: Exits with code 0 on SIGTERM, as every coach-live command does (stop_on_signals).
CLEAN_ON_SIGTERM = _py("""
    import signal, sys, time
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    print("child ready", flush=True)
    while True:
        time.sleep(1)
""")


def test_a_child_stopped_by_sigterm_exits_0_and_is_restarted(sup):
    engine = sup.start(ProcessSpec("engine", fixed(CLEAN_ON_SIGTERM), ready_text="child ready", restart=True))
    first = engine.pid
    os.kill(first, signal.SIGTERM)
    _until(lambda: engine.state == READY and engine.pid != first, sup=sup, what="the restart")
    assert engine.restarts == 1 and "engine exited (exit code 0); restart 1 in 0.05 s: child ready" in sup.lines


def test_a_required_child_without_restart_that_exits_0_ends_the_session(sup):
    """The demo's children: any exit but the viewer's stops the show, SIGTERM's exit code 0 too."""
    driver = sup.start(ProcessSpec("driver", fixed(CLEAN_ON_SIGTERM), ready_text="child ready"))
    os.kill(driver.pid, signal.SIGTERM)
    assert _reason(sup).startswith("driver exited (exit code 0): child ready (log: ")
    assert driver.state == FAILED


def test_the_argv_is_asked_for_each_start(sup):
    """What lets the recorder write a new segment on each restart."""
    seen = []

    def argv(n: int) -> list[str]:
        seen.append(n)
        return _py(f"print('start {n}', flush=True); import time; time.sleep(60)")

    child = sup.start(ProcessSpec("rec", argv, restart=True))
    os.kill(child.pid, signal.SIGKILL)
    _until(lambda: child.state == READY and child.starts == 2, sup=sup, what="the restart")
    assert seen == [1, 2] and child.output().strip() == "start 2"


def test_stop_escalates_to_sigkill_for_a_child_that_ignores_sigint_and_sigterm(tmp_path):
    sup = Supervisor(tmp_path / "logs", report=lambda _l: None,
                     stop_signals=((signal.SIGINT, 0.3), (signal.SIGTERM, 0.3), (signal.SIGKILL, 5.0)))
    stubborn = _py("""
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print("child ready", flush=True)
        while True:
            time.sleep(1)
    """)
    child = sup.start(ProcessSpec("stubborn", fixed(stubborn)))
    assert sup.stop()[0]["returncode"] == -signal.SIGKILL
    assert not psutil.pid_exists(child.pid)


def test_no_child_outlives_a_supervisor_killed_by_sigkill(tmp_path):
    """PR_SET_PDEATHSIG: the children get SIGTERM when their supervisor dies without cleaning up."""
    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux's")
    script = textwrap.dedent(f"""
        import sys, time
        from coach_live.runtime.supervisor import ProcessSpec, Supervisor, fixed
        sup = Supervisor({str(tmp_path / 'logs')!r}, report=lambda _l: None)
        for name in ("a", "b"):
            sup.start(ProcessSpec(name, fixed({WAITER!r}), ready_text="child ready"))
        print(" ".join(str(c.pid) for c in sup.children), flush=True)
        time.sleep(60)
    """)
    owner = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in owner.stdout.readline().split()]
        assert len(pids) == 2 and all(psutil.pid_exists(p) for p in pids)
        owner.kill()
        owner.wait(10)
        gone = lambda: not any(psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE
                               for p in pids)
        _until(gone, what="the orphans to go")
    finally:
        owner.kill()
        owner.wait(10)


@pytest.mark.parametrize("code, text", [(3, "exit code 3"), (-9, "killed by SIGKILL"), (None, "still running")])
def test_describe_exit(code, text):
    assert describe_exit(code) == text


def test_the_error_line_of_a_command_is_never_taken_for_its_ready_line(sup):
    """Our commands print ``coach-live NAME: error: ...`` and exit: that first line is not readiness."""
    with pytest.raises(SupervisorError) as info:
        sup.start(ProcessSpec("engine", fixed(_py("""
            import sys, time
            print("coach-live engine: error: cannot bind tcp://127.0.0.1:5560: in use", flush=True)
            time.sleep(0.3)
            sys.exit(2)
        """)), ready_text="", error_text=": error: "))
    assert str(info.value).startswith(
        "engine exited with code 2: coach-live engine: error: cannot bind tcp://127.0.0.1:5560: in use (log: ")


def test_a_second_ctrl_c_while_stopping_does_not_cut_the_stop_short(tmp_path):
    """An owner as ``coach-live session`` is (raise_on_signals, stop in ``finally``) gets SIGINT, and
    again while its child is still stopping: the stop runs to its end, the summary is printed."""
    slow = _py("""
        import signal, sys, time
        def stopping(*_):
            print("stopping", flush=True)
            time.sleep(1.0)
            sys.exit(0)
        signal.signal(signal.SIGINT, stopping)
        print("child ready", flush=True)
        while True:
            time.sleep(1)
    """)
    script = textwrap.dedent(f"""
        import sys, time
        from coach_live.runtime.supervisor import ProcessSpec, Supervisor, fixed, raise_on_signals
        sup = Supervisor({str(tmp_path / 'logs')!r}, report=lambda _l: None)
        try:
            with raise_on_signals():
                try:
                    print(sup.start(ProcessSpec("slow", fixed({slow!r}), ready_text="child ready")).pid, flush=True)
                    while True:
                        time.sleep(0.05)
                finally:
                    print("stopped", sup.stop()[0]["returncode"], flush=True)
        except KeyboardInterrupt:
            sys.exit(130)
    """)
    owner = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        child = int(owner.stdout.readline())
        owner.send_signal(signal.SIGINT)
        _until(lambda: "stopping" in (tmp_path / "logs" / "slow.log").read_text(), what="the child's stop")
        owner.send_signal(signal.SIGINT)
        out, _ = owner.communicate(timeout=20)
    finally:
        owner.kill()
        owner.wait(10)
    assert (owner.returncode, out) == (130, "stopped 0\n")
    assert not psutil.pid_exists(child)


def test_children_of_a_supervisor_that_ignores_sigint_still_stop_on_sigint(sup):
    """A shell's background job has SIGINT ignored, and children inherit that; ours get it back."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        child = sup.start(ProcessSpec("w", fixed(WAITER), ready_text="child ready"))
    finally:
        signal.signal(signal.SIGINT, previous)
    assert sup.stop()[0]["returncode"] == -signal.SIGINT     # not SIGTERM's, 2 s later
    assert not psutil.pid_exists(child.pid)


def test_free_ports_are_distinct_loopback_ports_free_to_bind():
    """Several ports are probed at once, so no two are the same (probed one after another, a port
    closed by its probe could be handed out again: the demo once gave its engine one port for both
    frames and feedback), and each can be bound on 127.0.0.1 right after, TCP and UDP."""
    import socket

    from coach_live.runtime.supervisor import free_ports

    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        ports = free_ports(64, kind)
        assert len(set(ports)) == 64 and all(1024 <= p < 65536 for p in ports)
        held = []
        try:
            for p in ports:
                held.append(socket.socket(socket.AF_INET, kind))
                held[-1].bind(("127.0.0.1", p))
        finally:
            for s in held:
                s.close()


def test_a_restarted_child_is_quoted_in_its_own_words_even_when_it_speaks_first(
        sup, monkeypatch):
    """The supervisor writes a ``--- start N`` header into the log, then starts the child, which
    appends to the same file.  A parent descheduled right after the fork (a loaded machine) must
    still report the child's own last words: here every child is let speak, and exit, before
    ``Popen`` returns to the supervisor.  (A header left in the supervisor's file buffer was
    flushed after the child's output, and the reason quoted the header's last lines instead.)"""
    from coach_live.runtime import supervisor as sv

    real = subprocess.Popen

    def popen_then_wait_for_the_child(*args, **kwargs):
        proc = real(*args, **kwargs)
        proc.wait(30)  # the child has written everything and exited before the supervisor goes on
        return proc

    monkeypatch.setattr(sv.subprocess, "Popen", popen_then_wait_for_the_child)
    crash = _py("""
        import sys
        print("child ready", flush=True)
        print("device unplugged", file=sys.stderr, flush=True)
        sys.exit(3)
    """)
    child = sup.start(ProcessSpec("drv", fixed(crash), ready_text="child ready", restart=True))
    reason = _reason(sup)
    assert child.starts == 4
    assert reason.startswith("drv failed for good: 4 failures within 60 s, the last exit code 3: "
                             "child ready | device unplugged (log: "), reason
