"""The broker: an XSUB/XPUB proxy so any number of drivers and viewers meet at one address.

Publishers (drivers, the engine's output) connect to the front end; subscribers (the engine's
frame input, viewers, recorders, taps) connect to the back end.  Subscriptions travel upstream,
so a publisher only sends what someone wants.  The loop is ours rather than ``zmq.proxy`` so it
can stop on an event and count what passes.
"""

from __future__ import annotations

import threading

import zmq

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
        poller = zmq.Poller()
        poller.register(self.front, zmq.POLLIN)
        poller.register(self.back, zmq.POLLIN)
        try:
            while not stop.is_set():
                events = dict(poller.poll(100))
                if self.front in events:
                    while True:
                        try:
                            self.back.send(self.front.recv(zmq.NOBLOCK), zmq.NOBLOCK)
                            self.forwarded += 1
                        except zmq.Again:
                            break
                if self.back in events:
                    while True:
                        try:
                            self.front.send(self.back.recv(zmq.NOBLOCK))
                            self.subscriptions += 1
                        except zmq.Again:
                            break
        finally:
            self.front.close(0)
            self.back.close(0)
