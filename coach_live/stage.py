"""The incremental-component protocol every streaming stage follows (river-style).

It sits below both the normaliser and the engine (the normaliser is a stage too), so neither
imports upward.

A stage takes items one at a time and returns zero or more outputs per item; ``finish`` flushes
what the end of the stream releases; ``reset`` returns it to its freshly-constructed state.
One conformance suite (``tests/test_stage_conformance.py``) checks the normaliser and every
concrete subclass found under ``coach_live.engine``: reset reproduces, memory bounded,
deterministic, and — for the stages that have one — streamed == ``batch``.

``batch`` is an *independent* reference for the whole stream at once, a second computation of
the same outputs written differently (numpy over all items, or the algorithm as its paper
states it), so that streamed == batch checks something.  Stages with one: ``Normalizer``,
``BSplineResampler``, ``ExtremumTracker``, ``OnlineEventDTW``, ``Aggregator``, ``Spring``,
``RestDetector``.  Stages without one, whose batch would only be the stream itself:
``OnlineAligner`` (fixed-lag online DTW: its column kernels are held to ``offline_path`` and
``direct_cost_matrix`` in its own tests), ``RepetitionTracker`` (the repetition state machine
over ``Spring`` and ``RestDetector``, which have references) and ``TemporalAnalyzer`` (the
tempo state machine over the extremum tracker and the event DTW, which have references); for
them ``batch`` raises ``NotImplementedError``.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np


class Stage(abc.ABC):
    """An incremental component: items in, zero or more outputs out."""

    @abc.abstractmethod
    def update(self, item: Any) -> list:
        """Consume one item; return the outputs it completes (possibly none)."""

    def finish(self) -> list:
        """Flush at end of stream: the outputs still pending (none by default)."""
        return []

    @abc.abstractmethod
    def reset(self) -> None:
        """Back to the freshly-constructed state (same parameters, no history)."""

    def batch(self, items: list) -> list:
        """The outputs of ``update`` over ``items`` then ``finish``, computed independently of
        them (see the module docstring); this instance is left untouched.  Only stages with
        such a reference implement it."""
        raise NotImplementedError(f"{type(self).__name__} has no independent batch reference")

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        """Constructor keyword sets the conformance suite instantiates (one at least)."""
        return [{}]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        """``n`` representative input items for a stage built with ``params``."""
        raise NotImplementedError(f"{cls.__name__} does not provide conformance inputs")
