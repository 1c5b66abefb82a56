"""The control client against a real engine whose control socket is CURVE-encrypted.

An authorised client (its public key in ``authorized_clients/``) gets answers; a client with a
valid key pair the engine does not know, and one without keys, get nothing and a clear error.
"""

from __future__ import annotations

import threading

import pytest
import zmq

from coach_live.runtime.control import ControlClient, ControlError
from coach_live.runtime.engine_proc import EngineProcess
from coach_live.runtime.security import CurveKeys, SecurityError, generate_keys, load_keys
from _runtime_util import cmu_expert, free_tcp, ipc, wait_for

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    """An engine (expert cmu1, from the bundled CMU 02_05) with CurveZMQ keys on all sockets,
    serving in a thread."""
    d = tmp_path_factory.mktemp("control")
    cmu_expert(1, d / "dj1.npz")
    generate_keys(d / "lab", ("coach",))
    generate_keys(d / "elsewhere", ("coach",))  # a valid key pair the engine does not know
    control = free_tcp()
    proc = EngineProcess(str(d / "dj1.npz"), frames=ipc(d, "frames"), feedback=ipc(d, "feedback"),
                         control=control, server_keys=load_keys(d / "lab", "server"))
    halt = threading.Event()
    thread = threading.Thread(target=proc.run, args=(halt,), daemon=True)
    thread.start()
    yield {"proc": proc, "control": control, "dir": d}
    halt.set()
    thread.join(10)


def test_authorised_client_gets_answers(engine):
    keys = load_keys(engine["dir"] / "lab", "client", "coach")
    with ControlClient(engine["control"], keys=keys) as client:
        stats = client.request({"cmd": "stats"}, timeout_s=10.0)
        assert stats["ok"] and stats["stats"]["process"] == "engine"
        assert client.request({"cmd": "set_sensitivity", "value": 0.07}, timeout_s=10.0) == \
            {"ok": True, "sensitivity": 0.07}
        bad = client.request({"cmd": "fly"}, timeout_s=10.0)
        assert bad["ok"] is False and "unknown command" in bad["error"]
    assert engine["proc"].settings["sensitivity"] == 0.07


def test_unauthorised_and_plain_clients_get_nothing(engine):
    server_public = load_keys(engine["dir"] / "lab", "server").public
    other = load_keys(engine["dir"] / "elsewhere", "client", "coach")
    stranger = CurveKeys(other.public, other.secret, server_public)  # knows the server's public key
    before = engine["proc"].settings.get("tolerance")
    for keys in (stranger, None):
        with ControlClient(engine["control"], keys=keys) as client:
            with pytest.raises(ControlError, match="no control reply.*authorized_clients") as err:
                client.request({"cmd": "set_tolerance", "value": 0.9}, timeout_s=1.0)
            assert "\n" not in str(err.value)
    assert engine["proc"].settings.get("tolerance") == before     # nothing reached the engine
    good = load_keys(engine["dir"] / "lab", "client", "coach")
    with ControlClient(engine["control"], keys=good) as client:     # and the engine still serves
        assert client.request({"cmd": "stats"}, timeout_s=10.0)["ok"]


def test_client_survives_a_timeout_and_refuses_remote_plaintext(tmp_path):
    silent = ipc(tmp_path, "nobody")                        # no engine here
    with ControlClient(silent) as client:
        for _ in range(2):                                  # the REQ socket is reopened in between
            with pytest.raises(ControlError, match="no control reply"):
                client.request({"cmd": "stats"}, timeout_s=0.2)
    with pytest.raises(SecurityError, match="refusing to connect to tcp://10.1.2.3:5562 without encryption"):
        ControlClient("tcp://10.1.2.3:5562")


def test_a_failed_handshake_is_a_timeout_not_a_send_that_blocks(engine):
    """ZeroMQ closes a connection whose CURVE handshake the server's ZAP handler denied for good
    (the socket then has no peer); a REQ socket's send then blocks forever.  The client must still
    answer within its timeout, every time.  (A client without keys is usually dropped the same
    way, sometimes only disconnected and retried, so the key the engine does not know is the
    case that shows the hang every time.)"""
    server_public = load_keys(engine["dir"] / "lab", "server").public
    other = load_keys(engine["dir"] / "elsewhere", "client", "coach")
    client = ControlClient(engine["control"], keys=CurveKeys(other.public, other.secret, server_public))
    for _ in range(2):                          # and again on the socket the timeout reopened
        wait_for(lambda: not client._sock.get(zmq.EVENTS) & zmq.POLLOUT)  # denied: no peer left
        outcome: list[BaseException] = []
        asker = threading.Thread(target=_ask, args=(client, outcome), daemon=True)
        asker.start()
        asker.join(60)                          # a hang detector, far beyond the 0.3 s timeout
        # (a blocked client is left open: closing a socket under a blocked send aborts libzmq)
        assert not asker.is_alive(), "ControlClient.request blocked in send"
        assert isinstance(outcome[0], ControlError) and "no control reply" in str(outcome[0])
    client.close()


def _ask(client: ControlClient, outcome: list[BaseException]) -> None:
    try:
        client.request({"cmd": "stats"}, timeout_s=0.3)
    except BaseException as exc:  # noqa: BLE001 - handed to the test thread
        outcome.append(exc)
