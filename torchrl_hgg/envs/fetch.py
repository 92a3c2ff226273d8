"""Fetch tasks with the paper's task distributions (appendix B.1, B.3, 5.2).

Each class is the gymnasium-robotics Fetch env with two hooks replaced: the
initial object position and the goal are drawn from :mod:`regions` given in
coordinates relative to an origin, and an optional static wall is compiled into
the simulator's own model.
"""

from __future__ import annotations

from enum import Enum

import mujoco
import numpy as np
from gymnasium.utils import EzPickle
from gymnasium_robotics.envs.fetch.pick_and_place import MujocoFetchPickAndPlaceEnv
from gymnasium_robotics.envs.fetch.push import MujocoFetchPushEnv
from gymnasium_robotics.envs.fetch.reach import MujocoFetchReachEnv
from gymnasium_robotics.envs.fetch.slide import MujocoFetchSlideEnv
from gymnasium_robotics.utils import rotations

from torchrl_hgg.envs.joint_index import RobotJointIndex, built_for_model
from torchrl_hgg.envs.regions import Region, Segment, Wall

WALL_GEOM = "hgg_wall"


class Origin(str, Enum):
    """Where the relative coordinates of a task distribution start.

    ``TABLE``: the projection of the gripper's initial position on the table, at
    the height of the object resting on it (where table goals lie). ``GRIPPER``:
    the gripper's initial position itself (FetchReach).
    """

    TABLE = "table"
    GRIPPER = "gripper"


class _FetchObservationIndex:
    """The site and joint ids a Fetch observation reads, for one compiled model."""

    def __init__(self, model: mujoco.MjModel, *, has_object: bool):
        self.joints = RobotJointIndex(model)
        self.grip = model.site("robot0:grip").id
        self.object = model.site("object0").id if has_object else None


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
        block_gripper (bool, optional): keep the fingers closed; ``None`` keeps
            the simulator task's setting. Defaults to ``None``.
        gripper_extra_height (float, optional): height of the gripper's start
            above its usual place; ``None`` keeps the simulator task's setting.
            Defaults to ``None``.
    """

    def __init__(
        self,
        *,
        object_region: Region | None = None,
        goal_region: Region | None = None,
        goal_origin: Origin | str = Origin.TABLE,
        wall: Wall | None = None,
        block_gripper: bool | None = None,
        gripper_extra_height: float | None = None,
        **kwargs,
    ):
        self.object_region = object_region
        self.goal_region = goal_region
        self.goal_origin = Origin(goal_origin)
        self.wall = wall
        self._robot_setup = {
            name: value
            for name, value in (
                ("block_gripper", block_gripper),
                ("gripper_extra_height", gripper_extra_height),
            )
            if value is not None
        }
        super().__init__(**kwargs)
        EzPickle.__init__(
            self,
            object_region=object_region,
            goal_region=goal_region,
            goal_origin=goal_origin,
            wall=wall,
            block_gripper=block_gripper,
            gripper_extra_height=gripper_extra_height,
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

    @property
    def object_half_size(self) -> float:
        """Half the object's width: how near its centre can come to a wall."""
        self._require_object("object_half_size")
        object_geom = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "object0")
        return float(self.model.geom_size[object_geom][:2].max())

    def table_workspace(self) -> tuple[np.ndarray, np.ndarray]:
        """The table top as a flat box ``(low, high)`` at the resting object's height.

        World coordinates; where a pushed object's centre can be (the x, y
        extents of the table, z that of an object lying on it).
        """
        self._require_object("table_workspace")
        table = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "table0")
        geom = int(np.flatnonzero(self.model.geom_bodyid == table)[0])
        center, half = self.data.geom_xpos[geom], self.model.geom_size[geom]
        low = np.array([center[0] - half[0], center[1] - half[1], self.height_offset])
        high = np.array([center[0] + half[0], center[1] + half[1], self.height_offset])
        return low, high

    def _require_object(self, what: str) -> None:
        if not self.has_object:
            raise ValueError(f"{type(self).__name__} moves no object, so it has no {what}.")

    def obstacle_boxes(self) -> np.ndarray:
        """The compiled wall as ``[n, 2, 3]`` boxes ``(low, high)`` in world coordinates.

        Read back from the simulator's model, so it is the wall the object
        collides with; ``n = 0`` without a wall.
        """
        geom = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, WALL_GEOM)
        if geom < 0:
            return np.zeros((0, 2, 3))
        center, half = self.data.geom_xpos[geom], self.model.geom_size[geom]
        return np.stack([center - half, center + half])[None]

    def detour_polyline(self, clearance: float = 0.1) -> np.ndarray:
        """Vertices of the path from the object's region around the wall to the goal region.

        The "blue polygonal line" of appendix B.3, Figure 4, which the appendix
        draws without coordinates; built here from the wall and the two
        regions (relative to the table origin, then to world coordinates):

        1. ``(x_far, y_object)``: level with the wall's far end, on the line
           parallel to the wall through the object's region;
        2. ``(x_free + clearance, y_object)``: past the wall's free end (the
           end nearer the two regions);
        3. ``(x_free + clearance, y_goal)``: across, on the goal side;
        4. ``(x_far, y_goal)``: back along the goal region's line.

        The default ``clearance`` of 0.1 is where the authors' code turns
        (10 cm past the wall's end): room for the 5 cm block with the gripper
        behind it. For the task of appendix B.3 the vertices are
        (-0.3, -0.15), (0.1, -0.15), (0.1, 0.15), (-0.3, 0.15), at the resting
        object's height.

        Raises:
            ValueError: without a wall, or unless both regions are segments
                parallel to it on opposite sides.
        """
        if self.wall is None:
            raise ValueError("This task has no wall, so it has no detour polyline.")
        if not isinstance(self.object_region, Segment) or not isinstance(self.goal_region, Segment):
            raise ValueError(
                "The detour polyline needs the object and goal regions to be segments, got "
                f"{self.object_region!r} and {self.goal_region!r}."
            )
        along = int(np.flatnonzero(np.asarray(self.wall.end) != np.asarray(self.wall.start))[0])
        across = 1 - along
        wall_line = self.wall.start[across]
        object_line = self.object_region.start[across]
        goal_line = self.goal_region.start[across]
        for region in (self.object_region, self.goal_region):
            if region.start[across] != region.end[across]:
                raise ValueError(
                    f"The region {region!r} is not parallel to the wall {self.wall!r}."
                )
        if (object_line - wall_line) * (goal_line - wall_line) >= 0:
            raise ValueError(
                f"The object region (at {object_line}) and the goal region (at {goal_line}) "
                f"are not on opposite sides of the wall (at {wall_line})."
            )
        ends = np.array([self.wall.start[along], self.wall.end[along]])
        middle = (
            np.mean([self.object_region.start[along], self.object_region.end[along]])
            + np.mean([self.goal_region.start[along], self.goal_region.end[along]])
        ) / 2
        free = int(np.argmin(np.abs(ends - middle)))
        turn = ends[free] + np.sign(ends[free] - ends[1 - free]) * clearance
        vertices = np.zeros((4, 3))
        vertices[:, along] = [ends[1 - free], turn, turn, ends[1 - free]]
        vertices[:, across] = [object_line, object_line, goal_line, goal_line]
        return self.table_origin + vertices

    def _initialize_simulation(self):
        # MujocoFetchEnv's __init__ has just set the simulator task's robot
        # setup; the settling below reads it, so overrides go in first.
        for name, value in self._robot_setup.items():
            setattr(self, name, value)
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

    def _observation_index(self) -> _FetchObservationIndex:
        return built_for_model(
            self,
            "_observation_index_cache",
            lambda model: _FetchObservationIndex(model, has_object=self.has_object),
        )

    def _site_velocity(self, site: int, *, rotational: bool) -> np.ndarray:
        jacobian = np.zeros((3, self.model.nv))
        if rotational:
            mujoco.mj_jacSite(self.model, self.data, None, jacobian, site)
        else:
            mujoco.mj_jacSite(self.model, self.data, jacobian, None, site)
        return jacobian @ self.data.qvel

    def generate_mujoco_observations(self):
        """The simulator's observation parts, computed alike, with the ids looked up once."""
        index = self._observation_index()
        data = self.data
        dt = self.n_substeps * self.model.opt.timestep
        grip_pos = data.site_xpos[index.grip]
        grip_velp = self._site_velocity(index.grip, rotational=False) * dt
        robot_qpos, robot_qvel = index.joints.qpos(data), index.joints.qvel(data)
        if self.has_object:
            object_pos = data.site_xpos[index.object]
            object_rot = rotations.mat2euler(data.site_xmat[index.object].reshape(3, 3))
            object_velp = self._site_velocity(index.object, rotational=False) * dt
            object_velr = self._site_velocity(index.object, rotational=True) * dt
            object_rel_pos = object_pos - grip_pos
            object_velp -= grip_velp
        else:
            object_pos = object_rot = object_velp = object_velr = object_rel_pos = np.zeros(0)
        gripper_state = robot_qpos[-2:]
        gripper_vel = robot_qvel[-2:] * dt
        return (
            grip_pos,
            object_pos,
            object_rel_pos,
            gripper_state,
            object_rot,
            object_velp,
            object_velr,
            grip_velp,
            gripper_vel,
        )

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
