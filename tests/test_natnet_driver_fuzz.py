"""Fuzz the NatNet driver path (decode, MODELDEF, mapping, sequencing) with mutated sessions sent
over loopback UDP: nothing escapes the driver (a deterministic subset of ``benchmarks/fuzz.py
--target natnet_driver``)."""

from __future__ import annotations

import _natnet_sessions as sessions
from _fuzz_util import TARGETS

N_INPUTS = 300


def test_mutated_sessions_never_raise_out_of_the_driver():
    uncaught, refused, delivered, malformed, unusable = [], [], 0, 0, 0
    for label, data in sessions.inputs(N_INPUTS, seed=12):
        o = sessions.run_session(data)
        if o.uncaught:
            uncaught.append(f"{label}: {o.uncaught}")
        if o.refused:
            refused.append(f"{label}: {o.refused}")
        delivered += o.frames > 0
        malformed += o.malformed > 0
        unusable += o.errors > 0
    assert uncaught == [] and refused == []
    # the inputs reach every outcome: frames out, packets counted as malformed, MODELDEFs refused
    assert delivered > N_INPUTS // 3 and malformed > N_INPUTS // 10 and unusable > N_INPUTS // 20


def test_every_seed_session_as_is_delivers_frames():
    """Unmutated, each asset combination (and the real capture's rigid-body-only set-up, whose
    labels match no marker set) gives frames or one noted error, never an exception."""
    for name, session in sessions.sessions():
        o = sessions.run_session(sessions.pack(list(session)))
        assert not o.uncaught and not o.refused, f"{name}: {o.uncaught or o.refused}"
        if name == "capture":
            assert o.frames == 0 and o.errors == 1, name
        else:
            assert o.frames == len(session) - 2 and o.errors == 0, name


def test_the_target_is_registered_for_the_fuzz_benchmark():
    target = TARGETS["natnet_driver"]
    label, data = next(iter(target.inputs(1, 0)))
    assert label.endswith(":as-is") and sessions.unpack(data)
    assert target.run(data) == ("ok", "")
