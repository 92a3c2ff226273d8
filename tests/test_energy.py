"""TrajectoryEnergy: the EBP formula, its clipping, and which goals it accepts."""

import math

import pytest
import torch

from torchrl_hgg.energy import TrajectoryEnergy
from torchrl_hgg.envs.tasks import GoalKind


def energy_by_loop(ag, kind="position", height_index=2, clip=0.5, dt=0.04, g=9.81, m=1.0):
    """The formula of TrajectoryEnergy, one step at a time, for one trajectory ag_0..ag_T."""
    horizon = len(ag) - 1
    energies = []
    for t in range(horizon):
        e = 0.0
        if kind == "position":
            pos, nxt = ag[t], ag[t + 1]
            e += g * m * (float(nxt[height_index]) - float(ag[0][height_index]))
            e += (
                0.5
                * m
                * sum(((float(b) - float(a)) / dt) ** 2 for a, b in zip(pos, nxt, strict=True))
            )
        else:
            for a, b in zip(euler(ag[t]), euler(ag[t + 1]), strict=True):
                d = (b - a + math.pi) % (2 * math.pi) - math.pi
                e += 0.5 * (d / dt) ** 2
        energies.append(e)
    previous = [0.0] + energies[:-1]
    return sum(min(max(e - p, 0.0), clip) for e, p in zip(energies, previous, strict=True))


def euler(q):
    w, x, y, z = (float(v) for v in q)
    return (
        math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
        math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
        math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)),
    )


@pytest.mark.parametrize("kind", ["position", "quaternion"])
def test_energy_matches_loop(kind):
    gen = torch.Generator().manual_seed(1)
    dim = {"position": 3, "quaternion": 4}[kind]
    ag = torch.cumsum(0.01 * torch.randn(3, 9, dim, generator=gen), 1)
    if kind != "position":
        quat = ag[..., -4:] + torch.tensor([1.0, 0.0, 0.0, 0.0])
        ag[..., -4:] = quat / quat.norm(dim=-1, keepdim=True)
    energy_fn = TrajectoryEnergy(goal_kind=kind, clip_energy=2.5)
    energy = energy_fn(ag[:, :-1], ag[:, 1:])
    expected = torch.tensor([energy_by_loop(a, kind, clip=2.5) for a in ag])
    assert energy.shape == (3,)
    torch.testing.assert_close(energy, expected, rtol=1e-4, atol=1e-6)
    assert (energy > 0).all()


def test_energy_clipping_and_potential():
    ag = torch.zeros(1, 4, 3)
    ag[0, 2:, 2] = 0.1  # lifted 10 cm at step 2: E = [0, 4.106, 0.981]
    assert TrajectoryEnergy()(ag[:, :-1], ag[:, 1:]).item() == pytest.approx(0.5)
    assert TrajectoryEnergy(clip_energy=10)(ag[:, :-1], ag[:, 1:]).item() == pytest.approx(
        3.125 + 0.981, abs=1e-3
    )


def test_free_fall_gains_no_energy():
    dt, g = 0.04, 9.81
    t = torch.arange(12.0) * dt
    ag = torch.zeros(1, 12, 3)
    ag[0, :, 2] = 1.0 - 0.5 * g * t**2  # dropped from rest
    assert TrajectoryEnergy(clip_energy=10)(ag[:, :-1], ag[:, 1:]).item() < 0.05
    # a height of 2 (no potential) on 2-D goals
    assert TrajectoryEnergy(height_index=None)(ag[:, :-1, :2], ag[:, 1:, :2]).item() == 0


def test_goal_kinds():
    assert TrajectoryEnergy(goal_kind="quaternion").goal_kind is GoalKind.QUATERNION
    assert TrajectoryEnergy(goal_kind="quaternion").height_index is None
    with pytest.raises(
        ValueError, match="position or quaternion goals, got goal_kind='fingertips'"
    ):
        TrajectoryEnergy(goal_kind="fingertips")
    with pytest.raises(ValueError, match="do not fit"):
        TrajectoryEnergy(goal_kind="quaternion")(torch.zeros(2, 3, 3), torch.zeros(2, 3, 3))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(clip_energy=-1.0), "clip_energy"),
        (dict(dt=0), "dt"),
        (dict(goal_kind="euler"), "'euler'"),
        (dict(height_index=-1), "height_index"),
    ],
)
def test_bad_hyperparameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrajectoryEnergy(**kwargs)
