"""Fetch tasks with the paper's task distributions (appendix B.1, B.3, 5.2).

Each class is the gymnasium-robotics Fetch env with two hooks replaced: the
initial object position and the goal are drawn from :mod:`regions` given in
coordinates relative to an origin, and an optional static wall is compiled into
the simulator's own model.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import mujoco
import numpy as np
from gymnasium.utils import EzPickle
from gymnasium_robotics.envs.fetch.pick_and_place import MujocoFetchPickAndPlaceEnv
from gymnasium_robotics.envs.fetch.push import MujocoFetchPushEnv
from gymnasium_robotics.envs.fetch.reach import MujocoFetchReachEnv
from gymnasium_robotics.envs.fetch.slide import MujocoFetchSlideEnv

from torchrl_hgg.envs.regions import Region

WALL_GEOM = "hgg_wall"


class Origin(str, Enum):
    """Where the relative coordinates of a task distribution start.

    ``TABLE``: the projection of the gripper's initial position on the table, at
    the height of the object resting on it (where table goals lie). ``GRIPPER``:
    the gripper's initial position itself (FetchReach).
    """

    TABLE = "table"
    GRIPPER = "gripper"


@dataclass(frozen=True)
class Wall:
    """A static box wall standing on the table along a segment (appendix B.3).

    Args:
        start, end: the segment on the table, relative to the table origin;
            only axis-aligned segments along x or y are supported.
        thickness (float): wall thickness across the segment. Defaults to ``0.05``.
        height (float): wall height above the table surface. Defaults to ``0.08``.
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


class TaskDistributionFetchMixin:
    """Replaces a Fetch env's object and goal distributions.

    Args:
        object_region (Region, optional): initial object position (x, y used)
            relative to the table origin; ``None`` keeps the simulator's.
        goal_region (Region, optional): goal relative to ``goal_origin``;
            ``None`` keeps the simulator's.
        goal_origin (Origin or str, optional): origin of ``goal_region``.
            Defaults to ``"table"``.
        wall (Wall, optional): static wall added to the model. Defaults to ``None``.
    """

    def __init__(
        self,
        *,
        object_region: Region | None = None,
        goal_region: Region | None = None,
        goal_origin: Origin | str = Origin.TABLE,
        wall: Wall | None = None,
        **kwargs,
    ):
        self.object_region = object_region
        self.goal_region = goal_region
        self.goal_origin = Origin(goal_origin)
        self.wall = wall
        super().__init__(**kwargs)
        EzPickle.__init__(
            self,
            object_region=object_region,
            goal_region=goal_region,
            goal_origin=goal_origin,
            wall=wall,
            **kwargs,
        )

    @property
    def table_origin(self) -> np.ndarray:
        """Gripper's initial position projected to the resting object height.

        The position is the one the robot settles at in the model without a
        wall: the wall of appendix B.3 ends at this very point, so with the wall
        in place the gripper comes to rest pressed against its end, 2 cm aside.
        """
        height = self.height_offset if self.has_object else self.initial_gripper_xpos[2]
        return np.array([*self.origin_gripper_xpos[:2], height])

    @property
    def table_surface(self) -> float:
        object_geom = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "object0")
        return float(self.height_offset - self.model.geom_size[object_geom][2])

    def _initialize_simulation(self):
        # The parent replaces the named initial joint positions by the settled
        # state; the walled model is set up from the named ones again.
        named_qpos = self.initial_qpos
        super()._initialize_simulation()
        self.origin_gripper_xpos = self.initial_gripper_xpos.copy()
        if self.wall is None:
            return
        # The wall's place depends on where the robot settles, so settle it once
        # without the wall; a static geom moved after compilation would keep the
        # world body's stale bounding volume and never collide.
        center = self.table_origin + self.wall.center()
        center[2] = self.table_surface + self.wall.height / 2
        spec = mujoco.MjSpec.from_file(self.fullpath)
        spec.worldbody.add_geom(
            name=WALL_GEOM,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=self.wall.half_size(),
            pos=center,
            rgba=[0.3, 0.3, 0.8, 1.0],
        )
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._model_names = self._utils.MujocoModelNames(self.model)
        self.model.vis.global_.offwidth = self.width
        self.model.vis.global_.offheight = self.height
        self._env_setup(initial_qpos=named_qpos)
        self.initial_time = self.data.time
        self.initial_qpos = np.copy(self.data.qpos)
        self.initial_qvel = np.copy(self.data.qvel)

    def _reset_sim(self):
        super()._reset_sim()
        if self.object_region is not None:
            position = self.table_origin + self.object_region.sample(self.np_random)
            qpos = self._utils.get_joint_qpos(self.model, self.data, "object0:joint")
            qpos[:2] = position[:2]
            self._utils.set_joint_qpos(self.model, self.data, "object0:joint", qpos)
            mujoco.mj_forward(self.model, self.data)
        return True

    def _sample_goal(self):
        if self.goal_region is None:
            return super()._sample_goal()
        origin = self.table_origin if self.goal_origin is Origin.TABLE else self.origin_gripper_xpos
        return (origin + self.goal_region.sample(self.np_random)).copy()


class FetchPushTaskEnv(TaskDistributionFetchMixin, MujocoFetchPushEnv):
    """FetchPush with a configurable task distribution."""


class FetchPickAndPlaceTaskEnv(TaskDistributionFetchMixin, MujocoFetchPickAndPlaceEnv):
    """FetchPickAndPlace with a configurable task distribution."""


class FetchSlideTaskEnv(TaskDistributionFetchMixin, MujocoFetchSlideEnv):
    """FetchSlide with a configurable task distribution."""


class FetchReachTaskEnv(TaskDistributionFetchMixin, MujocoFetchReachEnv):
    """FetchReach with a configurable task distribution."""
