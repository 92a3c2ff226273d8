"""A tiny goal-conditioned environment for fast tests.

``PointGoalEnv`` is a point in the plane that must reach a goal far from its
start under a sparse reward, so a policy only learns it with hindsight
relabelling; it steps in microseconds, which keeps "it learns" tests short.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from torchrl_hgg.envs.make import make_goal_env, make_reward_fn

POINT_GOAL_ID = "torchrl_hgg/PointGoal-v0"


class PointGoalEnv(gym.Env):
    """A 2-D point that must reach a goal under the sparse goal-env reward.

    The point starts near ``start`` and the goal is drawn near ``goal_center``
    (uniform within ``spread`` per coordinate); each step moves it by
    ``step_size * action`` inside the box ``[-1, 1]^2``. Reward is ``-1`` while
    the point is farther than ``distance_threshold`` from the goal, else ``0``.

    It has gymnasium-robotics' goal-env interface (a dict observation with
    ``observation``, ``achieved_goal`` and ``desired_goal``, and
    ``compute_reward``) on a plain ``gymnasium.Env``, so that the tests that use
    it do not import the simulators.

    Args:
        start (tuple of float, optional): centre of the initial position.
            Defaults to ``(-0.5, 0.0)``.
        goal_center (tuple of float, optional): centre of the goal
            distribution. Defaults to ``(0.5, 0.0)``.
        spread (float, optional): half-width of both uniform distributions.
            Defaults to ``0.05``.
        step_size (float, optional): displacement per unit action. Defaults to ``0.1``.
        distance_threshold (float, optional): success radius. Defaults to ``0.1``.
        terminate_on_success (bool, optional): end the episode (``terminated``)
            at the first step within the success radius, as gymnasium-robotics'
            mazes with ``continuing_task=False`` do. Defaults to ``False``: the
            episode runs to the time limit.

    Examples:
        >>> env = PointGoalEnv()
        >>> obs, info = env.reset(seed=0)
        >>> sorted(obs)
        ['achieved_goal', 'desired_goal', 'observation']
        >>> float(env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        -1.0
        >>> env = PointGoalEnv(goal_center=(0.0, 0.0), step_size=1.0, terminate_on_success=True)
        >>> _ = env.reset(seed=0)
        >>> env.step(env.goal - env.position)[1:3]  # reaches the goal: reward 0, terminated
        (0.0, True)
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        start: tuple[float, float] = (-0.5, 0.0),
        goal_center: tuple[float, float] = (0.5, 0.0),
        spread: float = 0.05,
        step_size: float = 0.1,
        distance_threshold: float = 0.1,
        terminate_on_success: bool = False,
    ):
        self.start = np.asarray(start, dtype=np.float64)
        self.goal_center = np.asarray(goal_center, dtype=np.float64)
        self.spread = spread
        self.step_size = step_size
        self.distance_threshold = distance_threshold
        self.terminate_on_success = terminate_on_success
        box = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64)
        self.observation_space = gym.spaces.Dict(
            observation=box, achieved_goal=box, desired_goal=box
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.position = self.start.copy()
        self.goal = self.goal_center.copy()

    def compute_reward(self, achieved_goal, desired_goal, info):
        distance = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        return np.where(distance > self.distance_threshold, -1.0, 0.0).astype(np.float32)

    def _obs(self):
        return {
            "observation": self.position.copy(),
            "achieved_goal": self.position.copy(),
            "desired_goal": self.goal.copy(),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = self.start + self.np_random.uniform(-self.spread, self.spread, 2)
        self.goal = self.goal_center + self.np_random.uniform(-self.spread, self.spread, 2)
        # numpy scalars: the TorchRL info reader reads `.dtype` from each value.
        return self._obs(), {"is_success": np.float32(0.0)}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.position = np.clip(self.position + self.step_size * action, -1.0, 1.0)
        obs = self._obs()
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], {}))
        terminated = self.terminate_on_success and reward == 0.0
        return obs, reward, terminated, False, {"is_success": np.float32(reward == 0.0)}


if POINT_GOAL_ID not in gym.registry:
    gym.register(POINT_GOAL_ID, entry_point=PointGoalEnv, max_episode_steps=20)


def make_point_env(num_envs: int = 1, seed: int | None = None, **kwargs):
    """The :class:`PointGoalEnv` as a TorchRL env (20-step episodes).

    ``kwargs`` go to :func:`~torchrl_hgg.envs.make.make_goal_env` and on to
    the env (``terminate_on_success=True``, ``goal_center=...``).

    Examples:
        >>> env = make_point_env(num_envs=4, seed=0)
        >>> env.rollout(20, break_when_any_done=False).batch_size
        torch.Size([4, 20])
    """
    return make_goal_env(POINT_GOAL_ID, num_envs=num_envs, seed=seed, **kwargs)


def point_reward_fn():
    """Vectorised reward of :class:`PointGoalEnv` (see :func:`make_reward_fn`)."""
    return make_reward_fn(POINT_GOAL_ID)
