"""Opening a recording safely: a regular file, not too big, checked before a byte is read.

A FIFO, a device or a directory given as a recording would block or fail deep inside a reader
(``inspect /dev/stdin``, a named pipe nobody writes to), and a multi-gigabyte file would be read
whole before a reader found it is not a recording.  Every reader in :mod:`coach_live.io` opens
its file through :func:`open_regular` (or :func:`read_bytes` / :func:`read_text`), which opens
without blocking, checks the type and size on the open descriptor (no race with a file swapped
after a ``stat``), and raises a one-line :class:`~coach_live.errors.FormatError` otherwise.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO

from ..errors import FormatError

#: Largest recording a reader accepts (bytes): 256 MiB, about 28 minutes of 41 markers at 240 Hz
#: in C3D float storage (the biggest real capture in the corpus is 1.5 MB).  Session files, read
#: in chunks, are exempt.
MAX_FILE_BYTES = 256 << 20


def open_regular(path: str | Path, max_bytes: int | None = MAX_FILE_BYTES) -> BinaryIO:
    """``path`` opened for binary reading; FormatError if it is missing, not a regular file, or
    larger than ``max_bytes`` (None: no limit, for files read in chunks)."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise FormatError(f"cannot read '{p}': no such file; check the path") from None
    except OSError as exc:
        raise FormatError(f"cannot read '{p}': {exc.strerror}; check the path and its permissions") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode) \
                else "a device or socket"
            raise FormatError(f"cannot read '{p}': it is {kind}, not a regular file; give a recording file")
        if max_bytes is not None and st.st_size > max_bytes:
            raise FormatError(f"cannot read '{p}': {st.st_size / 1e6:.0f} MB is more than the "
                              f"{max_bytes / 1e6:.0f} MB a recording may have; split or trim it")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes(path: str | Path, max_bytes: int = MAX_FILE_BYTES) -> bytes:
    """The whole of a regular file of at most ``max_bytes`` (see :func:`open_regular`)."""
    with open_regular(path, max_bytes) as fh:
        data = fh.read(max_bytes + 1)
    if len(data) > max_bytes:  # it grew after the check
        raise FormatError(f"cannot read '{path}': more than the {max_bytes / 1e6:.0f} MB a recording may have")
    return data


def read_text(path: str | Path, errors: str = "strict") -> str:
    """A text file as UTF-8, a leading byte-order mark dropped; FormatError if not UTF-8."""
    try:
        return read_bytes(path).decode("utf-8-sig", errors=errors)
    except UnicodeDecodeError as exc:
        raise FormatError(f"cannot read '{path}': not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
