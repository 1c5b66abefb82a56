"""Labelled marker trajectories as read from a capture file, before any marker set is applied."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class MarkerData:
    """Marker trajectories of one file: metres, Y up (right-handed), float64.

    ``points`` is (T, M, 3) and ``valid`` (T, M); invalid samples hold NaN.  ``meta`` records how
    the file was read: ``units`` and ``up`` found, ``filled`` (T, M) mask of gap-filled samples,
    ``gaps_filled`` / ``gaps_left`` sample counts, ``source`` path and ``format``.
    """

    labels: tuple[str, ...]
    times: np.ndarray
    points: np.ndarray
    valid: np.ndarray
    rate_hz: float
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.labels = tuple(str(s) for s in self.labels)
        self.times = np.asarray(self.times, dtype=np.float64)
        self.points = np.asarray(self.points, dtype=np.float64)
        self.valid = np.asarray(self.valid, dtype=bool)
        t, m = len(self.times), len(self.labels)
        if self.points.shape != (t, m, 3):
            raise ValueError(f"points has shape {self.points.shape}, expected {(t, m, 3)}")
        if self.valid.shape != (t, m):
            raise ValueError(f"valid has shape {self.valid.shape}, expected {(t, m)}")

    @property
    def n_frames(self) -> int:
        return len(self.times)

    def marker(self, label: str) -> np.ndarray:
        """(T, 3) trajectory of one marker, by exact label."""
        return self.points[:, self.labels.index(label)]
