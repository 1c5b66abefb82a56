"""Fuzzing the NatNet driver path: whole mutated sessions sent to a real driver over loopback UDP.

``protocol.decode`` alone is fuzzed by ``tests/test_natnet_fuzz.py``; this goes through what the
driver does with what decodes: SERVERINFO (bitstream), MODELDEF (labels, skeletons, marker-set
choice), frames (mapping, sequencing, clock) and their interplay.  A *session* is SERVERINFO,
MODELDEF and a few frames, taken from the real Motive capture and from the simulator in each
asset combination (markers, skeleton, both, a skeleton with unmatched marker labels) at two
bitstreams.  A fuzz input is one session, mutated (bytes of a datagram, datagrams dropped,
duplicated or swapped, another session spliced in as a mid-stream asset change, a SERVERINFO
with another version), serialised as ``_records.pack`` records (``u32 length, datagram``).
"""

from __future__ import annotations

import dataclasses
import random
import socket
import struct
import time
import traceback
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Iterator

import numpy as np

from coach_live.errors import DecodeError
from coach_live.paths import bundled_data_dir
from _records import pack, unpack  # noqa: F401 - a session is its datagrams as records

DATA = Path(__file__).resolve().parent / "data"
#: How long one input may take to be read back (its datagrams are on loopback already).
READ_DEADLINE_S = 5.0
_LEN = struct.Struct("<H")




def _capture_session() -> list[bytes]:
    """SERVERINFO, MODELDEF and the first 8 frames of the real Motive 2.1 capture."""
    from drivers.natnet import protocol as P
    from simulators.natnet.capture import read_pcapng

    packets = [d.payload for d in read_pcapng(DATA / "natnet-v3" / "raw" / "traffic.pcapng")]
    ids = [P.header(p)[0] for p in packets]
    frames = [p for p, i in zip(packets, ids) if i == P.FRAMEOFDATA][:8]
    return [packets[ids.index(P.SERVERINFO)], packets[ids.index(P.MODELDEF)], *frames]


def _simulator_session(rec, version, **assets) -> list[bytes]:
    from drivers.natnet import protocol as P
    from simulators.natnet.server import NatNetServer

    server = NatNetServer(rec, command_port=0, data_port=0, bitstream=version, **assets)
    try:
        now = time.monotonic_ns()
        return [P.encode_serverinfo(server.server_info()), P.encode_modeldef(server.modeldef, version),
                *(P.encode_frame(server.frame(k, 0, now), version) for k in range(6))]
    finally:
        server.close()


@lru_cache(maxsize=1)
def sessions() -> tuple[tuple[str, tuple[bytes, ...]], ...]:
    """The seed sessions, named."""
    from simulators.natnet.recording import load_recording

    rec = load_recording(bundled_data_dir() / "cmu_02_05.c3d")
    rec = dataclasses.replace(rec, times=rec.times[:6], points=rec.points[:6], valid=rec.valid[:6],
                              joints_pos=rec.joints_pos[:6], joints_valid=rec.joints_valid[:6])
    unmatched = dataclasses.replace(rec, set_name="Skeleton_1",
                                    labels=tuple(f"Skeleton_1_M{k}" for k in range(len(rec.labels))))
    out = [("capture", tuple(_capture_session()))]
    for version in ((3, 1), (4, 1)):
        tag = f"{version[0]}.{version[1]}"
        out += [(f"markers-{tag}", tuple(_simulator_session(rec, version))),
                (f"skeleton-{tag}", tuple(_simulator_session(rec, version, skeleton=True, markers=False))),
                (f"both-{tag}", tuple(_simulator_session(rec, version, skeleton=True))),
                (f"unmatched-{tag}", tuple(_simulator_session(unmatched, version, skeleton=True)))]
    return tuple(out)


def _mutate_bytes(d: bytes, rng: random.Random) -> bytes:
    b = bytearray(d)
    for _ in range(rng.randint(1, 4)):
        if not b:
            break
        i = rng.randrange(len(b))
        op = rng.random()
        if op < 0.4:
            b[i] ^= 1 << rng.randrange(8)
        elif op < 0.6:
            b[i] = rng.randrange(256)
        elif op < 0.7:
            del b[i:]
        elif op < 0.85 and i + 4 <= len(b):                   # an absurd count, id or size
            b[i:i + 4] = struct.pack("<i", rng.choice((-1, 0, 1, 2**31 - 1, 65535, 1 << 16, 1 << 20)))
        else:
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
    if len(b) >= 4 and rng.random() < 0.8:                    # keep the header length consistent
        b[2:4] = _LEN.pack(min(len(b) - 4, 0xFFFF))
    return bytes(b)


def mutate(session: list[bytes], others: list[list[bytes]], rng: random.Random) -> tuple[str, list[bytes]]:
    """One to three mutations of a session; the label says which."""
    s = list(session)
    done = []
    for _ in range(rng.randint(1, 3)):
        op = rng.choice(("bytes", "bytes", "bytes", "drop", "dup", "swap", "splice", "version"))
        i = rng.randrange(len(s)) if s else 0
        if op == "bytes" and s:
            s[i] = _mutate_bytes(s[i], rng)
        elif op == "drop" and s:
            del s[i]
        elif op == "dup" and s:
            s.insert(i, s[i])
        elif op == "swap" and len(s) > 1:
            j = rng.randrange(len(s))
            s[i], s[j] = s[j], s[i]
        elif op == "splice":                                   # assets change mid-stream
            s[i:i] = rng.choice(others)[1:]
        elif op == "version" and s:
            info = bytearray(s[0])
            if len(info) >= 4 + 264:
                info[4 + 260:4 + 262] = bytes(rng.choice(((2, 5), (2, 9), (3, 0), (4, 0), (4, 2), (9, 9), (1, 0))))
                s[0] = bytes(info)
        done.append(f"{op}@{i}")
    return ",".join(done), s


def inputs(count: int, seed: int) -> Iterator[tuple[str, bytes]]:
    """``count`` deterministic mutated sessions (every sixth one left as it is)."""
    rng = random.Random(seed)
    named = sessions()
    for k in range(count):
        name, session = named[k % len(named)]
        if k % 6 == 0:
            yield f"{name}:as-is", pack(list(session))
            continue
        how, mutated = mutate(list(session), [list(s) for _, s in named], rng)
        yield f"{name}:{how}", pack(mutated)


@dataclass
class Outcome:
    """What one session did to the driver: frames delivered, packets counted as malformed,
    errors noted (an unusable MODELDEF), and the last line of any exception that escaped."""

    frames: int = 0
    malformed: int = 0
    errors: int = 0
    uncaught: str = ""
    refused: str = ""


def _check(frame) -> None:
    """A delivered frame must be self-consistent (names, shapes, finite where valid)."""
    n = len(frame.joints)
    if frame.positions.shape != (n, 3) or frame.valid.shape != (n,) or len(set(frame.joints)) != n:
        raise AssertionError(f"inconsistent frame: {n} joints, positions {frame.positions.shape}, "
                             f"valid {frame.valid.shape}")
    if not np.isfinite(frame.positions[frame.valid]).all():
        raise AssertionError("a valid joint is not finite")


def run_session(data: bytes) -> Outcome:
    """Send the session's datagrams to a fresh NatNetDriver from a socket posing as Motive on
    127.0.0.1, and read until the driver has taken every one of them."""
    from drivers.natnet.driver import NatNetDriver

    datagrams = unpack(data)
    out = Outcome()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as motive:
        motive.bind(("127.0.0.1", 0))
        driver = NatNetDriver("127.0.0.1", command_port=motive.getsockname()[1])
        try:
            me = driver.client._sock.getsockname()
            for d in datagrams:
                motive.sendto(d, me)
            deadline = time.monotonic() + READ_DEADLINE_S
            while driver.client.stats.packets < len(datagrams) and time.monotonic() < deadline:
                for f in driver.read(0.05):
                    _check(f)
                    out.frames += 1
        except DecodeError as exc:
            out.refused = str(exc)
        except Exception:  # noqa: BLE001 - what the fuzzer hunts for
            out.uncaught = traceback.format_exc().strip().splitlines()[-1]
        finally:
            out.malformed, out.errors = driver.stats.malformed, driver.stats.errors
            driver.close()
    return out


def run(data: bytes) -> tuple[str, str]:
    """The fuzz harness's view of :func:`run_session`: ok, refused (DecodeError) or uncaught."""
    o = run_session(data)
    if o.uncaught:
        return "uncaught", o.uncaught
    if o.refused:
        return "refused", o.refused
    return "ok", ""
