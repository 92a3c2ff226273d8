"""Robot joint positions and velocities read through index arrays built once per model.

The simulator's observation code looks every robot joint up by name on every
step (two name lookups and two small copies per joint), which is about a
quarter of a Fetch or Shadow-hand step. The envs of :mod:`torchrl_hgg.envs`
read the same numbers through the index arrays held here instead.
"""

from __future__ import annotations

import mujoco
import numpy as np

_QPOS_SIZE = {mujoco.mjtJoint.mjJNT_FREE: 7, mujoco.mjtJoint.mjJNT_BALL: 4}
_QVEL_SIZE = {mujoco.mjtJoint.mjJNT_FREE: 6, mujoco.mjtJoint.mjJNT_BALL: 3}


def joint_qpos_index(model: mujoco.MjModel, name: str) -> np.ndarray:
    """The ``qpos`` entries of the joint ``name`` (7 for a free joint, 4 ball, 1 otherwise)."""
    joint = model.joint(name)
    size = _QPOS_SIZE.get(int(model.jnt_type[joint.id]), 1)
    start = int(model.jnt_qposadr[joint.id])
    return np.arange(start, start + size)


def joint_qvel_index(model: mujoco.MjModel, name: str) -> np.ndarray:
    """The ``qvel`` entries of the joint ``name`` (6 for a free joint, 3 ball, 1 otherwise).

    The simulator's ``get_joint_qvel`` reads 4 entries for a ball joint (one
    past its 3 degrees of freedom); no env here has a ball joint.
    """
    joint = model.joint(name)
    size = _QVEL_SIZE.get(int(model.jnt_type[joint.id]), 1)
    start = int(model.jnt_dofadr[joint.id])
    return np.arange(start, start + size)


def built_for_model(env, name: str, build):
    """``build(env.model)``, kept on ``env`` as ``name`` until the env simulates another model.

    A walled env replaces the simulator's model after the parent's set-up, so
    indices are built for the model in use, not the first one.
    """
    cached = getattr(env, name, None)
    if cached is None or cached[0] is not env.model:
        cached = (env.model, build(env.model))
        setattr(env, name, cached)
    return cached[1]


class RobotJointIndex:
    """Where the robot's joints sit in ``qpos`` and ``qvel``, for one compiled model.

    Joints are the model's joints whose names start with ``prefix``, in the
    model's order: :meth:`qpos` and :meth:`qvel` return what the simulator's
    ``robot_get_obs`` returns (every value, in the same order, as copies).

    Args:
        model (mujoco.MjModel): the compiled model.

    Keyword Args:
        prefix (str, optional): name prefix of the robot's joints. Defaults to ``"robot"``.

    Examples:
        >>> import gymnasium as gym
        >>> from gymnasium_robotics.utils import mujoco_utils
        >>> import torchrl_hgg  # registers the tasks
        >>> env = gym.make("FetchPush-v4").unwrapped
        >>> _ = env.reset(seed=0)
        >>> index = RobotJointIndex(env.model)
        >>> qpos, qvel = mujoco_utils.robot_get_obs(env.model, env.data, env._model_names.joint_names)
        >>> bool((index.qpos(env.data) == qpos).all() and (index.qvel(env.data) == qvel).all())
        True
    """

    def __init__(self, model: mujoco.MjModel, *, prefix: str = "robot"):
        names = [model.joint(i).name for i in range(model.njnt)]
        names = [name for name in names if name.startswith(prefix)]
        if not names:
            raise ValueError(f"the model has no joint whose name starts with {prefix!r}.")
        self.model = model
        self.qpos_index = np.concatenate([joint_qpos_index(model, n) for n in names])
        self.qvel_index = np.concatenate([joint_qvel_index(model, n) for n in names])

    def qpos(self, data: mujoco.MjData) -> np.ndarray:
        return data.qpos[self.qpos_index]

    def qvel(self, data: mujoco.MjData) -> np.ndarray:
        return data.qvel[self.qvel_index]
