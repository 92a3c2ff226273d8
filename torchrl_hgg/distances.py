"""Goal-space distances shared by the trajectory pool, the goal proposer and the matching.

A distance is any callable ``distance(a, b) -> Tensor`` that broadcasts over the
leading dimensions of its two ``[..., goal_dim]`` arguments and reduces the last
one, so ``distance(a[:, None], b[None])`` is a pairwise matrix. Metrics that know
about obstacles only have to honour the same contract.
"""

from __future__ import annotations

import torch


def euclidean_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The l2 distance between goals, broadcast over leading dimensions.

    The metric of the goal space in HGG (Ren et al., 2019, Sec. 3): both the
    distance term of the matching cost and the Wasserstein distance of Theorem 1
    use it by default.

    Args:
        a (torch.Tensor): goals of shape ``[..., goal_dim]``.
        b (torch.Tensor): goals broadcastable against ``a``.

    Returns:
        the distances, of the broadcast leading shape (last dimension reduced).

    Examples:
        >>> a = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
        >>> b = torch.tensor([[3.0, 4.0]])
        >>> euclidean_distance(a, b)
        tensor([5.0000, 3.6056])
        >>> euclidean_distance(a[:, None], a[None]).shape
        torch.Size([2, 2])
    """
    return torch.linalg.vector_norm(a - b, dim=-1)


def estimate_goal_diameter(goals: torch.Tensor, *, distance=euclidean_distance) -> float:
    """Largest pairwise distance within a set of goal samples.

    HGG scales the value term of its cost by ``L* = L / ((1 - gamma) * d_max)``,
    with ``d_max`` the diameter of the goal space; this estimates it from samples
    of the target distribution. Passing the initial achieved goals together with
    the desired goals (concatenated) also covers the start-to-goal distances that
    the authors' code uses for the same constant.

    Args:
        goals (torch.Tensor): samples of shape ``[n, goal_dim]`` with ``n >= 2``.
        distance (callable, optional): the goal distance (broadcasting, see the
            module docstring). Defaults to :func:`euclidean_distance`.

    Returns:
        the largest distance between two of the samples, as a Python float.

    Examples:
        >>> goals = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
        >>> round(estimate_goal_diameter(goals), 4)
        2.2361
    """
    goals = torch.as_tensor(goals)
    if goals.ndim != 2 or goals.shape[0] < 2:
        raise ValueError(
            f"goals must have shape [n, goal_dim] with n >= 2, got {tuple(goals.shape)}."
        )
    # Row blocks bound the memory of the pairwise matrix for large sample sets.
    block = 1024
    diameter = max(
        float(distance(goals[start : start + block, None], goals[None]).max())
        for start in range(0, goals.shape[0], block)
    )
    if not diameter > 0:
        raise ValueError(f"the goal samples span no distance (diameter {diameter}).")
    return diameter
