"""JSON from peers is bounded: deep nesting or huge texts are a counted drop or a one-line error
answer, never a RecursionError that ends the engine.

A real engine serves in a thread on ipc:// sockets; hostile hellos arrive on its frame socket
and hostile requests on its control socket, and the engine goes on answering.
"""

from __future__ import annotations

import threading

import pytest
import zmq

from coach_live import wire
from coach_live.errors import DecodeError
from coach_live.runtime.bus import Publisher
from coach_live.runtime.engine_proc import EngineProcess
from _runtime_util import cmu_expert, control, ipc, wait_for

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

DEEP = 5000  # far past Python's recursion limit


def _nested(depth: int) -> bytes:
    return b'{"performer_id": "p1", "joints": ' + b"[" * depth + b"]" * depth + b"}"


def _message(kind: str, name: str, payload: bytes) -> bytes:
    """A well-formed message of ``kind`` around a raw JSON payload."""
    return wire._pack(kind, wire._topic(kind, name), payload, seq=0, capture_ns=0, send_ns=0,
                      source="unknown", flags=0, joints=0)


def _raw_request(endpoint: str, parts: list[bytes], timeout_s: float = 20.0) -> dict:
    """Send ``parts`` as one control request (a plain REQ socket) and return the JSON reply."""
    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    try:
        sock.send_multipart(parts)
        assert sock.poll(int(timeout_s * 1000)), "the engine did not answer"
        return wire.load_json(sock.recv(), "reply")
    finally:
        sock.close(0)


@pytest.mark.parametrize("kind", ["hello", "status"])
def test_decoding_deeply_nested_or_huge_json_is_a_decode_error(kind):
    with pytest.raises(DecodeError, match=r"nests JSON 5001 levels deep, more than the 32") as err:
        wire.decode(_message(kind, "p1", _nested(DEEP)))
    assert "\n" not in str(err.value)
    with pytest.raises(DecodeError, match="more than the 262144 accepted"):
        wire.decode(_message(kind, "p1", b'{"pad": "' + b"x" * wire.MAX_JSON_BYTES + b'"}'))
    brackets_in_text = b'{"name": "' + b"[" * DEEP + b'"}'      # brackets inside a string are text
    assert wire.decode(_message(kind, "p1", brackets_in_text)).body["name"] == "[" * DEEP


def test_hostile_hellos_and_control_requests_leave_the_engine_serving(tmp_path):
    d = tmp_path
    cmu_expert(1, d / "dj1.npz")
    eps = {k: ipc(d, k) for k in ("frames", "feedback", "control")}
    engine = EngineProcess(str(d / "dj1.npz"), frames=eps["frames"], feedback=eps["feedback"],
                           control=eps["control"])
    halt = threading.Event()
    thread = threading.Thread(target=engine.run, args=(halt,))
    thread.start()
    driver = Publisher(eps["frames"])
    try:
        wait_for(lambda: driver.wait_subscribed("hello/", 0.05))
        driver.send_raw(_message("hello", "p1", _nested(DEEP)))
        st = wait_for(lambda: (s := control(eps["control"], {"cmd": "stats"})["stats"])["malformed"] and s)
        assert st["malformed"] == 1 and "levels deep" in st["last_error"]
        deep = _raw_request(eps["control"], [b"[" * DEEP + b"]" * DEEP])
        assert deep["ok"] is False and "levels deep" in deep["error"] and "\n" not in deep["error"]
        huge = _raw_request(eps["control"], [b'{"cmd": "stats", "pad": "' + b"x" * 100_000 + b'"}'])
        assert huge["ok"] is False and "more than the 65536 accepted" in huge["error"]
        two = _raw_request(eps["control"], [b'{"cmd": "stats"}', b'{"cmd": "stats"}'])
        assert two["ok"] is False and "2 message parts" in two["error"]
        st = control(eps["control"], {"cmd": "stats"})["stats"]
        assert st["control_errors"] == 3 and thread.is_alive()
    finally:
        halt.set()
        thread.join(10)
        driver.close()
