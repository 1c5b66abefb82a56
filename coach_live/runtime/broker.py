"""The broker: an XSUB/XPUB proxy so any number of drivers and viewers meet at one address.

Publishers (drivers, the engine's output) connect to the front end; subscribers (the engine's
frame input, viewers, recorders, taps) connect to the back end.  Subscriptions travel upstream,
so a publisher only sends what someone wants.

Every message of a team passes the broker (each frame on its way to an engine, each feedback on
its way to a viewer), so the forwarding is libzmq's own loop (``zmq_proxy_steerable``, in C,
without the GIL, the message moved from socket to socket without a copy into Python), run in a
thread of its own and steered over an inproc socket: STATISTICS for the counts, TERMINATE to stop.
For the team of 20 athletes at 240 Hz (``benchmarks/team_bench.py``, medians of three runs
alternating) the broker takes 0.26 cores this way against 0.32 with the Python loop it replaced:
most of what is left is the sockets' own I/O threads.
"""

from __future__ import annotations

import sys
import threading

import zmq

from ..errors import CoachLiveError
from .bus import BROKER_BACKEND, BROKER_FRONTEND, open_socket
from .security import CurveKeys


class Broker:
    """Binds ``frontend`` (XSUB) and ``backend`` (XPUB); :meth:`run` forwards until stopped."""

    def __init__(self, frontend: str = BROKER_FRONTEND, backend: str = BROKER_BACKEND, *,
                 keys: CurveKeys | None = None, hwm: int = 10_000) -> None:
        opts = [(zmq.LINGER, 0), (zmq.SNDHWM, hwm), (zmq.RCVHWM, hwm)]
        self.front = open_socket(zmq.XSUB, frontend, bind=True, keys=keys, options=opts)
        try:
            self.back = open_socket(zmq.XPUB, backend, bind=True, keys=keys, options=opts)
        except BaseException:
            self.front.close(0)
            raise
        self.forwarded = 0
        self.subscriptions = 0

    def run(self, stop: threading.Event) -> None:
        """Forward until ``stop`` is set (this thread waits on it, so signal handlers run), then
        count what passed: ``forwarded`` messages from publishers, ``subscriptions`` messages
        (subscribe and unsubscribe) from subscribers.  A proxy that fails ends the run with
        its error (a CoachLiveError naming it)."""
        ctx = self.front.context
        address = f"inproc://coach-live-broker-control-{id(self)}"
        control, steer = ctx.socket(zmq.PAIR), ctx.socket(zmq.PAIR)
        control.bind(address)
        steer.connect(address)
        failed: list[zmq.ZMQError] = []

        def forward() -> None:
            try:
                zmq.proxy_steerable(self.front, self.back, None, control)
            except zmq.ZMQError as exc:
                failed.append(exc)

        proxy = threading.Thread(target=forward, name="coach-live-broker", daemon=True)
        proxy.start()
        try:
            while not stop.wait(0.5) and proxy.is_alive():
                pass
        finally:
            if proxy.is_alive():
                steer.send(b"STATISTICS")
                if steer.poll(5000):
                    counts = [int.from_bytes(part, sys.byteorder) for part in steer.recv_multipart()]
                    self.forwarded, self.subscriptions = counts[0], counts[4]   # front, back messages in
                steer.send(b"TERMINATE")
                proxy.join(5)
            for sock in (steer, control, self.front, self.back):
                sock.close(0)
        if failed:
            raise CoachLiveError(f"the broker's proxy stopped: {failed[0]}")
