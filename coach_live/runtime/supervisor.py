"""Start, watch, restart and stop a set of child processes: what ``coach-live session`` and
``coach-live demo`` run their processes with.

The supervisor knows nothing about what its children do: each is a :class:`ProcessSpec`, an
argv (a function of the start number, so a restarted recorder can write a new segment) and a
ready line.  It starts them in the order given, each in its own process group with its output
in ``LOGS/<name>.log``, and waits (up to a deadline) until a child is ready: until its output
holds its ready text (our commands print a line once their sockets are open).

:meth:`Supervisor.poll`, called a few times a second from the owner's loop, notices children
that exited.  One with ``restart`` is started again after an exponential back-off (each
restart is reported with its exit code and the last lines of its output); one that failed
``max_failures`` times within ``window_s`` has failed for good, and when it is ``required``
the session must stop: :meth:`poll` returns the reason.  Exit code 0 is no sign of a finished
job (every coach-live command exits 0 on SIGTERM): it is "finished" only for a child with
``finishes`` (a replay without loop), and ends the session for one with ``ends_session`` (a
viewer whose window was closed); any other exit is restarted (or, without ``restart``, is a
failure).

:meth:`Supervisor.stop` stops every child, newest first: SIGINT to its process group, then
SIGTERM, then SIGKILL, each with a deadline, with SIGINT, SIGTERM and SIGHUP held off (a
second Ctrl-C cannot cut the ordered stop short).  No child outlives the supervisor: on Linux each is
started with ``PR_SET_PDEATHSIG`` (SIGTERM when the supervisor dies, even by SIGKILL), and the
owner calls :meth:`stop` in a ``finally``.  Everything runs on the owner's thread (the death
signal follows the thread that started the child).
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Sequence

from ..errors import CoachLiveError

#: Child states, as the status table shows them.
STARTING, READY, RESTARTING, FAILED, STOPPED = "starting", "ready", "restarting", "failed", "stopped"
#: Seconds a child has to print its ready line (a simulator synthesising a suit's sensors from a
#: recording took over 20 s on a loaded 2-core VM before it opened its ports).
READY_S = 60.0
#: Seconds the engine may take to be ready: it loads (or builds) every expert and, on a machine's
#: first run, compiles the per-frame kernels (about 8 s on an idle 2-core VM, far more under load).
ENGINE_READY_S = 90.0
#: The signals that stop an owner (:func:`raise_on_signals`) and that :func:`interrupts_held` holds off.
STOP_REQUESTS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: (signal, seconds to wait for the exit) in the order :meth:`Supervisor.stop` sends them.
STOP_SIGNALS = ((signal.SIGINT, 3.0), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0))
_PR_SET_PDEATHSIG = 1


class SupervisorError(CoachLiveError):
    """A child could not start (it exited, or was not ready in time)."""


def fixed(argv: Sequence[str]) -> Callable[[int], list[str]]:
    """An argv that is the same for every start."""
    return lambda _start: list(argv)


def free_ports(count: int, kind: int = socket.SOCK_STREAM) -> list[int]:
    """``count`` distinct loopback ports (TCP or UDP, by socket ``kind``) that the OS reports free
    now, for children to bind.  All are probed at once: a port probed and closed can be handed out
    again to the next probe (a demo once gave its engine the same port for frames and feedback)."""
    probes: list[socket.socket] = []
    try:
        for _ in range(count):
            probes.append(socket.socket(socket.AF_INET, kind))
            probes[-1].bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in probes]
    finally:
        for s in probes:
            s.close()


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """One loopback port that the OS reports free now (see :func:`free_ports` for several)."""
    return free_ports(1, kind)[0]


@dataclass
class ProcessSpec:
    """One child: how to start it and what to do when it exits."""

    name: str
    #: start number (1 for the first start, 2 for the first restart, …) → argv (program first)
    argv: Callable[[int], list[str]]
    #: ready once its output holds this text ("": any output at all; None: as soon as it runs)
    ready_text: str | None = ""
    #: output holding this text is never taken as ready (a command's one-line error before it exits)
    error_text: str | None = None
    ready_s: float = READY_S
    #: restarted after a back-off when it exits (else it stays stopped or failed)
    restart: bool = False
    #: when it fails for good (or, without ``restart``, exits without having finished) the session stops
    required: bool = True
    #: its exit with code 0 means its work is done (a replay without loop): not restarted, no failure
    finishes: bool = False
    #: its exit with code 0 ends the session (a viewer window closed)
    ends_session: bool = False
    #: a role shown beside its name (engine, driver, …)
    role: str = ""
    #: the folder it runs in (None: the supervisor's)
    cwd: Path | None = None


@dataclass(frozen=True)
class RestartPolicy:
    """Back-off ``backoff_s`` · 2^(failures in the window − 1), at most ``max_backoff_s``; failed
    for good at ``max_failures`` exits within ``window_s``."""

    backoff_s: float = 0.5
    max_backoff_s: float = 8.0
    max_failures: int = 5
    window_s: float = 60.0


@dataclass
class Child:
    """A started :class:`ProcessSpec`: its process, state and counters."""

    spec: ProcessSpec
    log: Path
    proc: subprocess.Popen | None = None
    state: str = STARTING
    starts: int = 0
    exits: collections.deque = field(default_factory=collections.deque)  #: monotonic times of unplanned exits
    last_exit: int | None = None
    restart_at: float | None = None
    ready_by: float = 0.0
    _log_from: int = 0     # where this start's output begins in the log
    _scanned: int = 0      # how far the ready text has been looked for
    _errored: bool = False  # this start printed its error line

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def restarts(self) -> int:
        return max(self.starts - 1, 0)

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def output(self) -> str:
        """What this start of the child has written so far."""
        try:
            with self.log.open("rb") as fh:
                fh.seek(self._log_from)
                return fh.read().decode(errors="replace")
        except OSError:
            return ""

    def tail(self, n: int = 3) -> str:
        """The last ``n`` non-empty lines of this start's output, joined by `` | ``."""
        lines = [ln.strip() for ln in self.output().splitlines() if ln.strip()]
        return " | ".join(lines[-n:])

    def _has_ready_text(self) -> bool:
        text = self.spec.ready_text
        if text is None:
            return True
        try:
            with self.log.open("rb") as fh:
                fh.seek(self._scanned)
                new = fh.read()
        except OSError:
            return False
        error = self.spec.error_text
        if self._errored or error and error.encode() in new:
            self._errored = True   # never ready after its error line: it is on its way out
            return False
        if not text:
            return bool(new.strip())
        found = text.encode() in new
        self._scanned += max(len(new) - len(text.encode()), 0)  # a line split across two reads is still found
        return found


@contextlib.contextmanager
def raise_on_signals() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP raise KeyboardInterrupt while the block runs, so that the owner's
    ``finally`` stops the children: they live in their own process groups, and a terminal's Ctrl-C
    reaches only the supervisor, which stops them in order.  (SIGINT too: a process started in
    the background of a shell has it ignored.)"""
    def interrupt(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    previous = {sig: signal.signal(sig, interrupt) for sig in STOP_REQUESTS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def interrupts_held(*, discard: bool = False) -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP wait until the block is done, then arrive as usual; with
    ``discard`` those that came meanwhile are dropped instead (a second Ctrl-C during a stop
    asks for what is already happening)."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_REQUESTS)
    try:
        yield
    finally:
        if discard:
            while signal.sigtimedwait(STOP_REQUESTS, 0) is not None:
                pass
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def describe_exit(code: int | None) -> str:
    """``exit code 3``, ``killed by SIGKILL``."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def _child_setup(parent: int) -> Callable[[], None]:
    """The ``preexec_fn`` of every child: Ctrl-C's default back (a supervisor started in the
    background of a shell inherits SIGINT ignored, and so would its children), and on Linux
    SIGTERM when the supervisor dies (exiting at once when it is already gone)."""
    prctl = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None

    def prepare() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if prctl is not None:
            prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
            if os.getppid() != parent:
                os._exit(1)
    return prepare


class Supervisor:
    """Runs the children named by ``specs``; ``report`` receives one line per thing that happened
    (started, ready, exited, restarting, failed for good)."""

    def __init__(self, logs: str | Path, *, policy: RestartPolicy = RestartPolicy(),
                 report: Callable[[str], None] = lambda line: print(line, flush=True),
                 env: dict[str, str] | None = None,
                 stop_signals: Sequence[tuple[int, float]] = STOP_SIGNALS) -> None:
        self.logs = Path(logs)
        self.policy = policy
        self.stop_signals = tuple(stop_signals)
        self.report = report
        self.env = dict(env if env is not None else os.environ, PYTHONUNBUFFERED="1")
        self.children: list[Child] = []

    # ------------------------------------------------------------------ starting

    def start(self, spec: ProcessSpec) -> Child:
        """Start ``spec`` and wait until it is ready (see :meth:`start_all`)."""
        return self.start_all([[spec]])[0]

    def start_all(self, stages: Sequence[Sequence[ProcessSpec]]) -> list[Child]:
        """Start each stage's children together, and the next stage once they are all ready.

        A required child that exits first or is not ready within its ``ready_s`` raises
        SupervisorError with its own last words (a session that cannot start fails at once, not
        after its back-offs); another is handled like a later exit.  The children stay
        supervised either way (:meth:`stop` stops them)."""
        started = []
        for stage in stages:
            children = [self._add(spec) for spec in stage]
            started += children
            for child in children:
                self._launch(child)
            while any(c.state == STARTING for c in children):
                for child in children:
                    if child.state == STARTING:
                        self._check_ready(child)
                time.sleep(0.02)
            for child in children:
                if child.state == READY:
                    self.report(f"  {child.name} running (pid {child.pid}, log {child.log})")
                elif child.spec.required:
                    raise SupervisorError(self._why(child))
                else:  # an optional child that cannot start is reported, and restarted when it may be
                    self._exited(child, time.monotonic())
        return started

    def _add(self, spec: ProcessSpec) -> Child:
        if any(c.name == spec.name for c in self.children):
            raise ValueError(f"a child named {spec.name!r} is already supervised")
        self.logs.mkdir(parents=True, exist_ok=True)
        child = Child(spec, self.logs / f"{spec.name}.log")
        child.log.write_bytes(b"")
        self.children.append(child)
        return child

    def _launch(self, child: Child) -> None:
        child.starts += 1
        argv = child.spec.argv(child.starts)
        with child.log.open("ab") as fh:
            if child.starts > 1:
                fh.write(f"--- start {child.starts}: {' '.join(argv)}\n".encode())
                # on disk before the child starts: the child appends to the same file through its own
                # descriptor, and a header still in this buffer would land after its first words
                fh.flush()
            child._log_from = child._scanned = fh.tell()
            child._errored = False
            if child.starts == 1:
                self.report(f"starting {child.name:<10} {' '.join(argv)}")
            child.proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                          env=self.env, cwd=child.spec.cwd, start_new_session=True,
                                          preexec_fn=_child_setup(os.getpid()))
        child.state, child.restart_at = STARTING, None
        child.ready_by = time.monotonic() + child.spec.ready_s

    def _check_ready(self, child: Child) -> None:
        """STARTING → READY when the ready text is there; → exited, or killed past the deadline."""
        if child._has_ready_text():
            child.state = READY
            if child.starts > 1:
                self.report(f"{child.name} ready again (restart {child.restarts}, pid {child.pid})")
            return
        if child.proc.poll() is not None:
            child.state, child.last_exit = STOPPED, child.proc.returncode
        elif time.monotonic() > child.ready_by:
            self._kill(child)
            child.state, child.last_exit = FAILED, None  # not an exit of its own: it was not ready

    def _why(self, child: Child) -> str:
        if child.last_exit is None:
            return (f"{child.name} was not ready within {child.spec.ready_s:g} s: "
                    f"{child.tail() or 'no output'} (log: {child.log})")
        return (f"{child.name} exited with code {child.last_exit}: {child.tail() or 'no output'} "
                f"(log: {child.log})")

    # ------------------------------------------------------------------ watching

    def poll(self) -> str | None:
        """Notice exits, restart what is due, check readiness; the reason to end the session, or None."""
        now = time.monotonic()
        for child in self.children:
            if child.state == STARTING:
                self._check_ready(child)
                if child.state == STARTING:
                    continue
                if child.state in (STOPPED, FAILED):  # died (or hung) before it was ready
                    reason = self._exited(child, now)
                    if reason:
                        return reason
                continue
            if child.state == RESTARTING and child.restart_at is not None and now >= child.restart_at:
                self._launch(child)
                continue
            if child.state == READY and child.proc.poll() is not None:
                child.last_exit = child.proc.returncode
                if child.spec.ends_session and child.last_exit == 0:
                    child.state = STOPPED
                    return f"{child.name} ended"
                reason = self._exited(child, now)
                if reason:
                    return reason
        return None

    def _exited(self, child: Child, now: float) -> str | None:
        """Decide what follows an unplanned exit (or a start that never became ready)."""
        spec, pol = child.spec, self.policy
        what = describe_exit(child.last_exit) if child.last_exit is not None else \
            f"not ready within {spec.ready_s:g} s"
        tail = child.tail() or "no output"
        finished = spec.finishes and child.last_exit == 0
        if not spec.restart or finished:
            child.state = STOPPED if finished else FAILED
            self.report(f"{child.name} stopped ({what}): {tail}")
            if spec.required and not finished:
                return f"{child.name} exited ({what}): {tail} (log: {child.log})"
            return None
        child.exits.append(now)
        while child.exits and now - child.exits[0] > pol.window_s:
            child.exits.popleft()
        if len(child.exits) >= pol.max_failures:
            child.state = FAILED
            self.report(f"{child.name} failed for good: {len(child.exits)} failures in {pol.window_s:g} s "
                        f"(last: {what}): {tail}")
            if spec.required:
                return (f"{child.name} failed for good: {len(child.exits)} failures within {pol.window_s:g} s, "
                        f"the last {what}: {tail} (log: {child.log})")
            return None
        delay = min(pol.backoff_s * 2 ** (len(child.exits) - 1), pol.max_backoff_s)
        child.state, child.restart_at = RESTARTING, now + delay
        self.report(f"{child.name} exited ({what}); restart {child.starts} in {delay:g} s: {tail}")
        return None

    # ------------------------------------------------------------------ stopping

    def stop(self) -> list[dict]:
        """Stop every child, newest first: SIGINT to it (as Ctrl-C), then SIGTERM, then SIGKILL to
        its process group, each with a deadline; then SIGKILL to whatever is left in its group (a
        helper process it started).  Stop requests (SIGINT, …) that arrive meanwhile are dropped.
        Returns name, pid, returncode, restarts and state of each."""
        with interrupts_held(discard=True):
            self._stop_all()
        return [{"name": c.name, "pid": c.pid, "returncode": None if c.proc is None else c.proc.poll(),
                 "restarts": c.restarts, "state": c.state} for c in self.children]

    def _stop_all(self) -> None:
        for child in reversed(self.children):
            if child.proc is None:
                continue
            for sig, wait in self.stop_signals:
                if child.proc.poll() is not None:
                    break
                if sig == signal.SIGINT:
                    child.proc.send_signal(sig)   # the child itself: it stops its helpers in order
                else:
                    self._signal(child, sig)
                try:
                    child.proc.wait(wait)
                except subprocess.TimeoutExpired:
                    pass
            self._signal(child, signal.SIGKILL)
            if child.state != FAILED:
                child.state = STOPPED

    def _kill(self, child: Child) -> None:
        self._signal(child, signal.SIGKILL)
        child.proc.wait()

    @staticmethod
    def _signal(child: Child, sig: int) -> None:
        try:
            os.killpg(child.proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass
