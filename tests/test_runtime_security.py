"""CurveZMQ: only authorised subscribers receive; non-loopback binds need keys."""

from __future__ import annotations

import os
import stat
import time

import numpy as np
import pytest

from coach_live.model import JOINTS, Frame
from coach_live.runtime.bus import Publisher, Subscriber
from coach_live.runtime.security import SecurityError, generate_keys, is_loopback, is_loopback_host, load_keys
from _runtime_util import finish, free_tcp, start


def _frame(seq: int) -> Frame:
    return Frame("p1", seq, 0.0, 0, JOINTS, np.zeros((21, 3)), np.ones(21, bool))


def test_only_an_authenticated_subscriber_receives(tmp_path):
    generate_keys(tmp_path / "lab", ("viewer",))
    generate_keys(tmp_path / "stranger", ("viewer",))  # a valid key pair the server does not know
    server = load_keys(tmp_path / "lab", "server")
    stranger = load_keys(tmp_path / "stranger", "client", "viewer")
    stranger = type(stranger)(stranger.public, stranger.secret, server.public)  # knows the server key
    pub = Publisher(free_tcp(), bind=True, keys=server)
    good = Subscriber(pub.endpoint, ("frame/",), keys=load_keys(tmp_path / "lab", "client", "viewer"))
    plain = Subscriber(pub.endpoint, ("frame/",))
    wrong = Subscriber(pub.endpoint, ("frame/",), keys=stranger)
    try:
        deadline = time.monotonic() + 10
        seq = 0
        while good.recv(0.05) is None:  # publish until the authorised subscriber is joined
            assert time.monotonic() < deadline
            pub.send_frame(_frame(seq))
            seq += 1
        for k in range(20):
            pub.send_frame(_frame(seq + k))
        assert good.recv(2.0) is not None
        assert plain.recv(0.5) is None and wrong.recv(0.5) is None
    finally:
        for s in (pub, good, plain, wrong):
            s.close()


@pytest.mark.parametrize("endpoint", ["tcp://0.0.0.0:55999", "tcp://*:55999", "tcp://10.1.2.3:55999"])
def test_binding_beyond_loopback_without_keys_is_refused(endpoint):
    with pytest.raises(SecurityError, match="keys generate"):
        Publisher(endpoint, bind=True)


def test_a_failed_bind_says_what_to_do_in_one_line(tmp_path):
    folder = tmp_path / "team"
    with pytest.raises(SecurityError) as info:
        Publisher(f"ipc://{folder}/frontend", bind=True)
    assert str(info.value) == (f"cannot bind ipc://{folder}/frontend: the folder {folder} does not exist; "
                               f"create it (mkdir -p -m 700 {folder}) or choose another endpoint")
    folder.mkdir(mode=0o700)
    first = Publisher(f"ipc://{folder}/frontend", bind=True)     # the folder made, the same endpoint binds
    taken = Publisher(free_tcp(), bind=True)
    try:
        with pytest.raises(SecurityError, match=r"^cannot bind tcp://127\.0\.0\.1:\d+: Address already in use; "
                                                r"is another coach-live process using it\?"):
            Publisher(taken.endpoint, bind=True)
    finally:
        first.close()
        taken.close()


def test_loopback_detection():
    assert all(map(is_loopback, ["tcp://127.0.0.1:1", "tcp://127.3.4.5:1", "tcp://localhost:1",
                                 "tcp://[::1]:1", "ipc:///tmp/x", "inproc://y"]))
    assert not any(map(is_loopback, ["tcp://0.0.0.0:1", "tcp://*:1", "tcp://eth0:1", "tcp://192.168.1.2:1"]))


def test_loopback_hosts_are_literal_and_never_resolved():
    """Every listener (ZeroMQ, the HID link, the NatNet simulator) uses this one rule: a name is
    not looked up (no DNS traffic; a hosts file cannot turn a LAN name into 'loopback')."""
    assert all(map(is_loopback_host, ["127.0.0.1", "127.255.0.9", "::1", "[::1]", "localhost"]))
    assert not any(map(is_loopback_host, ["", "0.0.0.0", "::", "*", "192.0.2.7", "localhost.example",
                                          "ip6-localhost", "127.0.0.1.nip.io"]))


def test_cli_refuses_with_one_line_and_keys_cli_writes_files(tmp_path):
    proc = start("broker", "--frontend", "tcp://0.0.0.0:55998", "--backend", free_tcp())
    out, err = finish(proc)
    assert proc.returncode == 2 and len(err.strip().splitlines()) == 1
    assert "refusing to bind tcp://0.0.0.0:55998" in err and "Traceback" not in err
    proc = start("keys", "generate", str(tmp_path / "k"))
    out, err = finish(proc)
    assert proc.returncode == 0, err
    for name in ("server.key", "server.key_secret", "client.key", "client.key_secret",
                 "authorized_clients/client.key"):
        assert (tmp_path / "k" / name).exists()
    assert load_keys(tmp_path / "k", "client").server_public == load_keys(tmp_path / "k", "server").public


def test_missing_key_files_are_a_clear_error(tmp_path):
    with pytest.raises(SecurityError, match="does not exist.*keys generate"):
        load_keys(tmp_path, "server")


def test_secret_keys_are_private_and_a_readable_one_is_refused(tmp_path):
    previous = os.umask(0o022)                  # the usual umask: files 0644 unless made private
    try:
        proc = start("keys", "generate", str(tmp_path / "k"), "--client", "coach")
        _out, err = finish(proc)
    finally:
        os.umask(previous)
    assert proc.returncode == 0, err
    keys = tmp_path / "k"
    assert stat.S_IMODE(keys.stat().st_mode) == 0o700
    for name in ("server.key_secret", "coach.key_secret"):
        assert stat.S_IMODE((keys / name).stat().st_mode) == 0o600, name
    load_keys(keys, "client", "coach")          # private: loads
    (keys / "coach.key_secret").chmod(0o640)
    with pytest.raises(SecurityError, match=r"coach.key_secret' is readable by other users \(mode 640\); "
                                            r"run 'chmod 600") as err:
        load_keys(keys, "client", "coach")
    assert "\n" not in str(err.value)
