"""Uniform sampling regions, in coordinates relative to a task's origin."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Segment:
    """Points uniformly distributed on the segment from ``start`` to ``end``.

    Examples:
        >>> import numpy as np
        >>> Segment((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)).sample(np.random.default_rng(0)).shape
        (3,)
    """

    start: tuple[float, float, float]
    end: tuple[float, float, float]

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        start, end = np.asarray(self.start), np.asarray(self.end)
        return start + rng.uniform() * (end - start)


@dataclass(frozen=True)
class Box:
    """Points uniformly distributed in the axis-aligned box ``[low, high]``.

    Examples:
        >>> import numpy as np
        >>> point = Box((0.0, 0.0, 0.0), (1.0, 1.0, 0.0)).sample(np.random.default_rng(0))
        >>> bool(0 <= point[0] <= 1 and point[2] == 0)
        True
    """

    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(np.asarray(self.low), np.asarray(self.high))


Region = Segment | Box
