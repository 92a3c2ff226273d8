"""The goal-env contract checker on envs this project did not write (issue #42)."""

import gymnasium as gym
import gymnasium_robotics
import pytest
import torch
from torchrl.envs import DoubleToFloat, GymEnv, SerialEnv, StepCounter, TransformedEnv

from torchrl_hgg.env_contract import GoalEnvError, check_goal_env, env_time_limit
from torchrl_hgg.rewards import RewardRange
from torchrl_hgg.testing import make_point_env, point_reward_fn

gym.register_envs(gymnasium_robotics)


def maze_reward_fn(achieved_goal, desired_goal):
    """PointMaze's sparse reward: 1 within 0.45 of the goal, else 0."""
    return ((achieved_goal - desired_goal).norm(dim=-1) <= 0.45).float()


def test_a_raw_pointmaze_env_is_refused_with_every_problem_at_once():
    env = GymEnv("PointMaze_UMaze-v3")  # float64 observations, success under info["success"]
    with pytest.raises(GoalEnvError) as caught:
        check_goal_env(env, maze_reward_fn, horizon=300)
    problems = caught.value.problems
    assert len(problems) == 4, problems
    for key, problem in zip(
        ("observation", "achieved_goal", "desired_goal"), problems, strict=False
    ):
        assert f"'{key}' is torch.float64" in problem and "DoubleToFloat" in problem
    assert "no success signal" in problems[3] and "success_fn" in problems[3]


def test_a_float32_pointmaze_env_passes_and_reports_its_zero_one_reward():
    env = TransformedEnv(GymEnv("PointMaze_UMaze-v3"), DoubleToFloat())
    facts = check_goal_env(env, maze_reward_fn, horizon=300, success_fn=maze_reward_fn)
    assert facts.reward_range == RewardRange(0.0, 1.0)
    assert (facts.observation_dim, facts.goal_dim, facts.action_dim) == (4, 2, 2)
    assert facts.time_limit == 300 and not facts.has_success_key


def test_a_serial_fetch_env_with_partial_steps_passes():
    env = SerialEnv(2, lambda: TransformedEnv(GymEnv("FetchReach-v4"), DoubleToFloat()))
    env.reset()  # started: the checker reads the sub-envs' time limit
    facts = check_goal_env(
        env,
        lambda ag, g: -((ag - g).norm(dim=-1) > 0.05).float(),
        horizon=50,
        partial_steps=True,
        success_fn=lambda ag, g: ag == g,
    )
    assert facts.batch_size == torch.Size([2]) and facts.time_limit == 50
    assert facts.reward_range == RewardRange(-1.0, 0.0)


def test_a_horizon_shorter_than_the_time_limit_is_refused_up_front():
    """Today the pool is never fed and the proposer warns after 10 cycles (issue #42)."""
    with pytest.raises(GoalEnvError, match="horizon=10 but the env ends its episodes after 20"):
        check_goal_env(make_point_env(num_envs=2), point_reward_fn(), horizon=10)


def test_a_step_counter_limit_counts_as_the_time_limit():
    env = TransformedEnv(make_point_env(num_envs=2), StepCounter(max_steps=8))
    assert env_time_limit(env) == 8


def test_renamed_keys_are_named_in_the_message():
    with pytest.raises(GoalEnvError, match="no 'goal' among the observations.*desired_goal_key"):
        check_goal_env(make_point_env(num_envs=2), desired_goal_key="goal")


def test_a_reward_fn_that_is_not_vectorised_is_refused():
    def scalar_reward(achieved_goal, desired_goal):
        return torch.tensor(-1.0)

    with pytest.raises(GoalEnvError, match="not a vectorised sparse goal reward"):
        check_goal_env(make_point_env(num_envs=2), scalar_reward)


def test_an_autoresetting_vector_env_is_refused():
    from torchrl.envs import GymWrapper

    vector = gym.vector.SyncVectorEnv(
        [lambda: gym.make("torchrl_hgg/PointGoal-v0")] * 2,
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    with pytest.raises(GoalEnvError, match="autoreset_mode=SAME_STEP"):
        check_goal_env(GymWrapper(vector))


def test_double_to_float_outside_a_serial_env_is_refused_for_partial_steps():
    """It failed at the first partial step with a bare dtype error (issue #42)."""
    env = TransformedEnv(SerialEnv(2, lambda: GymEnv("FetchReach-v4")), DoubleToFloat())
    check_goal_env(env, needs_success=False)  # schedule="cycle" steps every env: fine
    with pytest.raises(GoalEnvError, match="DoubleToFloat is appended outside the batched env"):
        check_goal_env(env, partial_steps=True, needs_success=False)


def test_a_dense_reward_is_refused():
    """FetchPushDense passed as "sparse" and clipped its targets at [-86603, 0] (issue #42)."""
    from torchrl_hgg import make_goal_env, make_reward_fn

    env = make_goal_env("FetchReachDense-v4")
    with pytest.raises(GoalEnvError, match="not a sparse goal reward.*dense reward"):
        check_goal_env(env, make_reward_fn("FetchReachDense-v4"))


def test_the_time_limit_of_a_serial_env_not_started_yet_is_read():
    """The check starts it (no reset, no step): it passed the first call and failed later."""
    with pytest.raises(GoalEnvError, match="horizon=10 but the env ends its episodes after 20"):
        check_goal_env(SerialEnv(2, make_point_env), point_reward_fn(), horizon=10)
