"""The incremental-component protocol every streaming stage follows (river-style).

It sits below both the normaliser and the engine (the normaliser is a stage too), so neither
imports upward.

A stage takes items one at a time and returns zero or more outputs per item; ``finish`` flushes
what the end of the stream releases; ``reset`` returns it to its freshly-constructed state;
``batch`` is the reference for the whole stream at once.  One conformance suite
(``tests/test_stage_conformance.py``) checks the normaliser and every concrete subclass found
under ``coach_live.engine``: streamed == batch, reset reproduces, memory bounded, deterministic.
"""

from __future__ import annotations

import abc
import copy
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
        """The whole stream at once: outputs of ``update`` over ``items`` then ``finish``.

        The default streams through a fresh copy (this instance is left untouched); stages with
        an independent offline implementation override it so the conformance suite compares two
        different computations.
        """
        fresh = copy.deepcopy(self)
        fresh.reset()
        out: list = []
        for item in items:
            out.extend(fresh.update(item))
        out.extend(fresh.finish())
        return out

    @classmethod
    def _unit_test_params(cls) -> list[dict]:
        """Constructor keyword sets the conformance suite instantiates (one at least)."""
        return [{}]

    @classmethod
    def _conformance_inputs(cls, params: dict, n: int, rng: np.random.Generator) -> list:
        """``n`` representative input items for a stage built with ``params``."""
        raise NotImplementedError(f"{cls.__name__} does not provide conformance inputs")
