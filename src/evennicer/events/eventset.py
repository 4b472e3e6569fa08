"""The in-memory set of events, :class:`Events`.

Polarity convention in memory: ``p`` is int8 +1 (brighter) / -1 (darker). Readers map 0/1 files to
-1/+1. Timestamps are float64 seconds. Coordinates are uint16 (column ``x``, row ``y``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .images import count_image


@dataclass
class Events:
    """A set of events. x, y: (N,) uint16; t: (N,) float64 s; p: (N,) int8 +1 / -1.
    ``height`` / ``width`` give the sensor size when known."""

    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    p: np.ndarray
    height: int | None = None
    width: int | None = None

    def __post_init__(self) -> None:
        self.x = np.asarray(self.x, dtype=np.uint16)
        self.y = np.asarray(self.y, dtype=np.uint16)
        self.t = np.asarray(self.t, dtype=np.float64)
        self.p = np.asarray(self.p, dtype=np.int8)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def empty(cls, height: int | None = None, width: int | None = None) -> Events:
        return cls(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), height, width)

    @classmethod
    def concat(cls, parts: Sequence[Events], height: int | None = None,
               width: int | None = None) -> Events:
        if not parts:
            return cls.empty(height, width)
        h = height if height is not None else parts[0].height
        w = width if width is not None else parts[0].width
        return cls(np.concatenate([e.x for e in parts]), np.concatenate([e.y for e in parts]),
                   np.concatenate([e.t for e in parts]), np.concatenate([e.p for e in parts]), h, w)

    def take(self, idx: np.ndarray | slice) -> Events:
        return Events(self.x[idx], self.y[idx], self.t[idx], self.p[idx], self.height, self.width)

    def is_sorted(self) -> bool:
        return bool(np.all(np.diff(self.t) >= 0)) if len(self) > 1 else True

    def counts(self, height: int | None = None, width: int | None = None) -> np.ndarray:
        """All events as one (2, H, W) int32 image [neg, pos]."""
        h = height or self.height
        w = width or self.width
        if h is None or w is None:
            raise ValueError("Events.counts: sensor size unknown; pass height and width")
        return count_image(self.x, self.y, self.p, int(h), int(w))
