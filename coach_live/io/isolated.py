"""Run a native parser in a child process, so that its crash is an error, not our death.

ezc3d is C++: on a damaged file it can segfault or abort, which would kill the engine that was
asked to load an expert.  :func:`call_isolated` runs a module-level function in one long-lived
worker process and returns its result.  If the worker dies, or does not answer within
``timeout_s``, it is killed, the next call starts a new one, and the caller gets a
:class:`~coach_live.errors.FormatError`.  The worker is reused, so only the first call pays the
start-up (about 0.4 s).

The worker is a fresh ``python`` running :func:`serve`, speaking length-prefixed pickles over its
stdin/stdout, not a ``multiprocessing`` process: spawn would re-run the caller's ``__main__``
(any script without an ``if __name__ == "__main__"`` guard), and fork is unsafe beside the
engine's threads.  Only the parent's own requests and the worker's answers cross the pipe.
"""

from __future__ import annotations

import importlib
import os
import pickle
import select
import struct
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any, BinaryIO

from ..errors import FormatError

#: Upper bound on the worker's address space (bytes): a parser fooled into a huge allocation
#: fails with an error instead of exhausting the machine.
WORKER_MEMORY_LIMIT = 8 << 30

_LEN = struct.Struct("<Q")


def _send(fh: BinaryIO, obj: object) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    fh.write(_LEN.pack(len(data)) + data)
    fh.flush()


def _recv(fh: BinaryIO) -> Any:
    head = fh.read(_LEN.size)
    if len(head) < _LEN.size:
        raise EOFError
    n = _LEN.unpack(head)[0]
    data = fh.read(n)
    if len(data) < n:
        raise EOFError
    return pickle.loads(data)


def serve() -> None:
    """The worker's loop: (module, function, args) in, ("ok", result) or ("err", text) out."""
    import resource
    resource.setrlimit(resource.RLIMIT_AS, (WORKER_MEMORY_LIMIT, WORKER_MEMORY_LIMIT))
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # whatever the parser prints goes to stderr, never into the protocol
    inp = sys.stdin.buffer
    while True:
        try:
            module, name, args = _recv(inp)
        except EOFError:
            return  # the parent went away
        try:
            result = ("ok", getattr(importlib.import_module(module), name)(*args))
        except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises FormatError
            result = ("err", f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0]}")
        _send(out, result)


class _Worker:
    """One worker process and the parent's ends of its pipes."""

    def __init__(self) -> None:
        # isolated mode (-I): neither the current directory nor PYTHON* variables reach the
        # worker's imports (a recording's folder could hold a 'numpy.py'); the package's own root
        # is put first explicitly, so it imports this very coach_live
        root = str(Path(__file__).resolve().parents[2])
        boot = f"import sys; sys.path.insert(0, {root!r}); from coach_live.io.isolated import serve; serve()"
        self.proc = subprocess.Popen([sys.executable, "-I", "-c", boot], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, close_fds=True)
        self.pid = os.getpid()

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()
        for fh in (self.proc.stdin, self.proc.stdout):
            fh.close()


_lock = threading.Lock()
_worker: _Worker | None = None


def call_isolated(module: str, name: str, args: tuple, timeout_s: float, what: str) -> Any:
    """``module.name(*args)`` in the worker; FormatError starting with ``what`` if it crashes,
    hangs, or raises (the function's own exception becomes the message)."""
    global _worker
    with _lock:
        if _worker is None or _worker.pid != os.getpid() or _worker.proc.poll() is not None:
            _worker = _Worker()
        w = _worker
        try:
            _send(w.proc.stdin, (module, name, args))
            if not select.select([w.proc.stdout], [], [], timeout_s)[0]:
                w.kill()
                _worker = None
                raise FormatError(f"{what}: the parser did not finish within {timeout_s:g} s; the file is corrupt")
            status, value = _recv(w.proc.stdout)
        except (EOFError, OSError):
            w.kill()
            _worker = None
            raise FormatError(f"{what}: the parser crashed on it (exit code {w.proc.returncode}); "
                              "the file is corrupt") from None
        except BaseException:
            # interrupted between request and reply (Ctrl-C): the reply would answer the next
            # call, so this worker is done
            w.kill()
            _worker = None
            raise
    if status == "err":
        raise FormatError(f"{what}: the parser rejected it ({value}); the file is corrupt")
    return value

