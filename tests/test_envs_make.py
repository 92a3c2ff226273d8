"""The env-stack walker and the checks that use it on whole stacks."""

import gymnasium as gym
import pytest
from torchrl.envs import (
    Compose,
    EnvBase,
    GymWrapper,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.transforms import Transform

from torchrl_hgg.envs.make import check_terminal_observations, find_in_env_stack
from torchrl_hgg.testing import POINT_GOAL_ID, make_point_env


def self_resetting_vector_env():
    vector = gym.vector.SyncVectorEnv(
        [lambda: gym.make(POINT_GOAL_ID)] * 2,
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    return GymWrapper(vector)


def test_the_walker_sees_compose_base_envs_and_serial_sub_envs():
    """Issue #42, finding 4: transforms (in Compose too), base envs and SerialEnv sub-envs."""
    env = TransformedEnv(SerialEnv(2, make_point_env), Compose(StepCounter(), RewardSum()))
    assert [where for where, _ in find_in_env_stack(env, Transform)] == [
        "env.transform",
        "env.transform[0]",
        "env.transform[1]",
    ]  # a SerialEnv that has not started has no sub-envs yet
    found = find_in_env_stack(env, (EnvBase, StepCounter), start=True)
    assert [where for where, _ in found] == [
        "env",
        "env.transform[0]",
        "env.base_env",
        "env.base_env.sub_env[0]",
        "env.base_env.sub_env[0].base_env",
        "env.base_env.sub_env[1]",
        "env.base_env.sub_env[1].base_env",
    ]
    assert found[3][1] is env.base_env._envs[0]
    env.close()


def test_the_walker_does_not_start_parallel_workers():
    """Issue #42, finding 4 (its limit): a ParallelEnv's sub-envs live in its workers."""
    env = ParallelEnv(2, make_point_env, mp_start_method="fork")
    assert [where for where, _ in find_in_env_stack(env, EnvBase, start=True)] == ["env"]
    assert env.is_closed


def test_terminal_observations_are_checked_in_sub_envs():
    """Issue #42, finding 4: a GymWrapper over an autoresetting vector env inside a
    SerialEnv's sub-envs was missed (only the innermost env was looked at)."""
    env = TransformedEnv(SerialEnv(1, self_resetting_vector_env), StepCounter())
    with pytest.raises(ValueError, match=r"SAME_STEP, .* in env.base_env.sub_env\[0\]"):
        check_terminal_observations(env)
    check_terminal_observations(TransformedEnv(SerialEnv(2, make_point_env), StepCounter()))
