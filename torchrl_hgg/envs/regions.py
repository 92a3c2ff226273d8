"""Where a task distribution puts things, in coordinates relative to its origin.

Uniform sampling regions of objects and goals, and the static wall of the
obstacle task. Plain data (numpy only): the task table describes its envs
without importing the simulator.
"""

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


@dataclass(frozen=True)
class Wall:
    """A static box wall standing on the table along a segment (appendix B.3).

    Args:
        start, end: the segment on the table, relative to the table origin;
            only axis-aligned segments along x or y are supported.
        thickness (float): wall thickness across the segment. Defaults to ``0.05``.
        height (float): wall height above the table surface. Defaults to ``0.08``.

    Examples:
        >>> wall = Wall((-0.3, 0.0, 0.0), (0.0, 0.0, 0.0))
        >>> wall.center().tolist(), wall.half_size().tolist()
        ([-0.15, 0.0, 0.0], [0.15, 0.025, 0.04])
    """

    start: tuple[float, float, float]
    end: tuple[float, float, float]
    thickness: float = 0.05
    height: float = 0.08

    def half_size(self) -> np.ndarray:
        delta = np.abs(np.asarray(self.end) - np.asarray(self.start))
        if np.count_nonzero(delta[:2]) != 1:
            raise ValueError(f"Wall segment must be axis-aligned in x or y, got {self}.")
        half = np.where(delta[:2] > 0, delta[:2] / 2, self.thickness / 2)
        return np.array([half[0], half[1], self.height / 2])

    def center(self) -> np.ndarray:
        return (np.asarray(self.start) + np.asarray(self.end)) / 2
