"""Hindsight Goal Generation (Ren et al., NeurIPS 2019) as TorchRL components."""

import gymnasium_robotics  # noqa: F401  (registers the Fetch and Hand envs)

from torchrl_hgg.envs.make import make_goal_env, make_reward_fn

__all__ = ["make_goal_env", "make_reward_fn"]
