"""Hindsight Goal Generation (Ren et al., NeurIPS 2019) as TorchRL components."""

import gymnasium_robotics  # noqa: F401  (registers the simulator's Fetch and Hand envs)

from torchrl_hgg.envs import DISTRIBUTIONS, TASKS, env_id, make_env, make_goal_env, make_reward_fn

__all__ = ["DISTRIBUTIONS", "TASKS", "env_id", "make_env", "make_goal_env", "make_reward_fn"]
