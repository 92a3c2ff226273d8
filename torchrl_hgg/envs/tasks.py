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
  (-0.15, 0.15, 0)-(-0.045, 0.15, 0). The appendix is silent on the robot; as
  in the authors' code the fingers are free and the gripper starts 0.2 higher
  (FetchPush's blocked gripper at table height would start pressed against the
  wall's end). Coordinates stay relative to the wall-free gripper origin.
- ``curriculum`` (section 5.2 / D.3, FetchPush, FetchPickAndPlace): the object
  always starts at (-0.15, -0.15, 0), a corner of the simulator's goal square,
  and goals follow the simulator's distribution (the square
  [-0.15, 0.15]^2 on the table; for PickAndPlace half of them lifted up to 0.45).
  The appendix shows the region only in a figure; a fixed corner start spreads
  goal distances from 0 to 0.42, the range an explicit curriculum orders.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from torchrl_hgg._validation import Choice, check_choice
from torchrl_hgg.envs.make import make_goal_env
from torchrl_hgg.envs.regions import Segment, Wall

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
TABLE_OBJECT_TASKS = ("FetchPush", "FetchPickAndPlace", "FetchSlide")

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
_ENTRIES: dict[tuple[str, str], tuple[str, dict[str, Any], int]] = {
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
            # The authors' robot: free fingers and a start 0.2 above the table,
            # clear of the wall, whose end the usual start touches.
            "block_gripper": False,
            "gripper_extra_height": 0.2,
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


class GoalKind(Choice):
    """What a task's goal vector is.

    ``"position"``: a Cartesian position (Fetch); ``"quaternion"``: an
    orientation ``(w, x, y, z)`` (Hand rotate tasks, whose goals keep the
    rotation only); ``"fingertips"``: five stacked fingertip positions (HandReach).
    """

    POSITION = "position"
    QUATERNION = "quaternion"
    FINGERTIPS = "fingertips"


@dataclass(frozen=True)
class TaskSpec:
    """Everything the package needs to know about one (task, distribution) pair.

    Args:
        task (str): one of :data:`TASKS`, or another gymnasium id whose
            facts the recipe read off the env (``recipes/tasks.py``).
        distribution (str): one of :data:`DISTRIBUTIONS`.
        entry_point (str): the env class, ``"module:Class"``.
        kwargs (dict): its constructor arguments (regions, wall, rotation rule).
        horizon (int): steps per episode (the gymnasium ``max_episode_steps``).
        goal_kind (GoalKind): what the goal vector is.
        goal_noise_dims (tuple of int): goal coordinates that get HGG's
            exploration noise: x and y of position goals (appendix C.2), none
            for orientations (their space is not R^d) and fingertips.
        energy_clip (float or None): cap of each step's energy gain for EBP,
            0.5 on Fetch and 2.5 on Hand rotate tasks (the authors' code);
            ``None`` where EBP is not defined (HandReach).
        height_index (int or None): goal coordinate of the height, for EBP's
            potential term (``None``: no potential energy).
        diameter_resets (int): resets of the target distribution from which
            d_max, the goal-space diameter in HGG's ``L*``, is estimated (the
            largest distance among their initial achieved and desired goals).

    Examples:
        >>> spec = task_spec("FetchPush", "interval")
        >>> spec.horizon, spec.goal_kind.value, spec.goal_noise_dims, spec.energy_clip
        (50, 'position', (0, 1), 0.5)
        >>> task_spec("HandManipulateEggRotate").energy_clip
        2.5
    """

    task: str
    distribution: str
    entry_point: str
    kwargs: Mapping[str, Any]
    horizon: int
    goal_kind: GoalKind
    goal_noise_dims: tuple[int, ...]
    energy_clip: float | None
    height_index: int | None
    diameter_resets: int = 5

    @property
    def fixed_initial_state(self) -> bool:
        """Whether every episode starts from one state: the object's region is a single point."""
        region = self.kwargs.get("object_region")
        return isinstance(region, Segment) and region.start == region.end

    @property
    def moves_table_object(self) -> bool:
        """Whether the task pushes, slides or carries an object over the table (Fetch, not Reach).

        Such tasks have a table workspace, obstacles and an object size, which
        the obstacle-aware goal distances read.
        """
        return self.task in TABLE_OBJECT_TASKS

    @property
    def env_id(self) -> str:
        """The gymnasium id: ``torchrl_hgg/<task>-<distribution>-v0`` for the paper's tasks,
        ``task`` itself for a spec of another gymnasium id (the recipe's ``task=FetchPush-v4``)."""
        if self.task not in TASKS:
            return self.task
        return f"torchrl_hgg/{self.task}-{self.distribution}-v0"


def _goal_kind(task: str) -> GoalKind:
    if task.startswith("Fetch"):
        return GoalKind.POSITION
    return GoalKind.FINGERTIPS if task == "HandReach" else GoalKind.QUATERNION


def _spec(task: str, distribution: str, entry: tuple[str, dict[str, Any], int]) -> TaskSpec:
    entry_point, kwargs, horizon = entry
    kind = _goal_kind(task)
    return TaskSpec(
        task=task,
        distribution=distribution,
        entry_point=entry_point,
        kwargs=kwargs,
        horizon=horizon,
        goal_kind=kind,
        goal_noise_dims=(0, 1) if kind is GoalKind.POSITION else (),
        energy_clip={GoalKind.POSITION: 0.5, GoalKind.QUATERNION: 2.5}.get(kind),
        height_index=2 if kind is GoalKind.POSITION else None,
    )


TASK_SPECS: Mapping[tuple[str, str], TaskSpec] = {
    pair: _spec(*pair, entry) for pair, entry in _ENTRIES.items()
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
    return task_spec(task, distribution).env_id


def task_spec(task: str, distribution: str = "interval") -> TaskSpec:
    """The :class:`TaskSpec` of a task distribution, after checking the pair exists.

    Examples:
        >>> task_spec("HandReach").goal_kind
        <GoalKind.FINGERTIPS: 'fingertips'>
    """
    check_choice("task", task, TASKS)
    check_choice("distribution", distribution, DISTRIBUTIONS)
    if (task, distribution) not in TASK_SPECS:
        tasks = [t for t, d in TASK_SPECS if d == distribution]
        raise ValueError(
            f"Distribution {distribution!r} is not defined for task {task!r}; "
            f"it exists for: {', '.join(tasks)}."
        )
    return TASK_SPECS[task, distribution]


def register_tasks() -> None:
    """Register every (task, distribution) pair with gymnasium (idempotent)."""
    for spec in TASK_SPECS.values():
        if spec.env_id not in gym.registry:
            gym.register(
                spec.env_id,
                entry_point=spec.entry_point,
                kwargs=dict(spec.kwargs),
                max_episode_steps=spec.horizon,
            )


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
