"""The envs' observations, read through index arrays, against the simulator's own per env."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium_robotics.envs.fetch.fetch_env import MujocoFetchEnv
from gymnasium_robotics.utils import mujoco_utils

import torchrl_hgg  # noqa: F401  (registers the tasks)
from torchrl_hgg.envs.fetch import TaskDistributionFetchMixin
from torchrl_hgg.envs.hand import HandReachTaskEnv, RotationGoalMixin
from torchrl_hgg.envs.joint_index import RobotJointIndex, joint_qpos_index, joint_qvel_index
from torchrl_hgg.envs.tasks import TASK_SPECS

STEPS = 30


def simulator_observation(env) -> dict:
    """What the simulator's own observation code returns for ``env``'s current state."""
    if isinstance(env, TaskDistributionFetchMixin):
        parts = MujocoFetchEnv.generate_mujoco_observations(env)
        return {"parts": np.concatenate([np.ravel(part) for part in parts])}
    if isinstance(env, RotationGoalMixin):
        obs = super(RotationGoalMixin, env)._get_obs()
        return {
            "observation": obs["observation"],
            "achieved_goal": obs["achieved_goal"][3:],
            "desired_goal": obs["desired_goal"][3:],
        }
    assert isinstance(env, HandReachTaskEnv)
    return super(HandReachTaskEnv, env)._get_obs()


def our_observation(env) -> dict:
    if isinstance(env, TaskDistributionFetchMixin):
        parts = env.generate_mujoco_observations()
        return {"parts": np.concatenate([np.ravel(part) for part in parts])}
    return env._get_obs()


@pytest.mark.parametrize("spec", list(TASK_SPECS.values()), ids=lambda spec: spec.env_id)
def test_observations_equal_the_simulators_bitwise(spec):
    env = gym.make(spec.env_id).unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for step in range(STEPS):
        env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        expected, got = simulator_observation(env), our_observation(env)
        assert expected.keys() == got.keys()
        for key in expected:
            assert got[key].dtype == expected[key].dtype, (step, key)
            np.testing.assert_array_equal(got[key], expected[key], err_msg=f"step {step}, {key}")


def test_observations_are_copies():
    # A later step must not change an observation already handed out.
    env = gym.make(next(iter(TASK_SPECS.values())).env_id).unwrapped
    obs, _ = env.reset(seed=0)
    kept = {key: value.copy() for key, value in obs.items()}
    env.step(np.ones(env.action_space.shape, dtype=np.float32))
    for key in kept:
        np.testing.assert_array_equal(obs[key], kept[key])


def test_walled_env_reads_its_own_model():
    # The obstacle env compiles a new model after the simulator's set-up.
    spec = next(spec for spec in TASK_SPECS.values() if spec.distribution == "obstacle")
    env = gym.make(spec.env_id).unwrapped
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert env._observation_index().joints.model is env.model


def test_robot_joint_index_matches_robot_get_obs_and_rejects_a_robotless_model():
    env = gym.make("HandManipulateEgg-v1").unwrapped
    env.reset(seed=1)
    index = RobotJointIndex(env.model)
    qpos, qvel = mujoco_utils.robot_get_obs(env.model, env.data, env._model_names.joint_names)
    np.testing.assert_array_equal(index.qpos(env.data), qpos)
    np.testing.assert_array_equal(index.qvel(env.data), qvel)
    assert len(joint_qpos_index(env.model, "object:joint")) == 7
    assert len(joint_qvel_index(env.model, "object:joint")) == 6
    with pytest.raises(ValueError, match="no joint whose name starts with 'nothing'"):
        RobotJointIndex(env.model, prefix="nothing")
