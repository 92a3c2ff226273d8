"""The paper's task distributions, registered as gymnasium ids.

Ids are ``torchrl_hgg/<Task>-<distribution>-v0``. Coordinates are relative to the
projection of the gripper's initial position on the table (z = 0 is the height
of an object resting on the table), FetchReach's to the gripper itself.

Distributions:

- ``interval`` (appendix B.1): object and goal on short segments (Fetch), initial
  and goal z-rotations from disjoint intervals (Block/Egg rotate), the
  simulator's default (Pen rotate), a meeting point moved by 0.005 along one
  axis (HandReach).
- ``standard`` (appendix D.2): the simulator's own distributions. For
  HandManipulateBlockRotate this is the "XYZ" variant, the one that shares
  its rule with the Egg and Pen rotate tasks.
- ``obstacle`` (appendix B.3, FetchPush): a wall on (-0.3, 0, 0)-(0, 0, 0) between
  an object on (-0.15, -0.15, 0)-(-0.045, -0.15, 0) and a goal on
  (-0.15, 0.15, 0)-(-0.045, 0.15, 0).
- ``curriculum`` (section 5.2 / D.3, FetchPush, FetchPickAndPlace): the object
  always starts at (-0.15, -0.15, 0), a corner of the simulator's goal square,
  and goals follow the simulator's distribution (the square
  [-0.15, 0.15]^2 on the table; for PickAndPlace half of them lifted up to 0.45).
  The appendix shows the region only in a figure; a fixed corner start spreads
  goal distances from 0 to 0.42, the range an explicit curriculum orders.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from torchrl_hgg.envs.fetch import Wall
from torchrl_hgg.envs.make import check_choice, make_goal_env
from torchrl_hgg.envs.regions import Segment

TASKS = (
    "FetchPush",
    "FetchPickAndPlace",
    "FetchSlide",
    "FetchReach",
    "HandManipulateBlockRotate",
    "HandManipulateEggRotate",
    "HandManipulatePenRotate",
    "HandReach",
)
DISTRIBUTIONS = ("interval", "standard", "obstacle", "curriculum")

# What each task's goal vector is: a Cartesian position on which HGG adds
# exploration noise in x, y (appendix C.2), an orientation quaternion (no noise:
# the goal space is not R^d), or five stacked fingertip positions.
GOAL_KINDS = {
    "FetchPush": "position",
    "FetchPickAndPlace": "position",
    "FetchSlide": "position",
    "FetchReach": "position",
    "HandManipulateBlockRotate": "quaternion",
    "HandManipulateEggRotate": "quaternion",
    "HandManipulatePenRotate": "quaternion",
    "HandReach": "fingertips",
}

_FETCH = "torchrl_hgg.envs.fetch:"
_HAND = "torchrl_hgg.envs.hand:"
_ROTATE_INTERVAL = {
    "initial_z_range": (-np.pi / 4, np.pi / 4),
    "goal_z_range": (np.pi - np.pi / 4, np.pi + np.pi / 4),
}
_TABLE_OBJECT_SEGMENT = Segment((-0.15, -0.15, 0.0), (0.15, -0.15, 0.0))
_CORNER = Segment((-0.15, -0.15, 0.0), (-0.15, -0.15, 0.0))
_ROTATE_IGNORE_POSITION = {"target_position": "ignore"}

# (task, distribution) -> (entry point, constructor kwargs, episode length)
SPECS: Mapping[tuple[str, str], tuple[str, dict[str, Any], int]] = {
    ("FetchPush", "interval"): (
        _FETCH + "FetchPushTaskEnv",
        {
            "object_region": _TABLE_OBJECT_SEGMENT,
            "goal_region": Segment((-0.15, 0.15, 0.0), (0.15, 0.15, 0.0)),
        },
        50,
    ),
    ("FetchPickAndPlace", "interval"): (
        _FETCH + "FetchPickAndPlaceTaskEnv",
        {
            "object_region": _TABLE_OBJECT_SEGMENT,
            "goal_region": Segment((-0.15, 0.15, 0.45), (0.15, 0.15, 0.45)),
        },
        50,
    ),
    ("FetchSlide", "interval"): (
        _FETCH + "FetchSlideTaskEnv",
        {
            "object_region": Segment((-0.05, -0.1, 0.0), (-0.05, 0.1, 0.0)),
            "goal_region": Segment((0.55, -0.15, 0.0), (0.55, 0.15, 0.0)),
        },
        50,
    ),
    ("FetchReach", "interval"): (
        _FETCH + "FetchReachTaskEnv",
        {
            "goal_region": Segment((-0.15, 0.15, 0.15), (0.15, 0.15, 0.15)),
            "goal_origin": "gripper",
        },
        50,
    ),
    ("HandManipulateBlockRotate", "interval"): (
        _HAND + "HandBlockRotateTaskEnv",
        {**_ROTATE_IGNORE_POSITION, "target_rotation": "z", **_ROTATE_INTERVAL},
        100,
    ),
    ("HandManipulateEggRotate", "interval"): (
        _HAND + "HandEggRotateTaskEnv",
        {**_ROTATE_IGNORE_POSITION, "target_rotation": "z", **_ROTATE_INTERVAL},
        100,
    ),
    ("HandManipulatePenRotate", "interval"): (
        _HAND + "HandPenRotateTaskEnv",
        {**_ROTATE_IGNORE_POSITION, "target_rotation": "xyz"},
        100,
    ),
    ("HandReach", "interval"): (_HAND + "HandReachTaskEnv", {"meeting_offset": 0.005}, 50),
    ("FetchPush", "standard"): (_FETCH + "FetchPushTaskEnv", {}, 50),
    ("FetchPickAndPlace", "standard"): (_FETCH + "FetchPickAndPlaceTaskEnv", {}, 50),
    ("FetchSlide", "standard"): (_FETCH + "FetchSlideTaskEnv", {}, 50),
    ("FetchReach", "standard"): (_FETCH + "FetchReachTaskEnv", {}, 50),
    ("HandManipulateBlockRotate", "standard"): (
        _HAND + "HandBlockRotateTaskEnv",
        {**_ROTATE_IGNORE_POSITION, "target_rotation": "xyz"},
        100,
    ),
    ("HandManipulateEggRotate", "standard"): (
        _HAND + "HandEggRotateTaskEnv",
        {**_ROTATE_IGNORE_POSITION, "target_rotation": "xyz"},
        100,
    ),
    ("HandManipulatePenRotate", "standard"): (
        _HAND + "HandPenRotateTaskEnv",
        {**_ROTATE_IGNORE_POSITION, "target_rotation": "xyz"},
        100,
    ),
    ("HandReach", "standard"): (_HAND + "HandReachTaskEnv", {}, 50),
    ("FetchPush", "obstacle"): (
        _FETCH + "FetchPushTaskEnv",
        {
            "object_region": Segment((-0.15, -0.15, 0.0), (-0.045, -0.15, 0.0)),
            "goal_region": Segment((-0.15, 0.15, 0.0), (-0.045, 0.15, 0.0)),
            "wall": Wall((-0.3, 0.0, 0.0), (0.0, 0.0, 0.0)),
        },
        50,
    ),
    ("FetchPush", "curriculum"): (_FETCH + "FetchPushTaskEnv", {"object_region": _CORNER}, 50),
    ("FetchPickAndPlace", "curriculum"): (
        _FETCH + "FetchPickAndPlaceTaskEnv",
        {"object_region": _CORNER},
        50,
    ),
}


def env_id(task: str, distribution: str = "interval") -> str:
    """The gymnasium id of a task distribution, after checking the pair exists.

    Examples:
        >>> env_id("FetchPush", "obstacle")
        'torchrl_hgg/FetchPush-obstacle-v0'
        >>> env_id("FetchSlide", "obstacle")
        Traceback (most recent call last):
        ...
        ValueError: Distribution 'obstacle' is not defined for task 'FetchSlide'; it exists for: FetchPush.
    """
    check_choice("task", task, TASKS)
    check_choice("distribution", distribution, DISTRIBUTIONS)
    if (task, distribution) not in SPECS:
        tasks = [t for t, d in SPECS if d == distribution]
        raise ValueError(
            f"Distribution {distribution!r} is not defined for task {task!r}; "
            f"it exists for: {', '.join(tasks)}."
        )
    return f"torchrl_hgg/{task}-{distribution}-v0"


def register_tasks() -> None:
    """Register every (task, distribution) pair with gymnasium (idempotent)."""
    for (task, distribution), (entry_point, kwargs, steps) in SPECS.items():
        name = f"torchrl_hgg/{task}-{distribution}-v0"
        if name not in gym.registry:
            gym.register(name, entry_point=entry_point, kwargs=kwargs, max_episode_steps=steps)


def make_env(
    task: str,
    distribution: str = "interval",
    num_envs: int = 1,
    seed: int | None = None,
    device: str = "cpu",
):
    """A TorchRL env of one of the paper's task distributions.

    Keys ``observation``, ``achieved_goal``, ``desired_goal`` (float32) and
    ``is_success``, with reward and done/terminated/truncated; batch size
    ``[num_envs]`` when ``num_envs > 1`` (terminal ``("next", ...)`` observations
    are the real last states).

    Args:
        task (str): one of :data:`TASKS`.
        distribution (str, optional): one of :data:`DISTRIBUTIONS` defined for
            the task. Defaults to ``"interval"``.
        num_envs (int, optional): number of copies. Defaults to ``1``.
        seed (int, optional): seeds the first reset. Defaults to ``None``.
        device (str, optional): device of the tensors. Defaults to ``"cpu"``.

    Examples:
        >>> from torchrl_hgg import make_env
        >>> env = make_env("FetchPush", "interval", num_envs=2, seed=0)
        >>> env.reset()["desired_goal"].shape
        torch.Size([2, 3])
        >>> make_env("FetchPsh")
        Traceback (most recent call last):
        ...
        ValueError: Unknown task 'FetchPsh'; allowed: FetchPush, FetchPickAndPlace, FetchSlide, FetchReach, HandManipulateBlockRotate, HandManipulateEggRotate, HandManipulatePenRotate, HandReach.
    """
    return make_goal_env(env_id(task, distribution), num_envs=num_envs, seed=seed, device=device)
