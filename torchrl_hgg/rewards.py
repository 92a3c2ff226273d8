"""Sparse goal rewards of any convention: their range, the return bounds and success.

HGG's backbone clips TD targets (and the proposer clips values) to the range
of discounted returns, and both HGG and the recipe judge success at the last
step. The paper's envs reward ``-1`` per step until the goal is reached and
``0`` then, so the returns lie in ``[-1 / (1 - gamma), 0]`` and success is
``reward == 0``. Other goal envs use other conventions (gymnasium-robotics'
mazes reward ``1`` on success and ``0`` otherwise): the bounds and the success
test come from the env's own reward range, never from a hard-coded ``0``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

RewardFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class RewardRange:
    """The lowest and highest reward of one step, and the return bounds they imply.

    A discounted return of rewards in ``[low, high]`` lies in
    ``[min(low, 0) / (1 - gamma), max(high, 0) / (1 - gamma)]``: the ``0``
    covers episodes that end (the rewards after a true terminal count as
    zero). For the paper's ``{-1, 0}`` reward that is ``[-1 / (1 - gamma), 0]``,
    computed with the same floating-point operations as before this class
    existed.

    Args:
        low (float, optional): the smallest reward. Defaults to ``-1.0``.
        high (float, optional): the largest reward. Defaults to ``0.0``.

    Examples:
        >>> RewardRange().return_bounds(0.98) == (-1.0 / (1.0 - 0.98), 0.0)
        True
        >>> RewardRange(0.0, 1.0).return_bounds(0.5)
        (0.0, 2.0)
        >>> RewardRange(1.0, 0.0)
        Traceback (most recent call last):
        ...
        ValueError: RewardRange needs finite low <= high, got low=1.0, high=0.0.
    """

    low: float = -1.0
    high: float = 0.0

    def __post_init__(self):
        low, high = float(self.low), float(self.high)
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise ValueError(
                f"RewardRange needs finite low <= high, got low={self.low!r}, high={self.high!r}."
            )
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    def return_bounds(self, gamma: float) -> tuple[float, float]:
        """``(lowest, highest)`` discounted return under discount ``gamma`` in ``[0, 1)``."""
        if not 0 <= gamma < 1:
            raise ValueError(f"gamma must lie in [0, 1), got {gamma!r}.")
        return min(self.low, 0.0) / (1.0 - gamma), max(self.high, 0.0) / (1.0 - gamma)

    @classmethod
    def parse(cls, value, name: str = "reward_range") -> RewardRange:
        """A :class:`RewardRange` from itself or a ``(low, high)`` pair."""
        if isinstance(value, RewardRange):
            return value
        try:
            low, high = value
        except (TypeError, ValueError):
            raise ValueError(
                f"{name} must be a RewardRange or a (low, high) pair, got {value!r}."
            ) from None
        return cls(low, high)


def sparse_reward_values(reward_fn: RewardFn, goal: torch.Tensor) -> tuple[float, float]:
    """``(success_reward, failure_reward)`` of a sparse goal reward, read off ``reward_fn``.

    The success reward is the reward of reaching the goal exactly
    (``reward_fn(g, g)``), the failure reward that of an achieved goal away
    from it: every coordinate ``10^3`` away, or, where that still counts as
    reached (a rotation distance of unnormalised quaternions, say), ``-g``.
    Raises a ``ValueError`` if the reward is not sparse there (the same value
    for both, or several values across the goals given).

    Args:
        goal (torch.Tensor): one or more goals of the env, ``[..., goal_dim]``.

    Examples:
        >>> from torchrl_hgg.testing import point_reward_fn
        >>> sparse_reward_values(point_reward_fn(), torch.zeros(2))
        (0.0, -1.0)
        >>> maze = lambda ag, g: ((ag - g).norm(dim=-1) <= 0.45).float()
        >>> sparse_reward_values(maze, torch.zeros(3, 2))
        (1.0, 0.0)
    """
    goal = torch.as_tensor(goal).reshape(-1, goal.shape[-1])

    def value(achieved: torch.Tensor) -> float:
        reward = torch.as_tensor(reward_fn(achieved, goal)).reshape(-1).double()
        if reward.numel() != goal.shape[0] or not bool((reward == reward[0]).all()):
            raise ValueError(
                f"reward_fn is not a sparse goal reward: for {goal.shape[0]} goal(s) it gave "
                f"{reward.tolist()} (one value per goal, the same for every goal, is expected)."
            )
        return float(reward[0]) + 0.0

    success = value(goal)
    # Each probe pair lies on one side of the threshold: a sparse reward is flat there,
    # a dense one (a negative distance) is not.
    for away, farther in ((goal + 1e3, goal + 2e3), (-goal, -2 * goal)):
        failure = value(away)
        if failure == success:
            continue
        if value(farther) != failure:
            raise ValueError(
                f"reward_fn is not a sparse goal reward: it gives {failure} and "
                f"{value(farther)} at two achieved goals that both miss the goal (a dense "
                "reward?). HER and HGG need the sparse one (gymnasium's reward_type='sparse')."
            )
        return success, failure
    raise ValueError(
        f"reward_fn gives {success} at the goal, 10^3 away from it and at its negation: a "
        "sparse goal reward must differ between success and failure."
    )


def reward_range_of(reward_fn: RewardFn, goal: torch.Tensor) -> RewardRange:
    """The :class:`RewardRange` of a sparse goal reward, from its success and failure values.

    Examples:
        >>> maze = lambda ag, g: ((ag - g).norm(dim=-1) <= 0.45).float()
        >>> reward_range_of(maze, torch.zeros(2))
        RewardRange(low=0.0, high=1.0)
    """
    success, failure = sparse_reward_values(reward_fn, goal)
    return RewardRange(min(success, failure), max(success, failure))


class SuccessFromReward:
    """Success as "the sparse reward is its success value", for envs without a success test.

    The success value is read off ``reward_fn`` at the first call (see
    :func:`sparse_reward_values`), so the same object serves the ``{-1, 0}``
    and the ``{0, 1}`` conventions. Prefer the env's own success test where it
    has one (e.g. :func:`~torchrl_hgg.envs.make.make_success_fn`).

    Args:
        reward_fn (callable): ``reward_fn(achieved_goal, desired_goal) -> reward``.

    Examples:
        >>> maze = lambda ag, g: ((ag - g).norm(dim=-1) <= 0.45).float()
        >>> success = SuccessFromReward(maze)
        >>> success(torch.tensor([[0.0, 0.0], [1.0, 0.0]]), torch.zeros(2, 2))
        tensor([ True, False])
    """

    def __init__(self, reward_fn: RewardFn):
        if not callable(reward_fn):
            raise ValueError(f"reward_fn must be callable, got {reward_fn!r}.")
        self.reward_fn = reward_fn
        self.success_reward: float | None = None

    def __call__(self, achieved_goal: torch.Tensor, desired_goal: torch.Tensor) -> torch.Tensor:
        reward = self.reward_fn(achieved_goal, desired_goal)
        if self.success_reward is None:
            self.success_reward = sparse_reward_values(
                self.reward_fn, desired_goal.reshape(-1, desired_goal.shape[-1])[:1]
            )[0]
        return reward == self.success_reward

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.reward_fn!r})"
