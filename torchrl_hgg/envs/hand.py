"""Shadow-hand tasks with the paper's task distributions (appendix B.1).

Rotate tasks expose the object's rotation quaternion alone as achieved and
desired goal, as the paper's authors do; reward and success keep the
simulator's rotation criterion. The ``interval`` distribution rotates the
initial pose and the goal about z by angles from two disjoint intervals.
"""

from __future__ import annotations

import numpy as np
from gymnasium.utils import EzPickle
from gymnasium_robotics.envs.shadow_dexterous_hand.manipulate_block import MujocoHandBlockEnv
from gymnasium_robotics.envs.shadow_dexterous_hand.manipulate_egg import MujocoHandEggEnv
from gymnasium_robotics.envs.shadow_dexterous_hand.manipulate_pen import MujocoHandPenEnv
from gymnasium_robotics.envs.shadow_dexterous_hand.reach import (
    FINGERTIP_SITE_NAMES,
    MujocoHandReachEnv,
)
from gymnasium_robotics.utils import rotations

from torchrl_hgg.envs.joint_index import RobotJointIndex, built_for_model, joint_qvel_index

Z_AXIS = np.array([0.0, 0.0, 1.0])
POSE_SIZE = 7  # object position (3) followed by its quaternion (4)


def z_rotation(angle: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation by ``angle`` about z."""
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


class RotationGoalMixin:
    """Achieved and desired goals are the object's quaternion only.

    Args:
        initial_z_range (tuple of float, optional): if given, the initial pose is
            the simulator's default rotated about z by an angle uniform in this
            range (then the usual settling). Defaults to ``None`` (simulator's).
        goal_z_range (tuple of float, optional): if given, the goal is the
            default pose rotated about z by an angle uniform in this range.
            Defaults to ``None`` (simulator's).
    """

    def __init__(
        self,
        *,
        initial_z_range: tuple[float, float] | None = None,
        goal_z_range: tuple[float, float] | None = None,
        **kwargs,
    ):
        self.initial_z_range = initial_z_range
        self.goal_z_range = goal_z_range
        super().__init__(**kwargs)
        EzPickle.__init__(
            self, initial_z_range=initial_z_range, goal_z_range=goal_z_range, **kwargs
        )

    def _get_obs(self):
        # The simulator's observation (robot joints, object velocity, object
        # pose) read through index arrays built once, with the goals cut to
        # the quaternion.
        joints, object_qvel = self._observation_index()
        pose = self.data.qpos[self._object_qpos_slice()]
        observation = np.concatenate(
            [joints.qpos(self.data), joints.qvel(self.data), self.data.qvel[object_qvel], pose]
        )
        return {
            "observation": observation,
            "achieved_goal": pose[3:].copy(),
            "desired_goal": self.goal.ravel()[3:].copy(),
        }

    def _observation_index(self) -> tuple[RobotJointIndex, np.ndarray]:
        return built_for_model(
            self,
            "_observation_index_cache",
            lambda model: (RobotJointIndex(model), joint_qvel_index(model, "object:joint")),
        )

    def _goal_distance(self, goal_a, goal_b):
        quat_a = np.asarray(goal_a)[..., -4:]
        quat_b = np.asarray(goal_b)[..., -4:]
        if quat_a.shape != quat_b.shape:
            raise ValueError(f"Goal shapes differ: {quat_a.shape} and {quat_b.shape}.")
        if self.ignore_z_target_rotation:
            # Indexing the last axis (the simulator indexes the first, which is only
            # right for a single goal) so batched rewards stay correct.
            euler_a = rotations.quat2euler(quat_a)
            euler_a[..., 2] = rotations.quat2euler(quat_b)[..., 2]
            quat_a = rotations.euler2quat(euler_a)
        quat_diff = rotations.quat_mul(quat_a, rotations.quat_conjugate(quat_b))
        d_rot = 2 * np.arccos(np.clip(quat_diff[..., 0], -1.0, 1.0))
        return np.zeros_like(d_rot), d_rot

    def _default_quat(self) -> np.ndarray:
        return self.initial_qpos[self._object_qpos_slice()][3:]

    def _object_qpos_slice(self) -> slice:
        joint = self._model_names.joint_name2id["object:joint"]
        start = self.model.jnt_qposadr[joint]
        return slice(start, start + POSE_SIZE)

    def _reset_sim(self):
        if self.initial_z_range is None:
            return super()._reset_sim()
        self.data.time = self.initial_time
        self.data.qpos[:] = self.initial_qpos
        self.data.qvel[:] = self.initial_qvel
        if self.model.na != 0:
            self.data.act[:] = None
        pose = self.initial_qpos[self._object_qpos_slice()].copy()
        angle = self.np_random.uniform(*self.initial_z_range)
        pose[3:] = rotations.quat_mul(pose[3:], z_rotation(angle))
        if self.randomize_initial_position and self.target_position != "fixed":
            pose[:3] += self.np_random.normal(size=3, scale=0.005)
        self._utils.set_joint_qpos(self.model, self.data, "object:joint", pose)
        # Let the object settle, and ask for another reset if it left the palm.
        for _ in range(10):
            self._set_action(np.zeros(20))
            try:
                self._mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)
            except Exception:
                return False
        self._mujoco.mj_forward(self.model, self.data)
        center = self.data.site_xpos[self._model_names._site_name2id["object:center"]]
        return bool(center[2] > 0.04)

    def _sample_goal(self):
        if self.goal_z_range is None:
            return super()._sample_goal()
        position = self._utils.get_joint_qpos(self.model, self.data, "object:joint")[:3]
        angle = self.np_random.uniform(*self.goal_z_range)
        quat = rotations.quat_mul(self._default_quat(), z_rotation(angle))
        return np.concatenate([position, quat / np.linalg.norm(quat)])


class HandBlockRotateTaskEnv(RotationGoalMixin, MujocoHandBlockEnv):
    """HandManipulateBlockRotate with quaternion goals and a configurable distribution."""


class HandEggRotateTaskEnv(RotationGoalMixin, MujocoHandEggEnv):
    """HandManipulateEggRotate with quaternion goals and a configurable distribution."""


class HandPenRotateTaskEnv(RotationGoalMixin, MujocoHandPenEnv):
    """HandManipulatePenRotate with quaternion goals."""


MEETING_OFFSET = np.array([0.0, -0.09, 0.05])  # the simulator's meeting point, from the palm


class HandReachTaskEnv(MujocoHandReachEnv):
    """HandReach whose meeting point is shifted by ``offset`` along one random axis.

    The simulator draws the point where the thumb and one other fingertip meet
    with Gaussian noise around ``palm + (0, -0.09, 0.05)``; with
    ``meeting_offset`` set, one uniformly chosen coordinate of that point is moved
    by the offset instead (appendix B.1). Everything else (choice of finger, the
    occasional return-to-rest goal) is the simulator's rule. The meeting point
    of the current goal is kept in ``meeting_point``.

    Args:
        meeting_offset (float, optional): the shift; ``None`` keeps the
            simulator's noise. Defaults to ``None``.
    """

    def __init__(self, *, meeting_offset: float | None = None, **kwargs):
        self.meeting_offset = meeting_offset
        self.meeting_point = None
        super().__init__(**kwargs)
        EzPickle.__init__(self, meeting_offset=meeting_offset, **kwargs)

    def _get_obs(self):
        # The simulator's observation, with the robot joints read through
        # index arrays built once.
        joints = built_for_model(self, "_joint_index_cache", RobotJointIndex)
        achieved_goal = self._get_achieved_goal().ravel()
        observation = np.concatenate(
            [joints.qpos(self.data), joints.qvel(self.data), achieved_goal]
        )
        return {
            "observation": observation,
            "achieved_goal": achieved_goal.copy(),
            "desired_goal": self.goal.copy(),
        }

    @property
    def default_meeting_point(self) -> np.ndarray:
        return self.palm_xpos + MEETING_OFFSET

    def _sample_goal(self):
        meeting = self.default_meeting_point.copy()
        if self.meeting_offset is None:
            meeting += self.np_random.normal(scale=0.005, size=3)
        else:
            meeting[self.np_random.integers(3)] += self.meeting_offset
        self.meeting_point = meeting
        thumb = FINGERTIP_SITE_NAMES.index("robot0:S_thtip")
        others = [i for i in range(len(FINGERTIP_SITE_NAMES)) if i != thumb]
        finger = others[self.np_random.integers(len(others))]
        goal = self.initial_goal.copy().reshape(-1, 3)
        for tip in (thumb, finger):
            # Stop just short of the point, on each fingertip's side, so the two don't overlap.
            direction = meeting - goal[tip]
            goal[tip] = meeting - 0.005 * direction / np.linalg.norm(direction)
        if self.np_random.uniform() < 0.1:
            goal = self.initial_goal.copy()
        return goal.flatten()
