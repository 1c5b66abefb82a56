"""CurveZMQ for coach_live sockets, and the rule that keeps unencrypted sockets on loopback.

Policy: a socket may bind or connect to a non-loopback address only with CurveZMQ keys; without
them the process refuses to start (:class:`SecurityError`).  The binding side is the CURVE server (it holds
the server secret key); connecting sides are clients that know the server's public key and hold
their own key pair.  When the server is given an ``authorized_clients`` folder, a ZAP handler
admits only the client public keys found there; otherwise any client that knows the server key is
admitted.  Key files are the ZeroMQ certificate format written by :func:`generate_keys`.
"""

from __future__ import annotations

import ipaddress
import os
import stat
import threading
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

from ..errors import CoachLiveError


class SecurityError(CoachLiveError):
    """A socket would be exposed without encryption, or its key files are missing or bad."""


@dataclass(frozen=True)
class CurveKeys:
    """One side's keys: its own pair, the server's public key, and (server only) who may connect."""

    public: bytes
    secret: bytes
    server_public: bytes
    authorized_clients: Path | None = None


def generate_keys(directory: str | Path, clients: tuple[str, ...] = ("client",)) -> dict[str, Path]:
    """Write a server key pair, one pair per client name, and ``authorized_clients/`` (their public keys).

    Returns name → public key path.  Existing files are left alone (regenerating keys would lock
    out every machine that has the old ones): delete them first to rotate.  A folder this call
    creates is private (0700) before any key is written, and every ``.key_secret`` file is 0600,
    so other users of the machine can never read a secret key (:func:`load_keys` refuses one
    they could).
    """
    d = Path(directory)
    created = not d.exists()
    d.mkdir(parents=True, exist_ok=True, mode=0o700)
    if created:                  # a folder the user already had (say ~) keeps its own mode
        d.chmod(0o700)
    auth = d / "authorized_clients"
    auth.mkdir(exist_ok=True)
    out = {}
    for name in ("server", *clients):
        public = d / f"{name}.key"
        if not public.exists():
            zmq.auth.create_certificates(str(d), name)
        secret = d / f"{name}.key_secret"
        if secret.exists():                      # a client's secret may live only on the client
            secret.chmod(0o600)
        out[name] = public
        if name != "server":
            (auth / f"{name}.key").write_bytes(public.read_bytes())
    return out


def _load(path: Path, want_secret: bool) -> tuple[bytes, bytes | None]:
    if not path.exists():
        raise SecurityError(f"key file '{path}' does not exist; create keys with "
                            "'coach-live keys generate DIR' and name that folder in the session config")
    if want_secret and os.name == "posix" and path.stat().st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SecurityError(f"secret key file '{path}' is readable by other users (mode "
                            f"{stat.S_IMODE(path.stat().st_mode):o}); run 'chmod 600 {path}' and "
                            "consider the key leaked: regenerate it if others could log in here")
    try:
        public, secret = zmq.auth.load_certificate(str(path))
    except (ValueError, OSError) as exc:
        raise SecurityError(f"key file '{path}' is not a ZeroMQ certificate ({exc}); "
                            "regenerate it with 'coach-live keys generate DIR'") from None
    if want_secret and secret is None:
        raise SecurityError(f"key file '{path}' holds no secret key; use the '.key_secret' file")
    return public, secret


def load_keys(directory: str | Path, role: str, client: str = "client") -> CurveKeys:
    """Keys from a folder made by :func:`generate_keys`, for ``role`` ``"server"`` or ``"client"``."""
    d = Path(directory)
    if role == "server":
        public, secret = _load(d / "server.key_secret", True)
        auth = d / "authorized_clients"
        return CurveKeys(public, secret, public, auth if auth.is_dir() else None)
    if role == "client":
        server_public, _ = _load(d / "server.key", False)
        public, secret = _load(d / f"{client}.key_secret", True)
        return CurveKeys(public, secret, server_public)
    raise ValueError(f"unknown key role {role!r}; use 'server' or 'client'")


def is_loopback(endpoint: str) -> bool:
    """True for ipc://, inproc:// and tcp:// endpoints on 127.0.0.0/8, ::1 or localhost."""
    scheme, _, rest = endpoint.partition("://")
    if scheme in ("ipc", "inproc"):
        return True
    return is_loopback_host(urlsplit(f"//{rest}").hostname or "")


def is_loopback_host(host: str) -> bool:
    """True for a host that is provably this machine: ``localhost``, an address in 127.0.0.0/8 or
    ``::1`` (brackets allowed).  Names are not resolved (no DNS traffic, no surprises from a
    hosts file); '*', '0.0.0.0', an interface or any other name is not loopback."""
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bind(endpoint: str, keys: CurveKeys | None) -> None:
    """Refuse to bind a non-loopback endpoint without CurveZMQ keys."""
    if keys is None and not is_loopback(endpoint):
        raise SecurityError(
            f"refusing to bind {endpoint} without encryption: only 127.0.0.1 (or ipc://) may be "
            "bound without CurveZMQ keys; run 'coach-live keys generate DIR' and set "
            "[security] keys_dir in the session config (--config), or bind 127.0.0.1")


def check_connect(endpoint: str, keys: CurveKeys | None) -> None:
    """Refuse to connect to a non-loopback endpoint without CurveZMQ keys (the same rule as binding:
    frames and control commands never cross a network unencrypted)."""
    if keys is None and not is_loopback(endpoint):
        raise SecurityError(
            f"refusing to connect to {endpoint} without encryption: only 127.0.0.1 (or ipc://) may be "
            "used without CurveZMQ keys; run 'coach-live keys generate DIR' and set "
            "[security] keys_dir in the session config (--config), or connect to 127.0.0.1")


_auth_lock = threading.Lock()
_authenticators: dict[int, ThreadAuthenticator] = {}


def _start_authenticator(ctx: zmq.Context, clients: Path) -> None:
    """One ZAP handler per context, admitting the public keys in ``clients``."""
    with _auth_lock:
        if id(ctx) in _authenticators:
            _authenticators[id(ctx)].configure_curve(domain="*", location=str(clients))
            return
        auth = ThreadAuthenticator(ctx)
        auth.start()
        auth.configure_curve(domain="*", location=str(clients))
        _authenticators[id(ctx)] = auth


def apply(sock: zmq.Socket, keys: CurveKeys | None, server: bool) -> None:
    """Configure CURVE on ``sock`` before it binds/connects (``server`` = the binding side)."""
    if keys is None:
        return
    if server:
        if keys.authorized_clients is not None:
            _start_authenticator(sock.context, keys.authorized_clients)
        sock.curve_secretkey = keys.secret
        sock.curve_publickey = keys.public
        sock.curve_server = True
    else:
        sock.curve_secretkey = keys.secret
        sock.curve_publickey = keys.public
        sock.curve_serverkey = keys.server_public
