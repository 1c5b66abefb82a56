"""ZeroMQ publish/subscribe sockets that speak :mod:`coach_live.wire`.

A :class:`Publisher` never blocks: at the high-water mark ZeroMQ drops messages for the slow
peer only, so one stalled viewer cannot delay the engine or the other viewers.  A viewer that
only wants the newest state subscribes with ``conflate=True`` (ZeroMQ keeps one message, the
newest: drop-oldest).  Receivers count sequence gaps and late (reordered) messages per topic and
count undecodable messages instead of failing.

The publisher is an XPUB socket so that it can see subscriptions arrive:
:meth:`Publisher.wait_subscribed` replaces the usual "sleep and hope" against ZeroMQ's
slow-joiner effect (messages published before a subscription reaches the publisher are lost).
"""

from __future__ import annotations

import errno
import os
import secrets
import time
from typing import Iterable, Sequence

import zmq

from .. import wire
from ..errors import DecodeError
from ..model import Feedback, Frame, RepetitionEvent
from . import security
from .security import CurveKeys
from .stats import StreamCounters

#: Default endpoints (loopback only; see :mod:`coach_live.runtime.security`).
FRAMES_ENDPOINT = "tcp://127.0.0.1:5560"
FEEDBACK_ENDPOINT = "tcp://127.0.0.1:5561"
CONTROL_ENDPOINT = "tcp://127.0.0.1:5562"
BROKER_FRONTEND = "tcp://127.0.0.1:5570"
BROKER_BACKEND = "tcp://127.0.0.1:5571"

DEFAULT_HWM = 1000


def context() -> zmq.Context:
    """The process-wide ZeroMQ context."""
    return zmq.Context.instance()


def defer_io_threads() -> bool:
    """Let this process's ZeroMQ I/O threads wait for a free core instead of preempting the caller.

    For every process that publishes or forwards: drivers, replay, the broker and the engine
    (their CLI commands call it).  Every ``send`` to an idle pipe wakes the I/O thread; as an
    ordinary thread it preempts the sending thread on its own core, and where the cores are
    shared with other busy processes the sender may then not get its core back for a scheduler
    tick (4 ms): that made the NatNet driver's p99 added latency 4.8 ms for 0.5 ms of work.  A
    ``SCHED_BATCH`` thread never preempts on wake-up, so the I/O thread runs on an idle core at
    once, or right after the thread that woke it goes back to waiting, and then moves all that
    piled up meanwhile in one go.  Measured on the 2-core VM, three runs alternating, medians:
    - the broker (``team_bench.py`` 20 × 2 over tcp): 0.29 → 0.21 cores, p99 210 → 18 ms, p50
      6.5 → 3.8 ms;
    - the engine at team load (the same bench, the broker already batch): 220 → 194 µs of CPU
      per frame, p50 3.18 → 2.92 ms, p99 9.2 → 7.2 ms; one engine now keeps up with 20
      athletes (p99 8 ms, against 0.43 s saturated).  The price is at light load, where the
      feedback of a tick's first frame waits until the tick's last frame is compared:
      ``runtime_bench.py`` 240 Hz × 3 over ipc, p50 +0.27 ms (× 1 unchanged; README, *Speed*).
    Call it before the process's first socket (the I/O threads start with it).  False where the
    platform has no ``SCHED_BATCH`` (then nothing changes).
    """
    policy = getattr(os, "SCHED_BATCH", None)
    if policy is None:
        return False
    context().set(zmq.THREAD_SCHED_POLICY, policy)
    return True


def open_socket(kind: int, endpoints: str | Sequence[str], *, bind: bool, keys: CurveKeys | None,
                options: Iterable[tuple[int, int]] = ()) -> zmq.Socket:
    """A socket with ``options`` and CURVE applied, bound or connected to every endpoint.

    Binding or connecting to a non-loopback endpoint without keys raises
    :class:`~.security.SecurityError`.
    """
    eps = [endpoints] if isinstance(endpoints, str) else list(endpoints)
    sock = context().socket(kind)
    try:
        for opt, value in options:
            sock.setsockopt(opt, value)
        security.apply(sock, keys, server=bind)
        for ep in eps:
            if bind:
                security.check_bind(ep, keys)
                try:
                    sock.bind(ep)
                except zmq.ZMQError as exc:
                    raise security.SecurityError(_bind_error(ep, exc)) from None
            else:
                security.check_connect(ep, keys)
                try:
                    sock.connect(ep)
                except zmq.ZMQError as exc:
                    raise security.SecurityError(
                        f"cannot connect to {ep}: {exc.strerror}; name the peer's host or address (a "
                        "wildcard such as * names no peer)") from None
    except BaseException:
        sock.close(0)
        raise
    return sock


def _bind_error(endpoint: str, exc: zmq.ZMQError) -> str:
    """The one line for a bind that failed: what to do about the usual causes."""
    if endpoint.startswith("ipc://") and exc.errno == errno.ENOENT:
        folder = os.path.dirname(endpoint.removeprefix("ipc://")) or "."
        return (f"cannot bind {endpoint}: the folder {folder} does not exist; create it "
                f"(mkdir -p -m 700 {folder}) or choose another endpoint")
    return (f"cannot bind {endpoint}: {zmq.strerror(exc.errno)}; is another coach-live process using it? "
            "choose another endpoint with the command's flags")


class Publisher:
    """Publishes frames, feedback, status and events on one endpoint (``bind`` or connect).

    :attr:`session` is a random identity of this publisher, sent in every hello (``"session"``):
    a driver that restarts numbers its frames from 0 again, and the new identity tells the engine
    to start that performer's stream afresh instead of dropping every frame as late.
    """

    def __init__(self, endpoint: str | Sequence[str], *, bind: bool = False, keys: CurveKeys | None = None,
                 hwm: int = DEFAULT_HWM) -> None:
        opts = [(zmq.SNDHWM, hwm), (zmq.LINGER, 500)]
        if not bind:  # while the peer is away, drop instead of queueing stale frames for later
            opts.append((zmq.IMMEDIATE, 1))
        self.socket = open_socket(zmq.XPUB, endpoint, bind=bind, keys=keys, options=opts)
        self.sent = 0
        self.dropped = 0
        self.session = secrets.token_hex(8)
        self._seq: dict[str, int] = {}
        self._subscriptions: set[bytes] = set()

    @property
    def endpoint(self) -> str:
        """The last endpoint bound or connected (with the real port when bound to port 0)."""
        return self.socket.getsockopt_string(zmq.LAST_ENDPOINT)

    def _next_seq(self, topic: str) -> int:
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        return seq

    def send_raw(self, data: bytes) -> None:
        """Send an already encoded message (replay, forwarding)."""
        try:
            self.socket.send(data, zmq.NOBLOCK)
            self.sent += 1
        except zmq.Again:
            self.dropped += 1

    def send_frame(self, frame: Frame) -> None:
        self.send_raw(wire.encode_frame(frame))

    def send_feedback(self, fb: Feedback) -> None:
        self.send_raw(wire.encode_feedback(fb))

    def send_status(self, process: str, status: dict) -> None:
        self.send_raw(wire.encode_status(process, status, seq=self._next_seq(f"status/{process}")))

    def send_event(self, ev: RepetitionEvent) -> None:
        self.send_raw(wire.encode_event(ev, seq=self._next_seq(f"event/{ev.performer_id}")))

    def send_hello(self, performer_id: str, joints: Sequence[str], *, extra: dict | None = None,
                   **kw: object) -> None:
        """``hello/<performer_id>`` carrying this publisher's :attr:`session` (``extra`` adds keys)."""
        self.send_raw(wire.encode_hello(performer_id, joints, seq=self._next_seq(f"hello/{performer_id}"),
                                        extra={"session": self.session, **(extra or {})}, **kw))

    def send_end(self, performer_id: str, stream: str = "frame") -> None:
        self.send_raw(wire.encode_end(performer_id, stream, seq=self._next_seq(f"end/{stream}/{performer_id}")))

    def poll_subscriptions(self) -> set[bytes]:
        """Read pending (un)subscriptions; returns the prefixes some peer subscribes to now."""
        while True:
            try:
                msg = self.socket.recv(zmq.NOBLOCK)
            except zmq.Again:
                return self._subscriptions
            if msg[:1] == b"\x01":
                self._subscriptions.add(msg[1:])
            elif msg[:1] == b"\x00":
                self._subscriptions.discard(msg[1:])

    def wait_subscribed(self, topic: str = "", timeout_s: float = 5.0) -> bool:
        """Wait until some peer subscribes to a prefix of ``topic``; False on timeout."""
        want = topic.encode()
        deadline = time.monotonic() + timeout_s
        while True:
            if any(want.startswith(s) for s in self.poll_subscriptions()):
                return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.socket.poll(int(min(left, 0.05) * 1000) + 1, zmq.POLLIN)

    def close(self, linger_ms: int = 500) -> None:
        self.socket.close(linger_ms)

    def __enter__(self) -> "Publisher":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Subscriber:
    """Receives and decodes messages whose topic starts with one of ``topics``.

    ``endpoint`` may be a list (one socket connected to several publishers).  Undecodable
    messages are counted in :attr:`counters` and skipped; so are sequence gaps and late arrivals
    per topic.  ``conflate=True`` keeps only the newest message (viewers): with several
    performers on one conflating socket, only the newest of any topic survives.
    """

    def __init__(self, endpoint: str | Sequence[str], topics: Sequence[str] = ("frame/",), *,
                 bind: bool = False, conflate: bool = False, keys: CurveKeys | None = None,
                 hwm: int = DEFAULT_HWM, max_message_bytes: int | None = None) -> None:
        opts = [(zmq.LINGER, 0)]
        opts.append((zmq.CONFLATE, 1) if conflate else (zmq.RCVHWM, hwm))
        if max_message_bytes is not None:   # before bind/connect: ZeroMQ applies it to new pipes only
            opts.append((zmq.MAXMSGSIZE, int(max_message_bytes)))
        self.socket = open_socket(zmq.SUB, endpoint, bind=bind, keys=keys, options=opts)
        for t in topics:
            self.socket.setsockopt(zmq.SUBSCRIBE, t.encode())
        self.counters = StreamCounters()

    @property
    def endpoint(self) -> str:
        return self.socket.getsockopt_string(zmq.LAST_ENDPOINT)

    def recv_raw(self, timeout_s: float | None = None) -> bytes | None:
        """The next message's bytes, undecoded; None after ``timeout_s`` (None = wait forever)."""
        if timeout_s is not None and not self.socket.poll(max(int(timeout_s * 1000), 0), zmq.POLLIN):
            return None
        return self.socket.recv()

    def recv(self, timeout_s: float | None = None) -> wire.Message | None:
        """The next decodable message, or None when none arrives within ``timeout_s``."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            left = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            data = self.recv_raw(left)
            if data is None:
                return None
            msg = self.note(data)
            if msg is not None:
                return msg

    def note(self, data: bytes) -> wire.Message | None:
        """Decode and count one received message (sequence gaps per stream, malformed ones);
        None when it does not decode.  For callers that read raw bytes (the recorder)."""
        try:
            msg = wire.decode(data)
        except DecodeError as exc:
            self.counters.bad(str(exc))
            return None
        if msg.kind in ("frame", "feedback"):
            self.counters.observe(msg.topic, msg.seq)
        elif msg.kind == "end" and msg.topic in self.counters.streams:
            self.counters.streams[msg.topic].reset()  # the next stream may number from 0
        elif msg.kind == "hello":
            self.counters.hello(msg.name, msg.body.get("session"))
        return msg

    def close(self) -> None:
        self.socket.close(0)

    def __enter__(self) -> "Subscriber":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
