"""Trajectory energy for energy-based prioritisation (EBP) of hindsight replay.

Zhao & Tresp, "Energy-Based Hindsight Experience Prioritization", CoRL 2018:
episodes in which the object gains potential or kinetic energy are replayed
more often. :class:`~torchrl_hgg.replay.HERSampler` draws trajectories with
probability proportional to :class:`TrajectoryEnergy`.
"""

from __future__ import annotations

import torch

from torchrl_hgg._validation import check_positive
from torchrl_hgg.envs.tasks import GoalKind

ENERGY_GOAL_KINDS = (GoalKind.POSITION, GoalKind.QUATERNION)


def _quaternion_to_euler(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = q.unbind(-1)
    roll = torch.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = torch.asin((2 * (w * y - z * x)).clamp(-1.0, 1.0))
    yaw = torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return torch.stack([roll, pitch, yaw], -1)


class TrajectoryEnergy:
    """Energy of trajectories of achieved goals, for energy-based prioritisation.

    Reference: Zhao & Tresp, "Energy-Based Hindsight Experience Prioritization",
    CoRL 2018, with the constants and indexing of the HGG authors' code. With
    achieved goals ``ag_0 .. ag_T`` of a ``T``-step trajectory,
    ``v_t = (ag_{t+1} - ag_t) / dt`` and ``z_t`` the height coordinate of ``ag_t``,
    the energy after step ``t = 0 .. T-1`` is

    ``E_t = gravity * mass * (z_{t+1} - z_0) + 0.5 * mass * ||v_t||^2 (+ 0.5 * ||omega_t||^2)``

    and the trajectory energy is
    ``clip(E_0, 0, c) + sum_{t=1}^{T-1} clip(E_t - E_{t-1}, 0, c)`` with
    ``c = clip_energy``: only energy gains count (a falling object, which trades
    height for speed, gains nothing), each capped so that a simulator glitch
    cannot dominate.
    Episodes padded to ``T`` (ended early) pass ``mask``, their valid steps:
    the gains of padded steps are 0, so a trajectory's energy is that of its
    own steps.
    For orientation goals ``omega_t`` is the finite-difference rate of the Euler
    angles of the quaternion ``(w, x, y, z)``; each angle difference is wrapped to
    ``[-pi, pi)`` so that crossing the ``+-pi`` seam does not read as a full spin.

    Args:
        height_index (int, optional): index, within the position part of the goal,
            of the height coordinate; ``None`` drops the potential term.
            Defaults to ``2``.
        goal_kind (GoalKind or str, optional): ``"position"`` (potential and
            linear kinetic energy) or ``"quaternion"`` (an orientation
            ``(w, x, y, z)``: rotational energy only). Defaults to ``"position"``.
        clip_energy (float, optional): cap of each step's energy gain; the authors
            use ``0.5`` on Fetch and ``2.5`` on Hand tasks. Defaults to ``0.5``.
        dt (float, optional): time between two steps. Defaults to ``0.04``.
        gravity (float, optional): gravitational acceleration. Defaults to ``9.81``.
        mass (float, optional): mass of the object. Defaults to ``1.0``.

    Examples:
        >>> import torch
        >>> energy = TrajectoryEnergy()
        >>> ag = torch.zeros(1, 4, 3)  # one 3-step trajectory: ag_0 .. ag_3
        >>> ag[0, 2:, 2] = 0.1  # the object is lifted by 10 cm at step 2
        >>> energy(ag[:, :-1], ag[:, 1:])  # E = [0, 4.106, 0.981]: gain 4.106 capped
        tensor([0.5000])
        >>> still = torch.tensor([[[1.0, 0.0, 0.0]] * 3 + [[0.0, 0.0, 0.0]] * 2])  # 2 steps, padded
        >>> valid = torch.tensor([[True, True, False, False]])
        >>> energy(still[:, :-1], still[:, 1:]), energy(still[:, :-1], still[:, 1:], mask=valid)
        (tensor([0.5000]), tensor([0.]))
    """

    def __init__(
        self,
        *,
        height_index: int | None = 2,
        goal_kind: GoalKind | str = GoalKind.POSITION,
        clip_energy: float = 0.5,
        dt: float = 0.04,
        gravity: float = 9.81,
        mass: float = 1.0,
    ):
        self.goal_kind = GoalKind.parse(goal_kind, "goal_kind")
        if self.goal_kind not in ENERGY_GOAL_KINDS:
            raise ValueError(
                f"energy is defined for position or quaternion goals, got goal_kind="
                f"{self.goal_kind.value!r}."
            )
        if height_index is not None and (
            isinstance(height_index, bool) or not isinstance(height_index, int) or height_index < 0
        ):
            raise ValueError(
                f"height_index must be None or a non-negative integer, got {height_index!r}."
            )
        self.height_index = None if self.goal_kind is GoalKind.QUATERNION else height_index
        self.clip_energy = check_positive("clip_energy", clip_energy)
        self.dt = check_positive("dt", dt)
        self.gravity = check_positive("gravity", gravity)
        self.mass = check_positive("mass", mass)

    def __call__(
        self,
        achieved_goal: torch.Tensor,
        next_achieved_goal: torch.Tensor,
        *,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Energies of trajectories ``[..., T, D]`` (``ag_t`` and ``ag_{t+1}``) -> ``[...]``.

        ``mask`` (``[..., T]``, boolean): the valid steps; the others gain nothing.
        """
        if achieved_goal.shape != next_achieved_goal.shape or achieved_goal.ndim < 2:
            raise ValueError(
                "achieved_goal and next_achieved_goal must have the same shape [..., T, D], "
                f"got {tuple(achieved_goal.shape)} and {tuple(next_achieved_goal.shape)}."
            )
        dim = achieved_goal.shape[-1]
        needed = 4 if self.goal_kind is GoalKind.QUATERNION else 1
        if dim < needed or (self.height_index is not None and self.height_index >= dim):
            raise ValueError(
                f"achieved goals of dimension {dim} do not fit goal_kind={self.goal_kind.value!r}"
                f" with height_index={self.height_index!r}."
            )
        ag = achieved_goal.double()
        next_ag = next_achieved_goal.double()
        if self.goal_kind is GoalKind.QUATERNION:
            turn = _quaternion_to_euler(next_ag) - _quaternion_to_euler(ag)
            turn = torch.remainder(turn + torch.pi, 2 * torch.pi) - torch.pi
            energy = 0.5 * (turn / self.dt).square().sum(-1)
        else:
            velocity = (next_ag - ag) / self.dt
            energy = 0.5 * self.mass * velocity.square().sum(-1)
            if self.height_index is not None:
                start = ag[..., :1, self.height_index]
                height = next_ag[..., self.height_index]
                energy = energy + self.gravity * self.mass * (height - start)
        gains = energy.diff(dim=-1, prepend=torch.zeros_like(energy[..., :1]))
        gains = gains.clamp(0.0, self.clip_energy)
        if mask is not None:
            if mask.shape != gains.shape:
                raise ValueError(
                    f"mask must have the trajectories' shape [..., T] = {tuple(gains.shape)}, "
                    f"got {tuple(mask.shape)}."
                )
            gains = gains.masked_fill(~mask.to(gains.device, torch.bool), 0.0)
        return gains.sum(-1).to(achieved_goal.dtype)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(height_index={self.height_index}, goal_kind={self.goal_kind.value!r},"
            f" clip_energy={self.clip_energy}, dt={self.dt}, gravity={self.gravity}, mass={self.mass})"
        )
