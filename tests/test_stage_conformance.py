"""One conformance suite for every incremental stage: the normaliser and all under ``coach_live.engine``.

For each concrete :class:`Stage` subclass found by walking the package and each of its
``_unit_test_params()``: ``reset()`` then re-streaming reproduces the outputs exactly, outputs
are deterministic across instances, and state stays bounded (pickled size after 4n items ≤
after n items + a small constant).  Streamed outputs equal ``batch()`` (1e-12) for the stages
with an independent batch reference; the others are exactly the ones :mod:`coach_live.stage`
names as having none.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pickle
import pkgutil
import re
from collections.abc import Sequence

import numpy as np
import pytest

import coach_live.engine as engine
import coach_live.stage as stage_module
from coach_live.stage import Stage
from coach_live.normalize import Normalizer

N_ITEMS = 120
STATE_SLACK_BYTES = 2048


def _stage_classes() -> list[type]:
    found = {Normalizer}
    for info in pkgutil.walk_packages(engine.__path__, engine.__name__ + "."):
        module = importlib.import_module(info.name)
        for _, obj in inspect.getmembers(module, inspect.isclass):
            if issubclass(obj, Stage) and obj is not Stage and not inspect.isabstract(obj):
                found.add(obj)
    return sorted(found, key=lambda c: (c.__module__, c.__name__))


#: Stages whose batch would only stream a copy of themselves (see coach_live.stage).
NO_BATCH_REFERENCE = {"OnlineAligner", "RepetitionTracker", "TemporalAnalyzer"}


def _has_batch(cls: type) -> bool:
    return cls.batch is not Stage.batch


CASES = [pytest.param(cls, i, id=f"{cls.__name__}-{i}")
         for cls in _stage_classes() for i in range(len(cls._unit_test_params()))]
BATCH_CASES = [c for c in CASES if _has_batch(c.values[0])]


def assert_same(a, b, tol: float, where: str = "output") -> None:
    """Structural equality: arrays/floats to ``tol`` (NaN == NaN), everything else exactly."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), tol, f"{where}.{f.name}")
    elif isinstance(a, Sequence) and not isinstance(a, str):      # lists, tuples, ArrowSets
        assert isinstance(b, Sequence) and len(a) == len(b), f"{where}: length {len(a)} vs {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, tol, f"{where}[{i}]")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_same(a[k], b[k], tol, f"{where}[{k!r}]")
    elif isinstance(a, (np.ndarray, float, np.floating)) or isinstance(b, (np.ndarray, float, np.floating)):
        x, y = np.asarray(a), np.asarray(b)
        assert x.shape == y.shape, f"{where}: shape {x.shape} vs {y.shape}"
        if x.dtype.kind in "fc" or y.dtype.kind in "fc":
            xf, yf = x.astype(np.float64), y.astype(np.float64)
            assert np.array_equal(np.isnan(xf), np.isnan(yf)), f"{where}: NaN pattern differs"
            fin = ~np.isnan(xf)
            diff = np.abs(xf[fin] - yf[fin]).max() if fin.any() else 0.0
            assert diff <= tol, f"{where}: differs by {diff}"
        else:
            assert np.array_equal(x, y), f"{where}: {x} vs {y}"
    else:
        assert a == b, f"{where}: {a!r} vs {b!r}"


def _stream(stage: Stage, items: list) -> list:
    out = []
    for item in items:
        out.extend(stage.update(item))
    out.extend(stage.finish())
    return out


@pytest.mark.parametrize("cls,case", BATCH_CASES)
def test_stream_equals_batch(cls, case):
    params = cls._unit_test_params()[case]
    items = cls._conformance_inputs(params, N_ITEMS, np.random.default_rng(case))
    stage = cls(**params)
    streamed = _stream(stage, items)
    assert streamed, f"{cls.__name__} produced no outputs on its conformance inputs"
    assert_same(streamed, cls(**params).batch(items), 1e-12)


@pytest.mark.parametrize("cls,case", CASES)
def test_reset_reproduces_and_deterministic(cls, case):
    params = cls._unit_test_params()[case]
    items = cls._conformance_inputs(params, N_ITEMS, np.random.default_rng(10 + case))
    stage = cls(**params)
    first = _stream(stage, items)
    stage.reset()
    assert_same(_stream(stage, items), first, 0.0, "after reset")
    assert_same(_stream(cls(**params), items), first, 0.0, "second instance")


@pytest.mark.parametrize("cls,case", CASES)
def test_state_bounded(cls, case):
    params = cls._unit_test_params()[case]
    items = cls._conformance_inputs(params, 4 * N_ITEMS, np.random.default_rng(20 + case))
    stage = cls(**params)
    for item in items[:N_ITEMS]:
        stage.update(item)
    after_n = len(pickle.dumps(stage))
    for item in items[N_ITEMS:]:
        stage.update(item)
    after_4n = len(pickle.dumps(stage))
    assert after_4n <= after_n + STATE_SLACK_BYTES, f"state grew from {after_n} to {after_4n} bytes"


def test_every_engine_stage_is_collected():
    names = {c.__name__ for c in _stage_classes()}
    assert {"BSplineResampler", "ExtremumTracker", "OnlineEventDTW", "TemporalAnalyzer", "Normalizer"} <= names


def test_stages_without_a_batch_reference_are_the_documented_ones():
    """No stage claims a reference it lacks: those without are the ones the stage module's
    docstring names, their ``batch`` refuses, and every stage with one is named there too."""
    classes = _stage_classes()
    assert {c.__name__ for c in classes if not _has_batch(c)} == NO_BATCH_REFERENCE
    doc = " ".join(stage_module.__doc__.split())
    with_ref, without = doc.split("Stages with one:")[1].split("Stages without one")
    assert {c.__name__ for c in classes if _has_batch(c)} == set(re.findall(r"``(\w+)``", with_ref))
    for cls in classes:
        if not _has_batch(cls):
            assert f"``{cls.__name__}``" in without
            params = cls._unit_test_params()[0]
            with pytest.raises(NotImplementedError, match=cls.__name__):
                cls(**params).batch(cls._conformance_inputs(params, 3, np.random.default_rng(0)))


def test_comparison_helper_can_fail():
    with pytest.raises(AssertionError):
        assert_same([(1, np.array([0.0, 1.0]))], [(1, np.array([0.0, 1.0 + 1e-9]))], 1e-12)
