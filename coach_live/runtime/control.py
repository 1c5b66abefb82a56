"""A client for the engine's control socket (REQ/REP, JSON; commands in ``docs/protocol.md``).

The engine binds its control REP socket as the CURVE server when the session config names keys;
:class:`ControlClient` is the matching REQ side, with the client keys of the same config
(``keys=cfg.client_keys()``).  A client whose key is not authorised, or who has no keys at all,
is never answered (ZeroMQ drops the handshake), so :meth:`ControlClient.request` reports that as
a timeout naming the likely causes.

The client is a DEALER socket speaking the REQ envelope (an empty delimiter, then the request),
not a REQ socket: after a failed CURVE handshake ZeroMQ closes the connection for good, and a
REQ ``send`` then blocks forever waiting for a peer.  The DEALER waits for a writable peer and
for the reply with bounded polls, so ``timeout_s`` holds whatever the handshake does.
"""

from __future__ import annotations

import json
import time

import zmq

from ..errors import CoachLiveError
from .bus import CONTROL_ENDPOINT, open_socket
from .security import CurveKeys


class ControlError(CoachLiveError):
    """The engine did not answer a control request, or answered something that is not JSON."""


class ControlClient:
    """Sends JSON requests to an engine's control endpoint, one at a time."""

    def __init__(self, endpoint: str = CONTROL_ENDPOINT, keys: CurveKeys | None = None) -> None:
        self.endpoint = endpoint
        self._keys = keys
        self._sock = self._open()

    def _open(self) -> zmq.Socket:
        return open_socket(zmq.DEALER, self.endpoint, bind=False, keys=self._keys,
                           options=[(zmq.LINGER, 0), (zmq.SNDTIMEO, 0)])

    def request(self, request: dict, timeout_s: float = 5.0) -> dict:
        """Send ``request`` (e.g. ``{"cmd": "stats"}``) and return the engine's reply.

        The reply is ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``, as the engine
        sends it.  No reply within ``timeout_s`` (nor a peer to send to) raises
        :class:`ControlError`; the socket is then reopened, so a late reply to this request can
        never be taken for the answer to the next one, and a failed handshake is tried afresh.
        """
        deadline = time.monotonic() + max(timeout_s, 0.0)
        parts = None
        if self._wait(zmq.POLLOUT, deadline):
            try:
                self._sock.send_multipart([b"", json.dumps(request).encode()])
            except zmq.Again:
                pass  # the peer went away between the poll and the send: no reply will come
            else:
                parts = self._reply(deadline)
        if parts is None:
            self._sock.close(0)
            self._sock = self._open()
            raise ControlError(
                f"no control reply from {self.endpoint} within {timeout_s:g} s; check that the engine "
                "runs there and, with CurveZMQ, that this machine's client key is in the engine's "
                "authorized_clients folder and the session config (--config) names the same keys")
        raw = parts[1]
        try:
            reply = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ControlError(f"the control reply from {self.endpoint} is not JSON ({exc}); is "
                               "that endpoint an engine's control socket?") from None
        if not isinstance(reply, dict):
            raise ControlError(f"the control reply from {self.endpoint} is not a JSON object; is "
                               "that endpoint an engine's control socket?")
        return reply

    def _wait(self, event: int, deadline: float) -> bool:
        """Poll the socket for ``event`` until ``deadline`` (monotonic seconds)."""
        left_ms = max(int((deadline - time.monotonic()) * 1000), 0)
        return bool(self._sock.poll(left_ms, event))

    def _reply(self, deadline: float) -> list[bytes] | None:
        """The reply envelope ``[b"", body]`` before ``deadline``; anything else is skipped."""
        while self._wait(zmq.POLLIN, deadline):
            parts = self._sock.recv_multipart()
            if len(parts) == 2 and parts[0] == b"":
                return parts
        return None

    def close(self) -> None:
        self._sock.close(0)

    def __enter__(self) -> "ControlClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: How the answers name the driver commands.
DRIVER_COMMAND_NAMES = {"reset_heading": "heading reset", "recalibrate": "recalibration"}


def driver_command_outcome(op: str, reply: dict) -> tuple[bool, str]:
    """(delivered, a short line) for the engine's ``reply`` to driver command ``op``
    (``reset_heading``, ``recalibrate``): delivered when the engine forwarded it and a driver of
    every performer it went to listens for commands.  What the driver then made of it is in its
    status (``status/drive-<name>`` on the engine's output: ``last_command``, ``command_errors``)."""
    name = DRIVER_COMMAND_NAMES.get(op, op)
    if not reply.get("ok"):
        return False, f"{name} refused: {reply.get('error', 'no reason given')}"
    forwarded, listening = list(reply.get("forwarded", [])), list(reply.get("listening", []))
    deaf = [str(pid) for pid in forwarded if pid not in listening]
    why = [f"no driver of {', '.join(deaf)} listens for commands"] if deaf else []
    if reply.get("unsupported"):
        why.append(f"the driver of {', '.join(map(str, reply['unsupported']))} does not support it")
    head = (f"{name} sent to the driver of {', '.join(map(str, listening))}" if listening
            else f"{name} reached no driver")
    text = head + ("; " if listening else ": ") + "; ".join(why) if why else head
    return bool(listening) and not deaf, text
